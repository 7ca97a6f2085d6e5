"""The wire messages: one pydantic model per message, frozen, ``extra="forbid"``, versioned.

Every message carries ``type`` (its model name, so a payload on the wrong key is recognised) and
``schema_version`` (:data:`SCHEMA_VERSION`). Times are integer nanoseconds since the Unix epoch
(``*_ns``), lengths metres (``*_m``), durations milliseconds (``*_ms``). Numeric arrays travel as
:class:`~wastedepth.schemas.array.Array` (dtype + shape + bytes), images as
:class:`~wastedepth.schemas.array.Image`. See ``schemas/README.md`` for the key expressions.

What a received message may hold is capped: names and lists by fixed field bounds (in the JSON
Schemas too), scale factors and calibration numbers finite, and the costly sizes (boxes, points,
pixels, masks) by the :class:`~wastedepth.schemas.limits.Limits` a decoder passes (reason
``limit``), so a service refuses them before estimating, projecting or decoding anything.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, Field, ValidationInfo, model_validator
from wastedepth.schemas.array import WIRE_CONFIG, Array, Blob, Image
from wastedepth.schemas.limits import limits_of, over_limit

# 2: ObjectDepth gained ``occluded`` and ``confidence`` (optional). Readers refuse fields they do
# not know, so a version-1 reader must see "version" rather than an "invalid" message.
# 3: ObjectDepth gained ``track_id`` and ``track`` (optional), fusion's tracker's answer.
SCHEMA_VERSION = 3

Name = Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.\-]+$")
Stamp = Field(ge=0, lt=2**63)
# A frame name (``camera_color_optical_frame``), a LiDAR model's name.
Label = Field(min_length=1, max_length=128)
Finite = Annotated[float, Field(allow_inf_nan=False)]
Row3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
# A class name of a detector's model (LVIS has 1,203 classes, Objects365 365, COCO 80).
ClassName = Annotated[str, Field(max_length=256)]
MAX_CLASSES = 4096
# OpenCV's longest distortion model has 14 coefficients.
MAX_DIST = 14
MAX_SIDE = 16384
Box = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


class Message(BaseModel):
    """Common base: the model config and the schema version."""

    model_config = WIRE_CONFIG

    schema_version: int = SCHEMA_VERSION

    @classmethod
    def wire_type(cls) -> str:
        """The message's ``type`` on the wire (``"Detections"`` for :class:`DetectionsMsg`): the
        name in payloads, JSON Schema files and recordings, independent of the Python class name."""
        return cls.model_fields["type"].default


def _check_vector(a: Array | None, name: str, n: int, dtype: str) -> None:
    if a is None:
        return
    if a.shape != (n,) or a.dtype != dtype:
        raise ValueError(f"{name}: expected ({n},) {dtype}, got {list(a.shape)} {a.dtype}")


class CameraPose(BaseModel):
    """The camera's pose at a frame's stamp in the robot's odometry frame, from its ``/tf``
    (``odom`` -> ``base_link``) or ``nav_msgs/Odometry`` and ``/tf_static``'s mount."""

    model_config = WIRE_CONFIG

    frame: str = Field(
        "odom", min_length=1, max_length=128, description="the odometry frame's tf name"
    )
    T_frame_cam: list[Row4] = Field(
        min_length=4, max_length=4, description="4x4 camera optical frame -> that frame, rows"
    )


