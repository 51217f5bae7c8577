"""Do the paper's fit's 95 % intervals hold, and does exit 3 mean something? (issue 22)

Sessions from the independent continuum rod (:mod:`bench.independent`: three sessions of
9, 9 and 7 steps ramping the axial and side coils, a secret E and a secret tip force per
session, not made by our model), fitted as ``magcath fit --force-axes xz`` does (E and the
x and z of each session's tip force, the rest step and 4 others per session, N = 27).
The true shapes are solved once; each trial picks them afresh with its own seed.

* **Coverage**, per setting (picks per shape 19 or 50, the clamp point noisy or exact,
  noise 0.2, 0.5 or 1 mm on x and z): how often the 95 % interval of E and of each
  tip-force component holds the truth, with its binomial 95 % interval (Wilson); the
  spread of the fitted E over the trials against the std the fit reports; the rate of
  exit 3 (:func:`magcath_ros.commands.fit.exit_code`).
* **Alarms** (``--alarm-trials`` per case, 19 and 50 picks at 0.5 mm, clamp noisy): how often
  exit 3 fires on data the model does not describe: E 10 % apart between the sessions, a
  rest curvature of 2 or 3 1/m (the rest tip 25 or 37 mm off the axis) not fitted, point coil sets
  (length 0) fitted to section data.

    PYTHONPATH=. python bench/fit_coverage.py [--trials 100] [--alarm-trials 20] [--output FILE]

Writes ``bench/results/fit_coverage.md`` (or ``--output``). Run in an old checkout (with
this file and ``bench/independent.py`` copied in) for a before.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time
from pathlib import Path

import numpy as np

from bench import independent
from magcath_ros.commands import fit as fit_command
from magcath_ros.model import load_catheter
from magcath_ros.model.calibration import check_residual, fit

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
SEED = 20261220  # trial t of setting s draws from default_rng([SEED, s, t, session])
PICKS = (19, 50)
CLAMP = (True, False)
NOISE_MM = (0.2, 0.5, 1.0)
SEGMENTS, SCHEME, FORCE_AXES = 27, "midpoint", "xz"
Z95 = 1.959963984540054


def wilson(k: int, n: int) -> tuple[float, float]:
    """The Wilson score 95 % interval of a binomial proportion k / n."""
    p = k / n
    centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
    half = Z95 * np.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2)) / (1 + Z95**2 / n)
    return max(centre - half, 0.0), min(centre + half, 1.0)


def share(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n} ({lo:.0%}-{hi:.0%})"


def exit_code(result, check) -> int:
    """The CLI's exit code; an old checkout without the function decides as its CLI did."""
    if hasattr(fit_command, "exit_code"):
        return fit_command.exit_code(result, check)
    return 4 if not result.success else (3 if result.warnings or not check.consistent else 0)


def one_fit(catheter, sessions):
    result = fit(catheter, sessions, force_axes=FORCE_AXES, segments=SEGMENTS, scheme=SCHEME)
    check = check_residual(result, catheter, sessions, SEGMENTS, SCHEME, FORCE_AXES)
    return result, check, exit_code(result, check)


CAUSES = ("scatter", "sessions", "residual", "std limit", "other")


def reason(result, check) -> str:
    """What raised exit 3, briefly (the first of :data:`CAUSES` that did): the steps'
    scatter, the sessions' disagreement (both the scatter test's family), the residual
    check, a parameter's std over its limit, anything else (a bound, a rank)."""
    for cause, text in (("scatter", "steps disagree about"), ("sessions", "sessions disagree")):
        if any(text in w for w in result.warnings):
            return cause
    if not check.consistent:
        return "residual"
    if any("hardly determine" in w for w in result.warnings):
        return "std limit"
    return "other"


def causes_text(causes: list[str]) -> str:
    why = ", ".join(f"{c} {causes.count(c)}" for c in CAUSES if causes.count(c))
    return f" ({why})" if why else ""


