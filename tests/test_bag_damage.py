"""Damaged sessions (issue 10, items 4, 8 and 12): recover keeps every readable message,
every reader says in one line which file and what is wrong, the bag layer stands alone."""

from __future__ import annotations

import ast
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rclpy.qos import QoSProfile
from rosbags.highlevel import AnyReader

from magcath_ros.bag import mcap_io
from magcath_ros.bag import qos as bag_qos
from magcath_ros.cli import main as magcath
from magcath_ros.nodes import qos as node_qos

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "bags" / "case_1a.mcap"  # 45 messages: 18 currents, 18 fields, 9 measured shapes


@pytest.fixture(scope="module")
def chunked(tmp_path_factory) -> Path:
    """case_1a re-written with a chunk per second of log time (as the recorder writes them): 18 chunks."""
    out = tmp_path_factory.mktemp("chunked") / "case_1a.mcap"
    reader = mcap_io.SessionReader(CASE)
    with mcap_io.SessionWriter(out, flush_interval_s=1.0) as writer:
        for name, info in reader.topics.items():
            writer.add_topic(name, info.type_name, info.offered_qos_profiles, schema_text=info.schema_text)
        for m in reader.messages():
            writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    return out


def chunk_offsets(path: Path) -> list[tuple[int, int]]:
    with open(path, "rb") as stream:
        return [(c.chunk_start_offset, c.chunk_length) for c in make_reader(stream).get_summary().chunk_indexes]


def flip(path: Path, out: Path, position: int) -> Path:
    data = bytearray(path.read_bytes())
    data[position] ^= 0xFF
    out.write_bytes(data)
    return out


def in_chunk(chunk: tuple[int, int], fraction: float) -> int:
    """A byte in the compressed data of a chunk (they fill the end of the record)."""
    start, length = chunk
    return start + length - 1 - int((length - 80) * (1.0 - fraction))


# One flipped byte gives either a zstd error or a CRC mismatch, depending on where it falls.
@pytest.mark.parametrize(("chunk", "fraction"), [(0, 0.5), (0, 0.8), (3, 0.5)], ids=["first-crc", "first-zstd", "4th"])
def test_a_damaged_chunk_loses_only_its_own_messages(chunked, tmp_path, capsys, chunk, fraction) -> None:
    chunks = chunk_offsets(chunked)
    assert len(chunks) == 18
    broken = flip(chunked, tmp_path / "broken.mcap", in_chunk(chunks[chunk], fraction))
    original = list(mcap_io.read_messages(chunked))

    # Every reader: one line naming the file, the chunk's byte offset and what is wrong.
    with pytest.raises(ValueError, match=rf"broken\.mcap: the chunk at byte {chunks[chunk][0]} is damaged: its ") as e:
        list(mcap_io.read_messages(broken))
    assert "\n" not in str(e.value) and "bag recover" in str(e.value)
    assert magcath(["evaluate", str(broken), "--no-plot", "--quiet", "--segments", "5"]) == 1
    assert magcath(["replay", str(broken), "--rate", "100", "--no-wait-for-subscribers"]) == 1
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 2 and all(f"chunk at byte {chunks[chunk][0]} is damaged" in line for line in errors), errors

    fixed = tmp_path / "fixed.mcap"
    assert magcath(["bag", "recover", str(broken), str(fixed)]) == 0
    printed = capsys.readouterr().out
    report = mcap_io.recover(broken, tmp_path / "again.mcap")
    (skipped,) = report.skipped
    assert skipped.offset == chunks[chunk][0] and f"skipped byte {skipped.offset}" in printed
    lost = sum(skipped.lost.values())
    assert 1 <= lost <= 3 and report.message_count == len(original) - lost == 45 - lost
    # What was kept is exactly the other chunks' messages, readable by an independent reader.
    with AnyReader([fixed]) as reader:
        kept = [(c.topic, t) for c, t, _ in reader.messages()]
    expected = [(m.topic, m.log_time_ns) for m in original]
    assert len(kept) == report.message_count and set(kept) <= set(expected)
    missing = [item for item in expected if item not in kept]
    assert {t: sum(1 for topic, _ in missing if topic == t) for t, _ in missing} == skipped.lost


def summary_start(data: bytes) -> int:
    footer = len(data) - 8 - 29
    return struct.unpack("<Q", data[footer + 9 : footer + 17])[0]


@pytest.mark.parametrize("damage", ["not-utf8", "length"])
def test_a_damaged_summary_is_one_line_in_every_reader(tmp_path, capsys, damage) -> None:
    data = bytearray(CASE.read_bytes())
    start = summary_start(bytes(data))
    if damage == "not-utf8":  # a channel's topic name in the summary
        i = data.index(b"/coil_currents", start)
        data[i + 1 : i + 3] = b"\xc3\x28"
        words = "is not UTF-8 text"
    else:  # the length field of the summary's first record
        data[start + 8] = 0x7F
        words = "its length field says"
    broken = tmp_path / "summary.mcap"
    broken.write_bytes(data)
    for command in (["bag", "info"], ["evaluate", "--no-plot", "--quiet"], ["fit", "--quiet", "-o", "x.yaml"]):
        assert magcath([*command, str(broken)]) == 1
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert f"{broken}: corrupt MCAP summary section: the " in line and words in line, line
    fixed = tmp_path / "fixed.mcap"
    assert mcap_io.recover(broken, fixed).message_count == 45  # the data section is intact


def test_recover_refuses_an_existing_output(tmp_path, capsys) -> None:
    fixed = tmp_path / "fixed.mcap"
    fixed.write_bytes(b"keep me")
    assert magcath(["bag", "recover", str(CASE), str(fixed)]) == 1
    assert "--overwrite" in capsys.readouterr().err and fixed.read_bytes() == b"keep me"
    assert magcath(["bag", "recover", str(CASE), str(fixed), "--overwrite"]) == 0
    assert mcap_io.info(fixed).message_count == 45


def test_the_bag_layer_imports_nothing_from_the_nodes() -> None:
    for path in (ROOT / "magcath_ros" / "bag").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [("." * node.level) + (node.module or "")]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            assert not any("nodes" in n.split(".") for n in names), (path.name, names)
    # The QoS YAML the bag layer writes by default is that of rclpy's default publisher.
    assert bag_qos.load_profiles(bag_qos.default_offered_yaml()) == [node_qos.profile_to_dict(QoSProfile(depth=10))]
