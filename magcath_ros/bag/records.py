"""MCAP records read one at a time, with every problem said in words and by byte offset.

The ``mcap`` library reads well-formed files; on damaged bytes it raises whatever its
parser or decompressor hits (``ZstdError``, ``CRCValidationError``,
``RecordLengthLimitExceeded``, ``UnicodeDecodeError``, ``struct.error``). This module
reads the file's records itself, so that each problem becomes a sentence naming
where it is and what is wrong:

* :func:`read_header` checks the magic, the Header record and the ``ros2`` profile;
* :func:`read_summary` parses the summary section record by record;
* :func:`read_chunk` reads, decompresses and CRC-checks one chunk;
* :func:`scan` walks the data section from the start and yields its records, with a
  :class:`Damage` in place of each part that cannot be read, going on after a damaged
  chunk (and after damaged framing, when the summary says where the next chunk starts).

Nothing here imports rclpy.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.summary import Summary

PROFILE = "ros2"
MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_PREFIX = 9  # opcode (1 byte) and record length (8 bytes)
_FOOTER_RECORD = _PREFIX + 8 + 8 + 4  # summary start, summary offset start, summary CRC
# What the mcap library raises on malformed bytes (decompressors aside, see read_chunk).
PARSE_ERRORS = (McapError, struct.error, EOFError, UnicodeDecodeError, ValueError, KeyError, MemoryError)
_KINDS: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk,
    Opcode.MESSAGE_INDEX: MessageIndex, Opcode.CHUNK_INDEX: ChunkIndex, Opcode.STATISTICS: Statistics,
    Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer,
}  # fmt: skip
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


class FramingError(ValueError):
    """A record's opcode and length cannot be right (cut short, or longer than the file)."""


@dataclass
class Damage:
    """A part of a file that cannot be read: where, what is wrong, what it held.

    ``lost`` maps channel ids to the number of messages the damaged chunk held (from
    the message indexes written after it; empty when unknown). ``resumed`` says
    whether reading went on after it.
    """

    offset: int
    problem: str
    lost: dict[int, int] = field(default_factory=dict)
    resumed: bool = True


def describe(exc: BaseException) -> str:
    """What a parser or decompressor exception means, in words."""
    if isinstance(exc, CRCValidationError):
        return "its CRC does not match its content (the data are damaged)"
    if isinstance(exc, UnicodeDecodeError):
        return "a text field (a name, a type or a definition) is not UTF-8 text"
    if isinstance(exc, FramingError):
        return str(exc)
    if isinstance(exc, (struct.error, EOFError)):
        return "it is cut short (a field runs past the end of the record)"
    name = type(exc).__name__
    if "Zstd" in name or "LZ4" in str(exc) or isinstance(exc, RuntimeError):
        return f"its compressed data do not decompress ({exc})"
    return f"{exc} ({name})" if str(exc) else name


def _kind_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.replace("_", " ").lower()
    except ValueError:
        return f"unknown (opcode 0x{opcode:02x})"


def read_header(path: Path, stream: IO[bytes]) -> Header:
    """The Header record; ``ValueError`` if the file is not a ros2-profile MCAP."""
    if stream.read(len(MAGIC)) != MAGIC:
        raise ValueError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    record = _record_of_kind(stream, Header)
    if record is None:
        raise ValueError(f"{path}: truncated or corrupt MCAP file: no complete header record")
    if record.profile != PROFILE:
        raise ValueError(f"{path}: MCAP profile is {record.profile!r}, expected {PROFILE!r} (a ROS 2 session)")
    return record


def read_frame(stream: IO[bytes], end: int | None = None) -> tuple[int, bytes]:
    """(opcode, body) of the record at the stream's position; :class:`FramingError`
    if it is cut short or claims more bytes than there are up to ``end``."""
    start = stream.tell()
    prefix = stream.read(_PREFIX)
    if len(prefix) < _PREFIX:
        raise FramingError("the file ends inside a record's opcode and length (the file is truncated)")
    opcode, length = struct.unpack("<BQ", prefix)
    if end is not None and start + _PREFIX + length > end:
        raise FramingError(
            f"its length field says {length} bytes, more than the {max(end - start - _PREFIX, 0)} bytes left"
        )
    body = stream.read(length)
    if len(body) < length:
        raise FramingError(f"the file ends inside a {_kind_name(opcode)} record ({len(body)} of {length} bytes)")
    return opcode, body


def parse(opcode: int, body: bytes) -> McapRecord | None:
    """The record of one frame, ``None`` for a kind this package does not read."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    kind = _KINDS.get(opcode)
    return kind.read(stream) if kind is not None else None


def _record_of_kind(stream: IO[bytes], kind: type) -> Any:
    """The record at the stream's position if it is a complete, readable ``kind`` record, else ``None``."""
    try:
        record = parse(*read_frame(stream))
    except PARSE_ERRORS:
        return None
    return record if isinstance(record, kind) else None


def _file_size(stream: IO[bytes]) -> int:
    here = stream.tell()
    size = stream.seek(0, io.SEEK_END)
    stream.seek(here)
    return size


