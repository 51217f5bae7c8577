"""The README's results table: the paper's model and ours against the six sample sessions.

Fits, at N = 27 from the rest shape and 4 other steps of each session (Section V-B), the
model variants of :mod:`magcath_ros.model.fit_comparison` on the same steps: the paper's
(point coil sets, one Young's modulus, a virtual tip force per session), and ours (the
coil sets as sections of their real length, the modulus, one shared stiffness factor of
the sections, a rest curvature per session), with sections and forces between them. Then
it evaluates every step of every session with each fit (Section IV-D) and prints, per
case, the largest tip error, RMS shape error and single-point error of both models beside
the values Liu et al. report (Section V-C), the held-out steps, and the noise floor: the
generator's true shapes (``bench/synthetic.py``) scored against the same picks. Last, the
comparison by BIC, our fitted values against the truth, and the cost of each fit.

The sessions are SYNTHETIC (bags/README.md): the comparison says how each model fares
against a higher-fidelity rod with picking noise, not against the real catheter.

Usage::

    PYTHONPATH=. python bench/session_results.py [--segments 27] [--steps 4] [--repeats 5]

Writes ``bench/results/sessions.md``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import yaml

from bench.synthetic import case_steps, truth_shape
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.calibration import fit
from magcath_ros.model.evaluation import ErrorSummary, step_errors
from magcath_ros.model.fit_comparison import VARIANTS, compare
from magcath_ros.sessions import read_sessions, session_data

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
CASES = ("case_1a", "case_1b", "case_1c", "case_1d", "case_2a", "case_2b")
# Section V-C (NOTES.md): max tip error, max RMS shape error, max single-point error, mm.
PAPER = {
    "case_1a": (3.75, 1.47, 8.21),
    "case_1b": (2.34, 3.19, 11.24),
    "case_1c": (3.51, 3.48, 12.49),
    "case_1d": (4.70, 3.42, 10.28),
    "case_2a": (3.24, 3.22, 9.35),
    "case_2b": (2.65, 2.72, 7.78),
}
PAPERS_MODEL, OURS = "paper", "sections+rest-curvature"


def noise_floor(sessions, segments: int) -> dict[str, ErrorSummary]:
    """Per case, the errors of the generator's true shapes against the picks."""
    arcs = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments).arc_lengths
    out = {}
    for s in sessions:
        errors, last = [], None
        for step, currents in zip(s.steps, case_steps(s.name), strict=True):
            last = truth_shape(s.name, currents, initial=last)
            errors.append(step_errors(step.measured, last.positions(arcs), arcs))
        out[s.name] = ErrorSummary.of(errors)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=27)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5, help="fits per variant for the cost (median)")
    args = parser.parse_args()
    catheter = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    sessions = read_sessions([ROOT / "bags" / f"{c}.mcap" for c in CASES], catheter.coil_names)
    data = [session_data(s, catheter.coil_names) for s in sessions]
    truth = yaml.safe_load((ROOT / "bags" / "sessions_truth.yaml").read_text())
    first = time.perf_counter()
    fit(catheter, data, steps=args.steps, segments=args.segments)  # the kernels load on the first solves
    first = time.perf_counter() - first
    costs: dict[tuple[str, bool], list[tuple[float, float]]] = {}  # (groups, with sections) -> (wall, CPU) s

    def fit_variant(base, groups):
        times = []
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            result = fit(base, data, steps=args.steps, segments=args.segments, groups=groups)
            times.append((time.perf_counter() - t0, time.process_time() - c0))
        costs[",".join(groups), any(s.length > 0.0 for s in base.coil_sets)] = times
        return result

    scores = {s.variant.name: s for s in compare(catheter, fit_variant)}
    default = fit_variant(catheter, ("modulus", "forces"))  # `magcath fit` as it comes: the file's sections
    per_set = fit(catheter, data, steps=args.steps, segments=args.segments, groups=VARIANTS[-1].groups,
                  sections="per-set")  # fmt: skip
    floor = noise_floor(sessions, args.segments)
    lines = results_table(scores, floor)
    lines += ["", *comparison_table(scores), "", *fitted_values(scores[OURS].result, truth), ""]
    lines += [*sharing(scores[OURS].result, per_set), ""]
    lines.append(
        f"Cost of one fit (median of {args.repeats}, kernels loaded; the first fit in a process took {first:.2f} s):"
    )
    lines.append("")
    lines += ["| fit | median wall (s) | median CPU (s) | evaluations |", "|---|---:|---:|---:|"]
    rows = [("`magcath fit` default (the prototype file's sections; E, forces)", ("modulus,forces", True), default)]
    rows += [(v.name, (",".join(v.groups), v.name != PAPERS_MODEL), scores[v.name].result) for v in VARIANTS]
    for label, key, result in rows:
        wall, cpu = (statistics.median(t[i] for t in costs[key]) for i in (0, 1))
        lines.append(f"| {label} | {wall:.3f} | {cpu:.3f} | {result.evaluations} |")
    print("\n".join(lines))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sessions.md").write_text("\n".join(lines) + "\n")


