"""The tracker's core: the catheter's tip from MR images and the delivered currents (no ROS).

The method (issue 20, section 2), for each set of images taken together:

1. **Features** of each image (:mod:`.features`): the water's level and noise, the coil
   sets' signal voids, the dark tube's pixels. An image whose water signal is under
   ``min_snr`` times its noise (noise alone) is not used; with none left, or nothing
   found, the result is ``ok=False`` with the reason.
2. **The model's shape** (:mod:`.shape_model`): the nominal deflection model under the
   delivered currents and field, with free parameters (the stiffness scale, a rest tip
   force in x and y, and each coil set's offset along the tube, which moves its torque,
   its weight and its void), started from the last good image's parameters.
3. **The fit**: Levenberg-Marquardt on the parameters (forward-difference Jacobian, each
   solve warm-started) of
   * each void's centre against the projection into its slice of its coil set's
     (moved) middle (a void is the set's dipole line's dephasing, symmetric about it);
     the centre is the deficit-weighted centroid within a window, corrected by the same
     centroid of the image the model predicts there (:mod:`.render` of the fitted
     shape), which removes what the tube and the window's cut add to it;
   * each tube pixel's in-plane distance to the projection of the part of the model's
     centreline inside the slab, weighted by its deficit and cut at a gate (an outlier
     does not pull, and a pixel the shape moves away from costs the gate);
   * the prior (:class:`~.shape_model.Prior`).
   A void the model predicts but the image lacks, or one beyond the gate, is not used.
   The fit starts from the last good image's parameters; one that finds nothing from there
   (or refuses otherwise) is tried again from the prior before the image is refused, so a
   bad image's parameters do not lock the tracker out.
4. **The result**: the fitted model's tip and centreline, the tip's covariance (the
   parameters' covariance from the fit, through the tip's sensitivity to them, plus the
   model's own error ``model_sigma`` in every direction), the features, the residual and
   a confidence. Out of the plane the data say little with one slice, and the
   covariance says so: it is the prior's, narrowed by what the in-plane shape implies
   and by the slab. The image shows the tube where the centreline is inside the slab:
   the most distal point of the model's centreline with tube pixels found near it (within
   ``tube_reach`` in the plane, at least ``slab_pixels``) is within half the thickness
   plus the tube's radius, h, of the plane, which counts as a measurement of that
   point's offset along the normal through the point's sensitivity to the parameters:
   with the bound's uniform variance h^2 / 3 if the tube runs on in the slab, near the
   bound if the image shows the tube leaving the slab there (:func:`_slab_variance`).
   The estimate is not pulled into the slab: the bound narrows the covariance only. A
   node near an energised coil set (within its void's radius plus the void's margin and
   ``tube_reach``) does not count as seen: the void's dephasing darkens pixels beyond its
   mask whether or not the tube is in the slab there, and counting them put the bound at
   the tip of a catheter that had left the slab centimetres before
   (``bench/results/tracking.md``, the rows "truths from the prior").
   The linear part misses that a tip out of the plane is foreshortened in it whichever way
   it leaves: along each direction of the parameters that the data hardly measure, the
   tip's second difference adds its second-order spread (:meth:`Tracker._curvature`).
   One slice shows no sign of a rest force across the plane, and the fit keeps it near
   the prior's zero: out of the plane the covariance is then the prior's, narrowed by the
   slab, and the tip's in-plane region as wide as that leaves it (the same rows).
5. **The voids' pixels** (``void_pattern``, off by default). A void's pattern is not
   symmetric about the slice: the dipole's field perturbation along B0 changes with the
   coil's offset across the plane and with its sign. The last round fits each matched void's
   pixels within its radius plus ``VOID_WINDOW_MARGIN``: the observed deficit against the one
   the model predicts for the parameters (:func:`_expected_deficit`); inside those windows the
   pixels stand for the tube pixels and for the void's centre. With one slice the cost has
   other basins across the plane (the mirror image, a shape bent the other way), so the round
   starts from the features' fit and from the local minima of the cost on a grid along the
   tip's offset across the plane (the other parameters conditioned on it by the features'
   fit), and keeps the fit of least cost. Its local curvature claims too much across the
   plane, where the likelihood is flat in places or has another basin the search missed: the
   covariance there is no narrower than the features' fit's. The pixels' noise is
   ``pixel_noise_scale`` times the image's: the tracker's image of a void is coarser than the
   scanner's (and its model has N = 27), so their misfit is not white.
   ``bench/results/tracking_trials.md`` has the pixels' own covariance across the plane and
   the pixels at the image's noise.

SI units and the base frame throughout; pixels only inside the feature finding.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from magcath_ros.imaging.features import FeatureSettings, ImageFeatures, find_features
from magcath_ros.imaging.render import ECHO_TIME, GAMMA, MU0_OVER_4PI, Scene, render, scene_from_solution
from magcath_ros.imaging.shape_model import NAMES, ParametricShape, Prior, points_at_arcs
from magcath_ros.imaging.slices import Slice
from magcath_ros.model import DeflectionModel, Solution

#: Sub-boxes per voxel of the predicted image near a void (coarser than the simulator's:
#: the void's centroid averages the error out).
PREDICTION_SAMPLES = (2, 2, 3)

#: m: a void's window reaches this far beyond its radius (the void's edge, where its pattern shows).
VOID_WINDOW_MARGIN = 3e-3

#: The posterior variance (in units of the prior's) above which a direction of the parameters
#: gets the tip's second-order spread (:meth:`Tracker._curvature`): about what the data leave
#: of a parameter they hardly measure.
CURVED_VARIANCE = 0.2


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

    ``void_pattern`` adds the last round of the module docstring's step 5 (off by default: it
    costs several times the rest of the fit): the voids' pixels, each of noise
    ``pixel_noise_scale`` times the image's (the tracker's image of a void is coarser than the
    scanner's, and its misfit is not white); with one slice it starts from the basins of a grid
    of ``across_points`` points over +-``across_span`` sigma of the tip's offset across the plane,
    at most ``max_starts`` starts, each of at most ``pixel_iterations`` iterations."""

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


