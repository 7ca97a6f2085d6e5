"""Wire messages -> Foxglove's well-known JSON messages, so a person can watch a run, recorded
(``wastedepth record --view``) or live (``wastedepth view``): both log what this module builds.

Foxglove opens, without plugins, channels whose schema is named after one of its own message
types (``foxglove.CompressedImage``, ``foxglove.ImageAnnotations``, ``foxglove.PointCloud``,
``foxglove.FrameTransform``, ``foxglove.SceneUpdate``) and whose messages are JSON laid out as
Foxglove's published JSON Schemas say: times as ``{"sec", "nsec"}``, byte strings as standard
base64, enums as their integer values. This module builds those dicts from wastedepth messages
and holds the schemas written into the recording (the fields we fill, with the types of the
published schemas). No I/O; OpenCV compresses a raw frame to JPEG and turns rotation matrices
into quaternions.

Why JSON dicts rather than the SDK's typed messages (``foxglove.schemas``): the recorder writes
MCAP with the ``mcap`` library and must not need foxglove-sdk (the ``record`` extra is small), and
one builder serves both only if it returns plain data; the live server logs the same dicts on
channels named with the same schemas, which Foxglove decodes alike.

The image and its annotations carry the same timestamp, the camera frame's ``stamp_ns``, so that
Foxglove's image panel pairs each frame with its boxes.
"""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np

from wastedepth.schemas.array import Image
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    LidarScanMsg,
    ObjectDepthsMsg,
)

COMPRESSED_IMAGE = "foxglove.CompressedImage"
IMAGE_ANNOTATIONS = "foxglove.ImageAnnotations"
POINT_CLOUD = "foxglove.PointCloud"
FRAME_TRANSFORM = "foxglove.FrameTransform"
SCENE_UPDATE = "foxglove.SceneUpdate"

# The odometry frame a CameraFrame's pose places the camera in (CameraPose.frame's default).
ODOM_FRAME = "odom"
# How long an object's 3D entity stays once drawn (the next frame's replaces it), and its size
# (a marker of a piece of litter's size: the message does not carry the object's extent).
ENTITY_LIFETIME_NS = 500_000_000
ENTITY_SIZE_M = 0.1
# A SceneEntity's primitive lists: Foxglove's schema requires each, empty where unused.
_NO_PRIMITIVES = ("metadata", "arrows", "cubes", "cylinders", "lines", "triangles", "models")

# The frame a LidarScan's points are in unless it says otherwise.
LIDAR_FRAME = LidarScanMsg.model_fields["sensor_frame"].default

# foxglove.PointsAnnotationType and foxglove.NumericType values.
LINE_LOOP = 2
FLOAT32 = 7

# The colour of boxes with a depth, and of boxes without one.
BOX_RGBA = (0.1, 0.9, 0.2, 1.0)
NO_DEPTH_RGBA = (1.0, 0.6, 0.0, 1.0)

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_NUMBER = {"type": "number"}
_POINT2 = {"type": "object", "title": "foxglove.Point2", "properties": dict(x=_NUMBER, y=_NUMBER)}
_COLOR = {
    "type": "object",
    "title": "foxglove.Color",
    "properties": {c: _NUMBER for c in "rgba"},
}
_BYTES = {"type": "string", "contentEncoding": "base64"}

