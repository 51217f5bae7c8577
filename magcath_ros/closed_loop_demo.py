"""``magcath demo --closed-loop``: the stack with the scanner simulator, open loop and then closed loop.

Real nodes on one context and one executor, talking over the middleware (loopback): the
scanner simulator (:class:`~magcath_ros.nodes.scanner_sim.ScannerSimNode`, the as-built
catheter of ``msg_config/prototype_as_built.yaml``), the model node, the commanding node
and a target player (:class:`~magcath_ros.nodes.targets.TargetPlayer`), all recorded by the
recorder to ``OUT/closed_loop.mcap``. The targets of ``msg_config/closed_loop_targets.yaml``
are played twice: first open loop (the inverse node: the model's currents), then closed
loop (the feedback node, :mod:`magcath_ros.nodes.feedback`), each phase with a fresh
simulator (the catheter at rest). No fixed sleeps: a phase starts once discovery has matched
what it needs, and a target is held for its dwell and until the simulator has delivered as
many images since it as the dwell holds (``ceil(dwell x frame_rate)``), so that a loaded
machine, which delays the images, lengthens the run instead of cutting a target's images
short.

The simulator is the dynamic one (:data:`DYNAMIC_SIM`: the catheter moves in water between
images and its true tip ``catheter/true_tip`` is published at 50 Hz), at
:data:`~magcath_ros.presets.DYNAMIC_SEGMENTS` segments instead of the node's 100: the
simulator integrates the catheter in real time on the demo's one executor, beside the model, feedback and supervisor
nodes, and at N = 100 its steps alone take a good part of a 2-core machine (see
``bench/results/dynamics_cost.md``), so that it would fall behind the images it owes. The
feedback node runs with the settings for a catheter that swings
(:data:`~magcath_ros.presets.SWINGING_CATHETER`, the rest its defaults of
``msg_config/feedback_node.yaml``), and the demo says so when a target is not settled.

Afterwards the demo reads the recording back, prints per target the true tip error at the
end of its dwell (the last 50 Hz sample), open and closed loop, the frames the closed loop
took to settle within 1 mm (the true tip at the image times) and the time it took (the
50 Hz true tip: every later sample of the dwell within 1 mm), and draws
``OUT/closed_loop.png``: per phase the tip's x and z against time, the true tip's 50 Hz
trace as a line, the measured tips at the image times as points and the target, and the tip
error of both phases; and ``OUT/step_response.png``: the tip's response to a current step,
the dynamic model against PyElastica (:data:`STEP_TRACES`, whose provenance the picture
states). Exit status 0 when the outputs were written, every target was recorded in both
phases and the closed loop ended every dwell within 1 mm; 1 otherwise, saying which.

With ``--images`` the simulator is the quasi-static one (``dynamics: false``: it renders the
moving catheter too, but on it the loop on images misses the 1 mm target in 10 frames, see
``bench/results/closed_loop_images.md``, and the demo shows the tracking); it renders MR images
instead of measuring the tip, the tracker node (:mod:`magcath_ros.nodes.tracker`) measures
it in them, in both phases (at ``IMAGES_FRAME_RATE``, with the feedback's ``stale_after`` at
``IMAGES_STALE_AFTER``, the one feedback parameter the demo sets: on one executor a frame's
rendering, tracking and inverse run one after another, so a tip arrives later than the
node's default allows), and the demo also draws ``OUT/closed_loop_image.png``: the last
image of the closed loop with the tracked and the true tip over it
(:mod:`magcath_ros.commands.image_overlay`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magcath_ros.control.loop import settle_frame
from magcath_ros.control.targets import TargetList, load_targets
from magcath_ros.presets import DYNAMIC_SEGMENTS, SWINGING_CATHETER
from magcath_ros.resources import share_path

TARGETS = "msg_config/closed_loop_targets.yaml"
#: The step response of the dynamic model against PyElastica's: package data, reduced from the
#: results of ``bench/dynamics.py`` (its ``provenance`` says which run), so that the demo needs
#: neither pyelastica nor bench/.
STEP_TRACES = "msg_config/dynamics_step.json"
DISCOVERY_TIMEOUT_S = 30.0
SETTLED_WITHIN = 1e-3  # m
#: s: the time within which issue 19 asks the loop to bring a swinging catheter within SETTLED_WITHIN for good.
SETTLE_TARGET_S = 3.0
#: The simulator's parameters without images: the catheter moves in water, its true tip at 50 Hz.
DYNAMIC_SIM = {"dynamics": True, "true_tip_rate": 50.0, "segments": DYNAMIC_SEGMENTS}
#: With images, on one executor: the simulator's frame rate (Hz) and the feedback's stale_after (s), since
#: rendering, tracking and the inverse of a frame run one after another.
IMAGES_FRAME_RATE, IMAGES_STALE_AFTER = 2.0, 2.5
#: Within this (s) of an image time, a true tip sample is the true tip of that image.
SAME_INSTANT_S = 1e-3
RECORDED = ("catheter/target_tip", "catheter/true_tip", "catheter/measured_tip", "coil_currents_cmd",
            "coil_currents_request", "coil_currents", "magnetic_field", "catheter/tip", "catheter/path", "diagnostics",
            "catheter/target_tip_reached", "catheter/measured_path", "mri/image", "mri/slice_plan")  # fmt: skip


@dataclass
class Phase:
    """One pass through the targets: open or closed loop, when each target was set (ns), and the
    steps of the simulator's moving catheter that failed (it restarted at rest: no physical motion)."""

    name: str
    feedback: bool
    target_ns: list[int] = field(default_factory=list)
    end_ns: int = 0
    failed_steps: int = 0


