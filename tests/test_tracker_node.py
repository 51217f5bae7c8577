"""The catheter tracker node in-process: images in, the tracked tip out, or a WARN and nothing.

mri/image + coil_currents + magnetic_field (+ mri/slice_plan) -> catheter_tracker ->
catheter/measured_tip, catheter/measured_path, catheter/measured_tip_cov, diagnostics.
The images are the simulator's renderer's (magcath_ros.control.scanner_images).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, JointState, MagneticField
from std_msgs.msg import String

from magcath_ros.control.scanner_images import ImagingConfig, ScannerImages
from magcath_ros.imaging.slices import CORONAL, SAGITTAL
from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.images import image_msg
from magcath_ros.nodes.tracker import DIAGNOSTIC_NAME, NODE_NAME, PARAMETERS, TrackerNode

ROOT = Path(__file__).resolve().parents[1]
FRAME = "catheter_base"
FIELD = (-3.0, 0.0, 0.0)
CURRENTS = np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.0])  # A: both axial coils at half their limit


@pytest.fixture(scope="module")
def as_built() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype_as_built.yaml"), 40)


class Probe:
    """The scanner's side (images, currents, field, plan) and everything the tracker says."""

    def __init__(self, make_node: Callable[..., Any]) -> None:
        node = make_node("probe")
        self.node = node
        self.images = node.create_publisher(Image, "mri/image", 10)
        self.currents = node.create_publisher(JointState, "coil_currents", 10)
        self.field = node.create_publisher(MagneticField, "magnetic_field", 10)
        self.plan = node.create_publisher(String, "mri/slice_plan", slice_parameters.plan_qos())
        self.tips: list[PoseStamped] = []
        self.paths: list[PathMsg] = []
        self.covariances: list[PoseWithCovarianceStamped] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.logs: list[Log] = []
        node.create_subscription(PoseStamped, "catheter/measured_tip", self.tips.append, 10)
        node.create_subscription(PathMsg, "catheter/measured_path", self.paths.append, 10)
        node.create_subscription(PoseWithCovarianceStamped, "catheter/measured_tip_cov", self.covariances.append, 10)
        node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 100)
        node.create_subscription(Log, "/rosout", self.logs.append, QoSProfile(depth=100))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(s for s in msg.status if s.name == DIAGNOSTIC_NAME)

    def send_inputs(self, currents: np.ndarray, stamp_ns: int) -> None:
        field = MagneticField()
        field.header.frame_id = FRAME
        field.magnetic_field.x, field.magnetic_field.y, field.magnetic_field.z = FIELD
        self.field.publish(field)
        joint = JointState(name=["proximal_axial", "proximal_side_x", "proximal_side_y", "distal_axial",
                                 "distal_side_x", "distal_side_y"], effort=[float(c) for c in currents])  # fmt: skip
        joint.header.stamp = conversions.time_msg(stamp_ns)
        self.currents.publish(joint)

    def warnings(self) -> list[str]:
        return [m.msg for m in self.logs if m.name == NODE_NAME and m.level == Log.WARN]


def _ready(executor, spin_until, tracker: TrackerNode, probe: Probe) -> None:
    assert spin_until(executor, lambda: probe.images.get_subscription_count() > 0
                      and probe.field.get_subscription_count() > 0
                      and tracker.tip_publisher.get_subscription_count() > 0, 10.0)  # fmt: skip


def _rendered(as_built: DeflectionModel, currents: np.ndarray, slices=(CORONAL,), index: int = 0):
    solution = as_built.solve(currents, FIELD)
    assert solution.converged
    return solution, ScannerImages(as_built, ImagingConfig(slices=tuple(slices), seed=5)).images_of(solution, index)


def _position(msg: Any) -> np.ndarray:
    p = msg.pose.position if isinstance(msg, PoseStamped) else msg.pose.pose.position
    return np.array([p.x, p.y, p.z])


def test_a_rendered_image_gives_the_tip_stamped_with_the_image_time(executor, make_node, spin_until, as_built):
    tracker = make_node(TrackerNode)
    probe = Probe(make_node)
    _ready(executor, spin_until, tracker, probe)
    stamp_ns = 1_700_000_000_123_456_789
    probe.send_inputs(CURRENTS, stamp_ns - 10**9)  # delivered a second before the image
    assert spin_until(executor, lambda: tracker._field is not None, 5.0)
    solution, images = _rendered(as_built, CURRENTS)
    probe.images.publish(image_msg(images["coronal"], "coronal", conversions.time_msg(stamp_ns)))
    assert spin_until(executor, lambda: probe.tips and probe.paths and probe.covariances, 20.0), probe.diagnostics
    tip, cov = probe.tips[0], probe.covariances[0]
    assert conversions.stamp_ns(tip.header.stamp) == stamp_ns and tip.header.frame_id == FRAME
    assert conversions.stamp_ns(probe.paths[0].header.stamp) == stamp_ns
    error = _position(tip) - solution.tip_position
    assert np.hypot(error[0], error[2]) < 1.0e-3, error  # in the coronal plane (x-z)
    covariance = np.array(cov.pose.covariance).reshape(6, 6)
    assert np.allclose(_position(cov), _position(tip))
    assert np.all(np.linalg.eigvalsh(covariance[:3, :3]) > 0.0)
    assert covariance[1, 1] > max(covariance[0, 0], covariance[2, 2])  # one coronal slice: y is the least known
    path = conversions.pose_arrays(probe.paths[0])[0]
    assert len(path) >= 2 and np.allclose(path[0], 0.0, atol=2e-3)  # from the clamp
    assert spin_until(executor, lambda: probe.diagnostics, 5.0)
    ok = probe.diagnostics[-1]
    assert ok.level == DiagnosticStatus.OK
    assert {kv.key for kv in ok.values} >= {"features", "residual", "confidence"}
    assert tracker.stats.tracked == 1 and not probe.warnings()