class CameraFrame(Message):
    """One RGB-D capture. Either image may be absent (the RGB-only stream for remote detectors
    carries no depth; a frame whose depth stream died carries no depth)."""

    type: Literal["CameraFrame"] = "CameraFrame"
    robot: str = Name
    frame_id: str = Field(min_length=1, max_length=128, description="unique id of this capture")
    seq: int = Field(ge=0, description="capture counter of the publishing source")
    stamp_ns: int = Stamp
    sensor_frame: str = Field("camera_color_optical_frame", min_length=1, max_length=128)
    rgb: Image | None = None
    depth: Image | None = None
    depth_scale_m: float = Field(
        0.001, gt=0, allow_inf_nan=False, description="metres per depth unit"
    )
    published_ns: int = Stamp
    pose: CameraPose | None = Field(
        None, description="the camera's pose in the robot's odometry frame; null: unknown"
    )

    @model_validator(mode="after")
    def _check_images(self) -> CameraFrame:
        if self.rgb is not None and self.rgb.encoding not in ("rgb8", "jpeg"):
            raise ValueError(f"rgb: expected encoding rgb8 or jpeg, got {self.rgb.encoding}")
        if self.depth is not None and self.depth.encoding not in ("z16", "png"):
            raise ValueError(f"depth: expected encoding z16 or png, got {self.depth.encoding}")
        return self


class LidarSpec(BaseModel):
    """The spinning LiDAR's geometry (mirrors ``wastedepth.sensors.LidarModel``)."""

    model_config = WIRE_CONFIG

    name: str = Label
    elevations_deg: list[Finite] = Field(min_length=1, max_length=256)
    azimuth_step_deg: float = Field(gt=0, le=10)
    rate_hz: float = Field(gt=0, le=1000)
    min_range_m: float = Field(ge=0, allow_inf_nan=False)
    max_range_m: float = Field(gt=0, allow_inf_nan=False)
    range_noise_m: float = Field(ge=0, allow_inf_nan=False)


class CameraCalibration(Message):
    """Camera intrinsics, LiDAR-to-camera extrinsics and the LiDAR model of one robot."""

    type: Literal["CameraCalibration"] = "CameraCalibration"
    robot: str = Name
    stamp_ns: int = Stamp
    sensor_frame: str = Field("camera_color_optical_frame", min_length=1, max_length=128)
    width: int = Field(gt=0, le=MAX_SIDE)
    height: int = Field(gt=0, le=MAX_SIDE)
    K: list[Row3] = Field(
        min_length=3, max_length=3, description="3x3 camera matrix, row-major rows"
    )
    dist: list[Finite] = Field(
        default_factory=list, max_length=MAX_DIST, description="OpenCV distortion coefficients"
    )
    T_cam_lidar: list[Row4] = Field(
        min_length=4, max_length=4, description="4x4 LiDAR -> camera transform, rows"
    )
    depth_scale_m: float = Field(0.001, gt=0, allow_inf_nan=False)
    lidar: LidarSpec


class LidarScanMsg(Message):
    """One LiDAR revolution in the LiDAR frame (x forward, y left, z up)."""

    type: Literal["LidarScan"] = "LidarScan"
    robot: str = Name
    seq: int = Field(ge=0)
    stamp_ns: int = Stamp
    sensor_frame: str = Field("lidar", min_length=1, max_length=128)
    points: Array = Field(description="(N, 3) <f4 x, y, z metres")
    intensity: Array | None = Field(None, description="(N,) <f4 reflectivity")
    ring: Array | None = Field(None, description="(N,) <u2 laser id")
    time_s: Array | None = Field(None, description="(N,) <f4 firing time after stamp_ns, s")
    published_ns: int = Stamp

    @model_validator(mode="after")
    def _check_shapes(self, info: ValidationInfo) -> LidarScanMsg:
        p = self.points
        if len(p.shape) != 2 or p.shape[1] != 3 or p.dtype != "<f4":
            raise ValueError(f"points: expected (N, 3) <f4, got {list(p.shape)} {p.dtype}")
        n = p.shape[0]
        limits = limits_of(info)
        if limits is not None and n > limits.max_points:
            raise over_limit("points", n, limits.max_points, "max_points")
        _check_vector(self.intensity, "intensity", n, "<f4")
        _check_vector(self.ring, "ring", n, "<u2")
        _check_vector(self.time_s, "time_s", n, "<f4")
        return self


