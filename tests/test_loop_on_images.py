"""The closed loop on MR images, in-process: simulator with images -> tracker -> feedback -> supervisor
(and the slice follower, which moves the simulator's slices through each target, and through the
model node's tip when the images have lost the catheter).

coil_currents_request (catheter_feedback) -> coil_supervisor -> coil_currents_cmd ->
catheter_scanner_sim (images: true) -> mri/image -> catheter_tracker ->
catheter/measured_tip -> catheter_feedback. No ideal tip sensor anywhere: the simulator
publishes images only, and the true tip for the test.

The loop puts the *tracked* tip on the target, so the true tip ends where the tracker errs:
up to about a millimetre here for targets in the one coronal slice, which the first test asks
to settle within SETTLED_WITHIN = 1.5 mm. The second sends the tip out of both slices of a
coronal + sagittal plan, with the slice follower moving them through each target, and asks
for the issue's 1 mm (bench/results/closed_loop_images.md has the sweep).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import String

from magcath_ros.control import feedback as loop
from magcath_ros.control.slice_follower import FollowMode
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.feedback import FeedbackNode
from magcath_ros.nodes.model_node import ModelNode
from magcath_ros.nodes.scanner_sim import ScannerSimNode
from magcath_ros.nodes.slice_follower import SliceFollowerNode
from magcath_ros.nodes.supervisor import SupervisorNode
from magcath_ros.nodes.tracker import TrackerNode

FRAME = "catheter_base"
FIELD = (-3.0, 0.0, 0.0)
SETTLED_WITHIN = 1.5e-3  # m: the tracker's own error on top of the loop's 1 mm
FOLLOWED_WITHIN = 1.0e-3  # m: the 1 mm, with two slices through the target


def _params(**values: Any) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


def _assert_settles(executor, spin_until, feedback, tracker, true_tips, target: np.ndarray, within: float) -> None:
    """Spin until the feedback says settled and the last three true tips since now are within
    ``within`` (m) of ``target``; else fail with the counts, the reason and the true errors."""
    since = len(true_tips)

    def settled() -> bool:
        recent = true_tips[since:][-3:]
        return (feedback.state.status == loop.SETTLED and len(recent) == 3
                and all(np.linalg.norm(_tip(m) - target) < within for m in recent))  # fmt: skip

    assert spin_until(executor, settled, 120.0), (
        feedback.state.counts,
        feedback.state.reason,
        [np.round(1e3 * (_tip(m) - target), 2).tolist() for m in true_tips[since:]],
        tracker.stats,
    )


def _tip(msg: PoseStamped) -> np.ndarray:
    return conversions.pose_arrays(msg)[0][0]


def test_the_loop_settles_on_images_for_two_targets(executor, make_node, spin_until) -> None:
    # 1 Hz: in one process on one executor, rendering, tracking and the inverse of a frame run one after
    # another (about 0.5 s on a loaded 2-core machine); the nodes' own processes run them side by side.
    sim = make_node(
        ScannerSimNode, parameter_overrides=_params(segments=40, frame_rate=1.0, seed=4, images=True, dynamics=False)
    )
    tracker = make_node(TrackerNode)
    make_node(SupervisorNode)
    # stale_after above the latency: one frame period, and the frame's rendering and tracking.
    feedback = make_node(FeedbackNode, parameter_overrides=_params(max_current_rate=0.5, stale_after=2.5))
    probe = make_node("probe")
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    true_tips: list[PoseStamped] = []
    images: list[Image] = []
    plans: list[String] = []
    probe.create_subscription(PoseStamped, "catheter/true_tip", true_tips.append, 100)
    probe.create_subscription(Image, "mri/image", images.append, 10)
    probe.create_subscription(String, "mri/slice_plan", plans.append, slice_parameters.plan_qos())
    assert spin_until(executor, lambda: targets.get_subscription_count() > 0 and feedback.has_field, 10.0)
    assert spin_until(executor, lambda: plans and images, 10.0)
    assert [s.frame_id for s in slice_parameters.plan_from_text(plans[0].data)] == ["coronal"]
    assert images[0].encoding == "32FC1" and images[0].header.frame_id == "coronal"
    # With images on, the simulator's ideal sensor is off: the tracker alone measures the tip.
    publishers = probe.get_publishers_info_by_topic("/catheter/measured_tip")
    assert [p.node_name for p in publishers] == [tracker.get_name()]
    as_built = sim.sim.model
    # Two targets in the coronal plane (axial currents): one coronal slice sees them.
    goals = [as_built.solve(c, FIELD).tip_position for c in ([0.05, 0.0, 0.0, 0.08, 0.0, 0.0],
                                                               [-0.06, 0.0, 0.0, 0.04, 0.0, 0.0])]  # fmt: skip
    for target in goals:
        feedback.controller.planner.inverse.reset()
        targets.publish(conversions.pose_stamped(target, np.eye(3), FRAME, probe.get_clock().now().to_msg()))
        _assert_settles(executor, spin_until, feedback, tracker, true_tips, target, SETTLED_WITHIN)
    assert tracker.stats.tracked > 0 and feedback.stats.measurements >= tracker.stats.tracked - 1


def test_slices_that_lost_the_catheter_find_it_again_at_the_model_nodes_tip(executor, make_node, spin_until) -> None:
    # No current, so the catheter hangs at rest in y = 0; a target 30 mm across the coronal plane moves the
    # slice there, where nothing is tracked, until the follower moves it through the model node's tip.
    sim = make_node(
        ScannerSimNode, parameter_overrides=_params(segments=40, frame_rate=2.0, seed=6, images=True, dynamics=False)
    )
    tracker = make_node(TrackerNode)
    make_node(ModelNode)
    follower = make_node(SliceFollowerNode, parameter_overrides=_params(lost_after=1.0))
    probe = make_node("probe")
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    measured: list[PoseStamped] = []
    probe.create_subscription(PoseStamped, "catheter/measured_tip", measured.append, 10)
    assert spin_until(executor, lambda: targets.get_subscription_count() > 0 and follower.follower is not None, 10.0)
    assert spin_until(executor, lambda: len(measured) > 0, 20.0)  # the slice through the clamp sees the catheter
    rest = _tip(measured[-1])
    targets.publish(conversions.pose_stamped(rest + np.array([0.0, 0.03, -0.01]), np.eye(3), FRAME,
                                             probe.get_clock().now().to_msg()))  # fmt: skip
    assert spin_until(executor, lambda: sim.plan_changes == 1, 10.0)
    assert sim.imager.plan[0].origin[1] == pytest.approx(rest[1] + 0.03)
    untracked = tracker.stats.untracked
    assert spin_until(executor, lambda: sim.plan_changes == 2, 20.0), (tracker.stats, follower.follower.mode)
    assert follower.follower.mode is FollowMode.SEARCHING and tracker.stats.untracked > untracked
    assert sim.imager.plan[0].origin[1] == pytest.approx(rest[1], abs=1e-4)  # through the model's rest tip
    found = len(measured)
    assert spin_until(executor, lambda: len(measured) > found, 20.0)
    assert np.linalg.norm(_tip(measured[-1]) - rest) < 1e-3


@pytest.mark.slow  # wall-clock heavy: .ci/run must stay under 8 min (python -m pytest -m slow)
def test_the_loop_settles_out_of_the_planned_slices_with_the_slices_following_the_targets(
    executor, make_node, spin_until
) -> None:
    # Coronal and sagittal slices through the clamp; the targets are 5-8 mm out of the coronal plane
    # (outside its 5 mm slab) and 30-50 mm from the sagittal one: the follower moves both through them.
    plan = slice_parameters.slice_overrides((CORONAL, SAGITTAL))
    sim = make_node(ScannerSimNode, parameter_overrides=[
        *_params(segments=40, frame_rate=1.0, seed=5, images=True, dynamics=False), *plan])  # fmt: skip
    tracker = make_node(TrackerNode, parameter_overrides=plan)
    follower = make_node(SliceFollowerNode)
    make_node(SupervisorNode)
    feedback = make_node(FeedbackNode, parameter_overrides=_params(max_current_rate=0.5, stale_after=2.5))
    probe = make_node("probe")
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    true_tips: list[PoseStamped] = []
    probe.create_subscription(PoseStamped, "catheter/true_tip", true_tips.append, 100)

    def ready() -> bool:  # the feedback and the follower hear the targets; the follower has the plan
        return targets.get_subscription_count() >= 2 and feedback.has_field and follower.follower is not None

    assert spin_until(executor, ready, 10.0)
    as_built = sim.sim.model
    goals = [as_built.solve(c, FIELD).tip_position for c in ([0.05, 0.0, 0.12, 0.08, 0.0, 0.10],
                                                               [0.03, 0.0, -0.15, 0.05, 0.0, -0.12])]  # fmt: skip
    for k, target in enumerate(goals, start=1):
        feedback.controller.planner.inverse.reset()
        targets.publish(conversions.pose_stamped(target, np.eye(3), FRAME, probe.get_clock().now().to_msg()))
        assert spin_until(executor, lambda k=k: sim.plan_changes == k, 10.0)
        coronal, sagittal = (sim.imager.plan[0], sim.imager.plan[1])
        assert coronal.origin[1] == pytest.approx(target[1]) and sagittal.origin[0] == pytest.approx(target[0])
        _assert_settles(executor, spin_until, feedback, tracker, true_tips, target, FOLLOWED_WITHIN)
    assert sorted(tracker.slices) == ["coronal", "sagittal"] and tracker.slices["coronal"] == sim.imager.plan[0]