SCHEMAS: dict[str, dict] = {
    COMPRESSED_IMAGE: {
        "title": COMPRESSED_IMAGE,
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": _BYTES,
            "format": {"type": "string"},
        },
    },
    IMAGE_ANNOTATIONS: {
        "title": IMAGE_ANNOTATIONS,
        "type": "object",
        "properties": {
            "circles": {"type": "array", "items": {"type": "object"}},
            "points": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.PointsAnnotation",
                    "properties": {
                        "timestamp": _TIME,
                        "type": {"type": "integer", "enum": [0, 1, 2, 3, 4]},
                        "points": {"type": "array", "items": _POINT2},
                        "outline_color": _COLOR,
                        "outline_colors": {"type": "array", "items": _COLOR},
                        "fill_color": _COLOR,
                        "thickness": _NUMBER,
                    },
                },
            },
            "texts": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.TextAnnotation",
                    "properties": {
                        "timestamp": _TIME,
                        "position": _POINT2,
                        "text": {"type": "string"},
                        "font_size": _NUMBER,
                        "text_color": _COLOR,
                        "background_color": _COLOR,
                    },
                },
            },
        },
    },
    POINT_CLOUD: {
        "title": POINT_CLOUD,
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "type": "object",
                "title": "foxglove.Pose",
                "properties": {
                    "position": {"type": "object", "properties": {a: _NUMBER for a in "xyz"}},
                    "orientation": {"type": "object", "properties": {a: _NUMBER for a in "xyzw"}},
                },
            },
            "point_stride": {"type": "integer", "minimum": 0},
            "fields": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.PackedElementField",
                    "properties": {
                        "name": {"type": "string"},
                        "offset": {"type": "integer", "minimum": 0},
                        "type": {"type": "integer", "enum": list(range(9))},
                    },
                },
            },
            "data": _BYTES,
        },
    },
    FRAME_TRANSFORM: {
        "title": FRAME_TRANSFORM,
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": {"type": "object", "properties": {a: _NUMBER for a in "xyz"}},
            "rotation": {"type": "object", "properties": {a: _NUMBER for a in "xyzw"}},
        },
    },
}


_VEC3 = {"type": "object", "properties": {a: _NUMBER for a in "xyz"}}
_POSE = {
    "type": "object",
    "title": "foxglove.Pose",
    "properties": {
        "position": _VEC3,
        "orientation": {"type": "object", "properties": {a: _NUMBER for a in "xyzw"}},
    },
}
SCHEMAS[SCENE_UPDATE] = {
    "title": SCENE_UPDATE,
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "title": "foxglove.SceneEntity",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": {
                        "type": "object",
                        "title": "duration",
                        "properties": _TIME["properties"],
                    },  # fmt: skip
                    "frame_locked": {"type": "boolean"},
                    **{k: {"type": "array", "items": {"type": "object"}} for k in _NO_PRIMITIVES},
                    "spheres": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "title": "foxglove.SpherePrimitive",
                            "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
                        },
                    },  # fmt: skip
                    "texts": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "title": "foxglove.TextPrimitive",
                            "properties": {
                                "pose": _POSE,
                                "billboard": {"type": "boolean"},
                                "font_size": _NUMBER,
                                "scale_invariant": {"type": "boolean"},
                                "color": _COLOR,
                                "text": {"type": "string"},
                            },
                        },
                    },  # fmt: skip
                },
            },
        },
    },
}


def schema_text(name: str) -> bytes:
    """The JSON Schema of Foxglove message ``name``, as written into a recording (UTF-8)."""
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()


