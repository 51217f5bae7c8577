"""MCAP sessions in the layout rosbag2 (Jazzy) reads: writing, reading, recovering, info.

A session file is a bare ``.mcap`` with the ``ros2`` profile: one ``cdr`` channel per
topic, a ``ros2msg`` schema per type (full definition, see :mod:`.msgdefs`), the
channel metadata ``offered_qos_profiles`` (rosbag2 YAML list), chunk and message
indexes and a Statistics record. ``ros2 bag info/play``, rosbags, mcap_ros2 and
Foxglove open it without a ``metadata.yaml``.

:class:`SessionWriter` closes a chunk at least every ``flush_interval_s`` of wall
time or log time, so a process killed hard loses about the last second; what was
flushed is rescued by :func:`recover`. :class:`SessionReader` yields
:class:`BagMessage` tuples in log-time order (merged over split files);
:func:`deserialize` turns one into an rclpy message. No rclpy import happens unless
messages are (de)serialized.

Bad files raise :class:`ValueError` naming the file and the problem (not MCAP,
truncated, wrong profile, a damaged summary record or chunk with its byte offset, see
:mod:`.records`); a missing file raises :class:`FileNotFoundError`. A writer never
replaces an existing file unless asked (``overwrite=True``): :class:`FileExistsError`.
"""

from __future__ import annotations

import heapq
import re
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from os import PathLike
from pathlib import Path
from typing import IO, Any, NamedTuple

from mcap.records import Channel, Header, Message, Schema, Statistics
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from magcath_ros.version import package_version

from . import msgdefs, records
from .qos import QOS_METADATA_KEY, default_offered_yaml
from .records import PROFILE

MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
LIBRARY = "magcath_ros"

_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}

StrPath = str | PathLike[str]


class BagMessage(NamedTuple):
    """One recorded message: where, what type, when, and its serialized CDR bytes."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a session: type, message count and the recorded publisher QoS."""

    topic: str
    type_name: str
    message_count: int = 0
    offered_qos_profiles: str = ""
    schema_text: str = ""


@dataclass
class SessionInfo:
    """What ``magcath bag info`` prints."""

    paths: list[Path]
    size_bytes: int
    library: str
    topics: list[TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns if self.message_count else 0

    def format(self) -> str:
        """A ``ros2 bag info``-like text block."""
        lines = [
            f"Files:             {', '.join(str(p) for p in self.paths)}",
            f"Bag size:          {_human_size(self.size_bytes)}",
            f"Storage id:        mcap (profile {PROFILE}, written by {self.library or 'unknown'})",
            f"Duration:          {self.duration_ns / 1e9:.9f} s",
            f"Start:             {_human_time(self.start_ns) if self.message_count else '-'}",
            f"End:               {_human_time(self.end_ns) if self.message_count else '-'}",
            f"Messages:          {self.message_count}",
        ]
        width = max((len(t.topic) for t in self.topics), default=0)
        type_width = max((len(t.type_name) for t in self.topics), default=0)
        for i, topic in enumerate(self.topics):
            label = "Topic information: " if i == 0 else " " * 19
            lines.append(
                f"{label}Topic: {topic.topic:<{width}} | Type: {topic.type_name:<{type_width}} | "
                f"Count: {topic.message_count} | Serialization Format: {MESSAGE_ENCODING}"
            )
        if not self.topics:
            lines.append("Topic information: (none)")
        return "\n".join(lines)


def _human_size(size: int) -> str:
    value = float(size)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.1f} {unit}" if unit != "B" else f"{size} B"
        value /= 1024
    return f"{size} B"  # pragma: no cover


def _human_time(ns: int) -> str:
    stamp = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f UTC")
    return f"{stamp} ({ns // 10**9}.{ns % 10**9:09d})"


# --------------------------------------------------------------------------- writing


@dataclass
class _TopicSpec:
    type_name: str
    schema_text: str
    metadata: dict[str, str]


