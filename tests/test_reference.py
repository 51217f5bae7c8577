"""Tests of the independent Kirchhoff rod reference solver (bench/reference/kirchhoff.py)."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

from bench.reference.kirchhoff import (
    CoilSet,
    RodSpec,
    Section,
    _Problem,
    rod_from_yaml,
    rod_with_sections_from_yaml,
    solve_reference,
)

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
L = 0.158
EI = 4.3e-5
GJ = EI / 1.47


def _axial_coil(name="tip", position=L, mu=4.0e-4, weight=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
    return CoilSet(
        name=name,
        position=position,
        weight=weight,
        mu_per_ampere=np.array(axis, float)[:, None] * mu,
        currents=[1.0],
        coil_names=(name,),
    )


# ---------------------------------------------------------------------------------------------------------------
# Analytic references
# ---------------------------------------------------------------------------------------------------------------
def test_pure_tip_couple_is_circular_arc():
    for kl in (1.0, 3.0, 5.5):  # up to nearly a full circle
        M = kl * EI / L
        sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, tip_moment=[M, 0.0, 0.0]))
        assert sol.converged
        k = M / EI
        s = np.linspace(0.0, L, 41)
        exact = np.c_[0 * s, (np.cos(k * s) - 1.0) / k, np.sin(k * s) / k]
        assert np.abs(sol.positions(s) - exact).max() < 1e-9 * L
        R = sol.rotations(s)
        c, sn = np.cos(k * s), np.sin(k * s)
        Rx = np.zeros((len(s), 3, 3))
        Rx[:, 0, 0] = 1
        Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = c, -sn, sn, c
        assert np.abs(R - Rx).max() < 1e-9
        assert np.allclose(sol.curvatures(s), [k, 0, 0], rtol=0, atol=1e-9 * k)


def elastica_tip(alpha):
    """Exact cantilever with a dead tip load perpendicular to the rod: (u/L, v/L, tip angle)."""

    def eq(phi0):
        m = (1.0 + math.sin(phi0)) / 2.0  # k^2
        psi0 = math.asin(1.0 / math.sqrt(2.0 * m))
        return ellipk(m) - ellipkinc(psi0, m) - math.sqrt(alpha)

    phi0 = brentq(eq, 1e-12, math.pi / 2 - 1e-14, xtol=1e-15, rtol=1e-15)
    m = (1.0 + math.sin(phi0)) / 2.0
    psi0 = math.asin(1.0 / math.sqrt(2.0 * m))
    u = 1.0 - math.sqrt(2.0 * math.sin(phi0) / alpha)
    v = 1.0 - 2.0 * (ellipe(m) - ellipeinc(psi0, m)) / math.sqrt(alpha)
    return u, v, phi0


MATTIASSON = {1: (0.05643, 0.30172), 2: (0.16064, 0.49346), 5: (0.38763, 0.71379), 10: (0.55500, 0.81061)}


@pytest.mark.parametrize("alpha", sorted(MATTIASSON))
def test_mattiasson_cantilever(alpha):
    P = alpha * EI / L**2
    sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, tip_force=[P, 0.0, 0.0]))
    assert sol.converged
    p = sol.tip_position
    u, v = (L - p[2]) / L, p[0] / L
    ut, vt = MATTIASSON[alpha]
    assert abs(u - ut) <= 5e-6 + 1e-9 and abs(v - vt) <= 5e-6 + 1e-9
    ue, ve, phi0 = elastica_tip(alpha)
    assert abs(u - ue) < 1e-9 and abs(v - ve) < 1e-9
    assert abs(p[1]) < 1e-12 * L
    # tip angle: rotation about +y by phi0
    R = sol.tip_rotation
    assert abs(math.atan2(R[0, 2], R[2, 2]) - phi0) < 1e-9


@pytest.mark.parametrize("bx", [3.0, -3.0])
def test_axial_tip_coil_in_perpendicular_field(bx):
    mu = 130 * 0.2 * 1.555e-5
    beta = mu * abs(bx) * L / EI  # about 4.6: a large deflection
    phi = brentq(lambda x: x - beta * math.cos(x), 0.0, math.pi / 2)
    sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, coil_sets=(_axial_coil(mu=mu),), field=[bx, 0.0, 0.0]))
    assert sol.converged
    sgn = math.copysign(1.0, bx)
    k = phi / L
    s = np.linspace(0.0, L, 33)
    exact = np.c_[sgn * (1.0 - np.cos(k * s)) / k, 0 * s, np.sin(k * s) / k]
    assert np.abs(sol.positions(s) - exact).max() < 1e-9 * L
    R = sol.tip_rotation
    assert abs(math.atan2(sgn * R[0, 2], R[2, 2]) - phi) < 1e-9
    assert np.allclose(sol.moments(s), [0.0, sgn * EI * k, 0.0], atol=1e-10 * EI * k)


# ---------------------------------------------------------------------------------------------------------------
# Independent equilibrium balance in 3D
# ---------------------------------------------------------------------------------------------------------------
def _distal_moment(sol, spec, s):
    """m(s) summed from the final shape and the distal loads (independent of the solver's ODE)."""
    ps = sol.positions([s])[0]
    pL = sol.positions([spec.length])[0]
    B = spec.field
    m = spec.tip_moment + np.cross(pL - ps, spec.tip_force)
    secs = {sec.set_name: sec for sec in spec.sections}
    xg, wg = np.polynomial.legendre.leggauss(24)
    # piece boundaries for the quadrature
    brk = {0.0, spec.length}
    for c in spec.coil_sets:
        brk.add(c.position)
        if c.name in secs:
            brk.add(c.position - secs[c.name].length)
    brk = sorted(b for b in brk if b > s)
    brk = [s, *brk]
    for a, b in itertools.pairwise(brk):
        if b - a < 1e-15:
            continue
        sig = 0.5 * (a + b) + 0.5 * (b - a) * xg
        w = 0.5 * (b - a) * wg
        P = sol.positions(sig)
        R = sol.rotations(sig)
        f = np.tile(spec.distributed_force, (len(sig), 1))
        lcouple = np.zeros((len(sig), 3))
        for c in spec.coil_sets:
            if c.name in secs:
                ell = secs[c.name].length
                inside = (sig >= c.position - ell) & (sig <= c.position)
                f[inside] += c.weight / ell
                lcouple[inside] += np.cross(R[inside] @ (c.mu_body / ell), B)
        m = m + (w[:, None] * (np.cross(P - ps, f) + lcouple)).sum(axis=0)
    for c in spec.coil_sets:
        if c.name not in secs and c.position > s:
            Ri = sol.rotations([c.position])[0]
            pi = sol.positions([c.position])[0]
            m = m + np.cross(Ri @ c.mu_body, B) + np.cross(pi - ps, c.weight)
    return m


def _shape_curvature(sol, s, h):
    Rm, R0, Rp = sol.rotations([s - h, s, s + h])
    W = R0.T @ (Rp - Rm) / (2 * h)
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


def _spec_3d(sections=()):
    coils = (
        CoilSet(
            name="mid",
            position=0.09,
            weight=[2e-3, 0.0, 1e-3],
            mu_per_ampere=np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]) * 1e-4,
            currents=[0.6, -0.4],
        ),
        CoilSet(
            name="tip",
            position=L,
            weight=[0.0, 0.0, 2e-3],
            mu_per_ampere=np.array([[0.0], [1.0], [1.0]]) * 2e-4,
            currents=[0.5],
        ),
    )
    return RodSpec(
        length=L,
        EI=EI,
        GJ=GJ,
        distributed_force=[0.0, 2e-3, 5e-3],
        coil_sets=coils,
        field=[-1.0, 0.5, 0.8],
        tip_force=[1e-3, -2e-3, 0.0],
        tip_moment=[2e-4, -1e-4, 1.5e-4],
        rest_curvature=[1.0, -0.5, 2.0],
        sections=sections,
    )