def _matched(player: Any, sim: Any, supervisor: Any, commander: Any, recorder: Any, feedback: bool,
             measurer: Any = None) -> bool:  # fmt: skip
    """The player reaches the commanding node (inverse or feedback), the commander the supervisor, the
    supervisor the simulator, the simulator's outputs their users, and all of them the recorder.
    ``measurer`` publishes the measured tip: the simulator, or with images the tracker node."""
    wanted = {f"/{topic}" for topic in ("catheter/target_tip", "catheter/true_tip", "catheter/measured_tip",
                                        "coil_currents_cmd", "coil_currents")}  # fmt: skip
    if not wanted <= set(recorder.recorded_topics):
        return False
    measured_users = 2 if feedback else 1  # the feedback node and the recorder
    return (
        player.publisher.get_subscription_count() >= 2  # the commanding node and the recorder
        and commander.has_field
        and (measurer or sim).tip_publisher.get_subscription_count() >= measured_users
        and sim.currents_publisher.get_subscription_count() >= 2  # the model node and the recorder
        and commander.command_publisher.get_subscription_count() >= 2  # the supervisor and the recorder
        and supervisor.command_publisher.get_subscription_count() >= 2  # the simulator and the recorder
    )


def run_phases(
    targets: TargetList, output: Path, ros_args: Sequence[str], timeout: float, sim_parameters: dict[str, Any],
    feedback_parameters: dict[str, Any] | None = None,
) -> list[Phase]:  # fmt: skip
    """Play ``targets`` open loop, then closed loop, recording to ``output``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from magcath_ros.nodes.model_node import ModelNode
    from magcath_ros.nodes.recorder import Recorder

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(args=["magcath_closed_loop_demo", *ros_args], context=context)
    executor = SingleThreadedExecutor(context=context)
    lasting: list[Any] = []
    phases = [Phase("open loop", False), Phase("closed loop", True)]
    try:
        recorder = Recorder(str(output), list(RECORDED), overwrite=True, context=context)  # its own output
        model = ModelNode(context=context)
        lasting += [recorder, model]
        for node in lasting:
            executor.add_node(node)
        for phase in phases:
            _play_phase(phase, targets, executor, recorder, sim_parameters, feedback_parameters or {}, timeout)
        recorder.close()
        return phases
    finally:
        for node in reversed(lasting):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        if context.ok():
            rclpy.shutdown(context=context)


def _play_phase(
    phase: Phase, targets: TargetList, executor: Any, recorder: Any, sim_parameters: dict[str, Any],
    feedback_parameters: dict[str, Any], timeout: float,
) -> None:  # fmt: skip
    """One pass through the targets with a fresh simulator and commanding node (the inverse node
    open loop, the feedback node closed loop), each target held for its dwell and its images
    (:func:`_held`) and given ``timeout`` s for them (the nodes' start-up, a first run's compilation included, comes
    before); the nodes are removed afterwards, once the recorder has acknowledged the
    simulator's tips."""
    from rclpy.duration import Duration
    from rclpy.parameter import Parameter

    from magcath_ros.nodes.feedback import FeedbackNode
    from magcath_ros.nodes.inverse_node import InverseNode
    from magcath_ros.nodes.process import spin_until
    from magcath_ros.nodes.scanner_sim import ScannerSimNode
    from magcath_ros.nodes.supervisor import SupervisorNode
    from magcath_ros.nodes.targets import TargetPlayer
    from magcath_ros.nodes.tracker import TrackerNode

    context = executor.context
    overrides = [Parameter(name, value=value) for name, value in sim_parameters.items()]
    sim = ScannerSimNode(context=context, parameter_overrides=overrides)
    supervisor = SupervisorNode(context=context)
    own = [Parameter(name, value=value) for name, value in feedback_parameters.items()]
    commander = (
        FeedbackNode(context=context, parameter_overrides=own) if phase.feedback else InverseNode(context=context)
    )
    player = TargetPlayer(targets, context=context)
    player.on_publish = lambda _k, msg: phase.target_ns.append(_stamp(msg))
    nodes = [sim, supervisor, commander, player]
    tracker = TrackerNode(context=context) if sim_parameters.get("images") else None  # the tip from the images
    nodes += [tracker] if tracker is not None else []
    for node in nodes:
        executor.add_node(node)
    try:
        if not spin_until(
            executor,
            lambda: _matched(player, sim, supervisor, commander, recorder, phase.feedback, tracker),
            DISCOVERY_TIMEOUT_S,
        ):
            raise RuntimeError(f"{phase.name}: discovery did not match the nodes within {DISCOVERY_TIMEOUT_S} s")
        if not phase.feedback:  # (the feedback node builds its seeds when the field arrives)
            commander.inverse.prepare(sim.sim.field)  # both phases' inverses start with their seeds built
        config, clock = sim.sim.config, player.get_clock()
        for k, step in enumerate(targets.steps):
            images = max(1, math.ceil(step.dwell * config.frame_rate - 1e-9))
            due, until_ns = sim.frames_published + images, clock.now().nanoseconds + int(step.dwell * 1e9)
            player.publish_next()
            if not spin_until(
                executor, lambda due=due, until_ns=until_ns: _held(sim.frames_published, due, clock, until_ns), timeout
            ):
                raise RuntimeError(f"{phase.name}: the simulator did not deliver the {images} images of target "
                                   f"{k + 1} within {timeout:g} s")  # fmt: skip
        phase.end_ns = player.get_clock().now().nanoseconds
        phase.failed_steps = sim.sim.moving.failed_steps if sim.sim.moving is not None else 0
        for publisher in (sim.true_tip_publisher, (tracker or sim).tip_publisher):  # the recorder has them
            if not publisher.wait_for_all_acked(Duration(seconds=DISCOVERY_TIMEOUT_S)):
                raise RuntimeError(f"{phase.name}: {publisher.topic_name} was not acknowledged by its subscribers "
                                   f"within {DISCOVERY_TIMEOUT_S} s")  # fmt: skip
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


