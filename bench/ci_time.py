"""How long CI takes: ``bash .ci/run`` in a fresh clone of the committed HEAD.

Clones this repository's committed HEAD (not the work tree's uncommitted changes) into a
temporary directory and times ``bash .ci/run`` there (with ``--before REV``, first in a
fresh clone of REV, then of HEAD, one after the other in the same run): a new venv, ``pip install -e
'.[test]'`` (pip's download cache as it is on this machine), the kernels' first
compilation (``magcath compile``: the clone has no cache, and ``NUMBA_*`` variables are
removed from the environment) and the whole test suite. Reads the test count and pytest's own
time from pytest's last line, and ``magcath compile``'s from its own. Writes
``bench/results/ci_time.md``. Takes as long as CI does (many minutes).

    python bench/ci_time.py [--before REV] [--keep] [--note "..."]
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
PYTEST_SUMMARY = re.compile(r"=+ (?P<counts>.*?) in (?P<seconds>[0-9.]+)s")
COMPILE_LINE = re.compile(r"magcath compile: .*? in (?P<seconds>[0-9.]+) s;")


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", action="store_true", help="keep the clone (its path is printed)")
    parser.add_argument("--note", default="", help="a line on the machine's state (e.g. that it was loaded)")
    parser.add_argument("--output", type=Path, default=RESULTS / "ci_time.md")
    parser.add_argument("--before", default=None, help="also time this commit's .ci/run first, in the same run")
    args = parser.parse_args()
    revisions = ([args.before] if args.before else []) + ["HEAD"]
    load_before = os.getloadavg()[0]
    rows = [time_ci(git("rev-parse", rev), args.keep) for rev in revisions]
    load_after = os.getloadavg()[0]
    lines = [
        "# CI time: `.ci/run` from a fresh clone",
        "",
        "Command: `python bench/ci_time.py" + (f" --before {args.before}" if args.before else "") + "`",
        "",
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}. "
        + ("One run of each commit, one after the other; " if args.before else "One run; ")
        + f"pip's download cache as it was on the machine. Load average (1 min) {load_before:.1f} before and "
        f"{load_after:.1f} after." + (f" {args.note}" if args.note else ""),
        "",
        "## One run",
        "",
        "| commit | `.ci/run` exit code | whole `.ci/run` (s) "
        "| venv, install, `magcath compile`, pytest's start-up (s) | of which `magcath compile` (s) "
        "| pytest (s) | pytest's summary |",
        "|---|---:|---:|---:|---:|---:|---|",
        *(row.line for row in rows),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    for row in rows:
        if row.returncode != 0:
            print(row.output_tail, file=sys.stderr)
    args.output.write_text(text)
    return rows[-1].returncode


class Row(NamedTuple):
    """One timed ``.ci/run``: its table line, exit code and (on failure) the output's end."""

    line: str
    returncode: int
    output_tail: str


def time_ci(commit: str, keep: bool) -> Row:
    """``bash .ci/run`` in a fresh clone of ``commit``, timed."""
    subject = git("log", "-1", "--format=%s", commit)
    work = Path(tempfile.mkdtemp(prefix="magcath-ci-"))
    clone = work / "magcath_ros"
    try:
        git("clone", "--quiet", "--no-checkout", str(ROOT), str(clone), cwd=work)
        git("checkout", "--quiet", "--detach", commit, cwd=clone)
        # As CI's clean environment: no numba cache, no venv, and none of the ROS wheels' bootstrap
        # (a leaked _ROS_WHEELS_BOOTSTRAP_COMPLETE makes rclpy fail to import in another venv).
        leaked = ("NUMBA_", "PYTHONPATH", "VIRTUAL_ENV", "_ROS_WHEELS", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH")
        env = {k: v for k, v in os.environ.items() if not k.startswith(leaked)}
        start = time.perf_counter()
        result = subprocess.run(["bash", ".ci/run"], cwd=clone, env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - start
    finally:
        if keep:
            print(f"the clone: {clone}", file=sys.stderr)
        else:
            shutil.rmtree(work, ignore_errors=True)
    output = result.stdout + result.stderr
    summaries = list(PYTEST_SUMMARY.finditer(result.stdout))
    counts, pytest_seconds = (summaries[-1]["counts"], float(summaries[-1]["seconds"])) if summaries else ("-", None)
    compiled = COMPILE_LINE.search(output)
    pytest_cell = f"{pytest_seconds:.0f}" if pytest_seconds is not None else "-"
    setup_cell = f"{seconds - pytest_seconds:.0f}" if pytest_seconds is not None else "-"
    compile_cell = f"{float(compiled['seconds']):.0f}" if compiled else "-"
    line = (
        f"| {commit[:10]} ({subject[:80]}) | {result.returncode} | {seconds:.0f} | {setup_cell} | {compile_cell} "
        f"| {pytest_cell} | {counts} |"
    )
    return Row(line, result.returncode, output[-8000:])


if __name__ == "__main__":
    sys.exit(main())
