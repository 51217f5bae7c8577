"""Peers side by side, in one run (issue 5, section 3).

Case 2-b of the prototype (distal axial +0.2 A, distal side_x -0.2 A, B = (-3, 0, 0) T,
gravity, coil-set weights): a planar case every peer can express. The truth is the
Kirchhoff reference of ``bench/reference/kirchhoff.py`` at rtol 1e-12. Measured here,
in the same process, medians of repeated runs:

* ours: the midpoint scheme at the smallest N within 0.1 mm of the truth at the
  tip, cold and warm (warm from the equilibrium at 95 % of the currents);
* the continuum reference itself at the loosest tolerance within 0.1 mm;
* PyElastica (a Cosserat rod, explicit time stepping with analytical linear
  damping (30 1/s), clamped first element, gravity scaled for buoyancy, tube bending and
  shear stiffness by rescaling its solid-disc matrices, coil weights as node
  forces, the magnetic couple (R mu) x B on the last element): the wall time until
  the tip stays within 0.1 mm of the truth, or, if it never does, its static
  error and the wall time to its own steady state.

OpenSeesPy is not driven here (see the report).

Run in the benchmark venv (pyelastica needs numba):

    PYTHONPATH=. /work/venv-bench/bin/python bench/peers.py
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.reference.kirchhoff import rod_from_yaml, solve_reference
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.catheter import read_yaml

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
RESULTS = ROOT / "bench" / "results"
FIELD = np.array([-3.0, 0.0, 0.0])
CURRENTS = {"distal_axial": 0.2, "distal_side_x": -0.2}
TARGET = 1e-4  # m


@dataclass(frozen=True)
class Entry:
    name: str
    setting: str
    seconds: float  # wall time to the answer within TARGET (or to its steady state)
    tip_error: float  # m
    note: str = ""


def median_time(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def ours(truth: np.ndarray, repeats: int) -> list[Entry]:
    """The smallest N of the midpoint scheme within TARGET, cold and warm."""
    cat = load_catheter(PROTOTYPE)
    for n in range(2, 400):
        model = DeflectionModel(cat, segments=n)
        sol = model.solve(CURRENTS, FIELD)
        err = float(np.linalg.norm(sol.positions[-1] - truth))
        if err <= TARGET:
            break
    currents = model.currents_vector(CURRENTS)
    previous = model.solve(0.95 * currents, FIELD)
    cold, _ = median_time(lambda: model.solve(currents, FIELD), repeats)
    warm, _ = median_time(lambda: model.solve(currents, FIELD, initial=previous), repeats)
    return [
        Entry("ours, cold", f"midpoint, N = {n}", cold, err),
        Entry("ours, warm", f"midpoint, N = {n}", warm, err, "from the equilibrium at 95 % of the currents"),
    ]


def reference_peer(truth: np.ndarray, repeats: int, continuation: bool) -> Entry:
    """The continuum reference at the loosest rtol within TARGET, with or without load continuation."""
    spec = rod_from_yaml(PROTOTYPE, CURRENTS, FIELD)
    name = "Kirchhoff reference (shooting)"
    how = "continuation" if continuation else "direct Newton from straight"
    best = None
    for rtol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        ref = solve_reference(spec, rtol=rtol, continuation=continuation)
        err = float(np.linalg.norm(ref.tip_position - truth))
        if ref.converged and err <= TARGET:
            best = (rtol, err)
            break
    if best is None:
        return Entry(name, f"{how}: no rtol <= 1e-8 within 0.1 mm", math.inf, math.nan)
    seconds, _ = median_time(lambda: solve_reference(spec, rtol=best[0], continuation=continuation), repeats)
    return Entry(name, f"rtol = {best[0]:g}, {how}", seconds, best[1])


def pyelastica_peer(truth: np.ndarray, elements: int, wall_limit: float) -> Entry:
    """PyElastica to its damped static state; wall time until the tip stays within TARGET."""
    import elastica as ea

    d = read_yaml(PROTOTYPE)
    c, env = d["catheter"], d["environment"]
    length, ro, ri = c["length"], c["outer_diameter"] / 2, c["inner_diameter"] / 2
    e_mod, nu, rho = c["youngs_modulus"], c["poisson_ratio"], c["density"]
    g_mod = e_mod / (2 * (1 + nu))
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
        shear_modulus=g_mod,
    )
    rod.bend_matrix[:] *= inertia_ratio
    rod.shear_matrix[:] *= area_ratio
    scale = (ro**2 + ri**2) / ro**2  # tube / disc second moment of mass per mass
    rod.mass_second_moment_of_inertia[:] *= scale
    rod.inv_mass_second_moment_of_inertia[:] /= scale
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,), constrained_director_idx=(0,))
    buoyant = gravity * (rho - env["fluid_density"]) / rho
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=buoyant)

    sets = d["coil_sets"]
    node_of = {s["name"]: round(s["position"] / length * elements) for s in sets}
    mu_local = np.zeros(3)
    for s in sets:
        if s["name"] == "distal":
            for coil in s["coils"]:
                mu_local += coil["turns"] * coil["area"] * CURRENTS.get(coil["name"], 0.0) * np.asarray(coil["axis"])

    class CoilLoads(ea.NoForces):
        def apply_forces(self, system, time=0.0) -> None:
            for s in sets:
                system.external_forces[:, node_of[s["name"]]] += s["mass"] * gravity

        def apply_torques(self, system, time=0.0) -> None:
            Q = system.director_collection[:, :, -1]  # rows: the material frame in world coordinates
            torque_world = np.cross(Q.T @ mu_local, FIELD)
            system.external_torques[:, -1] += Q @ torque_world

    sim.add_forcing_to(rod).using(CoilLoads)
    dl = length / elements
    dt = 5e-3 * dl  # s; 2e-5 s at 40 elements (3.75e-5 s there already oscillates without end)
    # About the fastest settling tried (30, 60, 120 1/s); the first bending mode is near 130 rad/s.
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=30.0, time_step=dt)
    sim.finalize()
    stepper = ea.PositionVerlet()
    t, start, inside_since, history = 0.0, time.perf_counter(), None, []
    previous_tip = rod.position_collection[:, -1].copy()
    while True:
        for _ in range(200):
            t = stepper.step(sim, t, dt)
        wall = time.perf_counter() - start
        tip = rod.position_collection[:, -1].copy()
        err = float(np.linalg.norm(tip - truth))
        history.append((wall, err))
        if not np.all(np.isfinite(tip)):
            return Entry("PyElastica", f"{elements} elements, dt {dt:.2g} s", math.inf, math.nan, "blew up")
        if err > TARGET:
            inside_since = None
        elif inside_since is None:
            inside_since = wall
        moving = float(np.linalg.norm(tip - previous_tip)) / (200 * dt)  # m/s
        previous_tip = tip
        if inside_since is not None and t > 0.5 and moving < 1e-5:
            return Entry("PyElastica", f"{elements} elements, dt {dt:.2g} s", inside_since, err)
        if moving < 1e-5 and t > 0.5:
            return Entry(
                "PyElastica",
                f"{elements} elements, dt {dt:.2g} s",
                math.inf,
                err,
                f"never within 0.1 mm: steady after {wall:.1f} s wall ({t:.2f} s simulated)",
            )
        if wall > wall_limit:
            return Entry(
                "PyElastica",
                f"{elements} elements, dt {dt:.2g} s",
                math.inf,
                err,
                f"stopped at the {wall_limit:.0f} s wall limit ({t:.2f} s simulated, tip moving {moving:.2g} m/s)",
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--elements", type=int, nargs="*", default=[79, 158, 316])
    parser.add_argument("--wall-limit", type=float, default=300.0)
    parser.add_argument("--out", type=Path, default=RESULTS / "peers.md")
    args = parser.parse_args()

    truth_ref = solve_reference(rod_from_yaml(PROTOTYPE, CURRENTS, FIELD), rtol=1e-12)
    truth = truth_ref.tip_position
    entries = ours(truth, args.repeats)
    entries += [reference_peer(truth, max(3, args.repeats // 3), c) for c in (True, False)]
    try:
        import elastica  # noqa: F401

        pyelastica_peer(truth, 8, 5.0)  # compile the numba kernels outside the timing
        entries += [pyelastica_peer(truth, n, args.wall_limit) for n in args.elements]
    except ImportError:
        entries.append(Entry("PyElastica", "not installed in this venv", math.inf, math.nan))

    fastest_ours = min(e.seconds for e in entries if e.name.startswith("ours, cold"))
    lines = [
        "# Peers at 0.1 mm, case 2-b, one run",
        "",
        "Command: `PYTHONPATH=. /work/venv-bench/bin/python bench/peers.py`",
        "",
        "| solver | setting | time to 0.1 mm (ms) | tip error (mm) | ratio to ours (cold) | note |",
        "|---|---|---:|---:|---:|---|",
    ]
    for e in entries:
        ratio = e.seconds / fastest_ours
        lines.append(
            f"| {e.name} | {e.setting} | {1e3 * e.seconds:.2f} | {1e3 * e.tip_error:.4f} | {ratio:.3g} | {e.note} |"
        )
    report = "\n".join(lines)
    print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report + "\n")


if __name__ == "__main__":
    main()