@dataclass
class _OpenFile:
    """One MCAP file being written and its per-file ids and counters."""

    path: Path
    stream: IO[bytes]
    writer: Writer
    schema_ids: dict[str, int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    first_log_ns: int | None = None
    pending_bytes: int = 0
    chunk_first_log_ns: int | None = None
    chunk_opened_at: float | None = None

    def size_estimate(self) -> int:
        return self.stream.tell() + self.pending_bytes


class SessionWriter:
    """Write a session into an MCAP file (or numbered split files), rosbag2-compatible.

    Args:
        path: the output file. With splitting enabled the files are
            ``<stem>_0.mcap``, ``<stem>_1.mcap``, ... next to it.
        split_size_bytes: start a new file when the current one reaches about this size.
        split_duration_ns: start a new file when a message's log time is this much
            later than the first message of the current file.
        flush_interval_s: close the open chunk once it holds this much wall time or
            log time (``None``: only when ``chunk_size`` is reached).
        compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
        chunk_size: chunk size limit in bytes (uncompressed).
        overwrite: replace existing files; otherwise an existing output (with splitting,
            any ``<stem>_<n>.mcap``) is a :class:`FileExistsError`, raised before anything
            is written.

    Use :meth:`add_topic` once per topic, then :meth:`write`; call :meth:`maybe_flush`
    from a timer so a quiet topic's last messages reach the disk; :meth:`close` (or a
    ``with`` block) writes the indexes and summary. Thread-safe.
    """

    def __init__(
        self,
        path: StrPath,
        *,
        split_size_bytes: int | None = None,
        split_duration_ns: int | None = None,
        flush_interval_s: float | None = 1.0,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        overwrite: bool = False,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, not {compression!r}")
        self._base = Path(path)
        self._split = bool(split_size_bytes) or bool(split_duration_ns)
        self._split_size = split_size_bytes or None
        self._split_duration = split_duration_ns or None
        self._flush_interval = flush_interval_s
        self._compression = _COMPRESSION[compression]
        self._chunk_size = chunk_size
        self._overwrite = overwrite
        if not overwrite:
            refuse_existing(self.existing_outputs())
        self._topics: dict[str, _TopicSpec] = {}
        self._lock = threading.RLock()
        self._paths: list[Path] = []
        self._message_count = 0
        self._closed = False
        self._file = self._open_file()

    # -- public API

    @property
    def paths(self) -> list[Path]:
        """Files written so far (one unless splitting)."""
        return list(self._paths)

    @property
    def message_count(self) -> int:
        return self._message_count

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> type name of the topics added."""
        return {name: spec.type_name for name, spec in self._topics.items()}

    def add_topic(
        self,
        topic: str,
        type_name: str,
        offered_qos_profiles: str = "",
        *,
        schema_text: str | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Declare a topic: its type (``pkg/msg/Type``) and publishers' QoS YAML.

        ``schema_text`` defaults to the installed definition (:func:`msgdefs.message_definition`).
        Adding a topic again with the same type does nothing.

        Raises:
            ValueError: the topic was added with another type, or the type name is bad.
            LookupError: no ``schema_text`` given and the definition is not installed.
        """
        type_name = msgdefs.normalize_type_name(type_name)
        with self._lock:
            self._check_open()
            known = self._topics.get(topic)
            if known is not None:
                if known.type_name != type_name:
                    raise ValueError(f"topic {topic} already recorded as {known.type_name}, not {type_name}")
                return
            text = schema_text if schema_text is not None else msgdefs.message_definition(type_name)
            meta = dict(metadata or {})
            if offered_qos_profiles:
                meta[QOS_METADATA_KEY] = offered_qos_profiles
            self._topics[topic] = _TopicSpec(type_name, text, meta)
            self._register(self._file, topic)

    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None, sequence: int = 0
    ) -> None:
        """Append one serialized (CDR) message of a topic added with :meth:`add_topic`."""
        with self._lock:
            self._check_open()
            if topic not in self._topics:
                raise ValueError(f"topic {topic} was not added to {self._base} (call add_topic first)")
            if self._should_split(log_time_ns):
                self._roll_over()
            out = self._file
            if out.first_log_ns is None:
                out.first_log_ns = log_time_ns
            if out.chunk_first_log_ns is None:
                out.chunk_first_log_ns = log_time_ns
                out.chunk_opened_at = time.monotonic()
            out.writer.add_message(
                channel_id=out.channel_ids[topic],
                log_time=int(log_time_ns),
                data=bytes(data),
                publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                sequence=sequence,
            )
            out.pending_bytes += len(data) + 31
            self._message_count += 1
            self._flush_if_due(log_time_ns)

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than the flush interval (call it from a timer)."""
        with self._lock:
            out = self._file
            if self._closed or out.chunk_opened_at is None or self._flush_interval is None:
                return False
            if time.monotonic() - out.chunk_opened_at < self._flush_interval:
                return False
            self._flush(out)
            return True

    def flush(self) -> None:
        """Close the open chunk and push everything to the operating system now."""
        with self._lock:
            if not self._closed:
                self._flush(self._file)

    def close(self) -> None:
        """Write the indexes, statistics and summary, and close the file. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._finish(self._file)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- internals

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"session {self._base} is closed")

    def existing_outputs(self) -> list[Path]:
        """Files this writer would write that exist already."""
        if not self._split:
            return [self._base] if self._base.exists() else []
        return split_files(self._base)

    def _next_path(self) -> Path:
        if not self._split:
            return self._base
        return self._base.with_name(f"{self._base.stem}_{len(self._paths)}{self._base.suffix or '.mcap'}")

    def _open_file(self) -> _OpenFile:
        path = self._next_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            stream = open(path, "wb" if self._overwrite else "xb")  # noqa: SIM115 - closed in _finish
        except FileExistsError:
            refuse_existing([path])
            raise
        writer = Writer(stream, chunk_size=self._chunk_size, compression=self._compression)
        writer.start(profile=PROFILE, library=_library_identifier())
        stream.flush()  # the header is on disk at once: a killed writer leaves a recoverable file
        out = _OpenFile(path=path, stream=stream, writer=writer)
        self._paths.append(path)
        for topic in self._topics:
            self._register(out, topic)
        return out

    def _register(self, out: _OpenFile, topic: str) -> None:
        spec = self._topics[topic]
        schema_id = out.schema_ids.get(spec.type_name)
        if schema_id is None:
            schema_id = out.writer.register_schema(spec.type_name, SCHEMA_ENCODING, spec.schema_text.encode())
            out.schema_ids[spec.type_name] = schema_id
        out.channel_ids[topic] = out.writer.register_channel(topic, MESSAGE_ENCODING, schema_id, spec.metadata)

    def _should_split(self, log_time_ns: int) -> bool:
        out = self._file
        if out.first_log_ns is None:
            return False
        if self._split_duration and log_time_ns - out.first_log_ns >= self._split_duration:
            return True
        return bool(self._split_size and out.size_estimate() >= self._split_size)

    def _roll_over(self) -> None:
        self._finish(self._file)
        self._file = self._open_file()

    def _flush_if_due(self, log_time_ns: int) -> None:
        out = self._file
        if self._flush_interval is None or out.chunk_first_log_ns is None or out.chunk_opened_at is None:
            return
        log_age = (log_time_ns - out.chunk_first_log_ns) / 1e9
        wall_age = time.monotonic() - out.chunk_opened_at
        if max(log_age, wall_age) >= self._flush_interval:
            self._flush(out)

    def _flush(self, out: _OpenFile) -> None:
        out.writer.flush()
        out.pending_bytes = 0
        out.chunk_first_log_ns = None
        out.chunk_opened_at = None

    @staticmethod
    def _finish(out: _OpenFile) -> None:
        try:
            out.writer.finish()
        finally:
            out.stream.close()


