"""Before and after in one run: the issue 9 targets, timed on an old checkout and on this one.

The "before" is a checkout of an earlier main (``git worktree add /tmp/before <rev>``),
or several (``--before A B``: a column each, named by its commit; the ratio is the first
one's over this tree's); all trees are timed with the same programs, through the public API only
(``DeflectionModel``, ``solve``, ``InverseSolver``, ``fit``, the model node as a
process), alternately, ``--rounds`` times, on the same catheter: the point-set
prototype of the *before* tree's ``msg_config/prototype.yaml`` (the paper's model; this
tree's prototype models the coil sets as sections, which the old code cannot). Each
figure is the median over the rounds of each round's median. Prints a markdown table
and writes it to ``--out`` (default ``bench/results/before_after.md``); ``--parts``
times only some of the programs (``compile``, not by default: the first compilation
with an empty kernel cache, minutes per tree and round).

    PYTHONPATH=. .venv/bin/python bench/before_after.py --before /tmp/before [/tmp/before2 ...] [--rounds 3]
        [--quick] [--parts solver first fit node compile] [--note TEXT] [--out bench/results/before_after.md]

The header line gives the 1-minute load average at the start and the end of the run.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

# Runs inside one tree (PYTHONPATH = that tree); prints one JSON object of seconds.
SOLVER_PROGRAM = r"""
import json, sys, time
import numpy as np
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter

config, quick = sys.argv[1], sys.argv[2] == "1"
FIELD = (-3.0, 0.0, 0.0)
CURRENTS = {"proximal_axial": 0.2, "distal_axial": 0.2}
NUDGED = {"proximal_axial": 0.199, "distal_axial": 0.2}
catheter = load_catheter(config)

def times(fn, runs):
    out = []
    for _ in range(runs):
        t = time.perf_counter(); fn(); out.append(time.perf_counter() - t)
    return out

out = {}
for scheme in ("midpoint", "paper"):
    m = DeflectionModel(catheter, 27, scheme)
    base = m.solve(CURRENTS, FIELD)
    out[f"{scheme} N=27 cold"] = times(lambda: m.solve(CURRENTS, FIELD), 15 if quick else 40)
    out[f"{scheme} N=27 warm"] = times(lambda: m.solve(NUDGED, FIELD, initial=base), 50 if quick else 200)
for n in (100, 200, 400, 1000):
    m = DeflectionModel(catheter, n)
    m.solve(CURRENTS, FIELD)
    out[f"midpoint N={n} cold"] = times(lambda: m.solve(CURRENTS, FIELD), 3 if quick else 9)

model = DeflectionModel(catheter, 27)
inverse = InverseSolver(model)
inverse.prepare(FIELD)
rng = np.random.default_rng(0)
cold, warm = [], []
targets = 10 if quick else 60
for _ in range(targets):
    truth = model.solve(rng.uniform(-1.0, 1.0, 6) * model.max_currents, FIELD)
    if not truth.converged:
        continue
    inverse.reset()
    cold.append(inverse.solve(truth.tip_position, FIELD).solve_time)
    offset = rng.normal(size=3)
    moved = truth.tip_position + 1e-3 * offset / np.linalg.norm(offset)
    warm.append(inverse.solve(moved, FIELD).solve_time)
out["inverse cold"] = cold
out["inverse warm, 1 mm from the last"] = warm
tips = []
while len(tips) < (3 if quick else 5):
    truth = model.solve(rng.uniform(-1.0, 1.0, 6) * model.max_currents, FIELD)
    if truth.converged:
        tips.append(truth.tip_position)
inverse.reset()
inverse.solve(tips[0], FIELD)
walk = []
for a, b in zip(tips[:-1], tips[1:]):
    steps = max(1, int(np.ceil(np.linalg.norm(b - a) / 1e-3)))
    for k in range(1, steps + 1):
        goal = a + (b - a) * k / steps
        if goal[2] > 0.0:
            walk.append(inverse.solve(goal, FIELD).solve_time)
