"""ROS message conversions (``wastedepth.sources.rosmsg``) on messages built with rosbags' own
message
classes (ROS 2 Humble and ROS 1 Noetic typestores) from the real RealSense and KITTI frames.

The builders here (``image_msg``, ``cloud_msg``, ...) are also used by ``test_bag.py`` to write
bags; each writes the message layout a driver would (row padding, field order, byte order).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import CalibrationError
from wastedepth.io import read_depth, read_image_rgb, read_lidar
from wastedepth.sources import rosmsg
from wastedepth.types import LidarScan

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
# Noetic's store lacks tf2_msgs; its definition is the ROS 2 one (a ROS 1 bag embeds it anyway).
ROS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))

# PointField datatypes
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NP_OF = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4"}
_NP_OF |= {FLOAT32: "f4", FLOAT64: "f8"}


def header(ts, stamp_ns: int, frame: str, seq: int = 0):
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def image_msg(ts, arr, encoding, stamp_ns=0, frame="cam", pad=0, bigendian=False):
    """An Image of ``arr`` ((H, W[, C]) in the encoding's channel order), rows padded by ``pad``
    bytes, multi-byte pixels in the byte order asked."""
    h, w = arr.shape[:2]
    a = arr.astype(arr.dtype.newbyteorder(">" if bigendian else "<"))
    row = np.ascontiguousarray(a).view(np.uint8).reshape(h, -1)
    data = np.full((h, row.shape[1] + pad), 0xAB, np.uint8)  # padding bytes are garbage
    data[:, : row.shape[1]] = row
    return ts.types["sensor_msgs/msg/Image"](
        header=header(ts, stamp_ns, frame),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=data.shape[1],
        data=data.reshape(-1),
    )


def compressed_msg(ts, data: bytes, fmt: str, stamp_ns=0, frame="cam"):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=header(ts, stamp_ns, frame), format=fmt, data=np.frombuffer(data, np.uint8)
    )


def compressed_depth_png(depth_mm: np.ndarray) -> bytes:
    """compressed_depth_image_transport's 16UC1 layout: 12-byte header, then a 16-bit PNG."""
    ok, png = cv2.imencode(".png", depth_mm.astype(np.uint16))
    assert ok
    return np.array([0], "<i4").tobytes() + np.zeros(2, "<f4").tobytes() + png.tobytes()


def compressed_depth_inverse(depth_m: np.ndarray, depth_max=10.0, quant=100.0) -> bytes:
    """compressed_depth_image_transport's 32FC1 layout: inverse depth q = a / z + b in a PNG."""
    a = np.float32(quant * (quant + 1.0))
    b = np.float32(1.0 - a / np.float32(depth_max))
    z = depth_m.astype(np.float32)
    with np.errstate(divide="ignore"):
        q = np.where((z < depth_max) & (z > 0), a / z + b, 0).astype(np.uint16)
    ok, png = cv2.imencode(".png", q)
    assert ok
    return np.array([0], "<i4").tobytes() + np.array([a, b], "<f4").tobytes() + png.tobytes()


def camera_info_msg(ts, cam: CameraIntrinsics, model="plumb_bob", D=None, stamp_ns=0, frame="cam"):
    T = ts.types
    D = np.asarray(cam.dist if D is None else D, np.float64)
    K = cam.K.reshape(-1).astype(np.float64)
    P = np.c_[cam.K, np.zeros(3)].reshape(-1)
    ros1 = "K" in T["sensor_msgs/msg/CameraInfo"].__dataclass_fields__
    fields = {"D": D, "K": K, "R": np.eye(3).reshape(-1), "P": P}
    if not ros1:
        fields = {k.lower(): v for k, v in fields.items()}
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ts, stamp_ns, frame),
        height=cam.height,
        width=cam.width,
        distortion_model=model,
        binning_x=0,
        binning_y=0,
        roi=roi,
        **fields,
    )


# The field layout test bags use: not x, y, z first, mixed types, a float64 x, padding.
SHUFFLED = (("intensity", UINT16), ("z", FLOAT32), ("ring", UINT8), ("x", FLOAT64))
SHUFFLED += (("time", FLOAT32), ("y", FLOAT32))


