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
   bound if the image shows the tube leaving the slab there (:func:`~.uncertainty.slab_variance`).
   The estimate is not pulled into the slab: the bound narrows the covariance only. A
   node near an energised coil set (within its void's radius plus the void's margin and
   ``tube_reach``) does not count as seen: the void's dephasing darkens pixels beyond its
   mask whether or not the tube is in the slab there, and counting them put the bound at
   the tip of a catheter that had left the slab centimetres before
   (``bench/results/tracking.md``, the rows "truths from the prior").
   The linear part misses that a tip out of the plane is foreshortened in it whichever way
   it leaves: along each direction of the parameters that the data hardly measure, the
   tip's second difference adds its second-order spread (:meth:`~.uncertainty.TipUncertainty.curvature`).
   One slice shows no sign of a rest force across the plane, and the fit keeps it near
   the prior's zero: out of the plane the covariance is then the prior's, narrowed by the
   slab, and the tip's in-plane region as wide as that leaves it (the same rows).
5. **The voids' pixels** (``void_pattern``, off by default). A void's pattern is not
   symmetric about the slice: the dipole's field perturbation along B0 changes with the
   coil's offset across the plane and with its sign. The last round fits each matched void's
   pixels within its radius plus ``VOID_WINDOW_MARGIN`` (:mod:`.voids`): the observed deficit against the one
   the model predicts for the parameters (:func:`~.voids.expected_deficit`); inside those windows the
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

