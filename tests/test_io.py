"""File readers and writers: PCD (ascii, binary, binary_compressed), KITTI .bin, .npy, depth
and RGB images; NaN points, empty scans and broken files."""

from __future__ import annotations

import io
import struct

import cv2
import numpy as np
import pytest
from factories import small_lidar, synthetic_scan

from wastedepth.errors import InputError
from wastedepth.io import (
    clean_scan,
    read_depth,
    read_depth_m,
    read_image_rgb,
    read_kitti_bin,
    read_lidar,
    read_npy_points,
    read_pcd,
    write_depth_png,
    write_image_rgb,
    write_pcd,
)
from wastedepth.io.lzf import lzf_decompress
from wastedepth.types import LidarScan


def _scan(n=500) -> LidarScan:
    return synthetic_scan(small_lidar(8, azimuth_step_deg=2.0)).select(np.arange(n))


def _header(fields, sizes, types, n, data, counts=None) -> bytes:
    counts = counts or [1] * len(fields)
    return (
        "# .PCD v0.7\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join(map(str, counts))}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {n}\nDATA {data}\n"
    ).encode()


def _lzf_literals(raw: bytes) -> bytes:
    """A valid LZF stream of literal runs only (the simplest encoder)."""
    out = bytearray()
    for i in range(0, len(raw), 32):
        chunk = raw[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


@pytest.mark.parametrize("binary", [True, False])
def test_pcd_round_trip(binary):
    scan = _scan()
    buf = io.BytesIO()
    write_pcd(buf, scan, binary=binary)
    back = read_pcd(io.BytesIO(buf.getvalue()))
    np.testing.assert_allclose(back.xyz, scan.xyz, rtol=1e-6)
    np.testing.assert_array_equal(back.ring, scan.ring)
    np.testing.assert_allclose(back.intensity, scan.intensity)
    np.testing.assert_allclose(back.time_s, scan.time_s, rtol=1e-6)


def test_pcd_fields_in_any_order_with_extras():
    # binary record: ring U2, pad, rgb F4, z y x F4, normal F4 x3 (COUNT 3), intensity U1
    n = 4
    dt = np.dtype(
        [
            ("ring", "<u2"),
            ("_", "u1", (2,)),
            ("rgb", "<f4"),
            ("z", "<f4"),
            ("y", "<f4"),
            ("x", "<f4"),
            ("normal", "<f4", (3,)),
            ("intensity", "u1"),
        ]
    )
    rec = np.zeros(n, dt)
    rec["x"], rec["y"], rec["z"] = [1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12]
    rec["ring"], rec["intensity"] = [3, 2, 1, 0], [10, 20, 30, 40]
    head = _header(
        ["ring", "_", "rgb", "z", "y", "x", "normal", "intensity"],
        [2, 1, 4, 4, 4, 4, 4, 1],
        ["U", "U", "F", "F", "F", "F", "F", "U"],
        n,
        "binary",
        [1, 2, 1, 1, 1, 1, 3, 1],
    )
    scan = read_pcd(io.BytesIO(head + rec.tobytes()))
    np.testing.assert_array_equal(scan.xyz[:, 0], [1, 2, 3, 4])
    np.testing.assert_array_equal(scan.xyz[:, 2], [9, 10, 11, 12])
    assert scan.ring.tolist() == [3, 2, 1, 0] and scan.intensity.tolist() == [10, 20, 30, 40]
    assert scan.time_s is None


def test_pcd_xyz_only_ascii_and_ouster_time():
    text = _header(["x", "y", "z", "t"], [4, 4, 4, 4], ["F", "F", "F", "U"], 2, "ascii")
    scan = read_pcd(io.BytesIO(text + b"1 2 3 0\n4 5 nan 50000000\n"))
    assert scan.intensity is None and scan.ring is None
    np.testing.assert_allclose(scan.time_s, [0.0, 0.05])
    assert np.isnan(scan.xyz[1, 2])  # readers keep NaN points ...
    clean, dropped = clean_scan(scan)  # ... and clean_scan drops and counts them
    assert dropped == 1 and len(clean) == 1 and clean.time_s.tolist() == [0.0]


def test_pcd_binary_compressed():
    scan = _scan(40)
    n = len(scan)
    cols = [scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2], scan.intensity]
    raw = b"".join(np.ascontiguousarray(c, "<f4").tobytes() for c in cols)  # column-major
    comp = _lzf_literals(raw)
    head = _header(["x", "y", "z", "intensity"], [4] * 4, ["F"] * 4, n, "binary_compressed")
    back = read_pcd(io.BytesIO(head + struct.pack("<II", len(comp), len(raw)) + comp))
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    np.testing.assert_array_equal(back.intensity, scan.intensity)


