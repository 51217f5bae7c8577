"""Numerical-stability stress suite of the deflection model (issue 5, section 4).

Every solve of valid input must either converge to an equilibrium that the
independent check of :mod:`tests.stress.balance` confirms, or report
``converged=False`` with finite numbers everywhere; it must never raise.
Cases that should converge assert that they did, and the prototype-like
strategies converge at a floor rate. Beyond that: continuity in the inputs away from bifurcations, mirror
symmetry, equivariance under rotations about the clamp axis, and a long
warm-started random walk without drift, unreported jumps or memory growth.

The whole module runs in well under a minute on two shared cores: the
hypothesis tests have bounded ``max_examples`` and no deadline.
"""

from __future__ import annotations

import copy
import gc
import math
import os
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from magcath_ros.model import DeflectionModel, Solution, catheter_from_dict, load_catheter
from magcath_ros.model.catheter import catheter_to_dict
from tests.stress.balance import (
    build_loads,
    check_equilibrium,
    energy_hessian,
    potential_energy,
    rebuild_kinematics,
    rodrigues,
)

PROTOTYPE = Path(__file__).resolve().parents[2] / "msg_config" / "prototype.yaml"
RESIDUAL_RTOL = 1e-8  # the model solves to 1e-10 of its load scale; the check allows rounding on top
KINEMATIC_RTOL = 1e-9  # of the length, for positions rebuilt from the angles
MAX_FIELD = 7.0  # T
SCANNER_FIELD = 3.0  # T: the prototype's scanner

# STRESS_EXAMPLES=2000 runs a deep search offline; CI keeps the default.
EXAMPLES = int(os.environ.get("STRESS_EXAMPLES", "60"))
FAST = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SOME = settings(max_examples=max(1, 2 * EXAMPLES // 3), deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- cases ---------------------------------------------------------------------


@dataclass
class Case:
    """One solve: a description, a model of it, currents (coil order) and a field."""

    description: dict[str, Any]
    segments: int
    scheme: str
    currents: np.ndarray
    field: np.ndarray
    enforce_limits: bool = True

    def model(self) -> DeflectionModel:
        return DeflectionModel(catheter_from_dict(self.description), segments=self.segments, scheme=self.scheme)

    def coil_axes(self) -> np.ndarray:
        return np.array([c["axis"] for s in self.description["coil_sets"] for c in s["coils"]], dtype=float)

    def limits(self) -> np.ndarray:
        return np.array([c["max_current"] for s in self.description["coil_sets"] for c in s["coils"]])


def prototype_description() -> dict[str, Any]:
    return catheter_to_dict(load_catheter(PROTOTYPE))


def unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


def coil_set(name: str, position: float, axes: list[list[float]], mass: float) -> dict[str, Any]:
    """A set of coils with the prototype's turns and areas (axial first, then side coils)."""
    turns_area = [(130.0, 1.555e-5), (30.0, 3.11e-5), (30.0, 3.11e-5)]
    coils = [
        {"name": f"{name}_{i}", "turns": t, "area": a, "axis": list(axis), "max_current": 0.2}
        for i, (axis, (t, a)) in enumerate(zip(axes, turns_area, strict=False))
    ]
    return {"name": name, "position": position, "mass": mass, "coils": coils}


finite = {"allow_nan": False, "allow_infinity": False}
directions = st.lists(st.floats(-1.0, 1.0, **finite), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 1e-3)
standard_axes = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]


@st.composite
def descriptions(draw: st.DrawFn, two_sets: bool, sections: bool = False) -> dict[str, Any]:
    """A catheter 20 mm to 1 m long, E 1-50 MPa, gravity on or off, one or two coil sets;
    with ``sections``, maybe coil sections of real length, stiffer or softer than the
    tube, and a uniform rest curvature of up to 2 rad over the length."""
    length = math.exp(draw(st.floats(math.log(0.02), math.log(1.0))))
    outer = draw(st.sampled_from([1.0e-3, 3.18e-3, 5.0e-3]))
    gravity = draw(
        st.one_of(
            st.just([0.0, 0.0, 0.0]),
            st.just([0.0, 0.0, 9.81]),
            directions.map(lambda v: (9.81 * unit(v)).tolist()),
        )
    )

    def axes() -> list[list[float]]:
        if draw(st.booleans()):
            return standard_axes
        return [unit(draw(directions)).tolist() for _ in range(3)]

    mass = draw(st.sampled_from([0.0, 3.0e-4, 3.0e-3]))
    sets = [coil_set("tip", length, axes(), mass)]
    if two_sets:
        fraction = draw(st.floats(0.15, 0.9))
        sets.insert(0, coil_set("mid", fraction * length, axes(), mass))
    tube: dict[str, Any] = {
        "length": length,
        "outer_diameter": outer,
        "inner_diameter": 0.62 * outer,
        "youngs_modulus": draw(st.floats(1.0e6, 50.0e6)),
        "poisson_ratio": 0.47,
        "density": draw(st.sampled_from([1000.0, 1120.0, 2000.0])),
    }
    if sections and draw(st.booleans()):
        room = [s["position"] - (sets[i - 1]["position"] if i else 0.0) for i, s in enumerate(sets)]
        for s, space in zip(sets, room, strict=True):
            s["length"] = draw(st.floats(0.05, 0.9)) * space
            s["stiffness_factor"] = draw(st.floats(0.5, 5.0))
    if sections and draw(st.booleans()):
        tube["rest_curvature"] = [draw(st.floats(-2.0, 2.0)) / length for _ in range(3)]
    tip_force = draw(st.sampled_from([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, -2e-3, 1e-3]]))
    return {
        "catheter": tube,
        "environment": {"fluid_density": draw(st.sampled_from([0.0, 1000.0])), "gravity": gravity},
        "coil_sets": sets,
        "external_loads": {"tip_force": tip_force, "tip_moment": [0.0, 0.0, 0.0]},
    }