def test_an_image_of_a_slice_not_in_the_plan_is_rejected(executor, make_node, spin_until, as_built):
    tracker = make_node(TrackerNode)
    probe = Probe(make_node)
    _ready(executor, spin_until, tracker, probe)
    probe.send_inputs(CURRENTS, 0)
    assert spin_until(executor, lambda: tracker._field is not None, 5.0)
    _, images = _rendered(as_built, CURRENTS, (CORONAL, SAGITTAL))
    probe.images.publish(image_msg(images["sagittal"], "sagittal", conversions.time_msg(10**9)))
    assert spin_until(executor, lambda: tracker.stats.rejected == 1 and probe.warnings(), 10.0)
    assert "'sagittal' is no slice of the plan ['coronal']" in probe.warnings()[0]
    assert spin_until(executor, lambda: probe.diagnostics, 5.0)
    assert probe.diagnostics[-1].level == DiagnosticStatus.WARN and "sagittal" in probe.diagnostics[-1].message
    assert not probe.tips
    # Once the scanner's plan holds the slice, it joins the plan: the acquisition of both is tracked.
    probe.plan.publish(slice_parameters.plan_message((SAGITTAL,)))
    assert spin_until(executor, lambda: sorted(tracker.slices) == ["coronal", "sagittal"], 5.0)
    for frame_id in ("sagittal", "coronal"):
        probe.images.publish(image_msg(images[frame_id], frame_id, conversions.time_msg(2 * 10**9)))
    assert spin_until(executor, lambda: probe.tips, 20.0), probe.diagnostics[-1]
    assert tracker.stats.rejected == 1 and tracker.stats.tracked == 1


def test_noise_alone_gives_no_measurement_and_a_warning(executor, make_node, spin_until):
    tracker = make_node(TrackerNode)
    probe = Probe(make_node)
    _ready(executor, spin_until, tracker, probe)
    probe.send_inputs(CURRENTS, 0)
    assert spin_until(executor, lambda: tracker._field is not None, 5.0)
    rng = np.random.default_rng(7)
    sigma = 1.0 / ImagingConfig().snr
    noise = np.abs(rng.normal(0.0, sigma, (128, 128)) + 1j * rng.normal(0.0, sigma, (128, 128)))  # Rician, no water
    for k in range(2):
        probe.images.publish(image_msg(noise, "coronal", conversions.time_msg((k + 1) * 10**9)))
    assert spin_until(executor, lambda: tracker.stats.untracked == 2, 20.0), tracker.stats
    assert spin_until(executor, lambda: len(probe.diagnostics) >= 2 and probe.warnings(), 5.0)
    assert all(s.level == DiagnosticStatus.WARN and "could not track" in s.message for s in probe.diagnostics)
    assert len(probe.warnings()) == 1, probe.warnings()  # once per kind within the throttle period
    assert "no measurement" in probe.warnings()[0]
    assert not probe.tips and not probe.paths and not probe.covariances


def test_two_slices_of_one_acquisition_are_tracked_together(executor, make_node, spin_until, as_built):
    plan = (CORONAL, SAGITTAL)
    tracker = make_node(TrackerNode, parameter_overrides=slice_parameters.slice_overrides(plan))
    probe = Probe(make_node)
    _ready(executor, spin_until, tracker, probe)
    currents = np.array([0.1, 0.0, 0.05, 0.1, 0.05, 0.0])  # out of the coronal plane too
    probe.send_inputs(currents, 0)
    assert spin_until(executor, lambda: tracker._field is not None, 5.0)
    solution, images = _rendered(as_built, currents, plan)
    stamp = conversions.time_msg(10**9)
    probe.images.publish(image_msg(images["coronal"], "coronal", stamp))
    assert not spin_until(executor, lambda: tracker.stats.tracked > 0, 0.5)  # waits for the second slice
    probe.images.publish(image_msg(images["sagittal"], "sagittal", stamp))
    assert spin_until(executor, lambda: probe.covariances, 20.0), probe.diagnostics
    error = _position(probe.tips[0]) - solution.tip_position
    assert np.linalg.norm(error) < 1.5e-3, error
    assert tracker.stats.tracked == 1


def test_the_params_file_lists_the_declared_parameters_and_loads(make_node):
    data = yaml.safe_load((ROOT / "msg_config" / "tracker_node.yaml").read_text())
    params = data[NODE_NAME]["ros__parameters"]
    assert set(params) == {name for name, *_ in PARAMETERS}
    for name, default, *_ in PARAMETERS:
        if name != slice_parameters.SLICES:
            assert params[name] == default, name
    assert [s["frame_id"] for s in params["slices"]] == [CORONAL.frame_id]
    plan = slice_parameters.slices_from_mappings(params["slices"])
    assert np.allclose(plan[0].origin, CORONAL.origin, atol=1e-9) and plan[0].pixel_spacing == CORONAL.pixel_spacing


def test_a_bad_slice_parameter_is_named(make_node):
    overrides = [Parameter("slices", value=["coronal", "sagittal"])]
    with pytest.raises(ValueError, match=r"slices\.sagittal\.origin is not given"):
        make_node(TrackerNode, parameter_overrides=overrides)


def test_void_pattern_reaches_the_tracker(make_node):
    assert not make_node(TrackerNode).tracker.settings.void_pattern
    tracker = make_node(TrackerNode, parameter_overrides=[Parameter("void_pattern", value=True)])
    assert tracker.tracker.settings.void_pattern