class MaskBits(BaseModel):
    """Per-instance masks (N, H, W) bool, packed 8 pixels per byte along each row
    (``numpy.packbits(masks, axis=-1)``, most significant bit first): N * H * ceil(W / 8) bytes."""

    model_config = WIRE_CONFIG

    count: int = Field(ge=0)
    height: int = Field(gt=0, le=MAX_SIDE)
    width: int = Field(gt=0, le=MAX_SIDE)
    bits: Blob

    @model_validator(mode="after")
    def _check_size(self) -> MaskBits:
        want = self.count * self.height * math.ceil(self.width / 8)
        if len(self.bits) != want:
            raise ValueError(f"bits: expected {want} bytes, got {len(self.bits)}")
        return self

    @classmethod
    def pack(cls, masks: np.ndarray) -> MaskBits:
        m = np.asarray(masks, dtype=bool)
        return cls(
            count=m.shape[0],
            height=m.shape[1],
            width=m.shape[2],
            bits=np.packbits(m, axis=-1).tobytes(),
        )

    def unpack(self) -> np.ndarray:
        """(N, H, W) bool."""
        packed = np.frombuffer(self.bits, np.uint8).reshape(
            self.count, self.height, math.ceil(self.width / 8)
        )
        return np.unpackbits(packed, axis=-1, count=self.width).astype(bool)


class DetectionsMsg(Message):
    """A detector's output on one camera frame, tagged with that frame."""

    type: Literal["Detections"] = "Detections"
    robot: str = Name
    frame_id: str = Field(min_length=1, max_length=128)
    seq: int = Field(ge=0)
    stamp_ns: int = Field(ge=0, lt=2**63, description="the frame's capture stamp")
    detector_id: str = Name
    model_id: str = Field(min_length=1, max_length=256)
    names: list[ClassName] = Field(
        max_length=MAX_CLASSES, description="class names of the model, index = class id"
    )
    image_width: int = Field(gt=0, le=MAX_SIDE)
    image_height: int = Field(gt=0, le=MAX_SIDE)
    boxes: Array = Field(description="(N, 4) <f4 x1, y1, x2, y2 image pixels")
    scores: Array = Field(description="(N,) <f4 confidence")
    class_ids: Array = Field(description="(N,) <i4 index into names")
    masks: MaskBits | None = None
    inference_ms: float = Field(ge=0, allow_inf_nan=False)
    received_ns: int = Field(ge=0, lt=2**63, description="when the detector took the frame")
    published_ns: int = Stamp

    @model_validator(mode="after")
    def _check_shapes(self, info: ValidationInfo) -> DetectionsMsg:
        b = self.boxes
        if len(b.shape) != 2 or b.shape[1] != 4 or b.dtype != "<f4":
            raise ValueError(f"boxes: expected (N, 4) <f4, got {list(b.shape)} {b.dtype}")
        n = b.shape[0]
        limits = limits_of(info)
        if limits is not None:
            if n > limits.max_boxes:
                raise over_limit("boxes", n, limits.max_boxes, "max_boxes")
            m = self.masks
            if m is not None and m.count * m.height * m.width > limits.max_mask_pixels:
                px = m.count * m.height * m.width
                raise over_limit("mask pixels", px, limits.max_mask_pixels, "max_mask_pixels")
        _check_vector(self.scores, "scores", n, "<f4")
        _check_vector(self.class_ids, "class_ids", n, "<i4")
        if n and self.names:
            c = self.class_ids.to_numpy()
            if c.min() < 0 or c.max() >= len(self.names):
                raise ValueError(f"class_ids: must be in [0, {len(self.names)})")
        if self.masks is not None and (
            self.masks.count != n
            or (self.masks.height, self.masks.width) != (self.image_height, self.image_width)
        ):
            raise ValueError("masks: expected one image-sized mask per box")
        return self


