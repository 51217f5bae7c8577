"""Benchmark of the damped least squares inverse (Liu et al. 2017) at N = 27.

Targets are tips of random currents within the limits (cold forward solves, so
reachable on the forward model's ramp-from-zero branch). Cold: no warm state
(``reset()``), checked by an independent cold forward solve of the returned
currents. Warm: the solver last solved a target 1 mm away (its warm state is
that solution), checked by an independent forward solve from that state, the
model's semantics (see :mod:`magcath_ros.model.inverse`). The seeds of cold
starts are built before timing (once per field). Walk: from one random
reachable target to the next in 1 mm steps, each step a warm inverse from the
last one's solution; the straight line between two reachable tips can leave the
workspace, so some steps are out of reach (status ``closest``), as a user
dragging a target would do. Hold: each walk step answered ``closest`` is solved
once more from its own result, as a node that re-solves a target held out of
reach does (the walk's warm state is put back afterwards). Each target and each leg of the walk has its own
random stream, so the work splits into rounds.

With ``--before PATH`` (a checkout of an earlier commit, e.g. ``git worktree add
/tmp/before <rev>``) both trees are timed in one run: each round's targets and
legs are solved by a subprocess per tree with ``PYTHONPATH`` set to that tree,
the trees alternating (the first one swapped every round), and the results file
gets before and after columns and a comparison of the answers, target by target.
Medians, since the machine is shared and noisy.

    PYTHONPATH=. python bench/inverse_bench.py [--before /tmp/before] [--targets 200] [--legs 20] [--rounds 4]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "inverse.md"
FIELD = (-3.0, 0.0, 0.0)
KINDS = ("cold", "warm", "walk", "hold")


def run(targets: range, legs: range, seed: int, config: str) -> dict[str, list[dict]]:
    """Solve cold and warm targets ``targets`` and walk legs ``legs``: one record per inverse."""
    from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter

    model = DeflectionModel(load_catheter(config), segments=27)
    inverse = InverseSolver(model)
    inverse.prepare(FIELD)
    n = len(model.coil_names)
    records: dict[str, list[dict]] = {kind: [] for kind in KINDS}
    for k in targets:
        rng = np.random.default_rng([seed, 0, k])
        truth = model.solve(rng.uniform(-1.0, 1.0, n) * model.max_currents, FIELD)
        if not truth.converged:
            continue
        target = truth.tip_position
        inverse.reset()
        cold = inverse.solve(target, FIELD)
        # The warm case: from the solution of a target 1 mm away.
        offset = rng.normal(size=3)
        moved = target + 1e-3 * offset / np.linalg.norm(offset)
        if moved[2] <= 0.0:
            moved = target - 1e-3 * offset / np.linalg.norm(offset)
        warm = inverse.solve(moved, FIELD)
        records["cold"].append(record(model, cold, target, None, f"{k}"))
        records["warm"].append(record(model, warm, moved, cold.solution, f"{k}"))
    for leg in legs:
        rng = np.random.default_rng([seed, 1, leg])
        tips = []
        while len(tips) < 2:
            truth = model.solve(rng.uniform(-1.0, 1.0, n) * model.max_currents, FIELD)
            if truth.converged:
                tips.append(truth.tip_position)
        a, b = tips
        inverse.reset()
        inverse.solve(a, FIELD)
        steps = max(1, int(np.ceil(np.linalg.norm(b - a) / 1e-3)))
        for step in range(1, steps + 1):
            goal = a + (b - a) * step / steps
            if goal[2] <= 0.0:
                continue
            start = inverse.last_solution
            result = inverse.solve(goal, FIELD)
            records["walk"].append(record(model, result, goal, start, f"{leg}.{step}"))
            if result.status == "closest":
                held = inverse.last_solution
                records["hold"].append(record(model, inverse.solve(goal, FIELD), goal, held, f"{leg}.{step}"))
                inverse.last_solution = held
    return records


def record(model, result, goal: np.ndarray, start, key: str) -> dict:
    """One inverse's figures, checked by an independent forward solve from the start the
    inverse had (the model's semantics)."""
    check = model.solve(result.current_vector, FIELD, initial=start)
    error = float(np.linalg.norm(check.tip_position - goal)) if check.converged else float("inf")
    return {
        "key": key,
        "time": result.solve_time,
        "error": error,
        "reported_error": result.position_error,
        "status": result.status,
        "ok": bool(error <= 1e-4 and result.status == "reached"),
        "forward": result.forward_solves,
        "iterations": result.iterations,
        "within_limits": bool(np.all(np.abs(result.current_vector) <= model.max_currents)),
        "currents": result.current_vector.tolist(),
        # The starts tried: start, iterations, the rule that ended it, its verified distance and the
        # gain the model still predicted there (m; a tree without InverseResult.descents: none).
        "descents": [
            [
                d.start,
                d.iterations,
                rule(d.reason),
                getattr(d, "position_error", None),
                getattr(d, "predicted_gain", None),
            ]
            for d in getattr(result, "descents", ())
        ],
    }


RULES = (
    "within tolerance",
    "iteration limit",
    "no progress",
    "no descent direction",
    "trust region",
    "another equilibrium",
)


def rule(reason: str) -> str:
    """The stopping rule a descent's reason names (dls.py and inverse.py)."""
    return next((r for r in RULES if reason.startswith(r)), "forward model failed")


def chunks(total: int, rounds: int) -> list[range]:
    edges = np.linspace(0, total, rounds + 1).round().astype(int)
    return [range(lo, hi) for lo, hi in itertools.pairwise(edges)]


def run_tree(tree: Path, targets: range, legs: range, seed: int, config: str) -> dict[str, list[dict]]:
    """:func:`run` in a subprocess with ``PYTHONPATH`` = ``tree`` (that tree's package)."""
    # The ROS wheels' bootstrap variables would make the other tree's python skip its own set-up.
    strip = ("PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")
    env = {k: v for k, v in os.environ.items() if k not in strip}
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--seed", str(seed), "--config", config]
    command += ["--range", str(targets.start), str(targets.stop), str(legs.start), str(legs.stop)]
    result = subprocess.run(
        command, cwd=tree, env={**env, "PYTHONPATH": str(tree)}, capture_output=True, text=True, check=True
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def spread(values: np.ndarray, digits: int = 0) -> str:
    return f"{np.median(values):.{digits}f} / {np.percentile(values, 90):.{digits}f} / {values.max():.{digits}f}"


def summary_rows(records: dict[str, list[dict]]) -> dict[str, list[str]]:
    """Per kind: targets, time median / p90 / max (ms), success, forward solves, iterations, within limits."""
    out = {}
    for kind in KINDS:
        rows = records[kind]
        if not rows:
            out[kind] = ["0", "", "", "", "", ""]
            continue
        t = np.array([r["time"] for r in rows]) * 1e3
        forward = np.array([r["forward"] for r in rows])
        iterations = np.array([r["iterations"] for r in rows])
        out[kind] = [
            f"{len(rows)}",
            f"{np.median(t):.1f} / {np.percentile(t, 90):.1f} / {t.max():.0f}",
            f"{100 * np.mean([r['ok'] for r in rows]):.1f}%",
            spread(forward),
            spread(iterations),
            f"{100 * np.mean([r['within_limits'] for r in rows]):.0f}%",
        ]
    return out


def error_table(records: dict[str, list[dict]], label: str) -> list[str]:
    lines = [
        f"| {label} | error median (um) | p90 (um) | p99 (um) | max (um) | > 10 um | > 100 um |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in KINDS:
        e = np.array([r["error"] for r in records[kind]]) * 1e6
        if len(e) == 0:
            continue
        lines.append(
            f"| {kind} | {np.median(e):.3g} | {np.percentile(e, 90):.3g} | {np.percentile(e, 99):.3g} | "
            f"{e.max():.3g} | {np.sum(e > 10)} | {np.sum(e > 100)} |"
        )
    return lines


HEADER = (
    "| start | targets | time (ms) median / p90 / max | success (<= 0.1 mm) | forward solves median / p90 / max "
    "| iterations median / p90 / max | currents within limits |"
)


def single_table(records: dict[str, list[dict]]) -> str:
    lines = [HEADER, "|---|---|---|---|---|---|---|"]
    for kind, cells in summary_rows(records).items():
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    tables = [*error_table(records, "start"), "", *stopping_table(records), "", *seeds_table(records)]
    return "\n".join([*lines, "", *tables])


def stopping_table(records: dict[str, list[dict]]) -> list[str]:
    """Where the walk's and the hold's iterations go: per outcome, time per iteration, and the
    descents by start and the rule that ended them, with their share of the outcome's iterations
    and the gain the linearised model still predicted where they stopped short of the target."""
    lines = [
        "| start | outcome | targets | time per iteration (ms) | descents: start, rule | descents "
        "| iterations median / p90 / max | share of the iterations | predicted gain at the stop (mm) median / p90 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in ("walk", "hold"):
        for status in ("reached", "closest"):
            rows = [r for r in records[kind] if r["status"] == status and r["descents"]]
            if not rows:
                continue
            total = sum(r["iterations"] for r in rows)
            per_iteration = 1e3 * sum(r["time"] for r in rows) / max(total, 1)
            groups: dict[tuple[str, str], list[int]] = {}
            gains: dict[tuple[str, str], list[float]] = {}
            for r in rows:
                for start, iterations, why, _, gain in r["descents"]:
                    groups.setdefault((start, why), []).append(iterations)
                    if gain is not None:
                        gains.setdefault((start, why), []).append(1e3 * gain)
            for group, counts in sorted(groups.items(), key=lambda item: -sum(item[1])):
                g = np.array(gains.get(group, []))
                gain = f"{np.median(g):.3g} / {np.percentile(g, 90):.3g}" if len(g) else ""
                lines.append(
                    f"| {kind} | {status} | {len(rows)} | {per_iteration:.2f} | {', '.join(group)} | {len(counts)} "
                    f"| {spread(np.array(counts))} | {100 * sum(counts) / max(total, 1):.0f}% | {gain} |"
                )
    return lines


def seeds_table(records: dict[str, list[dict]]) -> list[str]:
    """What skipping the seeds would cost, step by step (the same question: the same warm state):
    on the steps answered ``closest`` after the own start and at least one seed, the own start's
    verified distance minus the answer's."""
    lines = [
        "| start | steps | seeds came nearer by > 0.01 mm | > 0.1 mm | > 1 mm | most (mm) |",
        "|---|---|---|---|---|---|",
    ]
    for kind in ("walk", "hold"):
        gains = np.array(
            [
                1e3 * (r["descents"][0][3] - r["reported_error"])
                for r in records[kind]
                if r["status"] == "closest"
                and len(r["descents"]) > 1
                and r["descents"][0][0] == "own"
                and r["descents"][0][3] is not None
            ]
        )
        if len(gains) == 0:
            lines.append(f"| {kind} | 0 | | | | |")
            continue
        lines.append(
            f"| {kind} | {len(gains)} | {np.sum(gains > 0.01)} | {np.sum(gains > 0.1)} | {np.sum(gains > 1)} "
            f"| {gains.max():.3g} |"
        )
    return lines


def paired(before: list[dict], after: list[dict]) -> list[tuple[dict, dict]]:
    """The records of the targets both trees solved, matched by key (a hold exists only where
    that tree's walk step was out of reach)."""
    by_key = {r["key"]: r for r in after}
    return [(b, by_key[b["key"]]) for b in before if b["key"] in by_key]


def comparison(before: dict[str, list[dict]], after: dict[str, list[dict]]) -> list[str]:
    """The answers target by target: currents and statuses (on the reachable targets, cold and
    warm, they should not change), the reported distances where either tree answered ``closest``."""
    lines = [
        "| start | targets | same status | currents differ (> 1e-12 A) | largest current difference (A) "
        "| reached before, not after | reached after, not before |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in KINDS:
        pairs = paired(before[kind], after[kind])
        if not pairs:
            lines.append(f"| {kind} | 0 | | | | | |")
            continue
        same = sum(b["status"] == a["status"] for b, a in pairs)
        diffs = [float(np.max(np.abs(np.subtract(b["currents"], a["currents"])))) for b, a in pairs]
        lost = sum(b["ok"] and not a["ok"] for b, a in pairs)
        gained = sum(a["ok"] and not b["ok"] for b, a in pairs)
        lines.append(
            f"| {kind} | {len(pairs)} | {same} | {sum(d > 1e-12 for d in diffs)} | {max(diffs):.3g} "
            f"| {lost} | {gained} |"
        )
    lines += [
        "",
        "Out of reach: the reported distance after minus before, on the targets that either tree "
        "answered `closest` (negative: the after tree came nearer).",
        "",
        "| start | targets | median (mm) | p10 (mm) | p90 (mm) | max (mm) "
        "| after worse by > 0.01 mm | > 0.1 mm | > 1 mm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for kind in KINDS:
        d = np.array(
            [
                a["reported_error"] - b["reported_error"]
                for b, a in paired(before[kind], after[kind])
                if "closest" in (a["status"], b["status"])
            ]
        )
        if len(d) == 0:
            lines.append(f"| {kind} | 0 | | | | | | | |")
            continue
        d *= 1e3
        lines.append(
            f"| {kind} | {len(d)} | {np.median(d):.3g} | {np.percentile(d, 10):.3g} | {np.percentile(d, 90):.3g} "
            f"| {d.max():.3g} | {np.sum(d > 0.01)} | {np.sum(d > 0.1)} | {np.sum(d > 1)} |"
        )
    return lines


def before_after(args: argparse.Namespace) -> str:
    trees = {"before": args.before.resolve(), "after": ROOT}
    records: dict[str, dict[str, list[dict]]] = {name: {kind: [] for kind in KINDS} for name in trees}
    config = str(ROOT / args.config)
    load = os.getloadavg()
    rounds = zip(chunks(args.targets, args.rounds), chunks(args.legs, args.rounds), strict=True)
    for r, (targets, legs) in enumerate(rounds):
        order = list(trees) if r % 2 == 0 else list(reversed(trees))
        for name in order:
            print(f"round {r + 1}/{args.rounds}: {name}", file=sys.stderr, flush=True)
            for kind, rows in run_tree(trees[name], targets, legs, args.seed, config).items():
                records[name][kind].extend(rows)
    rows = {name: summary_rows(records[name]) for name in trees}
    columns = ("targets", "time (ms) median / p90 / max", "success (<= 0.1 mm)", "forward solves median / p90 / max",
               "iterations median / p90 / max", "currents within limits")  # fmt: skip
    lines = [
        f"Before: {args.before} ; after: this tree. `python bench/inverse_bench.py --before {args.before} "
        f"--targets {args.targets} --legs {args.legs} --rounds {args.rounds} --seed {args.seed}`: "
        f"{args.rounds} rounds, the trees alternating, on a shared machine "
        f"(load average {load[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end).",
        "",
        "| start | what | before | after |",
        "|---|---|---|---|",
    ]
    for kind in KINDS:
        for c, column in enumerate(columns):
            lines.append(f"| {kind} | {column} | {rows['before'][kind][c]} | {rows['after'][kind][c]} |")
    lines += ["", *error_table(records["before"], "before"), "", *error_table(records["after"], "after"), ""]
    lines += comparison(records["before"], records["after"])
    lines += [
        "",
        "Where the after tree's iterations go, walk and hold, by outcome: the descents (one per start tried: "
        "`own` the warm state, `seed` a stored cold solution) and the rule that ended each.",
        "",
        *stopping_table(records["after"]),
        "",
        "What answering from the own start alone would have cost: on the out-of-reach steps where the seeds "
        "were tried, how much nearer they came than the own start (after tree).",
        "",
        *seeds_table(records["after"]),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--legs", type=int, default=20, help="legs of the 1 mm walk between random targets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="msg_config/prototype.yaml")
    parser.add_argument("--before", type=Path, help="a checkout of the earlier code: time both trees, interleaved")
    parser.add_argument("--rounds", type=int, default=4, help="rounds the targets and legs are split into")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--range", type=int, nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        t0, t1, l0, l1 = args.range
        print(json.dumps(run(range(t0, t1), range(l0, l1), args.seed, args.config)))
        return
    if args.before is None:
        clock = time.perf_counter()
        text = single_table(run(range(args.targets), range(args.legs), args.seed, args.config))
        print(f"{text}\n\n({time.perf_counter() - clock:.0f} s)")
        return
    text = before_after(args)
    print(text)
    RESULTS.write_text(text + "\n")


if __name__ == "__main__":
    main()
