"""The model-error filter: a Kalman estimate of where the model puts the tip wrong.

The model error ``d`` (m, base frame) is the measured tip minus the model's prediction
for the currents in force at the image time (:mod:`.history`). The filter estimates it
at the command's destination (the model's tip for the desired currents), isotropic, so
one variance. The model error is a smooth field over the tip's workspace, of typical size
``model_error`` and correlation length ``model_error_length`` (a squared-exponential
correlation ``rho(s) = exp(-s^2 / 2 l^2)``): when the destination moves by ``s`` the
estimate relaxes towards the running mean of all estimates by ``1 - rho(s)`` and its
variance towards ``model_error^2``; it drifts by ``model_error_drift`` per frame; an image
taken at a distance ``a`` from the destination (during a ramp) counts with the extra noise
``(1 - rho(a)^2) model_error^2`` on top of ``tracking_noise^2``. An innovation larger than
the filter expects (beyond its 99th percentile) widens the prior. The gain is capped at
``max_gain``, except for the first frame at a destination far from every frame so far
(then up to 1: the image is all the filter knows there). The estimate is bounded by
``max_offset``: no model error is larger.

Weighted by the measurement's covariance (:meth:`ModelErrorFilter.update_weighted`, the
feedback's ``use_covariance``, off by default): the tracker's covariance ``C`` (m^2, 3x3)
replaces ``tracking_noise^2 I``, and the filter keeps a covariance ``P`` (3x3) in place of
the one variance, so that each direction is weighed by what the image measures in it::

    P- = rho^2 P + ((1 - rho^2) model_error^2 + model_error_drift^2) I
    N  = C + (1 - rho(a)^2) model_error^2 I
    K  = P- (P- + N)^-1,      d += K y,      P = (I - K) P- (I - K)^T + K N K^T (Joseph)

A direction the images do not measure (a large variance of ``C``) gets a gain near 0: its
estimate stays what it was, and the noise of the tracker's guess there does not move the
correction. The gate on the innovation is ``y^T (P- + N)^-1 y / 3``; the gain's eigenvalues
(real, in [0, 1): ``K`` is similar to a symmetric matrix) are capped at ``max_gain``, or at
1 along an eigenvector along which the prior is fresh (``v^T P- v >= model_error^2 / 2``).
``gain`` is then the largest eigenvalue. No ROS; SI units.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

#: Weight of each new estimate in their running mean over the workspace (the prior far from any frame).
MEAN_OFFSET_RATE = 0.02

#: The 99th percentile of chi-square with 3 degrees of freedom: |noise|^2 / tracking_noise^2 of one
#: frame lies below it on 99 % of the frames.
CHI2_3DOF_99 = 11.34

#: Normalised innovation (|y|^2 / 3 of its expected variance) above which the filter widens its prior:
#: the 99th percentile over 3, so that a filter whose model holds widens on 1 % of the frames (at the
#: 89th percentile a settled loop chased the tracking noise).
INNOVATION_GATE = CHI2_3DOF_99 / 3.0


class FilterSettings(Protocol):
    """The settings the filter reads (:class:`~.feedback.FeedbackConfig` has them)."""

    tracking_noise: float
    model_error: float
    model_error_length: float
    model_error_drift: float
    max_gain: float
    max_offset: float


class ModelErrorFilter:
    """The estimate ``offset`` (m, 3) of the model error, its variance and its gain (module docstring)."""

    def __init__(self, settings: FilterSettings) -> None:
        self.settings = settings
        self.gain = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget every frame (the catheter was on another equilibrium): the prior alone."""
        self.offset = np.zeros(3)
        self.mean_offset = np.zeros(3)  # m: the running mean of the estimates over the workspace
        self.variance = self.settings.model_error**2
        self.covariance = self.variance * np.eye(3)  # m^2: P of update_weighted
        self._last_destination: np.ndarray | None = None

    def rebase(self, change: np.ndarray) -> None:
        """The model's predictions moved by ``-change`` (m; another model): the estimate and the running
        mean move by ``change``, so that prediction plus estimate stays where it was."""
        self.offset = self.offset + change
        self.mean_offset = self.mean_offset + change

    def correlation(self, distance: float) -> float:
        """``rho(s)``: how much of the model error at one tip remains ``distance`` (m) away."""
        return math.exp(-0.5 * (distance / self.settings.model_error_length) ** 2)

    def _relax(self, innovation: np.ndarray, destination: np.ndarray) -> tuple[np.ndarray, float]:
        """Relax the estimate for the destination's move; the innovation against it and ``rho``."""
        moved = 0.0 if self._last_destination is None else float(np.linalg.norm(destination - self._last_destination))
        self._last_destination = destination.copy()
        rho = self.correlation(moved)
        relaxed = rho * self.offset + (1.0 - rho) * self.mean_offset
        innovation = innovation - (relaxed - self.offset)  # measured against the relaxed estimate
        self.offset = relaxed
        return innovation, rho

    def _apply(self, step: np.ndarray) -> bool:
        """Add ``step`` (m) to the estimate within ``max_offset``; whether it hit the bound."""
        offset = self.offset + step
        size = float(np.linalg.norm(offset))
        limited = size > self.settings.max_offset
        self.offset = offset * (self.settings.max_offset / size) if limited else offset
        self.mean_offset += MEAN_OFFSET_RATE * (self.offset - self.mean_offset)
        return limited

    def update(self, innovation: np.ndarray, predicted: np.ndarray, destination: np.ndarray) -> bool:
        """One update with ``innovation`` (m: measured minus predicted plus ``offset``) of an image
        whose predicted tip is ``predicted``, the command heading for ``destination`` (m).
        Returns whether the estimate hit ``max_offset`` (it is then held at the bound)."""
        settings = self.settings
        innovation, rho = self._relax(innovation, destination)
        scale = settings.model_error**2
        prior = rho**2 * self.variance + (1.0 - rho**2) * scale + settings.model_error_drift**2
        away = self.correlation(float(np.linalg.norm(predicted - destination)))
        noise = settings.tracking_noise**2 + (1.0 - away**2) * scale
        if prior + noise <= 0.0:
            self.gain = settings.max_gain
        else:
            # An innovation larger than the filter expects means the model error moved (the
            # loop itself moves the catheter, and the error depends on the shape): widen the prior.
            surprise = float(innovation @ innovation) / (3.0 * (prior + noise))
            if surprise > INNOVATION_GATE:
                prior *= surprise / INNOVATION_GATE
            fresh = prior >= 0.5 * scale  # the destination is far from every frame so far
            self.gain = min(prior / (prior + noise), 1.0 if fresh else settings.max_gain)
        self.variance = (1.0 - self.gain) ** 2 * prior + self.gain**2 * noise  # Joseph form: any gain
        return self._apply(self.gain * innovation)

    def update_weighted(
        self, innovation: np.ndarray, predicted: np.ndarray, destination: np.ndarray, covariance: np.ndarray
    ) -> bool:
        """:meth:`update` with the measurement's ``covariance`` (m^2, 3x3) in place of
        ``tracking_noise``: the gain per direction (module docstring). Returns whether the
        estimate hit ``max_offset``."""
        settings = self.settings
        innovation, rho = self._relax(innovation, destination)
        scale = settings.model_error**2
        identity = np.eye(3)
        prior = rho**2 * self.covariance + ((1.0 - rho**2) * scale + settings.model_error_drift**2) * identity
        away = self.correlation(float(np.linalg.norm(predicted - destination)))
        covariance = np.asarray(covariance, dtype=float)
        noise = 0.5 * (covariance + covariance.T) + (1.0 - away**2) * scale * identity
        surprise = float(innovation @ np.linalg.solve(prior + noise, innovation)) / 3.0
        if surprise > INNOVATION_GATE:
            prior = prior * (surprise / INNOVATION_GATE)
        gain = prior @ np.linalg.inv(prior + noise)
        values, vectors = np.linalg.eig(gain)
        values, vectors = values.real, vectors.real
        fresh = np.einsum("ij,ik,kj->j", vectors, prior, vectors) / np.einsum("ij,ij->j", vectors, vectors)
        capped = np.minimum(values, np.where(fresh >= 0.5 * scale, 1.0, settings.max_gain))
        if np.any(capped < values):
            gain = vectors @ np.diag(capped) @ np.linalg.inv(vectors)
        self.gain = float(np.max(capped))
        rest = identity - gain
        self.covariance = rest @ prior @ rest.T + gain @ noise @ gain.T  # Joseph form: any gain
        self.covariance = 0.5 * (self.covariance + self.covariance.T)
        self.variance = float(np.trace(self.covariance)) / 3.0
        return self._apply(gain @ innovation)
