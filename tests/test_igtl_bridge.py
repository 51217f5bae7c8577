"""The OpenIGTLink bridge in-process, against OpenIGTLink peers that no one here wrote.

pyigtl's ``OpenIGTLinkClient`` connects to the bridge's server (and the bridge's client
mode to pyigtl's ``OpenIGTLinkServer``), with the real model and inverse nodes behind it.
pyigtl 0.3.4 cannot receive POLYDATA (the type is missing from its message table and its
``_unpack_content`` is unfinished), so the POLYDATA tests read the stream with
:class:`SpecReader`, a parser of the OpenIGTLink v1 header and POLYDATA body written here
from the protocol's description (openigtlink.org, "POLYDATA"), independent of the
packing code the bridge uses (pyigtl's).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import socket
import struct
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyigtl
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState, MagneticField
from std_msgs.msg import String

from magcath_ros import cli
from magcath_ros.bridges.igtl_convert import Registration, slice_mapping, slice_pixels
from magcath_ros.bridges.igtl_transport import HEADER
from magcath_ros.bringup import add_arguments, plan
from magcath_ros.nodes import conversions
from magcath_ros.nodes.igtl_bridge import IgtlBridgeNode
from magcath_ros.nodes.inverse_node import DIAGNOSTIC_NAME as INVERSE_DIAGNOSTIC
from magcath_ros.nodes.inverse_node import InverseNode
from magcath_ros.nodes.model_node import ModelNode
from magcath_ros.resources import share_path

ROOT = Path(__file__).resolve().parents[1]
FRAME = "catheter_base"
# A registration that is not the identity: base x -> RAS y, base y -> RAS -x, base z -> RAS z; then 10, -20, 30 mm.
TURNED = [0.0, -1.0, 0.0, 10.0, 1.0, 0.0, 0.0, -20.0, 0.0, 0.0, 1.0, 30.0, 0.0, 0.0, 0.0, 1.0]


def field_msg() -> MagneticField:
    msg = MagneticField()
    msg.header.frame_id = FRAME
    msg.magnetic_field.x = -3.0
    return msg


def latest(peer: pyigtl.OpenIGTLinkBase, device: str) -> Any:
    """pyigtl keeps the newest message per device; look at it without taking it."""
    with peer.lock_incoming_messages:
        return peer.incoming_messages.get(device)


class SpecReader:
    """A raw TCP reader of OpenIGTLink messages, from the protocol's description."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.setblocking(False)
        self.buffer = b""
        self.messages: list[tuple[str, str, bytes]] = []  # (type, device, body)

    def poll(self) -> None:
        with contextlib.suppress(BlockingIOError):  # nothing new
            self.buffer += self.sock.recv(1 << 20)
        while len(self.buffer) >= 58:
            _v, kind, device, _s, _f, size, _crc = struct.unpack(">H12s20sIIQQ", self.buffer[:58])
            if len(self.buffer) < 58 + size:
                return
            body, self.buffer = self.buffer[58 : 58 + size], self.buffer[58 + size :]
            self.messages.append((kind.rstrip(b"\0").decode(), device.rstrip(b"\0").decode(), body))

    def polydata(self, device: str) -> tuple[np.ndarray, list[list[int]]] | None:
        """The newest POLYDATA of ``device``: points (K, 3) and line cells."""
        self.poll()
        bodies = [b for k, d, b in self.messages if k == "POLYDATA" and d == device]
        if not bodies:
            return None
        body = bodies[-1]
        counts = struct.unpack(">10I", body[:40])
        npoints, _nvert, size_vert, nlines, size_lines = counts[:5]
        offset = 40
        points = np.frombuffer(body[offset : offset + 12 * npoints], dtype=">f4").reshape(-1, 3)
        offset += 12 * npoints + size_vert
        flat = list(struct.unpack(f">{size_lines // 4}I", body[offset : offset + size_lines]))
        lines = []
        while flat:
            n, flat = flat[0], flat[1:]
            lines.append(flat[:n])
            flat = flat[n:]
        assert len(lines) == nlines
        return points.astype(float), lines

    def close(self) -> None:
        self.sock.close()


