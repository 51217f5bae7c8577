"""Node ``catheter_tracker``: the catheter found in the MR images, its tip and centreline measured.

Adapts :class:`magcath_ros.imaging.tracker.Tracker` (the coils' signal voids and the
dark tube, fitted by the model with the delivered currents) to ROS topics; no tracking
logic here. Any scanner that publishes ``mri/image`` with its slice plan plugs in.

Subscribes (reliable, volatile, keep-last ``qos_depth``, as the package's other sensor
topics):
    ``mri/image`` (sensor_msgs/Image, ``32FC1``): magnitude images, ``header.frame_id``
    = a slice of the plan, ``header.stamp`` = the acquisition time. The images of one
    acquisition (one stamp) are tracked together once every planned slice has arrived,
    or with those that did once an image of a later stamp arrives.
    ``coil_currents`` (sensor_msgs/JointState, ``effort`` = A): the delivered currents;
    an image is tracked with the currents last received at or before its stamp.
    ``magnetic_field`` (sensor_msgs/MagneticField): the field (T) in the base frame.
    ``mri/slice_plan`` (std_msgs/String, reliable, transient-local, depth 1): the
    scanner's plan (:mod:`.slice_parameters`); a slice received there replaces the
    ``slices`` parameter's slice of the same frame_id, or joins the plan: at once, or,
    for a plan moved during the run (its ``from_ns``), for the acquisitions stamped from
    then on (those taken before keep the plan they were taken in).

Publishes, stamped with the image time, in the base frame, for each tracked acquisition:
    ``catheter/measured_tip`` (geometry_msgs/PoseStamped): the tip (m); orientation not
    tracked: identity.
    ``catheter/measured_path`` (nav_msgs/Path): the centreline (m), clamp to tip.
    ``catheter/measured_tip_cov`` (geometry_msgs/PoseWithCovarianceStamped): the tip
    with its covariance (m^2; with one slice the out-of-plane variance is large); the
    orientation's variance is :data:`UNKNOWN_VARIANCE` (not measured).
    ``diagnostics`` (diagnostic_msgs/DiagnosticArray), per acquisition: OK with the
    features found, the fit's residual and confidence; WARN for an image that could not
    be tracked (and why) or was rejected.

An acquisition the tracker cannot track gets a WARN (throttled per kind, like the
other nodes) and no output: the node never publishes a guess as a measurement. An
image whose frame_id is no slice of the plan, of another encoding, before any field or
with a stamp older than the last one tracked is rejected with a WARN.

Run with ``magcath tracker``, ``tracker`` or ``python -m magcath_ros.nodes.tracker``,
parameters from ``--ros-args --params-file msg_config/tracker_node.yaml``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState, MagneticField
from std_msgs.msg import String

from magcath_ros.control.acquisitions import Acquisition, Acquisitions
from magcath_ros.imaging.slices import Slice
from magcath_ros.imaging.tracker import Tracker, TrackerSettings, TrackResult
from magcath_ros.names import TRACKER_NODE
from magcath_ros.nodes import conversions, slice_parameters
from magcath_ros.nodes.common import (
    MODEL_PARAMETERS,
    ParameterSpec,
    ReasonThrottle,
    declare_read_only,
    input_qos,
    load_model,
    node_help,
    reason_of,
)
from magcath_ros.nodes.images import image_array
from magcath_ros.nodes.process import console_main

NODE_NAME = TRACKER_NODE
DIAGNOSTIC_NAME = "catheter_tracker: the catheter in the MR images"
#: rad^2: the variance given to the orientation, which is not measured.
UNKNOWN_VARIANCE = 1e6

_BOOL, _DOUBLE, _INTEGER, _STRING = (
    ParameterType.PARAMETER_BOOL,
    ParameterType.PARAMETER_DOUBLE,
    ParameterType.PARAMETER_INTEGER,
    ParameterType.PARAMETER_STRING,
)

#: The tracker's parameters (read-only): the shared model parameters, the slice plan, its topics.
PARAMETERS: tuple[ParameterSpec, ...] = (
    *MODEL_PARAMETERS,
    slice_parameters.SLICES_SPEC,
    ("max_iterations", 200, "Newton iterations allowed per forward solve of the tracker's fit", _INTEGER),
    ("void_pattern", False, "fit the voids' pixels too: with one slice the tip across the plane (several times "
     "the time a fit takes without; docs/imaging.md)", _BOOL),
    ("image_topic", "mri/image", "input sensor_msgs/Image (32FC1): frame_id = slice, stamp = acquisition", _STRING),
    ("currents_topic", "coil_currents", "input sensor_msgs/JointState: the delivered currents (A)", _STRING),
    ("slice_plan_topic", "mri/slice_plan", "input std_msgs/String: the scanner's slice plan (JSON)", _STRING),
    ("measured_tip_topic", "catheter/measured_tip", "output geometry_msgs/PoseStamped: the tracked tip (m)",
     _STRING),
    ("measured_path_topic", "catheter/measured_path", "output nav_msgs/Path: the tracked centreline (m)", _STRING),
    ("measured_tip_cov_topic", "catheter/measured_tip_cov",
     "output geometry_msgs/PoseWithCovarianceStamped: the tracked tip and its covariance (m^2)", _STRING),
)  # fmt: skip


@dataclass
class TrackerStats:
    """Counters of the node's work (tests and benchmarks read them)."""

    images: int = 0  # images received
    rejected: int = 0  # images rejected before tracking (unknown slice, encoding, no field, late)
    tracked: int = 0  # acquisitions tracked and published
    untracked: int = 0  # acquisitions the tracker could not track


