"""The compiled kernels' linear algebra against independent dense computations (issue 9).

The physics of the kernels is checked against closed forms and an independent
balance in ``test_model.py`` and the stress suite; here the O(N) block solve,
its determinant sign and the bounded quadratic program of the inverse step.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.model import SCHEMES, DeflectionModel, load_catheter
from magcath_ros.model.boxqp import bounded_quadratic
from magcath_ros.model.inverse_seeds import low_discrepancy

PROTOTYPE = Path(__file__).resolve().parent.parent / "msg_config" / "prototype.yaml"


@pytest.mark.parametrize("scheme", SCHEMES)
def test_block_solve_and_determinant_sign_match_dense_linear_algebra(scheme: str) -> None:
    """At random angles and loads, stable or not, the sweep solves J x = b as a dense
    LU does, and the sign of prod det S_k is the sign of det J."""
    model = DeflectionModel(load_catheter(PROTOTYPE), 9, scheme)
    rng = np.random.default_rng(3)
    signs = set()
    for _ in range(40):
        theta = rng.normal(scale=0.5, size=(9, 3))
        loads = model.loads(rng.uniform(-0.4, 0.4, 6), rng.normal(scale=3.0, size=3), rng.uniform(0.0, 2.0))
        jacobian = model.equilibrium(theta, loads).jacobian()
        dense = jacobian.dense()
        factor = jacobian.factor()
        rhs = rng.normal(size=27)
        x = factor.solve(rhs)
        np.testing.assert_allclose(x, np.linalg.solve(dense, rhs), rtol=1e-8, atol=1e-12 * np.abs(x).max())
        sign = int(np.sign(np.linalg.det(dense)))
        assert factor.determinant_sign() == sign
        signs.add(sign)
    assert signs == {-1, 1}  # both signs were exercised


def _kkt_violation(Q: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray, x: np.ndarray) -> float:
    """How far ``x`` is from the optimality conditions of the box QP (0 at the optimum)."""
    g = Q @ x + c
    bad = max(0.0, float(np.max(lower - x)), float(np.max(x - upper)))
    for i in range(len(x)):
        if lower[i] == upper[i]:
            continue  # a fixed variable has no sign condition
        if lower[i] < x[i] < upper[i]:
            bad = max(bad, abs(g[i]))
        elif x[i] <= lower[i]:
            bad = max(bad, -g[i])  # at the lower bound the gradient must point inwards (>= 0)
        else:
            bad = max(bad, g[i])
    return bad


def test_bounded_quadratic_meets_the_optimality_conditions_and_beats_every_active_set() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 7))
        A = rng.normal(size=(n + 3, n))
        Q = A.T @ A + 1e-3 * np.eye(n)
        c = rng.normal(size=n)
        lower = -rng.uniform(0.0, 1.0, n)
        upper = rng.uniform(0.0, 1.0, n)
        lower[rng.random(n) < 0.1] = 0.0  # some variables fixed at 0
        upper[lower == 0.0] = np.where(rng.random(int(np.sum(lower == 0.0))) < 0.5, 0.0, upper[lower == 0.0])
        x = bounded_quadratic(Q, c, lower, upper)
        scale = np.abs(Q).max() + np.abs(c).max()
        assert _kkt_violation(Q, c, lower, upper, x) <= 1e-9 * scale

        def cost(v: np.ndarray, Q: np.ndarray = Q, c: np.ndarray = c) -> float:
            return 0.5 * v @ Q @ v + c @ v

        # Brute force over which variables sit at which bound: none does better.
        for pattern in itertools.product((0, 1, 2), repeat=n):
            held = np.array([p != 0 for p in pattern])
            v = np.where(np.array(pattern) == 1, lower, upper)
            free = ~held
            if free.any():
                v[free] = np.linalg.solve(Q[np.ix_(free, free)], -(c[free] + Q[np.ix_(free, held)] @ v[held]))
            if np.all(v >= lower - 1e-12) and np.all(v <= upper + 1e-12):
                assert cost(x) <= cost(v) + 1e-10 * scale


def test_seed_sample_fills_the_box_without_repeats() -> None:
    points = low_discrepancy(64, 6)
    assert points.shape == (64, 6)
    assert np.all((points >= 0.0) & (points < 1.0))
    assert len({tuple(p) for p in points.round(12)}) == 64
    # Every coordinate covers each tenth of [0, 1).
    for j in range(6):
        assert len(set(np.floor(points[:, j] * 10).astype(int))) == 10


def test_a_model_with_another_budget_shares_the_discretisation() -> None:
    model = DeflectionModel(load_catheter(PROTOTYPE), 27)
    short = model.with_max_iterations(3)
    assert short.max_iterations == 3 and model.max_iterations == 200
    assert short.rod is model.rod
    currents = {"distal_axial": 0.2, "proximal_axial": 0.2}
    assert not short.solve(currents, (-3.0, 0.0, 0.0)).converged
    assert model.solve(currents, (-3.0, 0.0, 0.0)).converged
    with pytest.raises(ValueError, match="max_iterations"):
        model.with_max_iterations(0)
