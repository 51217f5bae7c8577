"""Would a cheaper stopping rule end the walk's out-of-reach descents soundly? (issue 17 §6)

Runs the walk of bench/inverse_bench.py (1 mm steps between random reachable targets, N =
27, the same legs and seeds) and the hold (each out-of-reach step solved again from its own
answer), and records every damped least squares iteration of every descent: the tip's
distance ``d`` from the target before the step, the gain ``G`` the linearised model
predicts for the best step the current limits allow (:meth:`DampedLeastSquares.predicted_gain`:
no trust radius, no regularisation) and the trust radius. The recording wraps
``DampedLeastSquares.step`` and ``InverseSolver._descend`` and computes ``G`` beside the
iteration (a pure function of the iterate), so the inverse's arithmetic is that of the tree.

Then it replays candidate rules on the recorded traces. A rule *fires* at the first
iteration of a descent where its test holds; stopping there would save the descent's
remaining iterations, and leave that descent at ``d`` of that iteration. Per rule:

- ``false stops``: descents that went on to reach the target (within the tolerance) and
  that the rule would have stopped first: each one a reachable target answered out of
  reach, unless a later start happened to reach it. A sound rule has none here, and none
  by its derivation.
- ``iterations saved``: on the steps answered ``closest``, the iterations after the rule
  fired, as a share of all their iterations.
- ``answer farther``: on those steps, how much farther the nearest of the truncated
  descents is than the answer (mm), at the percentiles and over 0.01 / 0.1 / 1 mm.

The rules (``s`` = 0.1 mm, the inverse's ``reach_slack``; ``tol`` = 0.01 mm, its tolerance):

- ``G < s``: the linearised model predicts less than ``s`` of gain within the limits, and
  no tip within the tolerance (first-order: the model's decrease bounds the decrease that
  is left).
- ``d - G > tol`` (x m): the linearised model's nearest tip within the limits is outside
  the tolerance, at m iterations in a row.
- ``d - G > 1 mm`` (x m): the same with a 1 mm margin.
- ``d - bound <= s``: the iterate is within ``s`` of the lower bound the last full
  searches' verdicts put on the distance (:class:`ReachBound`), as the inverse computes
  it after the own start's descent (corrected by its answer).
- ``d - B <= s``: the same with the bound ``B`` before the own start's descent (the
  verdicts corrected by the start's tip), where ``B > tol + s``: a rule that would stop
  a held target's descent before its first step.
- ``d - B settled <= s``: the same from the verdicts of settled searches only (every
  descent ended by a stopping rule, not by its share of the iterations).
- ``at once``: every descent stopped before its first step (what the iterations gain).

The replay is of one descent at a time: a truncated descent's answer is its iterate's
distance (unverified), the starts after it are the recorded ones (a rule that ended the own
start at the bound would also skip the seeds), and the walk's later steps start from the
recorded answers. A false stop is a fact about the rule; the savings are an estimate.

    PYTHONPATH=. python bench/inverse_stopping.py [--legs 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "inverse_stopping.md"
FIELD = (-3.0, 0.0, 0.0)
SLACK = 1e-4  # m, the inverse's reach_slack
TOLERANCE = 1e-5  # m, the inverse's tolerance


@dataclass
class DescentTrace:
    """One descent: per iteration (d, G, radius) in m, m, A; whether it reached; its iterations."""

    start: str
    steps: list[tuple[float, float, float]] = field(default_factory=list)
    reached: bool = False
    final: float = np.inf  # m, the verified distance it ended at
    iterations: int = 0


@dataclass
class SolveTrace:
    kind: str  # "walk" or "hold"
    status: str = ""
    bound: float = -np.inf  # m, the verdicts' lower bound used after the own start
    before: float = -np.inf  # m, the same before the own start's descent (corrected by its tip)
    settled: float = -np.inf  # m, the same from the verdicts of settled searches only
    answer: float = np.inf  # m
    forward_solves: int = 0
    seconds: float = 0.0  # the solve's wall-clock time, less the recording's own work
    descents: list[DescentTrace] = field(default_factory=list)


def record(legs: range, seed: int, config: str) -> list[SolveTrace]:
    """The walk and the hold of bench/inverse_bench.py, with every descent's iterations recorded."""
    from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
    from magcath_ros.model.dls import DampedLeastSquares
    from magcath_ros.model.inverse import InverseSolver as Solver

    traces: list[SolveTrace] = []
    inside_stationary = [False]
    recording = [0.0]  # s: the recording's own work in the current solve (G at each iteration)
    step, stationary, descend, margin = (
        DampedLeastSquares.step,
        DampedLeastSquares.stationary,
        Solver._descend,
        Solver.reach_margin,
    )

    def traced_step(self, point, ref, mu, radius):
        if not inside_stationary[0] and traces and traces[-1].descents:
            clock = time.perf_counter()
            gain = self.predicted_gain(point, ref)
            traces[-1].descents[-1].steps.append((point.position_error, gain, radius))
            recording[0] += time.perf_counter() - clock
        return step(self, point, ref, mu, radius)

    def traced_stationary(self, point, ref, mu):
        inside_stationary[0] = True
        try:
            return stationary(self, point, ref, mu)
        finally:
            inside_stationary[0] = False

    def traced_descend(self, point, ref, objective, budget):
        trace = DescentTrace("?")
        traces[-1].descents.append(trace)
        best, used, reason, gain = descend(self, point, ref, objective, budget)
        trace.reached = best is not None and objective.reached(best)
        trace.final = np.inf if best is None else best.position_error
        trace.iterations = used
        return best, used, reason, gain

    def traced_margin(self, target, field_):
        value = margin(self, target, field_)
        traces[-1].bound = value
        return value

    DampedLeastSquares.step = traced_step
    DampedLeastSquares.stationary = traced_stationary
    Solver._descend = traced_descend
    Solver.reach_margin = traced_margin

    model = DeflectionModel(load_catheter(config), segments=27)
    inverse = InverseSolver(model)
    inverse.prepare(FIELD)
    n = len(model.coil_names)

    def solve(kind: str, goal: np.ndarray):
        traces.append(SolveTrace(kind))
        if inverse.last_solution is not None:
            tip, b = inverse.last_solution.tip_position, np.array(FIELD)
            corrected = [v.corrected(tip, b) for v in inverse.verdicts]
            margins = [(v.margin(goal, b), v.radius) for v in corrected]
            traces[-1].before = max((m for m, _ in margins), default=-np.inf)
            traces[-1].settled = max((m for m, r in margins if r == np.inf), default=-np.inf)
        recording[0] = 0.0
        clock = time.perf_counter()
        result = inverse.solve(goal, FIELD)
        trace = traces[-1]
        trace.seconds = time.perf_counter() - clock - recording[0]
        trace.status, trace.answer, trace.forward_solves = result.status, result.position_error, result.forward_solves
        for d, descent in zip(trace.descents, result.descents, strict=True):
            d.start = descent.start
        return result

    for leg in legs:
        rng = np.random.default_rng([seed, 1, leg])
        tips = []
        while len(tips) < 2:
            truth = model.solve(rng.uniform(-1.0, 1.0, n) * model.max_currents, FIELD)
            if truth.converged:
                tips.append(truth.tip_position)
        a, b = tips
        inverse.reset()
        solve("leg start", a)
        steps = max(1, int(np.ceil(np.linalg.norm(b - a) / 1e-3)))
        for k in range(1, steps + 1):
            goal = a + (b - a) * k / steps
            if goal[2] <= 0.0:
                continue
            result = solve("walk", goal)
            if result.status == "closest":
                held = inverse.last_solution
                solve("hold", goal)
                inverse.last_solution = held
    return traces


