"""``wastedepth record OUT.mcap``: record a robot's messages, as they were on the wire, into MCAP.

Subscribes to ``wastedepth/<robot>/**`` (``--robot '*'`` records every robot) and writes each
message's msgpack payload untouched, one MCAP channel per key and message type, with the message
type's JSON Schema (layout in :mod:`wastedepth.recording.core`). Ctrl-C or ``--duration S`` ends it
with a finished file (summary and indexes written) and prints the messages recorded per key.
``--view`` adds channels that Foxglove opens without plugins: the camera image, the objects'
boxes with their depth labels, the LiDAR points. Replay a recording with
``python -m wastedepth.services.replay --bag OUT.mcap`` (and ``--bag`` on ``up``).

A write error (a full disk, above all) ends it with one line and exit 1, leaving a file valid up
to its last complete chunk: finished (summary and indexes) when there is room for them once the
chunk that failed is dropped, else without a summary, which replay salvages with a warning.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import sys
import threading
import time
from pathlib import Path

NAME = "record"
HELP = "record a robot's messages into an MCAP file (Foxglove views with --view)"
ORDER = 45
EXIT_WRITE_ERROR = 1

# Messages waiting for the writer (about 250 MB of 640x480 frames at most); beyond this (a disk
# slower than the stream) they are dropped and counted, so that Zenoh's threads never block.
QUEUE_SIZE = 256


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wastedepth.transport import add_config_arguments

    add_config_arguments(parser)
    parser.add_argument("out", metavar="OUT.mcap", type=Path, help="the MCAP file to write")
    parser.add_argument("--robot", default="r1", help="robot to record, or * for all (default r1)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--view",
        action="store_true",
        help="also write Foxglove channels (image, boxes with depths, LiDAR points)",
    )
    parser.add_argument(
        "--jpeg-quality",
        type=int,
        default=80,
        metavar="Q",
        help="JPEG quality of the --view image when the stream is raw RGB (1-100, default 80)",
    )
    parser.add_argument(
        "--compression",
        choices=("zstd", "lz4", "none"),
        default="zstd",
        help="MCAP chunk compression (default zstd: smallest; lz4: least CPU)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite OUT if it exists")


def check_args(args: argparse.Namespace) -> None:
    """Raise InputError / ConfigError for flags that cannot work, before anything opens."""
    from wastedepth.errors import ConfigError, InputError
    from wastedepth.schemas import keys

    keys.check_name(args.robot, "robot", wildcard=True)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration: expected a number of seconds > 0, got {args.duration}")
    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError(f"--jpeg-quality: expected 1-100, got {args.jpeg_quality}")
    out: Path = args.out
    if not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    if out.exists() and not args.force:
        raise InputError(f"{out}: exists (use --force to overwrite)")


def write_until(inbox: queue.Queue, writer, stop: threading.Event, end_ns: int | None) -> int:
    """Write the ``(key, payload, received_ns)`` items of ``inbox`` as they come, until ``stop``
    is set or the host clock reaches ``end_ns`` (``time.time_ns()``; None = no end). Returns
    how many it took out but left unwritten: received at or after ``end_ns`` (a writer that
    fell behind still holds them when the time is up)."""
    while not stop.is_set():
        left_s = None if end_ns is None else (end_ns - time.time_ns()) / 1e9
        if left_s is not None and left_s <= 0:
            return 0
        try:
            item = inbox.get(timeout=0.1 if left_s is None else min(0.1, left_s))
        except queue.Empty:
            continue
        if end_ns is not None and item[2] >= end_ns:
            return 1
        writer.write(*item)
    return 0


def drain(inbox: queue.Queue, writer, end_ns: int | None) -> int:
    """Once the session is closed: write what it delivered before ``end_ns``; returns how many
    items came after it (left out, as ``--duration`` asks)."""
    late = 0
    while True:
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return late
        if end_ns is not None and item[2] >= end_ns:
            late += 1
        else:
            writer.write(*item)


def format_summary(
    stats, out: Path, seconds: float, dropped: int, late: int = 0, tls: bool = False
) -> str:
    """What was recorded: messages per key, view messages per topic, what was left out; for
    nothing received over ``tls``, the likely reason (a certificate whose role records nothing)."""
    total = sum(stats.messages.values())
    lines = [
        f"wastedepth record: {total} messages ({stats.bytes / 1e6:.1f} MB) in {seconds:.1f} s "
        f"into {out}"
    ]
    width = max([len(k) for k in (*stats.messages, *stats.view)] + [3])
    lines.append(f"  {'key':<{width}}  messages")
    for key, n in sorted(stats.messages.items()):
        lines.append(f"  {key:<{width}}  {n}")
    for topic, n in sorted(stats.view.items()):
        lines.append(f"  {topic:<{width}}  {n}  (Foxglove view)")
    if not total and tls:
        lines.append(
            "  (nothing received: over TLS only a recorder's certificate receives what is "
            "recorded: wastedepth certs config DIR --role recorder --name recorder)"
        )
    elif not total:
        lines.append("  (nothing received: is the robot publishing, and the endpoint right?)")
    if stats.rejected:
        lines.append(
            "  not recorded (not wastedepth messages): "
            + ", ".join(f"{r} {n}" for r, n in sorted(stats.rejected.items()))
        )
    if dropped:
        lines.append(f"  dropped {dropped} messages: the writer fell behind the stream")
    if late:
        lines.append(f"  left out {late} messages received after --duration")
    if stats.view_errors:
        lines.append(f"  {stats.view_errors} frames had no view image (RGB did not decode)")
    return "\n".join(lines)


def _write_failed(out: Path, writer, e: Exception) -> int:
    """One line for a recording that could not be written (exit 1): why, and what the file holds
    after the writer salvaged it."""
    why = getattr(e, "cause", e)
    why = why.strerror or str(why) if isinstance(why, OSError) else str(why)
    if writer is None:
        kept = "nothing was recorded"
    elif writer.salvage():
        kept = (
            f"{out} is finished with the {sum(writer.stats.messages.values())} messages before it"
        )
    else:
        kept = (f"{out} holds what it had up to its last complete chunk, without a summary "
                "(replay salvages it)")  # fmt: skip
    print(f"wastedepth record: error: writing {out}: {why}; stopped; {kept}", file=sys.stderr,
          flush=True)  # fmt: skip
    return EXIT_WRITE_ERROR


def run(args: argparse.Namespace) -> int:
    from wastedepth.commands.query import default_connect
    from wastedepth.errors import ConfigError
    from wastedepth.schemas import keys
    from wastedepth.transport import Transport, config_from_args

    check_args(args)
    try:
        from wastedepth.recording.mcap_file import RecordingWriteError, RecordingWriter
    except ImportError as e:
        raise ConfigError(
            f"recording needs the mcap library ({e}); pip install 'wastedepth[record]'"
        ) from None
    default_connect(args)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    inbox: queue.Queue = queue.Queue(QUEUE_SIZE)
    dropped = [0]

    def on_sample(key: str, payload: bytes) -> None:
        try:
            inbox.put_nowait((key, payload, time.time_ns()))
        except queue.Full:
            dropped[0] += 1

    what = keys.everything(args.robot)
    t = Transport.open(config_from_args(args))  # an unreachable endpoint fails before OUT exists
    writer = None
    try:
        # Unbuffered: a write error is seen at the write that failed, and cut back from there.
        with open(args.out, "wb", buffering=0) as f:
            try:
                writer = RecordingWriter(
                    f,
                    robot=args.robot,
                    view=args.view,
                    jpeg_quality=args.jpeg_quality,
                    compression=args.compression,
                )
                start = time.monotonic()
                late = 0
                t.subscribe_raw(what, on_sample)
                # the end on the clock that stamps each message as it is received
                end_ns = (
                    None if args.duration is None else time.time_ns() + int(args.duration * 1e9)
                )
                print(f"wastedepth record: recording {what} into {args.out} (Ctrl-C stops)")
                sys.stdout.flush()
                try:
                    late = write_until(inbox, writer, stop, end_ns)
                    t.close()
                    late += drain(inbox, writer, end_ns)  # what the session delivered
                except RecordingWriteError:
                    raise
                except BaseException:  # whatever else happened, leave a finished file
                    writer.finish()
                    raise
                stats = writer.finish()
            except RecordingWriteError as e:
                return _write_failed(args.out, writer, e)
            seconds = time.monotonic() - start
            if args.duration is not None:
                seconds = min(seconds, args.duration)
    except OSError as e:  # OUT could not be opened (or closed)
        return _write_failed(args.out, None, e)
    finally:
        t.close()
    tls = "tls/" in (config_from_args(args).get_json("connect/endpoints") or "")
    print(format_summary(stats, args.out, seconds, dropped[0], late, tls), flush=True)
    sys.stdout.flush()
    return 0
