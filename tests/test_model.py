"""The forward model against physics (issue 2, section 4).

Closed forms: a dead tip couple bends the rod into a circular arc; a dead tip
load gives the elastica (Mattiasson's table, and the exact solution computed
here by shooting on the planar elastica ODE). The balance of forces and
moments is recomputed on the returned shape independently of the solver.
"""

from __future__ import annotations

import dataclasses
import itertools
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from magcath_ros.model import SCHEMES, DeflectionModel, catheter_from_dict, load_catheter
from magcath_ros.model.catheter import CurvaturePiece, catheter_to_dict

PROTOTYPE = Path(__file__).resolve().parent.parent / "msg_config" / "prototype.yaml"
FIELD = (-3.0, 0.0, 0.0)
MATTIASSON = {1: (0.05643, 0.30172), 2: (0.16064, 0.49346), 5: (0.38763, 0.71379), 10: (0.55500, 0.81061)}


def bare_rod(tip_force=(0.0, 0.0, 0.0), tip_moment=(0.0, 0.0, 0.0), coil_sets=()):
    """The prototype tube, weightless, with only the given loads."""
    d = catheter_to_dict(load_catheter(PROTOTYPE))
    d["environment"]["gravity"] = [0.0, 0.0, 0.0]
    d["coil_sets"] = list(coil_sets)
    d["external_loads"] = {"tip_force": list(tip_force), "tip_moment": list(tip_moment)}
    return catheter_from_dict(d)


@cache
def elastica_tip(alpha: float) -> tuple[float, float]:
    """(u/L, v/L) of a cantilever under a dead tip load perpendicular to it,
    alpha = P L^2 / (E I), from the planar elastica theta'' = -alpha cos(theta)
    (arc length in units of L, theta from the load's normal), shot from the
    free end where theta' = 0."""

    def rhs(_s, y):
        return [y[1], -alpha * np.cos(y[0])]

    def base_angle(theta_tip: float) -> float:
        sol = solve_ivp(rhs, (1.0, 0.0), [theta_tip, 0.0], rtol=1e-13, atol=1e-14, method="DOP853")
        return sol.y[0, -1]

    theta_tip = brentq(base_angle, 1e-9, np.pi / 2 - 1e-12, xtol=1e-15)

    def shape(_s, y):
        return [y[1], -alpha * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])]

    sol = solve_ivp(shape, (1.0, 0.0), [theta_tip, 0.0, 0.0, 0.0], rtol=1e-13, atol=1e-14, method="DOP853")
    # Integrating from the tip to the base: x and y are base minus tip.
    x_base_minus_tip, y_base_minus_tip = sol.y[2, -1], sol.y[3, -1]
    return 1.0 + x_base_minus_tip, -y_base_minus_tip


@pytest.mark.parametrize("alpha", list(MATTIASSON))
def test_the_exact_elastica_reproduces_mattiassons_table(alpha: int) -> None:
    u, v = elastica_tip(alpha)
    assert u == pytest.approx(MATTIASSON[alpha][0], abs=6e-6)
    assert v == pytest.approx(MATTIASSON[alpha][1], abs=6e-6)


def tip_load_model(alpha: float, segments: int, scheme: str) -> tuple[DeflectionModel, float]:
    cat = bare_rod()
    ei, length = cat.tube.bending_stiffness, cat.tube.length
    force = alpha * ei / length**2
    return DeflectionModel(dataclasses.replace(cat, tip_force=(force, 0.0, 0.0)), segments, scheme), length


def tip_error(alpha: float, segments: int, scheme: str) -> float:
    """|tip - exact elastica| / L."""
    model, length = tip_load_model(alpha, segments, scheme)
    sol = model.solve({}, FIELD)
    assert sol.converged
    u_exact, v_exact = elastica_tip(alpha)
    u = (length - sol.tip_position[2]) / length
    v = sol.tip_position[0] / length
    assert abs(sol.tip_position[1]) < 1e-12
    return float(np.hypot(u - u_exact, v - v_exact))