@pytest.mark.parametrize("sections", [(), (Section("mid", 0.02, 3.0), Section("tip", 0.015, 2.0))])
def test_3d_equilibrium_balance(sections):
    spec = _spec_3d(sections)
    sol = solve_reference(spec)
    assert sol.converged and sol.residual < 1e-10
    p = sol.positions(np.linspace(0, L, 50))
    assert np.ptp(p[:, 0]) > 0.01 * L and np.ptp(p[:, 1]) > 0.01 * L  # genuinely 3D
    secs = {sec.set_name: sec for sec in spec.sections}
    h = 1e-4 * L
    for s in (0.0, 0.013, 0.05, 0.0801, 0.1, 0.12, 0.14, 0.150):
        m_bal = _distal_moment(sol, spec, s)
        scale = np.linalg.norm(m_bal) + EI / L
        assert np.linalg.norm(sol.moments([s])[0] - m_bal) < 1e-9 * scale
        if s > h:
            R = sol.rotations([s])[0]
            fac = 1.0
            for c in spec.coil_sets:
                if c.name in secs and c.position - secs[c.name].length < s < c.position:
                    fac = secs[c.name].stiffness_factor
            u_bal = (R.T @ m_bal) / (fac * np.array([EI, EI, GJ])) + spec.rest_curvature
            u_shape = _shape_curvature(sol, s, h)
            assert np.linalg.norm(u_shape - u_bal) < 1e-6 * np.linalg.norm(u_bal)
    # twist really present
    assert abs(sol.curvatures([0.05])[0][2]) > 0.1


