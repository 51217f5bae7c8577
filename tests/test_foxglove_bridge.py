"""The Foxglove bridge in-process, watched by a WebSocket client no one here wrote.

The ``websockets`` package speaks the ``foxglove.websocket.v1`` protocol (JSON control
messages, binary message data, little-endian: opcode 1, subscription id, log time,
payload). foxglove-sdk 0.30.3 accepts it only under its newer subprotocol name,
``foxglove.sdk.v1`` (the same protocol renamed); a client that offers only the old name
is refused with HTTP 400, which the last test records. The payload is decoded by
rosbags from the schema the server advertised, in an empty type store: nothing of ROS's or of ours decodes it.
"""

from __future__ import annotations

import contextlib
import json
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pyigtl
import pytest
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import JointState, MagneticField
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.nodes import conversions
from magcath_ros.nodes.foxglove_bridge import STREAMED_TOPICS, FoxgloveBridge
from magcath_ros.nodes.igtl_bridge import IgtlBridgeNode
from magcath_ros.nodes.model_node import ModelNode

ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Viewer:
    """A foxglove.websocket.v1 client: control messages and message data, collected."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.control: list[dict[str, Any]] = []
        self.data: list[tuple[int, int, bytes]] = []  # (subscription id, log time ns, payload)

    def poll(self) -> None:
        while True:
            try:
                frame = self.ws.recv(timeout=0)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self.control.append(json.loads(frame))
            elif frame[0] == 1:  # message data
                subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                self.data.append((subscription, log_time, frame[13:]))

    def channel(self, topic: str) -> dict[str, Any] | None:
        self.poll()
        for message in self.control:
            for channel in message.get("channels", []) if message["op"] == "advertise" else []:
                if channel["topic"] == topic:
                    return channel
        return None

    def send(self, message: dict[str, Any]) -> None:
        self.ws.send(json.dumps(message))


@pytest.fixture
def viewer_of():
    with contextlib.ExitStack() as stack:

        def open_viewer(port: int) -> Viewer:
            return Viewer(stack.enter_context(connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS,
                                                      open_timeout=10)))  # fmt: skip

        yield open_viewer


def test_a_websocket_client_decodes_the_path_with_the_advertised_schema(
    executor, make_node, spin_until, viewer_of
) -> None:
    bridge: FoxgloveBridge = make_node(FoxgloveBridge, parameter_overrides=[Parameter("port", value=0)])
    make_node(ModelNode)
    probe = make_node("probe")
    currents = probe.create_publisher(JointState, "coil_currents", 10)
    field = probe.create_publisher(MagneticField, "magnetic_field", 10)
    paths: list[PathMsg] = []
    probe.create_subscription(PathMsg, "catheter/path", paths.append, 10)
    viewer = viewer_of(bridge.server.port)
    assert spin_until(executor, lambda: viewer.poll() or bool(viewer.control), 10.0)
    info = viewer.control[0]
    assert viewer.ws.subprotocol == "foxglove.sdk.v1"
    assert info["op"] == "serverInfo"
    assert "clientPublish" not in info.get("capabilities", []), info  # a viewer cannot command

    assert spin_until(executor, lambda: currents.get_subscription_count() > 0 and field.get_subscription_count() > 0)
    msg = MagneticField()
    msg.header.frame_id = "catheter_base"
    msg.magnetic_field.x = -3.0
    field.publish(msg)
    currents.publish(JointState(name=["distal_axial"], effort=[0.1]))
    assert spin_until(executor, lambda: viewer.channel("/catheter/path") is not None, 30.0), viewer.control
    channel = viewer.channel("/catheter/path")
    assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
    assert channel["schemaName"] == "nav_msgs/msg/Path"
    viewer.send({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]})
    currents.publish(JointState(name=["distal_axial"], effort=[0.12]))  # a new shape after subscribing

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))

    def decoded() -> list[tuple[int, Any]]:
        viewer.poll()
        return [(t, store.deserialize_cdr(data, "nav_msgs/msg/Path")) for s, t, data in viewer.data if s == 7]

    def bent(path: Any) -> bool:  # the shape of the currents, not the straight one before them
        return np.hypot(path.poses[-1].pose.position.x, path.poses[-1].pose.position.y) > 1e-3

    assert spin_until(executor, lambda: any(bent(p) for _, p in decoded()), 30.0), viewer.data[-1:]
    log_time, path = next((t, p) for t, p in decoded() if bent(p))
    stamp = path.header.stamp.sec * 10**9 + path.header.stamp.nanosec
    # The inputs carry no stamps, so several published Paths share one: the decoded Path
    # equals one of them (which one depends on which shape reached the viewer first).
    same = [conversions.pose_arrays(p)[0] for p in paths if conversions.stamp_ns(p.header.stamp) == stamp]
    got = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    assert any(np.array_equal(got, expected) for expected in same), "the decoded Path is one the model node published"
    assert path.header.frame_id == "catheter_base"
    assert log_time > 0


def test_a_client_offering_only_the_old_subprotocol_name_is_refused(make_node) -> None:
    """foxglove-sdk's server takes foxglove.sdk.v1 only: docs/bridges.md tells old clients so."""
    bridge: FoxgloveBridge = make_node(FoxgloveBridge, parameter_overrides=[Parameter("port", value=0)])
    with (
        pytest.raises(InvalidStatus, match="400"),
        connect(f"ws://127.0.0.1:{bridge.server.port}", subprotocols=["foxglove.websocket.v1"], open_timeout=10),
    ):
        pass


