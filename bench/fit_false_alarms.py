"""How often does ``magcath fit`` exit 3 on data the model describes? Many trials (issue 22)

:mod:`bench.fit_coverage` measures the intervals' coverage and the rate of exit 3 in 100
trials per setting, too few to tell a rate of 5 % from one of 6-7 %. This bench measures
only the rate of exit 3 and its causes, in many more trials, on the same sessions (the
independent Kirchhoff rod of :mod:`bench.independent`, fitted as ``magcath fit
--force-axes xz`` does) with noise of its own seed: a different draw of the same
experiment. Each setting's rate comes with its binomial (Wilson) 95 % interval, and
the settings pooled at each number of picks.

    PYTHONPATH=. python bench/fit_false_alarms.py [--trials 500] [--picks 19] [--jobs 2]

Writes ``bench/results/fit_false_alarms.md`` (or ``--output``).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench import independent
from bench.fit_coverage import CAUSES, CLAMP, NOISE_MM, RESULTS, causes_text, one_fit, reason, wilson
from magcath_ros.model import load_catheter

SEED = 20261221  # trial t of setting s draws from default_rng([SEED, picks, s, t, session])
FAMILY = ("scatter", "sessions")  # the scatter test's causes (its stated rate is 5 %)


@functools.cache
def _inputs() -> tuple:
    """The catheter and the rod's true shapes, solved once per worker process."""
    return load_catheter(independent.CONFIG), independent.truths()


def trials(picks: int, clamp: bool, noise: float, first: int, count: int) -> list[str]:
    """The causes of exit 3 ('' for a fit that did not exit 3) of trials first..first+count."""
    catheter, truths = _inputs()
    s = list(itertools.product(CLAMP, NOISE_MM)).index((clamp, noise))
    out = []
    for t in range(first, first + count):
        sessions = independent.measure(
            truths, catheter.coil_names, picks=picks, noise=noise * 1e-3, noisy_clamp=clamp, seed=[SEED, picks, s, t]
        )
        result, check, code = one_fit(catheter, sessions)
        out.append(reason(result, check) if code == 3 else "")
    return out


def share(k: int, n: int) -> str:
    """k / n, its rate and its Wilson 95 % interval, to a tenth of a percent."""
    lo, hi = wilson(k, n)
    return f"{k}/{n}: {100 * k / n:.1f} % ({100 * lo:.1f}-{100 * hi:.1f} %)"


def row(name: str, causes: list[str]) -> str:
    flagged = [c for c in causes if c]
    family = sum(c in FAMILY for c in flagged)
    return (
        f"| {name} | {len(causes)} | {share(len(flagged), len(causes))}{causes_text(flagged)} "
        f"| {share(family, len(causes))} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=500, help="trials per setting (default 500)")
    parser.add_argument("--picks", type=int, nargs="+", default=[19])
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--output", type=Path, default=RESULTS / "fit_false_alarms.md")
    args = parser.parse_args()
    load_before = os.getloadavg()
    started = time.perf_counter()
    settings = list(itertools.product(args.picks, CLAMP, NOISE_MM))
    chunks = [(i, first, min(args.trials, first + 50) - first) for i in range(len(settings)) for first in
              range(0, args.trials, 50)]  # fmt: skip
    causes: dict[int, list[str]] = {i: [] for i in range(len(settings))}
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [(i, pool.submit(trials, *settings[i], first, count)) for i, first, count in chunks]
        for i, future in futures:
            causes[i] += future.result()
    lines = [
        f"`PYTHONPATH=. python bench/fit_false_alarms.py --trials {args.trials} --picks "
        f"{' '.join(map(str, args.picks))} --jobs {args.jobs}`: the sessions of `bench/fit_coverage.py` (the "
        f"independent Kirchhoff rod, 3 sessions of 9, 9 and 7 steps, fitted like `magcath fit --force-axes xz`), "
        f"with noise of seed {SEED} (not the coverage bench's); {args.trials} trials per setting. Exit 3 with its "
        f"causes (the first of {', '.join(CAUSES)} that fired: scatter and sessions are the scatter test's "
        "family, stated at 5 %; std limit a tip force that the data determine to worse than its limit), and the "
        "scatter test's family alone, each with its Wilson 95 % interval.",
        "",
        "| setting (picks, clamp, noise) | trials | exit 3 (causes) | scatter test's family |",
        "|---|---:|---:|---:|",
    ]
    for picks in args.picks:
        pooled = []
        for i, (p, clamp, noise) in enumerate(settings):
            if p != picks:
                continue
            lines.append(row(f"{picks}, {'noisy' if clamp else 'exact'}, {noise:g} mm", causes[i]))
            pooled += causes[i]
        lines.append(row(f"**{picks} picks, pooled**", pooled))
    tally = Counter(c for cs in causes.values() for c in cs if c)
    load_after = os.getloadavg()
    lines += [
        "",
        f"Causes over every trial: {dict(tally)}. Wall time {time.perf_counter() - started:.0f} s over "
        f"{args.jobs} processes; load average {load_before[0]:.1f} at the start, {load_after[0]:.1f} at the end, on "
        f"{os.cpu_count()} cores.",
    ]
    args.output.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
