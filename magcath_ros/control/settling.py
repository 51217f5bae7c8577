"""Settling: the measured tip against the target, frame by frame.

Counts the frames since the target was set, keeps the measured error vectors (target
minus measured tip) of the accepted frames, and says when the loop is settled: the mean
of the last ``settle_frames`` error vectors within ``settle_tolerance`` (the mean averages
the tracking noise out), and each of those frames within it plus the noise's 99th
percentile. The mean alone cancels for a tip that passes through the target (6 mm short,
then 2 mm beyond twice, is a mean of 0.7 mm); each frame's bound is what the noise allows
a tip within the tolerance. Once settled, both bounds use twice the tolerance.

With the measurement's covariance ``C`` (the feedback's ``use_covariance``), the test is
made only where the images measure: each error vector is projected onto the eigenvectors
of ``C`` whose standard deviation is at most the tolerance, ``e_m = V_m V_m^T e``. Along a
direction measured worse (one coronal slice: the out-of-plane y, inferred by the tracker's
model fit) the images cannot say whether the tip is within the tolerance, so the test does
not pretend to: ``unmeasured_sigma`` keeps the largest such standard deviation of the last
``settle_frames`` frames, and the status says "settled in the measured directions".

With a swing tolerance (the feedback's ``settle_swing``), each frame also carries the
largest swing that the controller's dynamic model predicts over the interval it covers
(its moving tip's distance from the equilibrium of the commands in force), and the loop
is settled only while the largest of the last ``settle_frames`` frames is within that
tolerance, the same before and after settling (the prediction is free of noise, so it needs
no hysteresis). An unknown swing (infinite) is never within it. No ROS; SI units.
"""

from __future__ import annotations

import math

import numpy as np

from magcath_ros.control.model_error import CHI2_3DOF_99


class Settling:
    """Frames since the target, the measured errors, and whether the loop is settled (module docstring)."""

    def __init__(self, tolerance: float, frames: int, tracking_noise: float, swing_tolerance: float = 0.0) -> None:
        self.tolerance = float(tolerance)
        self.frames = int(frames)
        self.tracking_noise = float(tracking_noise)
        self.swing_tolerance = float(swing_tolerance)  # m (0: the swing is not judged)
        self.target_time = -math.inf
        self.frames_since_target = 0
        self.settled = False
        self._counted_stamp = -math.inf
        self._errors: list[np.ndarray] = []
        self._unmeasured: list[float] = []  # m: per accepted frame, the largest sigma not judged (0: none)
        self._swings: list[float] = []  # m: per accepted frame, the largest predicted swing (0: not judged)

    def new_target(self, t: float) -> None:
        """A target from ``t`` (s): nothing measured against it yet."""
        self.target_time = float(t)
        self.frames_since_target = 0
        self._errors = []
        self._unmeasured = []
        self._swings = []
        self.settled = False

    def count(self, stamp: float) -> None:
        """An image taken at ``stamp`` (s), used or not: once per image since the target."""
        if stamp >= self.target_time and stamp > self._counted_stamp:
            self.frames_since_target += 1
            self._counted_stamp = stamp

    def add(
        self, error: np.ndarray, stamp: float, covariance: np.ndarray | None = None, swing: float | None = None
    ) -> None:
        """The measured error (m, target minus measured tip) of an accepted image taken at ``stamp``;
        with its ``covariance`` (m^2, 3x3), judged only along the directions it measures; ``swing``
        (m): the largest swing the model predicts since the frame before (``None``: not judged)."""
        if stamp < self.target_time:
            return
        unmeasured = 0.0
        if covariance is not None:
            variances, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
            measured = variances <= self.tolerance**2
            error = vectors[:, measured] @ (vectors[:, measured].T @ error)
            unmeasured = float(np.sqrt(np.max(variances[~measured]))) if not np.all(measured) else 0.0
        self._errors.append(error)
        self._unmeasured.append(unmeasured)
        self._swings.append(0.0 if swing is None else float(swing))
        mean = self.mean_error
        if mean is not None:
            tolerance = (2.0 if self.settled else 1.0) * self.tolerance
            farthest = float(np.max(np.linalg.norm(self._errors[-self.frames :], axis=1)))
            noise = math.sqrt(CHI2_3DOF_99) * self.tracking_noise
            self.settled = mean <= tolerance and farthest <= tolerance + noise and not self.swinging

    @property
    def predicted_swing(self) -> float:
        """m: the largest swing the model predicts over the last ``frames`` frames (0: none judged)."""
        return max(self._swings[-self.frames :], default=0.0)

    @property
    def swinging(self) -> bool:
        """Whether the swing is judged and the predicted one is beyond its tolerance."""
        return self.swing_tolerance > 0.0 and not self.predicted_swing <= self.swing_tolerance

    @property
    def unmeasured_sigma(self) -> float:
        """m: the largest standard deviation of the last ``frames`` measurements along a direction
        the test did not judge (0: every direction measured)."""
        return max(self._unmeasured[-self.frames :], default=0.0)

    @property
    def mean_error(self) -> float | None:
        """m: the norm of the mean of the last ``frames`` error vectors, ``None`` before that many."""
        if len(self._errors) < self.frames:
            return None
        return float(np.linalg.norm(np.mean(self._errors[-self.frames :], axis=0)))
