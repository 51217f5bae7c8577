"""Node ``catheter_igtl``: the package on OpenIGTLink, for 3D Slicer (OpenIGTLinkIF) and scanners.

Adapts :mod:`magcath_ros.bridges` (the conversions and the TCP transport) to ROS topics;
no conversion logic here. A server on ``host``:``port`` (default 127.0.0.1:18944,
OpenIGTLink's port), or with ``mode: client`` a client of a server that Slicer runs.

Sends (mm, RAS through ``registration``; stamped with the ROS message's stamp):
    TRANSFORM ``CatheterTip``: the predicted tip pose, from ``catheter/tip``;
    POLYDATA ``Catheter``: the predicted centreline as one polyline, from ``catheter/path``;
    TRANSFORM ``CatheterTipMeasured``: from ``catheter/measured_tip``;
    POLYDATA ``CatheterMeasured``: the tracked centreline, from ``catheter/measured_path``;
    STRING ``CatheterStatus``: ``LEVEL name: message`` of each inverse or feedback
    status on ``diagnostics`` (``status_sources``).
The newest of each is sent again to a peer that connects later.

Receives:
    TRANSFORM or POINT ``Target`` (``target_device``) -> ``catheter/target_tip``
    (geometry_msgs/PoseStamped, m, base frame; a POINT holds one point, orientation identity);
    IMAGE ``MRImage`` (``image_device``, one scalar slice) -> ``mri/image``
    (sensor_msgs/Image 32FC1, ``header.frame_id`` = ``image_frame_id``, stamped with the
    image's OpenIGTLink timestamp) and, when its geometry is new, its slice on
    ``mri/slice_plan`` (std_msgs/String, JSON ``{"slices": [mapping]}``, latched), from
    the image's own matrix and spacing through ``registration``.

It never accepts coil currents over OpenIGTLink: targets only, which the inverse or
the feedback node turns into requests to the coil supervisor. A message that looks like
currents gets its own warning. Anything else unexpected (a malformed message, another
device name, a non-finite or non-rigid matrix, a volume) is dropped with a warning
(throttled per kind), counted, and the bridge keeps running; so it does when a peer
disconnects (a client reconnects every ``reconnect_period`` s).

Run with ``magcath igtl``, ``igtl_bridge`` or ``python -m magcath_ros.nodes.igtl_bridge``,
parameters from ``--ros-args --params-file msg_config/igtl_bridge.yaml``.
"""

from __future__ import annotations

import argparse
import json
import queue
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyigtl
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

from magcath_ros.bridges import igtl_convert
from magcath_ros.bridges.igtl_transport import IgtlEndpoint, Mode
from magcath_ros.names import FEEDBACK_NODE, IGTL_NODE, INVERSE_NODE
from magcath_ros.nodes import conversions
from magcath_ros.nodes.common import (
    ParameterSpec,
    ReasonThrottle,
    declare_read_only,
    input_qos,
    latched_qos,
    node_help,
    state_qos,
)
from magcath_ros.nodes.process import console_main, run_node

NODE_NAME = IGTL_NODE
TIP_DEVICE, PATH_DEVICE = "CatheterTip", "Catheter"
MEASURED_TIP_DEVICE, MEASURED_PATH_DEVICE = "CatheterTipMeasured", "CatheterMeasured"
STATUS_DEVICE = "CatheterStatus"
_LEVEL_NAMES = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}

_STRING, _INTEGER = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER
_DOUBLE = ParameterType.PARAMETER_DOUBLE
_IDENTITY = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]