def test_jacobian_matches_finite_differences():
    spec = _spec_3d((Section("mid", 0.02, 3.0),))
    prob = _Problem(spec, segments=3)
    rng = np.random.default_rng(1)
    state = (rng.normal(size=3) * 0.3, [np.eye(3)] * 2, [rng.normal(size=3) * 0.3 for _ in range(2)])
    _, J, *_ = prob.evaluate(0.7, state, var=True, rtol=1e-12, atol=1e-12)
    Jfd = np.zeros_like(J)
    h = 1e-6
    for i in range(prob.nx):
        dx = np.zeros(prob.nx)
        dx[i] = h
        rp = prob.evaluate(0.7, prob.update(state, dx), var=False, rtol=1e-12, atol=1e-12)[0]
        rm = prob.evaluate(0.7, prob.update(state, -dx), var=False, rtol=1e-12, atol=1e-12)[0]
        Jfd[:, i] = (rp - rm) / (2 * h)
    assert np.abs(J - Jfd).max() < 1e-6 * np.abs(J).max()


def test_multiple_shooting_agrees_with_simple_shooting():
    spec = _spec_3d((Section("tip", 0.015, 2.0),))
    a = solve_reference(spec)
    b = solve_reference(spec, segments=4)
    assert a.converged and b.converged
    s = np.linspace(0, L, 17)
    assert np.abs(a.positions(s) - b.positions(s)).max() < 1e-10 * L
    assert np.abs(a.rotations(s) - b.rotations(s)).max() < 1e-9


# ---------------------------------------------------------------------------------------------------------------
# Continuation
# ---------------------------------------------------------------------------------------------------------------
def _scalar_branch(beta, delta):
    """Tip angle on the branch of phi = lam * beta * sin(phi + delta) connected to lam = 0, at lam = 1.

    For delta > 0, lam(phi) = phi / (beta sin(phi + delta)) increases monotonically on (0, pi - delta), so the
    connected branch is the unique root there.
    """
    return brentq(lambda x: x - beta * math.sin(x + delta), 0.0, math.pi - delta, xtol=1e-15, rtol=1e-15)


@pytest.mark.parametrize("delta", [1e-2, 1e-5])
def test_continuation_antialigned_coil(delta):
    beta = 3.0  # mu B L / EI above the flip threshold 1
    B0 = beta * EI / (4.0e-4 * L)
    field = B0 * np.array([math.sin(delta), 0.0, -math.cos(delta)])  # nearly anti-aligned with the tip axis
    sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, coil_sets=(_axial_coil(mu=4.0e-4),), field=field))
    assert sol.converged
    p = sol.positions(np.linspace(0, L, 20))
    assert np.all(np.isfinite(p))
    R = sol.tip_rotation
    phi = math.atan2(R[0, 2], R[2, 2])
    phi_ref = _scalar_branch(beta, delta)
    assert phi_ref > 2.0  # the connected branch has flipped
    assert abs(phi - phi_ref) < 1e-8
    assert sol.stable_path


def test_continuation_unresolvable_imperfection_is_flagged():
    """A perturbation below the continuation tolerance: either the flipped branch or a flagged straight state."""
    delta = 1e-7
    B0 = 3.0 * EI / (4.0e-4 * L)
    field = B0 * np.array([math.sin(delta), 0.0, -math.cos(delta)])
    sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, coil_sets=(_axial_coil(mu=4.0e-4),), field=field))
    assert sol.converged and np.all(np.isfinite(sol.positions(np.linspace(0, L, 9))))
    R = sol.tip_rotation
    flipped = abs(math.atan2(R[0, 2], R[2, 2]) - _scalar_branch(3.0, delta)) < 1e-8
    assert flipped or not sol.stable_path