@dataclass(frozen=True)
class TrackResult:
    """One tracking result (SI units, base frame). With ``ok`` False, ``reason`` says why
    and nothing else is a measurement (``tip`` etc. are None)."""

    ok: bool
    reason: str = ""
    tip: np.ndarray | None = None  # (3,) m
    tip_covariance: np.ndarray | None = None  # (3, 3) m^2
    path: np.ndarray | None = None  # (K, 3) m, clamp to tip
    features: dict = field(default_factory=dict)  # per frame_id: what was found
    residual: float = math.nan  # 1: RMS of the used features' residuals over their sigma
    confidence: float = 0.0  # 0..1
    parameters: dict = field(default_factory=dict)  # the fitted shape parameters
    fit_time: float = 0.0  # s
    solution: Solution | None = field(default=None, compare=False, repr=False)


def refused(reason: str, features: dict | None = None, fit_time: float = 0.0) -> TrackResult:
    return TrackResult(ok=False, reason=reason, features=features or {}, fit_time=fit_time)


@dataclass
class _SliceData:
    plane: Slice
    found: ImageFeatures
    tube_uv: np.ndarray  # (n, 2) m in the plane (row, column axes)
    tube_weight: np.ndarray  # (n,)
    void_targets: dict  # set index -> (2,) m target of the set's middle, in the plane
    windows: list[_Window] = field(default_factory=list)  # the voids whose pixels are fitted (void_pattern)
    tube_outside: np.ndarray | float = 1.0  # (n,): 1 for a tube pixel outside every window, else 0