class Rig:
    """The bridge, the model node (and optionally the inverse node), a probe."""

    def __init__(self, executor: Any, make_node: Callable[..., Any], spin_until: Callable[..., bool],
                 overrides: dict[str, Any] | None = None, inverse: bool = False) -> None:  # fmt: skip
        self.executor, self.spin_until = executor, spin_until
        params = [Parameter(k, value=v) for k, v in {"port": 0, **(overrides or {})}.items()]
        self.bridge: IgtlBridgeNode = make_node(IgtlBridgeNode, parameter_overrides=params)
        self.model: ModelNode = make_node(ModelNode)
        self.inverse: InverseNode | None = None
        if inverse:
            self.inverse = make_node(InverseNode, parameter_overrides=[Parameter("command_refresh_period", value=0.0)])
        probe = make_node("probe")
        self.currents = probe.create_publisher(JointState, "coil_currents", 10)
        self.field = probe.create_publisher(MagneticField, "magnetic_field", 10)
        self.tips: list[PoseStamped] = []
        self.targets: list[PoseStamped] = []
        self.images: list[Image] = []
        self.plans: list[String] = []
        self.inverse_status: list[Any] = []
        probe.create_subscription(PoseStamped, "catheter/tip", self.tips.append, 10)
        probe.create_subscription(PoseStamped, "catheter/target_tip", self.targets.append, 10)
        probe.create_subscription(Image, "mri/image", self.images.append, 10)
        probe.create_subscription(
            String, "mri/slice_plan", self.plans.append, self.bridge.slice_plan_publisher.qos_profile
        )
        probe.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 10)
        assert self.wait(lambda: self.currents.get_subscription_count() > 0
                         and self.field.get_subscription_count() >= (2 if inverse else 1))  # fmt: skip

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.inverse_status.extend(s for s in msg.status if s.name == INVERSE_DIAGNOSTIC)

    def wait(self, predicate: Callable[[], bool], timeout: float = 15.0) -> bool:
        return self.spin_until(self.executor, predicate, timeout)

    def drive(self, currents: dict[str, float]) -> None:
        self.field.publish(field_msg())
        self.currents.publish(JointState(name=list(currents), effort=list(currents.values())))


@pytest.fixture
def client_of() -> Iterator[Callable[[int], pyigtl.OpenIGTLinkClient]]:
    clients: list[pyigtl.OpenIGTLinkClient] = []

    def connect(port: int) -> pyigtl.OpenIGTLinkClient:
        clients.append(pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port))
        return clients[-1]

    yield connect
    for client in clients:
        client.stop()


def _tip_mm(msg: PoseStamped) -> np.ndarray:
    return conversions.pose_arrays(msg)[0][0] * 1000.0


def test_tip_and_path_reach_the_client_in_mm(executor, make_node, spin_until, client_of) -> None:
    """After a JointState and a field into the model node: CatheterTip = catheter/tip x 1000
    (identity registration), Catheter = the Path's points, as one polyline."""
    rig = Rig(executor, make_node, spin_until)
    client = client_of(rig.bridge.endpoint.port)
    reader = SpecReader(rig.bridge.endpoint.port)
    paths: list[Any] = []
    make_node("path_probe").create_subscription(PathMsg, "catheter/path", paths.append, 10)
    assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 2)
    rig.drive({"distal_side_x": 0.1, "proximal_axial": 0.05})

    def tip_arrived() -> bool:
        message = latest(client, "CatheterTip")
        return bool(rig.tips) and message is not None and np.allclose(
            message.matrix[:3, 3], _tip_mm(rig.tips[-1]), atol=1e-3)  # fmt: skip

    assert rig.wait(tip_arrived), (rig.tips, latest(client, "CatheterTip"))
    tip_mm = _tip_mm(rig.tips[-1])
    assert np.linalg.norm(tip_mm[:2]) > 1.0, "the currents bend the catheter: the test compares a bent tip"
    message = latest(client, "CatheterTip")
    np.testing.assert_allclose(message.matrix[:3, 3], tip_mm, rtol=1e-6, atol=1e-4)  # float32 on the wire
    rotation = conversions.pose_arrays(rig.tips[-1])[1][0]
    np.testing.assert_allclose(message.matrix[:3, :3], rotation, atol=1e-6)

    def path_arrived() -> bool:
        got = reader.polydata("Catheter")
        return bool(paths) and got is not None and len(got[0]) == len(paths[-1].poses) and np.allclose(
            got[0], conversions.pose_arrays(paths[-1])[0] * 1000.0, atol=1e-3)  # fmt: skip

    assert rig.wait(path_arrived), reader.messages[-3:]
    points, lines = reader.polydata("Catheter")
    assert lines == [list(range(len(points)))]
    np.testing.assert_allclose(points[-1], tip_mm, atol=1e-3)
    reader.close()