def cloud_msg(
    ts, scan: LidarScan, layout=SHUFFLED, stamp_ns=0, frame="velodyne", pad=3, height=1,
    row_pad=0, bigendian=False,
):  # fmt: skip
    """A PointCloud2 of ``scan`` with fields in ``layout`` order ((name, datatype) pairs), each
    point followed by ``pad`` unused bytes, ``height`` rows each padded by ``row_pad`` bytes."""
    T = ts.types
    cols = {
        "x": scan.xyz[:, 0], "y": scan.xyz[:, 1], "z": scan.xyz[:, 2],
        "intensity": scan.intensity, "ring": scan.ring, "time": scan.time_s,
    }  # fmt: skip
    order = ">" if bigendian else "<"
    names = [n for n, _ in layout]
    formats = [order + _NP_OF[t] for _, t in layout]
    dt = np.dtype({"names": names, "formats": formats})
    dt = np.dtype({"names": names, "formats": formats, "offsets": [dt.fields[n][1] for n in names],
                   "itemsize": dt.itemsize + pad})  # fmt: skip
    n = len(scan)
    assert n % height == 0
    pts = np.zeros(n, dt)
    for name in names:
        if cols.get(name) is not None:
            pts[name] = cols[name]
    width = n // height
    rows = pts.view(np.uint8).reshape(height, width * dt.itemsize)
    data = np.full((height, rows.shape[1] + row_pad), 0xCD, np.uint8)
    data[:, : rows.shape[1]] = rows
    fields = [
        T["sensor_msgs/msg/PointField"](name=nm, offset=dt.fields[nm][1], datatype=t, count=1)
        for nm, t in layout
    ]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(ts, stamp_ns, frame),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=bigendian,
        point_step=dt.itemsize,
        row_step=data.shape[1],
        data=data.reshape(-1),
        is_dense=True,
    )


def tf_msg(ts, edges, stamp_ns=0):
    """A TFMessage of ``(parent, child, T_parent_child)`` transforms."""
    T = ts.types
    out = []
    for parent, child, M in edges:
        q = _quaternion(M[:3, :3])
        out.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(ts, stamp_ns, parent),
                child_frame_id=child,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=T["geometry_msgs/msg/Vector3"](*map(float, M[:3, 3])),
                    rotation=T["geometry_msgs/msg/Quaternion"](*q),
                ),
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


