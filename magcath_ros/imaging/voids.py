"""The coil sets' signal voids as the tracker's model predicts them (no ROS): where each
set's void lies on the model's centreline and how large it is, which void found in an image
is whose, the centre the fit aims each set's middle at, and the pixels about each void whose
pattern the last round fits (the tracker's module docstring, steps 3 and 5)."""

from __future__ import annotations

import math

import numpy as np

from magcath_ros.imaging.render import GAMMA, MU0_OVER_4PI, Scene, render, scene_from_solution
from magcath_ros.imaging.shape_model import ParametricShape, points_at_arcs
from magcath_ros.imaging.slice_data import SliceData, Window, project, window
from magcath_ros.imaging.slices import Slice
from magcath_ros.imaging.tracker_settings import TrackerSettings
from magcath_ros.model import DeflectionModel, Solution

#: Sub-boxes per voxel of the predicted image near a void (coarser than the simulator's:
#: the void's centroid averages the error out).
PREDICTION_SAMPLES = (2, 2, 3)

#: m: a void's window reaches this far beyond its radius (the void's edge, where its pattern shows).
VOID_WINDOW_MARGIN = 3e-3


class Voids:
    """The voids of ``model``'s coil sets in the parametric ``shape`` (its parameters ``z`` in
    units of the prior's ``sigma``), seen with ``settings``."""

    def __init__(
        self, model: DeflectionModel, shape: ParametricShape, sigma: np.ndarray, settings: TrackerSettings
    ) -> None:
        self.model, self.shape, self._sigma, self.settings = model, shape, sigma, settings

    def middles(self, sol: Solution, z: np.ndarray) -> np.ndarray:
        """Each coil set's void centre on the model's centreline (K, 3) m: its middle, moved
        by its fitted offset."""
        arcs = self.shape.set_middles + z[3:] * self._sigma[3:]
        return points_at_arcs(self.shape.arc_lengths, sol.positions, arcs)

    def radii(self, c: np.ndarray, planes: list[Slice]) -> np.ndarray:
        """The radius (m) of each coil set's void by the dipole model: where the phase's
        change across the slab's thickness, 3 gamma TE mu0 |m| t / (4 pi r^4), is pi."""
        thickness = max(p.thickness for p in planes)
        k = GAMMA * self.settings.echo_time * MU0_OVER_4PI * self.shape.set_moments(c)
        return (3.0 * k * thickness / math.pi) ** 0.25

    def expected(self, d: SliceData, sol: Solution, z: np.ndarray, j: int, radii: np.ndarray) -> bool:
        """Whether set ``j``'s void should show in ``d``'s image: larger than a pixel,
        its centre within half its radius of the slice's plane."""
        if radii[j] < max(d.plane.pixel_spacing):
            return False
        _, offset = project(d.plane, self.middles(sol, z)[j : j + 1])
        return bool(abs(offset[0]) < 0.5 * radii[j])

    def match(self, d: SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> None:
        """Each expected void to the nearest found one within the gate, nearest pairs
        first; the target is the deficit-weighted centroid of that region and of the
        regions within the void's radius of it (a small void can show as two lobes)."""
        d.void_targets.clear()
        if not d.found.voids:
            return
        uv, _ = project(d.plane, self.middles(sol, z))
        spacing = np.asarray(d.plane.pixel_spacing)
        found = np.array([np.asarray(v.centroid) * spacing for v in d.found.voids])
        mass = np.array([float(np.clip(d.found.deficit[v.mask], 0.0, None).sum()) for v in d.found.voids])
        expected = [j for j in range(len(uv)) if self.expected(d, sol, z, j, radii)]
        pairs = []
        for j in expected:
            for i, centre in enumerate(found):
                distance = float(np.linalg.norm(centre - uv[j]))
                if distance < self.settings.void_gate:
                    pairs.append((distance, j, i))
        taken: set[int] = set()
        for _, j, i in sorted(pairs):
            if j in d.void_targets or i in taken:
                continue
            group = [
                k
                for k in range(len(found))
                if k not in taken
                and np.linalg.norm(found[k] - found[i]) < 2.0 * radii[j]
                and all(np.linalg.norm(found[k] - uv[j]) <= np.linalg.norm(found[k] - uv[o]) for o in expected)
            ]
            group = group or [i]
            taken.update(group)
            d.void_targets[j] = (mass[group] @ found[group]) / mass[group].sum()

    def correct_targets(self, d: SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> None:
        """Each matched void's target: its centroid in a window about the set's predicted
        void centre, minus the offset of the same centroid in the image the model predicts."""
        if not d.void_targets:
            return
        spacing = np.asarray(d.plane.pixel_spacing)
        uv, _ = project(d.plane, self.middles(sol, z))
        scene = self.scene(sol, z)
        for j in list(d.void_targets):
            w = self.window_about(d, j, uv, radii)
            if w is None:
                del d.void_targets[j]
                continue
            predicted = expected_deficit(d.plane, scene, w.corner, w.inside.shape, d.found.noise)
            rows, columns = np.mgrid[w.rows, w.columns]
            c_obs = centroid(d.found.deficit[w.rows, w.columns], rows, columns, w.inside)
            c_pred = centroid(predicted, rows, columns, w.inside)
            if c_obs is None or c_pred is None:
                del d.void_targets[j]
                continue
            d.void_targets[j] = uv[j] + (c_obs - c_pred) * spacing

    def pixel_residuals(self, d: SliceData, sol: Solution, z: np.ndarray) -> np.ndarray:
        """The voids' pixels in ``d``'s windows: the observed deficit minus the one the model predicts
        for ``sol`` (:func:`expected_deficit`), over the image's noise times ``pixel_noise_scale``."""
        scene = self.scene(sol, z)
        noise = d.found.noise * self.settings.pixel_noise_scale
        parts = []
        for w in d.windows:
            predicted = expected_deficit(d.plane, scene, w.corner, w.inside.shape, d.found.noise)
            parts.append((d.found.deficit[w.rows, w.columns] - predicted)[w.inside] / noise)
        return np.concatenate(parts)

    def scene(self, sol: Solution, z: np.ndarray) -> Scene:
        """What the image of the model's shape ``sol`` shows, the coil sets moved by ``z``'s offsets."""
        return scene_from_solution(
            self.model, sol, echo_time=self.settings.echo_time, snr=math.inf, set_offsets=z[3:] * self._sigma[3:]
        )

    def windows(self, d: SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> list[Window]:
        """The window about each matched void's predicted centre (:func:`~.slice_data.window`), whose
        pixels are fitted."""
        uv, _ = project(d.plane, self.middles(sol, z))
        windows = (self.window_about(d, j, uv, radii) for j in d.void_targets)
        return [w for w in windows if w is not None]

    @staticmethod
    def window_about(d: SliceData, j: int, uv: np.ndarray, radii: np.ndarray) -> Window | None:
        """The window (:func:`~.slice_data.window`) of set ``j``'s void in ``d``'s image: about its
        predicted centre ``uv[j]`` (m, in the plane), its radius plus ``VOID_WINDOW_MARGIN``."""
        return window(d, j, uv[j], radii[j] + VOID_WINDOW_MARGIN)

    @staticmethod
    def outside_windows(d: SliceData) -> np.ndarray:
        """(n,) 1.0 for each of ``d``'s tube pixels outside every window of ``d``, else 0.0: the
        pixels model the tube inside a window."""
        rows, columns, _ = d.found.tube
        outside = np.ones(len(rows))
        for w in d.windows:
            r, cc = rows - w.corner[0], columns - w.corner[1]
            within = (r >= 0) & (r < w.inside.shape[0]) & (cc >= 0) & (cc < w.inside.shape[1])
            hit = np.zeros(len(rows), dtype=bool)
            hit[within] = w.inside[r[within], cc[within]]
            outside[hit] = 0.0
        return outside


def expected_deficit(
    plane: Slice, scene: Scene, corner: tuple[int, int], shape: tuple[int, int], noise: float
) -> np.ndarray:
    """The deficit the model predicts in a window of ``plane`` (its top-left pixel
    ``corner``): 1 minus the mean of a Rician magnitude (approximated as
    sqrt(S^2 + pi sigma^2 / 2), exact in a void and far from one)."""
    origin = plane.pixel_to_base(corner[0], corner[1])
    box = Slice(
        plane.frame_id, tuple(origin), plane.row_direction, plane.column_direction, plane.pixel_spacing, plane.thickness
    )
    clean = render(box, shape, scene, fine_samples=PREDICTION_SAMPLES).astype(np.float64)
    return 1.0 - np.sqrt(clean**2 + 0.5 * math.pi * noise**2) / math.sqrt(1.0 + 0.5 * math.pi * noise**2)


def centroid(weights: np.ndarray, rows: np.ndarray, columns: np.ndarray, inside: np.ndarray) -> np.ndarray | None:
    """The ``weights``-weighted centroid (row, column; pixels) of the pixels ``inside`` a window whose
    pixel indices are ``rows`` and ``columns``; ``None`` where the weights there sum to zero or less."""
    w = weights[inside]
    total = float(w.sum())
    if total <= 0.0:
        return None
    return np.array([float((rows[inside] * w).sum()) / total, float((columns[inside] * w).sum()) / total])
