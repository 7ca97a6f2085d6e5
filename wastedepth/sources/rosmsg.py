"""ROS messages -> numpy arrays and wastedepth types: pure conversions, no I/O.

The messages are the objects that rosbags deserializes (ROS 1 and ROS 2 alike), read by
attribute, so any object with the same fields converts. Covered:

- ``sensor_msgs/Image``: colour ``rgb8``, ``bgr8``, ``mono8`` (also ``rgba8``, ``bgra8``) to
  (H, W, 3) uint8 RGB; depth ``16UC1`` / ``mono16`` (millimetres, REP 118) and ``32FC1``
  (metres) to (H, W) uint16 millimetres. ``step`` (row padding) and ``is_bigendian`` honoured.
- ``sensor_msgs/CompressedImage``: JPEG / PNG colour (``compressed_image_transport``) and
  ``compressedDepth`` PNG with its 12-byte header (``compressed_depth_image_transport``).
- ``sensor_msgs/CameraInfo`` to :class:`~wastedepth.calib.CameraIntrinsics` (``plumb_bob`` and
  ``rational_polynomial`` D are already OpenCV's coefficient order; the RealSense SDK's own
  model names, which its ``.bag`` recordings write, go through
  :mod:`wastedepth.calib_formats.realsense`).
- ``sensor_msgs/PointCloud2`` to :class:`~wastedepth.types.LidarScan`, fields read at the offsets
  and types the message declares.
- ``tf2_msgs/TFMessage`` to rigid transforms between two frames, chains composed.
- ``velodyne_msgs/VelodyneScan`` to its raw packet payloads and stamps (decoding them is
  :class:`wastedepth.sources.velodyne_packets.PacketDecoder`'s job).

Every error is a :class:`RosMessageError` naming the field and what was wrong.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.calib_formats.opencv import intrinsics_from_opencv_dict
from wastedepth.calib_formats.realsense import MODELS as RS_MODELS
from wastedepth.calib_formats.realsense import camera_from_rs, model_name
from wastedepth.errors import CalibrationError, InputError
from wastedepth.io import depth_m_to_z16
from wastedepth.io._common import INTENSITY_NAMES, RING_NAMES
from wastedepth.types import LidarScan

# The frame names that the realsense2_camera and velodyne ROS drivers use by default.
DEFAULT_CAMERA_FRAME = "camera_color_optical_frame"
DEFAULT_LIDAR_FRAME = "velodyne"

# Depth images become uint16 in these units (REP 118: 16-bit depth is millimetres).
DEPTH_SCALE_M = 0.001

# sensor_msgs/Image encodings: (bytes per pixel, numpy scalar type of one channel).
_COLOUR_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
_DEPTH_ENCODINGS = {"16uc1": "u2", "mono16": "u2", "32fc1": "f4"}

# sensor_msgs/PointField datatypes -> numpy type codes (without byte order).
_POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
# PointCloud2 field names accepted for the time channel (first match wins); intensity and ring
# take the point readers' names (wastedepth.io._common).
_TIME_NAMES = ("time", "t", "time_stamp", "timestamp")
# sensor_msgs/distortion_models.h names (and the empty one of an uncalibrated driver): read as
# OpenCV documents; any other name the RealSense SDK uses is its own (rs2_distortion).
_ROS_MODELS = ("plumb_bob", "rational_polynomial", "equidistant", "none", "")

# compressed_depth_image_transport: int32 format + float32 depthParam[2], before the PNG.
_COMPRESSED_DEPTH_HEADER = np.dtype([("format", "<i4"), ("quant_a", "<f4"), ("quant_b", "<f4")])


class RosMessageError(InputError):
    """A ROS message that cannot be converted: an unknown encoding, a size that does not add up,
    a missing field. The message names the field and the problem."""


class UnsupportedEncoding(RosMessageError):
    """An image encoding (or compressed format) this package does not convert: a robot's
    camera set to another pixel format; sources count it (``unsupported_encoding``) apart from
    broken messages."""


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` (``sec``, ``nanosec``; rosbags maps ROS 1 time to it too)
    as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(msg: Any) -> int:
    """The message's ``header.stamp`` in integer nanoseconds (the sensor's capture time)."""
    return stamp_ns(msg.header.stamp)


def _bytes(data: Any) -> np.ndarray:
    """A message's ``uint8[]`` payload as a flat uint8 array (rosbags gives numpy arrays)."""
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


