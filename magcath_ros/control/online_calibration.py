"""Online calibration: the controller's catheter refitted to the tips the loop measured at rest.

The nominal model misses the as-built catheter by millimetres: its modulus, a rest shape.
The paper fits two such things to its images, the modulus E and a "virtual" tip force for
the rest shape (``magcath fit`` does the same offline, on picked shapes). With the feedback's
``calibrate_online`` the loop fits them on its own measured tips, as the tracker's shape
model does (:mod:`magcath_ros.imaging.shape_model`: theta = (ln(E / E_nominal), force_x,
force_y), the force in N added to the nominal tip force, base frame):

* **Samples.** Each target at which the loop said settled gives one: the mean of the tips
  measured while it was settled there and of the currents in force at those images, with
  the field (a catheter at rest: on one that swings, with ``settle_swing``, once the swing
  the dynamic model predicts has died down). At most :data:`MAX_SAMPLES`, the newest.
* **The fit.** At each new target with a new sample since the last fit, Levenberg-Marquardt
  (:func:`magcath_ros.model.levenberg_marquardt.least_squares`) on

      sum_k (p_k - tip(I_k, B_k; theta))^T C_k^-1 (p_k - tip(I_k, B_k; theta))  +  |theta / s|^2,

  C_k the covariance of the sample's mean tip: the mean of its images' covariances over their
  count n_k, each the tracker's (the feedback's ``use_covariance``: one slice measures the
  direction out of its plane poorly, and the fit weighs it so) or sigma^2 I with sigma the
  tracking noise per axis; ``s`` the tracker's prior
  (:class:`~magcath_ros.imaging.shape_model.Prior`: E within about 20 %, the force within
  0.5 mN per axis), which keeps a direction the samples do not determine at the nominal.
  The Jacobian is by forward differences; each model is the nominal catheter with theta
  applied (:func:`calibrated`), solved warm from the sample's last equilibrium.
* **What it leaves.** A coil set's place, a rest curvature and what else theta cannot
  express remain model error, for the model-error filter, as before.

A fit whose solves do not converge, or that does not lower the cost, keeps the last
catheter, and :attr:`OnlineCalibration.message` says why. No ROS; SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magcath_ros.imaging.shape_model import Prior
from magcath_ros.model import Catheter, DeflectionModel, Solution
from magcath_ros.model.fit_parameters import with_parameters
from magcath_ros.model.levenberg_marquardt import least_squares

#: The newest samples (targets) a fit uses.
MAX_SAMPLES = 12
#: Forward-difference steps of (ln E, force_x N, force_y N).
DIFFERENCE_STEPS = np.array([1e-3, 1e-6, 1e-6])
#: m^2 added to each image's covariance, so that a singular one (a direction measured exactly) stays invertible.
MIN_VARIANCE = 1e-12
#: Bounds of theta: E within a factor e of the nominal, the force within 5 mN per axis.
LOWER, UPPER = np.array([-1.0, -5e-3, -5e-3]), np.array([1.0, 5e-3, 5e-3])


def calibrated(nominal: Catheter, theta: np.ndarray) -> Catheter:
    """The ``nominal`` catheter with theta = (ln(E / E_nominal), force_x, force_y) applied."""
    log_stiffness, force_x, force_y = (float(v) for v in theta)
    tip_force = np.asarray(nominal.tip_force) + np.array([force_x, force_y, 0.0])
    return with_parameters(nominal, nominal.tube.youngs_modulus * math.exp(log_stiffness), tip_force)


@dataclass
class Sample:
    """A target at which the loop was settled: the means (A, m) over ``frames`` images, in ``field`` (T)."""

    currents: np.ndarray
    field: np.ndarray
    tip: np.ndarray
    frames: int
    covariance: np.ndarray  # m^2 (3, 3): the mean tip's
    solution: Solution | None = None  # the last equilibrium solved for it (the warm start)

    def whitened(self, error: np.ndarray) -> np.ndarray:
        """``error`` (m) in units of the mean tip's uncertainty: L^-1 e with C = L L^T."""
        return np.linalg.solve(np.linalg.cholesky(self.covariance), error)


