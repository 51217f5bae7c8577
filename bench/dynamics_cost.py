"""The dynamic model's cost: CPU and wall time per simulated second, at N = 27 and 100.

The prototype hanging in water (msg_config/prototype.yaml, the 3 T field along -x),
from rest under zero currents, a current step at t = 0 (distal axial 0.1 A, proximal
side x 0.05 A) and 1 s of motion, at the integrator's steps 5 and 10 ms. Each case runs
``--repeats`` times after a warm-up (the kernels compiled, the first Jacobian); the
table quotes medians, the Newton iterations and Jacobian refreshes per step, and the
tip's distance at 1 s from the same run at half the step (the time-step error).

Writes bench/results/dynamics_cost.md. Usage: python bench/dynamics_cost.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.dynamics import CatheterDynamics

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "dynamics_cost.md"
FIELD = (-3.0, 0.0, 0.0)
STEP = np.array([0.0, 0.05, 0.0, 0.1, 0.0, 0.0])
TARGETS = {27: 0.05, 100: 0.5}  # s of computing per simulated second (issue 19)


def measure(segments: int, dt: float, repeats: int) -> dict[str, float]:
    dynamics = CatheterDynamics(DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments))
    rest = dynamics.rest(np.zeros(6), FIELD)
    dynamics.simulate(rest, STEP, FIELD, 0.1, dt)  # warm-up
    cpu, wall = [], []
    for _ in range(repeats):
        dynamics = CatheterDynamics(dynamics.model)  # no Jacobian kept from the last run
        c0, w0 = time.process_time(), time.perf_counter()
        trajectory = dynamics.simulate(rest, STEP, FIELD, 1.0, dt)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        if not trajectory.converged:
            raise SystemExit(f"N={segments}, dt={dt}: {trajectory.message}")
    finer = CatheterDynamics(dynamics.model).simulate(rest, STEP, FIELD, 1.0, dt / 2.0)
    steps = len(trajectory.states) - 1
    return {
        "cpu": statistics.median(cpu),
        "wall": statistics.median(wall),
        "iterations": sum(s.iterations for s in trajectory.states) / steps,
        "refreshes": sum(s.refreshes for s in trajectory.states),
        "error": float(np.linalg.norm(trajectory.tips[-1] - finer.tips[-1])),
        "swing": float(np.max(np.abs(trajectory.tips[:, 0] - trajectory.tips[0, 0]))),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    rows = []
    for segments in (27, 100):
        for dt in (0.01, 0.005):
            r = measure(segments, dt, args.repeats)
            met = "yes" if r["cpu"] <= TARGETS[segments] else "no"
            rows.append(
                f"| {segments} | {dt * 1e3:g} | {r['cpu'] * 1e3:.0f} | {r['wall'] * 1e3:.0f} | "
                f"{TARGETS[segments] * 1e3:.0f} ({met}) | {r['iterations']:.1f} | {r['refreshes']} | "
                f"{r['error'] * 1e3:.3f} | {r['swing'] * 1e3:.1f} |"
            )
            print(rows[-1], flush=True)
    load_after = os.getloadavg()[0]
    text = "\n".join(
        [
            "# Cost of the dynamic model",
            "",
            "One simulated second of the prototype hanging in water after a current step "
            "(`python bench/dynamics_cost.py`), medians of "
            f"{args.repeats} runs. The target is CPU time per simulated second (issue 19).",
            "",
            "| N | step (ms) | CPU (ms) | wall (ms) | target (ms, met) | Newton iterations per step | "
            "Jacobian refreshes | tip vs half the step at 1 s (mm) | largest swing (mm) |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"Machine: 2 cores shared with other jobs; load average {load_before:.1f} before the run and "
            f"{load_after:.1f} after it (CPU time is less sensitive to the load than wall time, but not immune).",
            "",
        ]
    )
    RESULTS.write_text(text)
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
