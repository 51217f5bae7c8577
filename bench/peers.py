"""Peers side by side at equal accuracy, in one run (issue 9, "Peers side by side").

Three planar cases of the prototype (``msg_config/prototype.yaml``), SI units, with
every coil set a point (its ``length`` set to 0: no peer models a finite coil
section, so the sets' torque and weight act at their positions here, for every solver):

* (i) a tip coil (the distal axial coil, 130 turns, 200 mA) in a perpendicular 3 T
  field, no gravity. Truth: the circular arc of tip angle theta = c cos(theta),
  c = m B L / (E I), in closed form.
* (ii) Mattiasson's lateral dead tip loads, alpha = P L^2 / (E I) = 1, 2, 5, 10, on the
  bare tube without gravity. Truth: the exact elastica (the reference below, which
  tests/test_reference.py checks against elliptic integrals to 1e-9 L; here also
  against Mattiasson's table, NOTES.md).
* (iii) the prototype's case 2-b: distal axial +0.2 A, distal side_x -0.2 A,
  B = (-3, 0, 0) T, the tube's buoyancy-corrected weight and the coil sets' weights.
  Truth: the Kirchhoff reference of ``bench/reference/kirchhoff.py`` at rtol 1e-12.

For each case and accuracy (0.1 mm and 0.01 mm of tip error against the truth) the
smallest N of our midpoint scheme and the smallest element count of OpenSeesPy that
meet it are found by an upward scan (the first count that meets it), then every
solver's time is measured in one loop, interleaved (each round times every solver
once, in a rotated order, each timed call right after an untimed one of the same
solver; medians over the rounds):

* ours, cold (from the straight catheter) and warm (from the equilibrium at 95 % of
  the currents; case (ii) has no currents: its tip load is part of the catheter, not
  an input of ``solve``, so there is nothing to warm-start from);
* OpenSeesPy (class ``OpenSeesRod``): a planar corotational model with
  ``elasticBeamColumn`` elements on the nodes our split uses (a node on every coil
  set), the area scaled by 1e4 (practically inextensible), the weights lumped at the
  nodes as dead nodal loads, the configuration-dependent magnetic couple by a secant
  iteration on the tip moment. Timed as driven best here: the model built before the
  timer, each solve from the undeformed state (``reset``), each secant step one Newton
  solve from the previous step's shape; and as in ``ENVIRONMENT.md`` (``wipe`` and
  rebuild, then one load step from straight, for every secant step), timer around all;
* for (iii) also the continuum reference at the loosest rtol that meets the accuracy
  (with and without load continuation) and PyElastica (a Cosserat rod relaxed by damped
  explicit dynamics, 79, 158 and 316 elements, run once each).

Run in the benchmark venv (``pip install -e '.[bench]'``: pyelastica and openseespy):

    PYTHONPATH=. .venv-bench/bin/python bench/peers.py [--rounds 101] [--no-pyelastica]
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import functools
import importlib.util
import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
from scipy.optimize import brentq

from bench.reference.kirchhoff import rod_from_yaml, solve_reference
from magcath_ros.model import Catheter, DeflectionModel, Solution, load_catheter
from magcath_ros.model.catheter import read_yaml

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
RESULTS = ROOT / "bench" / "results"
TARGETS = (1e-4, 1e-5)  # m of tip error
MAX_COUNT = 400  # the scans for N and for the element count stop here
GOAL_RATIO = 20.0
DEFAULT_SEGMENTS = 27  # the nodes' default N
WARM_FRACTION = 0.95
FIELD_2B = np.array([-3.0, 0.0, 0.0])
CURRENTS_2B = {"distal_axial": 0.2, "distal_side_x": -0.2}
MATTIASSON = {1: (0.05643, 0.30172), 2: (0.16064, 0.49346), 5: (0.38763, 0.71379), 10: (0.55500, 0.81061)}
NO_GRAVITY = (0.0, 0.0, 0.0)


# -- the cases --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One load case: the catheter (point coil sets), its inputs and the true tip position."""

    key: str
    title: str
    catheter: Catheter
    currents: Mapping[str, float]
    field: np.ndarray  # T, base frame
    truth: np.ndarray  # m, the tip, base frame
    truth_source: str