def _held(delivered: int, due: int, clock: Any, until_ns: int) -> bool:
    """Whether a target's hold is over: its dwell has passed on ``clock`` (ns) and the simulator has
    delivered the images it owes for it (``due``; a loaded machine delays them)."""
    return delivered >= due and clock.now().nanoseconds >= until_ns


def _stamp(msg: Any) -> int:
    from magcath_ros.nodes.conversions import stamp_ns

    return stamp_ns(msg.header.stamp)


# --------------------------------------------------------------------------- reading back


@dataclass
class PhaseTrace:
    """One phase as recorded, times in s since the phase's first target, positions and errors in m.

    The true tip as sampled (``time``: at 50 Hz on the dynamic simulator, once per image on the
    quasi-static one), with the index of the target in force and its error; the images
    (``image_time``): the measured tip, its error and the true tip's error at that instant."""

    name: str
    time: np.ndarray
    target: np.ndarray
    true_tip: np.ndarray
    true_error: np.ndarray
    image_time: np.ndarray
    image_target: np.ndarray
    measured_tip: np.ndarray
    measured_error: np.ndarray
    image_true_error: np.ndarray
    target_times: list[float]

    @property
    def true_tip_rate(self) -> float:
        """Hz: the true tip's recorded samples per second (the median spacing's inverse)."""
        spacing = np.diff(self.time)
        return float(1.0 / np.median(spacing)) if len(spacing) else 0.0