def fires(rule: str, steps: list[tuple[float, float, float]], t: SolveTrace, m: int) -> int | None:
    """The first iteration at which ``rule`` has held ``m`` iterations in a row (None: never)."""
    run = 0
    guard = TOLERANCE + SLACK
    for k, (d, gain, _) in enumerate(steps):
        if rule == "G < s":
            hold = gain < SLACK and d - gain > TOLERANCE
        elif rule == "d - G > tol":
            hold = d - gain > TOLERANCE
        elif rule == "d - G > 1 mm":
            hold = d - gain > 1e-3
        elif rule == "d - bound <= s":
            hold = t.bound > TOLERANCE and d - t.bound <= SLACK
        elif rule == "d - B <= s":
            hold = t.before > guard and d - t.before <= SLACK
        elif rule == "d - B settled <= s":
            hold = t.settled > guard and d - t.settled <= SLACK
        elif rule == "at once":
            hold = True
        else:
            raise ValueError(rule)
        run = run + 1 if hold else 0
        if run >= m:
            return k
    return None


RULES = (
    ("G < s", 1),
    ("d - G > tol", 1),
    ("d - G > tol", 3),
    ("d - G > tol", 5),
    ("d - G > 1 mm", 1),
    ("d - G > 1 mm", 3),
    ("d - G > 1 mm", 5),
    ("d - bound <= s", 1),
    ("d - B <= s", 1),
    ("d - B settled <= s", 1),
    ("at once", 1),
)


