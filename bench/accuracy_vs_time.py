"""Run time against error of the deflection model (issue 5, section 2).

For each scheme and number of segments N, on the prototype's excitation cases
(the paper's Cases 1-a to 2-b at their largest currents, and two 3D cases with
side_y coils), in the field (-3, 0, 0) T:

* the tip error and the RMS error over the segment end points against the
  continuum Kirchhoff reference of ``bench/reference/kirchhoff.py`` (solved to
  rtol 1e-12, about 1e-10 m);
* the median wall time of a cold solve (from the straight catheter) and of a
  warm solve (from the equilibrium at 95 % of the currents: one step of a
  stream of commands), measured in the same run, interleaved.

Outputs: a markdown table on stdout and in ``bench/results/accuracy.md``, the
log-log Pareto plot ``bench/results/accuracy_vs_time.png``, and the smallest N
(by bisection over N) with which each scheme meets 0.1 mm and 0.01 mm of
worst-case tip error, with its time.

    PYTHONPATH=. python bench/accuracy_vs_time.py [--repeats 15] [--quick]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.reference.kirchhoff import rod_with_sections_from_yaml, solve_reference
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.discretisation import minimum_segments

ROOT = Path(__file__).resolve().parents[1]
PROTOTYPE = ROOT / "msg_config" / "prototype.yaml"
RESULTS = ROOT / "bench" / "results"
FIELD = (-3.0, 0.0, 0.0)
SCHEMES = ("paper", "midpoint")
SEGMENTS = (4, 5, 10, 15, 20, 27, 40, 60, 100, 200)  # 4: the fewest the prototype's sections allow
TARGETS = (1e-4, 1e-5)  # m
CASES: dict[str, dict[str, float]] = {
    "1-a": {"distal_axial": 0.2, "proximal_axial": 0.2},
    "1-b": {"distal_axial": 0.2, "proximal_axial": -0.2},
    "1-c": {"distal_axial": -0.2, "proximal_axial": 0.2},
    "1-d": {"distal_axial": -0.2, "proximal_axial": -0.2},
    "2-a": {"distal_axial": 0.2, "distal_side_x": 0.2},
    "2-b": {"distal_axial": 0.2, "distal_side_x": -0.2},
    "3-a": {"proximal_axial": 0.2, "distal_side_y": 0.2},
    "3-b": {
        "proximal_axial": 0.1,
        "proximal_side_y": 0.2,
        "distal_axial": 0.2,
        "distal_side_x": 0.2,
        "distal_side_y": 0.2,
    },
}


@dataclass(frozen=True)
class Row:
    """One scheme, N and case."""

    scheme: str
    segments: int
    case: str
    tip_error: float  # m
    rms_error: float  # m, over the segment end points 1..N
    cold: float  # s, median
    warm: float  # s, median


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, s."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def references(cases: Mapping[str, Mapping[str, float]]) -> dict[str, object]:
    """The continuum reference of each case, solved to rtol 1e-12: the same rod, its coil
    sets the prototype's sections (their real lengths and stiffness factors)."""
    catheter = load_catheter(PROTOTYPE)
    lengths = {s.name: s.length for s in catheter.coil_sets if s.length > 0.0}
    factors = {s.name: s.stiffness_factor for s in catheter.coil_sets if s.length > 0.0}
    out = {}
    for name, currents in cases.items():
        spec = rod_with_sections_from_yaml(PROTOTYPE, currents, FIELD, lengths, factors)
        ref = solve_reference(spec, rtol=1e-12, segments=4)
        if not ref.converged:
            raise RuntimeError(f"reference of case {name} did not converge: {ref.message}")
        out[name] = ref
    return out


def errors(model: DeflectionModel, positions: np.ndarray, ref: object) -> tuple[float, float]:
    """Tip error and RMS error over the segment end points 1..N, m."""
    exact = ref.positions(model.arc_lengths)  # type: ignore[attr-defined]
    gaps = np.linalg.norm(positions - exact, axis=1)
    return float(gaps[-1]), float(np.sqrt(np.mean(gaps[1:] ** 2)))