class Tracker:
    """Tracks the catheter of ``model`` (the nominal model) in images of ``slices``."""

    def __init__(
        self,
        model: DeflectionModel,
        slices: Sequence[Slice],
        settings: TrackerSettings | None = None,
        prior: Prior | None = None,
    ) -> None:
        self.model = model
        self.shape = ParametricShape(model)
        self.slices = {s.frame_id: s for s in slices}
        if len(self.slices) != len(slices):
            raise ValueError("slices: each frame_id must be unique")
        self.settings = settings or TrackerSettings()
        self.prior = prior or Prior()
        self._sets = len(model.catheter.coil_sets)
        self._sigma = self.prior.sigma(self._sets)
        self._z = np.zeros(len(self._sigma))  # the last good fit's parameters over the prior's sigma
        self._last: Solution | None = None
        self._refined = False
        catheter = model.catheter
        self._tube_radius = catheter.tube.outer_diameter / 2.0

    def reset(self) -> None:
        """Forget the last good image's parameters and shape (another catheter or session)."""
        self._z = np.zeros(len(self._sigma))
        self._last = None
        self._refined = False

    def join_plan(self, slices: Sequence[Slice]) -> None:
        """Track in ``slices`` too (a slice of the same frame_id replaces the planned one).
        The fitted parameters and the last shape are kept: they describe the catheter, not
        the slices, and a plan moved during a procedure (:mod:`magcath_ros.control.slice_follower`)
        images the same catheter (:meth:`reset` forgets them)."""
        self.slices.update({s.frame_id: s for s in slices})

    # -- the whole ------------------------------------------------------------

    def track(self, images: Mapping[str, np.ndarray], currents, field) -> TrackResult:
        """Track the catheter in ``images`` (frame_id -> rows x columns) taken together,
        under the delivered ``currents`` (A; a mapping by coil name or a vector) and
        ``field`` (T, base frame)."""
        start = time.perf_counter()
        try:
            c = self.model.currents_vector(currents, enforce_limits=False)
            b = self.model.field_vector(field)
        except ValueError as error:
            return refused(f"bad input: {error}")
        if not images:
            return refused("no image")
        unknown = sorted(set(images) - set(self.slices))
        if unknown:
            return refused(f"no slice is planned for frame_id {unknown} (planned: {sorted(self.slices)})")
        data: list[_SliceData] = []
        summary: dict = {}
        for frame_id, image in images.items():
            array = np.asarray(image)
            if array.ndim != 2 or array.size == 0 or not np.all(np.isfinite(array)):
                return refused(f"image {frame_id!r} is not a finite 2-D array")
            plane = self.slices[frame_id]
            found = find_features(array, self.settings.features, plane.pixel_spacing)
            summary[frame_id] = {"snr": found.snr, "voids": [], "tube_pixels": 0}
            if found.snr < self.settings.features.min_snr:
                summary[frame_id]["unused"] = f"no water signal (SNR estimate {found.snr:.2g})"
                continue
            rows, columns, weights = found.tube
            uv = np.column_stack([rows * plane.pixel_spacing[0], columns * plane.pixel_spacing[1]])
            data.append(_SliceData(plane, found, uv, weights, {}))
        if not data:
            reasons = "; ".join(f"{k}: {v['unused']}" for k, v in summary.items())
            return refused(f"no image to track in ({reasons}): noise alone?", summary, time.perf_counter() - start)
        try:
            result = self._fit(data, c, b, summary, self._z, self._last)
        except _Refusal as refusal:
            if not (np.any(self._z != 0.0) or self._last is not None):
                return refused(str(refusal), summary, time.perf_counter() - start)
            # The parameters carried from the last good image can put the model's shape beyond every
            # gate (an image taken during a fast swing fits wild forces), and no later image would
            # then be tracked: from the prior, as a fresh tracker, before refusing.
            self._refined = False
            try:
                result = self._fit(data, c, b, summary, np.zeros(len(self._sigma)), None)
            except _Refusal as again:
                return refused(str(again), summary, time.perf_counter() - start)
        return dataclasses.replace(result, fit_time=time.perf_counter() - start)

    # -- the fit --------------------------------------------------------------

    def _fit(
        self,
        data: list[_SliceData],
        c: np.ndarray,
        b: np.ndarray,
        summary: dict,
        start: np.ndarray,
        last: Solution | None,
    ) -> TrackResult:
        """The fit from the parameters ``start`` (over the prior's sigma) and, for a warm start,
        the shape ``last``."""
        settings = self.settings
        void_radii = self._void_radii(c, [d.plane for d in data])
        z = np.array(start, dtype=float)
        if last is not None and (
            np.max(np.abs(last.currents - c), initial=0.0) > settings.warm_start_current or np.any(last.field != b)
        ):
            last = None  # another shape: from rest, not along a path from the last one
        base = self._solve(z, c, b, last)
        if base is None:
            z = np.zeros(len(self._sigma))
            base = self._solve(z, c, b, None)
            if base is None:
                raise _Refusal("the model does not solve under these currents")
        for d in data:
            self._match_voids(d, base, z, void_radii)
        for round_, gate in enumerate(settings.gates):
            if round_ > 0:
                for d in data:
                    self._correct_void_targets(d, base, z, void_radii)
            last_round = round_ == len(settings.gates) - 1
            z, base, jac, shapes, residuals, _ = self._levenberg_marquardt(data, z, base, c, b, gate, last_round)
        across_floor = 0.0  # m^2: with the voids' pixels, the features' variance of the tip across the plane
        refined = False
        if settings.void_pattern and any(d.void_targets for d in data):
            if len(data) == 1:
                features = self._features_residuals(data, residuals)
                normal = data[0].plane.normal
                across_floor = float(
                    normal @ self._tip_covariance(data, c, b, z, base, jac, shapes, features, void_radii) @ normal
                )
            for d in data:
                d.windows = self._void_windows(d, base, z, void_radii)
                d.tube_outside = self._outside_windows(d)
            try:
                if any(d.windows for d in data):
                    z, base, jac, shapes, residuals = self._pixel_round(data, c, b, z, base, jac, shapes)
                    refined = True
            except _Refusal:
                # No start of the pixels' round solves: the features' fit stands, as without them.
                for d in data:
                    d.windows, d.tube_outside = [], 1.0
        used_tube = sum(int(np.count_nonzero(r["tube_used"])) for r in residuals)
        used_voids = sum(len(d.void_targets) for d in data)
        for d, r in zip(data, residuals, strict=True):
            s = summary[d.plane.frame_id]
            spacing = np.asarray(d.plane.pixel_spacing)
            s["voids"] = [
                {"coil_set": self.shape.set_names[j], "centre": d.plane.pixel_to_base(*(t / spacing)).tolist()}
                for j, t in d.void_targets.items()
            ]
            s["tube_pixels"] = int(np.count_nonzero(r["tube_used"]))
            s["tube_rms"] = (
                float(np.sqrt(np.mean(r["tube_distance"][r["tube_used"]] ** 2))) if s["tube_pixels"] else 0.0
            )
            s["void_rms"] = float(np.sqrt(np.mean(r["void_distance"] ** 2))) if len(r["void_distance"]) else 0.0
            if len(r["pixels"]):  # the voids' pixels fitted, and their residuals' RMS over their noise
                s["void_pixels"] = len(r["pixels"])
                s["void_pixel_rms"] = float(np.sqrt(np.mean(r["pixels"] ** 2)))
        if used_voids == 0 and used_tube < settings.min_tube_pixels:
            raise _Refusal(
                f"nothing found: no void and {used_tube} tube pixels (at least {settings.min_tube_pixels} needed)"
            )
        data_residuals = self._features_residuals(data, residuals)
        tube_d, tube_w = (np.concatenate(parts) for parts in zip(*map(_used_tube, data, residuals), strict=True))
        # (no weight: every used tube pixel lies in a void's window, where the pixels stand for it)
        weight = float(np.sum(tube_w))
        tube_rms = float(np.sqrt(np.sum(tube_w * tube_d**2) / weight)) if weight > 0.0 else 0.0
        residual = float(np.sqrt(np.mean(data_residuals**2)))
        if tube_rms > settings.max_residual:
            raise _Refusal(
                f"the features do not fit the model: RMS tube distance {tube_rms * 1e3:.2f} mm "
                f"(at most {settings.max_residual * 1e3:.2f} mm)"
            )
        tip_cov = self._tip_covariance(data, c, b, z, base, jac, shapes, data_residuals, void_radii)
        if refined and len(data) == 1:
            tip_cov = self._no_narrower_across(tip_cov, data[0].plane.normal, across_floor)
        expected_voids = sum(
            1 for d in data for j in range(len(void_radii)) if self._void_expected(d, base, z, j, void_radii)
        )
        found_share = (used_voids / expected_voids) if expected_voids else 1.0
        confidence = float(found_share * math.exp(-max(0.0, residual - 1.0)))
        self._z = z
        self._last = base
        self._refined = refined
        theta = z * self._sigma
        return TrackResult(
            ok=True,
            tip=base.tip_position.copy(),
            tip_covariance=tip_cov,
            path=base.positions.copy(),
            features=summary,
            residual=residual,
            confidence=confidence,
            parameters={name: float(v) for name, v in zip(NAMES, theta, strict=False)}
            | {f"set_offset_{name}": float(v) for name, v in zip(self.shape.set_names, theta[3:], strict=True)}
            | {"stiffness_scale": float(math.exp(theta[0]))},
            solution=base,
        )

    def _features_residuals(self, data: list[_SliceData], residuals: list[dict]) -> np.ndarray:
        """The data's residuals over their sigma (no prior): the used tube pixels (those outside the
        voids' windows), the voids' centres and the voids' pixels."""
        settings = self.settings
        parts = []
        for d, r in zip(data, residuals, strict=True):
            distance, weight = _used_tube(d, r)
            parts.append(np.sqrt(weight) * distance / settings.tube_sigma)
            parts.append(r["void_distance"] / settings.void_sigma)
            parts.append(r["pixels"])
        return np.concatenate(parts)

    def _tip_covariance(self, data, c, b, z, base, jac, shapes, data_residuals, radii) -> np.ndarray:
        """(3, 3) m^2: the tip's covariance. The Gauss-Newton inverse of the data and the prior, in
        units of the prior's sigma, the data's part scaled by their residual when it exceeds their
        sigma, the slab's information, carried to the tip by its sensitivity; plus its second-order
        spread (:meth:`_curvature`) and the model's own error."""
        p = len(z)
        data_jac = jac[:-p]
        scale = self._noise_scale(data_residuals, p)
        cov_z = np.linalg.inv(
            data_jac.T @ data_jac / scale + np.eye(p) + self._slab_information(data, base, shapes, z, radii)
        )
        tips = shapes[-1]
        return tips @ cov_z @ tips.T + self._curvature(z, c, b, base, cov_z) + self.settings.model_sigma**2 * np.eye(3)

    @staticmethod
    def _no_narrower_across(tip_cov: np.ndarray, normal: np.ndarray, floor: float) -> np.ndarray:
        """``tip_cov`` (m^2) with its variance along ``normal`` at least ``floor`` (m^2, the features'
        fit's): across the plane the pixels' likelihood is flat in places or has another basin, where
        their local curvature claims too much (module docstring, step 5)."""
        across = float(normal @ tip_cov @ normal)
        return tip_cov + max(0.0, floor - across) * np.outer(normal, normal)

    def _noise_scale(self, data_residuals: np.ndarray, parameters: int) -> float:
        """The factor on the assumed feature noises' variance in the covariance: the data residuals'
        reduced chi-square where it exceeds 1 (the features scatter more than assumed), else 1 (the
        noises set beforehand stand; ``bench/tracking_trials.py`` tries the reduced chi-square both ways)."""
        dof = max(1, len(data_residuals) - parameters)
        return max(1.0, float(data_residuals @ data_residuals) / dof)

    def _curvature(self, z: np.ndarray, c: np.ndarray, b: np.ndarray, sol: Solution, cov_z: np.ndarray) -> np.ndarray:
        """(3, 3) m^2: the tip's second-order spread along the parameters' poorly determined
        directions, which the linear part (the tip's sensitivity) misses: a tip out of the
        plane is foreshortened in it whichever way it leaves. Along each eigendirection v of
        ``cov_z`` (prior units) with variance s^2 above ``CURVED_VARIANCE``, the second
        difference d = tip(z + s v) + tip(z - s v) - 2 tip(z) gives, for a quadratic tip and a
        normal posterior, the spread 3/4 d d^T (variance s^4 h^2 / 2 and the offset of the mean,
        s^2 h / 2, as part of the error, with d = s^2 h)."""
        values, vectors = np.linalg.eigh(cov_z)
        extra = np.zeros((3, 3))
        for value, direction in zip(values, vectors.T, strict=True):
            if value < CURVED_VARIANCE:
                continue
            step = math.sqrt(value) * direction
            plus, minus = self._solve(z + step, c, b, sol), self._solve(z - step, c, b, sol)
            if plus is None or minus is None:
                continue
            second = plus.tip_position + minus.tip_position - 2.0 * sol.tip_position
            extra += 0.75 * np.outer(second, second)
        return extra

    def _slab_information(
        self, data: list[_SliceData], sol: Solution, shapes: np.ndarray, z: np.ndarray, radii: np.ndarray
    ) -> np.ndarray:
        """(p, p): what each slice's slab says of the parameters (module docstring, step 4):
        the most distal centreline node with tube pixels near it is inside the slab. A node
        within reach of an energised coil set's void (its radius, ``radii``, plus the void's
        margin and ``tube_reach``) does not count: the void's dephasing darkens pixels beyond
        its mask whether or not the tube is in the slab there, so such pixels do not show it."""
        info = np.zeros((shapes.shape[2], shapes.shape[2]))
        near_void = self._near_void(data, sol, z, radii)
        for d in data:
            half = d.plane.thickness / 2.0 + self._tube_radius
            uv_nodes, offsets = _project(d.plane, sol.positions)
            inside = np.flatnonzero((np.abs(offsets) < half) & ~near_void)
            if len(inside) == 0 or len(d.tube_uv) == 0:
                continue
            seen = inside[self._shows_tube(d, uv_nodes[inside])]
            if len(seen):
                g = d.plane.normal @ shapes[seen[-1]]  # d offset / d z of the most distal one
                info += np.outer(g, g) / _slab_variance(half, g, d.plane.normal, shapes, inside, seen[-1])
        return info

    def _near_void(self, data: list[_SliceData], sol: Solution, z: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(N+1,) bool: the centreline nodes within reach of an energised coil set's void (its radius,
        ``radii``, plus the void's margin and ``tube_reach``), where dark pixels do not show the tube."""
        settings = self.settings
        pixel = max(max(d.plane.pixel_spacing) for d in data)
        reach = np.where(radii >= pixel, radii + settings.features.void_margin + settings.tube_reach, 0.0)
        to_sets = np.linalg.norm(sol.positions[:, None, :] - self._middles(sol, z)[None, :, :], axis=2)
        return np.any(to_sets < reach[None, :], axis=1)

    def _shows_tube(self, d: _SliceData, uv_nodes: np.ndarray) -> np.ndarray:
        """(K,) bool: which of the nodes projected at ``uv_nodes`` (K, 2) m have at least ``slab_pixels``
        of ``d``'s tube pixels within ``tube_reach`` of them."""
        if len(d.tube_uv) == 0:
            return np.zeros(len(uv_nodes), dtype=bool)
        gaps = np.linalg.norm(d.tube_uv[None, :, :] - uv_nodes[:, None, :], axis=2)  # nodes x pixels
        return np.count_nonzero(gaps < self.settings.tube_reach, axis=1) >= self.settings.slab_pixels

    def _solve(self, z: np.ndarray, c: np.ndarray, b: np.ndarray, initial: Solution | None) -> Solution | None:
        sol = self.shape.solve(z * self._sigma, c, b, initial)
        return sol if sol.converged and sol.stable else None

    def _levenberg_marquardt(self, data, z, base, c, b, gate, final, iterations=None):
        """Minimise the residuals over z (Levenberg-Marquardt with the forward-difference
        Jacobian of the round's start, kept while the steps are accepted: each further
        step costs one solve); returns (z, solution, Jacobian of the residuals at the
        solution, d positions / d z there (N+1, 3, p), the per-slice residual details at
        the solution). The Jacobian returned is the solution's only in the ``final`` round
        (the covariance's); an earlier round's is the last one it used, since the next
        round starts with its own."""
        r0, details = self._residuals(data, base, z, gate)
        cost = float(r0 @ r0)
        jac, shapes = self._jacobian(data, z, base, c, b, gate, r0, details)
        damping = 1e-3
        fresh = True
        for _ in range(iterations or self.settings.max_iterations):
            g = jac.T @ r0
            h = jac.T @ jac
            delta = -np.linalg.solve(h + damping * np.diag(np.diag(h) + 1e-9), g)
            z_new = z + delta
            sol_new = self._solve(z_new, c, b, base)
            accepted = False
            if sol_new is not None:
                r_new, details_new = self._residuals(data, sol_new, z_new, gate)
                cost_new = float(r_new @ r_new)
                if cost_new < cost:
                    z, base, r0, details, cost = z_new, sol_new, r_new, details_new, cost_new
                    damping = max(damping / 10.0, 1e-6)
                    accepted = True
                    fresh = False
            if accepted and np.max(np.abs(delta)) < self.settings.tolerance:
                break
            if not accepted:
                if fresh:
                    damping *= 10.0
                else:
                    jac, shapes = self._jacobian(data, z, base, c, b, gate, r0, details)
                    fresh = True
        if final and not fresh:
            jac, shapes = self._jacobian(data, z, base, c, b, gate, r0, details)
        return z, base, jac, shapes, details, cost

    def _jacobian(self, data, z, base, c, b, gate, r0, details):
        """Forward differences of the residuals and the centreline (N+1, 3, p) over z, the
        tube pixels held."""
        step = 1e-3
        jac = np.empty((len(r0), len(z)))
        shapes = np.zeros((*base.positions.shape, len(z)))
        for k in range(len(z)):
            zk = z.copy()
            zk[k] += step
            sol_k = self._solve(zk, c, b, base)
            if sol_k is None:
                raise _Refusal("the model does not solve near the fitted shape")
            shapes[:, :, k] = (sol_k.positions - base.positions) / step
            rk, _ = self._residuals(data, sol_k, zk, gate, details)
            jac[:, k] = (rk - r0) / step
        return jac, shapes

    def _residuals(self, data, sol, z, gate, keep=None):
        """The normalised residuals (tube pixels, voids, prior) of ``sol``. With ``keep``
        (the details of a base point), the same tube pixels are used (for the Jacobian)."""
        settings = self.settings
        parts = []
        details = []
        middles = self._middles(sol, z)
        for i, d in enumerate(data):
            uv_nodes, offsets = _project(d.plane, sol.positions)
            visible = np.abs(offsets) < d.plane.thickness / 2.0 + self._tube_radius + 1e-3
            segments = visible[:-1] & visible[1:]
            dist = _distance_to_segments(d.tube_uv, uv_nodes, segments)
            used = dist < gate if keep is None else keep[i]["tube_used"]
            # Cut at the gate, not dropped: a pixel the shape leaves (or leaves out of the
            # slab) costs the gate, so moving away from the data never pays.
            clipped = np.minimum(dist, gate)
            parts.append(np.sqrt(d.tube_weight * d.tube_outside) * clipped / settings.tube_sigma)
            windowed = {w.coil_set for w in d.windows}  # their pixels stand for their centres
            targets = {j: t for j, t in d.void_targets.items() if j not in windowed}
            if targets:
                uv_middles, _ = _project(d.plane, middles)
                void_res = np.concatenate([uv_middles[j] - target for j, target in targets.items()])
            else:
                void_res = np.zeros(0)
            parts.append(void_res / settings.void_sigma)
            pixels = self._pixel_residuals(d, sol, z) if d.windows else np.zeros(0)
            parts.append(pixels)
            details.append(
                {"tube_distance": dist, "tube_used": used, "tube_weight": d.tube_weight, "void_distance": void_res,
                 "pixels": pixels}
            )  # fmt: skip
        parts.append(np.asarray(z, dtype=float))
        return np.concatenate(parts), details

    # -- the voids' pixels ------------------------------------------------------

    def _pixel_round(self, data, c, b, z, base, jac, shapes):
        """The last round, with the voids' pixels (module docstring, step 5), from the features' fit;
        with one slice also from the grid's basins along the tip's offset across the plane
        (:meth:`_grid_across`): the first time all of them, later those that cost less than the
        start. Returns the fit of least cost as :meth:`_levenberg_marquardt` returns it, less the cost."""
        settings = self.settings
        gate = settings.gates[-1]
        starts = [(z, base)]
        if len(data) == 1:
            r, _ = self._residuals(data, base, z, gate)
            start_cost = float(r @ r)
            grid = self._grid_across(data, c, b, z, base, jac, shapes, start_cost)
            costs = [point[0] for point in grid]
            minima = [
                k for k in range(len(grid))
                if costs[k] <= min(costs[max(k - 1, 0)], costs[min(k + 1, len(grid) - 1)])
                and grid[k][2] is not base  # the start itself is the first start already
                and (costs[k] < start_cost or not self._refined)
            ]  # fmt: skip
            minima.sort(key=lambda k: costs[k])
            starts += [(grid[k][1], grid[k][2]) for k in minima[: settings.max_starts - 1]]
        fits = []
        for z0, base0 in starts:
            try:
                fits.append(self._levenberg_marquardt(data, z0, base0, c, b, gate, True, settings.pixel_iterations))
            except _Refusal:
                continue
        if not fits:
            raise _Refusal("the model does not solve near the fitted shape")
        return min(fits, key=lambda fit: fit[5])[:5]

    def _grid_across(
        self, data, c, b, z, base, jac, shapes, start_cost: float
    ) -> list[tuple[float, np.ndarray, Solution]]:
        """With one slice: the features' fit moved along the tip's offset across the plane, the other
        parameters conditioned on it by that fit, on a grid of ``across_points`` over +-``across_span``
        of its sigma: (cost, parameters, shape) of each point that solves; its middle is the fit
        itself (``base``, of cost ``start_cost``)."""
        settings = self.settings
        cov_z = np.linalg.inv(jac.T @ jac)
        g = data[0].plane.normal @ shapes[-1]
        s2 = float(g @ cov_z @ g)
        if not s2 > 0.0:
            return []
        along = cov_z @ g / s2
        points = []
        for delta in math.sqrt(s2) * np.linspace(-settings.across_span, settings.across_span, settings.across_points):
            if delta == 0.0:
                points.append((start_cost, z, base))
                continue
            zk = z + along * delta
            sol = self._solve(zk, c, b, base)
            if sol is not None:
                r, _ = self._residuals(data, sol, zk, settings.gates[-1])
                points.append((float(r @ r), zk, sol))
        return points

    def _pixel_residuals(self, d: _SliceData, sol: Solution, z: np.ndarray) -> np.ndarray:
        """The voids' pixels in ``d``'s windows: the observed deficit minus the one the model predicts
        for ``sol`` (:func:`_expected_deficit`), over the image's noise times ``pixel_noise_scale``."""
        scene = self._scene(sol, z)
        noise = d.found.noise * self.settings.pixel_noise_scale
        parts = []
        for w in d.windows:
            predicted = _expected_deficit(d.plane, scene, w.corner, w.inside.shape, d.found.noise)
            parts.append((d.found.deficit[w.rows, w.columns] - predicted)[w.inside] / noise)
        return np.concatenate(parts)

    def _scene(self, sol: Solution, z: np.ndarray) -> Scene:
        """What the image of the model's shape ``sol`` shows, the coil sets moved by ``z``'s offsets."""
        return scene_from_solution(
            self.model, sol, echo_time=self.settings.echo_time, snr=math.inf, set_offsets=z[3:] * self._sigma[3:]
        )

    def _void_windows(self, d: _SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> list[_Window]:
        """The window about each matched void's predicted centre (:func:`_window`) whose pixels are fitted."""
        uv, _ = _project(d.plane, self._middles(sol, z))
        windows = (_window(d, j, uv[j], radii[j] + VOID_WINDOW_MARGIN) for j in d.void_targets)
        return [w for w in windows if w is not None]

    @staticmethod
    def _outside_windows(d: _SliceData) -> np.ndarray:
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

    # -- voids ----------------------------------------------------------------

    def _middles(self, sol: Solution, z: np.ndarray) -> np.ndarray:
        """Each coil set's void centre on the model's centreline (K, 3) m: its middle, moved
        by its fitted offset."""
        arcs = self.shape.set_middles + z[3:] * self._sigma[3:]
        return points_at_arcs(self.shape.arc_lengths, sol.positions, arcs)

    def _void_radii(self, c: np.ndarray, planes: list[Slice]) -> np.ndarray:
        """The radius (m) of each coil set's void by the dipole model: where the phase's
        change across the slab's thickness, 3 gamma TE mu0 |m| t / (4 pi r^4), is pi."""
        thickness = max(p.thickness for p in planes)
        k = GAMMA * self.settings.echo_time * MU0_OVER_4PI * self.shape.set_moments(c)
        return (3.0 * k * thickness / math.pi) ** 0.25

    def _void_expected(self, d: _SliceData, sol: Solution, z: np.ndarray, j: int, radii: np.ndarray) -> bool:
        """Whether set ``j``'s void should show in ``d``'s image: larger than a pixel,
        its centre within half its radius of the slice's plane."""
        if radii[j] < max(d.plane.pixel_spacing):
            return False
        _, offset = _project(d.plane, self._middles(sol, z)[j : j + 1])
        return bool(abs(offset[0]) < 0.5 * radii[j])

    def _match_voids(self, d: _SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> None:
        """Each expected void to the nearest found one within the gate, nearest pairs
        first; the target is the deficit-weighted centroid of that region and of the
        regions within the void's radius of it (a small void can show as two lobes)."""
        d.void_targets.clear()
        if not d.found.voids:
            return
        uv, _ = _project(d.plane, self._middles(sol, z))
        spacing = np.asarray(d.plane.pixel_spacing)
        found = np.array([np.asarray(v.centroid) * spacing for v in d.found.voids])
        mass = np.array([float(np.clip(d.found.deficit[v.mask], 0.0, None).sum()) for v in d.found.voids])
        expected = [j for j in range(len(uv)) if self._void_expected(d, sol, z, j, radii)]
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

    def _correct_void_targets(self, d: _SliceData, sol: Solution, z: np.ndarray, radii: np.ndarray) -> None:
        """Each matched void's target: its centroid in a window about the set's predicted
        void centre, minus the offset of the same centroid in the image the model predicts."""
        if not d.void_targets:
            return
        spacing = np.asarray(d.plane.pixel_spacing)
        uv, _ = _project(d.plane, self._middles(sol, z))
        scene = self._scene(sol, z)
        for j in list(d.void_targets):
            w = _window(d, j, uv[j], radii[j] + VOID_WINDOW_MARGIN)
            if w is None:
                del d.void_targets[j]
                continue
            predicted = _expected_deficit(d.plane, scene, w.corner, w.inside.shape, d.found.noise)
            rows, columns = np.mgrid[w.rows, w.columns]
            c_obs = _centroid(d.found.deficit[w.rows, w.columns], rows, columns, w.inside)
            c_pred = _centroid(predicted, rows, columns, w.inside)
            if c_obs is None or c_pred is None:
                del d.void_targets[j]
                continue
            d.void_targets[j] = uv[j] + (c_obs - c_pred) * spacing


@dataclass(frozen=True)
class _Window:
    """The pixels of an image within ``radius`` of a void's predicted centre: coil set ``coil_set``,
    the box's slices ``rows`` and ``columns`` of the image, and the disc's mask over the box."""

    coil_set: int
    rows: slice
    columns: slice
    inside: np.ndarray

    @property
    def corner(self) -> tuple[int, int]:
        return (self.rows.start, self.columns.start)


def _window(d: _SliceData, coil_set: int, centre_uv: np.ndarray, radius: float) -> _Window | None:
    """The window of ``radius`` (m) about ``centre_uv`` (m, in ``d``'s plane) in ``d``'s image, or
    ``None`` where less than 3 x 3 pixels of it lie in the image."""
    spacing = np.asarray(d.plane.pixel_spacing)
    full = d.found.deficit.shape
    centre = centre_uv / spacing
    r0 = max(0, int(centre[0] - radius / spacing[0]))
    r1 = min(full[0], int(centre[0] + radius / spacing[0]) + 2)
    c0 = max(0, int(centre[1] - radius / spacing[1]))
    c1 = min(full[1], int(centre[1] + radius / spacing[1]) + 2)
    if r1 - r0 < 3 or c1 - c0 < 3:
        return None
    rows, columns = np.mgrid[r0:r1, c0:c1]
    inside = ((rows - centre[0]) * spacing[0]) ** 2 + ((columns - centre[1]) * spacing[1]) ** 2 <= radius**2
    return _Window(coil_set, slice(r0, r1), slice(c0, c1), inside)


def _used_tube(d: _SliceData, details: dict) -> tuple[np.ndarray, np.ndarray]:
    """The used tube pixels of ``d`` (per the residuals' ``details``): their distances (m) and their
    weights, zero for those inside a void's window (where the voids' pixels stand for them)."""
    used = details["tube_used"]
    return details["tube_distance"][used], (details["tube_weight"] * d.tube_outside)[used]


def _slab_variance(
    half: float, g: np.ndarray, normal: np.ndarray, shapes: np.ndarray, inside: np.ndarray, seen: int
) -> float:
    """The variance (m^2) of the offset from the plane of the most distal node ``seen`` with
    tube pixels near it, which is within ``half`` of the plane (``g``: its sensitivity to the
    parameters). If the tube runs on in the slab to the tip, as far as the image can tell, the
    offset is anywhere in the bound: uniform, h^2 / 3. If the estimate puts a node beyond it
    (one node's grace: the count of pixels falls off at the end of a visible run) in the slab,
    clear of the voids, but the image shows no tube there (``inside`` holds the nodes in the
    estimate's slab and clear of voids), the tube leaves the slab between them: the true
    offset at ``seen`` is near the bound, on a side the image cannot tell. With the offsets
    growing like their sensitivities, its size is in [r h, h], r = |g| / |g_out| of that
    node; uniform there with either sign, the variance is h^2 (1 + r + r^2) / 3. Taking the
    bound's uniform variance there too made the one-slice 95 % region too narrow on
    catheters that leave the plane (``bench/results/tracking.md``, "truths from the prior")."""
    beyond = inside[inside > seen + 1]
    if len(beyond) == 0:
        return half**2 / 3.0
    g_out = float(np.linalg.norm(normal @ shapes[beyond[0]]))
    r = min(1.0, float(np.linalg.norm(g)) / g_out) if g_out > 0.0 else 1.0
    return half**2 * (1.0 + r + r * r) / 3.0


class _Refusal(Exception):
    """An image set the tracker cannot track; the message is the reason."""


def _project(plane: Slice, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane coordinates (K, 2) m along (rows, columns) from the origin, and offsets (K,) m."""
    rows, columns, offsets = plane.base_to_pixel(points)
    return np.column_stack([rows * plane.pixel_spacing[0], columns * plane.pixel_spacing[1]]), offsets


def _distance_to_segments(points: np.ndarray, nodes: np.ndarray, use: np.ndarray) -> np.ndarray:
    """Each point's distance (m) to the nearest of the segments nodes[k] - nodes[k+1] with
    ``use[k]``; +inf with none."""
    out = np.empty(len(points))
    _distances(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(nodes, dtype=float), use, out)
    return out


@njit(cache=True)
def _distances(points, nodes, use, out):
    for i in range(points.shape[0]):
        best = np.inf
        for k in range(nodes.shape[0] - 1):
            if not use[k]:
                continue
            ax = nodes[k, 0]
            ay = nodes[k, 1]
            dx = nodes[k + 1, 0] - ax
            dy = nodes[k + 1, 1] - ay
            px = points[i, 0] - ax
            py = points[i, 1] - ay
            length2 = dx * dx + dy * dy
            t = 0.0
            if length2 > 0.0:
                t = min(1.0, max(0.0, (px * dx + py * dy) / length2))
            ex = px - t * dx
            ey = py - t * dy
            d2 = ex * ex + ey * ey
            if d2 < best:
                best = d2
        out[i] = math.sqrt(best)


def _expected_deficit(
    plane: Slice, scene: Scene, corner: tuple[int, int], shape: tuple[int, int], noise: float
) -> np.ndarray:
    """The deficit the model predicts in a window of ``plane`` (its top-left pixel
    ``corner``): 1 minus the mean of a Rician magnitude (approximated as
    sqrt(S^2 + pi sigma^2 / 2), exact in a void and far from one)."""
    origin = plane.pixel_to_base(corner[0], corner[1])
    window = Slice(
        plane.frame_id, tuple(origin), plane.row_direction, plane.column_direction, plane.pixel_spacing, plane.thickness
    )
    clean = render(window, shape, scene, fine_samples=PREDICTION_SAMPLES).astype(np.float64)
    return 1.0 - np.sqrt(clean**2 + 0.5 * math.pi * noise**2) / math.sqrt(1.0 + 0.5 * math.pi * noise**2)


def _centroid(weights: np.ndarray, rows: np.ndarray, columns: np.ndarray, inside: np.ndarray) -> np.ndarray | None:
    w = weights[inside]
    total = float(w.sum())
    if total <= 0.0:
        return None
    return np.array([float((rows[inside] * w).sum()) / total, float((columns[inside] * w).sum()) / total])