out["inverse walk, 1 mm steps"] = walk
print(json.dumps(out))
"""

# A fresh process: start-up to the first solve, and the first cold inverse (seeds included).
FIRST_PROGRAM = r"""
import json, sys, time
start = time.perf_counter()
from magcath_ros.model import DeflectionModel, InverseSolver, load_catheter
model = DeflectionModel(load_catheter(sys.argv[1]), 27)
model.solve({"proximal_axial": 0.2, "distal_axial": 0.2}, (-3.0, 0.0, 0.0))
first_solve = time.perf_counter() - start
inverse = InverseSolver(model)
t = time.perf_counter()
inverse.solve((0.03, 0.01, 0.15), (-3.0, 0.0, 0.0))
first_inverse = time.perf_counter() - t
print(json.dumps({"start-up to the first solve": [first_solve], "first cold inverse in a process": [first_inverse]}))
"""

# A fresh process with an empty kernel cache (NUMBA_CACHE_DIR set by the caller): compiling
# the kernels of a cold and a warm solve and the tip Jacobian (what `load_kernels` warms).
COMPILE_PROGRAM = r"""
import json, sys, time
start = time.perf_counter()
from magcath_ros.model import DeflectionModel, load_catheter
model = DeflectionModel(load_catheter(sys.argv[1]), 27)
model.load_kernels(sensitivities=True)
print(json.dumps({"first compile, empty cache (cold, warm solve, tip Jacobian)": [time.perf_counter() - start]}))
"""

# The fit of the six sample sessions, as `magcath fit` runs it (default options).
FIT_PROGRAM = r"""
import json, sys, time
from pathlib import Path
from magcath_ros.model import load_catheter
from magcath_ros.model.calibration import fit
from magcath_ros.sessions import read_sessions, session_data
base = load_catheter(sys.argv[1])
paths = sorted(Path(sys.argv[2]).glob("case_*.mcap"))
sessions = [session_data(s, base.coil_names) for s in read_sessions(paths, base.coil_names)]
fit(base, sessions)  # the first fit warms caches; time the next ones
out = []
for _ in range(3):
    t = time.perf_counter(); fit(base, sessions); out.append(time.perf_counter() - t)