def measure(scheme: str, segments: int, case: str, ref: object, repeats: int) -> Row:
    """Errors and median cold and warm times of one configuration."""
    model = DeflectionModel(load_catheter(PROTOTYPE), segments=segments, scheme=scheme)
    currents = model.currents_vector(CASES[case])
    sol = model.solve(currents, FIELD)
    if not sol.converged:
        raise RuntimeError(f"{scheme} N={segments} case {case}: {sol.message}")
    previous = model.solve(0.95 * currents, FIELD)
    tip, rms = errors(model, sol.positions, ref)
    cold, warm = [], []
    for _ in range(repeats):  # interleaved, so that load changes hit both alike
        cold.append(median_time(lambda: model.solve(currents, FIELD), 1))
        warm.append(median_time(lambda: model.solve(currents, FIELD, initial=previous), 1))
    return Row(scheme, segments, case, tip, rms, statistics.median(cold), statistics.median(warm))


def worst_tip_error(scheme: str, segments: int, refs: Mapping[str, object]) -> float:
    """Worst tip error over the cases at ``segments``, m (no timing)."""
    worst = 0.0
    for case, ref in refs.items():
        model = DeflectionModel(load_catheter(PROTOTYPE), segments=segments, scheme=scheme)
        sol = model.solve(CASES[case], FIELD)
        worst = max(worst, errors(model, sol.positions, ref)[0])
    return worst


def needed_segments(scheme: str, target: float, refs: Mapping[str, object], limit: int = 4096) -> int | None:
    """Smallest N whose worst-case tip error is at most ``target`` (bisection; the
    error falls monotonically with N here), or None beyond ``limit``."""
    lo = minimum_segments(load_catheter(PROTOTYPE)) - 1
    hi = lo + 1
    while worst_tip_error(scheme, hi, refs) > target:
        lo, hi = hi, 2 * hi
        if hi > limit:
            return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if worst_tip_error(scheme, mid, refs) > target:
            lo = mid
        else:
            hi = mid
    return hi


def summary(rows: list[Row], scheme: str, segments: int) -> dict[str, float]:
    sel = [r for r in rows if r.scheme == scheme and r.segments == segments]
    return {
        "cold": statistics.median(r.cold for r in sel),
        "warm": statistics.median(r.warm for r in sel),
        "tip": max(r.tip_error for r in sel),
        "rms": max(r.rms_error for r in sel),
    }