def _quaternion(R) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, through cv2's Rodrigues vector (independent of the
    matrix formula under test)."""
    rvec, _ = cv2.Rodrigues(np.asarray(R, np.float64))
    angle = float(np.linalg.norm(rvec))
    axis = rvec.reshape(-1) / angle if angle > 0 else np.zeros(3)
    s = np.sin(angle / 2)
    return (*(axis * s).tolist(), float(np.cos(angle / 2)))


def rigid(rvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    T[:3, 3] = t
    return T


# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def realsense(shared_data):
    d = shared_data / "rgbd_realsense_6dposeannotator"
    depth, scale = read_depth(d / "depth.png", 0.001)
    return read_image_rgb(d / "rgb.png"), depth


@pytest.mark.parametrize("ts", [ROS2, ROS1], ids=["ros2", "ros1"])
@pytest.mark.parametrize("pad", [0, 5])
def test_colour_images_in_every_channel_order_give_the_same_rgb(realsense, ts, pad):
    rgb, _ = realsense
    np.testing.assert_array_equal(rosmsg.image_to_rgb(image_msg(ts, rgb, "rgb8", pad=pad)), rgb)
    bgr = image_msg(ts, rgb[..., ::-1], "bgr8", pad=pad)
    np.testing.assert_array_equal(rosmsg.to_rgb(bgr), rgb)
    rgba = image_msg(ts, np.dstack([rgb, np.full(rgb.shape[:2], 7, np.uint8)]), "rgba8", pad=pad)
    np.testing.assert_array_equal(rosmsg.image_to_rgb(rgba), rgb)
    mono = image_msg(ts, rgb[..., 1], "mono8", pad=pad)
    np.testing.assert_array_equal(rosmsg.image_to_rgb(mono), np.repeat(rgb[..., 1:2], 3, axis=2))
    assert not rosmsg.image_is_depth(bgr) and not rosmsg.image_is_depth(mono)


@pytest.mark.parametrize("bigendian", [False, True])
def test_16bit_depth_is_millimetres_in_either_byte_order_with_row_padding(realsense, bigendian):
    _, depth = realsense
    for enc in ("16UC1", "mono16"):
        msg = image_msg(ROS2, depth, enc, pad=6, bigendian=bigendian)
        assert rosmsg.image_is_depth(msg)
        out = rosmsg.to_depth(msg)
        assert out.dtype == np.uint16 and out.flags.c_contiguous
        np.testing.assert_array_equal(out, depth)


@pytest.mark.parametrize("bigendian", [False, True])
def test_float_depth_in_metres_becomes_the_same_millimetres(realsense, bigendian):
    _, depth = realsense
    metres = np.where(depth > 0, depth / 1000.0, np.nan).astype(np.float32)
    metres[0, :5] = [-1.0, 0.0, np.inf, 70.0, 0.0004]  # invalid, none, too far, sub-mm
    want = depth.copy()
    want[0, :5] = [0, 0, 0, 0, 0]  # 0.4 mm rounds to 0 = no data
    msg = image_msg(ROS2, metres, "32FC1", pad=4, bigendian=bigendian)
    np.testing.assert_array_equal(rosmsg.image_to_depth(msg), want)


def test_compressed_colour_jpeg_and_png(realsense):
    rgb, _ = realsense
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    msg = compressed_msg(ROS2, png.tobytes(), "bgr8; png compressed bgr8")
    np.testing.assert_array_equal(rosmsg.to_rgb(msg), rgb)
    assert not rosmsg.image_is_depth(msg)
    # A target of rgb8 means the encoder was handed RGB bytes: no channel swap on the way out.
    ok, png_rgb = cv2.imencode(".png", rgb)
    msg = compressed_msg(ROS2, png_rgb.tobytes(), "rgb8; png compressed rgb8")
    np.testing.assert_array_equal(rosmsg.to_rgb(msg), rgb)
    ok, jpg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    out = rosmsg.to_rgb(compressed_msg(ROS2, jpg.tobytes(), "jpeg"))
    assert out.shape == rgb.shape and np.abs(out.astype(int) - rgb).mean() < 3
    red_bgr = np.zeros((8, 8, 3), np.uint8)
    red_bgr[..., 2] = 200
    ok, jpg = cv2.imencode(".jpg", red_bgr)
    out = rosmsg.to_rgb(compressed_msg(ROS2, jpg.tobytes(), "bgr8; jpeg compressed bgr8"))
    assert out[..., 0].mean() > 150 and out[..., 2].mean() < 50  # red stays red


def test_compressed_depth_16uc1_is_exact(realsense):
    _, depth = realsense
    msg = compressed_msg(ROS2, compressed_depth_png(depth), "16UC1; compressedDepth png")
    assert rosmsg.image_is_depth(msg)
    np.testing.assert_array_equal(rosmsg.to_depth(msg), depth)
    old = compressed_msg(ROS2, compressed_depth_png(depth), "16UC1; compressedDepth")
    np.testing.assert_array_equal(rosmsg.to_depth(old), depth)


def test_compressed_depth_32fc1_inverts_the_quantisation(realsense):
    _, depth = realsense
    metres = depth.astype(np.float32) / 1000.0
    msg = compressed_msg(ROS2, compressed_depth_inverse(metres), "32FC1; compressedDepth png")
    out = rosmsg.to_depth(msg)
    # the inverse-depth step at z is z^2 / a = 0.25 mm at 1.58 m: within a millimetre
    assert np.array_equal(out == 0, depth == 0)
    assert np.abs(out.astype(int) - depth).max() <= 1


def test_bad_images_are_one_clear_error(realsense):
    rgb, depth = realsense
    msg = image_msg(ROS2, rgb, "rgb8")
    short = ROS2.types["sensor_msgs/msg/Image"](**{**msg.__dict__, "data": msg.data[:-10]})
    with pytest.raises(rosmsg.RosMessageError, match="holds 921590 bytes, expected step"):
        rosmsg.to_rgb(short)
    yuv = ROS2.types["sensor_msgs/msg/Image"](**{**msg.__dict__, "encoding": "yuv422"})
    with pytest.raises(rosmsg.RosMessageError, match="'yuv422' is not supported"):
        rosmsg.image_is_depth(yuv)
    with pytest.raises(rosmsg.RosMessageError, match="not a depth encoding"):
        rosmsg.to_depth(msg)
    bad = compressed_msg(ROS2, b"\x00" * 40, "16UC1; compressedDepth png")
    with pytest.raises(rosmsg.RosMessageError, match="cannot decode"):
        rosmsg.to_depth(bad)
    rvl = compressed_msg(ROS2, compressed_depth_png(depth), "16UC1; compressedDepth rvl")
    with pytest.raises(rosmsg.RosMessageError, match="RVL"):
        rosmsg.to_depth(rvl)


# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ts", [ROS2, ROS1], ids=["ros2", "ros1"])
def test_camera_info_gives_opencv_intrinsics(ts):
    K = [[622.4, 0, 315.7], [0, 622.5, 250.8], [0, 0, 1]]
    pb = [0.11, -0.25, 0.001, -0.002, 0.09]
    cam = rosmsg.camera_info_to_intrinsics(camera_info_msg(ts, CameraIntrinsics(K, 640, 480, pb)))
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, pb)
    assert cam.size == (640, 480)
    rp = [0.11, -0.25, 0.001, -0.002, 0.09, 0.3, -0.1, 0.05]
    info = camera_info_msg(ts, CameraIntrinsics(K, 640, 480), "rational_polynomial", rp)
    cam = rosmsg.camera_info_to_intrinsics(info)
    np.testing.assert_array_equal(cam.dist, rp)
    # the coefficients mean what OpenCV means by them: same pixels as cv2.projectPoints
    p = np.array([[0.3, -0.2, 1.0], [-0.4, 0.25, 2.0]])
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), np.asarray(K, float), np.asarray(rp))
    ours, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(ours, ref)
    zero = camera_info_msg(ts, CameraIntrinsics(K, 640, 480), "plumb_bob", [0.0] * 5)
    assert not rosmsg.camera_info_to_intrinsics(zero).has_distortion


def test_camera_info_with_the_realsense_sdks_model_names_converts_as_a_live_camera():
    """An SDK recording writes rs2_distortion names; D is then the SDK's five coeffs."""
    from wastedepth.calib_formats.realsense import camera_from_rs

    K = [[615.3, 0, 321.2], [0, 615.9, 239.4], [0, 0, 1]]
    c = [-0.0557, 0.0659, -0.0005, 0.0009, -0.0208]
    base = CameraIntrinsics(K, 640, 480)
    for label, name in [
        ("Brown Conrady", "brown_conrady"),
        ("Inverse Brown Conrady", "inverse_brown_conrady"),
        ("Modified Brown Conrady", "modified_brown_conrady"),
    ]:
        cam = rosmsg.camera_info_to_intrinsics(camera_info_msg(ROS1, base, label, c))
        live = camera_from_rs(
            width=640, height=480, fx=615.3, fy=615.9, ppx=321.2, ppy=239.4, model=name, coeffs=c
        )
        np.testing.assert_array_equal(cam.K, live.K)
        np.testing.assert_array_equal(cam.dist, live.dist)
    assert cam.dist.size == 5  # the modified model is fitted, not copied
    zero = camera_info_msg(ROS1, base, "Inverse Brown Conrady", [0.0] * 5)
    assert not rosmsg.camera_info_to_intrinsics(zero).has_distortion
    skewed = camera_info_msg(ROS1, CameraIntrinsics(K, 640, 480), "Brown Conrady", c)
    skewed.K[1] = 0.5
    with pytest.raises(CalibrationError, match="info: K: expected \\[fx, 0, ppx"):
        rosmsg.camera_info_to_intrinsics(skewed, source="info")


