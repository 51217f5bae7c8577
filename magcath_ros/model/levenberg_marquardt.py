"""A small bounded Levenberg-Marquardt least-squares solver for the fit.

The fit has few parameters (n of order 10) and many residuals (m of order 1000), and
each residual evaluation solves the model dozens of times. The step solves the n x n
normal equations (J^T J + lambda D) d = -J^T r with Marquardt's scaling D = diag(J^T J)
(so the step does not depend on the parameters' units); a step is accepted if it lowers
the cost, and lambda then shrinks by the gain ratio's verdict, else it grows and the step
is tried again. Bounds are kept by clipping each step into them (projected steps): they
are safety limits of the physical parameters, and a parameter that ends on one is
flagged by the fit. It stops when the next step is shorter than ``precision`` standard
deviations of the parameters: its predicted cost reduction, d^T J^T J d / 2, below
``precision^2`` s^2 / 2 with s^2 = |r|^2 / (m - n) the residual variance (or when it moves
no parameter by more than ``tolerance`` of itself), or after ``max_evaluations``
residual evaluations. A large residual (a model that misses the data) makes the
Gauss-Newton steps converge only linearly; the precision rule stops them once the
parameters are settled to a small fraction of their uncertainty.

It replaces :func:`scipy.optimize.least_squares` here, whose import alone took 0.5 s of
each ``magcath fit`` run and whose trust-region step takes an SVD of the m x n Jacobian
per iteration (milliseconds in a threaded BLAS, next to microseconds for the n x n
system).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LeastSquaresResult:
    """The solution ``x`` with its residuals ``r`` and Jacobian ``J`` there."""

    x: np.ndarray
    r: np.ndarray
    J: np.ndarray
    cost: float  # |r|^2 / 2
    evaluations: int
    success: bool
    message: str


def least_squares(
    residuals: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    precision: float = 0.01,
    tolerance: float = 1e-10,
    max_evaluations: int = 100,
) -> LeastSquaresResult:
    """Minimise |residuals(x)|^2 / 2 over lower <= x <= upper from ``x0`` (module docstring)."""
    x = np.clip(np.asarray(x0, dtype=float), lower, upper)
    r = residuals(x)
    evaluations = 1
    J = jacobian(x)
    cost = 0.5 * float(r @ r)
    lam = 1e-3  # relative to diag(J^T J)
    while evaluations < max_evaluations:
        A, g = J.T @ J, J.T @ r
        scale = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
        step = np.linalg.solve(A + lam * np.diag(scale), -g)
        x_new = np.clip(x + step, lower, upper)
        step = x_new - x
        predicted = -(g @ step + 0.5 * step @ A @ step)
        if predicted <= precision**2 * cost / max(len(r) - len(x), 1) or np.all(
            np.abs(step) <= tolerance * (np.abs(x) + tolerance)
        ):
            return LeastSquaresResult(x, r, J, cost, evaluations, True, "converged: the next step is below precision")
        r_new = residuals(x_new)
        evaluations += 1
        cost_new = 0.5 * float(r_new @ r_new)
        if np.isfinite(cost_new) and cost_new < cost:
            gain = (cost - cost_new) / predicted
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            x, r, cost = x_new, r_new, cost_new
            J = jacobian(x)
        else:
            lam *= 4.0
    return LeastSquaresResult(
        x, r, J, cost, evaluations, False, f"not converged within {max_evaluations} residual evaluations"
    )
