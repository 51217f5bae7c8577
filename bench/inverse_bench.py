"""Benchmark of the damped least squares inverse (Liu et al. 2017) at N = 27.

Targets are tips of random currents within the limits (cold forward solves, so
reachable on the forward model's ramp-from-zero branch). Cold: no warm state
(``reset()``), checked by an independent cold forward solve of the returned
currents. Warm: the solver last solved a target 1 mm away (its warm state is
that solution), checked by an independent forward solve from that state, the
model's semantics (see :mod:`magcath_ros.model.inverse`). The seeds of cold
starts are built before timing (once per field; their build time is printed).
Walk: from one random reachable target to the next in 1 mm steps, each step a
warm inverse from the last one's solution; the straight line between two
reachable tips can leave the workspace, so some steps are out of reach
(status ``closest``), as a user dragging a target would do.
Prints markdown tables; medians, since this machine is shared and noisy.

    PYTHONPATH=. python bench/inverse_bench.py [--targets 200] [--legs 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from magcath_ros.model import DeflectionModel, InverseResult, InverseSolver, Solution, load_catheter

FIELD = (-3.0, 0.0, 0.0)


def run(targets: int, legs: int, seed: int, config: str) -> dict[str, dict[str, float]]:
    model = DeflectionModel(load_catheter(config), segments=27)
    inverse = InverseSolver(model)
    clock = time.perf_counter()
    inverse.prepare(FIELD)
    print(f"seeds: {inverse.seed_count + 1} cold solves in {time.perf_counter() - clock:.2f} s (once per field)\n")
    rng = np.random.default_rng(seed)
    rows: dict[str, dict[str, list[float]]] = {"cold": {}, "warm": {}}
    for _ in range(targets):
        currents = rng.uniform(-1.0, 1.0, len(model.coil_names)) * model.max_currents
        truth = model.solve(currents, FIELD)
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
        for name, result, goal, start in (("cold", cold, target, None), ("warm", warm, moved, cold.solution)):
            record(rows[name], model, result, goal, start)
    rows["walk"] = walk(model, inverse, rng, legs)
    return rows  # type: ignore[return-value]


def walk(model: DeflectionModel, inverse: InverseSolver, rng: np.random.Generator, legs: int) -> dict[str, list[float]]:
    """Warm inverses along straight 1 mm steps between random reachable targets."""
    tips = []
    while len(tips) < legs + 1:
        truth = model.solve(rng.uniform(-1.0, 1.0, len(model.coil_names)) * model.max_currents, FIELD)
        if truth.converged:
            tips.append(truth.tip_position)
    inverse.reset()
    inverse.solve(tips[0], FIELD)
    row: dict[str, list[float]] = {}
    for a, b in itertools.pairwise(tips):
        steps = max(1, int(np.ceil(np.linalg.norm(b - a) / 1e-3)))
        for k in range(1, steps + 1):
            goal = a + (b - a) * k / steps
            if goal[2] <= 0.0:
                continue
            start = inverse.last_solution
            record(row, model, inverse.solve(goal, FIELD), goal, start)
    return row


def record(
    row: dict[str, list[float]], model: DeflectionModel, result: InverseResult, goal: np.ndarray, start: Solution | None
) -> None:
    """Append one inverse's figures to ``row``, checked by an independent forward solve
    from the start the inverse had (the model's semantics)."""
    check = model.solve(result.current_vector, FIELD, initial=start)
    error = float(np.linalg.norm(check.tip_position - goal)) if check.converged else np.inf
    for key, value in (
        ("time", result.solve_time),
        ("error", error),
        ("ok", float(error <= 1e-4 and result.status == "reached")),
        ("forward", result.forward_solves),
        ("iterations", result.iterations),
        ("within_limits", float(np.all(np.abs(result.current_vector) <= model.max_currents))),
    ):
        row.setdefault(key, []).append(value)


def table(rows: dict) -> str:
    lines = [
        "| start | targets | median time (ms) | p90 time (ms) | max time (ms) | success (<= 0.1 mm) "
        "| forward solves (median / p90 / max) | iterations (median / p90 / max) | currents within limits |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        t = np.array(row["time"]) * 1e3
        f, it = np.array(row["forward"]), np.array(row["iterations"])
        lines.append(
            f"| {name} | {len(t)} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} | {t.max():.0f} | "
            f"{100 * np.mean(row['ok']):.1f}% | {np.median(f):.0f} / {np.percentile(f, 90):.0f} / {f.max():.0f} | "
            f"{np.median(it):.0f} / {np.percentile(it, 90):.0f} / {it.max():.0f} | "
            f"{100 * np.mean(row['within_limits']):.0f}% |"
        )
    lines += [
        "",
        "| start | error median (um) | p90 (um) | p99 (um) | max (um) | > 10 um | > 100 um |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        e = np.array(row["error"]) * 1e6
        lines.append(
            f"| {name} | {np.median(e):.3g} | {np.percentile(e, 90):.3g} | {np.percentile(e, 99):.3g} | "
            f"{e.max():.3g} | {np.sum(e > 10)} | {np.sum(e > 100)} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--legs", type=int, default=20, help="legs of the 1 mm walk between random targets")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default="msg_config/prototype.yaml")
    args = parser.parse_args()
    print(table(run(args.targets, args.legs, args.seed, args.config)))


if __name__ == "__main__":
    main()