def read_footer(path: Path, stream: IO[bytes]) -> Footer:
    """The Footer record before the closing magic; ``ValueError`` if there is none."""
    size = _file_size(stream)
    stream.seek(size - len(MAGIC))
    if size < 2 * len(MAGIC) + _FOOTER_RECORD or stream.read(len(MAGIC)) != MAGIC:
        raise ValueError(
            f"{path}: truncated MCAP file: no footer (the writer was not closed); "
            f"`magcath bag recover {path} FIXED.mcap` keeps its complete messages"
        )
    stream.seek(size - len(MAGIC) - _FOOTER_RECORD)
    footer = _record_of_kind(stream, Footer)
    if footer is None:
        raise ValueError(f"{path}: corrupt MCAP file: the footer record before the closing magic is damaged")
    return footer


def read_summary(path: Path, stream: IO[bytes]) -> Summary | None:
    """The summary section (schemas, channels, statistics, chunk indexes); ``None``
    if the file has none. ``ValueError`` naming the damaged record's byte offset."""
    footer = read_footer(path, stream)
    if footer.summary_start == 0:
        return None
    end = _file_size(stream) - len(MAGIC) - _FOOTER_RECORD
    summary = Summary()
    stream.seek(footer.summary_start)
    while stream.tell() < end:
        offset = stream.tell()
        what = "record"
        try:
            opcode, body = read_frame(stream, end)
            what = f"{_kind_name(opcode)} record"
            record = parse(opcode, body)
        except PARSE_ERRORS as exc:
            raise ValueError(
                f"{path}: corrupt MCAP summary section: the {what} at byte {offset} cannot be read: "
                f"{describe(exc)}; `magcath bag recover {path} FIXED.mcap` rebuilds it"
            ) from None
        if isinstance(record, Schema):
            summary.schemas[record.id] = record
        elif isinstance(record, Channel):
            summary.channels[record.id] = record
        elif isinstance(record, Statistics):
            summary.statistics = record
        elif isinstance(record, ChunkIndex):
            summary.chunk_indexes.append(record)
    return summary


def read_chunk(path: Path, stream: IO[bytes], offset: int) -> list[McapRecord]:
    """The records of the chunk at ``offset``, decompressed and CRC-checked;
    ``ValueError`` naming the file, the offset and the problem."""
    stream.seek(offset)
    try:
        return open_chunk(*read_frame(stream, _file_size(stream)))
    except Exception as exc:  # the decompressors raise types of their own (see open_chunk)
        raise ValueError(
            f"{path}: the chunk at byte {offset} is damaged: {describe(exc)}; "
            f"`magcath bag recover {path} FIXED.mcap` keeps every message of the other chunks"
        ) from None


def open_chunk(opcode: int, body: bytes) -> list[McapRecord]:
    """The records inside a chunk frame, CRC-checked.

    Raises whatever the parser or the decompressor raises on damaged bytes
    (zstandard's ``ZstdError``, lz4's ``RuntimeError``, ``CRCValidationError``...):
    callers turn it into words with :func:`describe`.
    """
    chunk = parse(opcode, body)
    if not isinstance(chunk, Chunk):
        raise FramingError(f"a {_kind_name(opcode)} record where the index says a chunk starts")
    return [r for r in breakup_chunk(chunk, validate_crc=True) if r is not None]


def scan(path: Path, stream: IO[bytes], resync: Sequence[int] = ()) -> Iterator[McapRecord | Damage]:
    """Every readable record of the data section, from the start, chunks opened.

    A chunk that does not decompress or fails its CRC becomes one :class:`Damage`
    (with the message counts of the message indexes after it), and reading goes on
    with the next record. Damaged framing (a length past the end, an unknown opcode)
    continues at the next chunk start in ``resync`` (the chunk offsets of the summary,
    when it is readable), else ends the scan. Ends at DataEnd or the footer.
    """
    read_header(path, stream)
    size = _file_size(stream)
    pending: Damage | None = None  # a damaged chunk whose message indexes may follow
    while True:
        offset = stream.tell()
        if offset >= size:
            if pending is not None:
                yield pending
            yield Damage(offset, "the file ends there, without a footer (its writer did not close it)", resumed=False)
            return
        try:
            opcode, body = read_frame(stream, size)
            if opcode not in _KNOWN_OPCODES:
                raise FramingError(f"it has an unknown opcode 0x{opcode:02x}")
        except FramingError as exc:
            if pending is not None:
                yield pending
                pending = None
            following = next((s for s in sorted(resync) if s > offset), None)
            yield Damage(offset, f"the record there cannot be read: {exc}", resumed=following is not None)
            if following is None:
                return
            stream.seek(following)
            continue
        if opcode == Opcode.MESSAGE_INDEX and pending is not None:
            try:
                index = parse(opcode, body)
                pending.lost[index.channel_id] = len(index.records)
            except PARSE_ERRORS:
                pass  # a damaged index of a damaged chunk: its count stays unknown
            continue
        if pending is not None:
            yield pending
            pending = None
        if opcode == Opcode.CHUNK:
            try:
                yield from open_chunk(opcode, body)
            except Exception as exc:  # decompressor errors, see open_chunk
                pending = Damage(offset, f"the chunk there is damaged: {describe(exc)}")
            continue
        try:
            record = parse(opcode, body)
        except PARSE_ERRORS as exc:
            yield Damage(offset, f"the {_kind_name(opcode)} record there is damaged: {describe(exc)}")
            continue
        if isinstance(record, (DataEnd, Footer)):
            return
        if record is not None:
            yield record