def current_values(limit: float, beyond: bool) -> st.SearchStrategy[float]:
    """Currents anywhere within and at the limit (or up to 5 times it when ``beyond``)."""
    top = 5.0 * limit if beyond else limit
    return st.one_of(st.sampled_from([-top, -limit, 0.0, limit, top]), st.floats(-top, top))


@st.composite
def fields(draw: st.DrawFn, axes: np.ndarray, max_field: float = MAX_FIELD) -> np.ndarray:
    """0-7 T (0-``max_field``) in any direction, or along or against a coil's (undeformed)
    axis, maybe tilted a hair."""
    magnitude = draw(st.one_of(st.sampled_from([0.0, SCANNER_FIELD, max_field]), st.floats(0.0, max_field)))
    if draw(st.booleans()):
        direction = unit(draw(directions))
    else:
        direction = draw(st.sampled_from([-1.0, 1.0])) * axes[draw(st.integers(0, len(axes) - 1))]
        tilt = draw(st.sampled_from([0.0, 1e-9, 1e-4]))
        direction = unit(direction + tilt * np.array([0.6, -0.8, 0.0]))
    return magnitude * direction


@st.composite
def cases(draw: st.DrawFn, beyond: bool = False, max_segments: int = 500, max_field: float = MAX_FIELD) -> Case:
    segments = draw(st.one_of(st.integers(1, 40), st.integers(41, max_segments)))
    description = draw(descriptions(two_sets=segments > 1 and draw(st.booleans()), sections=segments >= 4))
    case = Case(description, segments, draw(st.sampled_from(["midpoint", "paper"])), np.zeros(0), np.zeros(3))
    case.currents = np.array([draw(current_values(lim, beyond)) for lim in case.limits()])
    case.field = draw(fields(case.coil_axes(), max_field))
    case.enforce_limits = not beyond
    return case


# -- checks --------------------------------------------------------------------


def note(what: str) -> None:
    """A hypothesis event (in the statistics), when inside a hypothesis test."""
    if currently_in_test_context():
        event(what)


def assert_finite(sol: Solution) -> None:
    for name in ("positions", "rotations", "angles"):
        value = getattr(sol, name)
        assert np.all(np.isfinite(value)), f"{name} not finite: {sol.message}"
    assert math.isfinite(sol.residual) and math.isfinite(sol.solve_time)


def assert_valid(case: Case, model: DeflectionModel, sol: Solution, must_converge: bool = False) -> None:
    """Converged and independently in equilibrium, or (unless ``must_converge``: a case
    that should converge) not converged, finite and saying why."""
    assert_finite(sol)
    if must_converge:
        assert sol.converged, f"a case that should converge did not: {sol.message}"
    if not sol.converged:
        note(f"not converged: {sol.message.split(':')[0]}")
        assert sol.message, "a failed solve must say why"
        return
    note("converged")
    length = case.description["catheter"]["length"]
    check = check_equilibrium(
        case.description,
        model.arc_lengths,
        case.scheme,
        sol.currents,
        sol.field,
        sol.angles,
        sol.positions,
        sol.rotations,
    )
    assert check.position_error <= KINEMATIC_RTOL * length, check.position_error
    assert check.rotation_error <= KINEMATIC_RTOL * 10, check.rotation_error
    assert check.relative_residual <= RESIDUAL_RTOL, (check.relative_residual, check.scale)
    orthonormal = np.einsum("kab,kac->kbc", sol.rotations, sol.rotations) - np.eye(3)
    assert np.max(np.abs(orthonormal)) < 1e-9