def split_files(base: StrPath) -> list[Path]:
    """The existing files of a split session written to ``base``: ``<stem>_<n><suffix>``."""
    base = Path(base)
    suffix = base.suffix or ".mcap"
    pattern = re.compile(rf"{re.escape(base.stem)}_\d+{re.escape(suffix)}")
    if not base.parent.is_dir():
        return []
    return sorted(p for p in base.parent.iterdir() if pattern.fullmatch(p.name))


def refuse_existing(paths: Sequence[Path]) -> None:
    """``FileExistsError`` naming ``paths`` (if any) and how to replace them."""
    if paths:
        names = ", ".join(str(p) for p in paths[:3]) + (f" and {len(paths) - 3} more" if len(paths) > 3 else "")
        verb = "exists" if len(paths) == 1 else "exist"
        raise FileExistsError(f"{names} already {verb}: not replaced without --overwrite (or give another name)")


def _library_identifier() -> str:
    from mcap.writer import LIBRARY_IDENTIFIER

    return f"{LIBRARY}/{package_version()} {LIBRARY_IDENTIFIER}"


def write_messages(
    path: StrPath,
    messages: Iterable[tuple[Any, ...]],
    *,
    qos: Mapping[str, str] | None = None,
    **writer_options: Any,
) -> list[Path]:
    """Write already-built rclpy messages into a session; returns the files written.

    Args:
        path: the output ``.mcap``.
        messages: ``(topic, message, log_time_ns)`` or
            ``(topic, message, log_time_ns, publish_time_ns)`` items, in any order.
            Relative topic names get a leading ``/`` (rosbag2 records absolute names).
            Messages are serialized with :func:`.cdr.serialize` (exact CDR length).
        qos: topic -> ``offered_qos_profiles`` YAML; topics not in it get one default
            reliable, volatile, keep-last-10 publisher.
        writer_options: passed on to :class:`SessionWriter`.
    """
    from .cdr import serialize

    qos = dict(qos or {})
    default_yaml = default_offered_yaml()
    with SessionWriter(path, **writer_options) as writer:
        for item in messages:
            topic, message, log_time_ns = item[0], item[1], int(item[2])
            publish_time_ns = int(item[3]) if len(item) > 3 else log_time_ns
            topic = topic if topic.startswith("/") else f"/{topic}"
            writer.add_topic(topic, msgdefs.type_name_of(message), qos.get(topic, default_yaml))
            writer.write(topic, serialize(message), log_time_ns, publish_time_ns)
        return writer.paths