def table(rows: list[Row], segments: tuple[int, ...]) -> str:
    """Table II with errors: per scheme, median times over the cases and worst errors."""
    lines = [
        "| N | paper cold (ms) | paper warm (ms) | paper tip (mm) | paper RMS (mm) "
        "| midpoint cold (ms) | midpoint warm (ms) | midpoint tip (mm) | midpoint RMS (mm) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in segments:
        cells = [str(n)]
        for scheme in SCHEMES:
            s = summary(rows, scheme, n)
            cells += [
                f"{1e3 * s['cold']:.2f}",
                f"{1e3 * s['warm']:.3f}",
                f"{1e3 * s['tip']:.4f}",
                f"{1e3 * s['rms']:.4f}",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def case_table(rows: list[Row], segments: tuple[int, ...]) -> str:
    """Tip error per case (mm), both schemes."""
    cases = sorted({r.case for r in rows})
    lines = ["| scheme | N | " + " | ".join(cases) + " |", "|---|---:|" + "---:|" * len(cases)]
    for scheme in SCHEMES:
        for n in segments:
            by_case = {r.case: r for r in rows if r.scheme == scheme and r.segments == n}
            lines.append(f"| {scheme} | {n} | " + " | ".join(f"{1e3 * by_case[c].tip_error:.4f}" for c in cases) + " |")
    return "\n".join(lines)


def needs_table(needs: dict[tuple[str, float], tuple[int | None, float, float]]) -> str:
    lines = ["| scheme | target | N needed | cold (ms) | warm (ms) |", "|---|---:|---:|---:|---:|"]
    for (scheme, target), (n, cold, warm) in needs.items():
        if n is None:
            lines.append(f"| {scheme} | {1e3 * target:g} mm | > 4096 | | |")
        else:
            lines.append(f"| {scheme} | {1e3 * target:g} mm | {n} | {1e3 * cold:.2f} | {1e3 * warm:.3f} |")
    return "\n".join(lines)


def fitted_order(rows: list[Row], scheme: str, segments: tuple[int, ...]) -> float:
    """Slope of log(worst tip error) against log(N) over N >= 10: the order of convergence."""
    ns = [n for n in segments if n >= 10]
    tips = [summary(rows, scheme, n)["tip"] for n in ns]
    return float(-np.polyfit(np.log(ns), np.log(tips), 1)[0])


def plot(rows: list[Row], segments: tuple[int, ...], path: Path) -> None:
    """Log-log Pareto plot: worst tip and RMS error against the median cold and warm time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, kind in zip(axes, ("cold", "warm"), strict=True):
        for scheme, colour in zip(SCHEMES, ("tab:red", "tab:blue"), strict=True):
            s = [summary(rows, scheme, n) for n in segments]
            t = [1e3 * x[kind] for x in s]
            ax.loglog(t, [1e3 * x["tip"] for x in s], "o-", color=colour, label=f"{scheme}: worst tip error")
            ax.loglog(t, [1e3 * x["rms"] for x in s], "s--", color=colour, alpha=0.6, label=f"{scheme}: worst RMS")
            for n, ti, x in zip(segments, t, s, strict=True):
                ax.annotate(str(n), (ti, 1e3 * x["tip"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
        for target in TARGETS:
            ax.axhline(1e3 * target, color="grey", lw=0.8, ls=":")
        ax.set_xlabel(f"median {kind} solve time (ms)")
        ax.set_title(f"{kind} solves (labels: N)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("error against the Kirchhoff rod (mm)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Prototype, cases 1-a..3-b at full current, B = 3 T")
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15, help="timed solves per configuration (median)")
    parser.add_argument("--quick", action="store_true", help="fewer N and repeats, for a smoke test")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    segments = (4, 10, 27) if args.quick else SEGMENTS
    repeats = 3 if args.quick else args.repeats
    args.out.mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    refs = references(CASES)
    ref_time = statistics.median(r.solve_time for r in refs.values())  # type: ignore[attr-defined]
    rows = [measure(s, n, c, refs[c], repeats) for s in SCHEMES for n in segments for c in CASES]
    needs: dict[tuple[str, float], tuple[int | None, float, float]] = {}
    for scheme in SCHEMES:
        for target in TARGETS:
            n = needed_segments(scheme, target, refs)
            if n is None:
                needs[(scheme, target)] = (None, float("nan"), float("nan"))
                continue
            timed = [measure(scheme, n, c, refs[c], repeats) for c in CASES]
            needs[(scheme, target)] = (
                n,
                statistics.median(r.cold for r in timed),
                statistics.median(r.warm for r in timed),
            )

    report = "\n\n".join(
        [
            "# Accuracy against run time",
            f"Machine: {platform.node()}, {platform.processor() or platform.machine()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}; {repeats} interleaved timed solves "
            "per configuration, medians; times are the median over the cases, errors the worst case. "
            f"Warm: from the equilibrium at 95 % of the currents. Reference: Kirchhoff rod, rtol 1e-12 "
            f"(median {1e3 * ref_time:.0f} ms per case). Field (-3, 0, 0) T; cases: "
            + "; ".join(f"{k} {v}" for k, v in CASES.items()),
            "Command: `PYTHONPATH=. python bench/accuracy_vs_time.py`",
            "## Segments, time and error (Table II with errors)",
            table(rows, segments),
            "Measured order of convergence of the worst tip error (N >= 10): "
            + ", ".join(f"{s} {fitted_order(rows, s, segments):.2f}" for s in SCHEMES),
            "## N needed for a worst-case tip error of 0.1 mm and 0.01 mm",
            needs_table(needs),
            "## Tip error per case (mm)",
            case_table(rows, segments),
            f"Total benchmark time {time.perf_counter() - start:.0f} s.",
        ]
    )
    print(report)
    (args.out / "accuracy.md").write_text(report + "\n")
    plot(rows, segments, args.out / "accuracy_vs_time.png")


if __name__ == "__main__":
    main()
