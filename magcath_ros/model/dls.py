"""Bounded damped least squares in a trust region of current space (Liu et al.,
IEEE/ASME TMech 2017, inverted with bounds and a trust region).

Each step solves the bounded linear least-squares problem

    min_d  |J d + r|^2 + mu^2 |i + d - i_ref|^2 + lambda^2 |d|^2
    s.t.   -i_max <= i + d <= i_max,   |d|_inf <= Delta

as the bounded quadratic program of :mod:`magcath_ros.model.boxqp`, so the
currents never leave their limits. ``lambda`` is the DLS damping (a small
multiple of |J|), ``Delta`` a trust radius (A) grown and shrunk by the gain
ratio of actual to predicted decrease: near the straight catheter only the
axial coils act linearly, and an undamped step in the side coils would
overshoot far. ``mu`` is a small regularisation towards the reference
currents ``i_ref``: the catheter has six coils and the tip three (or five,
with a direction) degrees of freedom, and in the null space of J this term
alone acts, so that among the currents that reach the target the iteration
prefers the ones nearest the reference. Its bias on the tip is of order
mu^2 |i - i_ref| / sigma_min(J); when the iteration stalls outside the
tolerance, ``mu`` is cut (down to zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from magcath_ros.model.boxqp import bounded_quadratic
from magcath_ros.model.tip_objective import Point, TipObjective

# The regularisation weights tried, m/A: each stage cuts mu when the iteration stalls.
MU_STAGES = (1e-4, 1e-6, 0.0)
# A solve stops as out of reach when the tip error fell by less than this
# fraction in the last STALL_ITERATIONS iterations.
STALL_ITERATIONS = 8
STALL_GAIN = 0.01
# A predicted decrease of the cost below this fraction of it is stationary: the
# nearest tip the linearised model reaches.
STATIONARY_DECREASE = 1e-3


@dataclass(frozen=True)
class DampedLeastSquares:
    """The iteration's settings: ``max_currents`` (A) the limits; ``damping`` lambda
    relative to |J|; ``initial_radius`` and ``max_step`` (A) the first and the
    largest trust radius; ``current_tolerance`` (A) the step below which the
    iteration counts as stationary (scaled by 1e-2); ``tolerance`` (m) the tip
    error below which no progress counts as progress."""

    max_currents: np.ndarray
    damping: float
    initial_radius: float
    max_step: float
    current_tolerance: float
    tolerance: float

    def iterate(self, point: Point, ref: np.ndarray, objective: TipObjective, budget: int) -> tuple[Point, int, str]:
        """Iterate from ``point`` towards ``objective``'s target: (last point, iterations, reason)."""
        stage = 0
        point.cost = cost(point, ref, MU_STAGES[stage])
        radius = self.initial_radius
        iterations = 0
        history = [point.position_error]  # after each iteration
        while True:
            mu = MU_STAGES[stage]
            if objective.reached(point):
                # Stop on target: polishing the null space all the way to the
                # exact minimum-norm currents moves the catheter far along its
                # multistable equilibria for little gain; the regularisation
                # has already pulled the currents towards the reference.
                return point, iterations, "within tolerance"
            if iterations >= budget:
                return point, iterations, f"iteration limit ({budget}) reached"
            if len(history) > STALL_ITERATIONS and (
                history[-STALL_ITERATIONS - 1] - history[-1] < max(STALL_GAIN * history[-1], 0.1 * self.tolerance)
            ):
                # Out of reach: the tip has stopped approaching the target while
                # the currents slide along their limits.
                return point, iterations, f"no progress in {STALL_ITERATIONS} iterations"
            step = self.step(point, ref, mu, radius)
            size = float(np.max(np.abs(step)))
            predicted = point.cost - model_cost(point, step, ref, mu)
            # The trust region's box lies inside the full step's, so the full step
            # predicts at least this decrease: only a small one needs the check.
            small = predicted < STATIONARY_DECREASE * point.cost
            if size <= 1e-2 * self.current_tolerance or (small and self.stationary(point, ref, mu)):
                # Stationary for this mu: cut the regularisation, which may
                # hold the tip off the target; else the target is out of reach.
                if stage + 1 < len(MU_STAGES):
                    stage += 1
                    point.cost = cost(point, ref, MU_STAGES[stage])
                    continue
                return point, iterations, "no descent direction within the current limits"
            iterations += 1
            trial = objective.evaluate(
                np.clip(point.currents + step, -self.max_currents, self.max_currents),
                point.solution,
                point.hops + 1,
                trial=True,
            )
            if trial is not None:
                trial.cost = cost(trial, ref, mu)
            if trial is not None and (trial.stable or not point.stable) and trial.cost < point.cost:
                rho = (point.cost - trial.cost) / max(predicted, 1e-300)
                if rho > 0.75 and size >= 0.9 * radius:
                    radius = min(2.0 * radius, self.max_step)
                elif rho < 0.25:
                    radius = 0.5 * size
                point = trial
            else:
                # No forward solution, an unstable one, or no decrease: shrink.
                radius = 0.25 * size
                if radius <= 1e-2 * self.current_tolerance:
                    # The trust-region test: no step, however short, realised the model's decrease.
                    return point, iterations, f"trust region below {radius:.2g} A without a decrease"
            history.append(point.position_error)

    def stationary(self, point: Point, ref: np.ndarray, mu: float) -> bool:
        """Whether even the largest step the limits allow is predicted to lower the cost by
        less than 0.1 %: the nearest point the linearised tip can reach."""
        full = self.step(point, ref, mu, self.max_step)
        return point.cost - model_cost(point, full, ref, mu) < STATIONARY_DECREASE * point.cost

    def predicted_gain(self, point: Point, ref: np.ndarray) -> float:
        """How much nearer (m, in the residual's norm: the tip distance without a target
        direction) the linearised model puts the best step the current limits allow from
        ``point``, without trust radius or regularisation; 0 at a first-order stationary
        point of the bounded problem."""
        full = bounded_damped_step(
            point.jacobian, point.residual, point.currents, ref, self.max_currents, self.damping, 0.0
        )
        predicted = point.residual + point.jacobian @ full
        return max(float(np.linalg.norm(point.residual)) - float(np.linalg.norm(predicted)), 0.0)

    def step(self, point: Point, ref: np.ndarray, mu: float, radius: float) -> np.ndarray:
        """The bounded damped least squares step (A), within the limits and the trust radius."""
        return bounded_damped_step(
            point.jacobian, point.residual, point.currents, ref, self.max_currents, self.damping, mu, radius
        )


