"""MCAP sessions: definitions, writing, independent readers, recovery, info, bad files."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from geometry_msgs.msg import PoseStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState, MagneticField

from magcath_ros.bag import cdr, mcap_io, msgdefs
from magcath_ros.cli import main as magcath
from magcath_ros.nodes import qos as qos_yaml

T0 = 1_700_000_000_000_000_000
STEP = 100_000_000  # 0.1 s of log time between samples


def joint_state(i: int) -> JointState:
    msg = JointState(name=["proximal_axial", "distal_axial"], effort=[0.01 * i, -0.02 * i])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * STEP, 10**9)
    return msg


def path_msg(i: int) -> PathMsg:
    msg = PathMsg()
    msg.header.frame_id = "base"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * STEP + 5, 10**9)
    for k in range(1 + i % 4):
        pose = PoseStamped()
        pose.pose.position.z = 0.01 * k
        msg.poses.append(pose)
    return msg


def sample_items(n: int = 30) -> list[tuple[str, object, int]]:
    """Two topics interleaved, given out of log-time order on purpose."""
    items: list[tuple[str, object, int]] = []
    for i in range(n):
        items.append(("/catheter/path", path_msg(i), T0 + i * STEP + 5))
        items.append(("coil_currents", joint_state(i), T0 + i * STEP))
    return items


@pytest.fixture
def session(tmp_path: Path) -> Path:
    path = tmp_path / "session.mcap"
    mcap_io.write_messages(path, sample_items())
    return path


def stamp_ns(msg: object) -> int:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    return stamp.sec * 10**9 + stamp.nanosec


# --------------------------------------------------------------------------- msgdefs


def test_message_definition_has_each_dependency_once_after_separator() -> None:
    text = msgdefs.message_definition("nav_msgs/msg/Path")
    assert text.startswith(msgdefs.msg_file_text("nav_msgs/msg/Path"))
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert sorted(names) == sorted(
        {"geometry_msgs/PoseStamped", "geometry_msgs/Pose", "geometry_msgs/Point",
         "geometry_msgs/Quaternion", "std_msgs/Header", "builtin_interfaces/Time"}
    )  # fmt: skip
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("MSG: "):
            assert lines[i - 1] == "=" * 80


def test_message_class_and_type_names() -> None:
    assert msgdefs.message_class("sensor_msgs/msg/MagneticField") is MagneticField
    assert msgdefs.message_class("sensor_msgs/MagneticField") is MagneticField
    assert msgdefs.type_name_of(MagneticField()) == "sensor_msgs/msg/MagneticField"
    with pytest.raises(ValueError, match="not a ROS 2 message type name"):
        msgdefs.message_class("not a type")
    with pytest.raises(ValueError, match="not importable"):
        msgdefs.message_class("no_such_msgs/msg/Thing")
    with pytest.raises(LookupError):
        msgdefs.message_definition("sensor_msgs/msg/NoSuchMessage")


# --------------------------------------------------------------------------- writing and reading


def test_written_session_reads_back_with_rosbags(session: Path) -> None:
    with AnyReader([session]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {"/coil_currents": "sensor_msgs/msg/JointState", "/catheter/path": "nav_msgs/msg/Path"}
        decoded = [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert len(decoded) == 60
    assert [t for _, t, _ in decoded] == sorted(t for _, t, _ in decoded)
    for topic, log_time, msg in decoded:
        i = (log_time - T0) // STEP
        assert stamp_ns(msg) == log_time
        if topic == "/coil_currents":
            assert list(msg.effort) == pytest.approx([0.01 * i, -0.02 * i])
        else:
            assert len(msg.poses) == 1 + i % 4
    assert all(len(profiles) == 1 and profiles[0].depth == 10 for profiles in qos.values())


def test_written_session_reads_back_with_mcap_ros2(session: Path) -> None:
    with open(session, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 60
        assert all(index.message_index_offsets for index in summary.chunk_indexes)
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        rows = [(c.topic, m.log_time, d) for _, c, m, d in reader.iter_decoded_messages(log_time_order=True)]
    assert len(rows) == 60
    for topic, log_time, msg in rows:
        assert stamp_ns(msg) == log_time
        assert (topic == "/coil_currents") == hasattr(msg, "effort")


def test_own_reader_yields_log_time_order_and_deserializes(session: Path) -> None:
    rows = list(mcap_io.read_deserialized(session))
    assert [m.log_time_ns for m, _ in rows] == sorted(m.log_time_ns for m, _ in rows)
    assert [m.topic for m, _ in rows[:4]] == ["/coil_currents", "/catheter/path"] * 2
    assert rows[2][1] == joint_state(1)
    only = list(mcap_io.read_messages(session, topics=["/catheter/path"]))
    assert len(only) == 30 and {m.type_name for m in only} == {"nav_msgs/msg/Path"}


def test_offered_qos_metadata_round_trips(tmp_path: Path) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    offered = QoSProfile(
        depth=3, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    path = tmp_path / "qos.mcap"
    mcap_io.write_messages(path, [("/x", joint_state(0), T0)], qos={"/x": qos_yaml.profiles_to_yaml([offered])})
    info = mcap_io.SessionReader(path).topics["/x"]
    assert qos_yaml.profiles_from_yaml(info.offered_qos_profiles) == [offered]
    with AnyReader([path]) as reader:
        (profile,) = reader.connections[0].ext.offered_qos_profiles
    assert (profile.reliability.name, profile.durability.name, profile.depth) == ("BEST_EFFORT", "TRANSIENT_LOCAL", 3)


def test_chunks_close_every_second_of_log_time(tmp_path: Path) -> None:
    path = tmp_path / "chunks.mcap"
    mcap_io.write_messages(path, [("/c", joint_state(i), T0 + i * STEP) for i in range(50)])  # 4.9 s
    with open(path, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 5
    assert all(c.message_end_time - c.message_start_time <= 10**9 for c in chunks)


def test_wall_time_flush_puts_messages_on_disk_before_close(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    writer = mcap_io.SessionWriter(path, flush_interval_s=0.0)
    writer.add_topic("/c", "sensor_msgs/msg/JointState")
    for i in range(3):
        writer.write("/c", cdr.serialize(joint_state(i)), T0 + i)
    assert not writer.maybe_flush()  # each write already flushed (interval 0)
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(path.read_bytes())  # what a hard kill would leave
    report = mcap_io.recover(copy, tmp_path / "fixed.mcap")
    writer.close()
    assert report.message_count == 3 and not report.complete


def test_split_by_duration_and_size(tmp_path: Path) -> None:
    items = [("/c", joint_state(i), T0 + i * STEP) for i in range(40)]  # 3.9 s
    by_time = mcap_io.write_messages(tmp_path / "t.mcap", items, split_duration_ns=10**9)
    assert [p.name for p in by_time] == [f"t_{i}.mcap" for i in range(4)]
    by_size = mcap_io.write_messages(tmp_path / "s.mcap", items, split_size_bytes=2000, flush_interval_s=None)
    assert len(by_size) > 1
    for files in (by_time, by_size):
        rows = list(mcap_io.read_deserialized(files))
        assert [m for _, m in rows] == [msg for _, msg, _ in items]
        assert all(mcap_io.info(p).message_count > 0 for p in files)


@settings(max_examples=40, deadline=None)
@given(
    names=st.lists(st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=5), max_size=4),
    values=st.lists(st.floats(allow_nan=False), max_size=5),
    frame=st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=7),
)
def test_cdr_serialize_has_exact_length(names: list[str], values: list[float], frame: str) -> None:
    msg = JointState(name=names, position=values[:2], velocity=[], effort=values)
    msg.header.frame_id = frame
    data = cdr.serialize(msg)
    assert deserialize_message(data, JointState) == msg
    decoded = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert list(decoded.name) == names and list(decoded.effort) == values


# --------------------------------------------------------------------------- recovery and info


def messages_in_complete_chunks(path: Path, cut: int) -> list[tuple[int, int]]:
    """(channel id, log time) of the messages of chunks wholly before byte ``cut``, by the indexes."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    rows = []
    with open(path, "rb") as stream:
        for index in make_reader(stream).get_summary().chunk_indexes:
            if index.chunk_start_offset + index.chunk_length <= cut:
                stream.seek(index.chunk_start_offset + 9)  # opcode and record length
                chunk = Chunk.read(ReadDataStream(stream))
                rows += [(r.channel_id, r.log_time) for r in breakup_chunk(chunk) if isinstance(r, Message)]
    return rows