def point_sets(catheter: Catheter) -> Catheter:
    """The catheter with every coil set a point at its position (length 0, no section stiffening)."""
    sets = tuple(dataclasses.replace(s, length=0.0, stiffness_factor=1.0) for s in catheter.coil_sets)
    return dataclasses.replace(catheter, coil_sets=sets)


def prototype() -> Catheter:
    return point_sets(load_catheter(PROTOTYPE))


def reference_tip(**kwargs: object) -> np.ndarray:
    """The tip of the Kirchhoff reference at rtol 1e-12 (it reads the YAML itself; point coil sets)."""
    ref = solve_reference(rod_from_yaml(PROTOTYPE, **kwargs), rtol=1e-12)
    if not ref.converged:
        raise RuntimeError(f"the reference did not converge: {ref.message}")
    return ref.tip_position


def tip_coil_case() -> Case:
    """(i): the distal axial coil alone, 200 mA, B = 3 T along -x (perpendicular), no gravity."""
    full = prototype()
    distal = next(s for s in full.coil_sets if s.name == "distal")
    catheter = dataclasses.replace(full, gravity=NO_GRAVITY, coil_sets=(distal,))
    currents = {"distal_axial": 0.2}
    coil = next(c for c in distal.coils if c.name == "distal_axial")
    field_strength = 3.0
    tube = catheter.tube
    c = float(np.linalg.norm(coil.moment_per_ampere)) * currents["distal_axial"] * field_strength
    c *= tube.length / tube.bending_stiffness
    theta = brentq(lambda t: t - c * math.cos(t), 0.0, math.pi / 2, xtol=1e-15, rtol=1e-15)
    radius = tube.length / theta
    # The tip turns towards the field (-x), in the x-z plane.
    truth = np.array([-radius * (1.0 - math.cos(theta)), 0.0, radius * math.sin(theta)])
    return Case(
        "i",
        "(i) tip coil, 200 mA, perpendicular 3 T",
        catheter,
        currents,
        np.array([-field_strength, 0.0, 0.0]),
        truth,
        f"closed form: circular arc, theta = c cos(theta), c = m B L / (E I) = {c:.4f}, theta = {theta:.6f} rad",
    )


def mattiasson_case(alpha: int) -> Case:
    """(ii): the bare tube (no coil sets, no gravity) under a dead tip load P = alpha E I / L^2 along +x."""
    full = prototype()
    tube = full.tube
    force = alpha * tube.bending_stiffness / tube.length**2
    catheter = dataclasses.replace(full, gravity=NO_GRAVITY, coil_sets=(), tip_force=(force, 0.0, 0.0))
    zero = (0.0, 0.0, 0.0)
    truth = reference_tip(field=zero, tip_force=(force, 0.0, 0.0), tip_moment=zero, gravity=NO_GRAVITY)
    u, v = (tube.length - truth[2]) / tube.length, truth[0] / tube.length
    table_u, table_v = MATTIASSON[alpha]
    gap = max(abs(u - table_u), abs(v - table_v))
    return Case(
        f"ii-{alpha}",
        f"(ii) Mattiasson, alpha = {alpha}",
        catheter,
        {},
        np.zeros(3),
        truth,
        f"exact elastica (reference, rtol 1e-12): u/L = {u:.6f}, v/L = {v:.6f}; Mattiasson's table within {gap:.1e} L",
    )


def case_2b() -> Case:
    """(iii): case 2-b with gravity: the tube's net weight and the coil sets' weights."""
    truth = reference_tip(currents=CURRENTS_2B, field=FIELD_2B)
    return Case(
        "iii",
        "(iii) case 2-b with gravity",
        prototype(),
        CURRENTS_2B,
        FIELD_2B,
        truth,
        "Kirchhoff reference (bench/reference/kirchhoff.py), rtol 1e-12, point coil sets",
    )


def all_cases() -> list[Case]:
    return [tip_coil_case(), *(mattiasson_case(a) for a in MATTIASSON), case_2b()]


def tip_error(tip: np.ndarray, case: Case) -> float:
    return float(np.linalg.norm(np.asarray(tip) - case.truth))


# -- ours -------------------------------------------------------------------------------------------------------


def fewest_segments(catheter: Catheter) -> int:
    """Our split needs one segment per interval between coil sets."""
    length = catheter.tube.length
    return 1 + len({s.position for s in catheter.coil_sets if 0.0 < s.position < length})