def test_camera_info_refusals():
    cam = CameraIntrinsics([[600, 0, 320], [0, 600, 240], [0, 0, 1]], 640, 480)
    fish = camera_info_msg(ROS2, cam, "equidistant", [0.1, 0.0, 0.0, 0.0])
    with pytest.raises(CalibrationError, match="/cam/info: distortion_model: unsupported"):
        rosmsg.camera_info_to_intrinsics(fish, source="/cam/info")
    uncalibrated = camera_info_msg(ROS2, cam)
    uncalibrated.k[:] = 0
    assert rosmsg.camera_info_to_intrinsics(uncalibrated) is None
    binned = camera_info_msg(ROS2, cam)
    binned.binning_x = 2
    with pytest.raises(CalibrationError, match="binning 2x0"):
        rosmsg.camera_info_to_intrinsics(binned)
    hd = CameraIntrinsics([[900, 0, 640], [0, 900, 360], [0, 0, 1]], 1280, 720)
    wrong = camera_info_msg(ROS2, hd)
    wrong.width, wrong.height = 320, 240  # K's principal point lies outside a 320x240 image
    with pytest.raises(CalibrationError, match="principal point"):
        rosmsg.camera_info_to_intrinsics(wrong)


# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kitti_scan(shared_data):
    scan = read_lidar(shared_data / "kitti_object_samples/training/velodyne/000003.bin")
    n = len(scan) - len(scan) % 10  # ten rows for the organised-cloud case
    rng = np.random.default_rng(3)
    return LidarScan(
        scan.xyz[:n],
        scan.intensity[:n] * 255.0,  # KITTI reflectance 0..1 -> uint16 counts, exact integers
        np.floor(rng.uniform(0, 64, n)).astype(np.uint16),
        np.linspace(0.0, 0.1, n, dtype=np.float32),
        stamp_ns=1_234_567_890_123,
    )