def replay(traces: list[SolveTrace], kind: str) -> list[str]:
    rows = []
    solves = [t for t in traces if t.kind == kind]
    closest = [t for t in solves if t.status == "closest"]
    total = sum(len(d.steps) for t in closest for d in t.descents)
    for rule, m in RULES:
        false_stops = 0
        reached_descents = 0
        saved = 0
        farther = []
        for t in solves:
            truncated = []
            for d in t.descents:
                k = fires(rule, d.steps, t, m)
                if d.reached:
                    reached_descents += 1
                    false_stops += k is not None
                if k is None:
                    truncated.append(d.final)
                else:
                    truncated.append(min(d.steps[k][0], d.final) if d.reached else d.steps[k][0])
                    if t.status == "closest":
                        saved += len(d.steps) - k
            if t.status == "closest" and truncated:
                farther.append(1e3 * (min(truncated) - t.answer))
        f = np.array(farther) if farther else np.zeros(1)
        rows.append(
            f"| {kind} | {rule} | {m} | {false_stops} of {reached_descents} | "
            f"{saved} of {total} ({100 * saved / max(total, 1):.0f}%) | "
            f"{np.median(f):.3g} / {np.percentile(f, 90):.3g} / {f.max():.3g} | "
            f"{np.sum(f > 0.01)} / {np.sum(f > 0.1)} / {np.sum(f > 1)} |"
        )
    return rows


def oracle_iterations(t: SolveTrace) -> int:
    """The iterations an oracle stopping rule leaves ``t``'s search: one that knows how each
    descent ends. A descent that reached the target runs in full (a sound rule never stops
    it) and every other descent of a reached step stops at once; on an out-of-reach step,
    the descent that comes within the tolerance of the answer soonest stops there, and
    every other stops at once (the seeds that do not come nearer are not tried)."""
    if t.status == "reached":
        return min((len(d.steps) for d in t.descents if d.reached), default=0)
    soonest = []
    for d in t.descents:
        near = [k for k, (distance, _, _) in enumerate(d.steps) if distance <= t.answer + TOLERANCE]
        if near:
            soonest.append(near[0])
        elif d.final <= t.answer + TOLERANCE:
            soonest.append(len(d.steps))
    return min(soonest, default=0)


def oracle_table(traces: list[SolveTrace]) -> list[str]:
    """What no stopping rule can beat on this search: the iterations per walk step, recorded
    and under the oracle of :func:`oracle_iterations`, and the time the oracle would leave."""
    lines = [
        "| steps | which | iterations per step median / p90 / max | time per step (ms) median / p90 "
        "| under the oracle: iterations median / p90 / max | time per step (ms), estimate: median / p90 |",
        "|---|---|---|---|---|---|",
    ]
    walk = [t for t in traces if t.kind == "walk"]
    for label, chosen in (
        ("all", walk),
        ("reached", [t for t in walk if t.status == "reached"]),
        ("out of reach", [t for t in walk if t.status == "closest"]),
    ):
        recorded = np.array([sum(len(d.steps) for d in t.descents) for t in chosen])
        oracle = np.array([oracle_iterations(t) for t in chosen])
        seconds = np.array([t.seconds for t in chosen]) * 1e3
        # Each step's time scaled by the share of its iterations the oracle leaves (its forward
        # solves outside the iterations, the starts and verifications, scaled alike: a low estimate).
        estimate = seconds * oracle / np.maximum(recorded, 1)
        lines.append(
            f"| {len(chosen)} | {label} | {np.median(recorded):.0f} / {np.percentile(recorded, 90):.0f} / "
            f"{recorded.max()} | {np.median(seconds):.3g} / {np.percentile(seconds, 90):.3g} "
            f"| {np.median(oracle):.0f} / {np.percentile(oracle, 90):.0f} / {oracle.max()} "
            f"| {np.median(estimate):.3g} / {np.percentile(estimate, 90):.3g} |"
        )
    return lines