def read_phases(path: Path, phases: Sequence[Phase], targets: TargetList) -> list[PhaseTrace]:
    """The recorded true and measured tips of each phase, against the target in force at each."""
    from magcath_ros.bag.mcap_io import SessionReader, deserialize
    from magcath_ros.nodes.conversions import pose_arrays

    reader = SessionReader(path)
    tips: dict[str, list[tuple[int, np.ndarray]]] = {"/catheter/true_tip": [], "/catheter/measured_tip": []}
    for raw in reader.messages(list(tips)):
        msg = deserialize(raw)
        tips[raw.topic].append((_stamp(msg), pose_arrays(msg)[0][0]))
    goals = np.array([step.position for step in targets.steps]).reshape(-1, 3)
    traces = []
    for phase in phases:
        start = phase.target_ns[0]

        def series(items: list[tuple[int, np.ndarray]], phase: Phase = phase) -> tuple[np.ndarray, ...]:
            kept = sorted((t, p) for t, p in items if phase.target_ns[0] <= t <= phase.end_ns)
            stamps = np.array([t for t, _ in kept], dtype=np.int64)
            index = np.searchsorted(phase.target_ns, stamps, side="right") - 1
            positions = np.array([p for _, p in kept]).reshape(-1, 3)
            errors = np.linalg.norm(positions - goals[index], axis=1)
            return (stamps - phase.target_ns[0]) / 1e9, index, positions, errors

        time, target, true_tips, true_error = series(tips["/catheter/true_tip"])
        image_time, image_target, measured, measured_error = series(tips["/catheter/measured_tip"])
        traces.append(PhaseTrace(
            name=phase.name, time=time, target=target, true_tip=true_tips, true_error=true_error,
            image_time=image_time, image_target=image_target, measured_tip=measured, measured_error=measured_error,
            image_true_error=_at_instants(time, true_error, image_time),
            target_times=[(t - start) / 1e9 for t in phase.target_ns],
        ))  # fmt: skip
    return traces


def _at_instants(time: np.ndarray, values: np.ndarray, instants: np.ndarray) -> np.ndarray:
    """``values`` of the sample within :data:`SAME_INSTANT_S` of each instant (NaN where none is)."""
    if len(time) == 0:
        return np.full(len(instants), np.nan)
    nearest = np.clip(np.searchsorted(time, instants), 1, max(len(time) - 1, 1))
    nearest = np.where(np.abs(time[nearest - 1] - instants) <= np.abs(time[nearest] - instants), nearest - 1, nearest)
    return np.where(np.abs(time[nearest] - instants) <= SAME_INSTANT_S, values[nearest], np.nan)


def _time_to(trace: PhaseTrace, k: int, threshold: float) -> float | None:
    """s from target ``k`` until every later true tip sample of its dwell is within ``threshold``."""
    inside = trace.target == k
    times, errors = trace.time[inside], trace.true_error[inside]
    frame = settle_frame(errors, threshold)
    return None if frame is None else float(times[frame] - trace.target_times[k])


def summary(traces: Sequence[PhaseTrace], targets: TargetList) -> tuple[str, list[str]]:
    """The table the demo prints (with a line naming the targets the closed loop took longer
    than :data:`SETTLE_TARGET_S` to bring within 1 mm), and the problems found (an empty list:
    verified)."""
    late: list[str] = []
    lines = ["| target | position (mm) | open loop: error at the end (mm) | closed loop: error at the end (mm) "
             "| closed loop: frames to 1 mm | closed loop: time to 1 mm (s) |",
             "|---:|---|---:|---:|---:|---:|"]  # fmt: skip
    problems = []
    for k, step in enumerate(targets.steps):
        ends = []
        for trace in traces:
            errors = trace.true_error[trace.target == k]
            if len(errors) == 0:
                problems.append(f"{trace.name}: no true tip recorded for target {k + 1}")
            ends.append(errors)
        if any(len(e) == 0 for e in ends):
            continue
        closed = traces[1]
        at_images = closed.image_true_error[closed.image_target == k]
        frames = settle_frame(at_images[np.isfinite(at_images)], SETTLED_WITHIN)
        seconds = _time_to(closed, k, SETTLED_WITHIN)
        lines.append(f"| {k + 1} | {np.round(1e3 * step.position, 1).tolist()} | {1e3 * ends[0][-1]:.2f} "
                     f"| {1e3 * ends[1][-1]:.2f} | {'never' if frames is None else frames + 1} "
                     f"| {'never' if seconds is None else f'{seconds:.2f}'} |")  # fmt: skip
        if ends[1][-1] > SETTLED_WITHIN:
            problems.append(f"closed loop: target {k + 1} ended {1e3 * ends[1][-1]:.2f} mm away (not within 1 mm)")
        if seconds is None or seconds > SETTLE_TARGET_S:
            late.append(str(k + 1))
    if late:
        lines.append(f"\nwithin 1 mm later than {SETTLE_TARGET_S:g} s (issue 19's target for a swinging catheter), "
                     f"or never: target {', '.join(late)}")  # fmt: skip
    return "\n".join(lines), problems


