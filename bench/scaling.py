"""How the forward solve's cost grows with N and with the number of coil sets.

    .venv/bin/python bench/scaling.py

Cold and warm (1 % change of every current) solve times, medians of repeated
solves, for the prototype at N = 27 .. 800, and for catheters of the
prototype's tube carrying 1, 2, 4 or 8 coil sets (each one axial coil at
0.2 A, spread evenly to the tip) at N = 40. The fitted exponent is the slope of
log(time) against log(N) over the largest three N.
"""

from __future__ import annotations

import time

import numpy as np

from magcath_ros.model import DeflectionModel, catheter_from_dict, load_catheter
from magcath_ros.model.catheter import catheter_to_dict
from magcath_ros.resources import default_catheter_path

FIELD = (-3.0, 0.0, 0.0)


def median_time(fn, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def cold_and_warm(model: DeflectionModel, currents: np.ndarray, runs: int) -> tuple[float, float]:
    base = model.solve(currents, FIELD)
    nudged = 0.99 * currents
    cold = median_time(lambda: model.solve(currents, FIELD), runs)
    warm = median_time(lambda: model.solve(nudged, FIELD, initial=base), 3 * runs)
    return cold, warm


def with_sets(count: int) -> DeflectionModel:
    d = catheter_to_dict(load_catheter(default_catheter_path()))
    length = d["catheter"]["length"]
    d["coil_sets"] = [
        {
            "name": f"set{i}",
            "position": length * (i + 1) / count,
            "mass": 3.0e-4,
            "coils": [{"name": f"axial{i}", "turns": 130, "area": 1.555e-5, "axis": [0, 0, 1], "max_current": 0.2}],
        }
        for i in range(count)
    ]
    return DeflectionModel(catheter_from_dict(d), 40)


def main() -> None:
    prototype = load_catheter(default_catheter_path())
    currents = np.array([0.2, 0.0, 0.0, 0.2, 0.0, 0.0])
    print("| N | cold (ms) | warm (ms) |")
    print("|---:|---:|---:|")
    ns, colds, warms = [27, 50, 100, 200, 400, 800], [], []
    for n in ns:
        cold, warm = cold_and_warm(DeflectionModel(prototype, n), currents, 7 if n <= 200 else 3)
        colds.append(cold)
        warms.append(warm)
        print(f"| {n} | {cold * 1e3:.2f} | {warm * 1e3:.2f} |")
    logs = np.log(ns[-3:])
    print(
        f"\nexponent over N = {ns[-3]}..{ns[-1]}: cold {np.polyfit(logs, np.log(colds[-3:]), 1)[0]:.2f}, "
        f"warm {np.polyfit(logs, np.log(warms[-3:]), 1)[0]:.2f}\n"
    )
    print("| coil sets (N = 40) | cold (ms) | warm (ms) |")
    print("|---:|---:|---:|")
    for count in (1, 2, 4, 8):
        model = with_sets(count)
        cold, warm = cold_and_warm(model, np.full(count, 0.2 / count), 7)
        print(f"| {count} | {cold * 1e3:.2f} | {warm * 1e3:.2f} |")


if __name__ == "__main__":
    main()