def timestamp(stamp_ns: int) -> dict[str, int]:
    """Foxglove's ``time``: whole seconds and nanoseconds of an integer-nanosecond stamp."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    return dict(zip("rgba", c, strict=True))


def compressed_image(frame: CameraFrame, jpeg_quality: int = 80) -> dict | None:
    """``foxglove.CompressedImage`` of the frame's RGB: its JPEG bytes as sent, or a raw rgb8
    frame compressed at ``jpeg_quality``; None when the frame carries no RGB."""
    img = frame.rgb
    if img is None:
        return None
    if img.encoding == "rgb8":
        img = Image.rgb(img.to_numpy(), jpeg_quality=jpeg_quality)
    return {
        "timestamp": timestamp(frame.stamp_ns),
        "frame_id": frame.sensor_frame,
        "data": base64.b64encode(bytes(img.data)).decode("ascii"),
        "format": "jpeg",
    }


def depth_label(
    class_name: str, score: float, depth_m: float | None, track_id: int | None = None
) -> str:
    """The text shown by a box: ``bottle #17 0.87 2.41 m`` (``#17``: its track id, when it has
    one; ``no depth`` when there is none)."""
    depth = "no depth" if depth_m is None else f"{depth_m:.2f} m"
    track = "" if track_id is None else f" #{track_id}"
    return f"{class_name}{track} {score:.2f} {depth}"


def image_annotations(msg: ObjectDepthsMsg) -> dict:
    """``foxglove.ImageAnnotations`` of one frame's objects: each box as a closed polygon (image
    pixels, origin at the top-left corner of the top-left pixel) and its depth label above it."""
    ts = timestamp(msg.stamp_ns)
    points, texts = [], []
    for o in msg.objects:
        x1, y1, x2, y2 = (float(v) for v in o.box)
        colour = _rgba(BOX_RGBA if o.depth_m is not None else NO_DEPTH_RGBA)
        points.append(
            {
                "timestamp": ts,
                "type": LINE_LOOP,
                "points": [{"x": x, "y": y} for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2))],
                "outline_color": colour,
                "outline_colors": [],
                "fill_color": _rgba((0.0, 0.0, 0.0, 0.0)),
                "thickness": 2.0,
            }
        )
        texts.append(
            {
                "timestamp": ts,
                "position": {"x": x1, "y": max(y1 - 4.0, 12.0)},
                "text": depth_label(o.class_name, o.score, o.depth_m, o.track_id),
                "font_size": 12.0,
                "text_color": _rgba((1.0, 1.0, 1.0, 1.0)),
                "background_color": _rgba((0.0, 0.0, 0.0, 0.6)),
            }
        )
    return {"circles": [], "points": points, "texts": texts}


def point_cloud(scan: LidarScanMsg) -> dict:
    """``foxglove.PointCloud`` of one LiDAR revolution in its own frame (x forward, y left, z up,
    metres): packed little-endian float32 ``x y z intensity`` (16 bytes a point; intensity 0 when
    the scan has none)."""
    xyz = scan.points.to_numpy()
    packed = np.zeros((xyz.shape[0], 4), "<f4")
    packed[:, :3] = xyz
    if scan.intensity is not None:
        packed[:, 3] = scan.intensity.to_numpy()
    fields = [
        {"name": name, "offset": 4 * i, "type": FLOAT32}
        for i, name in enumerate(("x", "y", "z", "intensity"))
    ]
    return {
        "timestamp": timestamp(scan.stamp_ns),
        "frame_id": scan.sensor_frame,
        "pose": {
            "position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "point_stride": 16,
        "fields": fields,
        "data": base64.b64encode(packed.tobytes()).decode("ascii"),
    }


def quaternion(R: np.ndarray) -> dict[str, float]:
    """The unit quaternion ``{x, y, z, w}`` of the (3, 3) rotation matrix ``R`` (w >= 0)."""
    rvec = cv2.Rodrigues(np.asarray(R, np.float64))[0].reshape(3)
    angle = float(np.linalg.norm(rvec))
    axis = rvec / angle if angle > 0 else np.zeros(3)
    x, y, z = axis * np.sin(angle / 2)
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(np.cos(angle / 2))}


def frame_transform(calib: CameraCalibration, lidar_frame: str = LIDAR_FRAME) -> dict:
    """``foxglove.FrameTransform`` placing the LiDAR frame in the camera's optical frame: the
    pose of ``lidar_frame`` (child) in ``calib.sensor_frame`` (parent) is ``T_cam_lidar``, so a
    3D panel draws the scans and the camera together."""
    T = np.asarray(calib.T_cam_lidar, np.float64)
    return {
        "timestamp": timestamp(calib.stamp_ns),
        "parent_frame_id": calib.sensor_frame,
        "child_frame_id": lidar_frame,
        "translation": dict(zip("xyz", (float(v) for v in T[:3, 3]), strict=True)),
        "rotation": quaternion(T[:3, :3]),
    }


def _entity(ts, frame: str, eid: str, life, locked: bool, sphere: dict, text: dict) -> dict:
    """One ``foxglove.SceneEntity``: a sphere and a text."""
    out = {"timestamp": ts, "frame_id": frame, "id": eid, "lifetime": life, "frame_locked": locked}
    out.update({k: [] for k in _NO_PRIMITIVES})
    out.update(spheres=[sphere], texts=[text])
    return out


def _label(xyz, text: str) -> dict:
    return {"pose": _pose(xyz), "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": _rgba((1.0, 1.0, 1.0, 1.0)), "text": text}  # fmt: skip


def _pose(xyz) -> dict:
    return {
        "position": dict(zip("xyz", (float(v) for v in xyz), strict=True)),
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }


def scene_update(msg: ObjectDepthsMsg, camera_frame: str = "camera_color_optical_frame") -> dict:
    """``foxglove.SceneUpdate`` of one frame's objects: an entity per object with a depth (id
    ``track-N`` for a tracked one, else ``object-I``), a sphere of the object's size at its
    camera-frame position (the track's smoothed one where tracked) and its depth label above it,
    living ``ENTITY_LIFETIME_NS``."""
    ts = timestamp(msg.stamp_ns)
    life = timestamp(ENTITY_LIFETIME_NS)
    entities = []
    for i, o in enumerate(msg.objects):
        xyz = o.track.xyz_m if o.track is not None and o.track.xyz_m is not None else o.xyz_m
        if xyz is None:
            continue
        size = ENTITY_SIZE_M
        label = depth_label(o.class_name, o.score, o.depth_m, o.track_id)
        above = (xyz[0], xyz[1] - size, xyz[2])  # y down: above the object
        eid = f"track-{o.track_id}" if o.track_id is not None else f"object-{i}"
        sphere = {"pose": _pose(xyz), "size": dict.fromkeys("xyz", size), "color": _rgba(BOX_RGBA)}
        entities.append(_entity(ts, camera_frame, eid, life, False, sphere, _label(above, label)))
    return {"deletions": [], "entities": entities}


def map_scene(msg) -> dict:
    """``foxglove.SceneUpdate`` of a ``WasteMap`` message: an entity ``map-N`` per entry, a
    sphere of its 1-sigma (at least 5 cm) at its position in the map's frame (``odom`` when the
    map is in the odometry frame, else the camera's), labelled with class, id and views."""
    frame = ODOM_FRAME if msg.frame == "world" else "camera_color_optical_frame"
    ts = timestamp(msg.stamp_ns)
    forever = {"sec": 0, "nsec": 0}
    entities = []
    for e in msg.entries:
        size = dict.fromkeys("xyz", max(0.05, e.sigma_m))
        sphere = {"pose": _pose(e.xyz_m), "size": size, "color": _rgba((0.2, 0.5, 1.0, 0.8))}
        text = _label(e.xyz_m, f"{e.class_name} map {e.id} ({e.observations} views)")
        entities.append(_entity(ts, frame, f"map-{e.id}", forever, True, sphere, text))
    # type 1: delete ALL of the channel's entities first (an entry removed is gone)
    return {"deletions": [{"timestamp": ts, "type": 1, "id": ""}], "entities": entities}


def pose_transform(frame: CameraFrame) -> dict | None:
    """``foxglove.FrameTransform`` placing the camera's optical frame in the odometry frame at
    the frame's stamp (its ``pose``), or None without one: the camera <-> map link."""
    if frame.pose is None:
        return None
    T = np.asarray(frame.pose.T_frame_cam, np.float64)
    return {
        "timestamp": timestamp(frame.stamp_ns),
        "parent_frame_id": frame.pose.frame,
        "child_frame_id": frame.sensor_frame,
        "translation": dict(zip("xyz", (float(v) for v in T[:3, 3]), strict=True)),
        "rotation": quaternion(T[:3, :3]),
    }


def view_messages(key: str, msg, jpeg_quality: int = 80) -> list[tuple[str, str, dict]]:
    """Each ``(channel name, Foxglove schema name, message)`` of wire message ``msg`` received
    on ``key`` (none: it has no view): the one mapping of the recorded ``--view`` channels and
    the live server (``wastedepth view``). ValueError for RGB that does not decode."""
    from wastedepth.schemas import keys
    from wastedepth.schemas.messages import WasteMap

    robot = keys.robot_of(key)
    if isinstance(msg, CameraFrame) and key == keys.camera_rgb(robot):
        out = compressed_image(msg, jpeg_quality)
        return [] if out is None else [("camera", COMPRESSED_IMAGE, out)]
    if isinstance(msg, CameraFrame) and key == keys.camera_frame(robot):
        tf = pose_transform(msg)
        return [] if tf is None else [("tf_odom", FRAME_TRANSFORM, tf)]
    if isinstance(msg, LidarScanMsg):
        return [("lidar", POINT_CLOUD, point_cloud(msg))]
    if isinstance(msg, CameraCalibration):
        return [("tf", FRAME_TRANSFORM, frame_transform(msg))]
    if isinstance(msg, ObjectDepthsMsg) and not msg.stale:
        return [
            ("annotations", IMAGE_ANNOTATIONS, image_annotations(msg)),
            ("scene", SCENE_UPDATE, scene_update(msg)),
        ]
    if isinstance(msg, WasteMap):
        return [("map", SCENE_UPDATE, map_scene(msg))]
    return []
