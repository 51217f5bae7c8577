"""The tracker's time per image, this tree against another, in one run (issue 20).

Runs ``bench/tracking.py --quick`` (the default setting: one coronal slice, 50 shapes per
current level, each from a cold start) in this tree and in ``--before`` (a checkout,
e.g. a temporary worktree of the old main), alternating, ``--rounds`` times each, and
writes the median over the rounds of each run's median CPU time per image, per current
level, and their ratio. The tracked tips are the trees' own; only the time is compared.

    PYTHONPATH=. python bench/tracking_time.py --before /tmp/wt-before [--rounds 3]

Writes ``bench/results/tracking_time.md`` (or ``--output``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "tracking_time.md"
SETTING = "default (cold start)"  # the setting ``--quick`` runs


def cpu_per_level(tree: Path) -> dict[str, float]:
    """One ``tracking.py --quick`` run in ``tree``: each level's median CPU time per image (ms),
    from the results it writes beside its table (``tracking.json``, unrounded)."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "tracking.md"
        env = dict(os.environ, PYTHONPATH=str(tree))
        subprocess.run(
            [sys.executable, str(tree / "bench" / "tracking.py"), "--quick", "--output", str(out)],
            cwd=tree,
            env=env,
            check=True,
            capture_output=True,
        )
        results = json.loads(out.with_suffix(".json").read_text())[SETTING]
    return {level: row["cpu_median_ms"] for level, row in results.items()}  # level (mA) -> ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True, help="the other checkout")
    parser.add_argument("--before-label", default=None, help="its name in the output (default: its commit)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    label = (
        args.before_label
        or subprocess.run(
            ["git", "-C", str(args.before), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    )
    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, float]]] = {"before": [], "after": []}
    for _ in range(args.rounds):
        runs["before"].append(cpu_per_level(args.before.resolve()))
        runs["after"].append(cpu_per_level(ROOT))
    load_after = os.getloadavg()
    levels = list(runs["after"][0])
    lines = [
        f"`PYTHONPATH=. python bench/tracking_time.py --before {args.before} --rounds {args.rounds}`: "
        f"`bench/tracking.py --quick` (one coronal slice, 50 shapes per level, cold starts) in {label} (before) "
        f"and this tree (after), alternating, {args.rounds} rounds each; the median over the rounds of each run's "
        f"median CPU time per image. Load average {load_before[0]:.1f} at the start, {load_after[0]:.1f} at the "
        f"end, on {os.cpu_count()} cores.",
        "",
        "| current (mA) | before (ms) | after (ms) | after / before |",
        "|---:|---:|---:|---:|",
    ]
    for level in levels:
        before = float(np.median([r[level] for r in runs["before"]]))
        after = float(np.median([r[level] for r in runs["after"]]))
        lines.append(f"| {level} | {before:.1f} | {after:.1f} | {after / before:.2f} |")
    args.output.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