def coverage_rows(catheter, truths, trials: int, seed: int) -> tuple[list[str], list[float]]:
    truth = independent.true_values()
    forces = {a: [n for n in truth if n.startswith(f"tip_force_{a}")] for a in "xz"}
    lines = [
        "| picks | clamp | noise (mm) | E covered | tip_force_x covered (3 sessions pooled) "
        "| tip_force_z covered (pooled) | worst single force | sd of E / mean std | naive E covered "
        "| largest tip-force std, median (mN) | exit 3 (causes) | scatter test's family (scatter or sessions) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    times = []
    for s, (picks, noisy, noise) in enumerate(itertools.product(PICKS, CLAMP, NOISE_MM)):
        hits: dict[str, list[bool]] = {n: [] for n in truth if not n.startswith("tip_force_y")}
        naive, e_values, e_std, codes, causes, force_std = [], [], [], [], [], []
        for t in range(trials):
            sessions = independent.measure(truths, catheter.coil_names, picks=picks, noise=noise * 1e-3,
                                           noisy_clamp=noisy, seed=[seed, s, t])  # fmt: skip
            t0 = time.perf_counter()
            result, check, code = one_fit(catheter, sessions)
            times.append(time.perf_counter() - t0)
            for p in result.parameters:
                if p.name in hits:
                    hits[p.name].append(p.low <= truth[p.name] <= p.high)
            force_std.append(max(p.std for p in result.parameters if p.name.startswith("tip_force")))
            e = result.youngs_modulus
            naive.append(abs(e.value - truth["youngs_modulus"]) <= Z95 * e.std_plain)
            e_values.append(e.value)
            e_std.append(e.std)
            codes.append(code)
            if code == 3:
                causes.append(reason(result, check))
        pooled = {a: sum(sum(hits[n]) for n in names) for a, names in forces.items()}
        worst = min(sum(hits[n]) for names in forces.values() for n in names)
        flagged = sum(c == 3 for c in codes)
        family = sum(c in ("scatter", "sessions") for c in causes)
        lines.append(
            f"| {picks} | {'noisy' if noisy else 'exact'} | {noise:g} | {share(sum(hits['youngs_modulus']), trials)} "
            f"| {share(pooled['x'], 3 * trials)} | {share(pooled['z'], 3 * trials)} | {worst}/{trials} "
            f"| {np.std(e_values, ddof=1) / np.mean(e_std):.2f} | {sum(naive)}/{trials} "
            f"| {np.median(force_std) * 1e3:.3f} | {share(flagged, trials)}{causes_text(causes)} "
            f"| {share(family, trials)} |"
        )
        print(lines[-1], flush=True)
    return lines, times


def point_coils(catheter):
    """The catheter with point coil sets (the paper's model): every set's length 0."""
    sets = tuple(dataclasses.replace(c, length=0.0) for c in catheter.coil_sets)
    return dataclasses.replace(catheter, coil_sets=sets)


def alarm_rows(catheter, trials: int, seed: int) -> list[str]:
    cases = [
        ("E 10 % apart between the sessions", independent.truths(modulus_spread=0.10), catheter),
        ("rest curvature 2 1/m, not fitted", independent.truths(rest_curvature=2.0), catheter),
        ("rest curvature 3 1/m, not fitted", independent.truths(rest_curvature=3.0), catheter),
        ("point coil sets fitted to section data", independent.truths(), point_coils(catheter)),
    ]
    lines = ["| data the model does not describe | picks | exit 3 (causes) |", "|---|---:|---:|"]
    for c, (label, truths, model) in enumerate(cases):
        for picks in PICKS:
            codes, causes = [], []
            for t in range(trials):
                sessions = independent.measure(truths, catheter.coil_names, picks=picks, noise=0.5e-3,
                                               noisy_clamp=True, seed=[seed, 100 + c, picks, t])  # fmt: skip
                result, check, code = one_fit(model, sessions)
                codes.append(code)
                if code == 3:
                    causes.append(reason(result, check))
            lines.append(f"| {label} | {picks} | {share(sum(x == 3 for x in codes), trials)}{causes_text(causes)} |")
            print(lines[-1], flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--alarm-trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--output", type=Path, default=RESULTS / "fit_coverage.md")
    args = parser.parse_args()
    catheter = load_catheter(ROOT / "msg_config" / "prototype.yaml")
    start = time.perf_counter()
    truths = independent.truths()
    print(f"true shapes from the reference rod in {time.perf_counter() - start:.1f} s", flush=True)
    table, times = coverage_rows(catheter, truths, args.trials, args.seed)
    alarms = alarm_rows(catheter, args.alarm_trials, args.seed)
    noise_map = {
        3: "residuals, each pick's offset across the model's centreline",
        2: "exact matching (drawn)",
        1: "whole matching, linearised",
        0: "interpolation between two picks",
    }[_matching()]
    truth = independent.true_values()
    lines = [
        f"Sessions from the independent Kirchhoff rod (`bench/independent.py`: 3 sessions of 9, 9 and 7 steps, "
        f"secret E = {truth['youngs_modulus'] / 1e6:g} MPa and a tip force per session), fitted like "
        f"`magcath fit --force-axes xz` (E and x, z of each tip force; rest step + 4 per session; N = {SEGMENTS}); "
        f"{args.trials} trials per setting, the truth fixed, the noise new; seed {args.seed}; picking noise "
        f"propagated through the {noise_map}; median fit and check {np.median(times):.2f} s (machine shared).",
        "",
        "Coverage of the 95 % intervals (share of trials holding the truth, with its Wilson 95 % interval) "
        "and the rate of exit 3 on data the model describes:",
        "",
        *table,
        "",
        f"Exit 3 on data the model does not describe ({args.alarm_trials} trials each, 0.5 mm noise, clamp noisy):",
        "",
        *alarms,
    ]
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output}")


def _matching() -> int:
    """How the tree under test carries picking noise: 3 through residuals that are each
    pick's offset from the model's centreline; 2 drawn through the paper's matching by
    chord length, exactly; 1 through that matching linearised whole; 0 through the
    interpolation between two picks."""
    try:
        from magcath_ros.model import fit_problem
    except ImportError:
        return 0
    if hasattr(fit_problem, "shape_residuals"):
        return 3
    if hasattr(fit_problem.FitProblem, "picking_draws"):
        return 2
    return 1 if hasattr(fit_problem, "matching_map") else 0


if __name__ == "__main__":
    main()