def solve_and_check(case: Case, initial: Solution | None = None, must_converge: bool = False) -> Solution:
    model = case.model()
    sol = model.solve(case.currents, case.field, initial=initial, enforce_limits=case.enforce_limits)
    assert_valid(case, model, sol, must_converge)
    return sol


# -- every case: verified or honestly failed --------------------------------------


@FAST
@given(cases())
def test_within_limits_converges_verified_or_fails_finite(case: Case) -> None:
    solve_and_check(case)


@FAST
@given(cases(beyond=True))
def test_beyond_limits_converges_verified_or_fails_finite(case: Case) -> None:
    solve_and_check(case)


@SOME
@given(cases(max_segments=60), st.data())
def test_warm_start_from_another_load_is_verified(case: Case, data: st.DataObject) -> None:
    """A warm start from the solution of other currents and field lands on a verified state."""
    model = case.model()
    first = model.solve(case.currents, case.field)
    assume(first.converged)
    other = np.array([data.draw(current_values(lim, False)) for lim in case.limits()])
    field = data.draw(fields(case.coil_axes()))
    sol = model.solve(other, field, initial=first)
    assert_valid(Case(case.description, case.segments, case.scheme, other, field), model, sol)


def test_beyond_limits_is_a_value_error_when_enforced() -> None:
    model = DeflectionModel(load_catheter(PROTOTYPE))
    with pytest.raises(ValueError, match="exceeds its limit"):
        model.solve({"distal_axial": 0.2000001}, (-3.0, 0.0, 0.0))


@pytest.mark.parametrize("scheme", ["midpoint", "paper"])
@pytest.mark.parametrize("sign", [-1.0, 1.0])
@pytest.mark.parametrize("coil", range(6))
@pytest.mark.parametrize("tilt", [0.0, 1e-6])
def test_field_along_each_coil_axis(scheme: str, sign: float, coil: int, tilt: float) -> None:
    """Aligned and anti-aligned fields (torque-free at rest; anti-aligned is unstable):
    each converges (to the straight state, or to the turned one the tilt leads to)."""
    description = prototype_description()
    case = Case(description, 27, scheme, np.zeros(6), np.zeros(3))
    case.currents[coil] = 0.2
    case.field = MAX_FIELD * sign * unit(case.coil_axes()[coil] + tilt * np.array([0.6, -0.8, 0.0]))
    solve_and_check(case, must_converge=True)


@pytest.mark.parametrize("segments", [1, 2, 3, 4, 500])
def test_extreme_segment_counts(segments: int) -> None:
    """The fewest segments a description allows, and many: point sets from N = 1, the
    prototype's sections (four intervals) from N = 4. Each converges."""
    description = prototype_description()
    if segments < 4:
        for s in description["coil_sets"]:
            s.pop("length", None)
            s.pop("stiffness_factor", None)
    if segments == 1:
        description["coil_sets"] = description["coil_sets"][1:]  # only the tip set
    currents = np.full(len([c for s in description["coil_sets"] for c in s["coils"]]), 0.2)
    for scheme in ("midpoint", "paper"):
        solve_and_check(Case(description, segments, scheme, currents, np.array([-3.0, 0.0, 0.0])), must_converge=True)


def test_too_few_segments_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="too few"):
        DeflectionModel(load_catheter(PROTOTYPE), segments=1)


# -- convergence rates of prototype-like scenes ----------------------------------------

# The hypothesis tests above and below accept an honest failure, and the symmetry and
# continuity tests skip (``assume``) a case whose solve failed: had every solve failed,
# they would all pass. So the prototype-like strategies must converge at a floor rate.
# The draws are derandomized but not fixed: hypothesis mixes the literals of every local
# module imported so far into its draws, so the cases drawn depend on which test files
# (and the modules they import) came first. The floor therefore holds for any draw of
# RATE_DRAWS cases: `bench/convergence_rate.py` measures each strategy's rate on many
# random draws and the chance that a sound solver falls below the floor by chance
# (bench/results/convergence_rate.md), while a solver that stopped converging on one case
# in ten fails it.
RATE_DRAWS = 200
RATE_FLOOR = 0.95