#: The bridge's parameters (read-only).
PARAMETERS: tuple[ParameterSpec, ...] = (
    ("mode", "server", "'server' (Slicer connects to us) or 'client' (we connect to Slicer's server)", _STRING),
    ("host", "127.0.0.1", "server: the address to listen on; client: the server's address", _STRING),
    ("port", 18944, "TCP port (OpenIGTLink's is 18944; 0: any free port, server only)", _INTEGER),
    ("registration", _IDENTITY,
     "T_ras_base: 4 x 4 rigid base-to-RAS transform, row by row, translation in mm (base frame: z base to tip, "
     "gravity +z, x against the field)", ParameterType.PARAMETER_DOUBLE_ARRAY),
    ("base_frame", "catheter_base", "frame of the clamp: targets are published in it", _STRING),
    ("target_device", "Target", "device name of the TRANSFORM or POINT taken as the tip target", _STRING),
    ("image_device", "MRImage", "device name of the IMAGE taken as the MR image", _STRING),
    ("image_frame_id", "igtl_image", "frame_id of mri/image and of its slice in mri/slice_plan", _STRING),
    ("status_sources", [INVERSE_NODE, FEEDBACK_NODE], "diagnostics status names starting with one of these "
     "are sent as CatheterStatus", ParameterType.PARAMETER_STRING_ARRAY),
    ("tip_topic", "catheter/tip", "input geometry_msgs/PoseStamped: sent as TRANSFORM CatheterTip", _STRING),
    ("path_topic", "catheter/path", "input nav_msgs/Path: sent as POLYDATA Catheter", _STRING),
    ("measured_tip_topic", "catheter/measured_tip",
     "input geometry_msgs/PoseStamped: sent as TRANSFORM CatheterTipMeasured", _STRING),
    ("measured_path_topic", "catheter/measured_path", "input nav_msgs/Path: sent as POLYDATA CatheterMeasured",
     _STRING),
    ("diagnostics_topic", "diagnostics", "input diagnostic_msgs/DiagnosticArray: sent as STRING CatheterStatus",
     _STRING),
    ("target_topic", "catheter/target_tip", "output geometry_msgs/PoseStamped: the received Target (m)", _STRING),
    ("image_topic", "mri/image", "output sensor_msgs/Image 32FC1: the received MRImage", _STRING),
    ("slice_plan_topic", "mri/slice_plan", "output std_msgs/String: the received image's slice (JSON, latched)",
     _STRING),
    ("reconnect_period", 1.0, "s between two connection attempts (client mode)", _DOUBLE),
    ("qos_depth", 10, "keep-last depth of the inputs and outputs", _INTEGER),
    ("warn_throttle_period", 1.0, "s between two warnings of one kind", _DOUBLE),
)  # fmt: skip


@dataclass
class BridgeStats:
    """Counters of the bridge's work (tests and the benchmark read them)."""

    sent: int = 0  # OpenIGTLink messages queued to at least one peer
    targets: int = 0
    images: int = 0
    dropped: int = 0  # received messages dropped (malformed, unexpected, current-like)