# --------------------------------------------------------------------------- reading


def _open_checked(path: StrPath) -> tuple[Path, Header, Summary | None]:
    """Check a session file and read its header and summary (``None`` if it has none)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such session file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: empty file, not an MCAP session")
    with open(path, "rb") as stream:
        header = records.read_header(path, stream)
        summary = records.read_summary(path, stream)
    return path, header, summary


def _scan_summary(path: Path) -> Summary:
    """Build schemas, channels and statistics by reading a file without a summary section."""
    summary = Summary()
    counts: dict[int, int] = {}
    times: list[int] = []
    with open(path, "rb") as stream:
        for record in records.scan(path, stream):
            if isinstance(record, records.Damage):
                raise ValueError(f"{path}: at byte {record.offset}: {record.problem}")
            if isinstance(record, Schema):
                summary.schemas[record.id] = record
            elif isinstance(record, Channel):
                summary.channels[record.id] = record
            elif isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                times.append(record.log_time)
    summary.statistics = Statistics(
        message_count=len(times), schema_count=len(summary.schemas), channel_count=len(summary.channels),
        attachment_count=0, metadata_count=0, chunk_count=0,
        message_start_time=min(times, default=0), message_end_time=max(times, default=0),
        channel_message_counts=counts,
    )  # fmt: skip
    return summary


class SessionReader:
    """Read one session (one file, or the numbered files of a split session).

    Opening checks every file and reads its summary (see the module docstring for the
    errors); :meth:`messages` decompresses and CRC-checks each chunk as it reaches it,
    and raises ``ValueError`` naming the file and the byte offset of a damaged one.
    """

    def __init__(self, paths: StrPath | Sequence[StrPath]) -> None:
        if isinstance(paths, (str, PathLike)):
            paths = [paths]
        self.paths: list[Path] = []
        self._headers: list[Header] = []
        self._summaries: list[Summary] = []
        for given in paths:
            path, header, summary = _open_checked(given)
            self.paths.append(path)
            self._headers.append(header)
            self._summaries.append(summary if summary is not None else _scan_summary(path))
        if not self.paths:
            raise ValueError("no session file given")

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo`, over all files, in first-seen order."""
        merged: dict[str, TopicInfo] = {}
        for summary in self._summaries:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for channel in summary.channels.values():
                schema = summary.schemas.get(channel.schema_id)
                type_name = schema.name if schema else ""
                count = counts.get(channel.id, 0)
                known = merged.get(channel.topic)
                if known is not None:
                    count += known.message_count
                merged[channel.topic] = TopicInfo(
                    topic=channel.topic,
                    type_name=known.type_name if known else type_name,
                    message_count=count,
                    offered_qos_profiles=(known.offered_qos_profiles if known else "")
                    or channel.metadata.get(QOS_METADATA_KEY, ""),
                    schema_text=(known.schema_text if known else "") or (schema.data.decode() if schema else ""),
                )
        return merged

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Every message (of ``topics``, if given) in log-time order, over all files."""
        wanted = None if topics is None else set(topics)
        streams = [_iter_file_messages(p, s, wanted) for p, s in zip(self.paths, self._summaries, strict=True)]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def info(self) -> SessionInfo:
        """Topics, types, counts, start and duration."""
        stats = [s.statistics for s in self._summaries if s.statistics is not None]
        nonempty = [s for s in stats if s.message_count]
        return SessionInfo(
            paths=list(self.paths),
            size_bytes=sum(p.stat().st_size for p in self.paths),
            library=self._headers[0].library,
            topics=list(self.topics.values()),
            message_count=sum(s.message_count for s in stats),
            start_ns=min((s.message_start_time for s in nonempty), default=0),
            end_ns=max((s.message_end_time for s in nonempty), default=0),
        )


def _iter_file_messages(path: Path, summary: Summary, topics: set[str] | None) -> Iterator[BagMessage]:
    """The messages of one file in log-time order (file order among equal times).

    Chunks are opened in the order of their first message time and their messages
    held in a heap until no unopened chunk can hold an earlier one, as the mcap
    library's indexed reader does. A file without chunk indexes is read from the start.
    """
    channels = {cid: c for cid, c in summary.channels.items() if topics is None or c.topic in topics}

    def bag_message(record: Message) -> BagMessage:
        channel = channels[record.channel_id]
        schema = summary.schemas.get(channel.schema_id)
        return BagMessage(channel.topic, schema.name if schema else "", record.log_time, record.publish_time,
                          record.data)  # fmt: skip

    with open(path, "rb") as stream:
        if not summary.chunk_indexes:
            found = []
            for record in records.scan(path, stream):
                if isinstance(record, records.Damage):
                    raise ValueError(f"{path}: at byte {record.offset}: {record.problem}")
                if isinstance(record, Message) and record.channel_id in channels:
                    found.append(record)
            yield from (bag_message(r) for r in sorted(found, key=lambda r: r.log_time))
            return
        queue: list[tuple[int, int, int, int, Any]] = []
        for index in summary.chunk_indexes:
            if not index.message_index_offsets or channels.keys() & index.message_index_offsets.keys():
                heapq.heappush(queue, (index.message_start_time, 0, index.chunk_start_offset, 0, None))
        while queue:
            _time, kind, offset, _position, record = heapq.heappop(queue)
            if kind == 1:
                yield bag_message(record)
                continue
            for i, inner in enumerate(records.read_chunk(path, stream, offset)):
                if isinstance(inner, Message) and inner.channel_id in channels:
                    heapq.heappush(queue, (inner.log_time, 1, offset, i, inner))


def read_messages(paths: StrPath | Sequence[StrPath], topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Shorthand for ``SessionReader(paths).messages(topics)``."""
    return SessionReader(paths).messages(topics)