def _panels(tree: Any) -> list[str]:
    return [tree] if isinstance(tree, str) else [*_panels(tree["first"]), *_panels(tree["second"])]


def test_the_layout_shows_only_what_the_bridge_streams() -> None:
    """msg_config/foxglove_layout.json: every panel configured, every topic it plots or shows
    streamed by default (or the layout's own script's output), the currents in the model's order."""
    layout = json.loads((ROOT / "msg_config" / "foxglove_layout.json").read_text())
    assert sorted(_panels(layout["layout"])) == sorted(layout["configById"])
    (script,) = layout["userNodes"].values()
    output = re.search(r'output = "([^"]+)"', script["sourceCode"]).group(1)
    streamed = {f"/{t}" for t in STREAMED_TOPICS}
    named = set(layout["configById"]["3D!catheter"]["topics"])
    named |= {p["value"].split(".")[0] for c in layout["configById"].values() for p in c.get("paths", [])}
    named.add(layout["configById"]["Image!mri"]["imageMode"]["imageTopic"])
    named |= set(json.loads(re.search(r"inputs = (\[[^\]]*\])", script["sourceCode"]).group(1)))
    assert named - streamed == {output}, named - streamed
    model = DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=4)
    labels = [p["label"] for p in layout["configById"]["Plot!currents"]["paths"]]
    assert labels == list(model.coil_names)


def test_an_image_from_openigtlink_reaches_a_foxglove_viewer(executor, make_node, spin_until, viewer_of) -> None:
    """Scanner -> OpenIGTLink IMAGE -> mri/image -> Foxglove: the pixels decode from the advertised schema."""
    bridge: FoxgloveBridge = make_node(FoxgloveBridge, parameter_overrides=[Parameter("port", value=0)])
    igtl: IgtlBridgeNode = make_node(IgtlBridgeNode, parameter_overrides=[Parameter("port", value=0)])
    viewer = viewer_of(bridge.server.port)
    assert spin_until(executor, lambda: viewer.channel("/mri/image") is not None, 30.0), viewer.control
    channel = viewer.channel("/mri/image")
    assert channel["schemaName"] == "sensor_msgs/msg/Image"
    viewer.send({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": channel["id"]}]})
    scanner = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=igtl.endpoint.port)
    try:
        assert spin_until(executor, lambda: igtl.endpoint.peer_count == 1)
        voxels = np.linspace(0.0, 1.0, 12, dtype=np.float32).reshape(1, 3, 4)
        scanner.send_message(pyigtl.ImageMessage(voxels, device_name="MRImage", world_coordinate_system="ras"))

        def arrived() -> bool:
            viewer.poll()
            return any(s == 3 for s, _, _ in viewer.data)

        assert spin_until(executor, arrived, 30.0)
    finally:
        scanner.stop()
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    payload = next(data for s, _, data in viewer.data if s == 3)
    image = store.deserialize_cdr(payload, "sensor_msgs/msg/Image")
    assert (image.height, image.width, image.encoding) == (3, 4, "32FC1")
    np.testing.assert_array_equal(np.frombuffer(image.data.tobytes(), dtype="<f4").reshape(3, 4), voxels[0])
