"""Writing and reading wastedepth recordings as MCAP files, with the ``mcap`` library.

:class:`RecordingWriter` writes what ``wastedepth record`` receives (the layout is
:mod:`wastedepth.recording`'s), and with ``view`` the Foxglove channels of
:mod:`wastedepth.foxglove`. :func:`open_recording` checks a file and returns a
:class:`Recording` whose :meth:`~Recording.messages` yields :class:`~wastedepth.recording.Recorded`
tuples in recorded (log time) order, as often as asked. Readers and writers take streams (the
writer) or paths (the reader, which reopens the file for every pass, so a replay can loop).

A file that is not MCAP, an MCAP without a finished summary (a recorder killed before it could
finish, a truncated copy), one with a corrupt chunk, or an MCAP that is not a wastedepth recording
raises :class:`RecordingError` with one line naming the file and the problem. ``mcap`` is the
optional dependency of the ``record`` extra.
"""

from __future__ import annotations

import json
import os
import struct
from collections import Counter
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from wastedepth import __version__, foxglove
from wastedepth.errors import InputError
from wastedepth.recording import (
    FORMAT_VERSION,
    MCAP_MAGIC,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCHEMA_ENCODING,
    VIEW_ENCODING,
    Recorded,
    RecordingError,
    message_type_of,
    metadata,
    schema_data,
    schema_name,
    view_topic,
)
from wastedepth.schemas import keys
from wastedepth.schemas.codec import RejectedMessage, decode_any

PROFILE = "wastedepth"
# Chunk compressions (``zstd`` smallest; ``lz4`` cheapest in CPU; ``none``).
COMPRESSIONS = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

# What the mcap library raises on a damaged or truncated file: it reads with struct and slices,
# so not everything is an McapError; zstandard raises ZstdError and lz4 RuntimeError for a chunk
# that does not decompress.
_READ_ERRORS = (
    McapError,
    ZstdError,
    RuntimeError,
    struct.error,
    EOFError,
    ValueError,
    KeyError,
    IndexError,
)


# ----------------------------------------------------------------------------------- writing


@dataclass
class WriteStats:
    """What a writer wrote: messages per key, rejected payloads by reason, view messages per
    topic, and the first and last log times (ns; 0 when nothing was written)."""

    messages: Counter = field(default_factory=Counter)
    rejected: Counter = field(default_factory=Counter)
    view: Counter = field(default_factory=Counter)
    view_errors: int = 0
    bytes: int = 0
    start_ns: int = 0
    end_ns: int = 0


