"""A small convex quadratic program with bounds on every variable, compiled.

    min_x  x^T Q x / 2 + c^T x   subject to   lower <= x <= upper,

with Q symmetric positive definite (n of a few: one variable per coil). The
inverse's bounded damped least squares step is one: Q = J^T J + (lambda^2 +
mu^2) I. Solved by a primal active-set method (Nocedal and Wright, Numerical
Optimization, Algorithm 16.3, for bound constraints): from a feasible point,
solve for the free variables with the others held at their bounds; step to the
first bound in the way and hold it, or, at the subproblem's minimum, release
the held variable whose multiplier has the wrong sign. Finite for strictly
convex Q; each subproblem is a Cholesky solve of at most n x n.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _solve_free(Q: np.ndarray, c: np.ndarray, x: np.ndarray, held: np.ndarray, out: np.ndarray) -> bool:
    """out = x with the free variables at the minimum over them (held ones fixed);
    False if Q restricted to the free variables is not positive definite."""
    n = len(x)
    free = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        out[i] = x[i]
        if not held[i]:
            free[m] = i
            m += 1
    if m == 0:
        return True
    chol = np.zeros((m, m))
    rhs = np.empty(m)
    for a in range(m):
        i = free[a]
        total = -c[i]
        for j in range(n):
            if held[j]:
                total -= Q[i, j] * x[j]
        rhs[a] = total
    # Cholesky Q_FF = G G^T, then forward and back substitution.
    for a in range(m):
        for b in range(a + 1):
            total = Q[free[a], free[b]]
            for k in range(b):
                total -= chol[a, k] * chol[b, k]
            if a == b:
                if not total > 0.0:
                    return False
                chol[a, a] = np.sqrt(total)
            else:
                chol[a, b] = total / chol[b, b]
    for a in range(m):
        total = rhs[a]
        for k in range(a):
            total -= chol[a, k] * rhs[k]
        rhs[a] = total / chol[a, a]
    for a in range(m - 1, -1, -1):
        total = rhs[a]
        for k in range(a + 1, m):
            total -= chol[k, a] * rhs[k]
        rhs[a] = total / chol[a, a]
    for a in range(m):
        out[free[a]] = rhs[a]
    return True


@njit(cache=True)
def bounded_quadratic(Q: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The minimiser of x^T Q x / 2 + c^T x on the box [lower, upper] (lower <= upper).

    Starts from the point of the box nearest 0. Returns the best feasible point
    found if Q is not positive definite on some free set (it is, for the
    damped least squares step).
    """
    n = len(c)
    x = np.empty(n)
    held = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        x[i] = min(max(0.0, lower[i]), upper[i])
        held[i] = lower[i] == upper[i]
    trial = np.empty(n)
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(c[i]))
        for j in range(n):
            scale = max(scale, abs(Q[i, j]) * max(abs(lower[j]), abs(upper[j])))
    tolerance = 1e-13 * scale
    for _ in range(10 * n + 10):
        if not _solve_free(Q, c, x, held, trial):
            return x
        # The largest step towards the subproblem's minimum that stays in the box.
        alpha, blocking = 1.0, -1
        for i in range(n):
            if held[i]:
                continue
            if trial[i] > upper[i] and trial[i] > x[i]:
                step = (upper[i] - x[i]) / (trial[i] - x[i])
            elif trial[i] < lower[i] and trial[i] < x[i]:
                step = (lower[i] - x[i]) / (trial[i] - x[i])
            else:
                continue
            if step < alpha:
                alpha, blocking = step, i
        if blocking >= 0:
            for i in range(n):
                if not held[i]:
                    x[i] += alpha * (trial[i] - x[i])
            x[blocking] = upper[blocking] if trial[blocking] > upper[blocking] else lower[blocking]
            held[blocking] = True
            continue
        for i in range(n):
            x[i] = trial[i]
        # At the subproblem's minimum: release the held variable that most wants to move inwards.
        worst, release = tolerance, -1
        for i in range(n):
            if not held[i] or lower[i] == upper[i]:
                continue
            gradient = c[i]
            for j in range(n):
                gradient += Q[i, j] * x[j]
            inward = -gradient if x[i] <= lower[i] else gradient  # > 0: moving inwards lowers the cost
            if inward > worst:
                worst, release = inward, i
        if release < 0:
            return x
        held[release] = False
    return x
