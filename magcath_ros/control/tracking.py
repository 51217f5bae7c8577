"""What an MR image shows of the catheter: the tracked tip and the picked centreline.

* **The tip** is tracked in every image with Gaussian noise of ``noise`` (m, standard
  deviation) on each base-frame axis.
* **The centreline** is picked the way Section IV-D of Liu et al. measures it and the
  sample sessions sample it (``bags/make_sessions.py``): ``picks`` points at even arc
  length from the clamp to the tip, projected on the image plane (base x-z), each with
  Gaussian noise and rounded to the centre of its ``pixel`` (a grid phase per scanner
  session), so that the picking error is one pixel RMS in the plane. The picked points
  have y = 0.

No ROS; SI units (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SESSION_PIXEL = 2.19e-3  # m, in-plane resolution of the paper's images (Section IV-C)
SESSION_PICKS = 19  # points picked per image, clamp to tip (every 8.8 mm of arc, about 4 pixels)


@dataclass(frozen=True)
class Picking:
    """How the centreline is picked on an image: ``picks`` points, ``pixel`` (m), ``noise`` (m per axis).

    The default noise makes the picking error, pixel rounding included (``pixel^2 / 12``
    per axis), one pixel RMS in the plane: ``2 (noise^2 + pixel^2 / 12) = pixel^2``.
    """

    picks: int = SESSION_PICKS
    pixel: float = SESSION_PIXEL
    noise: float = SESSION_PIXEL * math.sqrt(0.5 - 1.0 / 12.0)

    def __post_init__(self) -> None:
        if isinstance(self.picks, bool) or int(self.picks) != self.picks or self.picks < 2:
            raise ValueError(f"picks must be an integer >= 2, got {self.picks!r}")
        if not (math.isfinite(self.pixel) and self.pixel > 0.0):
            raise ValueError(f"pixel must be > 0 m, got {self.pixel!r}")
        if not (math.isfinite(self.noise) and self.noise >= 0.0):
            raise ValueError(f"noise must be >= 0 m, got {self.noise!r}")

    def grid_phase(self, rng: np.random.Generator) -> np.ndarray:
        """A random phase (m, 2) of the pixel grid in the image plane."""
        return rng.uniform(0.0, self.pixel, size=2)

    def pick(self, true_points: np.ndarray, rng: np.random.Generator, phase: np.ndarray) -> np.ndarray:
        """Picked points (K, 3) of true centreline points (K, 3) at even arc length: in-plane, noisy,
        on pixel centres, y = 0."""
        true = np.asarray(true_points, dtype=float)[:, [0, 2]]
        noisy = true + rng.normal(0.0, self.noise, size=true.shape)
        on_grid = (np.floor((noisy - phase) / self.pixel) + 0.5) * self.pixel + phase
        return np.column_stack([on_grid[:, 0], np.zeros(len(true)), on_grid[:, 1]])


def points_at_even_arc(positions: np.ndarray, arc_lengths: np.ndarray, count: int) -> np.ndarray:
    """``count`` points (count, 3) at even arc length from the clamp to the tip of a centreline
    given by its node ``positions`` (N+1, 3) at ``arc_lengths`` (N+1,), linear between nodes."""
    s = np.linspace(0.0, float(arc_lengths[-1]), count)
    return np.column_stack([np.interp(s, arc_lengths, positions[:, j]) for j in range(3)])


def noisy_tip(tip: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    """The tracked tip (m, 3): ``tip`` with Gaussian noise ``noise`` (m) on each axis."""
    return np.asarray(tip, dtype=float) + rng.normal(0.0, noise, size=3)