class TrackerNode(Node):
    """Adapts :class:`magcath_ros.imaging.tracker.Tracker` to ROS topics (module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self._value
        self._base_frame = str(value("base_frame"))
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))
        self.model = load_model(self, int(value("max_iterations")))
        settings = TrackerSettings(void_pattern=bool(value("void_pattern")))
        self.tracker = Tracker(self.model, slice_parameters.declare_slices(self), settings)
        self.stats = TrackerStats()
        self.last_result: TrackResult | None = None
        self.acquisitions = Acquisitions(len(self.model.coil_names), self.tracker.slices.values())
        self._field: np.ndarray | None = None
        qos = input_qos(int(value("qos_depth")))
        self.tip_publisher = self.create_publisher(PoseStamped, value("measured_tip_topic"), qos)
        self.path_publisher = self.create_publisher(PathMsg, value("measured_path_topic"), qos)
        self.cov_publisher = self.create_publisher(PoseWithCovarianceStamped, value("measured_tip_cov_topic"), qos)
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, value("diagnostics_topic"), qos)
        self._image_sub = self.create_subscription(Image, value("image_topic"), self._on_image, qos)
        self._currents_sub = self.create_subscription(JointState, value("currents_topic"), self._on_currents, qos)
        self._field_sub = self.create_subscription(MagneticField, value("field_topic"), self._on_field, qos)
        self._plan_sub = self.create_subscription(String, value("slice_plan_topic"), self._on_plan,
                                                  slice_parameters.plan_qos())  # fmt: skip
        self.get_logger().info(
            f"tracking {len(self.model.coil_names)} coils, N={self.model.segments}, catheter "
            f"{self.model.catheter.source}, in slices {sorted(self.tracker.slices)} on {self._image_sub.topic_name}"
            + (", fitting the voids' pixels (void_pattern)" if settings.void_pattern else "")
        )

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    # -- inputs

    @property
    def slices(self) -> dict[str, Slice]:
        """The slices to track in (frame_id -> slice): the ``slices`` parameter's and those
        received, the latest announced."""
        return self.acquisitions.latest_plan

    def _on_plan(self, msg: String) -> None:
        try:
            received, from_ns = slice_parameters.plan_update_from_text(msg.data)
            self.acquisitions.add_plan(received, from_ns)
        except ValueError as exc:
            self._warn("plan", reason_of(exc), f"rejected the slice plan on {self._plan_sub.topic_name}: {exc}")
            return
        since = "" if from_ns is None else f" from the acquisition of {from_ns} ns on"
        self.get_logger().info(f"slice plan from {self._plan_sub.topic_name}: tracking in {sorted(self.slices)}{since}")

    def _on_currents(self, msg: JointState) -> None:
        try:
            update = conversions.currents_update(msg, self.model.coil_names)
        except ValueError as exc:
            self._warn("currents", reason_of(exc), f"rejected currents on {self._currents_sub.topic_name}: {exc}")
            return
        by_index = {self.model.coil_names.index(name): current for name, current in update.items()}
        self.acquisitions.deliver(conversions.stamp_ns(msg.header.stamp), by_index)

    def _on_field(self, msg: MagneticField) -> None:
        try:
            self._field = conversions.field_vector(msg, self._base_frame)
        except ValueError as exc:
            self._warn("field", reason_of(exc), f"rejected the field on {self._field_sub.topic_name}: {exc}")

    def _on_image(self, msg: Image) -> None:
        self.stats.images += 1
        frame_id, stamp = msg.header.frame_id, conversions.stamp_ns(msg.header.stamp)
        try:
            if self._field is None:
                raise ValueError(f"no field yet on {self._field_sub.topic_name}")
            done = self.acquisitions.add_image(frame_id, stamp, image_array(msg))
        except ValueError as exc:
            self.stats.rejected += 1
            message = f"rejected an image on {self._image_sub.topic_name}: {exc}; no measurement"
            self._warn("image", reason_of(exc), message)
            self._publish_diagnostics(DiagnosticStatus.WARN, message, msg.header.stamp, None)
            return
        for acquisition in done:
            self._track(acquisition)

    # -- tracking and output

    def _track(self, acquisition: Acquisition) -> None:
        images = acquisition.images
        stamp = conversions.time_msg(acquisition.stamp_ns)
        assert self._field is not None  # images are taken only once a field has arrived
        if acquisition.slices != self.tracker.slices:
            self.tracker.join_plan(acquisition.slices.values())  # the plan it was taken in
        result = self.tracker.track(images, acquisition.currents, self._field)
        self.last_result = result
        finite = result.ok and all(
            np.all(np.isfinite(np.asarray(a))) for a in (result.tip, result.tip_covariance, result.path)
        )
        if not finite:
            self.stats.untracked += 1
            reason = result.reason if not result.ok else "the tracker returned non-finite values"
            message = f"could not track the catheter in {sorted(images)}: {reason}; no measurement"
            self._warn("untracked", reason_of(reason), message)
            self._publish_diagnostics(DiagnosticStatus.WARN, message, stamp, result)
            return
        identity = np.eye(3)
        tip = np.asarray(result.tip, dtype=float)
        path = np.asarray(result.path, dtype=float).reshape(-1, 3)
        self.tip_publisher.publish(conversions.pose_stamped(tip, identity, self._base_frame, stamp))
        self.path_publisher.publish(
            conversions.path(path, np.broadcast_to(identity, (len(path), 3, 3)), self._base_frame, stamp)
        )
        self.cov_publisher.publish(pose_with_covariance(tip, np.asarray(result.tip_covariance), self._base_frame,
                                                         stamp))  # fmt: skip
        self.stats.tracked += 1
        self._publish_diagnostics(DiagnosticStatus.OK, f"tracked in {sorted(images)}", stamp, result)

    def _warn(self, kind: str, reason: str, message: str) -> None:
        """A warning, at most one per ``warn_throttle_period`` of each kind and reason."""
        if self._warn_throttle.due(kind, reason):
            self.get_logger().warning(message)

    def _publish_diagnostics(self, level: bytes, message: str, stamp: Time, result: TrackResult | None) -> None:
        values = {
            "features": "" if result is None else str(result.features),
            "residual": "nan" if result is None else f"{float(result.residual):.6e}",
            "confidence": "nan" if result is None else f"{float(result.confidence):.4f}",
            "images": str(self.stats.images),
            "tracked": str(self.stats.tracked),
            "untracked": str(self.stats.untracked),
            "rejected": str(self.stats.rejected),
        }
        array = conversions.diagnostics(level, DIAGNOSTIC_NAME, message, self._base_frame, values, stamp)
        self.diagnostics_publisher.publish(array)


def pose_with_covariance(
    tip: np.ndarray, covariance: np.ndarray, frame_id: str, stamp: Time
) -> PoseWithCovarianceStamped:
    """The tip (m) with its 3x3 covariance (m^2); the orientation identity, its variance unknown."""
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (float(v) for v in tip)
    msg.pose.pose.orientation.w = 1.0
    full = np.diag([0.0, 0.0, 0.0, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE])
    full[:3, :3] = covariance
    msg.pose.covariance = [float(v) for v in full.ravel()]
    return msg


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath tracker`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/tracker_node.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the tracker until Ctrl-C or shutdown."""
    del args
    return slice_parameters.run_node_with_slices("tracker", NODE_NAME, ros_args,
                                                 lambda context: TrackerNode(context=context))  # fmt: skip


def main() -> None:
    """Console script ``tracker``."""
    console_main("tracker", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