class Ours:
    """Our midpoint scheme at ``segments``: the cold and warm solves of a case."""

    def __init__(self, case: Case, segments: int) -> None:
        self.case, self.segments = case, segments
        self.model = DeflectionModel(case.catheter, segments)
        self.solution = self.cold()
        if not (self.solution.converged and self.solution.stable):
            raise RuntimeError(f"{case.title}, N = {segments}: {self.solution.message}")
        self.error = tip_error(self.solution.tip_position, case)
        self.warm_start: Solution | None = None
        if case.currents:
            self.warm_start = self.model.solve({k: WARM_FRACTION * v for k, v in case.currents.items()}, case.field)
            warm = self.warm()
            gap = float(np.linalg.norm(warm.tip_position - self.solution.tip_position))
            if not (self.warm_start.converged and warm.converged) or gap > 1e-9:
                raise RuntimeError(f"{case.title}, N = {segments}: the warm solve does not reach the cold one")

    def cold(self) -> Solution:
        return self.model.solve(self.case.currents, self.case.field)

    def warm(self) -> Solution:
        return self.model.solve(self.case.currents, self.case.field, initial=self.warm_start)


# -- OpenSeesPy -------------------------------------------------------------------------------------------------


def import_opensees() -> ModuleType | None:
    """``openseespy.opensees``, or None when it is not installed.

    Its extension finds its bundled libraries through its run path, except
    ``libblas.so.3``, which the bundled ``liblapack.so.3`` asks for and nothing
    points at: ENVIRONMENT.md sets LD_LIBRARY_PATH to that directory, which takes
    effect only in a new process. Loading that one library by its path first does
    the same in this process: no re-exec, nothing left in the environment of children.
    """
    spec = importlib.util.find_spec("openseespylinux")
    if spec is None or spec.origin is None:
        return None
    ctypes.CDLL(str(Path(spec.origin).parent / "lib" / "libblas.so.3"))
    import openseespy.opensees as ops

    return ops


AREA_SCALE = 1e4  # the elements' area times this: practically inextensible, as our rod and the reference
SECANT_RTOL = 1e-9  # stop when |M - couple(M)| <= this times the couple's scale |mu| |B| (nm at the tip)
SECANT_STEPS = 40


@dataclass(frozen=True)
class OpenSeesResult:
    tip: np.ndarray  # m, base frame
    solves: int  # OpenSees analyses (secant steps)
    converged: bool