def convergence_rate(strategy: st.SearchStrategy[Any], converges: Any) -> float:
    """The fraction of RATE_DRAWS fixed draws of ``strategy`` on which ``converges`` is True."""
    outcomes: list[bool] = []

    @settings(
        max_examples=RATE_DRAWS, derandomize=True, database=None, deadline=None, phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )  # fmt: skip
    @given(strategy)
    def draw(value: Any) -> None:
        outcomes.append(bool(converges(value)))

    draw()
    assert len(outcomes) >= RATE_DRAWS // 2, f"only {len(outcomes)} draws"
    return sum(outcomes) / len(outcomes)


def test_symmetric_cases_converge_at_the_floor_rate() -> None:
    """Cold solves of the symmetry tests' scenes (prototype-like loads, up to 3 T)."""
    rate = convergence_rate(symmetric_cases(), lambda c: c.model().solve(c.currents, c.field).converged)
    assert rate >= RATE_FLOOR, f"{rate:.0%} of the symmetric cases converged"


def test_prototype_inputs_converge_at_the_floor_rate() -> None:
    """Cold solves of the continuity test's scenes (the prototype, 0.5-7 T)."""

    rate = convergence_rate(st.tuples(*PROTOTYPE_INPUTS), lambda inputs: prototype_solve(inputs).converged)
    assert rate >= RATE_FLOOR, f"{rate:.0%} of the prototype's inputs converged"


# -- continuity ------------------------------------------------------------------


#: The prototype under currents within its limits in 0.5-7 T from any direction not far
#: off the plane of the clamp (currents, field magnitude, azimuth, elevation, scheme).
PROTOTYPE_INPUTS = (
    st.lists(st.floats(-0.2, 0.2), min_size=6, max_size=6),
    st.floats(0.5, MAX_FIELD),
    st.floats(0.0, 2 * math.pi),
    st.floats(-0.5, 0.5),
    st.sampled_from(["midpoint", "paper"]),
)