def test_lzf_back_references():
    # "abc" literal, then a 6-byte copy from 3 back, then a long copy (length 2+7+5=14) from 9 back
    stream = bytes([2]) + b"abc" + bytes([4 << 5, 2]) + bytes([7 << 5, 5, 8])
    assert lzf_decompress(stream, 23) == b"abc" * 3 + b"abcabcabcabcab"
    with pytest.raises(InputError, match="corrupt LZF"):
        lzf_decompress(bytes([4 << 5, 200]), 6)
    with pytest.raises(InputError, match="header says"):
        lzf_decompress(bytes([2]) + b"abc", 5)
    with pytest.raises(InputError, match="truncated"):  # a back reference missing its offset
        lzf_decompress(bytes([2]) + b"abc" + bytes([4 << 5]), 9)


@pytest.mark.parametrize(
    "data, words",
    [
        (_header(["x", "y"], [4, 4], ["F", "F"], 1, "ascii") + b"1 2\n", "no 'z' field"),
        (
            _header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 3, "binary") + b"\0" * 20,
            "expected 36",
        ),
        (
            _header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 2, "ascii") + b"1 2 3\n",
            "expected 2 x 3",
        ),
        (
            _header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 1, "ascii") + b"1 2 a\n",
            "non-number",
        ),
        (
            _header(["x", "y", "z"], [4, 4, 2], ["F", "F", "F"], 1, "ascii") + b"1 2 3\n",
            "TYPE/SIZE",
        ),
        (_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 1, "zip") + b"", "unknown PCD DATA"),
        (b"VERSION 0.7\nFIELDS x y z\n", "DATA line"),
        (_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 0, "ascii"), "no points"),
    ],
)
def test_pcd_errors(data, words):
    with pytest.raises(InputError, match=words):
        read_pcd(io.BytesIO(data))


def test_empty_files_are_errors_unless_allowed(tmp_path):
    head = _header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], 0, "binary")
    assert len(read_pcd(io.BytesIO(head), allow_empty=True)) == 0
    path = tmp_path / "e.bin"
    path.write_bytes(b"")
    with pytest.raises(InputError, match="no points"):
        read_lidar(path)
    assert len(read_lidar(path, allow_empty=True)) == 0