class OpenSeesRod:
    """The catheter in OpenSeesPy: planar (the x-z plane), corotational ``elasticBeamColumn``
    elements on the nodes of our split (``DeflectionModel.arc_lengths``, a node on every coil set).

    OpenSees' X is our z (along the clamped catheter), its Y our x, its Z our y, so its
    rotation is the turn about our y. Dead loads (each element's net weight, half at
    each of its nodes; the coil sets' weights; the tip force) are nodal loads in one
    pattern. The tip set's couple (R mu) x B depends on the tip's turn: a secant iteration
    on the tip moment M solves M = couple(turn(M)), from M = 0 and half the couple of the
    straight catheter (``ENVIRONMENT.md``). Only the tip set may carry current, and the
    loads must lie in the x-z plane (ValueError otherwise).
    """

    built: OpenSeesRod | None = None  # whose model OpenSees' one (global) domain holds

    def __init__(self, ops: ModuleType, case: Case, elements: int) -> None:
        cat = case.catheter
        tube = cat.tube
        self.ops, self.elements = ops, elements
        self.arc = DeflectionModel(cat, elements).arc_lengths
        self.E, self.I, self.A = tube.youngs_modulus, tube.second_moment, tube.wall_area * AREA_SCALE
        gravity = np.asarray(cat.gravity, dtype=float)
        nodal = np.zeros((elements + 1, 3))  # base frame, N
        weight = cat.distributed_load * np.diff(self.arc)[:, None]
        nodal[:-1] += 0.5 * weight
        nodal[1:] += 0.5 * weight
        self.mu_tip = np.zeros(3)  # A m^2, the tip set's moment in the tip frame
        for s in cat.coil_sets:
            node = int(np.argmin(np.abs(self.arc - s.position)))
            nodal[node] += s.mass * gravity
            mu = sum((c.moment_per_ampere * case.currents.get(c.name, 0.0) for c in s.coils), np.zeros(3))
            if node == elements:
                self.mu_tip += mu
            elif np.any(mu):
                raise ValueError(f"coil set {s.name!r} is not at the tip: only the tip set may carry current")
        nodal[-1] += np.asarray(cat.tip_force)
        self.field = np.asarray(case.field, dtype=float)
        tip_moment = np.asarray(cat.tip_moment)
        if nodal[:, 1].any() or self.field[1] or self.mu_tip[1] or tip_moment[[0, 2]].any():
            raise ValueError(f"{case.title}: not planar in the x-z plane")
        self.nodal = nodal
        self.dead_tip_moment = float(tip_moment[1])
        self.scale = float(np.linalg.norm(self.mu_tip) * np.linalg.norm(self.field))
        self.pattern = 1

    def couple(self, turn: float) -> float:
        """The moment about y on the tip: the dead tip moment and (R_y(turn) mu) x B, N m."""
        c, s = math.cos(turn), math.sin(turn)
        mu_x = c * self.mu_tip[0] + s * self.mu_tip[2]
        mu_z = -s * self.mu_tip[0] + c * self.mu_tip[2]
        return self.dead_tip_moment + mu_z * self.field[0] - mu_x * self.field[2]

    def build(self) -> None:
        """The model, its dead loads and the static analysis (one Newton load step)."""
        ops = self.ops
        ops.wipe()
        ops.model("basic", "-ndm", 2, "-ndf", 3)
        for i, s in enumerate(self.arc):
            ops.node(i + 1, float(s), 0.0)
        ops.fix(1, 1, 1, 1)
        ops.geomTransf("Corotational", 1)
        for i in range(self.elements):
            ops.element("elasticBeamColumn", i + 1, i + 1, i + 2, self.A, self.E, self.I, 1)
        ops.timeSeries("Constant", 1)
        ops.pattern("Plain", 1, 1)
        for i, f in enumerate(self.nodal):
            if f[0] or f[2]:
                ops.load(i + 1, float(f[2]), float(f[0]), 0.0)
        ops.system("BandGeneral")
        ops.numberer("RCM")
        ops.constraints("Plain")
        ops.test("NormDispIncr", 1e-12, 100)
        ops.algorithm("Newton")
        ops.integrator("LoadControl", 1.0)
        ops.analysis("Static")
        self.pattern = 1
        OpenSeesRod.built = self

    def analyse(self, moment: float, from_straight: bool) -> tuple[bool, float, np.ndarray]:
        """One Newton solve under the dead loads and a tip moment: (ok, the tip's turn, the tip)."""
        ops = self.ops
        if from_straight:
            self.build()
        if self.pattern > 1:
            ops.remove("loadPattern", self.pattern)
        self.pattern += 1
        ops.pattern("Plain", self.pattern, 1)
        ops.load(self.elements + 1, 0.0, 0.0, moment)
        ok = ops.analyze(1) == 0
        ux, uy, turn = ops.nodeDisp(self.elements + 1)
        return ok, turn, np.array([uy, 0.0, self.arc[-1] + ux])

    def solve(self, rebuild: bool = False) -> OpenSeesResult:
        """From the undeformed catheter. ``rebuild``: ENVIRONMENT.md's way, every secant
        step from a fresh model; else one model, each step from the last step's shape
        (the first from ``reset``, the undeformed state)."""
        if not rebuild:
            if OpenSeesRod.built is not self:
                self.build()
            self.ops.reset()
        ok, turn, tip = self.analyse(self.dead_tip_moment, rebuild)
        if not ok or self.scale == 0.0:
            return OpenSeesResult(tip, 1, ok)
        moments = [self.dead_tip_moment, 0.5 * self.couple(turn)]
        residuals = [moments[0] - self.couple(turn)]
        solves = 1
        while solves < SECANT_STEPS:
            ok, turn, tip = self.analyse(moments[-1], rebuild)
            solves += 1
            residuals.append(moments[-1] - self.couple(turn))
            if not ok or abs(residuals[-1]) <= SECANT_RTOL * self.scale:
                break
            slope = (residuals[-1] - residuals[-2]) / (moments[-1] - moments[-2])
            moments.append(moments[-1] - residuals[-1] / slope)
        return OpenSeesResult(tip, solves, ok and abs(residuals[-1]) <= SECANT_RTOL * self.scale)


# -- the searches -----------------------------------------------------------------------------------------------


