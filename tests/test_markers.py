"""RViz/Foxglove markers: the model node's catheter/markers, the inverse node's
catheter/target_markers, the measured-marker builder, and markers in a recorded session.

In-process nodes (one context per test, waits on conditions); the recorded session is
read back with the independent ``rosbags`` reader.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rosbags.highlevel import AnyReader
from test_model_node import FIELD, FRAME, Rig, currents_msg, field_msg
from visualization_msgs.msg import Marker, MarkerArray

from magcath_ros.model import DeflectionModel, load_catheter
from magcath_ros.model.so3 import quaternion_from_rotation, rotation_from_quaternion
from magcath_ros.nodes import conversions, markers
from magcath_ros.nodes.common import latched_qos, state_qos
from magcath_ros.nodes.inverse_node import InverseNode

ROOT = Path(__file__).resolve().parents[1]
SEGMENTS = 27


@pytest.fixture(scope="module")
def model() -> DeflectionModel:
    return DeflectionModel(load_catheter(ROOT / "msg_config" / "prototype.yaml"), segments=SEGMENTS)


def by_key(msg: Any) -> dict[tuple[str, int], Any]:
    """The markers of a MarkerArray (rclpy or rosbags) by (ns, id)."""
    return {(m.ns, m.id): m for m in msg.markers}


def xyz(points: Any) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in points]).reshape(-1, 3)


def cylinder_ends(marker: Any) -> np.ndarray:
    """The two end centres of a CYLINDER marker (its axis is its z axis)."""
    o, p = marker.pose.orientation, marker.pose.position
    axis = rotation_from_quaternion(np.array([[o.x, o.y, o.z, o.w]]))[0][:, 2]
    centre = np.array([p.x, p.y, p.z])
    return np.array([centre - 0.5 * marker.scale.z * axis, centre + 0.5 * marker.scale.z * axis])


def rgb(item: Any) -> tuple[float, float, float]:
    """The r, g, b of a marker or of a colour."""
    colour = getattr(item, "color", item)
    return (colour.r, colour.g, colour.b)


def same_colour(a: Any, b: Any) -> bool:
    """Equal r, g, b, a (float32 on the wire) of two markers or colours."""
    a, b = getattr(a, "color", a), getattr(b, "color", b)
    return bool(np.allclose([a.r, a.g, a.b, a.a], [b.r, b.g, b.b, b.a], rtol=0, atol=1e-6))


def check_tube_is_path(array: Any, path_positions: np.ndarray, diameter: float) -> None:
    """The tube's joints are the Path's points; each segment cylinder spans two consecutive ones."""
    markers_ = by_key(array)
    np.testing.assert_allclose(xyz(markers_[(markers.NS_TUBE_JOINTS, 0)].points), path_positions, rtol=0, atol=1e-12)
    for k in range(len(path_positions) - 1):
        cylinder = markers_[(markers.NS_TUBE, k)]
        assert cylinder.type == Marker.CYLINDER and cylinder.scale.x == cylinder.scale.y == diameter
        np.testing.assert_allclose(cylinder_ends(cylinder), path_positions[k : k + 2], rtol=0, atol=1e-9)


class Markers:
    """A probe subscription to catheter/markers (latched, as the node offers)."""

    def __init__(self, rig: Rig) -> None:
        self.received: list[MarkerArray] = []
        rig.probe.create_subscription(MarkerArray, "catheter/markers", self.received.append, state_qos())
        assert rig.wait(lambda: rig.node.markers_publisher.get_subscription_count() > 0)


def test_a_refilled_message_does_not_change_what_was_published(executor, make_node, spin_until, model) -> None:
    """Publish, refill, publish, and only then deliver: each message arrives as it was when published."""
    node = make_node("refiller")
    path_pub = node.create_publisher(PathMsg, "path", 10)
    markers_pub = node.create_publisher(MarkerArray, "markers", 10)
    paths: list[PathMsg] = []
    arrays: list[MarkerArray] = []
    node.create_subscription(PathMsg, "path", paths.append, 10)
    node.create_subscription(MarkerArray, "markers", arrays.append, 10)
    assert spin_until(executor, lambda: path_pub.get_subscription_count() and markers_pub.get_subscription_count())
    path_buffer = conversions.PathBuffer(FRAME, SEGMENTS + 1)
    scene = markers.CatheterMarkers(model.catheter, model.arc_lengths, FRAME)
    solutions = [model.solve({"distal_axial": level}, FIELD) for level in (0.05, -0.1)]
    for k, solution in enumerate(solutions):  # both published before the executor delivers either
        stamp = conversions.time_msg(k * 10**9)
        path_pub.publish(path_buffer.fill(solution.positions, quaternion_from_rotation(solution.rotations), stamp))
        markers_pub.publish(scene.fill(solution, stamp))
    assert spin_until(executor, lambda: len(paths) == 2 and len(arrays) == 2)
    for solution, path, array in zip(solutions, paths, arrays, strict=True):
        np.testing.assert_array_equal(conversions.pose_arrays(path)[0], solution.positions)
        np.testing.assert_array_equal(xyz(by_key(array)[(markers.NS_TUBE_JOINTS, 0)].points), solution.positions)


def test_markers_are_built_only_while_subscribed(executor, make_node, spin_until, model) -> None:
    rig = Rig(executor, make_node, spin_until)
    rig.send(currents_msg(1, distal_axial=0.1), field_msg(1))
    assert rig.wait(lambda: rig.paths and rig.node.stats.solves == 1)
    stats = rig.node.stats
    assert stats.markers == 0 and stats.markers_seconds == 0.0 and stats.markers_skipped >= 1  # never filled

    # A subscriber that appears later gets the DELETEALL of the node's start, then the current shape.
    late = Markers(rig)
    assert rig.wait(lambda: rig.node.stats.markers == 1 and len(late.received) >= 1)
    first = late.received[0].markers
    if len(first) == 1:  # the DELETEALL, still the latched sample when the subscription matched
        assert first[0].action == Marker.DELETEALL and first[0].ns == ""
        assert rig.wait(lambda: len(late.received) >= 2)
    array = late.received[-1]
    assert all(m.header.frame_id == FRAME and m.header.stamp == rig.paths[-1].header.stamp for m in array.markers)
    assert all(m.lifetime.sec == 0 and m.lifetime.nanosec == 0 for m in array.markers)
    check_tube_is_path(array, conversions.pose_arrays(rig.paths[-1])[0], model.catheter.tube.outer_diameter)


def test_markers_follow_each_update_with_stable_ids_and_current_colours(executor, make_node, spin_until, model):
    rig = Rig(executor, make_node, spin_until)
    received = Markers(rig).received
    steps = [  # (stamp, currents): the second changes every sign; the third switches the side coils off
        (1, {"distal_axial": 0.1, "proximal_axial": -0.2, "distal_side_y": 0.2, "proximal_side_x": -0.05}),
        (2, {"distal_axial": -0.05, "proximal_axial": 0.2, "distal_side_y": -0.1, "proximal_side_x": 0.2}),
        (3, {"distal_axial": 0.0, "proximal_axial": 0.0, "distal_side_y": 0.0, "proximal_side_x": 0.0}),
    ]
    rig.send(field_msg(0))
    keys = None
    for stamp, currents in steps:
        rig.send(currents_msg(stamp, **currents))
        assert rig.wait(lambda s=stamp: received and received[-1].markers[0].header.stamp.sec == s), stamp
        assert rig.wait(lambda s=stamp: rig.paths and rig.paths[-1].header.stamp.sec == s)
        array = received[-1]
        keys = keys or [(m.ns, m.id) for m in array.markers]
        assert [(m.ns, m.id) for m in array.markers] == keys  # same elements, same order: replaced, never added
        solution = model.solve(currents, FIELD)
        check_tube_is_path(array, conversions.pose_arrays(rig.paths[-1])[0], model.catheter.tube.outer_diameter)
        np.testing.assert_allclose(xyz(by_key(array)[(markers.NS_TUBE_JOINTS, 0)].points), solution.positions,
                                   atol=1e-9)  # fmt: skip
        check_colours_and_arrows(by_key(array), currents, solution, model)
    assert len(keys) == len(set(keys))
    # 27 tube cylinders, their joints, 2 coil sets, 4 side coils, field arrow and text, 3 tip axes, status.
    assert len(keys) == SEGMENTS + 1 + 2 + 4 + 2 + 3 + 1


def check_colours_and_arrows(found: dict, currents: dict[str, float], solution: Any, model: DeflectionModel) -> None:
    for index, name in enumerate(("proximal", "distal")):
        fraction = currents[f"{name}_axial"] / 0.2
        colour = rgb(found[(markers.NS_COIL_SETS, index)])
        fade = 1.0 - 0.85 * abs(fraction)
        expected = (1.0, fade, fade) if fraction >= 0 else (fade, fade, 1.0)  # red positive, blue negative
        np.testing.assert_allclose(colour, expected, atol=1e-6)
    # Side coils, catheter order: proximal_side_x, proximal_side_y, distal_side_x, distal_side_y.
    nodes = {"proximal": int(np.argmin(np.abs(model.arc_lengths - 0.100))), "distal": SEGMENTS}
    for j, coil in enumerate(("proximal_side_x", "proximal_side_y", "distal_side_x", "distal_side_y")):
        arrow = found[(markers.NS_SIDE_COILS, j)]
        current = currents.get(coil, 0.0)
        if current == 0.0:
            assert arrow.action == Marker.DELETE
            continue
        assert arrow.action == Marker.ADD and arrow.type == Marker.ARROW
        start, end = xyz(arrow.points)
        axis = np.eye(3)[0 if coil.endswith("_x") else 1]
        moment = solution.rotations[nodes[coil.split("_")[0]]] @ axis * np.sign(current)
        np.testing.assert_allclose(end - start, markers.SIDE_COIL_ARROW_LENGTH * abs(current) / 0.2 * moment, atol=1e-9)
    arrow, text = found[(markers.NS_FIELD, 0)], found[(markers.NS_FIELD, 1)]
    np.testing.assert_allclose(xyz(arrow.points), [[0, 0, 0], np.multiply(FIELD, markers.FIELD_ARROW_M_PER_T)])
    assert text.text.startswith("B = 3.000 T (-3.000, +0.000, +0.000)")
    for i in range(3):
        axis = xyz(found[(markers.NS_TIP_FRAME, i)].points)
        np.testing.assert_allclose(axis[1] - axis[0], markers.TIP_AXIS_LENGTH * solution.tip_rotation[:, i],
                                   atol=1e-9)  # fmt: skip
    assert found[(markers.NS_STATUS, 0)].action == Marker.DELETE


def test_failed_solve_turns_the_last_good_markers_grey(executor, make_node, spin_until) -> None:
    rig = Rig(executor, make_node, spin_until, overrides={"max_iterations": 1})
    received = Markers(rig).received
    rig.send(currents_msg(1, distal_axial=0.0), field_msg(1))  # straight: converged without iterating
    assert rig.wait(lambda: received and received[-1].markers[0].header.stamp.sec == 1)
    good = by_key(received[-1])
    assert not same_colour(good[(markers.NS_TUBE, 0)], markers.STALE_COLOUR)
    count = len(received)
    rig.send(currents_msg(2, proximal_axial=0.2, distal_axial=0.2))  # one iteration is not enough
    assert rig.wait(lambda: any(s.level == DiagnosticStatus.ERROR for s in rig.diagnostics))
    assert rig.wait(lambda: len(received) > count)
    stale = by_key(received[-1])
    assert received[-1].markers[0].header.stamp.sec == 1  # the last good shape, stamped as it was
    for key, marker in stale.items():
        if key == (markers.NS_STATUS, 0):
            assert marker.action == Marker.ADD and marker.text.startswith("STALE: solve did not converge")
        else:
            assert same_colour(marker, markers.STALE_COLOUR), key
            np.testing.assert_array_equal(xyz(marker.points), xyz(good[key].points))
    # A solve that converges again brings the colours back.
    rig.send(currents_msg(3, proximal_axial=0.0, distal_axial=0.0))
    assert rig.wait(lambda: received[-1].markers[0].header.stamp.sec == 3)
    fresh = by_key(received[-1])
    assert same_colour(fresh[(markers.NS_TUBE, 0)], good[(markers.NS_TUBE, 0)])
    assert fresh[(markers.NS_STATUS, 0)].action == Marker.DELETE


def test_inverse_node_target_markers_by_status(executor, make_node, spin_until, model) -> None:
    node = make_node(InverseNode)
    probe = make_node("probe")
    targets = probe.create_publisher(PoseStamped, "catheter/target_tip", latched_qos(10))
    field = probe.create_publisher(type(field_msg(0)), "magnetic_field", 10)
    received: list[MarkerArray] = []
    reached: list[PoseStamped] = []
    probe.create_subscription(MarkerArray, "catheter/target_markers", received.append, state_qos())
    probe.create_subscription(PoseStamped, "catheter/target_tip_reached", reached.append, state_qos())
    assert spin_until(executor, lambda: targets.get_subscription_count() and field.get_subscription_count()
                      and node.markers_publisher.get_subscription_count())  # fmt: skip
    field.publish(field_msg(0))
    assert spin_until(executor, lambda: node.has_field)

    goal = model.solve({"distal_axial": 0.08, "distal_side_y": 0.05}, FIELD).tip_position
    far = np.array([0.2, 0.0, 0.05])  # beyond the catheter's length
    for stamp, target, status in ((1, goal, "reached"), (2, far, "closest")):
        stamp_msg = conversions.time_msg(stamp * 10**9)
        targets.publish(conversions.pose_stamped(target, np.eye(3), FRAME, stamp_msg))
        assert spin_until(executor, lambda s=stamp: received and received[-1].markers[0].header.stamp.sec == s, 10.0)
        found = by_key(received[-1])
        sphere, tip, text = (found[(markers.NS_TARGET, i)] for i in range(3))
        assert sphere.type == tip.type == Marker.SPHERE
        np.testing.assert_allclose(xyz([sphere.pose.position])[0], target, atol=1e-12)
        assert same_colour(tip, markers.STATUS_COLOURS[status]) and rgb(sphere) == rgb(tip)
        assert text.text.startswith(status)
        result = node.last_result
        assert result.status == status
        np.testing.assert_allclose(xyz([tip.pose.position])[0], result.tip_position, atol=1e-12)
    # The reached tip is the one the command gives; the closest one was not commanded.
    assert len(reached) == 1
    assert np.linalg.norm(conversions.pose_arrays(reached[0])[0][0] - goal) <= 1e-5


def test_target_markers_colour_each_status_and_drop_a_missing_tip() -> None:
    builder = markers.TargetMarkers(FRAME)
    colours = set()
    for status in ("reached", "closest", "failed"):
        array = builder.fill(np.array([0.0, 0.01, 0.15]), None, status, conversions.time_msg(0))
        target, tip, _ = array.markers
        assert tip.action == Marker.DELETE and target.action == Marker.ADD
        assert rgb(target) == rgb(markers.STATUS_COLOURS[status]) and target.color.a < 1.0  # translucent
        colours.add(rgb(target))
    assert len(colours) == 3
    with pytest.raises(ValueError, match="status must be one of"):
        builder.fill(np.zeros(3), None, "unknown", conversions.time_msg(0))


def test_measured_marker_builder() -> None:
    tip = np.array([-0.03, 0.001, 0.15])
    path = np.column_stack([np.zeros(5), np.zeros(5), np.linspace(0.0, 0.15, 5)])
    stamp = conversions.time_msg(7 * 10**9)
    array = markers.measured_markers(tip, path, "scanner", stamp)
    sphere, line = array.markers
    assert [(m.ns, m.id) for m in array.markers] == [(markers.NS_MEASURED, 0), (markers.NS_MEASURED, 1)]
    assert all(m.header.frame_id == "scanner" and m.header.stamp.sec == 7 for m in array.markers)
    assert sphere.type == Marker.SPHERE and sphere.action == Marker.ADD
    np.testing.assert_array_equal(xyz([sphere.pose.position])[0], tip)
    assert line.type == Marker.LINE_STRIP and line.scale.x == markers.MEASURED_LINE_WIDTH
    np.testing.assert_array_equal(xyz(line.points), path)
    # Without a path the line is deleted under the same id.
    sphere, line = markers.measured_markers(tip, None, "scanner", stamp).markers
    assert line.action == Marker.DELETE and (line.ns, line.id) == (markers.NS_MEASURED, 1)
    for bad_tip, bad_path, match in (([np.nan, 0, 0], None, "measured tip"), (tip, path[:1], "measured path")):
        with pytest.raises(ValueError, match=match):
            markers.measured_markers(np.asarray(bad_tip, dtype=float), bad_path, "scanner", stamp)


@pytest.mark.slow  # wall-clock heavy: .ci/run must stay under 8 min (python -m pytest -m slow)
def test_recorded_demo_session_holds_decodable_markers(tmp_path: Path, localhost_domain: int) -> None:
    """``magcath record`` (every topic of the package) running while ``magcath demo`` runs."""
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(localhost_domain),
           "PYTHONPATH": str(ROOT)}  # fmt: skip
    out = tmp_path / "watched.mcap"
    cli = [sys.executable, "-m", "magcath_ros.cli"]
    recorder = subprocess.Popen([*cli, "record", "-o", str(out)], env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while "recording to" not in recorder.stderr.readline():
            assert recorder.poll() is None and time.monotonic() < deadline, "recorder did not start"
        # Half speed: 5.3 s of playback, so that the recorder finds the demo's model node (discovery
        # between processes sometimes takes 2-3 s) while most of the session is still to come.
        demo = subprocess.run([*cli, "demo", "--out-dir", str(tmp_path), "--rate", "0.5"], env=env,
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert demo.returncode == 0, demo.stderr
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=10) == 0
    finally:
        recorder.kill()
        recorder.stderr.close()

    with AnyReader([out]) as reader:  # the independent reader
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/catheter/markers"] == "visualization_msgs/msg/MarkerArray"
        decoded: dict[str, list] = {"/catheter/markers": [], "/catheter/path": []}
        for connection, _, raw in reader.messages([c for c in reader.connections if c.topic in decoded]):
            decoded[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    shapes = [m for m in decoded["/catheter/markers"] if len(m.markers) > 1]
    assert shapes, [len(m.markers) for m in decoded["/catheter/markers"]]
    paths = {(p.header.stamp.sec, p.header.stamp.nanosec): p for p in decoded["/catheter/path"]}
    diameter = load_catheter(ROOT / "msg_config" / "prototype.yaml").tube.outer_diameter
    for array in shapes:  # every recorded shape is that of the recorded Path with its stamp
        stamp = array.markers[0].header.stamp
        path = paths[(stamp.sec, stamp.nanosec)]
        check_tube_is_path(array, xyz([p.pose.position for p in path.poses]), diameter)
    last = by_key(shapes[-1])
    assert last[(markers.NS_FIELD, 1)].text.startswith("B = 3.000 T")
    assert rgb(last[(markers.NS_COIL_SETS, 1)]) != (1.0, 1.0, 1.0)  # the demo ends with current in the distal set


def test_the_scanner_simulator_draws_the_measured_tip_and_path_while_subscribed(
    executor, make_node, spin_until
) -> None:
    from rclpy.parameter import Parameter

    from magcath_ros.nodes.scanner_sim import ScannerSimNode

    overrides = [Parameter("segments", value=20), Parameter("frame_rate", value=20.0)]
    sim = make_node(ScannerSimNode, parameter_overrides=overrides)
    probe = make_node("probe")
    tips, paths, drawn = [], [], []
    probe.create_subscription(PoseStamped, "catheter/measured_tip", tips.append, 100)
    probe.create_subscription(PathMsg, "catheter/measured_path", paths.append, 100)
    assert spin_until(executor, lambda: len(tips) >= 2)
    assert sim.markers_publisher.get_subscription_count() == 0  # nobody watches: nothing built, nothing sent
    probe.create_subscription(MarkerArray, "catheter/measured_markers", drawn.append, state_qos())
    assert spin_until(executor, lambda: len(drawn) >= 3)
    last = drawn[-1]
    sphere, line = last.markers
    assert (sphere.ns, sphere.id, line.id) == (markers.NS_MEASURED, 0, 1)
    assert sphere.header.frame_id == "catheter_base" and line.header.frame_id == "catheter_base"
    # The sphere is a measured tip the simulator published, at the same image stamp.
    match = [t for t in tips if t.header.stamp == sphere.header.stamp]
    assert match, "no measured tip with the markers' stamp"
    tip = match[0].pose.position
    assert (sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z) == (tip.x, tip.y, tip.z)
    path = next(p for p in paths if p.header.stamp == line.header.stamp)
    assert [(q.x, q.y, q.z) for q in line.points] == [
        (p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in path.poses
    ]
