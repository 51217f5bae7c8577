"""The tracked tip's covariance (the tracker's module docstring, step 4; no ROS): the fit's
Gauss-Newton covariance of the shape's parameters, what each slab says of them, carried to
the tip by its sensitivity, plus the tip's second-order spread and the model's own error."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from magcath_ros.imaging.slice_data import SliceData, project
from magcath_ros.imaging.tracker_settings import TrackerSettings
from magcath_ros.imaging.voids import Voids
from magcath_ros.model import Solution

#: The posterior variance (in units of the prior's) above which a direction of the parameters
#: gets the tip's second-order spread (:meth:`TipUncertainty.curvature`): about what the data leave
#: of a parameter they hardly measure.
CURVED_VARIANCE = 0.2

#: The shape of parameters ``z`` (prior units) under currents ``c`` (A) in field ``b`` (T), warm-started
#: from a solution (or ``None``): ``None`` where it does not solve to a stable equilibrium.
Solve = Callable[[np.ndarray, np.ndarray, np.ndarray, Solution | None], Solution | None]


class TipUncertainty:
    """The tip's covariance of a fit with ``settings``: ``voids`` say where the coil sets' voids
    are, ``solve`` solves the shape of given parameters, ``tube_radius`` (m) the tube's."""

    def __init__(self, settings: TrackerSettings, voids: Voids, solve: Solve, tube_radius: float) -> None:
        self.settings, self.voids, self._solve, self._tube_radius = settings, voids, solve, tube_radius

    def covariance(self, data, c, b, z, base, jac, shapes, data_residuals, radii) -> np.ndarray:
        """(3, 3) m^2: the tip's covariance. The Gauss-Newton inverse of the data and the prior, in
        units of the prior's sigma, the data's part scaled by their residual when it exceeds their
        sigma, the slab's information, carried to the tip by its sensitivity; plus its second-order
        spread (:meth:`curvature`) and the model's own error."""
        p = len(z)
        data_jac = jac[:-p]
        scale = self.noise_scale(data_residuals, p)
        cov_z = np.linalg.inv(
            data_jac.T @ data_jac / scale + np.eye(p) + self.slab_information(data, base, shapes, z, radii)
        )
        tips = shapes[-1]
        return tips @ cov_z @ tips.T + self.curvature(z, c, b, base, cov_z) + self.settings.model_sigma**2 * np.eye(3)

    @staticmethod
    def no_narrower_across(tip_cov: np.ndarray, normal: np.ndarray, floor: float) -> np.ndarray:
        """``tip_cov`` (m^2) with its variance along ``normal`` at least ``floor`` (m^2, the features'
        fit's): across the plane the pixels' likelihood is flat in places or has another basin, where
        their local curvature claims too much (the tracker's module docstring, step 5)."""
        across = float(normal @ tip_cov @ normal)
        return tip_cov + max(0.0, floor - across) * np.outer(normal, normal)

    def noise_scale(self, data_residuals: np.ndarray, parameters: int) -> float:
        """The factor on the assumed feature noises' variance in the covariance: the data residuals'
        reduced chi-square where it exceeds 1 (the features scatter more than assumed), else 1 (the
        noises set beforehand stand; ``bench/tracking_trials.py`` tries the reduced chi-square both ways)."""
        dof = max(1, len(data_residuals) - parameters)
        return max(1.0, float(data_residuals @ data_residuals) / dof)

    def curvature(self, z: np.ndarray, c: np.ndarray, b: np.ndarray, sol: Solution, cov_z: np.ndarray) -> np.ndarray:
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

    def slab_information(
        self, data: list[SliceData], sol: Solution, shapes: np.ndarray, z: np.ndarray, radii: np.ndarray
    ) -> np.ndarray:
        """(p, p): what each slice's slab says of the parameters (the tracker's module docstring, step 4):
        the most distal centreline node with tube pixels near it is inside the slab. A node
        within reach of an energised coil set's void (its radius, ``radii``, plus the void's
        margin and ``tube_reach``) does not count: the void's dephasing darkens pixels beyond
        its mask whether or not the tube is in the slab there, so such pixels do not show it."""
        info = np.zeros((shapes.shape[2], shapes.shape[2]))
        near_void = self.near_void(data, sol, z, radii)
        for d in data:
            half = d.plane.thickness / 2.0 + self._tube_radius
            uv_nodes, offsets = project(d.plane, sol.positions)
            inside = np.flatnonzero((np.abs(offsets) < half) & ~near_void)
            if len(inside) == 0 or len(d.tube_uv) == 0:
                continue
            seen = inside[self.shows_tube(d, uv_nodes[inside])]
            if len(seen):
                g = d.plane.normal @ shapes[seen[-1]]  # d offset / d z of the most distal one
                info += np.outer(g, g) / slab_variance(half, g, d.plane.normal, shapes, inside, seen[-1])
        return info

    def near_void(self, data: list[SliceData], sol: Solution, z: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(N+1,) bool: the centreline nodes within reach of an energised coil set's void (its radius,
        ``radii``, plus the void's margin and ``tube_reach``), where dark pixels do not show the tube."""
        settings = self.settings
        pixel = max(max(d.plane.pixel_spacing) for d in data)
        reach = np.where(radii >= pixel, radii + settings.features.void_margin + settings.tube_reach, 0.0)
        to_sets = np.linalg.norm(sol.positions[:, None, :] - self.voids.middles(sol, z)[None, :, :], axis=2)
        return np.any(to_sets < reach[None, :], axis=1)

    def shows_tube(self, d: SliceData, uv_nodes: np.ndarray) -> np.ndarray:
        """(K,) bool: which of the nodes projected at ``uv_nodes`` (K, 2) m have at least ``slab_pixels``
        of ``d``'s tube pixels within ``tube_reach`` of them."""
        if len(d.tube_uv) == 0:
            return np.zeros(len(uv_nodes), dtype=bool)
        gaps = np.linalg.norm(d.tube_uv[None, :, :] - uv_nodes[:, None, :], axis=2)  # nodes x pixels
        return np.count_nonzero(gaps < self.settings.tube_reach, axis=1) >= self.settings.slab_pixels


def slab_variance(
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