def test_continuation_exactly_antialigned_stays_straight_and_flags_it():
    B0 = 3.0 * EI / (4.0e-4 * L)
    sol = solve_reference(RodSpec(length=L, EI=EI, GJ=GJ, coil_sets=(_axial_coil(mu=4.0e-4),), field=[0, 0, -B0]))
    assert sol.converged and not sol.stable_path
    assert np.abs(sol.positions(np.linspace(0, L, 9))[:, :2]).max() < 1e-12
    assert "stability" in sol.message


# ---------------------------------------------------------------------------------------------------------------
# YAML, sections, warm start
# ---------------------------------------------------------------------------------------------------------------
def test_rod_from_yaml_prototype():
    spec = rod_from_yaml(PROTOTYPE, {"distal_axial": 0.2}, [-3.0, 0.0, 0.0])
    Do, Di = 3.18e-3, 1.98e-3
    I = math.pi / 64 * (Do**4 - Di**4)  # noqa: E741
    assert abs(spec.EI - 10.15e6 * I) < 1e-12 * spec.EI
    assert abs(spec.GJ - 10.15e6 / (2 * 1.47) * 2 * I) < 1e-12 * spec.GJ
    area = math.pi / 4 * (Do**2 - Di**2)
    assert np.allclose(spec.distributed_force, [0, 0, 120.0 * area * 9.81], rtol=1e-12)
    distal = spec.coil_set("distal")
    assert np.allclose(distal.mu_body, [0, 0, 130 * 0.2 * 1.555e-5])
    assert np.allclose(spec.coil_set("proximal").mu_body, 0.0)
    assert np.allclose(distal.weight, [0, 0, 3e-4 * 9.81])
    with pytest.raises(ValueError):
        rod_from_yaml(PROTOTYPE, {"no_such_coil": 0.1}, [0, 0, 0])
    override = rod_from_yaml(PROTOTYPE, {}, [0, 0, 0], youngs_modulus=20.3e6, gravity=[0, 0, 0])
    assert abs(override.EI - 2 * spec.EI) < 1e-12 * spec.EI
    assert np.allclose(override.distributed_force, 0.0)


def test_prototype_solves_and_warm_start():
    spec = rod_from_yaml(PROTOTYPE, {"proximal_axial": 0.2, "distal_axial": 0.2}, [-3.0, 0.0, 0.0])
    sol = solve_reference(spec)
    assert sol.converged and sol.residual < 1e-10
    assert sol.tip_position[0] < -0.05  # pulled towards -x (the field direction)
    loose = solve_reference(spec, rtol=1e-6, tol=1e-5)
    assert np.linalg.norm(loose.tip_position - sol.tip_position) < 1e-4
    warm = solve_reference(spec, initial=sol)
    assert warm.converged and warm.continuation_steps == 0
    assert np.linalg.norm(warm.tip_position - sol.tip_position) < 1e-11
    warm2 = solve_reference(spec, initial=sol.m0, segments=2)
    assert warm2.converged and np.linalg.norm(warm2.tip_position - sol.tip_position) < 1e-9


def test_sections_converge_to_point_model():
    cur = {"proximal_axial": 0.2, "distal_axial": 0.2, "distal_side_x": 0.1}
    field = [-3.0, 0.0, 0.0]
    point = solve_reference(rod_from_yaml(PROTOTYPE, cur, field))
    errs = []
    for ell in (4e-3, 2e-3, 1e-3):
        spec = rod_with_sections_from_yaml(PROTOTYPE, cur, field, ell, 1.0)
        sol = solve_reference(spec)
        assert sol.converged
        errs.append(np.linalg.norm(sol.tip_position - point.tip_position))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 2e-3  # O(ell) convergence
    real = rod_with_sections_from_yaml(PROTOTYPE, cur, field, {"proximal": 0.01855, "distal": 0.01905}, 5.0)
    sol = solve_reference(real)
    assert sol.converged and np.all(np.isfinite(sol.positions(np.linspace(0, real.length, 50))))
    with pytest.raises(ValueError):
        rod_with_sections_from_yaml(PROTOTYPE, cur, field, {"nope": 0.01})
