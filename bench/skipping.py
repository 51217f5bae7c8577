"""Work the solver skips, measured (issue 5, section 5; the node-level rules are
measured by ``bench/node_latency.py``).

1. Warm starts: a stream of commands solved cold (from the straight catheter)
   and warm (from the previous equilibrium), per solve, along a random walk of
   the currents and along a smooth 100 Hz joystick sweep; and an unchanged
   input re-solved warm.
2. Zero gravity: the core skips the distributed-load sums and Jacobian terms
   when the tube weighs nothing; the same solves with and without gravity, and
   one residual + Jacobian evaluation at a fixed state.
3. Fewer segments: the smallest N of the midpoint scheme within 1, 0.1 and
   0.01 mm of worst-case tip error (bench/accuracy_vs_time.py cases), and its
   time against the default N = 27.

All alternatives are timed interleaved in one run; the figures are medians.

    PYTHONPATH=. python bench/skipping.py [--out bench/results/skipping.md]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.accuracy_vs_time import CASES, FIELD, PROTOTYPE, RESULTS, measure, needed_segments, references
from magcath_ros.model import DeflectionModel, catheter_from_dict, load_catheter
from magcath_ros.model.catheter import catheter_to_dict


def timed(fn: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def random_walk(steps: int, seed: int = 1, sigma: float = 0.004) -> np.ndarray:
    """Currents (steps, 6) of a random walk reflected at +-0.2 A."""
    rng = np.random.default_rng(seed)
    out, c = np.zeros((steps, 6)), np.zeros(6)
    for i in range(steps):
        c = c + rng.normal(0.0, sigma, 6)
        c = np.where(c > 0.2, 0.4 - c, c)
        c = np.where(c < -0.2, -0.4 - c, c)
        out[i] = c
    return out


def joystick(steps: int, rate: float = 100.0) -> np.ndarray:
    """A smooth sweep at ``rate`` Hz: the distal axial and side coils on slow sines."""
    t = np.arange(steps) / rate
    out = np.zeros((steps, 6))
    out[:, 3] = 0.2 * np.sin(2 * math.pi * 0.5 * t)
    out[:, 4] = 0.2 * np.sin(2 * math.pi * 0.3 * t + 1.0)
    out[:, 0] = 0.1 * np.sin(2 * math.pi * 0.2 * t)
    return out


def stream(model: DeflectionModel, currents: np.ndarray) -> dict[str, float]:
    """Each command solved cold and warm, interleaved: medians and iteration means."""
    cold_t, warm_t, cold_it, warm_it, failed = [], [], [], [], 0
    previous = model.solve(np.zeros(6), FIELD)
    for c in currents:
        tc, cold = timed(lambda c=c: model.solve(c, FIELD))
        tw, warm = timed(lambda c=c, p=previous: model.solve(c, FIELD, initial=p))
        cold_t.append(tc)
        warm_t.append(tw)
        cold_it.append(cold.iterations)
        warm_it.append(warm.iterations)
        if not warm.converged:
            failed += 1
        previous = warm if warm.converged else cold
    return {
        "cold": statistics.median(cold_t),
        "warm": statistics.median(warm_t),
        "cold_it": float(np.mean(cold_it)),
        "warm_it": float(np.mean(warm_it)),
        "failed": failed,
    }


def unchanged(model: DeflectionModel, repeats: int) -> tuple[float, float]:
    """Median time of re-solving an unchanged input warm, and cold."""
    currents = model.currents_vector(CASES["2-a"])
    sol = model.solve(currents, FIELD)
    warm, cold = [], []
    for _ in range(repeats):
        warm.append(timed(lambda: model.solve(currents, FIELD, initial=sol))[0])
        cold.append(timed(lambda: model.solve(currents, FIELD))[0])
    return statistics.median(warm), statistics.median(cold)


def gravity_models(segments: int) -> tuple[DeflectionModel, DeflectionModel]:
    with_g = load_catheter(PROTOTYPE)
    d = catheter_to_dict(with_g)
    d["environment"]["gravity"] = [0.0, 0.0, 0.0]
    return DeflectionModel(with_g, segments), DeflectionModel(catheter_from_dict(d), segments)


def gravity_cost(segments: int, repeats: int) -> dict[str, tuple[float, float, int, int]]:
    """(with gravity, without) medians and Newton iterations: cold solve, warm solve,
    residual + Jacobian at a fixed state."""
    models = gravity_models(segments)
    currents = models[0].currents_vector(CASES["2-a"])
    prev = [m.solve(0.95 * currents, FIELD) for m in models]
    states = [m.solve(currents, FIELD) for m in models]
    out: dict[str, list[list[float]]] = {"cold": [[], []], "warm": [[], []], "residual + Jacobian": [[], []]}
    for _ in range(repeats):
        for i, m in enumerate(models):
            out["cold"][i].append(timed(lambda m=m: m.solve(currents, FIELD))[0])
            out["warm"][i].append(timed(lambda m=m, i=i: m.solve(currents, FIELD, initial=prev[i]))[0])
            loads = m.loads(currents, np.asarray(FIELD))
            theta = states[i].angles
            out["residual + Jacobian"][i].append(
                timed(lambda m=m, loads=loads, theta=theta: m.equilibrium(theta, loads).jacobian().factor())[0]
            )
    medians = {k: (statistics.median(v[0]), statistics.median(v[1])) for k, v in out.items()}
    iterations = {
        "cold": tuple(m.solve(currents, FIELD).iterations for m in models),
        "warm": tuple(m.solve(currents, FIELD, initial=p).iterations for m, p in zip(models, prev, strict=True)),
        "residual + Jacobian": (1, 1),
    }
    return {k: (*v, *iterations[k]) for k, v in medians.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="commands per stream")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", type=Path, default=RESULTS / "skipping.md")
    args = parser.parse_args()
    lines = ["# Work skipped by the solver, measured", "", "Command: `PYTHONPATH=. python bench/skipping.py`", ""]

    lines += [
        "",
        "## Warm starts against cold solves (N = 27, midpoint, B = 3 T)",
        "",
        "| stream | cold median (ms) | warm median (ms) | saved | Newton iterations cold / warm | warm failures |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    model = DeflectionModel(load_catheter(PROTOTYPE), 27)
    for name, currents in (
        (f"random walk, {args.steps} steps of 4 mA", random_walk(args.steps)),
        (f"joystick sweep at 100 Hz, {args.steps} commands", joystick(args.steps)),
    ):
        s = stream(model, currents)
        lines.append(
            f"| {name} | {1e3 * s['cold']:.2f} | {1e3 * s['warm']:.2f} | {1 - s['warm'] / s['cold']:.0%} "
            f"| {s['cold_it']:.1f} / {s['warm_it']:.1f} | {s['failed']} |"
        )
    w, c = unchanged(model, args.repeats)
    lines.append(f"| unchanged input (case 2-a) | {1e3 * c:.2f} | {1e3 * w:.3f} | {1 - w / c:.0%} | | |")

    lines += [
        "",
        "## Zero gravity (distributed-load work skipped) against gravity, case 2-a",
        "",
        "| N | work | with gravity (ms) | zero gravity (ms) | saved | Newton iterations with / without |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for n in (27, 200):
        for work, (g, z, ig, iz) in gravity_cost(n, args.repeats).items():
            lines.append(f"| {n} | {work} | {1e3 * g:.3f} | {1e3 * z:.3f} | {1 - z / g:.0%} | {ig} / {iz} |")

    lines += [
        "",
        "## Fewer segments where the error budget allows (midpoint, worst case over cases 1-a..3-b)",
        "",
        "| tip error budget | N needed | cold (ms) | warm (ms) | cold saved vs N = 27 | warm saved vs N = 27 |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    refs = references(CASES)
    base = [measure("midpoint", 27, c, refs[c], 9) for c in CASES]
    base_cold = statistics.median(r.cold for r in base)
    base_warm = statistics.median(r.warm for r in base)
    for budget in (1e-3, 1e-4, 1e-5):
        n = needed_segments("midpoint", budget, refs)
        rows = [measure("midpoint", n, c, refs[c], 9) for c in CASES]  # type: ignore[arg-type]
        cold = statistics.median(r.cold for r in rows)
        warm = statistics.median(r.warm for r in rows)
        lines.append(
            f"| {1e3 * budget:g} mm | {n} | {1e3 * cold:.2f} | {1e3 * warm:.2f} "
            f"| {1 - cold / base_cold:.0%} | {1 - warm / base_warm:.0%} |"
        )
    lines.append("")
    lines.append(f"N = 27: cold {1e3 * base_cold:.2f} ms, warm {1e3 * base_warm:.2f} ms (medians over the cases).")
    lines.append("")
    lines.append("Planar fast path: the core has none; planar cases cost what 3D cases cost at the same N.")

    report = "\n".join(lines)
    print(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report + "\n")


if __name__ == "__main__":
    main()
