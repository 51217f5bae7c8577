"""``magcath fit``: Young's modulus and rest-shape forces from sessions (Section V-B).

    magcath fit bags/case_*.mcap [--steps 4] [--segments 27] [--scheme midpoint]
        [--force-axes x] [--tip-weight 1] [-o out/fitted.yaml] [--report out/fitted.sessions.yaml]

One Young's modulus for all sessions (within the maker's 1-50 MPa) and one virtual tip
force per session, from each session's rest step and ``--steps`` others, minimising the
tip and shape errors of Section IV-D (:mod:`magcath_ros.model.calibration`). Prints the
values with standard deviations and 95 % intervals, a message for each parameter the
data do not determine, and the errors on the steps used and on the held-out steps.

Outputs, settled before the fit starts: the fitted catheter YAML (``-o``: the
``--config`` catheter with the fitted modulus, tip force 0) and a report (``--report``,
default ``<output stem>.sessions.yaml`` beside it) with every value, its uncertainty,
each session's rest force and the residual check, which ``magcath evaluate
--fit-report`` reads. Names given with ``-o``/``--report`` are refused if they exist,
unless ``--overwrite``; without ``-o`` the outputs are ``out/fitted.yaml`` and
``out/fitted.sessions.yaml``, or the first free ``out/fitted_<n>.yaml`` pair, never
replacing an earlier fit. The residual is judged against the picking noise the data
show (:func:`magcath_ros.model.calibration.check_residual`): far above it, the fit
says so and names the likely cause. Exit codes: 0 a sound fit; 3 a fit with a warning
(a residual far above the noise, a parameter the data do not determine); 4 the
optimiser did not converge; 1 an error (one line on stderr); 2 a usage error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

from magcath_ros.cli import EXIT_ERROR, EXIT_FAILED, EXIT_OK, EXIT_UNSOUND
from magcath_ros.commands.evaluate import step_table, summary_table
from magcath_ros.commands.outputs import claim, fresh, numbered
from magcath_ros.commands.solve import add_model_arguments, read_catheter
from magcath_ros.model.calibration import MODULUS_BOUNDS, FitResult, ResidualCheck, check_residual, fit
from magcath_ros.model.catheter import catheter_to_dict
from magcath_ros.sessions import read_sessions, session_data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", type=Path, help="session MCAP files with measured shapes")
    add_model_arguments(parser)
    parser.add_argument("--steps", type=int, default=4, help="steps per session besides the rest shape (default 4)")
    parser.add_argument(
        "--force-axes", default="x", help="components of the rest force to fit (default x: in-plane lateral)"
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
        "determined); 4 the optimiser did not converge; 1 error (one line on stderr); 2 usage error"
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
        result = fit(
            base, data, steps=args.steps, segments=args.segments, scheme=args.scheme,
            force_axes=args.force_axes, tip_weight=args.tip_weight, progress=progress,
        )  # fmt: skip
        check = check_residual(result, base, data, args.segments, args.scheme, args.force_axes)
    except (ValueError, OSError) as exc:
        print(f"magcath fit: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    progress(f"done in {time.perf_counter() - start:.1f} s, {result.evaluations} evaluations: {result.message}")
    print(format_parameters(result, check))
    marks = {
        s.name: {st.index: ("used" if st.index in result.used[s.name] else "held out") for st in s.steps}
        for s in sessions
    }
    print()
    print(step_table(sessions, result.errors, marks))
    print()
    print(format_errors(result))
    try:
        write_outputs(result, check, base, args, output, report)
    except OSError as exc:
        print(f"magcath fit: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(f"wrote {output} and {report}")
    if not result.success:
        return EXIT_FAILED
    return EXIT_UNSOUND if result.warnings or not check.consistent else EXIT_OK


def format_parameters(result: FitResult, check: ResidualCheck) -> str:
    """The fitted values with std and 95 % interval, the residual check, then the warnings."""
    lines = [f"{'parameter':<28} {'value':>10} {'std':>9} {'95% interval':>23}  unit"]
    for p in result.parameters:
        unit, k = ("MPa", 1e-6) if p.name == "youngs_modulus" else ("mN", 1e3)
        flag = "" if p.identifiable else "  NOT DETERMINED"
        lines.append(
            f"{p.name:<28} {p.value * k:10.4f} {p.std * k:9.4f} [{p.low * k:10.4f}, {p.high * k:10.4f}]  {unit}{flag}"
        )
    lines.append(f"residual RMS {result.residual_rms * 1e3:.3f} mm per component; {result.message}")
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


def write_outputs(
    result: FitResult, check: ResidualCheck, base, args: argparse.Namespace, output: Path, report: Path
) -> None:
    """The fitted catheter YAML (tip force 0) and the report YAML."""
    mode = "w" if args.overwrite else "x"
    output.parent.mkdir(parents=True, exist_ok=True)
    report.parent.mkdir(parents=True, exist_ok=True)
    fitted = result.catheter(base)
    data = catheter_to_dict(fitted)
    e = result.youngs_modulus
    header = [
        f"# Fitted by `magcath fit` (Section V-B) from: {', '.join(str(p) for p in args.sessions)}",
        f"# youngs_modulus {e.value / 1e6:.4f} MPa +- {e.std / 1e6:.4f} (95% {e.low / 1e6:.4f}-{e.high / 1e6:.4f}),",
        f"# bounded to {MODULUS_BOUNDS[0] / 1e6:g}-{MODULUS_BOUNDS[1] / 1e6:g} MPa; {args.segments} segments, "
        f"scheme {args.scheme}, {args.steps} steps per session besides the rest shape.",
        f"# The rest-shape forces are per session: see {report.name} (magcath evaluate --fit-report {report}).",
    ]
    header += [f"#   {name}: tip_force {[round(v, 9) for v in f.tolist()]} N" for name, f in result.tip_forces.items()]
    with open(output, mode) as stream:
        stream.write("\n".join(header) + "\n")
        yaml.safe_dump(data, stream, sort_keys=False)
    params = {p.name: p for p in result.parameters}
    doc = {
        "youngs_modulus": _param(e),
        "sessions": {
            name: {
                "tip_force": [float(v) for v in f.tolist()],
                "parameters": {k: _param(p) for k, p in params.items() if k.endswith(f"[{name}]")},
                "used_steps": list(result.used[name]),
                "held_out_steps": list(result.held_out[name]),
            }
            for name, f in result.tip_forces.items()
        },
        "residual_rms": float(result.residual_rms),
        "segments": args.segments,
        "scheme": args.scheme,
        "residual_check": check.to_dict(),
        "warnings": [*result.warnings, *check.warnings],
        "optimizer": result.message,
    }
    with open(report, mode) as stream:
        yaml.safe_dump(doc, stream, sort_keys=False)


def _param(p) -> dict:
    return {
        "value": float(p.value),
        "std": float(p.std),
        "interval_95": [float(p.low), float(p.high)],
        "identifiable": bool(p.identifiable),
        "std_plain": float(p.std_plain),
        "std_robust": float(p.std_robust),
    }


if __name__ == "__main__":
    from magcath_ros.cli import main

    sys.exit(main(["fit", *sys.argv[1:]]))