class TrackState(BaseModel):
    """What fusion's tracker knows of one tracked object (see ``wastedepth.track``): its depth
    and position smoothed over the frames it was seen in, with their uncertainty."""

    model_config = WIRE_CONFIG

    depth_m: float | None = Field(
        description="smoothed camera-frame Z of the visible surface in this frame (what "
        "ObjectDepth.depth_m measures); null = no depth measured yet"
    )
    depth_sigma_m: float | None = Field(None, ge=0, description="its 1-sigma uncertainty")
    xyz_m: Vec3 | None = Field(
        None,
        description="smoothed position of the object's centre (behind its visible surface), "
        "camera frame",
    )
    ref_xyz_m: Vec3 | None = Field(
        None,
        description="the same in the frame named by ref_frame (world: the mean of all its views)",
    )
    ref_frame: Literal["world", "camera"] = Field(
        "camera",
        description="world: the robot's pose was known (ref_xyz_m is fixed in the world); "
        "camera: no pose, ref_xyz_m is the camera-frame position",
    )
    sigma_m: float | None = Field(
        None, ge=0, description="1-sigma position uncertainty along its least certain axis"
    )
    frames_seen: int = Field(ge=1)
    first_seen_ns: int = Stamp
    last_seen_ns: int = Stamp


class ObjectDepth(BaseModel):
    """One detected object with its estimated depth (camera frame: x right, y down, z forward)."""

    model_config = WIRE_CONFIG

    id: int = Field(ge=0, description="index of the detection in its Detections message")
    class_id: int
    class_name: str
    score: float
    box: Box = Field(description="x1, y1, x2, y2 image pixels")
    depth_m: float | None = Field(description="camera-frame Z; null = no depth")
    xyz_m: Vec3 | None = None
    method: str
    n_points: int = Field(ge=0, description="supporting depth pixels")
    spread_m: float | None = None
    frac_camera: float = Field(ge=0, le=1)
    frac_lidar: float = Field(ge=0, le=1)
    occluded: float | None = Field(
        None,
        ge=0,
        le=1,
        description="fraction of the region's depth pixels that belong to a nearer overlapping "
        "object of the same frame and were left out; null = not assessed (the paper's methods "
        "read each box alone) or no depth",
    )
    confidence: float | None = Field(
        None,
        ge=0,
        le=1,
        description="how far depth_m can be trusted, 0-1: the share of the region's remaining "
        "depth pixels the estimate rests on x how tight they are x the unoccluded fraction; "
        "null = not assessed",
    )
    track_id: int | None = Field(
        None, ge=1, lt=2**63, description="the object's id while it is seen; null = untracked"
    )
    track: TrackState | None = None
    stale: bool = False


class Latencies(BaseModel):
    """Per-stage latencies of one ObjectDepths, milliseconds."""

    model_config = WIRE_CONFIG

    inference_ms: float = Field(description="the detector's inference")
    detection_ms: float = Field(description="capture stamp -> detections received by fusion")
    fusion_ms: float = Field(description="depth fusion (camera + LiDAR)")
    estimate_ms: float = Field(description="per-object estimation")
    total_ms: float = Field(description="capture stamp -> objects published")


class ObjectDepthsMsg(Message):
    """The objects of one camera frame with their depths: what fusion publishes and the query
    endpoint returns."""

    type: Literal["ObjectDepths"] = "ObjectDepths"
    robot: str = Name
    frame_id: str = Field(min_length=1, max_length=128)
    seq: int = Field(ge=0)
    stamp_ns: int = Stamp
    detector_id: str
    model_id: str
    method: str
    shrink: float = Field(ge=0, lt=1)
    objects: list[ObjectDepth]
    camera_depth: bool = Field(description="the frame's camera depth was used")
    lidar: bool = Field(description="a LiDAR scan within tolerance was used")
    lidar_seq: int | None = Field(None, description="seq of the LidarScan fused, if any")
    lidar_offset_ms: float | None = Field(None, description="scan stamp - frame stamp")
    stale: bool = Field(False, description="no fresh detections: these objects are the last known")
    latency: Latencies
    published_ns: int = Stamp