def first_count(errors: Callable[[int], float], start: int, target: float) -> tuple[int, float] | None:
    """The first count from ``start`` up to MAX_COUNT whose error meets ``target``, with its error."""
    for n in range(start, MAX_COUNT + 1):
        err = errors(n)
        if err <= target:
            return n, err
    return None


def opensees_error(ops: ModuleType, case: Case, elements: int) -> float:
    result = OpenSeesRod(ops, case, elements).solve()
    return tip_error(result.tip, case) if result.converged else math.inf


# -- the continuum reference as a peer (case iii) ---------------------------------------------------------------

REFERENCE_RTOLS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


def loosest_reference(case: Case, target: float, continuation: bool) -> tuple[float, float] | None:
    """The loosest rtol of the reference whose tip meets ``target``: (rtol, its error)."""
    spec = rod_from_yaml(PROTOTYPE, CURRENTS_2B, FIELD_2B)
    for rtol in REFERENCE_RTOLS:
        ref = solve_reference(spec, rtol=rtol, continuation=continuation)
        err = tip_error(ref.tip_position, case)
        if ref.converged and err <= target:
            return rtol, err
    return None


# -- timing -----------------------------------------------------------------------------------------------------


@dataclass
class Timed:
    """A solver to time: ``setup`` (untimed) before each call of ``run`` (timed)."""

    label: str
    run: Callable[[], object]
    setup: Callable[[], object] | None = None
    times: list[float] = dataclasses.field(default_factory=list)

    @property
    def median(self) -> float:
        return statistics.median(self.times)


def time_interleaved(items: list[Timed], rounds: int) -> None:
    """Each round times every item once, the order rotated by one each round.

    Before each timed call: the item's setup and one untimed call, so that every
    solver is timed with its own code and data in the caches. On this shared machine
    a solve timed right after another solver (or a pause) took 2-5 times as long as
    back to back, the most for the shortest solves; the warm call gives every solver
    the same footing, and the interleaving spreads the machine's load over all alike.
    """
    for r in range(rounds):
        for k in range(len(items)):
            item = items[(k + r) % len(items)]
            if item.setup:
                item.setup()
            item.run()
            start = time.perf_counter()
            item.run()
            item.times.append(time.perf_counter() - start)


# -- PyElastica (case iii, as before) ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Relaxation:
    """PyElastica's damped run: the wall time from which the tip stayed within each target (inf: never)."""

    elements: int
    dt: float  # s
    within: dict[float, float]  # target (m) -> s of wall time
    final_error: float  # m
    note: str


