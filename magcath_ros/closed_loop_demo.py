"""``magcath demo --closed-loop``: the stack with the scanner simulator, open loop and then closed loop.

Real nodes on one context and one executor, talking over the middleware (loopback): the
scanner simulator (:class:`~magcath_ros.nodes.scanner_sim.ScannerSimNode`, the as-built
catheter of ``msg_config/prototype_as_built.yaml``), the model node, the commanding node
and a target player (:class:`~magcath_ros.nodes.targets.TargetPlayer`), all recorded by the
recorder to ``OUT/closed_loop.mcap``. The targets of ``msg_config/closed_loop_targets.yaml``
are played twice: first open loop (the inverse node: the model's currents), then closed
loop (the feedback node, :mod:`magcath_ros.nodes.feedback`), each phase with a fresh
simulator (the catheter at rest). Every phase starts once discovery has matched what it needs; no fixed
sleeps.

Afterwards the demo reads the recording back, prints per target the true tip error (the
simulator's ``catheter/true_tip``) at the end of its dwell, open and closed loop, and the
frames the closed loop took to settle within 1 mm, and draws ``OUT/closed_loop.png``: the
tip error against time, both phases, the targets marked; and ``OUT/step_response.png``: the
tip's response to a current step, the dynamic model against PyElastica (:data:`STEP_TRACES`).
Exit status 0 when the outputs were written, every target was recorded in both phases and the closed loop ended every
dwell within 1 mm; 1 otherwise, saying which.

With ``--images`` the simulator renders MR images instead of measuring the tip, the
tracker node (:mod:`magcath_ros.nodes.tracker`) measures it in them, in both phases (at
``IMAGES_FRAME_RATE``, with the feedback's ``stale_after`` at ``IMAGES_STALE_AFTER``: on
one executor a frame's rendering, tracking and inverse run one after another), and
the demo also draws ``OUT/closed_loop_image.png``: the last image of the closed loop
with the tracked and the true tip over it (:mod:`magcath_ros.commands.image_overlay`).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magcath_ros.control.loop import settle_frame
from magcath_ros.control.targets import TargetList, load_targets
from magcath_ros.resources import share_path

TARGETS = "msg_config/closed_loop_targets.yaml"
#: The step response of the dynamic model against PyElastica's: package data, reduced from the
#: results of ``bench/dynamics.py`` (its ``provenance`` says which run), so that the demo needs
#: neither pyelastica nor bench/.
STEP_TRACES = "msg_config/dynamics_step.json"
DISCOVERY_TIMEOUT_S = 30.0
SETTLED_WITHIN = 1e-3  # m
#: With images, on one executor: the simulator's frame rate (Hz) and the feedback's stale_after (s), since
#: rendering, tracking and the inverse of a frame run one after another.
IMAGES_FRAME_RATE, IMAGES_STALE_AFTER = 2.0, 2.5
RECORDED = ("catheter/target_tip", "catheter/true_tip", "catheter/measured_tip", "coil_currents_cmd",
            "coil_currents_request", "coil_currents", "magnetic_field", "catheter/tip", "catheter/path", "diagnostics",
            "catheter/target_tip_reached", "catheter/measured_path", "mri/image", "mri/slice_plan")  # fmt: skip


@dataclass
class Phase:
    """One pass through the targets: open or closed loop, and when each target was set (ns)."""

    name: str
    feedback: bool
    target_ns: list[int] = field(default_factory=list)
    end_ns: int = 0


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
    targets: TargetList, output: Path, ros_args: Sequence[str], timeout: float, sim_parameters: dict[str, Any]
) -> list[Phase]:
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
            _play_phase(phase, targets, executor, recorder, sim_parameters, timeout)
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
    phase: Phase, targets: TargetList, executor: Any, recorder: Any, sim_parameters: dict[str, Any], timeout: float
) -> None:
    """One pass through the targets with a fresh simulator and commanding node (the inverse node
    open loop, the feedback node closed loop), given ``timeout`` s
    from its first target (the nodes' start-up, a first run's compilation included, comes
    before); the nodes are removed afterwards."""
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
    late = [Parameter("stale_after", value=IMAGES_STALE_AFTER)] if sim_parameters.get("images") else []
    commander = (
        FeedbackNode(context=context, parameter_overrides=late) if phase.feedback else InverseNode(context=context)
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
        player.start()
        if not spin_until(executor, lambda: player.finished, timeout):
            raise RuntimeError(f"{phase.name}: the targets were not played in time")
        phase.end_ns = player.get_clock().now().nanoseconds
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


def _stamp(msg: Any) -> int:
    from magcath_ros.nodes.conversions import stamp_ns

    return stamp_ns(msg.header.stamp)


# --------------------------------------------------------------------------- reading back


@dataclass
class PhaseTrace:
    """One phase as recorded: per image, its time (s since the phase began), target index and errors (m)."""

    name: str
    time: np.ndarray
    target: np.ndarray
    true_error: np.ndarray
    measured_error: np.ndarray
    target_times: list[float]


def read_phases(path: Path, phases: Sequence[Phase], targets: TargetList) -> list[PhaseTrace]:
    """The recorded true and measured tips of each phase, against the target in force at each image."""
    from magcath_ros.bag.mcap_io import SessionReader, deserialize
    from magcath_ros.nodes.conversions import pose_arrays

    reader = SessionReader(path)
    tips: dict[str, list[tuple[int, np.ndarray]]] = {"/catheter/true_tip": [], "/catheter/measured_tip": []}
    for raw in reader.messages(list(tips)):
        msg = deserialize(raw)
        tips[raw.topic].append((_stamp(msg), pose_arrays(msg)[0][0]))
    traces = []
    for phase in phases:
        start = phase.target_ns[0]

        def in_phase(items: list[tuple[int, np.ndarray]], phase: Phase = phase) -> list[tuple[int, np.ndarray]]:
            return [(t, p) for t, p in items if phase.target_ns[0] <= t <= phase.end_ns]

        true, measured = in_phase(tips["/catheter/true_tip"]), dict(in_phase(tips["/catheter/measured_tip"]))
        index = np.array([np.searchsorted(phase.target_ns, t, side="right") - 1 for t, _ in true], dtype=int)
        goal = np.array([targets.steps[k].position for k in index]).reshape(-1, 3)
        true_tips = np.array([p for _, p in true]).reshape(-1, 3)
        measured_tips = np.array([measured.get(t, np.full(3, np.nan)) for t, _ in true]).reshape(-1, 3)
        traces.append(PhaseTrace(
            name=phase.name,
            time=np.array([(t - start) / 1e9 for t, _ in true]),
            target=index,
            true_error=np.linalg.norm(true_tips - goal, axis=1),
            measured_error=np.linalg.norm(measured_tips - goal, axis=1),
            target_times=[(t - start) / 1e9 for t in phase.target_ns],
        ))  # fmt: skip
    return traces


def summary(traces: Sequence[PhaseTrace], targets: TargetList) -> tuple[str, list[str]]:
    """The table the demo prints, and the problems found (an empty list: verified)."""
    lines = ["| target | position (mm) | open loop: error at the end (mm) | closed loop: error at the end (mm) "
             "| closed loop: frames to 1 mm |", "|---:|---|---:|---:|---:|"]  # fmt: skip
    problems = []
    for k, step in enumerate(targets.steps):
        ends = []
        for trace in traces:
            errors = trace.true_error[trace.target == k]
            if len(errors) == 0:
                problems.append(f"{trace.name}: no image recorded for target {k + 1}")
            ends.append(errors)
        if any(len(e) == 0 for e in ends):
            continue
        frames = settle_frame(ends[1], SETTLED_WITHIN)
        lines.append(f"| {k + 1} | {np.round(1e3 * step.position, 1).tolist()} | {1e3 * ends[0][-1]:.2f} "
                     f"| {1e3 * ends[1][-1]:.2f} | {'never' if frames is None else frames + 1} |")  # fmt: skip
        if ends[1][-1] > SETTLED_WITHIN:
            problems.append(f"closed loop: target {k + 1} ended {1e3 * ends[1][-1]:.2f} mm away (not within 1 mm)")
    return "\n".join(lines), problems


def plot(traces: Sequence[PhaseTrace], targets: TargetList, path: Path) -> None:
    """Tip error against time, open and closed loop, targets marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=120)
    for trace, colour in zip(traces, ("tab:red", "tab:blue"), strict=True):
        ax.plot(trace.time, 1e3 * trace.true_error, "-", color=colour, lw=1.6, label=f"{trace.name}: true tip")
        ax.plot(trace.time, 1e3 * trace.measured_error, ".", color=colour, ms=3, alpha=0.6,
                label=f"{trace.name}: tracked tip")  # fmt: skip
    for k, t in enumerate(traces[1].target_times):
        ax.axvline(t, color="grey", lw=0.8, ls="--")
        where = ", ".join(f"{1e3 * v:.0f}" for v in targets.steps[k].position)
        ax.text(t, 1.02, f" target {k + 1}: ({where}) mm", transform=ax.get_xaxis_transform(), fontsize=7)
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label="1 mm")
    ax.set_yscale("log")
    ax.set_ylim(0.05, 200)
    ax.set_xlabel("time since the first target (s)")
    ax.set_ylabel("tip error (mm)")
    ax.set_title("as-built catheter (simulated scanner): open loop against closed loop", fontsize=9, pad=16)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_step_response(traces_path: Path, path: Path) -> None:
    """The tip's displacement after the current step of ``traces_path`` (:data:`STEP_TRACES`), each code's trace."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = json.loads(traces_path.read_text())
    fig, ax = plt.subplots(figsize=(7.0, 3.8), dpi=120)
    for trace, style in zip(data["traces"], ("-", "--", ":", "-."), strict=False):
        tips = np.asarray(trace["tips"], dtype=float)
        moved = 1e3 * np.linalg.norm(tips - tips[0], axis=1)
        ax.plot(trace["times"], moved, style, lw=1.4, label=trace["label"])
    step = ", ".join(f"{name} {1e3 * amps:g} mA" for name, amps in data["step_currents"].items())
    ax.set_xlabel("time since the current step (s)")
    ax.set_ylabel("tip displacement (mm)")
    ax.set_title(f"step response in water ({step}): ours against PyElastica", fontsize=9)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- command


def run(args: argparse.Namespace, ros_args: list[str], sim_parameters: dict[str, Any] | None = None,
        targets: TargetList | None = None) -> int:  # fmt: skip
    """``magcath demo --closed-loop``: 0 when the outputs were written and the closed loop settled."""
    out_dir: Path = args.out_dir
    output, picture = out_dir / "closed_loop.mcap", out_dir / "closed_loop.png"
    earlier = [str(p) for p in (output, picture) if p.exists()]
    if earlier:
        print(f"magcath demo --closed-loop: replacing {' and '.join(earlier)} of an earlier run")
    out_dir.mkdir(parents=True, exist_ok=True)
    if getattr(args, "images", False):
        sim_parameters = {"frame_rate": IMAGES_FRAME_RATE, **(sim_parameters or {}), "images": True, "dynamics": False}
    sim_parameters = dict(sim_parameters or {})
    try:
        targets = targets or load_targets(share_path(TARGETS))
        timeout = max(args.timeout or 0.0, 4.0 * targets.duration)
        # The quasi-static simulator until the loop settles the swinging catheter (issue 19, section 4).
        sim = {"dynamics": False, **sim_parameters}
        phases = run_phases(targets, output, ros_args, timeout, sim)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"magcath demo --closed-loop: error: {exc}", file=sys.stderr)
        return 1
    traces = read_phases(output, phases, targets)
    table, problems = summary(traces, targets)
    print(f"played {len(targets.steps)} targets open loop, then closed loop, on the simulated as-built catheter\n")
    print(table)
    plot(traces, targets, picture)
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