@pytest.mark.parametrize("alpha", list(MATTIASSON))
def test_default_scheme_at_27_segments_matches_mattiasson_within_1e3_L(alpha: int) -> None:
    model, length = tip_load_model(alpha, 27, "midpoint")
    assert model.scheme == DeflectionModel(bare_rod()).scheme  # the default
    sol = model.solve({}, FIELD)
    u = (length - sol.tip_position[2]) / length
    v = sol.tip_position[0] / length
    assert u == pytest.approx(MATTIASSON[alpha][0], abs=1e-3)
    assert v == pytest.approx(MATTIASSON[alpha][1], abs=1e-3)


@pytest.mark.parametrize("alpha", [2, 10])
def test_paper_scheme_converges_to_mattiasson(alpha: int) -> None:
    errors = [tip_error(alpha, n, "paper") for n in (27, 54, 108, 216)]
    assert all(b < a for a, b in itertools.pairwise(errors))
    assert errors[-1] < 2e-3


@pytest.mark.parametrize(("scheme", "order"), [("paper", 1.0), ("midpoint", 2.0)])
def test_observed_order_of_convergence(scheme: str, order: float) -> None:
    ns = np.array([10, 20, 40, 80])
    errors = np.array([tip_error(5, int(n), scheme) for n in ns])
    slope = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert slope == pytest.approx(order, abs=0.2), (errors, slope)


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("segments", [1, 4, 27, 90])
def test_a_dead_tip_couple_gives_a_circular_arc(scheme: str, segments: int) -> None:
    cat = bare_rod(tip_moment=(3e-4, 0.0, 0.0))
    model = DeflectionModel(cat, segments, scheme)
    sol = model.solve({}, FIELD)
    assert sol.converged
    kappa = 3e-4 / cat.tube.bending_stiffness
    s = model.arc_lengths
    # Bending about +x turns the tangent e_z towards -y.
    arc = np.stack([0 * s, -(1 - np.cos(kappa * s)) / kappa, np.sin(kappa * s) / kappa], axis=1)
    assert np.max(np.abs(sol.positions - arc)) < 1e-12 * cat.tube.length * max(1, kappa * cat.tube.length)
    expected = Rotation.from_rotvec(np.outer(kappa * s, [1.0, 0.0, 0.0])).as_matrix()
    np.testing.assert_allclose(sol.rotations, expected, atol=1e-12)


def test_a_torsion_couple_twists_without_bending() -> None:
    cat = bare_rod(tip_moment=(0.0, 0.0, 1e-4))
    sol = DeflectionModel(cat, 10).solve({}, FIELD)
    twist = 1e-4 * cat.tube.length / cat.tube.torsional_stiffness
    np.testing.assert_allclose(sol.tip_position, [0, 0, cat.tube.length], atol=1e-15)
    np.testing.assert_allclose(Rotation.from_matrix(sol.tip_rotation).as_rotvec(), [0, 0, twist], atol=1e-14)


@pytest.fixture(scope="module")
def prototype():
    return load_catheter(PROTOTYPE)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_zero_currents_without_gravity_give_the_straight_catheter(prototype, scheme: str) -> None:
    model = DeflectionModel(dataclasses.replace(prototype, gravity=(0.0, 0.0, 0.0)), 27, scheme)
    sol = model.solve({}, FIELD)
    assert sol.converged and sol.residual == 0.0
    np.testing.assert_array_equal(sol.positions[:, :2], 0.0)
    np.testing.assert_allclose(sol.positions[:, 2], model.arc_lengths, rtol=0, atol=1e-15)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_reversing_every_current_mirrors_the_planar_shape(prototype, scheme: str) -> None:
    model = DeflectionModel(prototype, 27, scheme)
    # Axial coils only: reversing them is reflecting the field's torque in the
    # x = 0 plane (a side_x moment, parallel to B when straight, is not mirrored).
    currents = {"proximal_axial": 0.15, "distal_axial": -0.2}
    a = model.solve(currents, FIELD)
    b = model.solve({k: -v for k, v in currents.items()}, FIELD)
    assert a.converged and b.converged
    assert np.max(np.abs(a.positions[:, 0])) > 0.01  # really deflected
    np.testing.assert_allclose(b.positions[:, 0], -a.positions[:, 0], atol=1e-12)
    np.testing.assert_allclose(b.positions[:, 1:], a.positions[:, 1:], atol=1e-12)
    np.testing.assert_allclose(a.positions[:, 1], 0.0, atol=1e-14)  # planar: all loads in x-z


