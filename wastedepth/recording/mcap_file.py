"""Writing and reading wastedepth recordings as MCAP files, with the ``mcap`` library.

:class:`RecordingWriter` writes what ``wastedepth record`` receives (the layout is
:mod:`wastedepth.recording.core`'s), and with ``view`` the Foxglove channels of
:mod:`wastedepth.recording.foxglove_views`. :func:`open_recording` checks a file and returns a
:class:`Recording` whose :meth:`~Recording.messages` yields
:class:`~wastedepth.recording.core.Recorded`
tuples in recorded (log time) order, as often as asked. Readers and writers take streams (the
writer) or paths (the reader, which reopens the file for every pass, so a replay can loop).

A file that is not MCAP, an MCAP without a finished summary (a recorder killed before it could
finish, a truncated copy), one with a corrupt chunk, or an MCAP that is not a wastedepth recording
raises :class:`RecordingError` with one line naming the file and the problem; asked to
``salvage``, :func:`open_recording` reads an unfinished one up to its last complete record
instead (its messages in file order) and says so in :attr:`Recording.salvaged`. ``mcap`` is the
optional dependency of the ``record`` extra.

A write error (a full disk, a file size limit, an I/O error) raises :class:`RecordingWriteError`
from :meth:`RecordingWriter.write` or :meth:`~RecordingWriter.finish`; :meth:`RecordingWriter.
salvage` then cuts the file back to its last complete record (dropping the chunk whose writing
failed, which frees its room) and finishes it when the summary fits there, so that the file is
valid up to its last complete chunk either way.
"""

from __future__ import annotations