def test_a_target_transform_becomes_target_tip_and_the_inverse_answers(
    executor, make_node, spin_until, client_of
) -> None:
    """A Target TRANSFORM (mm, RAS) from the client -> catheter/target_tip (m, base) through a
    registration that is not the identity; the inverse node solves it."""
    rig = Rig(executor, make_node, spin_until, overrides={"registration": TURNED}, inverse=True)
    rig.field.publish(field_msg())
    assert rig.wait(lambda: rig.inverse is not None and rig.inverse.has_field)
    client = client_of(rig.bridge.endpoint.port)
    assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 1)
    target_base = np.array([0.004, -0.002, 0.157])  # m: within reach, slightly bent
    # By hand: RAS = (-y, x, z) * 1000 + (10, -20, 30).
    target_ras = np.array([2.0 + 10.0, 4.0 - 20.0, 157.0 + 30.0])
    matrix = np.eye(4)
    matrix[:3, 3] = target_ras
    client.send_message(pyigtl.TransformMessage(matrix, device_name="Target"))
    assert rig.wait(lambda: len(rig.targets) == 1)
    target = rig.targets[0]
    assert target.header.frame_id == FRAME
    np.testing.assert_allclose(conversions.pose_arrays(target)[0][0], target_base, atol=1e-6)
    assert rig.wait(lambda: len(rig.inverse_status) >= 1), "the inverse node answers the target"
    assert rig.inverse.stats.targets >= 1
    # Its answer goes back to the client as CatheterStatus.
    assert rig.wait(lambda: latest(client, "CatheterStatus") is not None)
    status = latest(client, "CatheterStatus").string
    assert status.startswith(("OK ", "WARN ", "ERROR ")) and INVERSE_DIAGNOSTIC in status, status


def test_an_image_becomes_mri_image_and_its_slice_plan(executor, make_node, spin_until, client_of) -> None:
    """An IMAGE MRImage (one slice, RAS) -> mri/image 32FC1 with its pixels, and on
    mri/slice_plan its slice in the base frame, SI, from the image's own matrix."""
    rig = Rig(executor, make_node, spin_until, overrides={"image_frame_id": "coronal_igtl"})
    client = client_of(rig.bridge.endpoint.port)
    assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 1)
    rows, columns = 4, 6
    voxels = np.arange(rows * columns, dtype=np.float32).reshape(1, rows, columns) * 0.5
    ijk = np.eye(4)
    ijk[:3, 0] = [1.5, 0.0, 0.0]  # the next column: 1.5 mm along R (base x)
    ijk[:3, 1] = [0.0, 0.0, 2.0]  # the next row: 2 mm along S (base z)
    ijk[:3, 2] = [0.0, -5.0, 0.0]  # the slice normal, 5 mm thick
    ijk[:3, 3] = [-4.0, 1.0, 100.0]  # pixel (0, 0)
    client.send_message(pyigtl.ImageMessage(voxels, ijk_to_world_matrix=ijk, world_coordinate_system="ras",
                                            device_name="MRImage", timestamp=1234.5))  # fmt: skip
    assert rig.wait(lambda: rig.images and rig.plans)
    image = rig.images[0]
    assert (image.height, image.width, image.encoding, image.step) == (rows, columns, "32FC1", 4 * columns)
    assert image.header.frame_id == "coronal_igtl"
    assert conversions.stamp_ns(image.header.stamp) == 1234_500_000_000
    np.testing.assert_array_equal(np.frombuffer(bytes(image.data), dtype="<f4").reshape(rows, columns), voxels[0])
    (mapping,) = json.loads(rig.plans[0].data)["slices"]
    assert mapping["frame_id"] == "coronal_igtl"
    np.testing.assert_allclose(mapping["origin"], [-0.004, 0.001, 0.1], atol=1e-9)
    np.testing.assert_allclose(mapping["row_direction"], [0.0, 0.0, 1.0], atol=1e-9)  # the next row
    np.testing.assert_allclose(mapping["column_direction"], [1.0, 0.0, 0.0], atol=1e-9)  # the next column
    np.testing.assert_allclose(mapping["pixel_spacing"], [0.002, 0.0015], atol=1e-12)
    np.testing.assert_allclose(mapping["thickness"], 0.005, atol=1e-12)
    # The same geometry again: the plan (latched) is not republished.
    client.send_message(pyigtl.ImageMessage(voxels, ijk_to_world_matrix=ijk, world_coordinate_system="ras",
                                            device_name="MRImage"))  # fmt: skip
    assert rig.wait(lambda: len(rig.images) == 2)
    assert len(rig.plans) == 1