def deserialize(message: BagMessage) -> Any:
    """The rclpy message of a :class:`BagMessage` (needs rclpy and the message package).

    Raises:
        ValueError: the bytes are not a CDR message of its type (rclpy raises a bare
            exception type for bad CDR; this names the type and keeps rclpy's words).
    """
    from rclpy.serialization import deserialize_message

    msg_type = msgdefs.message_class(message.type_name)
    try:
        return deserialize_message(message.data, msg_type)
    except Exception as exc:
        raise ValueError(f"cannot decode the {message.type_name} message ({exc})") from exc


def read_deserialized(
    paths: StrPath | Sequence[StrPath], topics: Iterable[str] | None = None
) -> Iterator[tuple[BagMessage, Any]]:
    """``(BagMessage, rclpy message)`` pairs in log-time order."""
    for message in read_messages(paths, topics):
        yield message, deserialize(message)


def info(path: StrPath | Sequence[StrPath]) -> SessionInfo:
    """Topics, types, counts, start and duration of a session."""
    return SessionReader(path).info()


# --------------------------------------------------------------------------- recovery


@dataclass(frozen=True)
class Skipped:
    """A part of the broken file that :func:`recover` could not read."""

    offset: int | None  # byte offset in the broken file (None: not one place)
    problem: str
    lost: dict[str, int]  # topic -> messages it held (empty when unknown)

    def format(self) -> str:
        where = f"skipped byte {self.offset}" if self.offset is not None else "skipped"
        held = ", ".join(f"{t} {n}" for t, n in self.lost.items())
        return f"{where}: {self.problem}" + (f"; it held {held}" if held else "")