def plot(traces: Sequence[PhaseTrace], targets: TargetList, path: Path, moving: bool) -> None:
    """Per phase the tip's x and z against time (the true tip as a line, the measured tips at the
    image times as points, the target dashed), and the tip error of both phases."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(traces) + 1, 1, figsize=(8.0, 8.6), dpi=120)
    sampled = f"true tip ({traces[-1].true_tip_rate:.0f} Hz)" if moving else "true tip (at the images)"
    goals = np.array([step.position for step in targets.steps]).reshape(-1, 3)
    for ax, trace in zip(axes, traces, strict=False):
        ends = [*trace.target_times[1:], max(trace.time[-1] if len(trace.time) else 0.0, trace.target_times[-1])]
        for axis, name, colour in ((0, "x", "tab:blue"), (2, "z", "tab:green")):
            ax.plot(trace.time, 1e3 * trace.true_tip[:, axis], "-", color=colour, lw=1.2, label=f"{name}: {sampled}")
            ax.plot(trace.image_time, 1e3 * trace.measured_tip[:, axis], "o", color=colour, ms=2.5, mfc="none",
                    label=f"{name}: measured (images)")  # fmt: skip
            ax.hlines(1e3 * goals[: len(ends), axis], trace.target_times, ends, colors="k", lw=0.9, ls="--",
                      label="target" if axis == 0 else None)  # fmt: skip
        ax.set_ylabel(f"{trace.name}: tip (mm)")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=6, loc="center right", ncol=1)
    ax = axes[-1]
    for trace, colour in zip(traces, ("tab:red", "tab:blue"), strict=True):
        ax.plot(trace.time, 1e3 * trace.true_error, "-", color=colour, lw=1.2, label=f"{trace.name}: {sampled}")
        ax.plot(trace.image_time, 1e3 * trace.measured_error, ".", color=colour, ms=3, alpha=0.6,
                label=f"{trace.name}: measured (images)")  # fmt: skip
    for t in traces[-1].target_times:
        ax.axvline(t, color="grey", lw=0.8, ls="--")
    for k, t in enumerate(traces[0].target_times):
        where = ", ".join(f"{1e3 * v:.0f}" for v in targets.steps[k].position)
        axes[0].text(t, 1.02, f" target {k + 1}: ({where}) mm", transform=axes[0].get_xaxis_transform(), fontsize=7)
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label="1 mm")
    ax.set_yscale("log")
    ax.set_ylim(0.05, 200)
    ax.set_xlabel("time since the phase's first target (s)")
    ax.set_ylabel("tip error (mm)")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=6, loc="upper right", ncol=2)
    plant = "moving in water (dynamic simulator)" if moving else "quasi-static simulator"
    fig.suptitle(f"as-built catheter, {plant}: open loop against closed loop", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_step_response(traces_path: Path, path: Path) -> None:
    """The tip's displacement after the current step of ``traces_path`` (:data:`STEP_TRACES`), each
    code's trace, with where the traces come from."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(traces_path.read_text())
    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=120)
    for trace, style in zip(data["traces"], ("-", "--", ":", "-."), strict=False):
        tips = np.asarray(trace["tips"], dtype=float)
        moved = 1e3 * np.linalg.norm(tips - tips[0], axis=1)
        ax.plot(trace["times"], moved, style, lw=1.4, label=trace["label"])
    step = ", ".join(f"{name} {1e3 * amps:g} mA" for name, amps in data["step_currents"].items())
    ax.set_xlabel("time since the current step (s)")
    ax.set_ylabel("tip displacement (mm)")
    # bench/dynamics.py compares the codes on a perfectly elastic tube: PyElastica's rod has no internal damping
    ax.set_title(f"step response in water, elastic tube ({step}): ours against PyElastica", fontsize=9)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7)
    source = data["provenance"].split(" (")[0]
    fig.text(0.01, 0.01, f"from {source} (msg_config/dynamics_step.json)", fontsize=6, color="grey")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- command