class IgtlBridgeNode(Node):
    """OpenIGTLink <-> ROS topics, through :class:`~magcath_ros.bridges.igtl_transport.IgtlEndpoint`."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        declare_read_only(self, PARAMETERS)
        value = self._value
        try:
            mode = Mode(str(value("mode")))
        except ValueError:
            raise ValueError(f"mode must be 'server' or 'client', not {value('mode')!r}") from None
        self.registration = igtl_convert.Registration.from_values(value("registration"))
        self._base_frame = str(value("base_frame"))
        self._target_device, self._image_device = str(value("target_device")), str(value("image_device"))
        self._image_frame = str(value("image_frame_id"))
        self._status_sources = tuple(str(s) for s in value("status_sources"))
        self._warn_throttle = ReasonThrottle(float(value("warn_throttle_period")))
        self._slice: dict[str, Any] | None = None
        self.stats = BridgeStats()
        depth = int(value("qos_depth"))
        if depth < 1:
            raise ValueError(f"qos_depth must be at least 1, not {depth}")
        self._create_interfaces(depth)
        # The transport thread hands over what it got; the executor publishes it.
        self._inbox: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._wakeup = self.create_guard_condition(self._drain_inbox)
        self.endpoint = IgtlEndpoint(
            mode, str(value("host")), int(value("port")),
            on_message=lambda m: self._hand_over(lambda: self._on_igtl(m)),
            on_dropped=lambda *why: self._hand_over(lambda: self._on_dropped(*why)),
            on_problem=lambda kind, text: self._hand_over(lambda: self._warn(kind, text)),
            on_event=lambda text: self._hand_over(lambda: self.get_logger().info(text)),
            reconnect_period=float(value("reconnect_period")),
        )  # fmt: skip
        self.endpoint.start()
        where = f"listening on {value('host')}:{self.endpoint.port}" if mode is Mode.SERVER else (
            f"connecting to {value('host')}:{value('port')}")  # fmt: skip
        self.get_logger().info(
            f"OpenIGTLink {mode.value} {where}; registration T_ras_base {self.registration.T_ras_base.tolist()}; "
            "targets and images in, never coil currents"
        )

    def _value(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _create_interfaces(self, depth: int) -> None:
        value = self._value
        # Anything measured may come from any publisher: best effort matches them all.
        measured = QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)  # fmt: skip
        self.target_publisher = self.create_publisher(PoseStamped, value("target_topic"), input_qos(depth))
        self.image_publisher = self.create_publisher(Image, value("image_topic"), input_qos(depth))
        self.slice_plan_publisher = self.create_publisher(String, value("slice_plan_topic"), latched_qos(1))
        self.create_subscription(PoseStamped, value("tip_topic"), self._pose_sender(TIP_DEVICE), state_qos())
        self.create_subscription(PathMsg, value("path_topic"), self._path_sender(PATH_DEVICE), state_qos())
        self.create_subscription(PoseStamped, value("measured_tip_topic"), self._pose_sender(MEASURED_TIP_DEVICE),
                                 measured)  # fmt: skip
        self.create_subscription(PathMsg, value("measured_path_topic"), self._path_sender(MEASURED_PATH_DEVICE),
                                 measured)  # fmt: skip
        self.create_subscription(DiagnosticArray, value("diagnostics_topic"), self._on_diagnostics, input_qos(depth))

    def destroy_node(self) -> None:
        self.endpoint.stop()
        super().destroy_node()

    # -- ROS -> OpenIGTLink

    def _send(self, message: pyigtl.MessageBase) -> None:
        if self.endpoint.send(message, remember=True):
            self.stats.sent += 1

    def _pose_sender(self, device: str) -> Callable[[PoseStamped], None]:
        def send(msg: PoseStamped) -> None:
            positions, rotations = conversions.pose_arrays(msg)
            if not np.all(np.isfinite(positions)):
                self._warn("nan", f"{device}: pose is not finite, not sent")
                return
            matrix = self.registration.pose_to_ras(positions[0], rotations[0])
            self._send(pyigtl.TransformMessage(matrix, timestamp=_seconds(msg), device_name=device))

        return send

    def _path_sender(self, device: str) -> Callable[[PathMsg], None]:
        def send(msg: PathMsg) -> None:
            positions, _ = conversions.pose_arrays(msg)
            if len(positions) == 0 or not np.all(np.isfinite(positions)):
                self._warn("nan", f"{device}: path is empty or not finite, not sent")
                return
            points, lines = igtl_convert.polyline(positions, self.registration)
            self._send(pyigtl.PolyDataMessage(points=points, lines=lines, timestamp=_seconds(msg), device_name=device))

        return send

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith(self._status_sources):
                level = _LEVEL_NAMES.get(int.from_bytes(status.level, "little"), str(status.level))
                text = f"{level} {status.name}: {status.message}"
                self._send(pyigtl.StringMessage(text, timestamp=_seconds(msg), device_name=STATUS_DEVICE))

    # -- OpenIGTLink -> ROS (on the executor's thread)

    def _hand_over(self, action: Callable[[], None]) -> None:
        self._inbox.put(action)
        self._wakeup.trigger()

    def _drain_inbox(self) -> None:
        while True:
            try:
                action = self._inbox.get_nowait()
            except queue.Empty:
                return
            action()

    def _on_igtl(self, message: pyigtl.MessageBase) -> None:
        kind, device = message.message_type, message.device_name
        try:
            if igtl_convert.is_current_like(kind, device):
                raise _Dropped("currents", f"{kind} {device!r}: coil currents are never accepted over OpenIGTLink "
                                           "(send a Target; currents go through the coil supervisor)")  # fmt: skip
            if device == self._target_device and kind in ("TRANSFORM", "POINT"):
                self._on_target(message)
            elif device == self._image_device and kind == "IMAGE":
                self._on_image(message)
            else:
                takes = f"{self._target_device!r} (TRANSFORM, POINT), {self._image_device!r} (IMAGE)"
                raise _Dropped(f"device {kind} {device}", f"{kind} {device!r}: this bridge takes only {takes}")
        except _Dropped as exc:
            self.stats.dropped += 1
            self._warn(exc.kind, f"dropped {exc.text}")
        except ValueError as exc:
            self.stats.dropped += 1
            self._warn(f"bad {kind} {device}", f"dropped {kind} {device!r}: {exc}")

    def _on_dropped(self, reason: str, kind: str, device: str, text: str) -> None:
        """A message the transport could not read (malformed, or of a type it does not read)."""
        self.stats.dropped += 1
        if igtl_convert.is_current_like(kind, device):
            self._warn("currents", f"dropped {text}; coil currents are never accepted over OpenIGTLink")
        else:
            self._warn(f"{reason} {kind}", f"dropped {text}")

    def _on_target(self, message: pyigtl.MessageBase) -> None:
        if message.message_type == "TRANSFORM":
            position, rotation = self.registration.pose_to_base(message.matrix)
        else:
            position, rotation = igtl_convert.target_point(message.positions, self.registration), np.eye(3)
        stamp = self.get_clock().now().to_msg()
        self.target_publisher.publish(conversions.pose_stamped(position, rotation, self._base_frame, stamp))
        self.stats.targets += 1

    def _on_image(self, message: pyigtl.ImageMessage) -> None:
        pixels = igtl_convert.slice_pixels(message.image)
        mapping = igtl_convert.slice_mapping(
            message.ijk_to_world_matrix, message.world_coordinate_system, self.registration, self._image_frame
        )
        if mapping != self._slice:
            self.slice_plan_publisher.publish(String(data=json.dumps({"slices": [mapping]})))
            self._slice = mapping
        image = Image(height=pixels.shape[0], width=pixels.shape[1], encoding="32FC1", is_bigendian=0,
                      step=4 * pixels.shape[1], data=pixels.astype("<f4").tobytes())  # fmt: skip
        image.header.frame_id = self._image_frame
        stamped = message.timestamp > 0.0
        image.header.stamp = (
            conversions.time_msg(round(message.timestamp * 1e9)) if stamped else self.get_clock().now().to_msg()
        )
        self.image_publisher.publish(image)
        self.stats.images += 1

    def _warn(self, kind: str, text: str) -> None:
        if self._warn_throttle.due(kind):
            self.get_logger().warning(text)


class _Dropped(Exception):
    """A received message that the bridge does not take (``kind`` for the warning throttle)."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind, self.text = kind, text


def _seconds(msg: Any) -> float:
    """A message's stamp in s since the epoch (OpenIGTLink's timestamp)."""
    return conversions.stamp_ns(msg.header.stamp) / 1e9


# --------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``magcath igtl`` takes only ROS arguments (``--ros-args --params-file F``)."""
    parser.epilog = node_help(NODE_NAME, PARAMETERS, "msg_config/igtl_bridge.yaml")


def run(args: argparse.Namespace, ros_args: list[str]) -> int:
    """Spin the bridge until Ctrl-C or shutdown."""
    del args
    return run_node("igtl", NODE_NAME, ros_args, lambda context: IgtlBridgeNode(context=context))


def main() -> None:
    """Console script ``igtl_bridge``."""
    console_main("igtl_bridge", __doc__, add_arguments, run)


if __name__ == "__main__":
    main()