def segment_points(theta: np.ndarray, dz: float, t: float) -> np.ndarray:
    """Point at fraction t along a constant-curvature segment, proximal frame,
    by quadrature of R(t') e_z (independent of the model's closed forms)."""
    return (
        np.array(
            [
                quad(lambda u, i=i: Rotation.from_rotvec(u * theta).as_matrix()[i, 2], 0.0, t, epsabs=1e-15)[0]
                for i in range(3)
            ]
        )
        * dz
    )


def point_sets(catheter):
    """The catheter with every coil set a point at its position (the paper's model)."""
    sets = tuple(dataclasses.replace(c, length=0.0, stiffness_factor=1.0) for c in catheter.coil_sets)
    return dataclasses.replace(catheter, coil_sets=sets)


def sections_and_curvature(catheter):
    """The catheter with stiffer coil sections and rest curvature in two pieces (beyond the paper)."""
    sets = tuple(dataclasses.replace(c, stiffness_factor=2.5) for c in catheter.coil_sets)
    rest = (CurvaturePiece(0.0, 0.05, (0.0, 1.5, 0.2)), CurvaturePiece(0.07, 0.158, (-0.8, 0.3, 0.0)))
    return dataclasses.replace(catheter, coil_sets=sets, rest_curvature=rest)


@pytest.mark.parametrize("variant", [point_sets, sections_and_curvature])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_force_and_moment_balance_recomputed_on_the_returned_shape(prototype, scheme: str, variant) -> None:
    """Kinematics (21)-(23) and equilibrium (3)-(12) checked from scratch:
    every segment's end frame from its angles, and every cut's elastic moment
    against the moment of all loads distal of it, summed independently. For a
    coil section: its moment and weight shared over the segments inside it in
    proportion to their length, each share at the segment's arc midpoint (the
    moment in the midpoint frame), the stiffness times its factor; and
    K (theta - kappa_rest dz) / dz on the left."""
    cat = dataclasses.replace(variant(prototype), tip_force=(2e-4, -1e-4, 0.0), tip_moment=(0.0, 1e-5, 2e-5))
    model = DeflectionModel(cat, 12, scheme)
    currents = np.array([0.2, -0.1, 0.15, 0.18, 0.05, -0.2])
    field = np.array([-3.0, 0.4, 0.3])
    sol = model.solve(currents, field)
    assert sol.converged
    s, dz = model.arc_lengths, np.diff(model.arc_lengths)
    R, p = sol.rotations, sol.positions
    for k, theta in enumerate(sol.angles):
        np.testing.assert_allclose(R[k + 1], R[k] @ Rotation.from_rotvec(theta).as_matrix(), atol=1e-13)
        np.testing.assert_allclose(p[k + 1], p[k] + R[k] @ segment_points(theta, dz[k], 1.0), atol=1e-13)
    centres = [p[k] + R[k] @ segment_points(sol.angles[k], dz[k], 0.5) for k in range(len(dz))]
    R_mid = [R[k] @ Rotation.from_rotvec(sol.angles[k] / 2).as_matrix() for k in range(len(dz))]

    # Loads: point sets' torques (R mu) x B and weights at their nodes, tip loads; per segment
    # Delta W at its centre, plus its share of a section's weight there and of its torque.
    g = np.array(cat.gravity)
    point_loads = []  # (arc length, position, force, couple)
    segment_force = [cat.distributed_load * dz[k] for k in range(len(dz))]
    segment_couple = [np.zeros(3) for _ in range(len(dz))]
    factor = np.ones(len(dz))
    column = 0
    for cs in cat.coil_sets:
        mu = sum(c.turns * c.area * currents[column + j] * np.array(c.axis) for j, c in enumerate(cs.coils))
        column += len(cs.coils)
        if cs.length == 0.0:
            k = int(np.flatnonzero(s == cs.position)[0])
            point_loads.append((s[k], p[k], cs.mass * g, np.cross(R[k] @ mu, field)))
            continue
        for k in range(len(dz)):
            share = max(0.0, min(s[k + 1], cs.position) - max(s[k], cs.position - cs.length)) / cs.length
            if share > 0.0:
                segment_force[k] = segment_force[k] + share * cs.mass * g
                segment_couple[k] = segment_couple[k] + share * np.cross(R_mid[k] @ mu, field)
                factor[k] = cs.stiffness_factor
    point_loads.append((s[-1], p[-1], np.array(cat.tip_force), np.array(cat.tip_moment)))
    rest = np.zeros((len(dz), 3))
    for piece in cat.rest_curvature:
        for k in range(len(dz)):
            if piece.start <= s[k] and s[k + 1] <= piece.end:
                rest[k] = np.array(piece.curvature) * dz[k]

    stiffness = np.diag([cat.tube.bending_stiffness, cat.tube.bending_stiffness, cat.tube.torsional_stiffness])
    for k, theta in enumerate(sol.angles):
        if scheme == "paper":
            s_cut, x_cut, R_cut = s[k], p[k], R[k]
            distributed = [(centres[j], segment_force[j], segment_couple[j]) for j in range(k, len(dz))]
        else:
            s_cut = s[k] + dz[k] / 2
            x_cut = centres[k]
            R_cut = R_mid[k]
            quarter = 0.5 * (centres[k] + p[k + 1])
            distributed = [(quarter, segment_force[k] / 2, segment_couple[k] / 2)] + [
                (centres[j], segment_force[j], segment_couple[j]) for j in range(k + 1, len(dz))
            ]
        moment = np.zeros(3)
        for s_load, x, f, c in point_loads:
            if s_load > s_cut:
                moment += c + np.cross(x - x_cut, f)
        for x, f, c in distributed:
            moment += c + np.cross(x - x_cut, f)
        elastic = factor[k] * stiffness @ (theta - rest[k]) / dz[k]
        np.testing.assert_allclose(elastic, R_cut.T @ moment, atol=1e-12 * np.abs(elastic).max() + 1e-16)