def pyelastica_run(case: Case, elements: int, wall_limit: float) -> Relaxation:
    """PyElastica to its damped static state: a Cosserat rod (clamped first element; tube
    bending, shear and rotational inertia by rescaling its solid-disc matrices; gravity
    scaled for buoyancy; the coil sets' weights as node forces; (R mu) x B on the last
    element), explicit time stepping with analytical linear damping (30 1/s)."""
    import elastica as ea

    d = read_yaml(PROTOTYPE)
    c, env = d["catheter"], d["environment"]
    length, ro, ri = c["length"], c["outer_diameter"] / 2, c["inner_diameter"] / 2
    e_mod, nu, rho = c["youngs_modulus"], c["poisson_ratio"], c["density"]
    area_ratio = (ro**2 - ri**2) / ro**2
    inertia_ratio = (ro**4 - ri**4) / ro**4
    gravity = np.asarray(env["gravity"], dtype=float)

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    sim = Sim()
    rod = ea.CosseratRod.straight_rod(
        elements,
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 0.0, 0.0]),
        length,
        ro,
        rho * area_ratio,  # the tube's mass per length
        youngs_modulus=e_mod,
        shear_modulus=e_mod / (2 * (1 + nu)),
    )
    rod.bend_matrix[:] *= inertia_ratio
    rod.shear_matrix[:] *= area_ratio
    scale = (ro**2 + ri**2) / ro**2  # tube / disc second moment of mass per mass
    rod.mass_second_moment_of_inertia[:] *= scale
    rod.inv_mass_second_moment_of_inertia[:] /= scale
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=gravity * (rho - env["fluid_density"]) / rho)

    sets = d["coil_sets"]
    node_of = {s["name"]: round(s["position"] / length * elements) for s in sets}
    mu_local = np.zeros(3)
    for s in sets:
        if s["name"] == "distal":
            for coil in s["coils"]:
                current = case.currents.get(coil["name"], 0.0)
                mu_local += coil["turns"] * coil["area"] * current * np.asarray(coil["axis"])
    field = case.field

    class CoilLoads(ea.NoForces):
        def apply_forces(self, system, time=0.0) -> None:
            for s in sets:
                system.external_forces[:, node_of[s["name"]]] += s["mass"] * gravity

        def apply_torques(self, system, time=0.0) -> None:
            Q = system.director_collection[:, :, -1]  # rows: the material frame in world coordinates
            system.external_torques[:, -1] += Q @ np.cross(Q.T @ mu_local, field)

    sim.add_forcing_to(rod).using(CoilLoads)
    dt = 5e-3 * length / elements  # s; 2e-5 s at 40 elements (3.75e-5 s there already oscillates without end)
    # About the fastest settling tried (30, 60, 120 1/s); the first bending mode is near 130 rad/s.
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=30.0, time_step=dt)
    sim.finalize()
    stepper = ea.PositionVerlet()
    t, start = 0.0, time.perf_counter()
    inside_since: dict[float, float | None] = dict.fromkeys(TARGETS)
    previous_tip = rod.position_collection[:, -1].copy()
    while True:
        for _ in range(200):
            t = stepper.step(sim, t, dt)
        wall = time.perf_counter() - start
        tip = rod.position_collection[:, -1].copy()
        if not np.all(np.isfinite(tip)):
            return Relaxation(elements, dt, dict.fromkeys(TARGETS, math.inf), math.nan, "blew up")
        err = tip_error(tip, case)
        for target in TARGETS:
            if err > target:
                inside_since[target] = None
            elif inside_since[target] is None:
                inside_since[target] = wall
        moving = float(np.linalg.norm(tip - previous_tip)) / (200 * dt)  # m/s
        previous_tip = tip
        steady = moving < 1e-5 and t > 0.5
        if steady or wall > wall_limit:
            within = {k: math.inf if v is None else v for k, v in inside_since.items()}
            why = f"steady after {wall:.1f} s wall ({t:.2f} s simulated)"
            if not steady:
                why = f"stopped at the {wall_limit:.0f} s wall limit ({t:.2f} s simulated, tip moving {moving:.2g} m/s)"
            return Relaxation(elements, dt, within, err, why)


# -- the run ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PeerFit:
    """The smallest OpenSeesPy model that meets an accuracy."""

    elements: int
    error: float  # m
    solves: int  # OpenSees analyses (secant steps) per solve


@dataclass(frozen=True)
class Setting:
    """One case at one accuracy: what each solver needed, and its timers."""

    case: Case
    target: float  # m
    ours: Ours
    cold: Timed
    warm: Timed | None
    peer: PeerFit | None = None
    peer_time: Timed | None = None  # built once, each secant step from the last shape
    peer_rebuilt: Timed | None = None  # ENVIRONMENT.md: wipe and rebuild for every secant step


