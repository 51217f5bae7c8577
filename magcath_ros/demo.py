"""``magcath demo``: replay a session through the model node (default: the bundled Case 1-a inputs).

Three real nodes run on one context and one executor, talking over the middleware
(loopback): :class:`~magcath_ros.nodes.replay.Replay` plays the session (by default
``bags/demo_case_1a.mcap``: coil currents and the 3 T field; any session of ``bags/``
works, with ``/clock``), :class:`~magcath_ros.nodes.model_node.ModelNode`
(``use_sim_time``) predicts the shapes, and :class:`~magcath_ros.nodes.recorder.Recorder`
records inputs, measured shapes (when the session has them) and predictions to
``OUT/demo.mcap``. Playback starts once discovery has matched every publisher with its
subscribers; no fixed sleeps.

Afterwards the demo reads ``OUT/demo.mcap`` back, prints a summary (steps, tip
positions, the tip error against the measured shape where there is one, solve times,
rejected inputs), checks it (every input and measured shape recorded, a Path and a tip
for every step, tips equal to the model solved step by step) and draws the predicted
shapes step by step, beside the measured ones where the session has them, into
``OUT/demo.png``: the x-z plane, and a y-z view when a shape leaves it; the title states
the field. ``OUT/demo.mcap`` and ``OUT/demo.png`` are the demo's own: an earlier run's
are replaced, and the demo says so. Exit status 0 when everything was written and
checked, 1 otherwise (one line on stderr per problem).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

PACKAGE = "magcath_ros"
SESSION_NAME = "demo_case_1a.mcap"
INPUT_TOPICS = ("/coil_currents", "/magnetic_field")
MEASURED_TOPIC = "/catheter/measured_path"
OUTPUT_TOPICS = ("/catheter/path", "/catheter/tip", "/diagnostics")
DISCOVERY_TIMEOUT_S = 30.0
OUT_OF_PLANE_M = 0.5e-3  # a y-z view is drawn when a shape leaves the x-z plane by more than this


def default_session() -> Path:
    """The installed ``share/magcath_ros/bags/demo_case_1a.mcap``, else the source tree's."""
    from magcath_ros.resources import default_catheter_path

    share = Path(str(default_catheter_path())).parents[1]  # .../share/magcath_ros or the source tree
    for base in (share, Path(__file__).resolve().parents[1]):
        candidate = base / "bags" / SESSION_NAME
        if candidate.is_file():
            return candidate
    return Path(__file__).resolve().parents[1] / "bags" / SESSION_NAME


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``magcath demo``."""
    parser.epilog = (
        "Outputs: OUT/demo.mcap and OUT/demo.png (OUT = --out-dir, default out/); they are the demo's own and are "
        "replaced on every run, which the demo prints. Exit codes: 0 written and verified, 1 not (one line per "
        "problem on stderr), 2 usage error."
    )
    parser.add_argument(
        "--session", type=Path, default=None,
        help=f"the session to replay, e.g. bags/case_1a.mcap (default: {SESSION_NAME})",
    )  # fmt: skip
    parser.add_argument("--out-dir", type=Path, default=Path("out"), help="where demo.mcap and demo.png go")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    parser.add_argument(
        "--timeout", type=float, default=None, help="give up this many seconds after the replay starts (default: "
        "the session's duration at --rate, plus 30 s; the first run's compilation comes before it)",
    )  # fmt: skip
    parser.add_argument(
        "--closed-loop",
        action="store_true",
        help="instead: the stack with the scanner simulator, open then closed loop "
        "(out/closed_loop.mcap, out/closed_loop.png)",
    )
    parser.add_argument(
        "--images", action="store_true",
        help="with --closed-loop: the simulator renders MR images and the tracker node measures the tip in them; "
        "also out/closed_loop_image.png (the last image, the tracked and true tips over it)",
    )  # fmt: skip


# --------------------------------------------------------------------------- running the nodes


@dataclass
class RunResult:
    """What the nodes did, by their own counters."""

    replayed: dict[str, int]  # topic -> messages the replay published
    recorded: int
    stats: Any
    model: Any
    wall_s: float


def _matched(replay: Any, model: Any, recorder: Any, record_topics: Sequence[str]) -> bool:
    """Every replayed topic reaches the model and the recorder; the recorder hears the model."""
    if not set(record_topics) <= set(recorder.recorded_topics):
        return False
    for publisher in replay.publishers:
        needed = {"/clock": 1, MEASURED_TOPIC: 1, **dict.fromkeys(INPUT_TOPICS, 2)}.get(publisher.topic_name, 0)
        if publisher.get_subscription_count() < needed:
            return False
    outputs = (model.tip_publisher, model.path_publisher, model.diagnostics_publisher)
    return all(p.get_subscription_count() >= 1 for p in outputs)


def run_nodes(session: Path, output: Path, rate: float, ros_args: Sequence[str], timeout: float) -> RunResult:
    """Replay ``session`` into the model node, recording to ``output`` (replaced if it
    exists); raises ``RuntimeError`` on a timeout."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from magcath_ros.bag.mcap_io import SessionReader
    from magcath_ros.nodes.model_node import ModelNode
    from magcath_ros.nodes.process import spin_until
    from magcath_ros.nodes.recorder import Recorder
    from magcath_ros.nodes.replay import Replay

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    measured = [MEASURED_TOPIC] if MEASURED_TOPIC in SessionReader(session).topics else []
    record_topics = [*INPUT_TOPICS, *measured, *OUTPUT_TOPICS]
    context = rclpy.Context()
    rclpy.init(args=["magcath_demo", *ros_args], context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes: list[Any] = []
    try:
        recorder = Recorder(str(output), [t.lstrip("/") for t in record_topics], overwrite=True, context=context)
        nodes.append(recorder)
        model = ModelNode(context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
        nodes.append(model)
        # Built now so discovery sees its publishers; spun only once everything matched.
        replay = Replay(str(session), rate=rate, clock=True, topics=[*INPUT_TOPICS, *measured], context=context)
        nodes.append(replay)
        executor.add_node(recorder)
        executor.add_node(model)
        if not spin_until(executor, lambda: _matched(replay, model, recorder, record_topics), DISCOVERY_TIMEOUT_S):
            raise RuntimeError(f"discovery did not match the nodes within {DISCOVERY_TIMEOUT_S} s")
        start = time.monotonic()  # after the model node loaded (on a first run, compiled) its kernels
        executor.add_node(replay)
        if not spin_until(executor, lambda: replay.finished, timeout):
            raise RuntimeError(f"replay did not finish within {timeout} s")

        def settled() -> bool:
            stats = model.stats
            inputs = sum(replay.published_by_topic.get(t, 0) for t in INPUT_TOPICS)
            produced = stats.tips + stats.paths + stats.diagnostics
            handled = stats.inputs + stats.rejected == inputs
            return handled and not model.pending and recorder.message_count >= replay.published + produced

        if not spin_until(executor, settled, max(2.0, timeout - (time.monotonic() - start))):
            raise RuntimeError(
                f"the nodes did not settle: replayed {replay.published_by_topic}, model {model.stats}, "
                f"recorded {recorder.message_count}"
            )
        recorder.close()
        return RunResult(dict(replay.published_by_topic), recorder.message_count, model.stats, model.model,
                         time.monotonic() - start)  # fmt: skip
    finally:
        for node in reversed(nodes):
            if node in executor.get_nodes():
                executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        if context.ok():
            rclpy.shutdown(context=context)


# --------------------------------------------------------------------------- reading the result back


@dataclass
class Step:
    """One input step of the session and what the model predicted for it."""

    currents: dict[str, float]
    start_ns: int
    field_t: np.ndarray | None = None
    tips: list[np.ndarray] = field(default_factory=list)
    paths: list[np.ndarray] = field(default_factory=list)
    solve_times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    inputs: int = 0
    measured: list[np.ndarray] = field(default_factory=list)  # (K, 3) m, the session's measured shapes


@dataclass
class Recording:
    """``demo.mcap`` decoded: steps, counts per topic, rejections and errors."""

    counts: dict[str, int]
    steps: list[Step]
    rejected: int = 0
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def _stamp(msg: Any) -> int:
    from magcath_ros.nodes.conversions import stamp_ns

    return stamp_ns(msg.header.stamp)


def read_recording(path: Path, coil_names: Sequence[str]) -> Recording:
    """Decode the recorded session and attribute each output to the input step that produced it."""
    from magcath_ros.bag.mcap_io import SessionReader, deserialize
    from magcath_ros.nodes.conversions import pose_arrays

    reader = SessionReader(path)
    counts = {name: info.message_count for name, info in reader.topics.items()}
    decoded = [(m.topic, deserialize(m)) for m in reader.messages()]
    steps = _input_steps(decoded, coil_names)
    recording = Recording(counts=counts, steps=steps)
    starts = [s.start_ns for s in steps]
    for topic, msg in decoded:
        if topic not in (*OUTPUT_TOPICS, MEASURED_TOPIC):
            continue
        index = int(np.searchsorted(starts, _stamp(msg), side="right")) - 1
        step = steps[index] if index >= 0 else None
        if topic == "/diagnostics":
            _read_diagnostics(msg, step, recording)
        elif step is not None and topic == "/catheter/tip":
            step.tips.append(pose_arrays(msg)[0][0])
        elif step is not None and topic == MEASURED_TOPIC:
            step.measured.append(pose_arrays(msg)[0])
        elif step is not None:
            step.paths.append(pose_arrays(msg)[0])
    return recording


def _input_steps(decoded: list[tuple[str, Any]], coil_names: Sequence[str]) -> list[Step]:
    """Runs of equal coil currents, by input stamp (subset messages merged)."""
    inputs = sorted(((_stamp(m), t, m) for t, m in decoded if t in INPUT_TOPICS), key=lambda item: item[0])
    state = dict.fromkeys(coil_names, 0.0)
    steps: list[Step] = []
    field_t: np.ndarray | None = None
    for stamp, topic, msg in inputs:
        if topic == "/magnetic_field":
            field_t = np.array([msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z])
        else:
            state.update({n: float(v) for n, v in zip(msg.name, msg.effort, strict=False) if n in state})
        if not steps or (topic == "/coil_currents" and state != steps[-1].currents):
            steps.append(Step(currents=dict(state), start_ns=stamp))
        steps[-1].inputs += 1
        if field_t is not None:
            steps[-1].field_t = field_t
    return steps


def _read_diagnostics(msg: Any, step: Step | None, recording: Recording) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    for status in msg.status:
        values = {kv.key: kv.value for kv in status.values}
        recording.rejected = max(recording.rejected, int(values.get("rejected", "0")))
        if status.level == DiagnosticStatus.WARN:
            recording.warnings.append(status.message)
        elif status.level == DiagnosticStatus.ERROR:
            recording.errors.append(status.message)
        elif step is not None and values.get("solved") == "True":
            step.solve_times.append(float(values["solve_time"]))
            step.iterations.append(int(values["iterations"]))


# --------------------------------------------------------------------------- checks, summary, picture


def verify(recording: Recording, result: RunResult) -> list[str]:
    """Problems found in the recording (an empty list: verified)."""
    problems = []
    stats = result.stats
    expected = {
        "/catheter/tip": stats.tips, "/catheter/path": stats.paths, "/diagnostics": stats.diagnostics,
        **{t: n for t, n in result.replayed.items() if t not in INPUT_TOPICS},
    }  # fmt: skip
    inputs = sum(recording.counts.get(t, 0) for t in INPUT_TOPICS)
    replayed_inputs = sum(result.replayed.get(t, 0) for t in INPUT_TOPICS)
    if inputs != replayed_inputs:
        problems.append(f"{inputs} inputs recorded, {replayed_inputs} replayed")
    for topic, count in expected.items():
        if recording.counts.get(topic, 0) != count:
            problems.append(f"{topic}: {recording.counts.get(topic, 0)} recorded, {count} published")
    for k, step in enumerate(recording.steps, 1):
        if not step.tips or not step.paths:
            problems.append(f"step {k}: {len(step.tips)} tips and {len(step.paths)} paths recorded")
    if recording.errors:
        problems.append(f"{len(recording.errors)} solves failed: {recording.errors[0]}")
    return problems


def tip_deviation(recording: Recording, model: Any) -> float:
    """Largest distance (m) between a recorded tip and the model solved step by step,
    each step warm-started from the one before (as the model node solves them)."""
    worst = 0.0
    last = None
    for step in recording.steps:
        if step.field_t is None:
            continue
        last = model.solve(step.currents, step.field_t, initial=last)
        if step.tips:
            worst = max(worst, float(np.linalg.norm(step.tips[-1] - last.tip_position)))
    return worst


def measured_tip_error(step: Step, model: Any) -> float | None:
    """The lateral tip error (m, Section IV-D) of the step's last prediction against its measured shape."""
    from magcath_ros.model.evaluation import step_errors

    if not step.measured or not step.paths:
        return None
    return step_errors(step.measured[-1], step.paths[-1], model.arc_lengths).tip_error


def describe_field(field_t: np.ndarray | None) -> str:
    """``3.00 T along -x`` or ``2.50 T along (0.60, 0.00, -0.80)``."""
    if field_t is None:
        return "no field"
    magnitude = float(np.linalg.norm(field_t))
    if magnitude == 0.0:
        return "zero field"
    unit = field_t / magnitude
    axis = int(np.argmax(np.abs(unit)))
    if abs(abs(unit[axis]) - 1.0) < 1e-9:
        return f"{magnitude:.2f} T along {'-' if unit[axis] < 0 else '+'}{'xyz'[axis]}"
    return f"{magnitude:.2f} T along ({unit[0]:.2f}, {unit[1]:.2f}, {unit[2]:.2f})"


def session_field(steps: Sequence[Step]) -> str:
    """The field of the session's steps, stated once (or its range, when it changes)."""
    fields = [s.field_t for s in steps if s.field_t is not None]
    if not fields:
        return "no field"
    if all(np.allclose(f, fields[0]) for f in fields):
        return describe_field(fields[0])
    return "field varies: " + ", ".join(dict.fromkeys(describe_field(f) for f in fields))


def _varied_coils(steps: Sequence[Step]) -> list[str]:
    names = list(steps[0].currents) if steps else []
    return [n for n in names if any(s.currents[n] != 0.0 for s in steps)] or names[:1]


def _step_label(step: Step, coils: Sequence[str]) -> str:
    return ", ".join(f"{name} {1e3 * step.currents[name]:.0f} mA" for name in coils)


def summary(recording: Recording, result: RunResult, session: Path, output: Path) -> str:
    """The text ``magcath demo`` prints."""
    coils = _varied_coils(recording.steps)
    model = result.model
    measured = any(step.measured for step in recording.steps)
    inputs = sum(result.replayed.get(t, 0) for t in INPUT_TOPICS)
    lines = [
        f"replayed {session} ({inputs} inputs, {session_field(recording.steps)}) through the model node "
        f"(N={model.segments}, {model.scheme}) in {result.wall_s:.1f} s",
        "",
        "| step | "
        + " | ".join(f"{c} (mA)" for c in coils)
        + " | tip x (mm) | tip y (mm) | tip z (mm) "
        + ("| tip error to measured (mm) " if measured else "")
        + "| solves | solve time (ms) | iterations |",
        "|---:|" + "---:|" * (len(coils) + 6 + measured),
    ]
    for k, step in enumerate(recording.steps, 1):
        tip = 1e3 * step.tips[-1] if step.tips else np.full(3, np.nan)
        times = " / ".join(f"{1e3 * t:.1f}" for t in step.solve_times) or "-"
        iterations = " / ".join(str(i) for i in step.iterations) or "-"
        currents = " | ".join(f"{1e3 * step.currents[c]:.0f}" for c in coils)
        error = measured_tip_error(step, model)
        against = (f"| {1e3 * error:.2f} " if error is not None else "| - ") if measured else ""
        lines.append(f"| {k} | {currents} | {tip[0]:.2f} | {tip[1]:.2f} | {tip[2]:.2f} {against}"
                     f"| {len(step.solve_times)} | {times} | {iterations} |")  # fmt: skip
    stats = result.stats
    lines += [
        "",
        f"model node: {stats.inputs} inputs accepted, {stats.solves} solves "
        f"({1e3 * stats.solve_seconds / max(stats.solves, 1):.1f} ms mean), {stats.reused} unchanged inputs reused, "
        f"{stats.coalesced} coalesced, {stats.failed_solves} failed",
        f"rejected inputs: {recording.rejected or 'none'}"
        + (f" (e.g. {recording.warnings[0]})" if recording.warnings else ""),
        f"recorded {output}: {sum(recording.counts.values())} messages ("
        + ", ".join(f"{t} {n}" for t, n in recording.counts.items())
        + ")",
    ]
    return "\n".join(lines)


def plot(recording: Recording, path: Path, title: str) -> None:
    """The last predicted Path of each step (lines) and its measured shape (dots), in mm:
    the x-z plane, clamp at the top, and a y-z view beside it when a shape leaves that plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    coils = _varied_coils(recording.steps)
    shapes = [p for step in recording.steps for p in (step.paths[-1:] + step.measured[-1:])]
    out_of_plane = any(np.max(np.abs(p[:, 1])) > OUT_OF_PLANE_M for p in shapes)
    views = [(0, "x (mm)")] + ([(1, "y (mm)")] if out_of_plane else [])
    fig, axes = plt.subplots(1, len(views), figsize=(6.0 * len(views), 6.5), dpi=120, squeeze=False)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, max(len(recording.steps), 1)))
    measured_any = any(step.measured for step in recording.steps)
    for ax, (axis, label) in zip(axes[0], views, strict=True):
        for k, (step, colour) in enumerate(zip(recording.steps, colours, strict=True), 1):
            if step.paths:
                xyz = 1e3 * step.paths[-1]
                ax.plot(xyz[:, axis], xyz[:, 2], "-o", ms=2.5, lw=1.5, color=colour,
                        label=f"{k}: {_step_label(step, coils)}")  # fmt: skip
            if step.measured:
                m = 1e3 * step.measured[-1]
                ax.plot(m[:, axis], m[:, 2], "x", ms=4, mew=1.0, color=colour)
        ax.plot([0.0], [0.0], "ks", ms=8, label="clamp (base frame origin)")
        if measured_any:
            ax.plot([], [], "kx", ms=4, label="measured (session)")
        ax.set_xlabel(label)
        ax.set_ylabel("z (mm), along the clamped catheter")
        ax.invert_yaxis()
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
        ax.set_title(f"{'x-z' if axis == 0 else 'y-z'} plane", fontsize=9)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{title}\n{session_field(recording.steps)}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- command


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Run the demo; 0 when the outputs were written and verified."""
    if args.closed_loop:
        from magcath_ros import closed_loop_demo

        return closed_loop_demo.run(args, ros_args)

    from magcath_ros.bag.mcap_io import SessionReader

    session = args.session or default_session()
    out_dir: Path = args.out_dir
    output, picture = out_dir / "demo.mcap", out_dir / "demo.png"
    try:
        duration_s = SessionReader(session).info().duration_ns / 1e9
        if args.rate <= 0:
            raise ValueError(f"--rate must be positive, not {args.rate}")
        earlier = [str(p) for p in (output, picture) if p.exists()]
        if earlier:
            print(f"magcath demo: replacing {' and '.join(earlier)} of an earlier run")
        out_dir.mkdir(parents=True, exist_ok=True)
        timeout = args.timeout if args.timeout is not None else duration_s / args.rate + 30.0
        result = run_nodes(session, output, args.rate, ros_args, timeout)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"magcath demo: error: {exc}", file=sys.stderr)
        return 1
    recording = read_recording(output, result.model.coil_names)
    print(summary(recording, result, session, output))
    problems = verify(recording, result)
    deviation = tip_deviation(recording, result.model)
    if deviation > 1e-9:
        problems.append(f"a recorded tip differs from the model solved step by step by {deviation:.3g} m")
    measured = any(step.measured for step in recording.steps)
    what = "predicted (lines) and measured (crosses) shapes" if measured else "predicted shapes"
    plot(recording, picture, f"{session.stem}: {what} step by step (N={result.model.segments})")
    if problems:
        print("NOT verified:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    print(
        f"verified: re-read {output}: every input{' and measured shape' if measured else ''} recorded, every "
        f"output the model node published recorded, a Path and a tip for each of the {len(recording.steps)} steps, "
        f"tips equal to the model solved step by step to {deviation:.1e} m"
    )
    print(f"wrote {picture}")
    return 0
