"""Forward-solve benchmark (issue 2, section 6): the prototype with both axial
coils at 200 mA in 3 T.

    .venv/bin/python bench/model_bench.py [--runs 50]

Prints a markdown table: cold solve at N=27 and N=200, warm re-solve after a
1 mA change, medians (and 90th percentiles) of ``--runs`` solves, and each
scheme's tip difference from a fine N=800 solve.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from magcath_ros.model import SCHEMES, DeflectionModel, load_catheter
from magcath_ros.resources import default_catheter_path

FIELD = (-3.0, 0.0, 0.0)
CURRENTS = {"proximal_axial": 0.2, "distal_axial": 0.2}
NUDGED = {"proximal_axial": 0.199, "distal_axial": 0.2}


def timed(fn, runs: int) -> np.ndarray:
    """Wall times (s) of ``runs`` calls of ``fn``."""
    out = np.empty(runs)
    for i in range(runs):
        start = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - start
    return out


def row(name: str, times: np.ndarray, target_ms: float) -> str:
    median, p90 = np.median(times) * 1e3, np.percentile(times, 90) * 1e3
    return f"| {name} | {median:.2f} | {p90:.2f} | {target_ms:g} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=50)
    args = parser.parse_args()
    catheter = load_catheter(default_catheter_path())
    fine = DeflectionModel(catheter, 800).solve(CURRENTS, FIELD).tip_position

    cpu = platform.processor() or platform.machine()
    print(f"Machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}")
    print()
    print("| solve (prototype, both axial coils 200 mA, 3 T) | median [ms] | 90th pct [ms] | target [ms] |")
    print("|---|---|---|---|")
    tips = {}
    for scheme in SCHEMES:
        m27 = DeflectionModel(catheter, 27, scheme)
        base = m27.solve(CURRENTS, FIELD)
        tips[scheme, 27] = base.tip_position
        print(row(f"{scheme}, N=27, cold", timed(lambda m=m27: m.solve(CURRENTS, FIELD), args.runs), 10))
        warm = timed(lambda m=m27, b=base: m.solve(NUDGED, FIELD, initial=b), args.runs)
        print(row(f"{scheme}, N=27, warm after a 1 mA change", warm, 1))
        m200 = DeflectionModel(catheter, 200, scheme)
        tips[scheme, 200] = m200.solve(CURRENTS, FIELD).tip_position
        print(
            row(f"{scheme}, N=200, cold", timed(lambda m=m200: m.solve(CURRENTS, FIELD), max(10, args.runs // 5)), 100)
        )
    print()
    print("| scheme | N | tip - tip(N=800) [mm] |")
    print("|---|---|---|")
    for (scheme, n), tip in tips.items():
        print(f"| {scheme} | {n} | {np.linalg.norm(tip - fine) * 1e3:.4f} |")
    print(f"| paper vs midpoint | 27 | {np.linalg.norm(tips['paper', 27] - tips['midpoint', 27]) * 1e3:.4f} |")


if __name__ == "__main__":
    main()