def _raw(kind: str, device: str, body: bytes, crc: int | None = None) -> bytes:
    crc = pyigtl.messages.CRC64(body) if crc is None else crc
    return HEADER.pack(1, kind.encode(), device.encode(), 0, 0, len(body), crc) + body


def test_bad_input_is_dropped_and_the_bridge_keeps_running(executor, make_node, spin_until, client_of) -> None:
    """A bad CRC, a truncated body, a NaN matrix, a wrong device, currents, a type it does
    not read, a client gone mid-message: each dropped; a good Target still arrives."""
    rig = Rig(executor, make_node, spin_until)
    port = rig.bridge.endpoint.port
    good = pyigtl.TransformMessage(np.eye(4), device_name="Target").pack()
    nan = np.eye(4)
    nan[0, 3] = np.nan
    bad = [
        good[: 58 - 8] + struct.pack(">Q", 12345) + good[58:],  # bad CRC
        _raw("TRANSFORM", "Target", b"\0" * 10),  # truncated body, valid CRC
        pyigtl.TransformMessage(nan, device_name="Target").pack(),
        pyigtl.TransformMessage(np.eye(4), device_name="Elsewhere").pack(),
        pyigtl.StringMessage("0.2", device_name="CoilCurrents").pack(),
        pyigtl.PointMessage(positions=[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], device_name="Target").pack(),
        _raw("NDARRAY", "Amplifiers", b"\0" * 8),
        _raw("BIND", "Whatever", b"\0" * 4),
    ]
    sock = socket.create_connection(("127.0.0.1", port))
    sock.sendall(b"".join(bad))
    assert rig.wait(lambda: rig.bridge.stats.dropped == len(bad))
    sock.sendall(good[:30])  # half a header, then gone
    sock.close()
    assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 0)
    assert rig.bridge.stats.targets == 0 and not rig.targets
    client = client_of(port)
    point = pyigtl.PointMessage(positions=[[1.0, 2.0, 150.0]], device_name="Target")
    client.send_message(point)
    assert rig.wait(lambda: len(rig.targets) == 1)
    np.testing.assert_allclose(conversions.pose_arrays(rig.targets[0])[0][0], [0.001, 0.002, 0.15], atol=1e-7)
    assert rig.bridge.stats.dropped == len(bad)


