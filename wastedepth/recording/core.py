"""What a wastedepth recording is, and how a replay rewrites its messages: no I/O.

A recording (``wastedepth record``, written by :mod:`wastedepth.recording.mcap_file`) is an MCAP
file
with one channel per (key, message type): topic = the Zenoh key, message encoding ``msgpack``,
schema = the message type's JSON Schema (``schemas/jsonschema/<Type>.json``, schema encoding
``jsonschema``, schema name ``wastedepth.<Type>``); each message's data is the payload exactly as
it was on the wire, its log time the receive time and its publish time the message's
``stamp_ns``. A metadata record named :data:`METADATA_NAME` marks the file as a wastedepth
recording. With ``--view`` it also holds JSON channels in Foxglove's schemas under
``wastedepth/<robot>/view/...`` (see :mod:`wastedepth.recording.foxglove_views`), which a replay
ignores.

Replay (``services/replay.py``) publishes the sensor-side messages again (:data:`SENSOR_TYPES`)
at recorded timing, rewritten by :func:`rewrite`:

- **stamps** are moved onto the host clock by :class:`~wastedepth.sources.pacing.PaceClock`
  (the pacing of ingest's sensor recordings too): ``t0 + (stamp - L0) / rate``, ``t0`` the host
  time the replay (or this loop) began and ``L0`` the log time of the first message. Fusion
  compares stamps with the host clock (how long a frame may wait for a scan, the
  capture-to-objects latency), so recorded stamps, hours old, would make every frame look late;
  at ``rate`` 1 the frame-to-scan offsets are exactly the recorded ones, so fusion pairs the same
  scan with the same frame. At another rate the world simply looks slower or faster: offsets scale
  by ``1 / rate`` like the wall-clock gaps (give fusion ``--lidar-tolerance`` scaled alike to keep
  the same pairs). Rate 0 (as fast as possible) keeps the recorded spacing from ``t0`` (the
  stamps then run ahead of the host clock).
- **robot**: the robot field and key chunk become the asked robot, so that detector and fusion of
  that robot recompute.
- **frame ids and sequence numbers** are kept on the first pass (the replayed objects carry the
  recorded frame ids); in loop ``n >= 1`` frame ids get the suffix ``~n`` and sequence numbers
  grow by ``n`` times the recording's span, so no id repeats within a run.
- ``published_ns`` is the replay's publication time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from wastedepth.errors import InputError
from wastedepth.schemas import keys
from wastedepth.schemas.codec import BY_TYPE
from wastedepth.schemas.export import schema_texts
from wastedepth.schemas.messages import (
    SCHEMA_VERSION,
    CameraCalibration,
    CameraFrame,
    GroundTruth,
    LidarScanMsg,
    Message,
)

# The bytes an MCAP file begins and ends with.
MCAP_MAGIC = b"\x89MCAP0\r\n"
METADATA_NAME = "wastedepth.recording"
FORMAT_VERSION = "1"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_PREFIX = "wastedepth."
VIEW_ENCODING = "json"

# What a replay publishes again: the sensors' side. Detections, objects and status are the
# services' answers, which the replay lets the services recompute.
SENSOR_TYPES = frozenset({"CameraFrame", "CameraCalibration", "LidarScan", "GroundTruth"})


class RecordingError(InputError):
    """A file that is not a readable wastedepth recording; the message names the file."""


class Recorded(NamedTuple):
    """One recorded message: when it was received (ns, host clock), its key, its payload bytes
    exactly as on the wire, and its message type (``CameraFrame``, ...)."""

    log_time_ns: int
    key: str
    payload: bytes
    message_type: str


def schema_name(message_type: str) -> str:
    """The MCAP schema name of a wire message type (``wastedepth.CameraFrame``)."""
    return SCHEMA_PREFIX + message_type


def message_type_of(schema: str) -> str | None:
    """The wire message type named by an MCAP schema name, None when it is not one of ours."""
    if not schema.startswith(SCHEMA_PREFIX):
        return None
    name = schema[len(SCHEMA_PREFIX) :]
    return name if name in BY_TYPE else None


def schema_data(message_type: str) -> bytes:
    """The JSON Schema (UTF-8) of ``message_type``: the text of ``schemas/jsonschema/``."""
    return schema_texts()[f"{message_type}.json"].encode()


def metadata(robot: str, view: bool, version: str) -> dict[str, str]:
    """The metadata record that marks a file as a wastedepth recording (all values strings)."""
    return {
        "format_version": FORMAT_VERSION,
        "schema_version": str(SCHEMA_VERSION),
        "robot": robot,
        "view": "true" if view else "false",
        "recorder": f"wastedepth {version}",
    }


def view_topic(robot: str, name: str) -> str:
    """The MCAP topic of a Foxglove view channel (``wastedepth/r1/view/camera``); these are topics
    of the file only, never Zenoh keys."""
    return f"{keys.ROOT}/{keys.check_name(robot, 'robot')}/view/{name}"


@dataclass(frozen=True)
class Rewrite:
    """How one pass of a replay changes the sensor messages (see the module docstring).

    Attributes:
        stamps: recorded stamp -> host stamp (a :class:`~wastedepth.sources.pacing.PaceClock`).
        robot: the robot to publish as; None keeps each message's own.
        loop: the pass (0 = first): ``loop >= 1`` suffixes frame ids and shifts sequences.
        seq_span: by how much sequence numbers grow per pass (the recording's largest + 1).
    """

    stamps: Callable[[int], int]
    robot: str | None = None
    loop: int = 0
    seq_span: int = 0


def _frame_id(frame_id: str, loop: int) -> str:
    return frame_id if loop == 0 else f"{frame_id}~{loop}"


def rewrite(msg: Message, how: Rewrite, now_ns: int) -> Message:
    """``msg`` (a sensor-side message) as this replay pass publishes it at host time ``now_ns``."""
    update: dict = {"stamp_ns": how.stamps(msg.stamp_ns)}
    if how.robot is not None:
        update["robot"] = how.robot
    if isinstance(msg, CameraFrame | LidarScanMsg):
        update["published_ns"] = int(now_ns)
    if isinstance(msg, CameraFrame | LidarScanMsg | GroundTruth):
        update["seq"] = msg.seq + how.loop * how.seq_span
    if isinstance(msg, CameraFrame | GroundTruth):
        update["frame_id"] = _frame_id(msg.frame_id, how.loop)
    elif not isinstance(msg, CameraCalibration | LidarScanMsg):
        raise TypeError(f"not a sensor-side message: {type(msg).__name__}")
    return msg.model_copy(update=update)