def test_warm_start_reaches_the_cold_solution(prototype) -> None:
    model = DeflectionModel(prototype, 27)
    base = model.solve({"proximal_axial": 0.2, "distal_axial": 0.2}, FIELD)
    cold = model.solve({"proximal_axial": 0.199, "distal_axial": 0.2}, FIELD)
    warm = model.solve({"proximal_axial": 0.199, "distal_axial": 0.2}, FIELD, initial=base)
    assert warm.converged and cold.converged
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.positions, cold.positions, atol=1e-11)


def test_solve_many_warm_starts_along_a_sequence(prototype) -> None:
    model = DeflectionModel(prototype, 27)
    ramp = np.zeros((5, 6))
    ramp[:, 3] = np.linspace(0.0, 0.2, 5)
    sols = model.solve_many(ramp, FIELD)
    assert all(s.converged for s in sols)
    np.testing.assert_allclose(sols[-1].positions, model.solve(ramp[-1], FIELD).positions, atol=1e-11)


def test_cold_solve_follows_the_ramp_from_zero(prototype) -> None:
    """The cold solve lands where ramping the currents up in small warm steps lands."""
    model = DeflectionModel(prototype, 27)
    target = np.array([0.2, 0.0, 0.0, 0.2, 0.0, 0.0])
    sol = None
    for lam in np.linspace(0.02, 1.0, 50):
        sol = model.solve(lam * target, FIELD, initial=sol)
    np.testing.assert_allclose(model.solve(target, FIELD).positions, sol.positions, atol=1e-11)