def test_client_mode_against_a_pyigtl_server(executor, make_node, spin_until) -> None:
    """The bridge connects to pyigtl's OpenIGTLinkServer: the tip goes out, a Target comes in."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    for sig, handler in handlers.items():  # pyigtl's server installs its own; pytest keeps its
        signal.signal(sig, handler)
    try:
        rig = Rig(executor, make_node, spin_until, overrides={"mode": "client", "port": port,
                                                             "reconnect_period": 0.1})  # fmt: skip
        assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 1 and server.is_connected())
        rig.drive({"distal_side_y": 0.1})
        assert rig.wait(lambda: bool(rig.tips) and latest(server, "CatheterTip") is not None and np.allclose(
            latest(server, "CatheterTip").matrix[:3, 3], _tip_mm(rig.tips[-1]), atol=1e-3))  # fmt: skip
        matrix = np.eye(4)
        matrix[:3, 3] = [3.0, -1.0, 155.0]
        sender = threading.Thread(
            target=server.send_message, args=(pyigtl.TransformMessage(matrix, device_name="Target"),)
        )
        sender.start()
        assert rig.wait(lambda: len(rig.targets) == 1)
        sender.join(timeout=5.0)
        np.testing.assert_allclose(conversions.pose_arrays(rig.targets[0])[0][0], [0.003, -0.001, 0.155], atol=1e-7)
    finally:
        server.stop()


def test_bad_parameters_are_refused(make_node) -> None:
    with pytest.raises(ValueError, match="registration"):
        make_node(IgtlBridgeNode, parameter_overrides=[Parameter("registration", value=[1.0] * 16)])
    with pytest.raises(ValueError, match="mode"):
        make_node(IgtlBridgeNode, parameter_overrides=[Parameter("mode", value="both")])


def test_bringup_adds_the_bridges_with_their_installed_parameter_files() -> None:
    """``magcath bringup --igtl --foxglove``: the two bridges after the stack, each with its file."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    nodes = plan(parser.parse_args(["--igtl", "--foxglove"]), [])
    assert [n.name for n in nodes] == ["supervisor", "model", "inverse", "igtl", "foxglove"]
    for node, command, params in (
        (nodes[3], "igtl", "igtl_bridge.yaml"),
        (nodes[4], "foxglove", "foxglove_bridge.yaml"),
    ):
        assert node.argv[3:5] == ["magcath_ros.cli", command]
        assert str(share_path(f"msg_config/{params}")) in node.argv


def test_the_docs_example_registration_is_rigid_and_maps_the_axes_it_says() -> None:
    """docs/bridges.md's example: base x = I, y = R, z = P, the clamp at (12, 40, -30) mm."""
    example = [0.0, 1.0, 0.0, 12.0, 0.0, 0.0, -1.0, 40.0, -1.0, 0.0, 0.0, -30.0, 0.0, 0.0, 0.0, 1.0]
    assert "12.0,\n                0.0, 0.0, -1.0,  40.0" in (ROOT / "docs" / "bridges.md").read_text()
    registration = Registration.from_values(example)
    axes_ras = registration.points_to_ras(np.eye(3) * 1e-3) - registration.points_to_ras(np.zeros((1, 3)))
    np.testing.assert_allclose(axes_ras, [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(registration.points_to_base([[12.0, 40.0, -30.0]]), [[0.0, 0.0, 0.0]], atol=1e-12)


def test_without_the_bridges_extra_the_command_says_what_to_install(monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "pyigtl", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "magcath_ros.nodes.igtl_bridge")
    assert cli.main(["igtl"]) == 1
    assert "pip install 'magcath_ros[bridges]'" in capsys.readouterr().err


# --------------------------------------------------------------------------- the core, without ROS


def test_poses_go_to_ras_and_back_through_a_registration() -> None:
    registration = Registration.from_values(TURNED)
    angle = 0.3
    R_base_tip = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0], [-np.sin(angle), 0.0, np.cos(angle)]])
    position = np.array([0.01, -0.02, 0.15])
    matrix = registration.pose_to_ras(position, R_base_tip)
    # By hand: RAS = (-y, x, z) mm + (10, -20, 30).
    np.testing.assert_allclose(matrix[:3, 3], [20.0 + 10.0, 10.0 - 20.0, 150.0 + 30.0], atol=1e-12)
    back_position, back_rotation = registration.pose_to_base(matrix)
    np.testing.assert_allclose(back_position, position, atol=1e-15)
    np.testing.assert_allclose(back_rotation, R_base_tip, atol=1e-15)
    scaled = matrix.copy()
    scaled[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="not rigid"):
        registration.pose_to_base(scaled)