def _check_scan(out: LidarScan, scan: LidarScan) -> None:
    np.testing.assert_array_equal(out.xyz, scan.xyz)
    np.testing.assert_array_equal(out.intensity, np.floor(scan.intensity))
    np.testing.assert_array_equal(out.ring, scan.ring)
    np.testing.assert_array_equal(out.time_s, scan.time_s)


@pytest.mark.parametrize("bigendian", [False, True])
@pytest.mark.parametrize("height, row_pad", [(1, 0), (10, 7)])
def test_pointcloud2_in_any_field_order_layout_and_byte_order(kitti_scan, bigendian, height,
                                                              row_pad):  # fmt: skip
    msg = cloud_msg(ROS2, kitti_scan, stamp_ns=kitti_scan.stamp_ns, height=height,
                    row_pad=row_pad, bigendian=bigendian)  # fmt: skip
    assert msg.point_step == 8 + 4 + 4 + 2 + 1 + 4 + 3  # packed, then 3 bytes of padding
    out = rosmsg.pointcloud2_to_scan(msg)
    assert out.stamp_ns == kitti_scan.stamp_ns
    _check_scan(out, kitti_scan)


def test_pointcloud2_optional_fields_and_other_time_conventions(kitti_scan):
    xyz_only = (("y", FLOAT32), ("x", FLOAT32), ("z", FLOAT32))
    out = rosmsg.pointcloud2_to_scan(cloud_msg(ROS1, kitti_scan, xyz_only, pad=0))
    np.testing.assert_array_equal(out.xyz, kitti_scan.xyz)
    assert out.intensity is None and out.ring is None and out.time_s is None
    # Ouster-style "t": integer nanoseconds since the stamp
    ns = LidarScan(kitti_scan.xyz, time_s=np.arange(len(kitti_scan)) * 1000)
    layout = (("x", FLOAT32), ("y", FLOAT32), ("z", FLOAT32), ("t", UINT32))
    msg = cloud_msg(ROS2, LidarScan(kitti_scan.xyz), layout)
    view = msg.data.reshape(-1, msg.point_step)
    view[:, 12:16] = np.ascontiguousarray(ns.time_s.astype("<u4")).view(np.uint8).reshape(-1, 4)
    out = rosmsg.pointcloud2_to_scan(msg)
    np.testing.assert_allclose(out.time_s, np.arange(len(kitti_scan)) * 1e-6, rtol=1e-6)


def test_pointcloud2_drops_non_finite_points(kitti_scan):
    xyz = kitti_scan.xyz.copy()
    xyz[::7, 1] = np.nan
    xyz[3::11, 2] = np.inf
    scan = LidarScan(xyz, kitti_scan.intensity, kitti_scan.ring, kitti_scan.time_s)
    msg = cloud_msg(ROS2, scan)
    msg.is_dense = False
    out = rosmsg.pointcloud2_to_scan(msg)
    keep = np.isfinite(xyz).all(axis=1)
    assert len(out) == keep.sum() < len(xyz)
    _check_scan(out, scan.select(keep))