def test_the_two_schemes_agree_at_high_resolution(prototype) -> None:
    currents = {"proximal_axial": 0.2, "distal_axial": 0.2}
    fine = DeflectionModel(prototype, 400).solve(currents, FIELD).tip_position
    for scheme in SCHEMES:
        tip = DeflectionModel(prototype, 200, scheme).solve(currents, FIELD).tip_position
        assert np.linalg.norm(tip - fine) < (2e-4 if scheme == "paper" else 2e-6)


def test_exact_jacobians_match_finite_differences(prototype) -> None:
    cat = dataclasses.replace(prototype, tip_force=(1e-3, 2e-4, -1e-4), tip_moment=(1e-5, 0.0, -2e-5))
    rng = np.random.default_rng(3)
    for scheme in SCHEMES:
        model = DeflectionModel(cat, 7, scheme)
        currents = rng.uniform(-0.2, 0.2, 6)
        loads = model.loads(currents, np.array([-3.0, 0.5, 0.2]))
        theta = rng.normal(scale=0.3, size=(7, 3))
        J = model.equilibrium(theta, loads).jacobian().dense()
        h = 1e-6
        J_fd = np.empty_like(J)
        for i in range(21):
            d = np.zeros(21)
            d[i] = h
            plus = model.equilibrium(theta + d.reshape(7, 3), loads).residual.ravel()
            minus = model.equilibrium(theta - d.reshape(7, 3), loads).residual.ravel()
            J_fd[:, i] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-8 * np.abs(J).max())
        x = rng.normal(size=21)
        factor = model.equilibrium(theta, loads).jacobian().factor()
        np.testing.assert_allclose(J @ factor.solve(x), x, atol=1e-10)


def test_tip_jacobian_matches_finite_differences_of_solves(prototype) -> None:
    model = DeflectionModel(prototype, 27)
    currents = np.array([0.1, 0.05, -0.05, 0.15, 0.02, 0.03])
    sol = model.solve(currents, FIELD)
    J = model.tip_jacobian(sol)
    h = 1e-5
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        plus = model.solve(currents + d, FIELD, initial=sol)
        minus = model.solve(currents - d, FIELD, initial=sol)
        dp = (plus.tip_position - minus.tip_position) / (2 * h)
        dR = (plus.tip_rotation - minus.tip_rotation) / (2 * h) @ sol.tip_rotation.T
        np.testing.assert_allclose(J[:3, i], dp, atol=1e-6 * np.abs(J[:3]).max())
        np.testing.assert_allclose(J[3:, i], [dR[2, 1], dR[0, 2], dR[1, 0]], atol=1e-6 * np.abs(J[3:]).max())


def test_currents_inputs(prototype) -> None:
    model = DeflectionModel(prototype, 27)
    by_name = model.solve({"distal_axial": 0.1}, FIELD)
    by_array = model.solve(np.array([0, 0, 0, 0.1, 0, 0]), FIELD)
    np.testing.assert_allclose(by_name.positions, by_array.positions, atol=1e-15)
    assert model.coil_names[3] == "distal_axial"
    with pytest.raises(ValueError, match="unknown coil 'distal'"):
        model.solve({"distal": 0.1}, FIELD)
    with pytest.raises(ValueError, match="expected 6 currents"):
        model.solve([0.1, 0.2], FIELD)
    with pytest.raises(ValueError, match="exceeds its limit"):
        model.solve({"distal_axial": 0.25}, FIELD)
    assert model.solve({"distal_axial": 0.25}, FIELD, enforce_limits=False).converged
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="current of coil 'distal_axial' must be finite"):
            model.solve({"distal_axial": bad}, FIELD)
        with pytest.raises(ValueError, match="field must be finite"):
            model.solve({"distal_axial": 0.1}, (bad, 0.0, 0.0))
    with pytest.raises(ValueError, match="field must have 3 components"):
        model.solve({}, (1.0, 2.0))
    with pytest.raises(ValueError, match="must be a number"):
        model.solve({"distal_axial": "much"}, FIELD)