def test_a_registration_that_is_not_rigid_is_refused() -> None:
    for values, match in (
        ([1.0] * 15, "16 values"),
        ([2.0, 0, 0, 0, 0, 2.0, 0, 0, 0, 0, 2.0, 0, 0, 0, 0, 1.0], "not rigid"),
        ([-1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0], "not rigid"),  # a mirror
        ([1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 1.0, 1.0], "last row"),
        ([1.0, 0, 0, float("nan"), 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0], "non-finite"),
    ):
        with pytest.raises(ValueError, match=match):
            Registration.from_values(values)


def test_an_lps_image_gives_the_same_slice_as_its_ras_twin() -> None:
    """LPS is RAS with x and y negated: the same physical slice either way."""
    identity = Registration.from_values(np.eye(4).ravel())
    ras = np.eye(4)
    ras[:3, 0], ras[:3, 1], ras[:3, 2], ras[:3, 3] = [0.8, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, -4.0, 3.0], [5.0, 6.0, 7.0]
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ras
    from_ras = slice_mapping(ras, "ras", identity, "s")
    from_lps = slice_mapping(lps, "lps", identity, "s")
    for key in ("origin", "row_direction", "column_direction", "pixel_spacing", "thickness"):
        np.testing.assert_allclose(from_lps[key], from_ras[key], atol=1e-15)
    np.testing.assert_allclose(from_ras["row_direction"], [0.0, 0.6, 0.8])  # IGTL's j axis: the next row
    np.testing.assert_allclose(from_ras["column_direction"], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(from_ras["pixel_spacing"], [0.001, 0.0008])
    np.testing.assert_allclose(from_ras["thickness"], 0.005)
    sheared = ras.copy()
    sheared[:3, 1] = [0.5, 0.6, 0.0]
    with pytest.raises(ValueError, match="not orthogonal"):
        slice_mapping(sheared, "ras", identity, "s")
    with pytest.raises(ValueError, match="slices"):
        slice_pixels(np.zeros((2, 3, 4)))


def test_the_measured_tip_and_path_go_out_through_the_registration(executor, make_node, spin_until, client_of) -> None:
    """catheter/measured_tip and catheter/measured_path (published as the scanner simulator does)
    -> CatheterTipMeasured and CatheterMeasured, in mm and RAS."""
    rig = Rig(executor, make_node, spin_until, overrides={"registration": TURNED})
    client = client_of(rig.bridge.endpoint.port)
    reader = SpecReader(rig.bridge.endpoint.port)
    assert rig.wait(lambda: rig.bridge.endpoint.peer_count == 2)
    probe = make_node("scanner_probe")
    tips = probe.create_publisher(PoseStamped, "catheter/measured_tip", 10)
    paths = probe.create_publisher(PathMsg, "catheter/measured_path", 10)
    assert rig.wait(lambda: tips.get_subscription_count() > 0 and paths.get_subscription_count() > 0)
    points = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.08], [0.004, -0.002, 0.158]])
    stamp = conversions.time_msg(42 * 10**9)
    tips.publish(conversions.pose_stamped(points[-1], np.eye(3), FRAME, stamp))
    paths.publish(conversions.path(points, np.broadcast_to(np.eye(3), (3, 3, 3)), FRAME, stamp))
    ras = np.column_stack([-points[:, 1], points[:, 0], points[:, 2]]) * 1000.0 + [10.0, -20.0, 30.0]
    assert rig.wait(lambda: latest(client, "CatheterTipMeasured") is not None
                    and reader.polydata("CatheterMeasured") is not None)  # fmt: skip
    message = latest(client, "CatheterTipMeasured")
    np.testing.assert_allclose(message.matrix[:3, 3], ras[-1], atol=1e-4)
    assert message.timestamp == pytest.approx(42.0)
    got, lines = reader.polydata("CatheterMeasured")
    np.testing.assert_allclose(got, ras, atol=1e-4)
    assert lines == [[0, 1, 2]]
    reader.close()