def run(args: argparse.Namespace, ros_args: list[str], sim_parameters: dict[str, Any] | None = None,
        targets: TargetList | None = None) -> int:  # fmt: skip
    """``magcath demo --closed-loop``: 0 when the outputs were written and the closed loop settled.
    ``sim_parameters`` override the simulator's (over :data:`DYNAMIC_SIM`, or with ``--images``
    the quasi-static simulator's)."""
    out_dir: Path = args.out_dir
    output, picture = out_dir / "closed_loop.mcap", out_dir / "closed_loop.png"
    earlier = [str(p) for p in (output, picture) if p.exists()]
    if earlier:
        print(f"magcath demo --closed-loop: replacing {' and '.join(earlier)} of an earlier run")
    out_dir.mkdir(parents=True, exist_ok=True)
    feedback_parameters: dict[str, Any] = {}
    if getattr(args, "images", False):
        sim_parameters = {"frame_rate": IMAGES_FRAME_RATE, **(sim_parameters or {}), "images": True, "dynamics": False}
        feedback_parameters = {"stale_after": IMAGES_STALE_AFTER}
        plant = ("the quasi-static simulator (on the moving catheter the loop on images misses 1 mm in 10 frames: "
                 "docs/imaging_loop.md)")  # fmt: skip
    else:
        sim_parameters = {**DYNAMIC_SIM, **(sim_parameters or {})}
        feedback_parameters = dict(SWINGING_CATHETER)
        settings = ", ".join(f"{name} {value}" for name, value in SWINGING_CATHETER.items())
        plant = (f"the dynamic simulator (the catheter moves in water, N = {sim_parameters['segments']}; "
                 f"the feedback node's settings for a catheter that swings: {settings})")  # fmt: skip
    moving = bool(sim_parameters["dynamics"])
    if not moving and not sim_parameters.get("images"):
        plant = "the quasi-static simulator (dynamics: false; the feedback node's default settings)"
        feedback_parameters = {}
    try:
        targets = targets or load_targets(share_path(TARGETS))
        timeout = max(args.timeout or 0.0, 4.0 * targets.duration)  # for each target's images
        phases = run_phases(targets, output, ros_args, timeout, sim_parameters, feedback_parameters)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"magcath demo --closed-loop: error: {exc}", file=sys.stderr)
        return 1
    traces = read_phases(output, phases, targets)
    table, problems = summary(traces, targets)
    problems += [f"{phase.name}: {phase.failed_steps} step(s) of the simulator's moving catheter failed (it "
                 "restarted at rest in its equilibrium: that motion is not physical)"
                 for phase in phases if phase.failed_steps]  # fmt: skip
    print(f"played {len(targets.steps)} targets open loop, then closed loop, on the simulated as-built catheter: "
          f"{plant}\n")  # fmt: skip
    print(table)
    if moving:
        rates = ", ".join(f"{trace.name} {trace.true_tip_rate:.0f} Hz" for trace in traces)
        print(f"\nthe true tip as recorded: {rates} (the simulator's true_tip_rate)")
    plot(traces, targets, picture, moving)
    step_picture = out_dir / "step_response.png"
    plot_step_response(share_path(STEP_TRACES), step_picture)
    print(f"\nrecorded {output}; wrote {picture} and {step_picture}")
    if sim_parameters.get("images"):
        from magcath_ros.commands import image_overlay

        overlay = out_dir / "closed_loop_image.png"
        if image_overlay.draw(output, overlay, phases[1].target_ns[0]):
            print(f"wrote {overlay}: the last closed-loop image, the tracked and true tips over it")
        else:
            problems.append("no closed-loop image with a tracked and a true tip was recorded")
    if problems:
        print("NOT verified:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 1
    print("verified: every target recorded in both phases; the closed loop ended each within 1 mm")
    return 0