def test_model_arguments_are_validated(prototype) -> None:
    with pytest.raises(ValueError, match="scheme must be one of"):
        DeflectionModel(prototype, 27, scheme="rk4")
    with pytest.raises(ValueError, match="segments must be a positive integer"):
        DeflectionModel(prototype, 0)
    with pytest.raises(ValueError, match="initial has 27 segments, this model has 10"):
        DeflectionModel(prototype, 10).solve({}, FIELD, initial=DeflectionModel(prototype, 27).solve({}, FIELD))


def test_an_unconverged_solve_says_so_and_holds_no_nan(prototype) -> None:
    model = DeflectionModel(prototype, 27, max_iterations=2)
    sol = model.solve({"proximal_axial": 0.2, "distal_axial": 0.2}, FIELD)
    assert not sol.converged
    assert "budget" in sol.message
    for array in (sol.positions, sol.rotations, sol.angles):
        assert np.all(np.isfinite(array))
    assert np.isfinite(sol.residual)


# -- coil sections and rest curvature (issue 13) --------------------------------------


@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("segments", [1, 7, 40])
def test_a_uniform_rest_curvature_without_load_is_a_circular_arc(scheme: str, segments: int) -> None:
    """The unloaded catheter with rest curvature kappa (bending and twist) is the helix
    of constant body curvature kappa: here in-plane, an arc of radius 1 / |kappa|."""
    kappa = np.array([0.0, 6.0, 0.0])  # 1/m, about the local y axis: bends towards +x
    cat = dataclasses.replace(bare_rod(), rest_curvature=(CurvaturePiece(0.0, 0.158, tuple(kappa)),))
    sol = DeflectionModel(cat, segments, scheme).solve([], (0.0, 0.0, 0.0))
    assert sol.converged and sol.stable
    length, k = 0.158, kappa[1]
    s = np.linspace(0.0, length, segments + 1)
    expected = np.stack([(1.0 - np.cos(k * s)) / k, np.zeros_like(s), np.sin(k * s) / k], axis=1)
    np.testing.assert_allclose(sol.positions, expected, atol=1e-12 * length)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_a_stiffer_section_under_a_pure_couple_bends_k_times_less(scheme: str) -> None:
    """A dead tip couple M bends the bare tube at curvature M / EI and a section of
    stiffness factor k at M / (k EI): arcs of those radii, exactly at any N."""
    cat = bare_rod(tip_moment=(1.0e-4, 0.0, 0.0))
    section = {"name": "s", "position": 0.1, "mass": 0.0, "length": 0.04, "stiffness_factor": 3.0, "coils": []}
    d = catheter_to_dict(cat)
    d["coil_sets"] = [section]
    model = DeflectionModel(catheter_from_dict(d), 20, scheme)
    sol = model.solve([], (0.0, 0.0, 0.0))
    assert sol.converged
    curvature = sol.angles[:, 0] / model.segment_lengths
    inside = (model.arc_lengths[:-1] >= 0.06 - 1e-12) & (model.arc_lengths[1:] <= 0.1 + 1e-12)
    free = 1.0e-4 / cat.tube.bending_stiffness
    np.testing.assert_allclose(curvature[inside], free / 3.0, rtol=1e-10)
    np.testing.assert_allclose(curvature[~inside], free, rtol=1e-10)
    np.testing.assert_allclose(sol.angles[:, 1:], 0.0, atol=1e-14)