# --------------------------------------------------------------------------------------------
# sensor_msgs/Image and CompressedImage


def image_is_depth(msg: Any) -> bool:
    """True when an Image or CompressedImage carries depth (16UC1, mono16, 32FC1, compressedDepth)
    rather than colour; raises on an encoding that is neither."""
    if hasattr(msg, "encoding"):
        enc = msg.encoding.lower()
        if enc in _DEPTH_ENCODINGS:
            return True
        if enc in _COLOUR_ENCODINGS:
            return False
        raise UnsupportedEncoding(
            f"Image encoding {msg.encoding!r} is not supported: expected one of "
            f"{', '.join(['rgb8', 'bgr8', 'mono8', 'rgba8', 'bgra8', '16UC1', 'mono16', '32FC1'])}"
        )
    fmt = msg.format.lower()
    return "compresseddepth" in fmt or fmt.split(";")[0].strip() in _DEPTH_ENCODINGS


def _image_pixels(msg: Any, bpp: int) -> np.ndarray:
    """The (H, W * bpp) uint8 pixel bytes of an Image, row padding (``step``) removed."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = _bytes(msg.data)
    if h <= 0 or w <= 0:
        raise RosMessageError(f"Image size must be positive, got {w}x{h}")
    if step < w * bpp:
        raise RosMessageError(
            f"Image step {step} is shorter than a row: {w} px x {bpp} bytes ({msg.encoding})"
        )
    if data.size < step * h:
        raise RosMessageError(
            f"Image data holds {data.size} bytes, expected step x height = {step} x {h}"
        )
    return data[: step * h].reshape(h, step)[:, : w * bpp]


def image_to_rgb(msg: Any) -> np.ndarray:
    """A colour ``sensor_msgs/Image`` as (H, W, 3) uint8 RGB (mono8 repeated to three channels;
    alpha dropped). The array owns its memory."""
    enc = msg.encoding.lower()
    if enc not in _COLOUR_ENCODINGS:
        raise UnsupportedEncoding(
            f"Image encoding {msg.encoding!r} is not a colour encoding "
            f"(expected {', '.join(_COLOUR_ENCODINGS)})"
        )
    bpp = _COLOUR_ENCODINGS[enc]
    px = _image_pixels(msg, bpp).reshape(int(msg.height), int(msg.width), bpp)
    if enc == "mono8":
        return np.repeat(px, 3, axis=2)
    rgb = px[..., 2::-1] if enc.startswith("bgr") else px[..., :3]
    return np.ascontiguousarray(rgb)


def image_to_depth(msg: Any) -> np.ndarray:
    """A depth ``sensor_msgs/Image`` as (H, W) uint16 millimetres (:data:`DEPTH_SCALE_M`), 0 = no
    data. ``16UC1``/``mono16`` are millimetres already; ``32FC1`` metres are rounded to the
    millimetre, NaN, <= 0 and beyond 65.535 m becoming 0."""
    enc = msg.encoding.lower()
    if enc not in _DEPTH_ENCODINGS:
        raise UnsupportedEncoding(
            f"Image encoding {msg.encoding!r} is not a depth encoding (expected 16UC1, mono16, "
            "32FC1)"
        )
    code = _DEPTH_ENCODINGS[enc]
    dt = np.dtype((">" if msg.is_bigendian else "<") + code)
    px = _image_pixels(msg, dt.itemsize)
    values = np.ascontiguousarray(px).view(dt).reshape(int(msg.height), int(msg.width))
    if code == "u2":
        return values.astype(np.uint16)
    return depth_m_to_z16(values, DEPTH_SCALE_M)


def _imdecode(data: np.ndarray, what: str) -> np.ndarray:
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise RosMessageError(f"{what}: OpenCV cannot decode the {data.size} bytes as an image")
    return img


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """A colour ``sensor_msgs/CompressedImage`` (JPEG or PNG) as (H, W, 3) uint8 RGB.

    ``compressed_image_transport`` writes ``"<encoding>; <jpeg|png> compressed <target>"``: the
    encoded bytes are in the target's channel order, BGR unless the target says ``rgb``.
    """
    fmt = msg.format.lower()
    img = _imdecode(_bytes(msg.data), f"CompressedImage ({msg.format!r})")
    if img.dtype != np.uint8:
        raise RosMessageError(
            f"CompressedImage ({msg.format!r}) decodes to {img.dtype}, not an 8-bit colour image"
        )
    target = fmt.rsplit("compressed", 1)[-1].strip() if "compressed" in fmt else ""
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    if target.startswith("rgb"):
        return np.ascontiguousarray(img[..., :3])
    return np.ascontiguousarray(img[..., 2::-1])


def compressed_to_depth(msg: Any) -> np.ndarray:
    """A depth ``sensor_msgs/CompressedImage`` as (H, W) uint16 millimetres, 0 = no data.

    ``compressedDepth`` (``compressed_depth_image_transport``): a 12-byte header (int32 format,
    float32 quantisation a, b), then a 16-bit PNG: 16UC1 millimetres as they are, or for 32FC1
    the quantised inverse depth ``q``, depth = a / (q - b) metres (q = 0: no data). A plain
    16-bit PNG (``"16UC1; png compressed"``) is millimetres. RVL is not supported.
    """
    fmt = msg.format.lower()
    encoding = fmt.split(";")[0].strip()
    data = _bytes(msg.data)
    quant = None
    if "compresseddepth" in fmt:
        if "rvl" in fmt:
            raise UnsupportedEncoding(
                f"CompressedImage {msg.format!r}: RVL is not supported (PNG is)"
            )
        if data.size <= _COMPRESSED_DEPTH_HEADER.itemsize:
            raise RosMessageError(
                f"CompressedImage {msg.format!r}: {data.size} bytes, expected a 12-byte header "
                "and a PNG"
            )
        quant = data[: _COMPRESSED_DEPTH_HEADER.itemsize].view(_COMPRESSED_DEPTH_HEADER)[0]
        data = data[_COMPRESSED_DEPTH_HEADER.itemsize :]
    img = _imdecode(data, f"CompressedImage ({msg.format!r})")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise RosMessageError(
            f"CompressedImage {msg.format!r}: expected a single-channel 16-bit PNG, got "
            f"{img.dtype} with shape {img.shape}"
        )
    if encoding == "32fc1":
        if quant is None:
            raise RosMessageError(
                f"CompressedImage {msg.format!r}: 32FC1 depth needs the compressedDepth header"
            )
        a, b = float(quant["quant_a"]), float(quant["quant_b"])
        q = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            depth_m = np.where(img > 0, np.float32(a) / (q - np.float32(b)), 0.0)
        return depth_m_to_z16(depth_m, DEPTH_SCALE_M)
    if encoding not in ("16uc1", "mono16") and quant is not None:
        raise UnsupportedEncoding(
            f"CompressedImage {msg.format!r}: compressedDepth of {encoding!r} is not supported "
            "(expected 16UC1 or 32FC1)"
        )
    return img


def to_rgb(msg: Any) -> np.ndarray:
    """A colour Image or CompressedImage as (H, W, 3) uint8 RGB."""
    return image_to_rgb(msg) if hasattr(msg, "encoding") else compressed_to_rgb(msg)


def to_depth(msg: Any) -> np.ndarray:
    """A depth Image or CompressedImage as (H, W) uint16 millimetres."""
    return image_to_depth(msg) if hasattr(msg, "encoding") else compressed_to_depth(msg)


# --------------------------------------------------------------------------------------------
# sensor_msgs/CameraInfo


def _field(msg: Any, *names: str) -> Any:
    """The first of ``names`` the message has (ROS 1 spells ``K``, ``D``; ROS 2 ``k``, ``d``)."""
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise RosMessageError(f"message has none of the fields {', '.join(names)}")


def camera_info_to_intrinsics(msg: Any, *, source: str | None = None) -> CameraIntrinsics | None:
    """A ``sensor_msgs/CameraInfo`` as intrinsics of its ``width`` x ``height`` image, or None
    when K is all zero (the driver's way of saying the camera is uncalibrated).

    ``plumb_bob`` D is (k1, k2, t1, t2, k3) and ``rational_polynomial`` D is (k1, k2, t1, t2, k3,
    k4, k5, k6): OpenCV's coefficient order, taken as they are. A RealSense SDK recording names
    the SDK's ``rs2_distortion`` instead (``"Brown Conrady"``, ``"Inverse Brown Conrady"``, ...)
    with D its five ``coeffs``: converted as a live camera's are
    (:func:`~wastedepth.calib_formats.realsense.camera_from_rs`). Other models (``equidistant``),
    binning and a partial ROI are refused: the image they describe is not the one K fits.
    Errors are :class:`~wastedepth.errors.CalibrationError` naming ``source`` and the field.
    """
    K = np.asarray(_field(msg, "k", "K"), dtype=np.float64).reshape(-1)
    if K.size == 9 and not np.any(K):
        return None
    bx, by = int(getattr(msg, "binning_x", 0)), int(getattr(msg, "binning_y", 0))
    if max(bx, by) > 1:
        raise CalibrationError(
            f"binning {bx}x{by} is not supported", source=source, field="binning_x/binning_y"
        )
    roi = getattr(msg, "roi", None)
    if roi is not None and int(roi.width) and int(roi.height):
        full = (int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height))
        if full != (0, 0, int(msg.width), int(msg.height)):
            raise CalibrationError(
                f"a partial region of interest {full} is not supported", source=source, field="roi"
            )
    if msg.distortion_model not in _ROS_MODELS and model_name(msg.distortion_model) in RS_MODELS:
        return _sdk_camera_info(msg, K, source)
    doc = {
        "width": int(msg.width),
        "height": int(msg.height),
        "K": {"rows": 3, "cols": 3, "data": K.tolist()} if K.size == 9 else K.tolist(),
        "D": np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1).tolist(),
        "distortion_model": msg.distortion_model,
    }
    return intrinsics_from_opencv_dict(doc, source=source)


def _sdk_camera_info(msg: Any, K: np.ndarray, source: str | None) -> CameraIntrinsics:
    """A CameraInfo that the RealSense SDK wrote: K holds ``fx, fy, ppx, ppy`` (no skew) and D
    the model's five coefficients."""
    if K.size != 9 or K[1] or K[3] or K[6] or K[7] or K[8] != 1:
        raise CalibrationError(
            f"expected [fx, 0, ppx, 0, fy, ppy, 0, 0, 1] with the SDK's model "
            f"{msg.distortion_model!r}, got {K.tolist()}",
            source=source,
            field="K",
        )
    return camera_from_rs(
        width=int(msg.width),
        height=int(msg.height),
        fx=float(K[0]),
        fy=float(K[4]),
        ppx=float(K[2]),
        ppy=float(K[5]),
        model=msg.distortion_model,
        coeffs=np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1),
        source=source,
    )