def gains_table(traces: list[SolveTrace]) -> list[str]:
    """The predicted gain G and the linearised nearest distance d - G along the descents, by outcome."""
    lines = [
        "| start | descents | iterations | G (mm) median / p10 / min | d - G (mm) median / p90 / max "
        "| iterations with G < 0.1 mm | with d - G > 0.01 mm |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in ("walk", "hold"):
        for label, keep in (
            ("descents that reached", lambda t, d: d.reached),
            ("descents that did not, on reached steps", lambda t, d: not d.reached and t.status == "reached"),
            ("descents of out-of-reach steps", lambda t, d: t.status == "closest"),
        ):
            chosen = [d for t in traces if t.kind == kind for d in t.descents if keep(t, d)]
            steps = np.array([s for d in chosen for s in d.steps]).reshape(-1, 3)
            if len(steps) == 0:
                lines.append(f"| {kind}: {label} | {len(chosen)} | 0 | | | | |")
                continue
            g, near = steps[:, 1] * 1e3, (steps[:, 0] - steps[:, 1]) * 1e3
            lines.append(
                f"| {kind}: {label} | {len(chosen)} | {len(steps)} "
                f"| {np.median(g):.3g} / {np.percentile(g, 10):.3g} / {g.min():.3g} "
                f"| {np.median(near):.3g} / {np.percentile(near, 90):.3g} / {near.max():.3g} "
                f"| {np.sum(g < 0.1)} | {np.sum(near > 0.01)} |"
            )
    return lines


def report(
    traces: list[SolveTrace], args: argparse.Namespace, commit: str, load: tuple[float, float], seconds: float
) -> str:
    counts = {
        kind: (sum(t.kind == kind for t in traces), sum(t.kind == kind and t.status == "closest" for t in traces))
        for kind in ("walk", "hold")
    }
    lines = [
        f"`python bench/inverse_stopping.py --legs {args.legs} --seed {args.seed}` on {commit} "
        f"({seconds:.0f} s, load average "
        f"{load[0]:.1f} at the start, {load[1]:.1f} at the end; timing only in the last table): the walk of "
        f"bench/inverse_bench.py, {counts['walk'][0]} steps of which {counts['walk'][1]} out of reach, and "
        f"{counts['hold'][0]} holds.",
        "",
        "Along the descents, at each iteration: the gain G the linearised model predicts within the limits and "
        "the linearised nearest distance d - G.",
        "",
        *gains_table(traces),
        "",
        "The candidate rules replayed on these descents (module docstring). False stops: descents that went on "
        "to reach the target, stopped first. Answer farther: the nearest truncated descent minus the answer (mm).",
        "",
        "| start | rule | in a row | false stops | iterations saved on out-of-reach steps "
        "| answer farther (mm) median / p90 / max | > 0.01 / 0.1 / 1 mm |",
        "|---|---|---|---|---|---|---|",
        *replay(traces, "walk"),
        *replay(traces, "hold"),
        "",
        "What no stopping rule can do better than, on this search: an oracle that knows how each descent ends "
        "(`oracle_iterations`: reaching descents run in full; on an out-of-reach step only the descent that comes "
        "within the tolerance of the answer soonest runs, and only until then). Iterations here are the "
        "iteration's step computations, as in the rows above; the times are this run's (one process, the load "
        "above; the recording's own work, G at each iteration, taken out), and the oracle's an estimate: "
        "each step's time times the share of its iterations left.",
        "",
        *oracle_table(traces),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="msg_config/prototype.yaml")
    args = parser.parse_args()
    # The tree whose inverse is recorded (read before the run: the package is imported once).
    commit = subprocess.run(
        ["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True, text=True
    ).stdout.strip()
    start_load = os.getloadavg()[0]
    clock = time.perf_counter()
    traces = record(range(args.legs), args.seed, args.config)
    text = report(traces, args, commit, (start_load, os.getloadavg()[0]), time.perf_counter() - clock)
    print(text)
    RESULTS.write_text(text + "\n")


if __name__ == "__main__":
    main()
