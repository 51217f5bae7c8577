"""The tracker's settings (no ROS): :class:`TrackerSettings`, validated on construction."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from magcath_ros.imaging.features import FeatureSettings
from magcath_ros.imaging.render import ECHO_TIME


@dataclass(frozen=True)
class TrackerSettings:
    """The tracker's settings (SI units). ``echo_time`` is the images' TE (s), which sets
    how large the model expects each void; ``void_sigma`` and ``tube_sigma`` (m) are the
    noise of a void's centre and of one tube pixel's distance; ``gates`` (m) the tube
    pixels' distance cut of each round of the fit (the first wide, for a far start);
    ``max_residual`` (m) the largest RMS tube distance of a fit that is trusted (a tube's
    pixels spread about its centreline by about its radius and a pixel);
    ``model_sigma`` (m) the model's own error at the tip, added to its covariance. The
    fitted parameters carry over from image to image; the last shape warm-starts the
    solve only while no coil's current has changed by more than ``warm_start_current``
    (A) and the field is the same (like the simulator, which follows its own branch).

    ``void_pattern`` adds the last round of step 5 of :mod:`~magcath_ros.imaging.tracker`'s
    docstring (off by default: it costs several times the rest of the fit): the voids' pixels,
    each of noise ``pixel_noise_scale`` times the image's (the tracker's image of a void is
    coarser than the scanner's, and its misfit is not white); with one slice it starts from the
    basins of a grid of ``across_points`` points over +-``across_span`` sigma of the tip's
    offset across the plane, at most ``max_starts`` starts, each of at most ``pixel_iterations``
    iterations."""

    echo_time: float = ECHO_TIME
    void_sigma: float = 0.3e-3
    tube_sigma: float = 1.5e-3
    gates: tuple[float, ...] = (10e-3, 3e-3)
    void_gate: float = 30e-3
    max_residual: float = 3e-3
    min_tube_pixels: int = 8
    slab_pixels: int = 3  # used tube pixels near a centreline point that show it inside the slab
    tube_reach: float = 3e-3  # m: how near (in the plane) to the point's projection they must be
    model_sigma: float = 0.1e-3
    max_iterations: int = 5
    warm_start_current: float = (
        0.02  # A: the largest change of a coil's current from the last image that warm-starts the solve
    )
    tolerance: float = 1e-2  # the largest step of the parameters (over the prior's sigma) that ends the fit
    void_pattern: bool = False
    pixel_noise_scale: float = 2.0  # ASSUMPTION: docs/imaging.md says why; tracking_trials.md tries 1
    across_span: float = 3.0
    across_points: int = 13
    max_starts: int = 3
    pixel_iterations: int = 15
    features: FeatureSettings = field(default_factory=FeatureSettings)

    def __post_init__(self) -> None:
        for name in ("echo_time", "void_sigma", "tube_sigma", "void_gate", "max_residual", "pixel_noise_scale",
                     "across_span"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not self.gates or min(self.gates) <= 0.0:
            raise ValueError(f"gates must be positive distances (m), got {self.gates!r}")
        if not (math.isfinite(self.model_sigma) and self.model_sigma >= 0.0):
            raise ValueError(f"model_sigma must be >= 0 m, got {self.model_sigma!r}")
        for name in ("across_points", "max_starts", "pixel_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