import json
import os
import struct
from collections import Counter
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from wastedepth import __version__
from wastedepth.errors import InputError, WastedepthError
from wastedepth.recording import foxglove_views as foxglove
from wastedepth.recording.core import (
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


class RecordingWriteError(WastedepthError):
    """Writing a recording failed (``cause``: the OSError, e.g. no space left on device)."""

    def __init__(self, cause: OSError):
        super().__init__(cause.strerror or str(cause))
        self.cause = cause


class _Tracked:
    """The writer's stream, written whole (a raw file's short writes are written on) and
    counted (``pos``), so that :meth:`cut` can cut it back to a record boundary."""

    def __init__(self, stream: IO[bytes]):
        self.stream = stream
        try:
            self.pos = stream.tell()
        except OSError:  # a pipe, a character device: nothing to cut
            self.pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = self.stream.write(view)
            n = len(view) if n is None else n
            self.pos += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        self.stream.flush()

    def cut(self, offset: int) -> bool:
        """Drop what follows ``offset``; False where the stream cannot be cut (a device)."""
        try:
            self.stream.seek(offset)
            self.stream.truncate(offset)
        except (OSError, ValueError):
            return False
        self.pos = offset
        return True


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
        self._out = _Tracked(stream)
        self._w = Writer(self._out, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        with self._failing():
            self._w.start(profile=PROFILE, library=f"wastedepth {__version__} (mcap python)")
            self._w.add_metadata(METADATA_NAME, metadata(robot, view, __version__))
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: Counter = Counter()
        self._finished = False
        # The messages in the chunk being built, (channel id, the stats counter and key that
        # counted it), and where the last chunk written whole ends: what salvage() drops.
        self._pending: list[tuple[int, Counter, str]] = []
        self._safe = self._out.pos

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

    @contextmanager
    def _failing(self):
        """An OSError of the stream as a :class:`RecordingWriteError`."""
        try:
            yield
        except OSError as e:
            raise RecordingWriteError(e) from None

    def _add(
        self, cid: int, log_ns: int, data: bytes, publish_ns: int, counter: Counter, key: str
    ) -> None:
        """Add one message (counted in ``counter[key]``); a chunk written by it (the chunk
        filled up) holds every message pending so far, this one included."""
        counter[key] += 1
        self._pending.append((cid, counter, key))
        before = self._out.pos
        with self._failing():
            self._w.add_message(
                cid, log_time=log_ns, data=data, publish_time=publish_ns, sequence=self._seq[cid]
            )
        if self._out.pos != before:
            self._chunk_written()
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
        self._add(cid, received_ns, bytes(payload), msg.stamp_ns, self.stats.messages, key)
        if self.view:
            self._write_view(key, msg, received_ns)
        return kind

    def _write_view(self, key: str, msg, received_ns: int) -> None:
        robot = keys.robot_of(key)
        try:
            views = foxglove.view_messages(key, msg, self.jpeg_quality)
        except ValueError:  # a frame whose RGB does not decode or encode: no picture of it
            self.stats.view_errors += 1
            return
        for name, schema, out in views:
            topic = view_topic(robot, name)
            text = lambda s=schema: foxglove.schema_text(s)  # noqa: E731
            cid = self._channel(topic, schema, VIEW_ENCODING, text)
            self._add(cid, received_ns, json.dumps(out).encode(), msg.stamp_ns, self.stats.view,
                      topic)  # fmt: skip

    def _chunk_written(self) -> None:
        self._pending.clear()
        self._safe = self._out.pos

    def finish(self) -> WriteStats:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the
        footer: from here on the file is a complete MCAP. Idempotent."""
        if not self._finished:
            with self._failing():
                self._w.flush()  # the last chunk
            self._chunk_written()
            with self._failing():
                self._w.finish()
                self._out.flush()
            self._finished = True
        return self.stats

    def salvage(self) -> bool:
        """After a :class:`RecordingWriteError`: cut the stream back to the end of its last
        chunk written whole, drop the messages of the chunk that failed (no longer counted in
        :attr:`stats`), and finish the file there (the cut freed that chunk's room for the
        summary). True when the file is a finished MCAP; False when it ends after its last
        complete chunk without a summary (``open_recording(path, salvage=True)`` reads it),
        or could not be cut (a device)."""
        if self._finished:
            return True
        dropped = self._drop_pending()
        if not self._out.cut(self._safe) or not dropped:
            return False
        try:
            self._w.finish()
            self._out.flush()
        except OSError:
            self._out.cut(self._safe)
            return False
        self._finished = True
        return True

    def _drop_pending(self) -> bool:
        """Forget the chunk being built, in the mcap writer too: its chunk builder and the
        statistics that counted its messages. The library has no call for it, so its private
        state is reached by name; False (nothing changed) where that state is not found."""
        if not self._pending:
            return True
        builder = getattr(self._w, "_Writer__chunk_builder", None)
        st = getattr(self._w, "_Writer__statistics", None)
        if builder is None or st is None or not hasattr(builder, "reset"):
            return False
        builder.reset()
        st.chunk_count -= 1  # counted before its writing failed
        for cid, counter, key in self._pending:
            st.channel_message_counts[cid] -= 1
            st.message_count -= 1
            counter[key] -= 1
            if counter[key] <= 0:
                del counter[key]
        self._pending.clear()
        return True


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
        salvaged: None for a finished file; for an unfinished one read with ``salvage``, the
            warning to give (what was read, and why the rest is not there).
    """

    path: Path
    channels: tuple[ChannelInfo, ...]
    robots: tuple[str, ...]
    start_ns: int
    end_ns: int
    info: dict
    salvaged: str | None = None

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
        if self.salvaged is not None:
            for rec in _salvage_stream(self.path):
                if isinstance(rec, Recorded) and rec.key in topics:
                    if types is None or rec.message_type in types:
                        yield rec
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


def open_recording(path: str | os.PathLike, salvage: bool = False) -> Recording:
    """Check that ``path`` is a complete wastedepth recording and describe it.

    Raises :class:`RecordingError` (one line, naming the file) for a missing file, a file that is
    not MCAP, an unfinished or truncated MCAP (no footer: its summary, channels and indexes were
    never written or were cut off), a damaged one, or an MCAP without wastedepth's metadata.
    With ``salvage``, an unfinished or truncated one is read instead up to its last complete
    record (a recorder stopped by a full disk or a kill, a copy cut short), its messages in file
    order, and :attr:`Recording.salvaged` says so; one with nothing to salvage is still refused.
    """
    path = Path(path)
    with _open(path) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (it does not begin with MCAP's magic)")
        f.seek(max(0, size - len(MCAP_MAGIC)))
        if size < 2 * len(MCAP_MAGIC) or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            refused = (
                f"{path}: truncated or unfinished MCAP file ({size} bytes, no footer at its end); "
                "was the recorder stopped before it could finish, or the copy cut short?"
            )
            if salvage:
                return _salvaged(path, size, refused)
            raise RecordingError(refused)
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


def _salvage_stream(path: Path) -> Iterator[Schema | Channel | Metadata | Recorded]:
    """The records of an unfinished recording, read in file order up to the first that is
    incomplete or damaged (where its writing stopped): schemas, channels, metadata, and its
    wire messages as :class:`Recorded`."""
    schemas: dict[int, str | None] = {}
    channels: dict[int, Channel] = {}
    with _open(path) as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = message_type_of(record.name)
                    yield record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    yield record
                elif isinstance(record, Metadata):
                    yield record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    kind = None if ch is None else schemas.get(ch.schema_id)
                    if kind is not None and ch.message_encoding == MESSAGE_ENCODING:
                        yield Recorded(record.log_time, ch.topic, bytes(record.data), kind)
        except _READ_ERRORS:
            return  # the end of what was written whole


def _salvaged(path: Path, size: int, refused: str) -> Recording:
    """The :class:`Recording` of what an unfinished file holds (``refused``: why it is not a
    finished one, raised when nothing wastedepth's can be read from it)."""
    info, counts, kinds = None, Counter(), {}
    start_ns = end_ns = 0
    for rec in _salvage_stream(path):
        if isinstance(rec, Metadata) and rec.name == METADATA_NAME:
            info = rec.metadata
        elif isinstance(rec, Recorded):
            counts[rec.key] += 1
            kinds.setdefault(rec.key, rec.message_type)
            start_ns = rec.log_time_ns if not start_ns else min(start_ns, rec.log_time_ns)
            end_ns = max(end_ns, rec.log_time_ns)
    if info is None or info.get("format_version") != FORMAT_VERSION:
        raise RecordingError(f"{refused} (nothing to salvage)")
    channels = tuple(ChannelInfo(k, kinds[k], counts[k]) for k in sorted(kinds))
    n = sum(counts.values())
    note = (
        f"{path}: an unfinished recording ({size} bytes, no summary: the recorder stopped before "
        f"it could finish, or the copy is cut short); salvaged {n} messages on {len(channels)} "
        "keys, up to its last complete chunk"
    )
    return Recording(
        path=path,
        channels=channels,
        robots=tuple(sorted({keys.robot_of(c.topic) for c in channels})),
        start_ns=start_ns,
        end_ns=end_ns,
        info=dict(info),
        salvaged=note,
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