@dataclass
class RecoverReport:
    """What :func:`recover` rescued, and what it skipped."""

    fixed: Path
    message_count: int
    topics: dict[str, int]
    skipped: list[Skipped]

    @property
    def complete(self) -> bool:
        """Whether every part of the broken file was read."""
        return not self.skipped

    @property
    def lost(self) -> dict[str, int]:
        """Topic -> messages known to be lost (from the message indexes of damaged chunks)."""
        out: dict[str, int] = {}
        for part in self.skipped:
            for topic, count in part.lost.items():
                out[topic] = out.get(topic, 0) + count
        return out

    def format(self) -> str:
        per_topic = ", ".join(f"{t}: {n}" for t, n in self.topics.items()) or "none"
        state = "the file was complete" if self.complete else f"{len(self.skipped)} damaged part(s) skipped"
        lines = [f"recovered {self.message_count} messages into {self.fixed} ({state}); per topic: {per_topic}"]
        lines += [f"  {part.format()}" for part in self.skipped]
        return "\n".join(lines)


def _readable_summary(path: Path) -> Summary | None:
    """The summary section if it can be read, else ``None`` (recovery does without it)."""
    try:
        with open(path, "rb") as stream:
            return records.read_summary(path, stream)
    except (ValueError, OSError):
        return None


def recover(broken: StrPath, fixed: StrPath, *, overwrite: bool = False) -> RecoverReport:
    """Rewrite every readable message of a truncated or damaged session into ``fixed``.

    ``broken`` is read from the start (:func:`.records.scan`): a file whose writer was
    killed yields every chunk it flushed; a chunk that does not decompress or fails its
    CRC is skipped with the topics and counts of its messages, and reading goes on. The
    summary section, when readable, supplies the schemas and channels of a damaged first
    chunk and where the next chunk starts after damaged framing. Schemas, channels, QoS
    metadata and times are kept; ``fixed`` gets fresh indexes and a summary.

    Raises:
        ValueError: ``broken`` is not a ros2-profile MCAP file, or is ``fixed`` itself.
        FileNotFoundError: ``broken`` does not exist.
        FileExistsError: ``fixed`` exists and ``overwrite`` is false.
    """
    broken, fixed = Path(broken), Path(fixed)
    if not broken.is_file():
        raise FileNotFoundError(f"{broken}: no such session file")
    if fixed.exists() and fixed.resolve() == broken.resolve():
        raise ValueError(f"{broken}: recover needs a different output file")
    with open(broken, "rb") as stream:
        records.read_header(broken, stream)
    summary = _readable_summary(broken)
    schemas: dict[int, Schema] = dict(summary.schemas) if summary else {}
    channels: dict[int, Channel] = dict(summary.channels) if summary else {}
    resync = [c.chunk_start_offset for c in summary.chunk_indexes] if summary else []
    counts: dict[str, int] = {}
    damages: list[records.Damage] = []
    orphans = 0  # messages whose channel is defined nowhere readable
    with SessionWriter(fixed, overwrite=overwrite) as writer, open(broken, "rb") as stream:
        for record in records.scan(broken, stream, resync):
            if isinstance(record, records.Damage):
                damages.append(record)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                topic = _recover_topic(writer, record, channels, schemas)
                if topic is None:
                    orphans += 1
                    continue
                writer.write(topic, record.data, record.log_time, record.publish_time, record.sequence)
                counts[topic] = counts.get(topic, 0) + 1
    skipped = [
        Skipped(d.offset, d.problem, {_topic_name(cid, channels): n for cid, n in d.lost.items()}) for d in damages
    ]
    if orphans:
        skipped.append(Skipped(None, f"{orphans} message(s) whose channel is defined in no readable record", {}))
    return RecoverReport(fixed=fixed, message_count=sum(counts.values()), topics=counts, skipped=skipped)


def _topic_name(channel_id: int, channels: Mapping[int, Channel]) -> str:
    channel = channels.get(channel_id)
    return channel.topic if channel is not None else f"(channel {channel_id})"


def _recover_topic(
    writer: SessionWriter, message: Message, channels: Mapping[int, Channel], schemas: Mapping[int, Schema]
) -> str | None:
    """Declare the message's topic in ``writer`` (once); ``None`` if it has no usable schema."""
    channel = channels.get(message.channel_id)
    schema = schemas.get(channel.schema_id) if channel is not None else None
    if channel is None or schema is None:
        return None
    if channel.topic not in writer.topics:
        extra = {k: v for k, v in channel.metadata.items() if k != QOS_METADATA_KEY}
        writer.add_topic(
            channel.topic,
            schema.name,
            channel.metadata.get(QOS_METADATA_KEY, ""),
            schema_text=schema.data.decode("utf-8", errors="replace"),
            metadata=extra,
        )
    return channel.topic