@dataclass(frozen=True)
class ReferenceRow:
    target: float  # m
    continuation: bool
    rtol: float | None  # None: no rtol in REFERENCE_RTOLS meets the target
    error: float  # m
    timer: Timed | None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=101, help="timing rounds (each times every solver once)")
    parser.add_argument("--elements", type=int, nargs="*", default=[79, 158, 316], help="PyElastica's runs")
    parser.add_argument("--wall-limit", type=float, default=300.0, help="s, per PyElastica run")
    parser.add_argument("--no-pyelastica", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "peers.md")
    args = parser.parse_args()

    ops = import_opensees()
    timers: dict[str, Timed] = {}
    ours: dict[tuple[str, int], Ours] = {}

    def timer(label: str, run: Callable[[], object], setup: Callable[[], object] | None = None) -> Timed:
        return timers.setdefault(label, Timed(label, run, setup))

    def ours_at(case: Case, n: int) -> Ours:
        if (case.key, n) not in ours:
            ours[case.key, n] = Ours(case, n)
        return ours[case.key, n]

    def ours_timers(o: Ours) -> tuple[Timed, Timed | None]:
        label = f"ours {o.case.key} N={o.segments}"
        return timer(label + " cold", o.cold), (timer(label + " warm", o.warm) if o.warm_start else None)

    cases = all_cases()
    settings: list[Setting] = []
    for case in cases:
        print(f"{case.title}: truth {case.truth_source}", flush=True)
        fewest = fewest_segments(case.catheter)
        for target in TARGETS:
            found = first_count(lambda n, c=case: ours_at(c, n).error, fewest, target)
            if found is None:
                raise RuntimeError(f"{case.title}: no N up to {MAX_COUNT} within {target} m")
            o = ours_at(case, found[0])
            setting = Setting(case, target, o, *ours_timers(o))
            hit = None if ops is None else first_count(lambda n, c=case: opensees_error(ops, c, n), fewest, target)
            if hit is not None:
                rod = OpenSeesRod(ops, case, hit[0])
                label = f"OpenSeesPy {case.key} {hit[0]} elements"
                setting = dataclasses.replace(
                    setting,
                    peer=PeerFit(hit[0], hit[1], rod.solve().solves),
                    peer_time=timer(label, rod.solve, rod.build),
                    peer_rebuilt=timer(label + " rebuilt", lambda r=rod: r.solve(rebuild=True)),
                )
            settings.append(setting)
            print(f"  {1e3 * target:g} mm: ours N = {o.segments}, OpenSeesPy {setting.peer}", flush=True)
    tip_coil = next(c for c in cases if c.key == "i")
    default = ours_at(tip_coil, DEFAULT_SEGMENTS)
    default_timers = ours_timers(default)

    iii = next(c for c in cases if c.key == "iii")
    spec = rod_from_yaml(PROTOTYPE, CURRENTS_2B, FIELD_2B)
    references: list[ReferenceRow] = []
    for target in TARGETS:
        for continuation in (True, False):
            best = loosest_reference(iii, target, continuation)
            if best is None:
                references.append(ReferenceRow(target, continuation, None, math.nan, None))
                continue
            run = functools.partial(solve_reference, spec, rtol=best[0], continuation=continuation)
            t = timer(f"reference rtol={best[0]:g} continuation={continuation}", run)
            references.append(ReferenceRow(target, continuation, best[0], best[1], t))

    print(f"timing {len(timers)} solvers, {args.rounds} rounds, interleaved", flush=True)
    time_interleaved(list(timers.values()), args.rounds)

    relaxations: list[Relaxation] = []
    if args.no_pyelastica:
        pyelastica = "not run (--no-pyelastica)"
    elif importlib.util.find_spec("elastica") is None:
        pyelastica = "not installed in this venv"
    else:
        pyelastica = ""
        pyelastica_run(iii, 8, 5.0)  # compile its numba kernels outside the timing
        for n in args.elements:
            print(f"PyElastica, {n} elements", flush=True)
            relaxations.append(pyelastica_run(iii, n, args.wall_limit))

    report = render(settings, (default, *default_timers), references, relaxations, pyelastica, ops, args.rounds)
    print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report + "\n")


# -- the report -------------------------------------------------------------------------------------------------


def ms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "-"
    value = 1e3 * seconds
    return f"{value:.3f}" if value < 10 else f"{value:.1f}" if value < 1000 else f"{value:.0f}"


def mm(metres: float) -> str:
    return f"{1e3 * metres:.4f}" if metres >= 1e-8 else f"{1e3 * metres:.1e}"


def ratio(peer: Timed | None, ours: Timed | None) -> str:
    return "-" if peer is None or ours is None else f"{peer.median / ours.median:.1f}"