class OnlineCalibration:
    """The samples, the fitted theta and the calibrated model (module docstring)."""

    def __init__(self, nominal: DeflectionModel, tracking_noise: float, prior: Prior | None = None) -> None:
        self.nominal = nominal
        self.tracking_noise = float(tracking_noise)
        self.prior_sigma = (prior or Prior()).sigma(0)[:3]
        self.theta = np.zeros(3)
        self.samples: list[Sample] = []
        self.fits = 0
        self.message = "not calibrated: no settled target yet"
        self._pending: list[tuple[np.ndarray, ...]] = []  # this target's (currents, field, tip, covariance)
        self._fresh = False  # a sample since the last fit
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # the last kept (theta, residuals)

    # -- samples ------------------------------------------------------------------

    def add(
        self, currents: np.ndarray, field: np.ndarray, tip: np.ndarray, covariance: np.ndarray | None = None
    ) -> None:
        """One image while the loop is settled at the current target: the currents in force (A), the field (T),
        the measured tip (m) and its covariance (m^2, 3x3; ``None``: the tracking noise, isotropic)."""
        if covariance is None:
            covariance = self.tracking_noise**2 * np.eye(3)
        covariance = np.array(covariance, dtype=float) + MIN_VARIANCE * np.eye(3)
        image = (np.array(currents, dtype=float), np.array(field, dtype=float), np.array(tip, dtype=float),
                 covariance)  # fmt: skip
        self._pending.append(image)

    def discard(self) -> None:
        """The images since the last :meth:`close` do not show the catheter at rest (it left settled)."""
        self._pending = []

    def close(self) -> None:
        """The target is over: its settled images, if any, become one sample (all in one field)."""
        pending, self._pending = self._pending, []
        if not pending or any(not np.array_equal(image[1], pending[0][1]) for image in pending):
            return
        currents, _, tips, covariances = (np.array(part) for part in zip(*pending, strict=True))
        n = len(pending)
        self.samples.append(Sample(currents.mean(axis=0), pending[0][1], tips.mean(axis=0), n,
                                   covariances.mean(axis=0) / n))  # fmt: skip
        del self.samples[:-MAX_SAMPLES]
        self._fresh = True
        self._last = None  # other samples: other residuals

    # -- the fit --------------------------------------------------------------------

    def model(self, theta: np.ndarray) -> DeflectionModel:
        """The nominal model's discretisation and solver for the catheter under ``theta``."""
        nominal = self.nominal
        return DeflectionModel(calibrated(nominal.catheter, theta), nominal.segments, nominal.scheme,
                               rtol=nominal.rtol, max_iterations=nominal.max_iterations)  # fmt: skip

    def _residuals(self, theta: np.ndarray, keep: bool = True) -> np.ndarray:
        """(3 K + 3,): each sample's tip error in units of its mean's noise, then theta in units of the prior.
        With ``keep`` the equilibria become the samples' warm starts and the residuals are kept for
        :meth:`_jacobian` (the fit asks for the Jacobian where it last asked for the residuals)."""
        if keep and self._last is not None and np.array_equal(self._last[0], theta):
            return self._last[1].copy()
        model, out = self.model(theta), []
        for sample in self.samples:
            solution = model.solve(sample.currents, sample.field, initial=sample.solution, enforce_limits=False)
            if not solution.converged:
                raise RuntimeError(f"the model under theta {theta.tolist()} does not solve: {solution.message}")
            if keep:
                sample.solution = solution
            out.append(sample.whitened(sample.tip - solution.tip_position))
        residuals = np.concatenate([*out, theta / self.prior_sigma])
        if keep:
            self._last = (theta.copy(), residuals.copy())
        return residuals

    def _jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Forward differences from ``theta``, each shifted model solved warm from theta's equilibria."""
        base = self._residuals(theta)
        columns = []
        for j, h in enumerate(DIFFERENCE_STEPS):
            shifted = theta.copy()
            shifted[j] += h
            columns.append((self._residuals(shifted, keep=False) - base) / h)
        return np.column_stack(columns)

    def refit(self) -> DeflectionModel | None:
        """Fit theta to the samples if a new one came since the last fit: the calibrated model, or
        ``None`` (nothing new, or a fit that failed: :attr:`message` says which)."""
        if not self._fresh:
            return None
        self._fresh = False
        try:
            start = self.theta.copy()
            cost = 0.5 * float(np.sum(self._residuals(start) ** 2))
            result = least_squares(self._residuals, self._jacobian, start, LOWER, UPPER, max_evaluations=20)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
            self.message = f"the calibration failed ({exc}): the last catheter stays"
            return None
        if not (np.all(np.isfinite(result.x)) and result.cost <= cost):
            self.message = f"the calibration did not lower its cost ({result.message}): the last catheter stays"
            return None
        self.theta = result.x
        self.fits += 1
        frames = sum(s.frames for s in self.samples)
        e, fx, fy = self.theta
        self.message = (
            f"calibrated on {len(self.samples)} settled targets ({frames} images): E x {math.exp(e):.3f}, "
            f"rest tip force [{1e3 * fx:.3f}, {1e3 * fy:.3f}] mN; rms {self._rms(result.r):.2f} mm"
        )
        return self.model(self.theta)

    def _rms(self, r: np.ndarray) -> float:
        """mm: the samples' tip errors (not the prior's part) at the fit, in length."""
        errors = [np.linalg.cholesky(s.covariance) @ r[3 * k : 3 * k + 3] for k, s in enumerate(self.samples)]
        return 1e3 * float(np.sqrt(np.mean(np.square(errors))))
