"""The wire contract of wastedepth: pydantic message models, msgpack codec, key expressions.

Installed as ``wastedepth.schemas``. ``README.md`` beside this file documents the key expressions
and payload encoding for clients in other languages; ``jsonschema/`` holds the JSON Schema of
every message (regenerate with ``python -m wastedepth.schemas.export``).
"""

from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import (
    COMPATIBLE_VERSIONS,
    RejectedMessage,
    decode,
    decode_any,
    decode_json,
    encode,
    encode_json,
)
from wastedepth.schemas.messages import (
    MESSAGES,
    SCHEMA_VERSION,
    CameraCalibration,
    CameraFrame,
    CameraPose,
    DetectionsMsg,
    GroundTruth,
    Latencies,
    LatencySummary,
    LidarScanMsg,
    LidarSpec,
    MaskBits,
    Message,
    ObjectDepth,
    ObjectDepthsMsg,
    ServiceStatus,
    TrackState,
    TruthObject,
    WasteMap,
)

__all__ = [
    "Array",
    "Image",
    "COMPATIBLE_VERSIONS",
    "RejectedMessage",
    "decode",
    "decode_any",
    "decode_json",
    "encode",
    "encode_json",
    "MESSAGES",
    "SCHEMA_VERSION",
    "CameraCalibration",
    "CameraFrame",
    "CameraPose",
    "DetectionsMsg",
    "GroundTruth",
    "LatencySummary",
    "Latencies",
    "LidarScanMsg",
    "LidarSpec",
    "MaskBits",
    "Message",
    "ObjectDepth",
    "TrackState",
    "WasteMap",
    "ObjectDepthsMsg",
    "ServiceStatus",
    "TruthObject",
]
