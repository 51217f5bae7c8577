"""The closed loop in-process: the scanner simulator and the feedback node.

coil_currents_request (catheter_feedback) -> coil_supervisor -> coil_currents_cmd -> catheter_scanner_sim
-> catheter/measured_tip -> catheter_feedback:
the simulated as-built catheter's true tip lands on the target, the commands stay within
the limits and the rate, and bad measurements are ignored with a diagnostic saying why.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.control import feedback as loop
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.feedback import DIAGNOSTIC_NAME, PARAMETERS, FeedbackNode
from magcath_ros.nodes.inverse_node import InverseNode
from magcath_ros.nodes.scanner_sim import ScannerSimNode
from magcath_ros.nodes.supervisor import SupervisorNode

ROOT = Path(__file__).resolve().parents[1]
FRAME = "catheter_base"
FIELD = (-3.0, 0.0, 0.0)


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


class Probe:
    """A probe node recording what the loop publishes."""

    def __init__(self, make_node: Callable[..., Any]) -> None:
        node = make_node("probe")
        self.node = node
        self.targets = node.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
        self.measured = node.create_publisher(PoseStamped, "catheter/measured_tip", 10)
        self.field = node.create_publisher(MagneticField, "magnetic_field", 10)
        self.commands: list[JointState] = []
        self.true_tips: list[PoseStamped] = []
        self.reached: list[PoseStamped] = []
        self.diagnostics: list[DiagnosticStatus] = []
        node.create_subscription(JointState, "coil_currents_request", self._on_command, 1000)
        node.create_subscription(PoseStamped, "catheter/true_tip", self.true_tips.append, 100)
        node.create_subscription(PoseStamped, "catheter/target_tip_reached", self.reached.append, 100)
        node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 100)

    def _on_command(self, msg: JointState) -> None:
        """The feedback node's requests, without its re-sends of a held one."""
        if not self.commands or list(self.commands[-1].effort) != list(msg.effort):
            self.commands.append(msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(s for s in msg.status if s.name == DIAGNOSTIC_NAME)

    def now(self) -> Any:
        return self.node.get_clock().now()


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _tip(msg: PoseStamped) -> np.ndarray:
    return conversions.pose_arrays(msg)[0][0]


def test_the_loop_settles_on_the_as_built_catheter_within_limits_and_rate(executor, make_node, spin_until) -> None:
    # The quasi-static simulator (dynamics: false): today's controller does not settle the swinging
    # catheter (it rejects the measured tips of the swing, more than max_jump from its prediction);
    # the loop that settles it is issue 19's section 4, whose test runs on the dynamic simulator.
    sim = make_node(ScannerSimNode, parameter_overrides=_params(segments=40, frame_rate=10.0, seed=3, dynamics=False))
    make_node(SupervisorNode)
    feedback = make_node(FeedbackNode, parameter_overrides=_params(max_current_rate=0.5))
    probe = Probe(make_node)
    assert spin_until(executor, lambda: probe.targets.get_subscription_count() > 0 and feedback.has_field, 10.0)
    as_built = sim.sim.model
    # A target 46 mm off the axis, away from the folds of large bends: the loop's path through
    # them depends on the wall-clock timing of frames and commands (the catheter once snapped
    # on a loaded CI machine on the way to a target 63 mm off the axis).
    target = as_built.solve([0.03, 0.0, 0.0, 0.05, -0.02, 0.02], FIELD).tip_position
    open_loop = as_built.solve(feedback.controller.planner.inverse.solve(target, FIELD).current_vector, FIELD)
    assert np.linalg.norm(open_loop.tip_position - target) > 2e-3  # the model alone misses by millimetres
    feedback.controller.planner.inverse.reset()
    probe.targets.publish(conversions.pose_stamped(target, np.eye(3), FRAME, probe.now().to_msg()))

    def settled() -> bool:
        state = feedback.state
        recent = probe.true_tips[-3:]
        reported = bool(probe.diagnostics) and _values(probe.diagnostics[-1])["status"] == loop.SETTLED
        return (state.status == loop.SETTLED and reported and len(recent) == 3
                and all(np.linalg.norm(_tip(m) - target) < 1e-3 for m in recent))  # fmt: skip

    assert spin_until(executor, settled, 20.0), (feedback.state, [_tip(m) - target for m in probe.true_tips])
    statuses = [_values(s)["status"] for s in probe.diagnostics]
    assert loop.SETTLING in statuses and statuses[-1] == loop.SETTLED
    assert int(_values(probe.diagnostics[-1])["frames_since_target"]) >= 3
    assert float(_values(probe.diagnostics[-1])["measured_error"]) < 3e-3
    # Every command within the limits, and no current faster than max_current_rate.
    efforts = np.array([m.effort for m in probe.commands])
    stamps = np.array([conversions.stamp_ns(m.header.stamp) for m in probe.commands]) / 1e9
    assert len(efforts) > 10 and np.all(np.abs(efforts) <= 0.2)
    rates = np.max(np.abs(np.diff(efforts, axis=0)), axis=1) / np.diff(stamps)
    assert np.all(rates <= 0.5 + 1e-6), rates.max()
    assert probe.reached and np.linalg.norm(_tip(probe.reached[-1]) - target) < 3e-3  # the measured tip


def test_stale_jumping_and_wrong_frame_measurements_are_ignored(executor, make_node, spin_until) -> None:
    feedback = make_node(FeedbackNode, parameter_overrides=_params(stale_after=0.5, max_jump=0.02))
    probe = Probe(make_node)
    assert spin_until(executor, lambda: probe.field.get_subscription_count() > 0, 10.0)
    msg = MagneticField()
    msg.header.frame_id = FRAME
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = FIELD
    probe.field.publish(msg)
    assert spin_until(executor, lambda: feedback.has_field and probe.measured.get_subscription_count() > 0, 10.0)
    rest = feedback.model.solve(np.zeros(6), FIELD).tip_position  # the prediction: nothing commanded yet
    now = probe.now()
    cases = [  # (offset from the prediction, age in s, frame, expected kind)
        (0.002, 0.0, "map", "frame"),
        (0.002, 2.0, FRAME, "stale"),
        (0.030, 0.0, FRAME, "jump"),
        (0.002, 0.0, FRAME, "accepted"),
    ]
    for k, (offset, age, frame, _) in enumerate(cases):
        stamp = now.nanoseconds - int(age * 1e9) + k * 1000
        probe.measured.publish(
            conversions.pose_stamped(rest + np.array([offset, 0.0, 0.0]), np.eye(3), frame, conversions.time_msg(stamp))
        )
    assert spin_until(executor, lambda: sum(feedback.state.counts.values()) == 4, 10.0)
    assert feedback.state.counts == {"frame": 1, "stale": 1, "jump": 1, "accepted": 1}
    assert spin_until(executor, lambda: len(probe.reached) == 1, 5.0)  # only the accepted one is the reached tip
    assert np.allclose(_tip(probe.reached[0]), rest + np.array([0.002, 0.0, 0.0]))
    assert spin_until(executor, lambda: sum("measured tip ignored" in s.message for s in probe.diagnostics) == 3)
    ignored = [s for s in probe.diagnostics if "measured tip ignored" in s.message]
    assert [s.level for s in ignored] == [DiagnosticStatus.WARN] * 3
    for status, (_, _, _, kind) in zip(ignored, cases, strict=False):
        assert f"({kind}:" in status.message
    assert "'map'" in ignored[0].message and "s old" in ignored[1].message
    assert "mm from the prediction" in ignored[2].message
    assert not probe.commands  # no target: nothing commanded


def test_the_online_calibration_is_a_parameter_and_says_what_it_fitted(executor, make_node, spin_until) -> None:
    feedback = make_node(FeedbackNode, parameter_overrides=_params(calibrate_online=True))
    probe = Probe(make_node)
    assert feedback.controller.calibration is not None
    assert spin_until(executor, lambda: bool(probe.diagnostics), 10.0)
    assert _values(probe.diagnostics[-1])["calibration"] == "not calibrated: no settled target yet"


def test_the_active_damping_is_a_parameter_and_says_so(executor, make_node, spin_until) -> None:
    """damp_modes (with observe_motion) gives the controller its damping; the diagnostics carry its
    design (none before a target); without observe_motion the node refuses it by name."""
    feedback = make_node(FeedbackNode, parameter_overrides=_params(observe_motion=True, damp_modes=2, shaping="none"))
    probe = Probe(make_node)
    assert feedback.controller.damping is not None and feedback.controller.damping.count == 2
    assert spin_until(executor, lambda: bool(probe.diagnostics), 10.0)
    assert _values(probe.diagnostics[-1])["damping"] == "no design yet: no damping"
    with pytest.raises(ValueError, match="damp_modes needs observe_motion"):
        make_node(FeedbackNode, parameter_overrides=_params(damp_modes=2))


def test_the_inverse_node_does_not_listen_to_measurements(make_node) -> None:
    """Open loop and closed loop are two nodes: the inverse node has no feedback and no measured tip."""
    inverse = make_node(InverseNode)
    assert not inverse.has_parameter("feedback") and not inverse.has_parameter("measured_tip_topic")
    assert not inverse.get_subscriptions_info_by_topic("/catheter/measured_tip")


def test_a_bad_feedback_parameter_is_named(make_node) -> None:
    with pytest.raises(ValueError, match="max_gain"):
        make_node(FeedbackNode, parameter_overrides=_params(max_gain=2.0))
    with pytest.raises(ValueError, match="control_period"):
        make_node(FeedbackNode, parameter_overrides=_params(control_period=0.0))


def test_a_rejected_target_changes_nothing_and_says_why(executor, make_node, spin_until) -> None:
    feedback = make_node(FeedbackNode)
    probe = Probe(make_node)
    assert spin_until(executor, lambda: probe.targets.get_subscription_count() > 0, 10.0)
    for position, frame in (((0.0, 0.0, 0.15), "map"), ((0.0, 0.0, -0.01), FRAME)):
        probe.targets.publish(conversions.pose_stamped(np.array(position), np.eye(3), frame, probe.now().to_msg()))
    assert spin_until(executor, lambda: len([s for s in probe.diagnostics if "rejected input" in s.message]) == 2)
    rejected = [s for s in probe.diagnostics if "rejected input" in s.message]
    assert all(s.level == DiagnosticStatus.ERROR for s in rejected)
    assert "'map'" in rejected[0].message and "behind the clamp" in rejected[1].message
    assert feedback.stats.rejected == 2 and feedback.stats.targets == 0
    assert feedback.state.status == loop.NO_TARGET and not probe.commands


def test_the_feedback_params_file_matches_the_declared_defaults(make_node) -> None:
    """msg_config/feedback_node.yaml lists exactly the declared parameters, with their defaults, and loads."""
    data = yaml.safe_load((ROOT / "msg_config" / "feedback_node.yaml").read_text())
    params = data["catheter_feedback"]["ros__parameters"]
    assert set(params) == {name for name, *_ in PARAMETERS}
    for name, default, *_ in PARAMETERS:
        assert params[name] == default, name
    node = make_node(FeedbackNode, cli_args=["--ros-args", "--params-file",
                                             str(ROOT / "msg_config" / "feedback_node.yaml")])  # fmt: skip
    assert node.get_name() == "catheter_feedback" and node.controller.config.reference_weight == 0.01


def test_target_player_waits_until_it_knows_whose_subscriptions_matched(make_node, monkeypatch) -> None:
    """The graph shows a subscription before its node, and the match count does not say whose:
    a recorder matched first must not pass for the inverse node (volatile: it would miss the target)."""
    from types import SimpleNamespace

    from magcath_ros.control.targets import targets_from_dict
    from magcath_ros.nodes import targets
    from magcath_ros.nodes.targets import TargetPlayer

    monkeypatch.setattr(targets, "DISCOVERY_SETTLE_S", 0.0)  # no wait for a recorder's node to show
    player = make_node(TargetPlayer, targets_from_dict({"targets": [{"position": [-0.03, 0.0, 0.15], "dwell": 0.0}]}))
    graph = {"names": [], "matched": 0}
    monkeypatch.setattr(player.publisher, "get_subscription_count", lambda: graph["matched"])
    monkeypatch.setattr(player, "get_subscriptions_info_by_topic",
                        lambda _topic: [SimpleNamespace(node_name=n) for n in graph["names"]])  # fmt: skip
    for names, matched, expected in [
        ([], 0, False),
        (["_NODE_NAME_UNKNOWN_"], 1, False),  # perhaps the recorder: whose is not known yet
        (["_NODE_NAME_UNKNOWN_", "catheter_inverse"], 2, False),
        (["magcath_recorder", "catheter_inverse"], 1, False),  # one of them has not matched
        (["magcath_recorder"], 1, False),  # only the recorder
        (["magcath_recorder", "catheter_inverse"], 2, True),
        (["catheter_inverse"], 1, True),  # and no recorder shows
    ]:
        graph.update(names=names, matched=matched)
        assert player.matched is expected, (names, matched)
    player.wait_for_recorder = True  # --wait-for-recorder: no discovery window to give up after
    for names, matched, expected in [
        (["catheter_inverse"], 1, False),
        (["magcath_recorder", "catheter_inverse"], 2, True),
    ]:
        graph.update(names=names, matched=matched)
        assert player.matched is expected and player.recorded is expected, (names, matched)


def test_waiting_for_a_recorder_that_leaves_fails_after_the_timeout(executor, make_node, monkeypatch) -> None:
    """--wait-for-recorder: the exit waits for the recorder within --timeout, not forever."""
    from types import SimpleNamespace

    from magcath_ros.control.targets import targets_from_dict
    from magcath_ros.nodes.targets import TargetPlayer

    targets = targets_from_dict({"targets": [{"position": [-0.03, 0.0, 0.15], "dwell": 0.0}]})
    player = make_node(TargetPlayer, targets, wait_for_recorder=True)
    graph = {"names": ["magcath_recorder", "catheter_inverse"], "matched": 2}
    monkeypatch.setattr(player.publisher, "get_subscription_count", lambda: graph["matched"])
    monkeypatch.setattr(player, "get_subscriptions_info_by_topic",
                        lambda _topic: [SimpleNamespace(node_name=n) for n in graph["names"]])  # fmt: skip
    player.on_publish = lambda _k, _msg: graph.update(names=["catheter_inverse"], matched=1)  # the recorder leaves
    with pytest.raises(ValueError, match=r"no recorder \(magcath_recorder\) subscribed to /catheter/target_tip"):
        player.play(executor, timeout=0.5)


def test_a_recorder_that_subscribes_after_the_targets_still_records_them(
    tmp_path, executor, make_node, spin_until
) -> None:
    """Discovery may show a recorder only after the targets went out: they are latched, and
    the player waits for a recorder that shows before it exits."""
    from rosbags.highlevel import AnyReader

    from magcath_ros.control.targets import targets_from_dict
    from magcath_ros.nodes.recorder import Recorder
    from magcath_ros.nodes.targets import TargetPlayer

    targets = targets_from_dict({"targets": [{"position": [-0.03, 0.0, 0.15], "dwell": 0.0},
                                             {"position": [0.02, 0.0, 0.15], "dwell": 0.0}]})  # fmt: skip
    player = make_node(TargetPlayer, targets)
    received: list[PoseStamped] = []
    make_node("probe").create_subscription(PoseStamped, "catheter/target_tip", received.append, 10)
    assert spin_until(executor, lambda: player.matched, 10.0)
    player.start()
    assert spin_until(executor, lambda: player.finished and len(received) == 2, 5.0)
    assert not player.recorded  # no recorder yet, and RECORDER_DISCOVERY_S has not passed
    recorder = make_node(Recorder, str(tmp_path / "late.mcap"), ["catheter/target_tip"])
    assert spin_until(executor, lambda: player.recorded and recorder.message_count == 2, 10.0)
    recorder.close()
    with AnyReader([tmp_path / "late.mcap"]) as reader:
        recorded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [m.pose.position.x for m in recorded] == pytest.approx([-0.03, 0.02])  # rosbags types


def test_target_player_waits_for_a_subscriber_and_keeps_the_dwell_times(executor, make_node, spin_until) -> None:
    from magcath_ros.control.targets import targets_from_dict
    from magcath_ros.nodes.targets import TargetPlayer

    targets = targets_from_dict({"targets": [
        {"position": [-0.03, 0.0, 0.15], "dwell": 0.3},
        {"position": [0.02, 0.0, 0.15], "dwell": 0.2, "direction": [1.0, 0.0, 1.0]},
    ]})  # fmt: skip
    player = make_node(TargetPlayer, targets)
    received: list[PoseStamped] = []
    make_node("probe").create_subscription(PoseStamped, "catheter/target_tip", received.append, 10)
    assert spin_until(executor, lambda: player.matched, 10.0)
    player.start()
    assert spin_until(executor, lambda: player.finished, 10.0)
    assert spin_until(executor, lambda: len(received) == 2, 5.0)
    positions, rotations = zip(*(conversions.pose_arrays(m) for m in received), strict=True)
    assert np.allclose(positions[0][0], [-0.03, 0.0, 0.15]) and np.allclose(positions[1][0], [0.02, 0.0, 0.15])
    assert np.allclose(rotations[1][0][:, 2], np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0))  # the tip axis
    gap = (conversions.stamp_ns(received[1].header.stamp) - conversions.stamp_ns(received[0].header.stamp)) / 1e9
    assert gap >= 0.3 - 1e-3
