"""Recorder and replay nodes, in-process (one context, one executor) and as a process."""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Path as PathMsg
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from magcath_ros.bag import mcap_io
from magcath_ros.nodes import qos as qos_yaml
from magcath_ros.nodes.recorder import Recorder
from magcath_ros.nodes.replay import Replay

ROOT = Path(__file__).resolve().parents[1]
BEST_EFFORT_LATCHED = QoSProfile(
    depth=5, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
T0 = 1_700_000_000_000_000_000


def currents(i: int) -> JointState:
    msg = JointState(name=["distal_axial"], effort=[0.001 * i])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + i, 7
    return msg


def path_msg(i: int) -> PathMsg:
    msg = PathMsg()
    msg.header.frame_id = f"frame{i}"
    msg.header.stamp.sec = 2000 + i
    return msg


def stamp_ns(msg: object) -> int:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    return stamp.sec * 10**9 + stamp.nanosec


# --------------------------------------------------------------------------- recorder


def test_recorder_records_published_messages(tmp_path, executor, make_node, spin_until) -> None:
    out = tmp_path / "rec.mcap"
    probe = make_node("probe")
    pub_currents = probe.create_publisher(JointState, "coil_currents", QoSProfile(depth=10))
    pub_path = probe.create_publisher(PathMsg, "catheter/path", BEST_EFFORT_LATCHED)
    recorder = make_node(Recorder, str(out))  # default topics
    assert spin_until(executor, lambda: len(recorder.recorded_topics) == 2), recorder.recorded_topics
    assert spin_until(executor, lambda: pub_currents.get_subscription_count() and pub_path.get_subscription_count())

    late = probe.create_publisher(PathMsg, "catheter/measured_path", QoSProfile(depth=10))  # appears later
    assert spin_until(executor, lambda: "/catheter/measured_path" in recorder.recorded_topics)
    assert spin_until(executor, lambda: late.get_subscription_count() > 0)
    for i in range(10):
        pub_currents.publish(currents(i))
        pub_path.publish(path_msg(i))
        late.publish(path_msg(100 + i))
    assert spin_until(executor, lambda: recorder.message_count == 30), recorder.message_count
    recorder.close()

    with AnyReader([out]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        decoded = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert types == {
        "/coil_currents": "sensor_msgs/msg/JointState",
        "/catheter/path": "nav_msgs/msg/Path",
        "/catheter/measured_path": "nav_msgs/msg/Path",
    }
    by_topic = {t: [m for topic, m in decoded if topic == t] for t in types}
    assert [stamp_ns(m) for m in by_topic["/coil_currents"]] == [stamp_ns(currents(i)) for i in range(10)]
    assert [m.header.frame_id for m in by_topic["/catheter/path"]] == [f"frame{i}" for i in range(10)]
    assert [m.header.stamp.sec for m in by_topic["/catheter/measured_path"]] == [2100 + i for i in range(10)]
    (path_qos,) = qos["/catheter/path"]
    assert (path_qos.reliability.name, path_qos.durability.name) == ("BEST_EFFORT", "TRANSIENT_LOCAL")

    with open(out, "rb") as stream:  # and with the mcap_ros2 decoder
        rows = list(make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(rows) == 30
    assert [m.effort[0] for _, c, _, m in rows if c.topic == "/coil_currents"] == pytest.approx(
        [0.001 * i for i in range(10)]
    )
    log_times = [m.log_time for _, _, m, _ in rows]
    assert log_times == sorted(log_times) and all(m.publish_time <= m.log_time for _, _, m, _ in rows)


def test_closing_records_what_was_received_but_not_yet_taken(tmp_path, executor, make_node, spin_until) -> None:
    """A recorder whose callbacks fell behind (here: no longer spun) loses nothing when it
    stops: closing writes what its subscriptions hold, in the order it was received."""
    out = tmp_path / "behind.mcap"
    probe = make_node("probe")
    pub_currents = probe.create_publisher(JointState, "coil_currents", QoSProfile(depth=50))
    pub_path = probe.create_publisher(PathMsg, "catheter/path", QoSProfile(depth=50))
    recorder = make_node(Recorder, str(out), ["coil_currents", "catheter/path"])
    assert spin_until(executor, lambda: pub_currents.get_subscription_count() and pub_path.get_subscription_count())
    executor.remove_node(recorder)  # its callbacks no longer run
    for i in range(20):
        pub_currents.publish(currents(i))
        pub_path.publish(path_msg(i))
    for publisher in (pub_currents, pub_path):  # delivered: in the recorder's queues
        assert publisher.wait_for_all_acked(Duration(seconds=5.0))
    assert recorder.message_count == 0
    recorder.close()

    with AnyReader([out]) as reader:
        decoded = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    assert [topic for topic, _ in decoded] == ["/coil_currents", "/catheter/path"] * 20  # as received
    assert [stamp_ns(m) for t, m in decoded if t == "/coil_currents"] == [stamp_ns(currents(i)) for i in range(20)]
    assert [m.header.frame_id for t, m in decoded if t == "/catheter/path"] == [f"frame{i}" for i in range(20)]


def test_recorder_needs_an_output(make_node) -> None:
    with pytest.raises(ValueError, match="no output file"):
        make_node(Recorder, "")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_record_command_closes_file_on_signal(tmp_path, sig) -> None:
    out = tmp_path / "signal.mcap"
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "magcath_ros.cli", "record", "-o", str(out), "coil_currents"],
        env=env, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        while "recording to" not in proc.stderr.readline():
            assert proc.poll() is None and time.monotonic() < deadline, "recorder did not start"
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()
        proc.stderr.close()
    assert mcap_io.info(out).message_count == 0  # a complete, valid file


# --------------------------------------------------------------------------- replay


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """20 samples 40 ms apart on two topics; /catheter/path recorded best effort, latched."""
    items = []
    for i in range(20):
        items.append(("/coil_currents", currents(i), T0 + i * 40_000_000))
        items.append(("/catheter/path", path_msg(i), T0 + i * 40_000_000 + 1_000_000))
    path = tmp_path / "replay.mcap"
    mcap_io.write_messages(path, items, qos={"/catheter/path": qos_yaml.profiles_to_yaml([BEST_EFFORT_LATCHED])})
    return path


def collect(probe, topic, msg_type, qos, sink) -> None:
    probe.create_subscription(msg_type, topic, lambda m: sink.append((time.monotonic_ns(), topic, m)), qos)


class ScheduleProbe(Replay):
    """The replay, noting for each message when it was due and when it went out (steady clock, ns)."""

    def __init__(self, *args, **kwargs) -> None:
        self.sent: list[tuple[int, int]] = []
        super().__init__(*args, **kwargs)

    def _publish(self, message) -> None:
        self.sent.append((self._due_mono_ns(message), time.monotonic_ns()))
        super()._publish(message)


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_delivers_in_order_with_timing(session, executor, make_node, spin_until, rate) -> None:
    """Every message in order, each due at the recorded gap over ``rate`` from the first, none sent early.

    Lateness depends on the machine's load and is printed, not bounded (a wall-clock bound failed on a
    loaded CI machine): the schedule is what the replay decides, and that is what is asserted.
    """
    probe = make_node("probe")
    got: list[tuple[int, str, object]] = []
    collect(probe, "/coil_currents", JointState, QoSProfile(depth=100), got)
    collect(probe, "/catheter/path", PathMsg, QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT), got)
    replay = make_node(ScheduleProbe, str(session), rate=rate, wait_for_subscribers=True)
    assert spin_until(executor, lambda: replay.finished and len(got) == 40, timeout=10), len(got)
    assert replay.done.result() == 40

    expected = list(mcap_io.read_deserialized(session))
    assert [(t, m) for _, t, m in got] == [(b.topic, m) for b, m in expected]  # decoded, in order
    due = [d - replay.sent[0][0] for d, _ in replay.sent]
    wanted = [int((b.log_time_ns - expected[0][0].log_time_ns) / rate) for b, _ in expected]
    assert due == wanted  # anchored to the first message: a late one does not shift the rest
    early = [due_ns - sent_ns for due_ns, sent_ns in replay.sent if sent_ns < due_ns - 200_000]
    assert not early, early  # published up to 0.2 ms before it is due (the replay's _EARLY_NS), never sooner
    late = [(sent_ns - due_ns) / 1e6 for due_ns, sent_ns in replay.sent]
    print(f"rate {rate}: sent late by median {statistics.median(late):.2f} ms, max {max(late):.2f} ms")


def test_replay_offers_recorded_qos_and_publishes_clock(session, executor, make_node, spin_until) -> None:
    probe = make_node("probe")
    clocks: list[Clock] = []
    probe.create_subscription(Clock, "/clock", clocks.append, QoSProfile(depth=100))
    got: list[tuple[int, str, object]] = []
    collect(probe, "/coil_currents", JointState, QoSProfile(depth=100), got)
    replay = make_node(Replay, str(session), rate=4.0, clock=True, topics=["coil_currents"],
                       wait_for_subscribers=True)  # fmt: skip
    assert replay.topics == ["/coil_currents"]
    assert spin_until(executor, lambda: replay.finished and len(got) == 20 and len(clocks) >= 20)
    times = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
    assert times == sorted(times) and times[-1] == T0 + 19 * 40_000_000
    assert {t for _, t, _ in got} == {"/coil_currents"}

    latched = make_node(Replay, str(session), topics=["/catheter/path"], rate=100.0, wait_for_subscribers=False)
    (info,) = probe.get_publishers_info_by_topic("/catheter/path")
    assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert spin_until(executor, lambda: latched.finished)


def test_replay_loops_until_stopped(session, executor, make_node, spin_until) -> None:
    probe = make_node("probe")
    got: list[tuple[int, str, object]] = []
    collect(probe, "/coil_currents", JointState, QoSProfile(depth=100), got)
    replay = make_node(Replay, str(session), rate=20.0, loop=True, topics=["/coil_currents"],
                       wait_for_subscribers=True)  # fmt: skip
    assert spin_until(executor, lambda: len(got) >= 45, timeout=10)
    assert not replay.finished
    assert [m for _, _, m in got[20:40]] == [m for _, _, m in got[:20]]


def test_record_what_replay_publishes(session, tmp_path, executor, make_node, spin_until) -> None:
    out = tmp_path / "again.mcap"
    recorder = make_node(Recorder, str(out), ["coil_currents", "catheter/path"])
    replay = make_node(Replay, str(session), rate=5.0, wait_for_subscribers=True)
    assert spin_until(executor, lambda: replay.finished and recorder.message_count == 40, timeout=10)
    recorder.close()
    again = list(mcap_io.read_deserialized(out))
    original = list(mcap_io.read_deserialized(session))
    for topic in ("/coil_currents", "/catheter/path"):  # messages 0.2 ms apart may swap across topics
        assert [m for b, m in again if b.topic == topic] == [m for b, m in original if b.topic == topic]


def test_replay_bad_session_is_a_clear_error(tmp_path, make_node) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"nope")
    with pytest.raises(ValueError, match="not an MCAP file"):
        make_node(Replay, str(bad))
    with pytest.raises(ValueError, match="rate must be positive"):
        make_node(Replay, str(bad), rate=0.0)
