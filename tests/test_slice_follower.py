"""The slice follower: its policy (control/slice_follower.py), the plan it moves in the simulated
scanner's images (control/scanner_images.py) and its node (nodes/slice_follower.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from std_msgs.msg import String

from magcath_ros.control.scanner import ScannerConfig, ScannerSim
from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages, TrackedScanner
from magcath_ros.control.slice_follower import FollowMode, SliceFollower, slice_through
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.imaging.tracker import Tracker
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.common import latched_qos
from magcath_ros.nodes.slice_follower import PARAMETERS, SliceFollowerNode

ROOT = Path(__file__).resolve().parents[1]
FRAME = "catheter_base"


def _distance(plane, point) -> float:
    return float(np.dot(np.asarray(point) - np.asarray(plane.origin), plane.normal))


def test_each_slice_moves_along_its_normal_through_the_target_and_keeps_the_rest():
    target = np.array([0.05, -0.012, 0.11])
    follower = SliceFollower((CORONAL, SAGITTAL))
    coronal, sagittal = follower.on_target(target, 0.0)
    assert _distance(coronal, target) == pytest.approx(0.0, abs=1e-12)
    assert _distance(sagittal, target) == pytest.approx(0.0, abs=1e-12)
    assert coronal.origin[1] == pytest.approx(-0.012) and sagittal.origin[0] == pytest.approx(0.05)
    for moved, planned in ((coronal, CORONAL), (sagittal, SAGITTAL)):
        # Only along the normal: the in-plane field of view, the directions, pixels and thickness are kept.
        shift = np.asarray(moved.origin) - np.asarray(planned.origin)
        assert np.allclose(np.cross(shift, planned.normal), 0.0, atol=1e-15)
        assert (moved.row_direction, moved.column_direction) == (planned.row_direction, planned.column_direction)
        assert (moved.pixel_spacing, moved.thickness) == (planned.pixel_spacing, planned.thickness)
    assert follower.plan == (coronal, sagittal)
    assert follower.on_target(target + np.array([0.0, 0.0, 0.02]), 0.1) is None  # along both planes: no change
    assert follower.on_target(target + np.array([0.0, 0.5e-3, 0.0]), 0.2)[0].origin[1] == pytest.approx(-0.0115)
    assert slice_through(CORONAL, (0.0, 0.0, 0.0)) == CORONAL
    with pytest.raises(ValueError, match="3 finite numbers"):
        follower.on_target([0.0, np.nan, 0.0], 0.3)


def test_a_lost_catheter_is_searched_for_at_the_models_tip_and_the_plan_returns_once_it_is_found():
    target = np.array([0.05, -0.012, 0.11])
    rest = np.array([0.0, 0.0, 0.16])
    follower = SliceFollower((CORONAL, SAGITTAL), lost_after=1.0)
    assert not follower.lost(10.0)  # the clock starts at the first call
    assert not follower.lost(10.9) and follower.lost(11.0)
    through_target = follower.on_target(target, 20.0)
    assert follower.mode is FollowMode.TARGET and follower.target_plan() == through_target
    assert not follower.lost(20.9)  # the tip has its time to get there
    assert follower.on_tracked(target, 20.6) is None  # tracked, and the plan holds
    assert not follower.lost(21.5) and follower.lost(21.6)
    coronal, sagittal = follower.search(rest, 21.6)
    assert follower.mode is FollowMode.SEARCHING
    assert _distance(coronal, rest) == pytest.approx(0.0, abs=1e-12) and _distance(sagittal, rest) == pytest.approx(0.0)
    assert follower.search(rest, 22.6) is None  # through it already: no change, still searching
    assert follower.mode is FollowMode.SEARCHING and not follower.lost(23.5)
    # Found, but outside the target's slabs (12 mm from its coronal plane): the search plan holds.
    assert follower.on_tracked(rest, 23.6) is None and follower.mode is FollowMode.SEARCHING
    half = CORONAL.thickness / 2.0
    assert follower.on_tracked(target + np.array([0.0, 1.01 * half, 0.0]), 24.0) is None
    # Inside every slab of the plan through the target: back there.
    assert follower.on_tracked(target + np.array([0.001, 0.99 * half, 0.0]), 24.2) == through_target
    assert follower.mode is FollowMode.TARGET and follower.plan == through_target
    # The scanner's plan changed by another hand (the sagittal slice dropped) while searching: the
    # mode and the target are kept, and the return goes through the target in the plan as it stands.
    follower.search(rest, 30.0)
    follower.on_plan((CORONAL,))
    assert follower.mode is FollowMode.SEARCHING
    (back,) = follower.on_tracked(target, 30.2)
    assert _distance(back, target) == pytest.approx(0.0, abs=1e-12) and follower.plan == (back,)
    with pytest.raises(ValueError, match="lost_after must be > 0 s"):
        SliceFollower((CORONAL,), lost_after=0.0)
    with pytest.raises(ValueError, match="predicted tip must be 3 finite numbers"):
        follower.search([0.0, np.inf, 0.1], 30.0)


def test_the_images_are_of_the_plan_in_force_when_they_were_acquired(as_built_30):
    sim = ScannerSim(as_built_30, ScannerConfig(frame_rate=10.0, latency_frames=1))
    imager = ScannerImages(as_built_30, ImagingConfig(seed=2))
    scanner = TrackedScanner(sim, imager, Tracker(as_built_30, (CORONAL,)), SliceFollower((CORONAL,)))
    far = np.array([0.0, 0.03, 0.15])  # the rest shape hangs at y = 0, 30 mm from a coronal slice through far
    scanner.set_target(far, 0.25)  # between the images of 0.2 s and 0.3 s
    assert imager.plan_at(0.2) == (CORONAL,) and imager.plan_at(0.3)[0].origin[1] == pytest.approx(0.03)
    frames = [f for f in sim.advance(0.45)]
    dark = {f.image_time: float(imager.images(f)["coronal"].min()) for f in frames}
    assert all(dark[t] < 0.5 for t in dark if t < 0.25)  # the tube displaces the water in the slab
    assert all(dark[t] > 0.5 for t in dark if t > 0.25)  # the moved slab holds water only
    with pytest.raises(ValueError, match="before the last plan"):
        imager.replan((CORONAL,), 0.1)


def test_the_tracked_scanner_tracks_each_image_in_its_plan(as_built_30):
    sim = ScannerSim(as_built_30, ScannerConfig(frame_rate=10.0, latency_frames=1))
    tracker = Tracker(as_built_30, (CORONAL,))
    scanner = TrackedScanner(sim, ScannerImages(as_built_30, ImagingConfig(seed=2)), tracker, SliceFollower((CORONAL,)))
    assert len(scanner.advance(0.2)) == 2  # the rest shape, tracked in the planned slice
    scanner.set_target(np.array([0.0, 0.03, 0.15]), 0.25)
    delivered = scanner.advance(0.55)
    assert [f.image_time for f in delivered] == pytest.approx([0.2])  # taken before the target: tracked
    assert tracker.slices["coronal"].origin[1] == pytest.approx(0.03)  # joined for the images after it
    assert sum(n for reason, n in scanner.untracked.items() if reason.startswith("nothing found")) == 2  # 0.3, 0.4 s


def test_the_tracked_scanner_finds_a_catheter_the_slices_lost_at_the_models_tip(as_built_30):
    sim = ScannerSim(as_built_30, ScannerConfig(frame_rate=10.0, latency_frames=1))
    follower = SliceFollower((CORONAL,), lost_after=0.5)
    scanner = TrackedScanner(sim, ScannerImages(as_built_30, ImagingConfig(seed=2)), Tracker(as_built_30, (CORONAL,)),
                             follower)  # fmt: skip
    scanner.set_target(np.array([0.0, 0.03, 0.15]), 0.05)  # no current: the catheter stays at rest, 30 mm away
    delivered = [f for t in np.arange(0.1, 1.5001, 0.1) for f in scanner.advance(t)]  # as the loop steps it
    lost = sum(n for reason, n in scanner.untracked.items() if reason.startswith("nothing found"))
    assert follower.mode is FollowMode.SEARCHING
    assert follower.plan[0].origin[1] == pytest.approx(0.0, abs=1e-6)  # through the model's rest tip
    assert lost == 5  # the images of 0.1-0.5 s; the one delivered at 0.6 s, 0.55 s after the target, starts the search
    assert [f.image_time for f in delivered] == pytest.approx([0.0, *np.arange(0.6, 1.41, 0.1)])  # then every one
    assert np.linalg.norm(delivered[-1].measured_tip - delivered[-1].true_tip) < 1e-3


def test_the_follower_node_requests_the_plan_through_each_target(executor, make_node, spin_until):
    follower = make_node(SliceFollowerNode)
    probe = make_node("probe")
    plan = probe.create_publisher(String, "mri/slice_plan", slice_parameters.plan_qos())
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    requests: list[String] = []
    probe.create_subscription(String, "mri/slice_plan_request", requests.append, 10)
    assert spin_until(executor, lambda: targets.get_subscription_count() > 0 and plan.get_subscription_count(), 5)
    stamp = probe.get_clock().now().to_msg()
    targets.publish(conversions.pose_stamped(np.array([0.02, 0.01, 0.1]), np.eye(3), FRAME, stamp))
    assert spin_until(executor, lambda: follower._held is not None, 5.0)  # before any plan: held
    assert not requests
    plan.publish(slice_parameters.plan_message((CORONAL, SAGITTAL)))
    assert spin_until(executor, lambda: len(requests) == 1, 5.0)
    coronal, sagittal = slice_parameters.plan_from_text(requests[0].data)
    assert coronal.origin[1] == pytest.approx(0.01) and sagittal.origin[0] == pytest.approx(0.02)
    targets.publish(conversions.pose_stamped(np.array([0.02, 0.01, 0.1]), np.eye(3), "elsewhere", stamp))
    targets.publish(conversions.pose_stamped(np.array([-0.03, 0.01, 0.1]), np.eye(3), FRAME, stamp))
    assert spin_until(executor, lambda: len(requests) == 2, 5.0)
    coronal, sagittal = slice_parameters.plan_from_text(requests[1].data)  # the frame 'elsewhere' refused
    assert coronal.origin[1] == pytest.approx(0.01) and sagittal.origin[0] == pytest.approx(-0.03)
    assert follower.requests == 2


def test_the_follower_node_searches_at_the_models_tip_and_returns_to_the_target(executor, make_node, spin_until):
    follower = make_node(SliceFollowerNode, parameter_overrides=[Parameter("lost_after", value=0.3)])
    probe = make_node("probe")
    plan = probe.create_publisher(String, "mri/slice_plan", slice_parameters.plan_qos())
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    predicted = probe.create_publisher(PoseStamped, "catheter/tip", 10)
    measured = probe.create_publisher(PoseStamped, "catheter/measured_tip", 10)
    requests: list[String] = []
    probe.create_subscription(String, "mri/slice_plan_request", requests.append, 10)
    reports: list[DiagnosticArray] = []
    probe.create_subscription(DiagnosticArray, "diagnostics", reports.append, 10)
    publishers = (plan, targets, predicted, measured)
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in publishers), 5)
    plan.publish(slice_parameters.plan_message((CORONAL, SAGITTAL)))
    assert spin_until(executor, lambda: follower.follower is not None, 5.0)
    stamp = probe.get_clock().now().to_msg()
    target, rest = np.array([0.02, 0.01, 0.1]), np.array([0.0, 0.0, 0.16])
    predicted.publish(conversions.pose_stamped(rest, np.eye(3), FRAME, stamp))
    targets.publish(conversions.pose_stamped(target, np.eye(3), FRAME, stamp))
    # No tracked tip: after lost_after the slices go through the model's tip.
    assert spin_until(executor, lambda: len(requests) == 2, 5.0)
    coronal, sagittal = slice_parameters.plan_from_text(requests[1].data)
    assert coronal.origin[1] == pytest.approx(0.0) and sagittal.origin[0] == pytest.approx(0.0)
    assert follower.follower.mode is FollowMode.SEARCHING
    assert spin_until(executor, lambda: len(reports) == 2, 5.0)
    (through_target,), (searching,) = (r.status for r in reports)
    assert through_target.level == DiagnosticStatus.OK and searching.level == DiagnosticStatus.WARN
    assert "no tracked tip on /catheter/measured_tip for 0.3 s" in searching.message
    assert {v.key: v.value for v in searching.values}["mode"] == FollowMode.SEARCHING.value
    measured.publish(conversions.pose_stamped(target + np.array([0.0, 0.001, 0.0]), np.eye(3), FRAME, stamp))
    assert spin_until(executor, lambda: len(requests) == 3, 5.0)
    assert slice_parameters.plan_from_text(requests[2].data) == slice_parameters.plan_from_text(requests[0].data)
    assert follower.follower.mode is FollowMode.TARGET


def test_the_follower_params_file_lists_the_declared_parameters_and_loads(make_node):
    params = yaml.safe_load((ROOT / "msg_config" / "slice_follower.yaml").read_text())["slice_follower"][
        "ros__parameters"
    ]
    assert params == {name: default for name, default, *_ in PARAMETERS}
    node = make_node(SliceFollowerNode, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    assert node.requests == 0
    with pytest.raises(ValueError, match="tolerance must be >= 0 m"):
        make_node(SliceFollowerNode, parameter_overrides=[Parameter("tolerance", value=-1.0)])
    with pytest.raises(ValueError, match="lost_after must be >= 0 s"):
        make_node(SliceFollowerNode, parameter_overrides=[Parameter("lost_after", value=-1.0)])


@pytest.fixture(scope="module")
def as_built_30() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 30)
