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

Outputs, settled before the fit starts: the fitted catheter YAML (``-o``: the
``--config`` catheter with the fitted modulus and section stiffness) and a report
(``--report``, default ``<output stem>.sessions.yaml`` beside it) with every value, its
uncertainty, each session's rest force or curvature and the residual check, which
``magcath evaluate --fit-report`` reads. Names given with ``-o``/``--report`` are refused
if they exist, unless ``--overwrite``; without ``-o`` the outputs are ``out/fitted.yaml``
and ``out/fitted.sessions.yaml``, or the first free ``out/fitted_<n>.yaml`` pair, never
replacing an earlier fit. The residual is judged against the picking noise the data
show (:func:`magcath_ros.model.calibration.check_residual`): far above it, the fit says
so and names the likely cause. Exit codes (:func:`exit_code`): 0 a sound fit; 3 a fit with
a warning (a residual far above the noise, a parameter the data do not determine, steps or
sessions that disagree more than picking noise explains: a test that fires in 5 % of fits
on data the model describes, :mod:`magcath_ros.model.fit_uncertainty`); 4 the optimiser
did not converge; 1 an error (one line on stderr); 2 a usage error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

from magcath_ros.commands.evaluate import step_table, summary_table
from magcath_ros.commands.outputs import claim, fresh, numbered
from magcath_ros.commands.solve import add_model_arguments, read_catheter
from magcath_ros.exit_codes import EXIT_ERROR, EXIT_FAILED, EXIT_OK, EXIT_UNSOUND
from magcath_ros.model.calibration import FitResult, ResidualCheck, check_residual, fit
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
    parser.add_argument(
        "-o", "--output", type=Path, default=None,
        help=f"fitted catheter YAML (default {DEFAULT_OUTPUT}, or {numbered(DEFAULT_OUTPUT, 2)} ... if taken)",
    )  # fmt: skip
    parser.add_argument(
        "--report", type=Path, default=None, help="fit report YAML (default <output stem>.sessions.yaml beside it)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the -o / --report files if they exist")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.epilog = (
        "Outputs: -o and --report; names you give are refused if they exist unless --overwrite; the default names "
        "never replace an earlier fit (the next free out/fitted_<n>.yaml is used and printed).\n"
        "exit codes: 0 a sound fit; 3 a fit with a warning (residual far above the noise, a parameter not "
        "determined, steps or sessions that disagree beyond the picking noise); 4 the optimiser did not converge; "
        "1 error (one line on stderr); 2 usage error"
    )


DEFAULT_OUTPUT = Path("out/fitted.yaml")


def report_for(output: Path) -> Path:
    """The default report beside a fitted catheter YAML: ``<stem>.sessions.yaml``."""
    return output.with_name(f"{output.stem}.sessions.yaml")


def settle_outputs(args: argparse.Namespace) -> tuple[Path, Path]:
    """(catheter YAML, report) of this run: given names checked, default names fresh."""
    if args.output is not None:
        output = args.output
        report = args.report or report_for(output)
        claim([output, report], args.overwrite)
        return output, report
    if args.report is not None:
        claim([args.report], args.overwrite)
        return numbered(DEFAULT_OUTPUT, fresh(lambda n: [numbered(DEFAULT_OUTPUT, n)])), args.report
    n = fresh(lambda n: [numbered(DEFAULT_OUTPUT, n), report_for(numbered(DEFAULT_OUTPUT, n))])
    output = numbered(DEFAULT_OUTPUT, n)
    return output, report_for(output)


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
        output, report = settle_outputs(args)
        base = read_catheter(args.config)
        sessions = read_sessions(args.sessions, base.coil_names)
        data = [session_data(s, base.coil_names) for s in sessions]
        start = time.perf_counter()
        progress(f"{len(data)} session(s), {args.segments} segments, scheme {args.scheme}; writing {output}")
        options = dict(
            steps=args.steps, segments=args.segments, scheme=args.scheme, force_axes=args.force_axes,
            curvature_axes=args.curvature_axes, rest_pieces=args.rest_pieces, sections=args.sections,
            tip_weight=args.tip_weight,
        )  # fmt: skip
        result = fit(base, data, groups=args.fit, progress=progress, **options)
        progress(f"done in {time.perf_counter() - start:.2f} s, {result.evaluations} evaluations: {result.message}")
        check = check_residual(result, base, data, args.segments, args.scheme, args.force_axes)
        scores = None
        if args.compare:

            def fit_variant(catheter, groups):
                if catheter == base and tuple(groups) == result.groups:
                    return result
                progress(f"comparison: fitting {', '.join(groups)}")
                return fit(catheter, data, groups=groups, **options)

            scores = compare(base, fit_variant)
    except (ValueError, OSError) as exc:
        print(f"magcath fit: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(format_parameters(result, check))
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
    try:
        write_outputs(result, check, base, args, output, report, scores)
    except OSError as exc:
        print(f"magcath fit: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(f"wrote {output} and {report}")
    return exit_code(result, check)


def exit_code(result: FitResult, check: ResidualCheck) -> int:
    """The fit's exit code: 4 unconverged, 3 a warning or a residual far above the noise, else 0."""
    if not result.success:
        return EXIT_FAILED
    return EXIT_UNSOUND if result.warnings or not check.consistent else EXIT_OK


def format_parameters(result: FitResult, check: ResidualCheck) -> str:
    """The fitted values with std and 95 % interval, the residual check, then the warnings."""
    lines = [f"{'parameter':<32} {'value':>10} {'std':>9} {'95% interval':>23}  unit"]
    for p in result.parameters:
        k = p.display
        flag = "" if p.identifiable else "  NOT DETERMINED"
        lines.append(
            f"{p.name:<32} {p.value * k:10.4f} {p.std * k:9.4f} [{p.low * k:10.4f}, {p.high * k:10.4f}]  {p.unit}{flag}"
        )
    lines.append(f"residual RMS {result.residual_rms * 1e3:.3f} mm per measured coordinate; {result.message}")
    lines.append(check.summary())
    lines += [f"warning: {w}" for w in (*result.warnings, *check.warnings)]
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
    result: FitResult,
    check: ResidualCheck,
    base,
    args: argparse.Namespace,
    output: Path,
    report: Path,
    scores: list[VariantScore] | None = None,
) -> None:
    """The fitted catheter YAML (the session-independent values) and the report YAML."""
    mode = "w" if args.overwrite else "x"
    output.parent.mkdir(parents=True, exist_ok=True)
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
    with open(output, mode) as stream:
        stream.write("\n".join(header) + "\n")
        yaml.safe_dump(data, stream, sort_keys=False)
    doc = report_document(result)
    doc.update(
        residual_rms=float(result.residual_rms),
        segments=args.segments,
        scheme=args.scheme,
        residual_check=check.to_dict(),
        warnings=[*result.warnings, *check.warnings],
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
    with open(report, mode) as stream:
        yaml.safe_dump(doc, stream, sort_keys=False)
