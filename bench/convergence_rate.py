"""The cold-solve convergence rate of the stress suite's prototype-like strategies, on many
random draws, and the floor that the suite's fixed-size rate tests can hold (issue 17).

``tests/stress/test_stress.py`` asserts a floor on the share of ``RATE_DRAWS`` draws of
each strategy that converge. Its draws are not fixed: hypothesis mixes into its draws the
literals of every local module imported so far (its "local constants"), so the same
derandomized test draws other cases when another test file imports another module first.
A floor must therefore hold for any draw of that size, not for one. This bench measures
the rate on ``--draws`` random draws per strategy and gives, for the test's draw size, the
probability that a sound solver (at the measured rate's lower Wilson bound) falls below
the floor by chance.

    PYTHONPATH=. python bench/convergence_rate.py [--draws 1500] [--out bench/results/convergence_rate.md]
"""

from __future__ import annotations

import argparse
import collections
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import hypothesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from scipy.stats import binom

from bench.fit_coverage import wilson
from tests.stress import test_stress as stress

RESULTS = Path(__file__).resolve().parent / "results"


def outcomes(strategy: st.SearchStrategy[Any], solve: Callable[[Any], Any], draws: int, seed: int) -> list[str]:
    """The message of each of ``draws`` seeded random draws' cold solve ("" where it converged)."""
    messages: list[str] = []

    @settings(
        max_examples=draws, database=None, deadline=None, phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )  # fmt: skip
    @given(strategy)
    def draw(value: Any) -> None:
        sol = solve(value)
        messages.append("" if sol.converged else sol.message.split(":")[0])

    hypothesis.seed(seed)(draw)()
    return messages


def chance_below(floor: float, rate: float, size: int) -> float:
    """P(a draw of ``size`` cases converges at a share below ``floor``) at the true ``rate``."""
    return float(binom.cdf(math.ceil(floor * size) - 1, size, rate))


def row(name: str, messages: list[str]) -> str:
    n, k = len(messages), messages.count("")
    low, high = wilson(k, n)
    causes = collections.Counter(m for m in messages if m)
    listed = "; ".join(f"{count} x {cause}" for cause, count in causes.most_common()) or "none"
    chance = chance_below(stress.RATE_FLOOR, low, stress.RATE_DRAWS)
    return f"| {name} | {k}/{n} ({100 * k / n:.1f} %) | {100 * low:.1f}-{100 * high:.1f} % | {chance:.1e} | {listed} |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=1500)
    parser.add_argument("--out", type=Path, default=RESULTS / "convergence_rate.md")
    args = parser.parse_args(argv)
    symmetric = outcomes(stress.symmetric_cases(), lambda c: c.model().solve(c.currents, c.field), args.draws, 1)
    prototype = outcomes(st.tuples(*stress.PROTOTYPE_INPUTS), stress.prototype_solve, args.draws, 2)
    lines = [
        f"Cold solves of {args.draws} random draws (hypothesis seeds 1 and 2) of each prototype-like strategy "
        f"of `tests/stress/test_stress.py`; the rate tests draw {stress.RATE_DRAWS} and assert a floor of "
        f"{100 * stress.RATE_FLOOR:.0f} %. Last column but one: the chance that a draw of "
        f"{stress.RATE_DRAWS} falls below that floor at the rate's lower Wilson bound.",
        "",
        "| strategy | converged | Wilson 95 % | chance below the floor | what the failures said |",
        "|---|---:|---:|---:|---|",
        row("symmetric_cases (up to 3 T, N 1-60, tubes up to 0.3 m)", symmetric),
        row("prototype inputs (0.5-7 T, N = 20)", prototype),
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