def test_recover_truncated_copy_keeps_complete_messages(session: Path, tmp_path: Path, capsys) -> None:
    data = session.read_bytes()
    with open(session, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    cut = chunks[2].chunk_start_offset + chunks[2].chunk_length // 2  # in the middle of the third chunk
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[:cut])
    fixed = tmp_path / "fixed.mcap"
    assert magcath(["bag", "recover", str(broken), str(fixed)]) == 0
    assert "recovered" in capsys.readouterr().out
    complete = messages_in_complete_chunks(session, cut)
    assert len(complete) > 0
    times = {t for _, t in complete}
    expected = [m for m in mcap_io.read_messages(session) if m.log_time_ns in times]
    assert len(expected) == len(complete)
    got = list(mcap_io.read_messages(fixed))
    assert [(m.topic, m.log_time_ns) for m in got] == [(m.topic, m.log_time_ns) for m in expected]
    assert [mcap_io.deserialize(m) for m in got] == [mcap_io.deserialize(m) for m in expected]
    with AnyReader([fixed]) as reader:  # the fixed file is a complete session for others too
        assert sum(1 for _ in reader.messages()) == len(expected)


def test_recover_of_complete_file_keeps_everything(session: Path, tmp_path: Path) -> None:
    report = mcap_io.recover(session, tmp_path / "same.mcap")
    assert report.complete and report.message_count == 60
    assert report.topics == {"/coil_currents": 30, "/catheter/path": 30}


