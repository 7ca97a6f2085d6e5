"""Reading a ROS bag with rosbags (extra ``bags``): the open reader with access by topic, what it
and the storage layers under it raise on a damaged or foreign file, the types a bag uses but does
not define, and the test that tells a ``wastedepth record`` MCAP from a ROS one."""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from wastedepth.recording.core import MCAP_MAGIC, MESSAGE_ENCODING
from wastedepth.sources.rosbag_types import VELODYNE_SCAN, register_velodyne_msgs


def is_wire_recording(path: str | Path) -> bool:
    """True when ``path`` is an MCAP file of wastedepth wire messages, as ``wastedepth record``
    writes: one the wire replay takes (its metadata record), or whose channels carry msgpack
    messages or wastedepth keys."""
    path = Path(path)
    if not path.is_file():
        return False
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return False
    from wastedepth.recording.mcap_file import is_recording  # the wire replay's own test

    return is_recording(path) or any(
        enc == MESSAGE_ENCODING or topic.startswith("wastedepth/")
        for topic, enc in mcap_channels(path)
    )


def mcap_channels(path: Path) -> list[tuple[str, str]]:
    """(topic, message encoding) of the MCAP's channels, from its summary or, without one (a
    recorder killed before it finished, a truncated copy), from the channel records before the
    first message; what the mcap library cannot read is left for rosbags to report."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    # the mcap library reads with struct and slices; lz4 raises RuntimeError, zstandard ZstdError
    errors = (McapError, OSError, ValueError, struct.error, EOFError, KeyError, IndexError)
    errors += (RuntimeError, *zstd_errors())
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None and summary.channels:
            return [(c.topic, c.message_encoding) for c in summary.channels.values()]
    except errors:
        pass
    found = []
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    found.append((record.topic, record.message_encoding))
                elif isinstance(record, Message):
                    break
    except errors:
        pass
    return found


def zstd_errors() -> tuple[type[BaseException], ...]:
    try:
        from zstandard import ZstdError
    except ImportError:
        return ()
    return (ZstdError,)


def reader_errors() -> tuple[type[BaseException], ...]:
    """What rosbags and the storage layers under it raise on a file that is not a readable bag."""
    import apsw  # rosbags' sqlite3 storage
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        apsw.Error,
        sqlite3.Error,
        struct.error,
        OSError,
        EOFError,
        KeyError,
        ValueError,
        IndexError,
    )


def complete_typestore(reader: Any) -> None:
    """Register the types the bag uses but neither defines nor finds in the default store (a
    ROS 2 bag may define some of its types and not others): the distribution's standard messages
    and velodyne_msgs, which rosbags does not ship."""
    from rosbags.typesys import Stores, get_typestore

    have = reader.typestore.fielddefs
    needed = {c.msgtype for c in reader.connections} - set(have)
    if not needed:
        return
    store = get_typestore(Stores.ROS2_HUMBLE if reader.is2 else Stores.ROS1_NOETIC)
    if VELODYNE_SCAN in needed:
        register_velodyne_msgs(store)
    reader.typestore.register({k: v for k, v in store.fielddefs.items() if k not in have})


class Bag:
    """An open rosbags reader with message access by topic (construction-time helper)."""

    def __init__(self, path: Path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        # for ROS 2 bags that carry no message definitions (rosbag2 before Iron)
        self.reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self.reader.open()
        complete_typestore(self.reader)
        self.types = {c.topic: c.msgtype for c in self.reader.connections}
        self.counts: dict[str, int] = {}
        for c in self.reader.connections:
            self.counts[c.topic] = self.counts.get(c.topic, 0) + c.msgcount

    def connections(self, topic: str) -> list:
        return [c for c in self.reader.connections if c.topic == topic]

    def messages(self, topic: str, limit: int | None = None) -> Iterator[Any]:
        for n, (conn, _, raw) in enumerate(self.reader.messages(self.connections(topic))):
            if limit is not None and n >= limit:
                return
            yield self.reader.deserialize(raw, conn.msgtype)

    def first(self, topic: str) -> Any | None:
        return next(self.messages(topic, 1), None)

    def close(self) -> None:
        self.reader.close()


def describe_error(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return " ".join(text.split())


def listing(bag: Bag) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(bag.types.items())) or "no topics"