def test_pointcloud2_refusals(kitti_scan):
    no_x = (("y", FLOAT32), ("z", FLOAT32), ("intensity", FLOAT32))
    with pytest.raises(rosmsg.RosMessageError, match="no x field .*fields: y, z, intensity"):
        rosmsg.pointcloud2_to_scan(cloud_msg(ROS2, kitti_scan, no_x))
    msg = cloud_msg(ROS2, kitti_scan)
    msg.fields[0].offset = msg.point_step - 1
    with pytest.raises(rosmsg.RosMessageError, match="does not fit in point_step"):
        rosmsg.pointcloud2_to_scan(msg)
    msg = cloud_msg(ROS2, kitti_scan)
    msg.data = msg.data[:-1]
    with pytest.raises(rosmsg.RosMessageError, match="expected row_step x height"):
        rosmsg.pointcloud2_to_scan(msg)
    msg = cloud_msg(ROS2, kitti_scan)
    msg.fields[1].datatype = 42
    with pytest.raises(rosmsg.RosMessageError, match="unknown datatype 42"):
        rosmsg.pointcloud2_to_scan(msg)


# --------------------------------------------------------------------------------------------


def test_tf_chains_compose_into_T_cam_lidar():
    # the realsense2_camera and velodyne driver trees, hung off one base_link
    T_base_cam = rigid([0.01, -0.02, 0.03], [0.20, 0.0, 0.50])
    T_cam_color = rigid([0.0, 0.0, 0.002], [0.0, 0.015, 0.0])
    T_color_opt = rigid(cv2.Rodrigues(np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]]))[0].ravel(),
                        [0, 0, 0])  # fmt: skip
    T_base_velo = rigid([0.0, 0.05, -0.01], [0.0, 0.0, 0.90])
    msgs = [
        tf_msg(ROS2, [("base_link", "camera_link", T_base_cam),
                      ("camera_link", "camera_color_frame", T_cam_color),
                      ("camera_color_frame", "camera_color_optical_frame", T_color_opt)]),
        tf_msg(ROS1, [("/base_link", "/velodyne", T_base_velo)]),  # ROS 1 tf's leading slash
    ]  # fmt: skip
    edges = rosmsg.tf_edges(msgs)
    assert rosmsg.tf_frames(edges) >= {"base_link", "velodyne", "camera_color_optical_frame"}
    want = np.linalg.inv(T_base_cam @ T_cam_color @ T_color_opt) @ T_base_velo
    got = rosmsg.transform_between(edges, rosmsg.DEFAULT_CAMERA_FRAME, rosmsg.DEFAULT_LIDAR_FRAME)
    np.testing.assert_allclose(got, want, atol=1e-12)
    back = rosmsg.transform_between(edges, "velodyne", "camera_color_optical_frame")
    np.testing.assert_allclose(back @ got, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(rosmsg.transform_between(edges, "velodyne", "velodyne"), np.eye(4))
    assert rosmsg.transform_between(edges, "velodyne", "odom") is None
    other = rosmsg.tf_edges([tf_msg(ROS2, [("map", "odom", np.eye(4))])])
    assert rosmsg.transform_between(edges + other, "velodyne", "odom") is None


def test_quaternions_become_rotations():
    for rvec in ([0.0, 0.0, 0.0], [0.3, -1.2, 2.0], [np.pi, 0.0, 0.0]):
        R = cv2.Rodrigues(np.asarray(rvec))[0]
        x, y, z, w = _quaternion(R)
        np.testing.assert_allclose(rosmsg.quaternion_to_matrix(x, y, z, w), R, atol=1e-12)
        np.testing.assert_allclose(rosmsg.quaternion_to_matrix(2 * x, 2 * y, 2 * z, 2 * w), R,
                                   atol=1e-12)  # fmt: skip
    with pytest.raises(rosmsg.RosMessageError, match="no rotation"):
        rosmsg.quaternion_to_matrix(0, 0, 0, 0)