def prototype_field(magnitude: float, azimuth: float, elevation: float) -> np.ndarray:
    return magnitude * np.array(
        [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
    )


def prototype_solve(inputs: tuple[list[float], float, float, float, str]) -> Solution:
    """A cold solve of the prototype at N = 20 under one draw of PROTOTYPE_INPUTS."""
    currents, magnitude, azimuth, elevation, scheme = inputs
    model = DeflectionModel(catheter_from_dict(prototype_description()), segments=20, scheme=scheme)
    return model.solve(np.array(currents), prototype_field(magnitude, azimuth, elevation))


@SOME
@given(*PROTOTYPE_INPUTS)
def test_tiny_input_change_gives_tiny_shape_change(
    currents: list[float], magnitude: float, azimuth: float, elevation: float, scheme: str
) -> None:
    """Away from bifurcations the shape is differentiable in the currents: the
    responses to delta and 2 delta, from cold solves, are in ratio 2.

    Bifurcations excluded: a coil set whose net moment at rest points against
    the field (cosine below -0.5: the straight state is, or is near, an
    unstable torque-free one, where the deep search found 8 mm jumps), and
    cases where a cold solve reports a fold.
    """
    description = prototype_description()
    model = DeflectionModel(catheter_from_dict(description), segments=20, scheme=scheme)
    field = prototype_field(magnitude, azimuth, elevation)
    c0 = np.array(currents)
    assume(not near_antialignment(model, c0, field))
    direction = np.array([1.0, -0.5, 0.3, -1.0, 0.7, 0.2])
    delta = 2e-5
    sols = [model.solve(np.clip(c0 + t * delta * direction, -0.2, 0.2), field) for t in (0.0, 1.0, 2.0)]
    assume(all(s.converged for s in sols))
    assume(np.all(np.abs(c0 + 2 * delta * direction) <= 0.2))
    d1 = sols[1].positions - sols[0].positions
    d2 = sols[2].positions - sols[0].positions
    length = model.arc_lengths[-1]
    assert np.max(np.abs(d2)) < 1e-2 * length, "a 2e-5 A change moved the catheter by over 1% of its length"
    assert np.max(np.abs(d2 - 2.0 * d1)) <= 2e-2 * np.max(np.abs(d2)) + 1e-9 * length


def near_antialignment(model: DeflectionModel, currents: np.ndarray, field: np.ndarray) -> bool:
    """Whether the unloaded state is, or is near, an unstable one: a bifurcation, where
    solutions need not depend smoothly on the inputs. That is a coil set's moment pointing
    against the field, or a dead force (weight, buoyancy, the tip force) against the tube
    (compressing it: a catheter standing up under its weight buckles), each with a cosine
    below -0.5. Both are taken in the rest shape's frames (a rest curvature of up to 2 rad
    turns a coil by as much): a point set's at its node, a section's and the tube's weight
    on each segment."""
    loads = build_loads(catheter_to_dict(model.catheter), model.arc_lengths, currents, field)
    R, _ = rebuild_kinematics(loads.rest_angles, np.diff(model.arc_lengths))
    R_mid = R[:-1] @ rodrigues(0.5 * loads.rest_angles)
    moments = np.concatenate([
        np.einsum("kab,kb->ka", R, loads.node_moment_local),
        np.einsum("kab,kb->ka", R_mid, loads.segment_moment_local),
    ])  # fmt: skip
    forces = np.concatenate([loads.node_force, loads.segment_force])
    tangents = np.concatenate([R[:, :, 2], R_mid[:, :, 2]])
    field = np.broadcast_to(np.asarray(field, dtype=float), moments.shape)
    return bool(np.any(_against(moments, field)) or np.any(_against(forces, tangents)))


def _against(vectors: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Per row, whether the vector points against the direction (cosine below -0.5); False
    where either is zero."""
    size = np.linalg.norm(vectors, axis=1) * np.linalg.norm(directions, axis=1)
    return (size > 0.0) & (np.einsum("ka,ka->k", vectors, directions) <= -0.5 * size)


# -- symmetry ----------------------------------------------------------------------

MIRROR_X = np.diag([-1.0, 1.0, 1.0])


def transformed(description: dict[str, Any], Q: np.ndarray, pseudo_sign: float) -> dict[str, Any]:
    """The description with coil axes, rest curvature and loads mapped by Q (a rotation,
    or a reflection with ``pseudo_sign=-1`` for the pseudovectors: coil moments, couples
    and the curvature, an angular rate of the body frame along the tube)."""
    out = copy.deepcopy(description)
    if "rest_curvature" in out["catheter"]:
        out["catheter"]["rest_curvature"] = (pseudo_sign * Q @ np.asarray(out["catheter"]["rest_curvature"])).tolist()
    for s in out["coil_sets"]:
        for c in s["coils"]:
            c["axis"] = (pseudo_sign * Q @ np.asarray(c["axis"])).tolist()
    out["environment"]["gravity"] = (Q @ np.asarray(out["environment"]["gravity"])).tolist()
    loads = out["external_loads"]
    loads["tip_force"] = (Q @ np.asarray(loads["tip_force"])).tolist()
    loads["tip_moment"] = (pseudo_sign * Q @ np.asarray(loads["tip_moment"])).tolist()
    return out


def rotation_tolerance(model: DeflectionModel, length: float, *solutions: Solution) -> float:
    """1e-7 rad, or what the solutions' residuals leave free if that is more: a residual r
    (N m) leaves a segment's angles free by about r dz / k, with k the softest section
    stiffness (N m^2), so r L / k over the catheter; ten times that. A soft tube's twist
    (GJ of 3e-8 N m^2 at E = 1 MPa) is free by 1e-6 rad at a residual of 1e-12 N m."""
    k = float(np.min(np.diag(DeflectionModel.section_stiffness(model.catheter))))
    return max(1e-7, 10.0 * sum(s.residual for s in solutions) * length / k)


def rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def symmetric_cases() -> st.SearchStrategy[Case]:
    """Moderate cases (prototype-like loads: up to the scanner's 3 T) on which continuation is
    branch-stable. Up to 7 T, 2 of 30 random runs of the rotation test failed: once a scene
    and its turn on different equilibria (41 mm apart), once 1.3e-7 L apart at the solver's
    rtol (1.3e-11 L at rtol 1e-13). Validity up to 7 T is the other tests' job."""
    return cases(max_segments=60, max_field=SCANNER_FIELD).filter(lambda c: c.description["catheter"]["length"] <= 0.3)


@FAST
@given(symmetric_cases())
def test_mirrored_inputs_give_mirrored_shapes(case: Case) -> None:
    """Reflecting the whole scene in the y-z plane reflects the shape.

    The field and the coil moments are pseudovectors (B' = -M B, axis' = -M axis),
    gravity and the tip force vectors; expected p' = M p and R' = M R M.
    """
    model = case.model()
    assume(not near_antialignment(model, case.currents, case.field))  # a bifurcation: the branch is arbitrary
    sol = model.solve(case.currents, case.field)
    mirror = Case(transformed(case.description, MIRROR_X, -1.0), case.segments, case.scheme, case.currents, np.zeros(3))
    mirror.field = -MIRROR_X @ case.field
    msol = mirror.model().solve(mirror.currents, mirror.field)
    assume(sol.converged and msol.converged)
    length = case.description["catheter"]["length"]
    assert np.max(np.abs(msol.positions - sol.positions @ MIRROR_X)) <= 1e-7 * length
    tolerance = rotation_tolerance(model, length, sol, msol)
    assert np.max(np.abs(msol.rotations - MIRROR_X @ sol.rotations @ MIRROR_X)) <= tolerance


@pytest.mark.parametrize("scheme", ["midpoint", "paper"])
@pytest.mark.parametrize(("distal", "proximal"), [(0.2, 0.2), (0.2, -0.2), (0.13, 0.05), (-0.2, 0.0)])
def test_reversed_axial_currents_mirror_planar_shapes(scheme: str, distal: float, proximal: float) -> None:
    """The paper's planar cases: 1-a mirrors 1-d and 1-b mirrors 1-c (x -> -x)."""
    model = DeflectionModel(load_catheter(PROTOTYPE), segments=27, scheme=scheme)
    field = (-3.0, 0.0, 0.0)
    a = model.solve({"distal_axial": distal, "proximal_axial": proximal}, field)
    b = model.solve({"distal_axial": -distal, "proximal_axial": -proximal}, field)
    assert a.converged and b.converged
    assert np.max(np.abs(a.positions[:, 1])) < 1e-12, "planar case left its plane"
    assert np.max(np.abs(b.positions - a.positions @ MIRROR_X)) < 1e-9


@FAST
@given(symmetric_cases(), st.floats(-math.pi, math.pi))
def test_rotation_about_clamp_axis_rotates_the_shape(case: Case, angle: float) -> None:
    """Field, gravity, tip loads and coil axes turned by Q about z: p' = Q p, R' = Q R Q^T."""
    Q = rotation_z(angle)
    model = case.model()
    assume(not near_antialignment(model, case.currents, case.field))  # a bifurcation: the branch is arbitrary
    sol = model.solve(case.currents, case.field)
    turned = Case(transformed(case.description, Q, 1.0), case.segments, case.scheme, case.currents, Q @ case.field)
    tsol = turned.model().solve(turned.currents, turned.field)
    assume(sol.converged and tsol.converged)
    length = case.description["catheter"]["length"]
    assert np.max(np.abs(tsol.positions - sol.positions @ Q.T)) <= 1e-7 * length
    assert np.max(np.abs(tsol.rotations - Q @ sol.rotations @ Q.T)) <= rotation_tolerance(model, length, sol, tsol)


# -- stability off bifurcations --------------------------------------------------------


def stability_cases() -> dict[str, tuple[dict[str, Any], list[float], list[float]]]:
    """Inputs a hair off a bifurcation, whose straight state is unstable: (description,
    currents, field). A cold solve ramps the loads from zero and must follow the
    imperfection onto the stable (buckled or turned) branch, as the Kirchhoff reference does."""
    compressed = prototype_description()
    compressed["external_loads"]["tip_force"] = [1e-6, 0.0, -1.0]  # 230 times the Euler load (4.3 mN)
    tilt = 1e-6 * np.array([0.6, -0.8, 0.0])
    return {
        "tip compression with a 1e-6 N side load": (compressed, [0.0] * 6, [0.0, 0.0, 0.0]),
        "distal axial coil anti-aligned, field tilted 1e-6": (
            prototype_description(),
            [0.0, 0.0, 0.0, 0.2, 0.0, 0.0],
            (3.0 * (np.array([0.0, 0.0, -1.0]) + tilt)).tolist(),
        ),
        "distal side_x coil anti-aligned, field tilted 1e-6": (
            prototype_description(),
            [0.0, 0.0, 0.0, 0.0, 0.2, 0.0],
            (3.0 * (np.array([-1.0, 0.0, 0.0]) + tilt)).tolist(),
        ),
    }


@pytest.mark.parametrize("name", sorted(stability_cases()))
def test_cold_solve_off_a_bifurcation_is_stable(name: str) -> None:
    """The energy Hessian (independent, by finite differences, N = 8) at the cold
    solution has no clearly negative eigenvalue, unless the solution says it
    is unstable (``stable=False``, a documented limitation): then the Hessian
    must confirm that."""
    description, currents, field = stability_cases()[name]
    model = DeflectionModel(catheter_from_dict(description), segments=8)
    sol = model.solve(currents, field)
    assert_valid(Case(description, 8, "midpoint", np.array(currents), np.array(field)), model, sol)
    assert sol.converged, sol.message

    def energy(x: np.ndarray) -> float:
        return potential_energy(description, model.arc_lengths, sol.currents, sol.field, x)

    eig = np.linalg.eigvalsh(energy_hessian(energy, sol.angles.reshape(-1), 1e-4))
    if not sol.stable:
        assert "unstable" in sol.message
        assert eig[0] < 0.0, f"flagged unstable, but the Hessian's eigenvalues are {eig[0]:.3g} .. {eig[-1]:.3g}"
        return
    assert eig[0] > -1e-3 * eig[-1], (
        f"unstable equilibrium returned as stable: Hessian eigenvalues {eig[0]:.3g} .. {eig[-1]:.3g} J/rad^2, "
        f"tip {sol.positions[-1].tolist()}"
    )


def test_prototype_cases_are_stable() -> None:
    """The check above accepts the paper's cases (no false alarm)."""
    description = prototype_description()
    model = DeflectionModel(catheter_from_dict(description), segments=8)
    for currents in ({"distal_axial": 0.2, "proximal_axial": 0.2}, {"distal_axial": 0.2, "distal_side_x": -0.2}):
        sol = model.solve(currents, (-3.0, 0.0, 0.0))

        def energy(x: np.ndarray, sol: Solution = sol) -> float:
            return potential_energy(description, model.arc_lengths, sol.currents, sol.field, x)

        eig = np.linalg.eigvalsh(energy_hessian(energy, sol.angles.reshape(-1), 1e-4))
        assert eig[0] > 0.0, eig[0]


# -- a long warm-started walk --------------------------------------------------------

# Warm-start paths whose last step leaves a branch that ends (the catheter would snap):
# the warm solve returns converged=False although a cold solve of the same input converges.
WARM_PATHS = {
    # Found by the walk below (seed 5, step 4858): the third step leaves the +y branch at
    # a fold (load fraction 0.04 of the step); the cold solve lands on the -y branch.
    "fold": (
        [0.07, 0.1, 0.0, 0.0, 0.04, 0.0],
        [0.0717, 0.0956, -0.0365, 0.0009, 0.0356, 0.0313],
        [0.0702, 0.0985, -0.0332, 0.0047, 0.0312, 0.0371],
    ),
    # Found by bench/skipping.py (joystick sweep): distal_side_x alone is anti-aligned with
    # the field, so the straight catheter is a torque-free, unstable equilibrium; the next
    # command's warm solve from it stalls, the cold solve bends the catheter 58 mm.
    "unstable start": (
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.16829419696157932, 0.0],
        [0.0012566039883352609, 0.0, 0.0, 0.006282151815625659, 0.17030107098621575, 0.0],
    ),
}


@pytest.mark.parametrize("scheme", ["midpoint", "paper"])
@pytest.mark.parametrize("path", sorted(WARM_PATHS))
def test_warm_start_that_must_snap_lands_on_an_equilibrium(scheme: str, path: str) -> None:
    """Past the end of the warm start's branch the solve must still find an
    equilibrium (the snapped state), as a cold solve of the same input does."""
    description = prototype_description()
    model = DeflectionModel(catheter_from_dict(description), segments=27, scheme=scheme)
    field = np.array([-3.0, 0.0, 0.0])
    sol = None
    for currents in WARM_PATHS[path]:
        sol = model.solve(currents, field, initial=sol)
        assert_valid(Case(description, 27, scheme, np.array(currents), field), model, sol)
    assert model.solve(WARM_PATHS[path][-1], field).converged
    assert sol is not None and sol.converged, sol.message


def reflect_into(currents: np.ndarray, limit: np.ndarray) -> np.ndarray:
    currents = np.where(currents > limit, 2 * limit - currents, currents)
    return np.where(currents < -limit, -2 * limit - currents, currents)


def resident_bytes() -> int:
    """Resident set size of this process (Linux), bytes."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


# A step of the walk that moves the catheter by more than JUMP_CHECK is checked for a jump.
# At 636be86 the median step moved it 1.4 mm and the 99th percentile 7.5 mm; 533 steps moved
# it over 5 mm. Followed in 16 substeps, no substep of a continuous one moved it by more
# than 0.18 of the whole step (near folds; 1/16 if the path were uniform), while one
# substep carried 0.87-1.07 of each of the three reported snaps (18-32 mm).
JUMP_CHECK = 5e-3  # m
JUMP_SUBSTEPS = 16
JUMP_FRACTION = 0.5  # of a step's displacement, in one substep: a jump


def assert_no_unreported_jump(model: DeflectionModel, previous: Solution, sol: Solution, step: int) -> None:
    """A warm step that moved the catheter far either says why (a snap or buckling: the
    solver's message) or is continuous: following its currents in small warm substeps
    from the previous equilibrium lands where it landed, no substep carrying most of
    the way. A jump to another branch that the solver did not report fails."""
    moved = float(np.max(np.abs(sol.positions - previous.positions)))
    if sol.message or moved <= JUMP_CHECK:
        return
    chain = previous
    for t in np.linspace(0.0, 1.0, JUMP_SUBSTEPS + 1)[1:]:
        last, chain = chain, model.solve(previous.currents + t * (sol.currents - previous.currents), sol.field,
                                         initial=chain)  # fmt: skip
        assert chain.converged, f"step {step}: a substep at {t:.3g} of it did not converge: {chain.message}"
        substep = float(np.max(np.abs(chain.positions - last.positions)))
        assert substep <= JUMP_FRACTION * moved, (
            f"step {step}: an unreported jump: the warm solve moved the catheter {moved * 1e3:.3g} mm and said "
            f"nothing, {substep * 1e3:.3g} mm of it in the substep to {t:.3g} of the step"
        )
    gap = float(np.max(np.abs(chain.positions - sol.positions)))
    assert gap <= 1e-6, f"step {step}: an unreported jump, {gap * 1e3:.3g} mm from the continuous path"


@pytest.mark.slow  # wall-clock heavy: .ci/run must stay under 8 min (python -m pytest -m slow)
def test_random_walk_of_10000_warm_solves_has_no_drift_and_no_memory_growth() -> None:
    """10,000 warm-started solves along a random walk of the currents (steps of
    2% of the limit, reflected at the limits) in 3 T.

    Every solve must converge, and no step may jump to another branch unreported
    (:func:`assert_no_unreported_jump`). At checkpoints the warm solution passes the
    independent check and agrees with a cold solve, unless the two sit on
    different branches of a bistable state (hysteresis, not drift: both then
    pass the check and differ by far more than any drift would; the warm branch
    was reached continuously or by reported snaps).

    Memory: tracemalloc (which slows solves threefold) traces two windows of
    500 solves, after the warm-up and at the end; from the 100th solve of a
    window (when whatever the model keeps from one solve to the next is traced
    memory too) to its end, traced memory may grow by no more than a few bytes
    per solve (well under one small array per solve), and the resident size
    may not grow by more than 4 MB over the walk.

    A failed warm solve is recorded with its inputs and the walk goes on from a
    cold solve, so that one failure does not hide the other properties.
    """
    description = prototype_description()
    model = DeflectionModel(catheter_from_dict(description), segments=27)
    rng = np.random.default_rng(5)
    field = np.array([-3.0, 0.0, 0.0])
    steps, checkpoint, window, settle = 10_000, 1_000, 500, 100
    traced = {1_000: 1_000 + window, steps - window: steps}  # window start -> end
    currents = np.zeros(6)
    sol = model.solve(currents, field)
    growth: list[int] = []
    failures: list[tuple[int, list[float], list[float], str]] = []
    branches, drift, rss = 0, 0.0, {}
    for i in range(1, steps + 1):
        if i in traced:
            tracemalloc.start()
        if i - settle in traced:  # bounded caches refilled with traced memory by now
            gc.collect()
            window_start = tracemalloc.get_traced_memory()[0]
        previous = sol
        currents = reflect_into(currents + rng.normal(0.0, 0.004, 6), model.max_currents)
        sol = model.solve(currents, field, initial=previous)
        if sol.converged:
            assert_no_unreported_jump(model, previous, sol, i)
        start, previous = previous.currents, None
        if not sol.converged:
            assert_finite(sol)
            failures.append((i, start.tolist(), currents.tolist(), sol.message))
            sol = model.solve(currents, field)
        if i in traced.values():
            gc.collect()
            growth.append(tracemalloc.get_traced_memory()[0] - window_start)
            tracemalloc.stop()
        if i % checkpoint == 0:
            rss[i] = resident_bytes()
            assert_valid(Case(description, 27, "midpoint", currents, field), model, sol, must_converge=True)
            cold = model.solve(currents, field)
            assert cold.converged
            gap = float(np.max(np.abs(cold.positions - sol.positions)))
            if gap > 1e-4:
                branches += 1  # another branch; both are verified equilibria
                assert_valid(Case(description, 27, "midpoint", currents, field), model, cold, must_converge=True)
            else:
                drift = max(drift, gap)
    assert drift < 1e-9, drift
    assert branches < steps // checkpoint, "the walk never met the cold solution"
    # One solve's factorised Jacobian (about 21 kB at N = 27) may or may not be held at a
    # sampling point; a leak of one (N+1, 3) array per solve would add 300 kB.
    assert max(growth) < 64_000, f"traced memory grew by {growth} bytes over {window - settle} solves"
    assert rss[steps] - rss[checkpoint] < 4_000_000, rss
    assert not failures, f"{len(failures)} warm solves failed (step, from, to, message): {failures[:5]}"