def test_sections_and_rest_curvature_converge_to_the_continuum_at_the_schemes_orders() -> None:
    """Against the independent Kirchhoff rod with the same sections (3x stiffer, torque and
    weight spread along them) and rest curvature: the tip error falls as N^-2 (midpoint) and
    N^-1 (paper), and is below 0.05 mm at N = 27 for the midpoint scheme."""
    from bench.reference.kirchhoff import rod_with_sections_from_yaml, solve_reference

    lengths = {"proximal": 0.01855, "distal": 0.01905}
    currents = {"proximal_axial": 0.2, "distal_axial": 0.15}
    curvature = (0.0, 0.6, 0.0)
    spec = rod_with_sections_from_yaml(
        PROTOTYPE, currents, FIELD, lengths, 3.0, rest_curvature=curvature, tip_force=(0, 0, 0), tip_moment=(0, 0, 0)
    )
    ref = solve_reference(spec, rtol=1e-11, segments=4)
    assert ref.converged
    base = load_catheter(PROTOTYPE)
    sets = tuple(dataclasses.replace(c, length=lengths[c.name], stiffness_factor=3.0) for c in base.coil_sets)
    cat = dataclasses.replace(base, coil_sets=sets, rest_curvature=(CurvaturePiece(0.0, 0.158, curvature),))
    for scheme, order in (("midpoint", 2.0), ("paper", 1.0)):
        errors = []
        for n in (27, 54, 108):
            model = DeflectionModel(cat, n, scheme)
            sol = model.solve(currents, FIELD)
            assert sol.converged and sol.stable
            errors.append(float(np.linalg.norm(sol.tip_position - ref.positions([0.158])[0])))
        observed = np.log2(errors[0] / errors[1]), np.log2(errors[1] / errors[2])
        assert all(abs(o - order) < 0.25 for o in observed), (scheme, errors, observed)
        if scheme == "midpoint":
            assert errors[0] < 5e-5, errors


def test_a_warm_start_reaches_the_loads_asked_for_however_small() -> None:
    """The load path ends on the loads asked for. From 3 T to 1e-20 T a warm start solved a
    zero field (``start + (end - start)`` rounds to 0) and returned its straight shape."""
    coil = {"turns": 30.0, "area": 3.11e-05, "max_current": 0.2}
    axial = {"name": "axial", "turns": 130.0, "area": 1.555e-05, "max_current": 0.2, "axis": [0.0, 0.0, 1.0]}
    description = {
        "catheter": {"length": 1.0, "outer_diameter": 0.001, "inner_diameter": 0.00062,
                     "youngs_modulus": 1.0e6, "poisson_ratio": 0.47, "density": 1000.0},
        "environment": {"fluid_density": 0.0, "gravity": [0.0, 0.0, 0.0]},  # the field is the only load
        "coil_sets": [{"name": "tip", "position": 1.0, "mass": 0.0, "coils": [
            axial, {**coil, "name": "side", "axis": [0.0, 0.0, 1.0]},
            {**coil, "name": "tilted", "axis": [0.7071067811865475, 0.0, 0.7071067811865475]},
        ]}],
        "external_loads": {"tip_force": [0.0, 0.0, 0.0], "tip_moment": [0.0, 0.0, 0.0]},
    }  # fmt: skip
    model = DeflectionModel(catheter_from_dict(description), 4)
    currents = [-0.2, -0.2, -0.2]
    first = model.solve(currents, (0.0, 0.0, 3.0))
    warm = model.solve(currents, (0.0, 0.0, -1e-20), initial=first)
    cold = model.solve(currents, (0.0, 0.0, -1e-20))
    assert first.converged and warm.converged and cold.converged
    assert np.max(np.abs(cold.angles)) > 1e-18  # the tilted coil's torque bends it, slightly
    assert np.allclose(warm.angles, cold.angles, rtol=1e-6, atol=0.0)