class LatencySummary(BaseModel):
    """A latency distribution over a service's recent window, milliseconds."""

    model_config = WIRE_CONFIG

    n: int = Field(ge=0)
    median_ms: float
    p99_ms: float
    max_ms: float


class ServiceStatus(Message):
    """A running service's health, published about once a second."""

    type: Literal["ServiceStatus"] = "ServiceStatus"
    robot: str
    service: str = Field(description="service kind: ingest, detector, fusion")
    instance: str = Field(description="the status/liveliness key segment, e.g. detector-yolox")
    host: str
    pid: int
    model_id: str | None = None
    state: Literal["starting", "running", "stuck", "stopping"] = Field(
        "running", description="stuck: its work loop made no progress for its --stuck-after"
    )
    stamp_ns: int = Stamp
    uptime_s: float = Field(ge=0)
    rates_hz: dict[str, float] = Field(default_factory=dict)
    latencies_ms: dict[str, LatencySummary] = Field(default_factory=dict)
    counters: dict[str, int] = Field(default_factory=dict)
    dropped: dict[str, int] = Field(default_factory=dict, description="messages dropped, by reason")
    rejected: dict[str, int] = Field(
        default_factory=dict, description="malformed/incompatible messages, by reason"
    )
    refused_queries: dict[str, int] = Field(
        default_factory=dict,
        description="queries answered with an error for what they carry or ask, by reason: "
        "payload, attachment, parameters_too_long (refused before any handler), "
        "unknown_parameter, bad_parameter (added within version 3)",
    )
    last_rejection: str | None = None
    info: dict[str, str] = Field(default_factory=dict)


class WasteEntry(BaseModel):
    """One piece of waste in a robot's map (see ``wastedepth.track.wastemap``)."""

    model_config = WIRE_CONFIG

    id: int = Field(ge=1, description="the map entry's id (stable; ``wastedepth map remove``)")
    class_id: int
    class_name: str = Field(max_length=256)
    xyz_m: Vec3 = Field(description="position in the map's frame (WasteMap.frame)")
    sigma_m: float = Field(ge=0, description="1-sigma along its least certain axis")
    observations: int = Field(ge=1, description="object-frames it was seen in")
    first_seen_ns: int = Stamp
    last_seen_ns: int = Stamp
    track_ids: list[int] = Field(max_length=4096, description="the tracks that saw it")


class WasteMap(Message):
    """Every piece of waste a robot has seen, in one frame: what ``query/map`` returns."""

    type: Literal["WasteMap"] = "WasteMap"
    robot: str = Name
    frame: Literal["world", "camera"] = Field(
        description="world: positions fixed in the robot's odometry frame; camera: no pose is "
        "known, positions are in the camera frame (right only while the camera stands still)"
    )
    stamp_ns: int = Stamp
    entries: list[WasteEntry]


class TruthObject(BaseModel):
    """Simulator ground truth of one object (see ``wastedepth.simulate``)."""

    model_config = WIRE_CONFIG

    id: int
    class_id: int
    class_name: str
    box: Box
    depth_m: float
    center_cam: Vec3
    visible_fraction: float


class GroundTruth(Message):
    """The simulator's ground truth for one camera frame (published only with the sim source)."""

    type: Literal["GroundTruth"] = "GroundTruth"
    robot: str = Name
    frame_id: str = Field(min_length=1, max_length=128)
    seq: int = Field(ge=0)
    stamp_ns: int = Stamp
    objects: list[TruthObject]


MESSAGES: tuple[type[Message], ...] = (
    CameraFrame,
    CameraCalibration,
    LidarScanMsg,
    DetectionsMsg,
    ObjectDepthsMsg,
    ServiceStatus,
    GroundTruth,
    WasteMap,
)