# --------------------------------------------------------------------------------------------
# sensor_msgs/PointCloud2


def _cloud_dtype(msg: Any) -> tuple[np.dtype, dict[str, str]]:
    """A structured dtype over one point (``point_step`` bytes) holding the fields we read, and
    which message field fills each role (x, y, z, intensity, ring, time)."""
    order = ">" if msg.is_bigendian else "<"
    step = int(msg.point_step)
    fields = {}
    for f in msg.fields:
        if f.name in fields:
            raise RosMessageError(f"PointCloud2 declares the field {f.name!r} twice")
        fields[f.name] = f
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise RosMessageError(
            f"PointCloud2 has no {', '.join(missing)} field (fields: "
            f"{', '.join(fields) or 'none'}); x, y and z are required"
        )
    roles = {"x": "x", "y": "y", "z": "z"}
    for role, accepted in (
        ("intensity", INTENSITY_NAMES),
        ("ring", RING_NAMES),
        ("time", _TIME_NAMES),
    ):
        name = next((n for n in accepted if n in fields), None)
        if name is not None:
            roles[role] = name
    names, formats, offsets = [], [], []
    for role, name in roles.items():
        f = fields[name]
        code = _POINTFIELD_TYPES.get(int(f.datatype))
        if code is None:
            raise RosMessageError(f"PointCloud2 field {name!r}: unknown datatype {f.datatype}")
        if int(f.count) < 1:
            raise RosMessageError(f"PointCloud2 field {name!r}: count {f.count}")
        size = np.dtype(code).itemsize
        if int(f.offset) < 0 or int(f.offset) + size > step:
            raise RosMessageError(
                f"PointCloud2 field {name!r} (offset {f.offset}, {size} bytes) does not fit in "
                f"point_step {step}"
            )
        names.append(role)
        formats.append(order + code)
        offsets.append(int(f.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    return dtype, roles


def pointcloud2_to_scan(msg: Any) -> LidarScan:
    """A ``sensor_msgs/PointCloud2`` as a LidarScan in the cloud's frame, stamped with its header.

    x, y, z are required; intensity (also ``reflectivity``, ``i``), ring (``laser_id``,
    ``line``, ``channel``) and time are optional. Fields are read at the offsets, types, byte
    order, ``point_step`` and ``row_step`` the message declares, in any order. Time becomes
    seconds relative to the header stamp: a float ``time`` (velodyne driver) as it is, an
    integer ``t`` / ``time_stamp`` (Ouster, nebula) as nanoseconds, and absolute float seconds
    (``timestamp``, larger than 10^6 s) minus the header stamp. Non-finite points are dropped
    whatever ``is_dense`` says (a dense cloud has none to drop).
    """
    dtype, roles = _cloud_dtype(msg)
    h, w, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = _bytes(msg.data)
    if row_step < w * step:
        raise RosMessageError(
            f"PointCloud2 row_step {row_step} is shorter than width x point_step = {w} x {step}"
        )
    if data.size < row_step * h:
        raise RosMessageError(
            f"PointCloud2 data holds {data.size} bytes, expected row_step x height = "
            f"{row_step} x {h}"
        )
    rows = data[: row_step * h].reshape(h, row_step)[:, : w * step]
    pts = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    # One pass per field, each written once into its own array (a 28,800-point cloud: ~0.3 ms,
    # where stacking, casting and a row-wise isfinite().all() took 1-4 ms; bench_ros2.py).
    xyz = np.empty((pts.size, 3), np.float32)
    for i, c in enumerate("xyz"):
        xyz[:, i] = pts[c]
    finite = np.isfinite(xyz)
    keep = finite[:, 0] & finite[:, 1] & finite[:, 2]
    everything = bool(keep.all())
    # a copy either way: no array of the scan is a view into the message's buffer
    pick = np.array if everything else (lambda v: v[keep])  # noqa: E731
    stamp = header_stamp_ns(msg)
    intensity = pick(pts["intensity"]) if "intensity" in roles else None
    ring = None
    if "ring" in roles:
        ring = pick(pts["ring"])
        bad = ring.dtype.kind == "f" and not np.all(np.isfinite(ring))
        if ring.size and (bad or ring.min() < 0):
            raise RosMessageError(
                f"PointCloud2 field {roles['ring']!r} holds negative or non-finite rings"
            )
    time_s = None
    if "time" in roles:
        t = pick(pts["time"])
        if t.dtype.kind in "iu":
            time_s = t.astype(np.float64) * 1e-9
        else:
            t = t.astype(np.float64)
            absolute = t.size and _median_abs(t) > 1e6
            time_s = t - stamp * 1e-9 if absolute else t
    return LidarScan(xyz if everything else xyz[keep], intensity, ring, time_s, stamp)


def _median_abs(t: np.ndarray) -> float:
    """The median of ``|t|`` over at most ~1000 evenly spaced values, NaN ignored (whether a
    cloud's float times are absolute seconds: a decision, not a statistic)."""
    sample = np.abs(t[:: max(1, t.size // 1024)])
    return float(np.nanmedian(sample)) if not np.isnan(sample).all() else 0.0


# --------------------------------------------------------------------------------------------
# tf2_msgs/TFMessage


def frame_name(name: str) -> str:
    """A tf frame name without the leading '/' that ROS 1 tf tolerated."""
    return name.lstrip("/")


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) rotation of the quaternion (x, y, z, w) (normalised first; zero is an error)."""
    q = np.array([w, x, y, z], dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise RosMessageError(f"quaternion ({x}, {y}, {z}, {w}) has no rotation (norm {n})")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def tf_edges(msgs: Iterable[Any]) -> list[tuple[str, str, np.ndarray]]:
    """``(parent, child, T_parent_child (4, 4))`` of every transform in ``tf2_msgs/TFMessage``s.

    A ``geometry_msgs/TransformStamped`` is the child frame's pose in the parent frame, so its
    matrix maps child-frame points into the parent frame: ``p_parent = T_parent_child @ p_child``.
    """
    edges = []
    for msg in msgs:
        for ts in msg.transforms:
            tr, rot = ts.transform.translation, ts.transform.rotation
            T = np.eye(4)
            T[:3, :3] = quaternion_to_matrix(rot.x, rot.y, rot.z, rot.w)
            T[:3, 3] = (tr.x, tr.y, tr.z)
            if not np.all(np.isfinite(T)):
                raise RosMessageError(
                    f"transform {ts.header.frame_id!r} -> {ts.child_frame_id!r} is not finite"
                )
            edges.append((frame_name(ts.header.frame_id), frame_name(ts.child_frame_id), T))
    return edges


def tf_frames(edges: Sequence[tuple[str, str, np.ndarray]]) -> set[str]:
    """Every frame named in ``edges``."""
    return {f for p, c, _ in edges for f in (p, c)}


def transform_between(
    edges: Sequence[tuple[str, str, np.ndarray]], target: str, source: str
) -> np.ndarray | None:
    """``T_target_source`` (4, 4): maps points in frame ``source`` into frame ``target``, composed
    along the tf tree (up to a common ancestor and down again); None when the two frames are not
    connected. A later transform of the same parent/child pair replaces an earlier one.
    """
    target, source = frame_name(target), frame_name(source)
    latest = {(p, c): T for p, c, T in edges}
    links: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (p, c), T in latest.items():  # T maps c -> p; its inverse maps p -> c
        links.setdefault(c, []).append((p, T))
        links.setdefault(p, []).append((c, np.linalg.inv(T)))
    # Breadth-first from the source: T_frame_source for each frame reached.
    reached = {source: np.eye(4)}
    todo = deque([source])
    while todo:
        f = todo.popleft()
        if f == target:
            return reached[f]
        for g, T_g_f in links.get(f, ()):
            if g not in reached:
                reached[g] = T_g_f @ reached[f]
                todo.append(g)
    return None


# --------------------------------------------------------------------------------------------
# velodyne_msgs/VelodyneScan


def velodyne_packets(msg: Any) -> tuple[list[bytes], list[int]]:
    """The raw UDP payloads (1206 bytes each) of a ``velodyne_msgs/VelodyneScan`` and each
    packet's stamp in integer nanoseconds, in message order."""
    payloads = [_bytes(p.data).tobytes() for p in msg.packets]
    stamps = [stamp_ns(p.stamp) for p in msg.packets]
    if not payloads:
        raise RosMessageError("VelodyneScan holds no packets")
    return payloads, stamps