def test_kitti_bin_and_npy(tmp_path):
    pts = np.arange(40, dtype=np.float32).reshape(10, 4)
    (tmp_path / "a.bin").write_bytes(pts.tobytes())
    scan = read_lidar(tmp_path / "a.bin")
    np.testing.assert_array_equal(scan.xyz, pts[:, :3])
    np.testing.assert_array_equal(scan.intensity, pts[:, 3])
    (tmp_path / "bad.bin").write_bytes(pts.tobytes()[:-4])
    with pytest.raises(InputError, match="16-byte"):
        read_kitti_bin(tmp_path / "bad.bin")
    np.save(tmp_path / "p3.npy", pts[:, :3])
    assert read_lidar(tmp_path / "p3.npy").intensity is None
    np.save(tmp_path / "p4.npy", pts)
    np.testing.assert_array_equal(read_npy_points(tmp_path / "p4.npy").intensity, pts[:, 3])
    rec = np.zeros(3, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("ring", "u2")])
    rec["ring"] = [1, 2, 3]
    np.save(tmp_path / "s.npy", rec)
    assert read_lidar(tmp_path / "s.npy").ring.tolist() == [1, 2, 3]
    np.save(tmp_path / "bad.npy", np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        read_lidar(tmp_path / "bad.npy")
    with pytest.raises(InputError, match="unknown LiDAR file type"):
        read_lidar(tmp_path / "x.las")
    with pytest.raises(InputError, match="file not found"):
        read_lidar(tmp_path / "missing.pcd")


@pytest.mark.parametrize("ext", [".bin", ".pcd", ".npy"])
def test_a_19_byte_lidar_file_is_refused_naming_the_file(tmp_path, ext):
    path = tmp_path / f"scan{ext}"
    path.write_bytes(bytes(range(19)))
    with pytest.raises(InputError) as e:
        read_lidar(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    "read, name",
    [
        (read_lidar, "scan.bin"),
        (read_lidar, "scan.pcd"),
        (read_lidar, "scan.npy"),
        (read_image_rgb, "frame.png"),
        (read_depth_m, "depth.npy"),
    ],
)
def test_a_folder_is_refused_as_a_folder(tmp_path, read, name):
    (tmp_path / name).mkdir()
    with pytest.raises(InputError, match="is a folder"):
        read(tmp_path / name)


def test_pcd_path_round_trip(tmp_path):
    scan = _scan()
    write_pcd(tmp_path / "s.pcd", scan)
    np.testing.assert_array_equal(read_lidar(tmp_path / "s.pcd").xyz, scan.xyz)


def test_clean_scan_without_nan_returns_the_same_scan():
    scan = _scan()
    assert clean_scan(scan) == (scan, 0)


def test_depth_png_and_npy(tmp_path):
    depth_m = np.array([[0.0, 0.3, 1.2344], [3.0, np.nan, 70.0]], np.float32)
    write_depth_png(tmp_path / "d.png", depth_m, depth_scale=0.001)
    raw, scale = read_depth(tmp_path / "d.png", 0.001)
    assert raw.dtype == np.uint16 and raw.tolist() == [[0, 300, 1234], [3000, 0, 0]]
    assert scale == 0.001
    np.testing.assert_allclose(
        read_depth_m(tmp_path / "d.png", 0.001)[0], [0, 0.3, 1.234], rtol=1e-6
    )
    with pytest.raises(InputError, match="needs depth_scale"):
        read_depth(tmp_path / "d.png")
    np.save(tmp_path / "d.npy", depth_m)
    raw, scale = read_depth(tmp_path / "d.npy")
    assert scale == 0.001 and raw[0, 2] == 1234 and raw[1, 1] == 0 and raw[1, 2] == 0
    cv2.imwrite(str(tmp_path / "d8.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        read_depth(tmp_path / "d8.png", 0.001)


def test_real_realsense_depth(shared_data):
    raw, scale = read_depth(shared_data / "rgbd_realsense_6dposeannotator/depth.png", 0.001)
    assert raw.shape == (480, 640) and raw.max() == 1581 and 0.01 < np.mean(raw == 0) < 0.05


def test_rgb_channel_order(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 255  # red
    write_image_rgb(tmp_path / "r.png", rgb)
    assert read_image_rgb(tmp_path / "r.png")[0, 0].tolist() == [255, 0, 0]
    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 0] = 255  # blue, written by OpenCV
    cv2.imwrite(str(tmp_path / "b.png"), bgr)
    assert read_image_rgb(tmp_path / "b.png")[0, 0].tolist() == [0, 0, 255]
    cv2.imwrite(str(tmp_path / "g.png"), np.full((4, 5), 9, np.uint8))
    assert read_image_rgb(tmp_path / "g.png").shape == (4, 5, 3)
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not an image"):
        read_image_rgb(tmp_path / "x.png")
    with pytest.raises(InputError, match="file not found"):
        read_image_rgb(tmp_path / "none.png")


def test_real_epvelasco_pcd(shared_data):
    scan = read_lidar(shared_data / "vlp16_camera_epvelasco/1621940222454757.pcd")
    assert len(scan) == 21_903 and scan.ring.min() == 0 and scan.ring.max() == 15
    assert scan.intensity is not None and scan.time_s is not None
    r = np.linalg.norm(scan.xyz, axis=1)
    assert 116 < r.max() < 117
    assert clean_scan(scan)[1] == 0


def test_real_nebula_pcd_rings_from_its_channel_field(shared_data):
    """nebula names the laser ``channel``; the PCD reader and the PointCloud2 conversion take
    the same ring names (one table), so both read it."""
    from wastedepth.io._common import RING_NAMES
    from wastedepth.sources import rosmsg

    scan = read_lidar(shared_data / "velodyne_vlp16_rosbag2_nebula/1673400472138016708.pcd")
    assert len(scan) == 14_831 and scan.ring is not None
    rings = set(np.unique(scan.ring).tolist())
    assert rings <= set(range(16)) and len(rings) == 15  # laser 0 sees nothing indoors
    assert "channel" in RING_NAMES and rosmsg.RING_NAMES is RING_NAMES


def test_real_kitti_bin(shared_data):
    scan = read_lidar(shared_data / "kitti_object_samples/training/velodyne/000001.bin")
    assert len(scan) == 120_268 and scan.intensity.max() <= 1.0