class RecordingWriter:
    """Writes received wire messages into an MCAP stream, one channel per (key, message type).

    Each payload is decoded once (to learn its type and stamp, and to reject what is not a valid
    wastedepth message, counted by reason in :attr:`stats`) and written untouched. With ``view``,
    the RGB stream, the LiDAR scans and the objects are also written as Foxglove JSON messages
    (raw RGB is JPEG-compressed at ``jpeg_quality`` for that channel only). Chunks are compressed
    with ``compression`` (:data:`COMPRESSIONS`). Not thread-safe: one thread writes. Call
    :meth:`finish` once; it writes the summary and indexes (the stream stays open, the caller
    closes it).
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        robot: str,
        view: bool = False,
        jpeg_quality: int = 80,
        compression: str = "zstd",
        chunk_size: int = 4 * 1024 * 1024,
    ):
        self.view = view
        self.jpeg_quality = jpeg_quality
        self.stats = WriteStats()
        if compression not in COMPRESSIONS:
            raise InputError(f"compression {compression!r}: expected one of {sorted(COMPRESSIONS)}")
        self._w = Writer(stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._w.start(profile=PROFILE, library=f"wastedepth {__version__} (mcap python)")
        self._w.add_metadata(METADATA_NAME, metadata(robot, view, __version__))
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: Counter = Counter()
        self._finished = False

    def _channel(self, topic: str, schema: str, encoding: str, schema_text) -> int:
        """The channel id of (``topic``, ``schema``), registering both on first use;
        ``schema_text()`` gives the schema's JSON Schema bytes."""
        cid = self._channels.get((topic, schema))
        if cid is not None:
            return cid
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._w.register_schema(schema, SCHEMA_ENCODING, schema_text())
            self._schemas[schema] = sid
        cid = self._channels[(topic, schema)] = self._w.register_channel(topic, encoding, sid)
        return cid

    def _add(self, cid: int, log_ns: int, data: bytes, publish_ns: int) -> None:
        self._w.add_message(
            cid, log_time=log_ns, data=data, publish_time=publish_ns, sequence=self._seq[cid]
        )
        self._seq[cid] += 1
        s = self.stats
        s.bytes += len(data)
        s.start_ns = log_ns if not s.start_ns else min(s.start_ns, log_ns)
        s.end_ns = max(s.end_ns, log_ns)

    def write(self, key: str, payload: bytes, received_ns: int) -> str | None:
        """Record ``payload`` received on ``key`` at host time ``received_ns``; returns its
        message type, or None when it is not a valid wastedepth message (counted, not written)."""
        try:
            msg = decode_any(payload)
        except RejectedMessage as e:
            self.stats.rejected[e.reason] += 1
            return None
        kind = msg.type
        cid = self._channel(key, schema_name(kind), MESSAGE_ENCODING, lambda: schema_data(kind))
        self._add(cid, received_ns, bytes(payload), msg.stamp_ns)
        self.stats.messages[key] += 1
        if self.view:
            self._write_view(key, msg, received_ns)
        return kind

    def _write_view(self, key: str, msg, received_ns: int) -> None:
        robot = keys.robot_of(key)
        try:
            view = foxglove.view_message(key, msg, self.jpeg_quality)
        except ValueError:  # a frame whose RGB does not decode or encode: no picture of it
            self.stats.view_errors += 1
            return
        if view is None:
            return
        name, schema, out = view
        topic = view_topic(robot, name)
        cid = self._channel(topic, schema, VIEW_ENCODING, lambda: foxglove.schema_text(schema))
        self._add(cid, received_ns, json.dumps(out).encode(), msg.stamp_ns)
        self.stats.view[topic] += 1

    def finish(self) -> WriteStats:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the
        footer: from here on the file is a complete MCAP. Idempotent."""
        if not self._finished:
            self._w.finish()
            self._finished = True
        return self.stats


# ----------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class ChannelInfo:
    """One recorded channel: its key, message type and number of messages."""

    topic: str
    message_type: str
    count: int


@dataclass(frozen=True)
class Recording:
    """A checked wastedepth recording (made by :func:`open_recording`).

    Attributes:
        path: the file.
        channels: the wire channels (view channels excluded), by topic.
        robots: the robot chunks of their keys.
        start_ns, end_ns: first and last log time (ns, the recorder's host clock).
        info: the recording's metadata record.
    """

    path: Path
    channels: tuple[ChannelInfo, ...]
    robots: tuple[str, ...]
    start_ns: int
    end_ns: int
    info: dict

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self.channels)

    def messages(self, types: Collection[str] | None = None) -> Iterator[Recorded]:
        """The recorded wire messages (of the message ``types`` given, else all) in log-time
        order. Raises :class:`RecordingError` at a corrupt chunk."""
        topics = sorted(
            {c.topic for c in self.channels if types is None or c.message_type in types}
        )
        if not topics:
            return
        with _open(self.path) as f:
            reader = SeekingReader(f, validate_crcs=True)
            try:
                for schema, channel, message in reader.iter_messages(topics=topics):
                    kind = None if schema is None else message_type_of(schema.name)
                    if kind is None or channel.message_encoding != MESSAGE_ENCODING:
                        continue
                    if types is not None and kind not in types:
                        continue
                    yield Recorded(message.log_time, channel.topic, bytes(message.data), kind)
            except _READ_ERRORS as e:
                raise RecordingError(f"{self.path}: corrupt MCAP data ({_why(e)})") from None


def _why(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _open(path: Path) -> IO[bytes]:
    try:
        return open(path, "rb")
    except OSError as e:
        raise RecordingError(f"{path}: cannot open ({e.strerror or e})") from None


def open_recording(path: str | os.PathLike) -> Recording:
    """Check that ``path`` is a complete wastedepth recording and describe it.

    Raises :class:`RecordingError` (one line, naming the file) for a missing file, a file that is
    not MCAP, an unfinished or truncated MCAP (no footer: its summary, channels and indexes were
    never written or were cut off), a damaged one, or an MCAP without wastedepth's metadata.
    """
    path = Path(path)
    with _open(path) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (it does not begin with MCAP's magic)")
        f.seek(max(0, size - len(MCAP_MAGIC)))
        if size < 2 * len(MCAP_MAGIC) or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(
                f"{path}: truncated or unfinished MCAP file ({size} bytes, no footer at its end); "
                "was the recorder stopped before it could finish, or the copy cut short?"
            )
        f.seek(0)
        try:
            reader = SeekingReader(f, validate_crcs=True)
            reader.get_header()
            summary = reader.get_summary()
            found = [m.metadata for m in reader.iter_metadata() if m.name == METADATA_NAME]
        except (*_READ_ERRORS, OSError) as e:
            raise RecordingError(f"{path}: damaged MCAP file ({_why(e)})") from None
    info = found[0] if found else None
    if summary is None:
        raise RecordingError(f"{path}: MCAP file without a summary (unfinished recording)")
    if info is None:
        found = ", ".join(sorted({c.topic for c in summary.channels.values()})[:5]) or "none"
        raise RecordingError(
            f"{path}: an MCAP file but not a wastedepth recording (no {METADATA_NAME!r} "
            f"metadata; channels: {found})"
        )
    if info.get("format_version") != FORMAT_VERSION:
        raise RecordingError(
            f"{path}: wastedepth recording format {info.get('format_version')!r}, this reader "
            f"reads {FORMAT_VERSION!r}"
        )
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    channels = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        kind = None if schema is None else message_type_of(schema.name)
        if kind is None or ch.message_encoding != MESSAGE_ENCODING:
            continue  # a view channel, or someone else's
        channels.append(ChannelInfo(ch.topic, kind, int(counts.get(cid, 0))))
    robots = sorted({keys.robot_of(c.topic) for c in channels})
    stats = summary.statistics
    return Recording(
        path=path,
        channels=tuple(channels),
        robots=tuple(robots),
        start_ns=int(stats.message_start_time) if stats else 0,
        end_ns=int(stats.message_end_time) if stats else 0,
        info=dict(info),
    )


def iter_recording(
    path: str | os.PathLike, types: Collection[str] | None = None
) -> Iterator[Recorded]:
    """``(log_time_ns, key, payload, message_type)`` of every recorded wire message of ``path``
    (of the message ``types`` given, else all), in recorded order."""
    yield from open_recording(path).messages(types)


def is_recording(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an MCAP file that says it is a wastedepth recording: a cheap check for
    choosing between this reader and a ROS bag reader, which reads only the file's first records
    (the writer puts its metadata right after the header), so that a truncated recording is
    still recognised and :func:`open_recording` can say what is wrong with it."""
    try:
        with open(path, "rb") as f:
            for i, record in enumerate(StreamReader(f, emit_chunks=True).records):
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return True
                if i >= 8:
                    return False
    except (*_READ_ERRORS, OSError):
        return False
    return False