def test_bag_info_output(session: Path, capsys) -> None:
    assert magcath(["bag", "info", str(session)]) == 0
    out = capsys.readouterr().out
    assert "Messages:          60" in out
    assert "Duration:          2.900000005 s" in out
    assert "Topic: /coil_currents | Type: sensor_msgs/msg/JointState | Count: 30" in out
    assert "Topic: /catheter/path | Type: nav_msgs/msg/Path" in out
    info = mcap_io.info(session)
    assert (info.start_ns, info.duration_ns, info.message_count) == (T0, 29 * STEP + 5, 60)


# --------------------------------------------------------------------------- bad files


def write_other_profile(path: Path) -> None:
    writer = Writer(str(path))
    writer.start(profile="ros1", library="test")
    writer.finish()


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (lambda p: p.write_bytes(b"this is not an mcap file at all"), "not an MCAP file"),
        (lambda p: p.write_bytes(b""), "empty file"),
        (lambda p: p.write_bytes(b"\x89MCAP0\r\n\x01\x40"), "no complete header"),
        (write_other_profile, "profile is 'ros1', expected 'ros2'"),
    ],
    ids=["not-mcap", "empty", "cut-header", "ros1-profile"],
)
def test_bad_files_give_clear_errors(tmp_path: Path, make, problem: str, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    make(bad)
    with pytest.raises(ValueError, match=problem) as excinfo:
        mcap_io.SessionReader(bad)
    assert str(bad) in str(excinfo.value)
    assert magcath(["bag", "info", str(bad)]) == 1
    assert problem in capsys.readouterr().err
    if problem != "empty file":
        with pytest.raises(ValueError, match=problem):
            mcap_io.recover(bad, tmp_path / "out.mcap")


def test_truncated_file_error_points_to_recover(session: Path, tmp_path: Path) -> None:
    broken = tmp_path / "cut.mcap"
    broken.write_bytes(session.read_bytes()[:-100])
    with pytest.raises(ValueError, match=r"truncated MCAP file: no footer.*magcath bag recover"):
        mcap_io.info(broken)


def test_missing_file(tmp_path: Path, capsys) -> None:
    with pytest.raises(FileNotFoundError):
        mcap_io.SessionReader(tmp_path / "nope.mcap")
    assert magcath(["bag", "info", str(tmp_path / "nope.mcap")]) == 1
    assert "no such session file" in capsys.readouterr().err


def test_reader_accepts_stream_like_inputs_only_as_paths() -> None:
    with pytest.raises((TypeError, ValueError, OSError)):
        mcap_io.SessionReader(io.BytesIO(b""))  # type: ignore[arg-type]
