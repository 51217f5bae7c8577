"""``magcath fit``: the catheter's parameters from sessions (Section V-B, and beyond).

    magcath fit bags/case_*.mcap [--fit modulus,forces] [--sections shared] [--rest-pieces 1]
        [--steps 4] [--segments 27] [--scheme midpoint] [--force-axes x] [--curvature-axes y]
        [--tip-weight 1] [--compare] [-o out/fitted.yaml] [--report out/fitted.sessions.yaml]

``--fit`` names what is fitted (:mod:`magcath_ros.model.calibration`): ``modulus`` (one
Young's modulus for all sessions, within the maker's 1-50 MPa), ``forces`` (a virtual tip
force per session), ``sections`` (the coil sections' stiffness factor, one shared or
``--sections per-set``; the catheter file must give the sets a length) and
``rest-curvature`` (per session, uniform or ``--rest-pieces`` pieces). The default,
``modulus,forces``, is the paper's. The fit uses each session's rest step and ``--steps``
others and minimises the tip and shape errors of Section IV-D. It prints the values with
standard deviations and 95 % intervals (picking noise, discretisation and, where the steps
disagree more than picking noise explains, their scatter), a message for each parameter
the data do not determine, and the errors on the steps used and on the held-out steps.
``--compare`` also fits the paper's model (point coil sets, forces) and the sections with
forces and with rest curvature on the same steps, and prints their residuals, held-out
errors and BIC.

Writes the fitted catheter YAML (``-o``: the ``--config`` catheter with the fitted modulus
and section stiffness) and a report (``--report``, default ``<output stem>.sessions.yaml``)
with every value, its uncertainty and each session's rest force or curvature, which
``magcath evaluate --fit-report`` reads. Exit code 0 (parameters the data do not
determine are flagged in the output and the report), 1 if the optimiser did not
converge, 2 for bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

from magcath_ros.commands.evaluate import step_table, summary_table
from magcath_ros.commands.solve import add_model_arguments
from magcath_ros.model import load_catheter
from magcath_ros.model.calibration import FitResult, fit
from magcath_ros.model.catheter import catheter_to_dict
from magcath_ros.model.fit_comparison import VariantScore, compare
from magcath_ros.model.fit_parameters import DEFAULT_GROUPS, GROUPS, SECTION_SHARING, parse_groups
from magcath_ros.model.fit_report import report_document
from magcath_ros.sessions import read_sessions, session_data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", type=Path, help="session MCAP files with measured shapes")
    add_model_arguments(parser)
    parser.add_argument(
        "--fit",
        type=_groups,
        default=DEFAULT_GROUPS,
        metavar="GROUPS",
        help=f"what to fit, comma-separated from {', '.join(GROUPS)} (default {','.join(DEFAULT_GROUPS)}: the paper's)",
    )
    parser.add_argument(
        "--sections",
        choices=SECTION_SHARING,
        default="shared",
        help="with --fit sections: one stiffness factor for all coil sections (default) or one per set",
    )
    parser.add_argument(
        "--rest-pieces", type=int, default=1, help="with --fit rest-curvature: equal pieces per session (default 1)"
    )
    parser.add_argument("--steps", type=int, default=4, help="steps per session besides the rest shape (default 4)")
    parser.add_argument(
        "--force-axes", default="x", help="components of the rest force to fit (default x: in-plane lateral)"
    )
    parser.add_argument(
        "--curvature-axes", default="y", help="components of the rest curvature to fit (default y: in the x-z plane)"
    )
    parser.add_argument(
        "--compare", action="store_true", help="also fit the paper's model and the section variants; compare them"
    )
    parser.add_argument("--tip-weight", type=float, default=1.0, help="extra weight of the tip error (default 1)")
    parser.add_argument("-o", "--output", type=Path, default=Path("out/fitted.yaml"), help="fitted catheter YAML")
    parser.add_argument("--report", type=Path, default=None, help="fit report YAML (default <output>.sessions.yaml)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _groups(text: str) -> tuple[str, ...]:
    try:
        return parse_groups(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    def progress(text: str) -> None:
        if not args.quiet:
            print(f"magcath fit: {text}", file=sys.stderr, flush=True)

    try:
        if args.tip_weight < 0.0:
            raise ValueError(f"--tip-weight must not be negative, got {args.tip_weight}")
        base = load_catheter(args.config)
        sessions = read_sessions(args.sessions, base.coil_names)
        data = [session_data(s, base.coil_names) for s in sessions]
        start = time.perf_counter()
        progress(f"{len(data)} session(s), {args.segments} segments, scheme {args.scheme}")
        options = dict(
            steps=args.steps, segments=args.segments, scheme=args.scheme, force_axes=args.force_axes,
            curvature_axes=args.curvature_axes, rest_pieces=args.rest_pieces, sections=args.sections,
            tip_weight=args.tip_weight,
        )  # fmt: skip
        result = fit(base, data, groups=args.fit, progress=progress, **options)
        progress(f"done in {time.perf_counter() - start:.2f} s, {result.evaluations} evaluations: {result.message}")
        scores = None
        if args.compare:

            def fit_variant(catheter, groups):
                if catheter == base and tuple(groups) == result.groups:
                    return result
                progress(f"comparison: fitting {', '.join(groups)}")
                return fit(catheter, data, groups=groups, **options)

            scores = compare(base, fit_variant)
    except (ValueError, OSError) as exc:
        print(f"magcath fit: {exc}", file=sys.stderr)
        return 2
    print(format_parameters(result))
    marks = {
        s.name: {st.index: ("used" if st.index in result.used[s.name] else "held out") for st in s.steps}
        for s in sessions
    }
    print()
    print(step_table(sessions, result.errors, marks))
    print()
    print(format_errors(result))
    if scores is not None:
        print()
        print(format_comparison(scores))
    report = args.report or args.output.with_name(f"{args.output.stem}.sessions.yaml")
    try:
        write_outputs(result, base, args, report, scores)
    except OSError as exc:
        print(f"magcath fit: {exc}", file=sys.stderr)
        return 2
    progress(f"wrote {args.output} and {report}")
    return 0 if result.success else 1


def format_parameters(result: FitResult) -> str:
    """The fitted values with std and 95 % interval, then the warnings."""
    lines = [f"{'parameter':<32} {'value':>10} {'std':>9} {'95% interval':>23}  unit"]
    for p in result.parameters:
        k = p.display
        flag = "" if p.identifiable else "  NOT DETERMINED"
        lines.append(
            f"{p.name:<32} {p.value * k:10.4f} {p.std * k:9.4f} [{p.low * k:10.4f}, {p.high * k:10.4f}]  {p.unit}{flag}"
        )
    lines.append(f"residual RMS {result.residual_rms * 1e3:.3f} mm per component; {result.message}")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def format_errors(result: FitResult) -> str:
    """Summary of the errors on the used and on the held-out steps, per session and over all."""
    out = []
    for label, pick in (("steps used in the fit", result.used), ("held-out steps", result.held_out)):
        groups = [(name, [errs[i] for i in pick[name]]) for name, errs in result.errors.items()]
        if any(g for _, g in groups):
            out.append(f"errors on the {label} (mm)")
            out.append(summary_table(groups))
    return "\n\n".join(out)


def format_comparison(scores: list[VariantScore]) -> str:
    """The model variants side by side: parameters, residual, errors used / held out (mm), BIC."""
    first = scores[0].result
    head = (
        f"{'model variant':<25} {'k':>3} {'resid RMS':>9}  {'used: max tip':>13} {'max RMS':>7}  "
        f"{'held out: max tip':>17} {'max RMS':>7} {'BIC':>9} {'dBIC':>7}"
    )
    lines = [
        "model variants fitted to the same steps (mm; BIC = n ln(RSS/m) + k ln n with k parameters, "
        f"n = {first.observation_count} measured coordinates, m = {first.residual_count} residuals; "
        "lower is better, a difference above 10 is strong evidence)",
        head,
        "-" * len(head),
    ]
    for s in scores:
        held = (
            f"{s.held_out.max_tip * 1e3:17.2f} {s.held_out.max_rms * 1e3:7.2f}" if s.held_out else f"{'-':>17} {'-':>7}"
        )
        lines.append(
            f"{s.variant.name:<25} {s.parameters:>3} {s.residual_rms * 1e3:9.3f}  {s.used.max_tip * 1e3:13.2f} "
            f"{s.used.max_rms * 1e3:7.2f}  {held} {s.bic:9.1f} {s.delta_bic:7.1f}"
        )
    lines += [f"  {s.variant.name}: {s.variant.description}" for s in scores]
    return "\n".join(lines)


def write_outputs(
    result: FitResult, base, args: argparse.Namespace, report: Path, scores: list[VariantScore] | None = None
) -> None:
    """The fitted catheter YAML (the session-independent values) and the report YAML."""
    args.output.parent.mkdir(parents=True, exist_ok=True)
    report.parent.mkdir(parents=True, exist_ok=True)
    data = catheter_to_dict(result.catheter(base))
    shared = [p for p in result.parameters if not p.name.endswith("]")]
    sources = ", ".join(str(p) for p in args.sessions)
    header = [f"# Fitted by `magcath fit --fit {','.join(result.groups)}` from: {sources}"]
    header += [
        f"#   {p.name} {p.value * p.display:.4f} {p.unit} +- {p.std * p.display:.4f} "
        f"(95% {p.low * p.display:.4f}-{p.high * p.display:.4f})"
        for p in shared
    ]
    header += [
        f"# {args.segments} segments, scheme {args.scheme}, {args.steps} steps per session besides the rest shape.",
        f"# Each session's rest force and rest curvature: see {report.name} (magcath evaluate --fit-report {report}).",
    ]
    with open(args.output, "w") as stream:
        stream.write("\n".join(header) + "\n")
        yaml.safe_dump(data, stream, sort_keys=False)
    doc = report_document(result)
    doc.update(
        residual_rms=float(result.residual_rms),
        segments=args.segments,
        scheme=args.scheme,
        warnings=list(result.warnings),
        optimizer=result.message,
    )
    if scores is not None:
        doc["comparison"] = {
            s.variant.name: {
                "description": s.variant.description,
                "parameters": s.parameters,
                "residual_rms": float(s.residual_rms),
                "used_max_tip_error": float(s.used.max_tip),
                "used_max_rms_error": float(s.used.max_rms),
                "held_out_max_tip_error": float(s.held_out.max_tip) if s.held_out else None,
                "held_out_max_rms_error": float(s.held_out.max_rms) if s.held_out else None,
                "bic": float(s.bic),
                "delta_bic": float(s.delta_bic),
            }
            for s in scores
        }
    with open(report, "w") as stream:
        yaml.safe_dump(doc, stream, sort_keys=False)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="magcath fit")
    add_arguments(parser)
    sys.exit(run(parser.parse_args(), []))