print(json.dumps({"fit, six sample sessions": out}))
"""

TARGETS = {
    "midpoint N=27 warm": "<= 0.1 ms",
    "midpoint N=27 cold": "<= 0.5 ms",
    "midpoint N=200 cold": "<= 3 ms",
    "midpoint N=1000 cold": "<= 20 ms",
    "inverse cold": "<= 3 ms",
    "first cold inverse in a process": "<= 100 ms",
    "inverse warm, 1 mm from the last": "<= 1 / 5 / 50 ms",
    "inverse walk, 1 mm steps": "<= 1 / 5 / 50 ms",
    "fit, six sample sessions": "<= 500 ms",
    "model node, JointState to Path, two processes": "<= 2.5 ms",
    "start-up to the first solve": "<= today + 1 s",
}
BOOTSTRAP = ("_ROS_WHEELS_BOOTSTRAP_COMPLETE", "LD_LIBRARY_PATH")  # the ROS wheels' bootstrap variables
PARTS = ("solver", "first", "fit", "node", "compile")
WITH_TAILS = ("inverse warm, 1 mm from the last", "inverse walk, 1 mm steps")


def run_program(tree: Path, program: str, *args: str, cache: Path | None = None) -> dict[str, list[float]]:
    """Run ``program`` in ``tree``; with ``cache``, numba's cache is that directory. None of
    the ROS wheels' bootstrap reaches it (the programs import no ROS)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", *BOOTSTRAP)}
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    result = subprocess.run(
        [sys.executable, "-c", program, *args],
        cwd=tree,
        env={**env, "PYTHONPATH": str(tree)},
        capture_output=True,
        text=True,
        check=True,
        timeout=3600,
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def node_latency(tree: Path, config: str, samples: int) -> dict[str, list[float]]:
    """Publish a JointState (a new 1 mA step each time) to the tree's model node in
    another process; time until its Path arrives, ``samples`` times."""
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState, MagneticField

    from magcath_ros.nodes.common import input_qos, state_qos
    from magcath_ros.nodes.process import spin_until

    domain = str(random.randint(30, 99))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update({"PYTHONPATH": str(tree), "ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    node = subprocess.Popen(
        [sys.executable, "-m", "magcath_ros.nodes.model_node", "--ros-args", "-p", f"catheter_file:={config}"],
        cwd=tree,
        env=env,
        stderr=subprocess.DEVNULL,
    )
    os.environ.update({"ROS_DOMAIN_ID": domain, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    context = rclpy.Context()
    rclpy.init(context=context)
    latencies: list[float] = []
    try:
        probe = rclpy.create_node("latency_probe", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        currents = probe.create_publisher(JointState, "coil_currents", input_qos(10))
        field = probe.create_publisher(MagneticField, "magnetic_field", input_qos(10))
        arrived: list[float] = []
        probe.create_subscription(PathMsg, "catheter/path", lambda _m: arrived.append(time.perf_counter()), state_qos())
        if not spin_until(
            executor, lambda: currents.get_subscription_count() > 0 and field.get_subscription_count() > 0, 60.0
        ):
            raise RuntimeError("the model node did not appear")
        message = MagneticField()
        message.header.frame_id = "catheter_base"
        message.magnetic_field.x = -3.0
        field.publish(message)
        for k in range(samples + 20):
            before = len(arrived)
            js = JointState()
            js.name = ["proximal_axial", "distal_axial"]
            js.effort = [0.1 + 1e-3 * (k % 50), 0.15]
            sent = time.perf_counter()
            currents.publish(js)
            if not spin_until(executor, lambda before=before: len(arrived) > before, 10.0):
                raise RuntimeError("no Path arrived")
            if k >= 20:  # after discovery and the first solves
                latencies.append(arrived[-1] - sent)
    finally:
        rclpy.shutdown(context=context)
        node.terminate()
        node.wait(timeout=10)
    return {"model node, JointState to Path, two processes": latencies}


def _revision(tree: Path) -> str:
    """The short commit of a checkout, to name its column."""
    result = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return result.stdout.strip() or tree.name


def summary(values: list[float], tails: bool) -> str:
    ms = [1e3 * v for v in values]
    median = statistics.median(ms)
    if not tails:
        return f"{median:.3f}" if median < 10 else f"{median:.1f}"
    ordered = sorted(ms)
    p90 = ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]
    return f"{median:.2f} / {p90:.1f} / {ordered[-1]:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, nargs="+", required=True, help="checkouts of earlier mains")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--samples", type=int, default=200, help="node latency samples per round")
    parser.add_argument("--quick", action="store_true", help="fewer solves and targets (a smoke run)")
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS[:4]), help="which programs to time")
    parser.add_argument("--note", default="", help="a sentence for the header, e.g. how loaded the machine was")
    parser.add_argument("--out", type=Path, default=RESULTS / "before_after.md", help="the markdown table's file")
    args = parser.parse_args()
    config = str(args.before[0] / "msg_config" / "prototype.yaml")  # the point-set prototype, for all
    trees = {_revision(tree): tree.resolve() for tree in args.before} | {"after": ROOT}
    load_at_start = os.getloadavg()[0]
    rounds: dict[str, dict[str, list[list[float]]]] = {name: {} for name in trees}
    for r in range(args.rounds):
        for name, tree in trees.items():
            print(f"round {r + 1}/{args.rounds}: {name}", file=sys.stderr, flush=True)
            measured: dict[str, list[float]] = {}
            if "solver" in args.parts:
                measured |= run_program(tree, SOLVER_PROGRAM, config, "1" if args.quick else "0")
            if "first" in args.parts:
                measured |= run_program(tree, FIRST_PROGRAM, config)
            if "compile" in args.parts:
                with tempfile.TemporaryDirectory() as cache:
                    measured |= run_program(tree, COMPILE_PROGRAM, config, cache=Path(cache))
            if "fit" in args.parts:
                measured |= run_program(tree, FIT_PROGRAM, config, str(ROOT / "bags"))
            if "node" in args.parts:
                measured |= node_latency(tree, config, args.samples)
            for key, values in measured.items():
                rounds[name].setdefault(key, []).append(values)
    befores = list(trees)[:-1]
    lines = [
        f"Before: {', '.join(f'{name} ({tree})' for name, tree in zip(befores, args.before, strict=True))}; "
        f"after: this tree. {args.rounds} rounds, alternating{', quick' if args.quick else ''}; "
        f"parts: {' '.join(args.parts)}; medians (ms); for the inverse's warm rows median / p90 / max over all "
        f"rounds. Load average (1 min) {load_at_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end."
        f"{' ' + args.note if args.note else ''}",
        "",
        f"| what | {' | '.join(befores)} | after | {befores[0]} / after | target |",
        f"|---|{'---:|' * len(trees)}---:|---|",
    ]
    for key in rounds["after"]:
        tails = key in WITH_TAILS
        cells = []
        medians = []
        for name in trees:
            per_round = rounds[name][key]
            if tails:
                pooled = [v for values in per_round for v in values]
                cells.append(summary(pooled, True))
                medians.append(statistics.median(pooled))
            else:
                m = statistics.median(statistics.median(values) for values in per_round)
                cells.append(summary([m], False))
                medians.append(m)
        ratio = medians[0] / medians[-1] if medians[-1] > 0 else float("nan")
        lines.append(f"| {key} | {' | '.join(cells)} | {ratio:.2f} | {TARGETS.get(key, '')} |")
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
