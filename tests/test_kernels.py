"""The compiled kernels' linear algebra against independent dense computations (issue 9).

The physics of the kernels is checked against closed forms and an independent
balance in ``test_model.py`` and the stress suite; here the O(N) block solve,
its determinant sign, the O(N) search for an unstable mode (issue 17) and the
bounded quadratic program of the inverse step.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from magcath_ros.model import SCHEMES, DeflectionModel, catheter_from_dict, load_catheter
from magcath_ros.model.boxqp import bounded_quadratic
from magcath_ros.model.buckling import is_symmetric, multiply, unstable_mode
from magcath_ros.model.catheter import catheter_to_dict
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
        assert factor.sign == sign
        signs.add(sign)
    assert signs == {-1, 1}  # both signs were exercised


def test_products_with_the_jacobian_and_its_transpose_match_the_dense_matrix() -> None:
    model = DeflectionModel(load_catheter(PROTOTYPE), 9)
    rng = np.random.default_rng(5)
    theta = rng.normal(scale=0.5, size=(9, 3))
    jacobian = model.equilibrium(theta, model.loads(rng.uniform(-0.2, 0.2, 6), rng.normal(size=3))).jacobian()
    dense = jacobian.dense()
    x = rng.normal(size=(9, 3))
    np.testing.assert_allclose(multiply(jacobian.blocks, x).ravel(), dense @ x.ravel(), rtol=1e-12, atol=1e-14)
    transposed = multiply(jacobian.blocks, x, transpose=True).ravel()
    np.testing.assert_allclose(transposed, dense.T @ x.ravel(), rtol=1e-12, atol=1e-14)
    assert not is_symmetric(jacobian.blocks)


def _straight_scenes() -> list[tuple[str, dict, np.ndarray, tuple[float, float, float]]]:
    """Straight equilibria, stable and not: (name, description, currents, field)."""
    base = catheter_to_dict(load_catheter(PROTOTYPE))
    weightless = {**base, "environment": {**base["environment"], "gravity": [0.0, 0.0, 0.0]}}
    compressed = {**weightless, "external_loads": {"tip_force": [0.0, 0.0, -1.0], "tip_moment": [0.0, 0.0, 0.0]}}
    pulled = {**weightless, "external_loads": {"tip_force": [0.0, 0.0, 1.0], "tip_moment": [0.0, 0.0, 0.0]}}
    standing = {**base, "environment": {**base["environment"], "gravity": [0.0, 0.0, -9.81]}}
    distal_axial = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0])
    zero = np.zeros(6)
    return [
        ("compressed 230 times the Euler load", compressed, zero, (0.0, 0.0, 0.0)),
        ("pulled", pulled, zero, (0.0, 0.0, 0.0)),
        ("coil against the field", weightless, distal_axial, (0.0, 0.0, -3.0)),
        ("coil along the field", weightless, distal_axial, (0.0, 0.0, 3.0)),
        ("both coils against the field, hanging", base, np.array([0.2, 0.0, 0.0, 0.2, 0.0, 0.0]), (0.0, 0.0, -3.0)),
        ("hanging", base, zero, (0.0, 0.0, 0.0)),
        ("standing under its weight", standing, zero, (0.0, 0.0, 0.0)),
    ]


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("scene", range(7))
def test_the_unstable_mode_is_that_of_the_dense_eigendecomposition(scheme: str, scene: int) -> None:
    """Whether a straight equilibrium is unstable, and along which mode, as the dense
    eigendecomposition says; the midpoint scheme's symmetric J takes the O(N) path."""
    name, description, currents, field = _straight_scenes()[scene]
    for segments in (5, 27):
        model = DeflectionModel(catheter_from_dict(description), segments, scheme)
        blocks = model.equilibrium(model.rod.rest_angles, model.loads(currents, np.asarray(field))).jacobian().blocks
        assert is_symmetric(blocks) == (scheme == "midpoint"), name
        dense = model.equilibrium(model.rod.rest_angles, model.loads(currents, np.asarray(field))).jacobian().dense()
        eigenvalues = np.linalg.eigvals(dense)
        least = eigenvalues[np.argmin(eigenvalues.real)]
        mode = unstable_mode(blocks)
        assert (mode is None) == (least.real >= 0.0), (name, least)
        if mode is not None:
            v = mode.ravel()
            assert abs(least.imag) < 1e-9 * np.abs(eigenvalues).max()
            assert np.linalg.norm(dense @ v - least.real * v) <= 1e-8 * np.abs(eigenvalues).max() * np.linalg.norm(v)


def test_the_straight_scenes_include_stable_and_unstable_ones() -> None:
    model_of = {name: (d, c, f) for name, d, c, f in _straight_scenes()}
    unstable = set()
    for name, (description, currents, field) in model_of.items():
        model = DeflectionModel(catheter_from_dict(description), 9)
        dense = model.equilibrium(model.rod.rest_angles, model.loads(currents, np.asarray(field))).jacobian().dense()
        if np.linalg.eigvals(dense).real.min() < 0.0:
            unstable.add(name)
    assert unstable == {
        "compressed 230 times the Euler load",
        "coil against the field",
        "both coils against the field, hanging",
    }  # standing, the prototype's weight in water is below its buckling load


def test_each_kernel_compiles_once_for_every_kind_of_solve() -> None:
    """The kernels take their bundles (load case, settings, factorisation) as NamedTuples of
    one type each (Python passes the continuation's as plain tuples to its entry points):
    cold, warm and relaxed solves, a state's Jacobian and the tip Jacobian all use one
    compiled version of each kernel that Python calls (a kernel called only from other
    kernels lists no signature when those load from the cache)."""
    from magcath_ros.model import continuation, equilibrium, jacobian, newton

    model = DeflectionModel(load_catheter(PROTOTYPE), 9)
    currents = {"distal_axial": 0.2, "proximal_axial": 0.2}
    cold = model.solve(currents, (-3.0, 0.0, 0.0))
    model.solve({"distal_axial": 0.19}, (-3.0, 0.0, 0.0), initial=cold)
    model.solve({"distal_axial": 0.2}, (0.0, 0.0, -3.0))  # relaxes off the straight, unstable state
    model.tip_jacobian(cold)
    model.equilibrium(cold.angles, model.loads(cold.currents, cold.field)).jacobian().factor()
    for kernel in (
        newton.relax,
        continuation.follow_of_tuples,
        continuation.from_rest_of_tuples,
        equilibrium.evaluate,
        jacobian.jacobian_blocks,
    ):
        assert len(kernel.signatures) == 1, (kernel.__name__, kernel.signatures)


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
