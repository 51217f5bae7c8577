"""Coil sections and rest curvature against the independent continuum reference (issue 13).

The catheter of the sample sessions' truth (``bags/sessions_truth.yaml``): the
prototype with each coil set a section of its real length (18.55 mm proximal,
19.05 mm distal) three times as stiff as the tube, its torque and weight spread
along it, and a uniform rest curvature per case. For each of the six cases at
its largest currents, both schemes at N = 27, 54, 108, 216 are compared with
the Kirchhoff reference (``bench/reference/kirchhoff.py``, ``rod_with_sections_from_yaml``,
solved to rtol 1e-12): the tip error, the RMS error over the segment end
points, and the observed order of convergence. Then the cost: a cold and a warm
solve with sections and rest curvature against the point model at the same N,
interleaved in one run.

    PYTHONPATH=. python bench/sections_accuracy.py [--repeats 30]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np
import yaml

from bench.reference.kirchhoff import rod_with_sections_from_yaml, solve_reference
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.catheter import Catheter, CurvaturePiece

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
TRUTH = yaml.safe_load((ROOT / "bags" / "sessions_truth.yaml").read_text())
RESULTS = ROOT / "bench" / "results"
SEGMENTS = (27, 54, 108, 216)
FIELD = tuple(TRUTH["field"])


def section_catheter(curvature: tuple[float, float, float]) -> Catheter:
    """The sessions' truth catheter as a magcath_ros description."""
    base = load_catheter(PROTOTYPE)
    sets = tuple(
        dataclasses.replace(
            s,
            length=TRUTH["section_lengths"][s.name],
            stiffness_factor=TRUTH["section_stiffness_factor"],
        )
        for s in base.coil_sets
    )
    tube = dataclasses.replace(base.tube, youngs_modulus=TRUTH["youngs_modulus"])
    rest = (CurvaturePiece(0.0, tube.length, curvature),)
    return dataclasses.replace(base, tube=tube, coil_sets=sets, rest_curvature=rest)


def cases() -> dict[str, tuple[dict[str, float], tuple[float, float, float]]]:
    """Case -> (currents of its last step in A, rest curvature in 1/m)."""
    out = {}
    for name, case in TRUTH["cases"].items():
        currents = {coil: 1e-3 * ma for coil, ma in case["steps_mA"][-1].items()}
        out[name] = (currents, tuple(case["rest_curvature"]))
    return out


def reference(currents: dict[str, float], curvature: tuple[float, float, float]):
    spec = rod_with_sections_from_yaml(
        PROTOTYPE,
        currents,
        FIELD,
        TRUTH["section_lengths"],
        TRUTH["section_stiffness_factor"],
        youngs_modulus=TRUTH["youngs_modulus"],
        rest_curvature=curvature,
        tip_force=(0.0, 0.0, 0.0),
        tip_moment=(0.0, 0.0, 0.0),
    )
    ref = solve_reference(spec, rtol=1e-12, segments=4)
    if not ref.converged:
        raise RuntimeError(f"reference did not converge for {currents}")
    return ref


def errors(model: DeflectionModel, positions: np.ndarray, ref) -> tuple[float, float]:
    """(tip error, RMS over the segment end points), m."""
    gaps = np.linalg.norm(positions - ref.positions(model.arc_lengths), axis=1)
    return float(gaps[-1]), float(np.sqrt(np.mean(gaps[1:] ** 2)))


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    lines = ["| scheme | N | " + " | ".join(cases()) + " | worst tip (mm) | worst RMS (mm) |"]
    lines.append("|---|---:|" + "---:|" * (len(cases()) + 2))
    worst: dict[tuple[str, int], float] = {}
    refs = {name: reference(c, k) for name, (c, k) in cases().items()}
    for scheme in ("midpoint", "paper"):
        for n in SEGMENTS:
            tips, rmss = [], []
            for name, (currents, curvature) in cases().items():
                model = DeflectionModel(section_catheter(curvature), n, scheme)
                sol = model.solve(currents, FIELD)
                if not (sol.converged and sol.stable):
                    raise RuntimeError(f"{scheme} N={n} {name}: {sol.message}")
                tip, rms = errors(model, sol.positions, refs[name])
                tips.append(tip)
                rmss.append(rms)
            worst[scheme, n] = max(tips)
            lines.append(
                f"| {scheme} | {n} | " + " | ".join(f"{1e3 * t:.4f}" for t in tips) + f" | {1e3 * max(tips):.4f} | "
                f"{1e3 * max(rmss):.4f} |"
            )
    orders = []
    for scheme in ("midpoint", "paper"):
        slope = np.polyfit(np.log(SEGMENTS), np.log([worst[scheme, n] for n in SEGMENTS]), 1)[0]
        orders.append(f"{scheme} {-slope:.2f}")
    lines += ["", "Observed order of convergence (worst tip error, N = 27..216): " + ", ".join(orders), ""]

    # Cost: sections and rest curvature against the point model, same N, interleaved.
    lines += [
        "| N | point cold (ms) | sections cold (ms) | ratio | point warm (ms) | sections warm (ms) | ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    currents, curvature = cases()["case_1a"]
    for n in (27, 108):
        point = DeflectionModel(load_catheter(PROTOTYPE), n)
        sections = DeflectionModel(section_catheter(curvature), n)
        times: dict[str, list[float]] = {"pc": [], "sc": [], "pw": [], "sw": []}
        p95 = point.solve({k: 0.95 * v for k, v in currents.items()}, FIELD)
        s95 = sections.solve({k: 0.95 * v for k, v in currents.items()}, FIELD)
        for _ in range(args.repeats):
            times["pc"].append(median_time(lambda m=point: m.solve(currents, FIELD), 1))
            times["sc"].append(median_time(lambda m=sections: m.solve(currents, FIELD), 1))
            times["pw"].append(median_time(lambda m=point, s=p95: m.solve(currents, FIELD, initial=s), 1))
            times["sw"].append(median_time(lambda m=sections, s=s95: m.solve(currents, FIELD, initial=s), 1))
        med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
        lines.append(
            f"| {n} | {med['pc']:.3f} | {med['sc']:.3f} | {med['sc'] / med['pc']:.2f} | {med['pw']:.3f} | "
            f"{med['sw']:.3f} | {med['sw'] / med['pw']:.2f} |"
        )
    text = "\n".join(lines)
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sections_accuracy.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