from magcath_ros.imaging.features import find_features
from magcath_ros.imaging.shape_model import NAMES, ParametricShape, Prior
from magcath_ros.imaging.slice_data import SliceData, project, used_tube
from magcath_ros.imaging.slices import Slice
from magcath_ros.imaging.tracker_settings import TrackerSettings
from magcath_ros.imaging.uncertainty import TipUncertainty
from magcath_ros.imaging.voids import Voids
from magcath_ros.model import DeflectionModel, Solution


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
        self._tube_radius = model.catheter.tube.outer_diameter / 2.0
        self.voids = Voids(model, self.shape, self._sigma, self.settings)
        self.uncertainty = TipUncertainty(self.settings, self.voids, self._solve, self._tube_radius)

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
        data: list[SliceData] = []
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
            data.append(SliceData(plane, found, uv, weights, {}))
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
        data: list[SliceData],
        c: np.ndarray,
        b: np.ndarray,
        summary: dict,
        start: np.ndarray,
        last: Solution | None,
    ) -> TrackResult:
        """The fit from the parameters ``start`` (over the prior's sigma) and, for a warm start,
        the shape ``last``."""
        void_radii = self.voids.radii(c, [d.plane for d in data])
        z, base = self._start_shape(np.array(start, dtype=float), c, b, last)
        for d in data:
            self.voids.match(d, base, z, void_radii)
        for round_, gate in enumerate(self.settings.gates):
            if round_ > 0:
                for d in data:
                    self.voids.correct_targets(d, base, z, void_radii)
            last_round = round_ == len(self.settings.gates) - 1
            z, base, jac, shapes, residuals, _ = self._levenberg_marquardt(data, z, base, c, b, gate, last_round)
        across_floor = None  # m^2: with the voids' pixels fitted, the features' variance of the tip across the plane
        if self.settings.void_pattern and any(d.void_targets for d in data):
            z, base, jac, shapes, residuals, across_floor = self._with_pixels(
                data, c, b, z, base, jac, shapes, residuals, void_radii
            )
        self._summarise(data, residuals, summary)
        data_residuals = self._checked_residuals(data, residuals)
        residual = float(np.sqrt(np.mean(data_residuals**2)))
        tip_cov = self.uncertainty.covariance(data, c, b, z, base, jac, shapes, data_residuals, void_radii)
        if across_floor is not None and len(data) == 1:
            tip_cov = self.uncertainty.no_narrower_across(tip_cov, data[0].plane.normal, across_floor)
        expected_voids = sum(
            1 for d in data for j in range(len(void_radii)) if self.voids.expected(d, base, z, j, void_radii)
        )
        used_voids = sum(len(d.void_targets) for d in data)
        found_share = (used_voids / expected_voids) if expected_voids else 1.0
        confidence = float(found_share * math.exp(-max(0.0, residual - 1.0)))
        self._z = z
        self._last = base
        self._refined = across_floor is not None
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

    def _start_shape(
        self, z: np.ndarray, c: np.ndarray, b: np.ndarray, last: Solution | None
    ) -> tuple[np.ndarray, Solution]:
        """The fit's first shape: of the parameters ``z``, warm-started from ``last`` while the currents
        and the field are those of ``last`` (TrackerSettings); from the prior's mean where ``z`` does
        not solve."""
        if last is not None and (
            np.max(np.abs(last.currents - c), initial=0.0) > self.settings.warm_start_current or np.any(last.field != b)
        ):
            last = None  # another shape: from rest, not along a path from the last one
        base = self._solve(z, c, b, last)
        if base is None:
            z = np.zeros(len(self._sigma))
            base = self._solve(z, c, b, None)
            if base is None:
                raise _Refusal("the model does not solve under these currents")
        return z, base

    def _with_pixels(self, data, c, b, z, base, jac, shapes, residuals, void_radii):
        """The fit refined by the voids' pixels (module docstring, step 5): (z, shape, Jacobian, d positions
        / d z, residual details, and the features' fit's variance of the tip across the plane (m^2, 0.0 with
        more than one slice)), or the features' fit as it was with ``None`` for that variance where there is
        no window to fit or no start of the pixels' round solves."""
        across_floor = 0.0
        if len(data) == 1:
            features = self._features_residuals(data, residuals)
            normal = data[0].plane.normal
            features_cov = self.uncertainty.covariance(data, c, b, z, base, jac, shapes, features, void_radii)
            across_floor = float(normal @ features_cov @ normal)
        for d in data:
            d.windows = self.voids.windows(d, base, z, void_radii)
            d.tube_outside = self.voids.outside_windows(d)
        try:
            if any(d.windows for d in data):
                return (*self._pixel_round(data, c, b, z, base, jac, shapes), across_floor)
        except _Refusal:
            # No start of the pixels' round solves: the features' fit stands, as without them.
            for d in data:
                d.windows, d.tube_outside = [], 1.0
        return z, base, jac, shapes, residuals, None

    def _summarise(self, data: list[SliceData], residuals: list[dict], summary: dict) -> None:
        """Each slice's entry of ``summary`` (by frame_id): the voids used, the tube pixels used, their RMS
        distances and, where fitted, the voids' pixels and their RMS over their noise."""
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
            if len(r["pixels"]):
                s["void_pixels"] = len(r["pixels"])
                s["void_pixel_rms"] = float(np.sqrt(np.mean(r["pixels"] ** 2)))

    def _checked_residuals(self, data: list[SliceData], residuals: list[dict]) -> np.ndarray:
        """The data's residuals over their sigma (:meth:`_features_residuals`) of a fit that found something
        and fits: refused with no void and too few tube pixels, or a tube RMS beyond ``max_residual``."""
        settings = self.settings
        tube_pixels = sum(int(np.count_nonzero(r["tube_used"])) for r in residuals)
        if not any(d.void_targets for d in data) and tube_pixels < settings.min_tube_pixels:
            raise _Refusal(
                f"nothing found: no void and {tube_pixels} tube pixels (at least {settings.min_tube_pixels} needed)"
            )
        data_residuals = self._features_residuals(data, residuals)
        tube_d, tube_w = (np.concatenate(parts) for parts in zip(*map(used_tube, data, residuals), strict=True))
        # (no weight: every used tube pixel lies in a void's window, where the pixels stand for it)
        weight = float(np.sum(tube_w))
        tube_rms = float(np.sqrt(np.sum(tube_w * tube_d**2) / weight)) if weight > 0.0 else 0.0
        if tube_rms > settings.max_residual:
            raise _Refusal(
                f"the features do not fit the model: RMS tube distance {tube_rms * 1e3:.2f} mm "
                f"(at most {settings.max_residual * 1e3:.2f} mm)"
            )
        return data_residuals

    def _features_residuals(self, data: list[SliceData], residuals: list[dict]) -> np.ndarray:
        """The data's residuals over their sigma (no prior): the used tube pixels (those outside the
        voids' windows), the voids' centres and the voids' pixels."""
        settings = self.settings
        parts = []
        for d, r in zip(data, residuals, strict=True):
            distance, weight = used_tube(d, r)
            parts.append(np.sqrt(weight) * distance / settings.tube_sigma)
            parts.append(r["void_distance"] / settings.void_sigma)
            parts.append(r["pixels"])
        return np.concatenate(parts)

    def _solve(self, z: np.ndarray, c: np.ndarray, b: np.ndarray, initial: Solution | None) -> Solution | None:
        sol = self.shape.solve(z * self._sigma, c, b, initial)
        return sol if sol.converged and sol.stable else None

    def _levenberg_marquardt(self, data, z, base, c, b, gate, final, iterations=None, at_start=None):
        """Minimise the residuals over z (Levenberg-Marquardt with the forward-difference
        Jacobian of the round's start, kept while the steps are accepted: each further
        step costs one solve); returns (z, solution, Jacobian of the residuals at the
        solution, d positions / d z there (N+1, 3, p), the per-slice residual details at
        the solution). The Jacobian returned is the solution's only in the ``final`` round
        (the covariance's); an earlier round's is the last one it used, since the next
        round starts with its own. ``at_start``: the residuals and their details at the start, if
        already evaluated."""
        r0, details = at_start or self._residuals(data, base, z, gate)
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
        middles = self.voids.middles(sol, z)
        for i, d in enumerate(data):
            uv_nodes, offsets = project(d.plane, sol.positions)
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
                uv_middles, _ = project(d.plane, middles)
                void_res = np.concatenate([uv_middles[j] - target for j, target in targets.items()])
            else:
                void_res = np.zeros(0)
            parts.append(void_res / settings.void_sigma)
            pixels = self.voids.pixel_residuals(d, sol, z) if d.windows else np.zeros(0)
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
        starts = [(z, base, None)]
        if len(data) == 1:
            at_start = self._residuals(data, base, z, gate)
            starts = [(z, base, at_start)]
            start_cost = float(at_start[0] @ at_start[0])
            grid = self._grid_across(data, c, b, z, base, jac, shapes, start_cost)
            costs = [point[0] for point in grid]
            minima = [
                k for k in range(len(grid))
                if costs[k] <= min(costs[max(k - 1, 0)], costs[min(k + 1, len(grid) - 1)])
                and grid[k][2] is not base  # the start itself is the first start already
                and (costs[k] < start_cost or not self._refined)
            ]  # fmt: skip
            minima.sort(key=lambda k: costs[k])
            starts += [(grid[k][1], grid[k][2], None) for k in minima[: settings.max_starts - 1]]
        fits = []
        for z0, base0, evaluated in starts:
            try:
                fits.append(
                    self._levenberg_marquardt(data, z0, base0, c, b, gate, True, settings.pixel_iterations, evaluated)
                )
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

    # -- voids ----------------------------------------------------------------


class _Refusal(Exception):
    """An image set the tracker cannot track; the message is the reason."""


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