def bounded_damped_step(
    jacobian: np.ndarray,
    residual: np.ndarray,
    currents: np.ndarray,
    ref: np.ndarray,
    max_currents: np.ndarray,
    damping: float,
    mu: float,
    radius: float = math.inf,
) -> np.ndarray:
    """The step d (A) of the module docstring's problem: argmin |J d + r|^2 + mu^2 |i + d - i_ref|^2
    + (damping |J|)^2 |d|^2 within the current limits and the trust radius (``residual`` r = tip
    minus target, ``damping`` relative to |J|, Frobenius; ``mu`` absolute)."""
    flat = jacobian.ravel()
    scaled = damping * max(math.sqrt(float(flat @ flat)), 1e-12)  # |J|, Frobenius
    Q = jacobian.T @ jacobian
    Q.flat[:: Q.shape[0] + 1] += scaled**2 + mu**2
    c = jacobian.T @ residual - mu**2 * (ref - currents)
    # Floating point can put a current a hair beyond its limit after clipping.
    lower = np.maximum(np.minimum(-max_currents - currents, 0.0), -radius)
    upper = np.minimum(np.maximum(max_currents - currents, 0.0), radius)
    return np.minimum(np.maximum(bounded_quadratic(Q, c, lower, upper), lower), upper)


def cost(point: Point, ref: np.ndarray, mu: float) -> float:
    """|r|^2 + mu^2 |i - i_ref|^2 at ``point``."""
    return float(point.residual @ point.residual + mu**2 * np.sum((point.currents - ref) ** 2))


def model_cost(point: Point, step: np.ndarray, ref: np.ndarray, mu: float) -> float:
    """The cost the linear model predicts after ``step``."""
    r = point.residual + point.jacobian @ step
    return float(r @ r + mu**2 * np.sum((point.currents + step - ref) ** 2))