def render(
    settings: list[Setting],
    default: tuple[Ours, Timed, Timed | None],
    references: list[ReferenceRow],
    relaxations: list[Relaxation],
    pyelastica: str,
    ops: ModuleType | None,
    rounds: int,
) -> str:
    lines = [
        "# Peers at equal accuracy, one run",
        "",
        "Command: `PYTHONPATH=. .venv-bench/bin/python bench/peers.py` (its docstring says what is measured).",
        f"Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} cores (shared); medians over "
        f"{rounds} interleaved rounds, each timing every solver once right after an untimed call of it (warm "
        "caches for all alike; see `time_interleaved`). Every coil set is a point (length 0) for "
        "every solver. Errors: the tip's distance from the truth.",
        "",
    ]
    lines += list(dict.fromkeys(f"- {s.case.title}: {s.case.truth_source}" for s in settings))
    if ops is None:
        lines += ["", "OpenSeesPy is not installed in this venv: its columns are empty."]
    lines += [
        "",
        "## Ours and OpenSeesPy at the smallest N and element count that meet each accuracy",
        "",
        "Ours: Newton iterations (continuation steps) of the cold solve; warm: from the equilibrium at 95 % of the "
        "currents. OpenSeesPy: the model built before the timer, "
        "each solve from the undeformed state, each secant step one Newton solve from the last step's shape; "
        "rebuilt: `wipe` and rebuild, then one load step from straight, for every secant step (ENVIRONMENT.md), "
        "all inside the timer. Ratios: OpenSeesPy (built once) over ours.",
        "",
        "| case | accuracy | ours N | ours error (mm) | ours cold (ms) | ours iterations (steps) | ours warm (ms) "
        "| OpenSeesPy elements | its error (mm) | its solves | OpenSeesPy (ms) | rebuilt (ms) | ratio to ours cold "
        "| ratio to ours warm |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in settings:
        peer = ["-"] * 5
        if s.peer is not None and s.peer_time is not None and s.peer_rebuilt is not None:
            peer = [str(s.peer.elements), mm(s.peer.error), str(s.peer.solves), ms(s.peer_time.median)]
            peer.append(ms(s.peer_rebuilt.median))
        sol = s.ours.solution
        mine = [str(s.ours.segments), mm(s.ours.error), ms(s.cold.median)]
        mine += [f"{sol.iterations} ({sol.continuation_steps})", ms(s.warm.median) if s.warm else "-"]
        ratios = [ratio(s.peer_time, s.cold), ratio(s.peer_time, s.warm)]
        lines.append(f"| {s.case.title} | {1e3 * s.target:g} mm | " + " | ".join([*mine, *peer, *ratios]) + " |")
    o27, cold27, warm27 = default
    lines += [
        "",
        f"Case (i) at N = {o27.segments} (the nodes' default): cold {ms(cold27.median)} ms, warm "
        f"{ms(warm27.median) if warm27 else '-'} ms, tip error {mm(o27.error)} mm.",
        "",
        f"## The goals: ours at least {GOAL_RATIO:g} times faster than OpenSeesPy, cold",
        "",
        "| goal | ours | OpenSeesPy | ratio | ratio to rebuilt | met |",
        "|---|---|---|---:|---:|---|",
    ]
    for s in settings:
        if s.case.key not in ("i", "iii") or s.peer is None or s.peer_time is None:
            continue
        o, cold = (o27, cold27) if s.case.key == "i" else (s.ours, s.cold)
        r = s.peer_time.median / cold.median
        lines.append(
            f"| {s.case.title}, {1e3 * s.target:g} mm | N = {o.segments}, {ms(cold.median)} ms "
            f"| {s.peer.elements} elements, {ms(s.peer_time.median)} ms | {r:.1f} | {ratio(s.peer_rebuilt, cold)} "
            f"| {'yes' if r >= GOAL_RATIO else 'no'} |"
        )
    ours_iii = {s.target: s.cold for s in settings if s.case.key == "iii"}
    lines += [
        "",
        "## Case (iii): the continuum reference and PyElastica",
        "",
        "| solver | accuracy | setting | time (ms) | tip error (mm) | ratio to ours cold |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for row in references:
        how = "load continuation" if row.continuation else "direct Newton from straight"
        if row.rtol is None or row.timer is None:
            lines.append(f"| Kirchhoff reference (shooting) | {1e3 * row.target:g} mm | {how}: no rtol >= 1e-8 | | | |")
            continue
        lines.append(
            f"| Kirchhoff reference (shooting) | {1e3 * row.target:g} mm | rtol {row.rtol:g}, {how} "
            f"| {ms(row.timer.median)} | {mm(row.error)} | {ratio(row.timer, ours_iii[row.target])} |"
        )
    for r in relaxations:
        for target in TARGETS:
            seconds = r.within[target]
            reached = math.isfinite(seconds)
            lines.append(
                f"| PyElastica | {1e3 * target:g} mm | {r.elements} elements, dt {r.dt:.2g} s, damped dynamics "
                f"| {ms(seconds) if reached else 'never within'} | {mm(r.final_error)} at its steady state "
                f"| {f'{seconds / ours_iii[target].median:.3g}' if reached else '-'} |"
            )
    if relaxations:
        lines += ["", "PyElastica's runs: " + "; ".join(f"{r.elements} elements: {r.note}" for r in relaxations) + "."]
    if pyelastica:
        lines += ["", f"PyElastica: {pyelastica}."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