def results_table(scores, floor) -> list[str]:
    lines = [
        "| case | steps | max tip error (mm): published / paper's model / ours / truth | "
        "max RMS shape error (mm): published / paper's model / ours / truth | "
        "max point error (mm): published / paper's model / ours | "
        "held-out steps, max tip / max RMS (mm): paper's model / ours |",
        "|---|---:|---|---|---|---|",
    ]
    for name in CASES:
        paper, ours = (scores[v].result for v in (PAPERS_MODEL, OURS))
        s_p, s_o = (ErrorSummary.of(list(r.errors[name].values())) for r in (paper, ours))
        h_p, h_o = (ErrorSummary.of([r.errors[name][i] for i in r.held_out[name]]) for r in (paper, ours))
        tip, rms, point = PAPER[name]
        f = floor[name]
        lines.append(
            f"| {name[5]}-{name[6]} | {s_o.steps} "
            f"| {tip:.2f} / {s_p.max_tip * 1e3:.2f} / **{s_o.max_tip * 1e3:.2f}** / {f.max_tip * 1e3:.2f} "
            f"| {rms:.2f} / {s_p.max_rms * 1e3:.2f} / **{s_o.max_rms * 1e3:.2f}** / {f.max_rms * 1e3:.2f} "
            f"| {point:.2f} / {s_p.max_point * 1e3:.2f} / **{s_o.max_point * 1e3:.2f}** "
            f"| {h_p.max_tip * 1e3:.2f} / {h_p.max_rms * 1e3:.2f}; "
            f"**{h_o.max_tip * 1e3:.2f} / {h_o.max_rms * 1e3:.2f}** |"
        )
    return lines


def comparison_table(scores) -> list[str]:
    any_result = next(iter(scores.values())).result
    lines = [
        f"Model variants on the same steps (BIC = n ln(RSS/m) + k ln n, n = {any_result.observation_count} measured "
        f"coordinates, m = {any_result.residual_count} residuals):",
        "",
        "| variant | parameters k | residual RMS per measured coordinate (mm) | used steps: max tip / max RMS (mm) "
        "| held-out steps: max tip / max RMS (mm) | BIC | dBIC |",
        "|---|---:|---:|---|---|---:|---:|",
    ]
    for s in scores.values():
        held = f"{s.held_out.max_tip * 1e3:.2f} / {s.held_out.max_rms * 1e3:.2f}" if s.held_out else "-"
        lines.append(
            f"| {s.variant.name} ({s.variant.description}) | {s.parameters} | {s.residual_rms * 1e3:.3f} "
            f"| {s.used.max_tip * 1e3:.2f} / {s.used.max_rms * 1e3:.2f} | {held} | {s.bic:.1f} | {s.delta_bic:.1f} |"
        )
    return lines


def sharing(shared, per_set) -> list[str]:
    """One stiffness factor for both sections against one each (with rest curvature)."""
    from magcath_ros.model.fit_comparison import information_criterion

    def bic(r):
        return information_criterion(r.residual_sum_of_squares, r.residual_count, r.observation_count,
                                     len(r.parameters))  # fmt: skip

    lines = ["One stiffness factor shared by both sections, or one each (with E and rest curvature):", ""]
    lines += ["| fit | factor(s), 95 % interval | BIC |", "|---|---|---:|"]
    for label, r in (("shared", shared), ("per set", per_set)):
        factors = "; ".join(
            f"{p.name} {p.value:.2f} ({p.low:.2f}-{p.high:.2f})" for p in r.parameters if p.name.startswith("stiff")
        )
        lines.append(f"| {label} | {factors} | {bic(r):.1f} |")
    return lines


def fitted_values(result, truth) -> list[str]:
    true = {"youngs_modulus": truth["youngs_modulus"], "stiffness_factor": truth["section_stiffness_factor"]}
    true.update({f"rest_curvature_y[{n}]": c["rest_curvature"][1] for n, c in truth["cases"].items()})
    lines = [
        "Ours, fitted (95 % intervals; the truth of the synthetic sessions beside):",
        "",
        "| parameter | fitted | 95 % interval | truth |",
        "|---|---:|---|---:|",
    ]
    for p in result.parameters:
        k = p.display
        lines.append(
            f"| {p.name} | {p.value * k:.4g} {p.unit} | {p.low * k:.4g} - {p.high * k:.4g} | {true[p.name] * k:.4g} |"
        )
    lines += ["", *[f"warning: {w}" for w in result.warnings]] if result.warnings else []
    return lines


if __name__ == "__main__":
    main()
