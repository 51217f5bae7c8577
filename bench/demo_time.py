"""How long ``magcath demo --closed-loop`` takes on a fresh machine and once its kernels are cached,
this tree against an earlier one, in one run.

Each run is a fresh process, ``python -m magcath_ros.cli demo --closed-loop`` with the tree's
own code (``PYTHONPATH`` and the working directory), its outputs in a temporary directory.
"Fresh" runs with an empty ``NUMBA_CACHE_DIR``, so that the process compiles every kernel it
needs as on a fresh clone (numba looks in ``NUMBA_CACHE_DIR`` first, so kernels cached beside
the sources are not used); "cached" runs again with that cache filled. The runs are
interleaved (fresh: before, this; cached: before, this) and timed in wall and CPU time (the
child's user and system time); the exit status and the demo's verdict line are kept.
Writes ``bench/results/demo_time.md``.

    PYTHONPATH=. .venv/bin/python bench/demo_time.py --before /tmp/h-demo-before [--before-label bf76231]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
#: Stripped from a child's environment: the ROS wheels' bootstrap sets them up again for the tree it runs.
STRIPPED = ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")


def run_demo(tree: Path, cache_dir: Path, out_dir: Path) -> dict:
    """One ``magcath demo --closed-loop`` of ``tree`` with ``cache_dir`` as numba's cache."""
    env = {k: v for k, v in os.environ.items() if k not in STRIPPED and not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache_dir))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "magcath_ros.cli", "demo", "--closed-loop", "--out-dir", str(out_dir)],
        cwd=tree, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    lines = [line for line in (done.stdout + done.stderr).splitlines() if not line.startswith("[")]
    verdict = next((line.strip().rstrip(":") for line in lines if line.startswith(("verified:", "NOT verified"))), "")
    unsettled = [line.strip() for line in lines if "not within 1 mm" in line or "failed (it restarted" in line]
    return {"wall": wall, "cpu": cpu, "code": done.returncode, "verdict": verdict, "problems": unsettled,
            "load": os.getloadavg()[0]}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True, help="a worktree of the earlier commit")
    parser.add_argument("--before-label", default="before", help="its name in the table (e.g. its commit)")
    parser.add_argument("--after-label", default="this tree")
    parser.add_argument("--output", type=Path, default=RESULTS / "demo_time.md")
    args = parser.parse_args()
    trees = {args.before_label: args.before.resolve(), args.after_label: ROOT}
    load_start = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="demo_time_") as scratch:
        caches = {label: Path(scratch) / f"cache_{k}" for k, label in enumerate(trees)}
        for cache in ("empty (a fresh machine: compiles)", "filled (cached)"):
            for label, tree in trees.items():
                out = Path(scratch) / f"out_{len(rows)}"
                result = run_demo(tree, caches[label], out)
                rows.append((cache, label, result))
                print(cache, label, f"{result['wall']:.1f} s wall, exit {result['code']}", flush=True)
    load_end = os.getloadavg()[0]
    lines = [
        "# `magcath demo --closed-loop`: its time on a fresh machine and cached",
        "",
        f"Command: `PYTHONPATH=. python bench/demo_time.py --before <worktree of {args.before_label}> "
        f"--before-label {args.before_label}`",
        "",
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}. One process per run, "
        "the tree's own code; numba's cache empty (it compiles every kernel, as on a fresh clone), then filled. "
        "The runs were interleaved (fresh: both trees, then cached: both trees), one run each. CPU is the "
        f"process's user and system time. Load average (1 min) {load_start:.1f} at the start and {load_end:.1f} "
        "at the end, on 2 cores: the machine was shared with other helpers' tests and benchmarks, so wall times "
        "are longer than on a quiet machine; CPU times are less affected.",
        "",
        "| numba cache | tree | wall (s) | CPU (s) | exit | load average at the end | the demo's verdict |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for cache, label, r in rows:
        verdict = "; ".join([r["verdict"], *r["problems"]]).replace("|", "/")
        lines.append(f"| {cache} | {label} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['code']} | {r['load']:.1f} "
                     f"| {verdict} |")  # fmt: skip
    args.output.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
