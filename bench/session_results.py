"""The README's results table: the fitted model against the six sample sessions (issue 6).

Fits one Young's modulus and one rest force per session at N = 27 (Section V-B, the rest
shape and 4 other steps of each session), then evaluates every step of every session
with the fitted parameters (Section IV-D) and prints, per case, the largest tip error,
RMS shape error and single-point error beside the values Liu et al. report (Section
V-C). The sessions are SYNTHETIC (bags/README.md): the comparison says how the model
fares against a higher-fidelity rod with picking noise, not against the real catheter.

Usage::

    python bench/session_results.py [--segments 27] [--steps 4] [--scheme midpoint]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from magcath_ros.model import load_catheter  # noqa: E402
from magcath_ros.model.calibration import fit  # noqa: E402
from magcath_ros.model.evaluation import ErrorSummary  # noqa: E402
from magcath_ros.sessions import read_sessions, session_data  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=27)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--scheme", default="midpoint")
    args = parser.parse_args()
    catheter = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    sessions = read_sessions([ROOT / "bags" / f"{c}.mcap" for c in CASES], catheter.coil_names)
    start = time.perf_counter()
    result = fit(
        catheter, [session_data(s, catheter.coil_names) for s in sessions],
        steps=args.steps, segments=args.segments, scheme=args.scheme,
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    e = result.youngs_modulus
    print(
        f"Fitted at N = {args.segments} ({args.scheme}) from the rest shape and {args.steps} steps per session "
        f"in {elapsed:.1f} s: E = {e.value / 1e6:.2f} MPa, 95 % interval {e.low / 1e6:.2f}-{e.high / 1e6:.2f} MPa "
        "(truth of the synthetic sessions: 10.15 MPa)."
    )
    print()
    print(
        "| case | steps | max tip error (mm) | paper | max RMS shape error (mm) | paper | max point error (mm) "
        "| paper | held-out steps: max tip / max RMS (mm) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in CASES:
        errs = result.errors[name]
        s = ErrorSummary.of(list(errs.values()))
        held = ErrorSummary.of([errs[i] for i in result.held_out[name]])
        tip, rms, point = PAPER[name]
        print(
            f"| {name[5]}-{name[6]} | {s.steps} | {s.max_tip * 1e3:.2f} | {tip:.2f} "
            f"| {s.max_rms * 1e3:.2f} | {rms:.2f} | {s.max_point * 1e3:.2f} | {point:.2f} "
            f"| {held.max_tip * 1e3:.2f} / {held.max_rms * 1e3:.2f} |"
        )
    for w in result.warnings:
        print(f"\nwarning: {w}")


if __name__ == "__main__":
    main()
