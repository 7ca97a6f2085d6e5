"""Calibration files: every format read, the project format round-trips, every broken file
gets an error naming the file, the field and the problem."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from factories import lidar_to_camera, make_camera, random_calibration
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.calib import R_OPTICAL_FROM_LIDAR, Calibration, rpy_xyz_to_T
from wastedepth.calib_io import (
    detect_kind,
    dumps_project_calibration,
    load_calibration,
    load_intrinsics,
    load_kitti_calibration,
    loads_project_calibration,
    parse_opencv_yaml,
    save_project_calibration,
)
from wastedepth.errors import CalibrationError


def _project(**over) -> dict:
    doc = {
        "format": "wastedepth.calibration/1",
        "camera": {"width": 640, "height": 480, "K": [[600, 0, 320], [0, 600, 240], [0, 0, 1]]},
        "T_cam_lidar": {"matrix": np.eye(4).tolist()},
    }
    doc.update(over)
    return doc


def _write(tmp_path, name: str, content) -> str:
    p = tmp_path / name
    p.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(p)


# ------------------------------------------------------------------------------ project format


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_project_round_trip_is_exact(seed, distortion):
    calib = random_calibration(np.random.default_rng(seed), distortion=distortion)
    back = loads_project_calibration(dumps_project_calibration(calib))
    np.testing.assert_array_equal(back.camera.K, calib.camera.K)
    np.testing.assert_array_equal(back.camera.dist, calib.camera.dist)
    np.testing.assert_array_equal(back.T_cam_lidar, calib.T_cam_lidar)
    assert back.camera.size == calib.camera.size


def test_project_file_round_trip_and_auto_detect(tmp_path):
    calib = Calibration(make_camera(dist=[0.1, -0.02, 0.001, 0.0, 0.0]), lidar_to_camera())
    path = tmp_path / "calib.json"
    save_project_calibration(path, calib)
    assert detect_kind(path) == "project"
    back = load_calibration(path, image_size=(640, 480))
    np.testing.assert_array_equal(back.T_cam_lidar, calib.T_cam_lidar)
    assert load_intrinsics(path).size == (640, 480)


def test_project_transform_forms_agree():
    T = lidar_to_camera(rpy_deg=(0, 0, 0), xyz=(0.1, -0.2, 0.3))
    rot = loads_project_calibration(
        json.dumps(
            _project(T_cam_lidar={"rotation": T[:3, :3].tolist(), "translation": T[:3, 3].tolist()})
        )
    )
    m34 = loads_project_calibration(json.dumps(_project(T_cam_lidar={"matrix": T[:3].tolist()})))
    for c in (rot, m34):
        np.testing.assert_allclose(c.T_cam_lidar, T, atol=1e-12)
    # rpy in degrees, R = Rz(yaw) Ry(pitch) Rx(roll); the LiDAR-to-optical rotation inverted is
    # roll -90, yaw -90 (R_lidar_from_optical = Rz(-90) Rx(-90))
    rpy = loads_project_calibration(
        json.dumps(_project(T_cam_lidar={"rpy_deg": [-90, 0, -90], "xyz": [0.1, -0.2, 0.3]}))
    )
    np.testing.assert_allclose(rpy.T_cam_lidar[:3, :3], R_OPTICAL_FROM_LIDAR.T, atol=1e-12)
    np.testing.assert_allclose(rpy.T_cam_lidar[:3, 3], [0.1, -0.2, 0.3])
    c = loads_project_calibration(
        json.dumps(_project(T_cam_lidar={"rpy_deg": [10, 20, 30], "xyz": [1, 2, 3]}))
    )
    np.testing.assert_allclose(c.T_cam_lidar, rpy_xyz_to_T(*np.radians([10, 20, 30]), (1, 2, 3)))


def test_project_scalar_intrinsics_and_optical_axes():
    doc = _project(
        camera={
            "width": 640,
            "height": 480,
            "fx": 600,
            "fy": 601,
            "cx": 320,
            "cy": 240,
            "dist": [0.1, 0.01, 0, 0, 0],
        },
        lidar_axes="optical",
        T_cam_lidar={"rotation": np.eye(3).tolist(), "translation": [0, 0, 0]},
    )
    c = loads_project_calibration(json.dumps(doc))
    assert (c.camera.fx, c.camera.fy) == (600, 601) and c.camera.has_distortion
    np.testing.assert_allclose(c.T_cam_lidar[:3, :3], R_OPTICAL_FROM_LIDAR)


def test_project_camera_only_needs_explicit_null():
    text = json.dumps(_project(T_cam_lidar=None))
    with pytest.raises(CalibrationError, match="null"):
        loads_project_calibration(text)
    c = loads_project_calibration(text, require_extrinsics=False)
    np.testing.assert_array_equal(c.T_cam_lidar, np.eye(4))
    assert '"T_cam_lidar": null' in dumps_project_calibration(c, camera_only=True)


def _bad_rotation():
    return {"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1.2]], "translation": [0, 0, 0]}


@pytest.mark.parametrize(
    "change, field, words",
    [
        (lambda d: d.pop("T_cam_lidar"), "T_cam_lidar", "never assumed to be the identity"),
        (lambda d: d.update(format="other/2"), "format", "wastedepth.calibration/1"),
        (lambda d: d.update(extra=1), None, "unknown keys ['extra']"),
        (lambda d: d["camera"].update(lens="x"), "camera", "unknown keys ['lens']"),
        (lambda d: d["camera"].pop("width"), "camera.width", "missing"),
        (lambda d: d["camera"].update(width=640.5), "camera.width", "whole number"),
        (lambda d: d["camera"].update(height=True), "camera.height", "whole number"),
        (lambda d: d["camera"].update(K=[[600, 0, 320], [0, 600, 240]]), "camera.K", "shape"),
        (
            lambda d: d["camera"].update(K=[[600, 0, 320], [0, float("nan"), 240], [0, 0, 1]]),
            "camera.K",
            "NaN",
        ),
        (
            lambda d: d["camera"].update(K=[[0, 0, 320], [0, 600, 240], [0, 0, 1]]),
            "camera.K",
            "positive",
        ),
        (
            lambda d: d["camera"].update(K=[[600, 0, 1320], [0, 600, 240], [0, 0, 1]]),
            "camera.K",
            "outside the 640x480 image",
        ),
        (lambda d: d["camera"].update(fx=600), "camera", "not both"),
        (lambda d: d["camera"].update(dist=[0.1, 0.2, 0.3]), "camera.dist", "got 3"),
        (lambda d: d.update(T_cam_lidar=_bad_rotation()), "T_cam_lidar.rotation", "orthonormal"),
        (
            lambda d: d.update(T_cam_lidar={"matrix": [[1, 0], [0, 1]]}),
            "T_cam_lidar.matrix",
            "shape",
        ),
        (
            lambda d: d.update(T_cam_lidar={"matrix": np.eye(4).tolist(), "xyz": [0, 0, 0]}),
            "T_cam_lidar",
            "exactly one of",
        ),
        (
            lambda d: d.update(T_cam_lidar={"rpy_deg": [0, 0], "xyz": [0, 0, 0]}),
            "T_cam_lidar.rpy_deg",
            "3 numbers",
        ),
        (
            lambda d: d.update(T_cam_lidar={"rotation": np.eye(3).tolist(), "translation": "0"}),
            "T_cam_lidar.translation",
            "expected",
        ),
        (lambda d: d.update(lidar_axes="flu"), "lidar_axes", "expected one of"),
    ],
)
def test_project_errors_name_file_and_field(tmp_path, change, field, words):
    doc = _project()
    change(doc)
    path = _write(tmp_path, "bad.json", doc)
    with pytest.raises(CalibrationError) as e:
        load_calibration(path)
    assert e.value.source == path and e.value.field == field, str(e.value)
    assert words in str(e.value) and path in str(e.value)


def test_not_json(tmp_path):
    path = _write(tmp_path, "c.json", "{not json")
    with pytest.raises(CalibrationError, match="not valid JSON") as e:
        load_calibration(path)
    assert e.value.source == path


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(CalibrationError, match="file not found"):
        load_calibration(tmp_path / "nope.json")
    with pytest.raises(CalibrationError, match="unknown calibration format"):
        load_calibration(_write(tmp_path, "c.txt", "hello world\n"))


def test_image_size_mismatch(tmp_path):
    path = _write(tmp_path, "c.json", _project())
    with pytest.raises(CalibrationError, match="640x480 but the image is 1280x720"):
        load_calibration(path, image_size=(1280, 720))


# ------------------------------------------------------------------------------ OpenCV / ROS

ROS_YAML = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo   # a comment
camera_matrix:
  rows: 3
  cols: 3
  data: [615.5, 0, 321.25,
         0, 616.0, 239.75, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1, -0.25, 0.001, -0.002, 0.05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [600, 0, 320, 0, 0, 601, 240, 0, 0, 0, 1, 0]
"""


def test_ros_camera_info_yaml(tmp_path):
    path = _write(tmp_path, "cam.yaml", ROS_YAML)
    assert detect_kind(path) == "opencv"
    cam = load_intrinsics(path)
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.size) == (615.5, 616.0, 321.25, 239.75, (640, 480))
    np.testing.assert_array_equal(cam.dist, [0.1, -0.25, 0.001, -0.002, 0.05])
    from wastedepth.calib_io import load_opencv_intrinsics

    rect = load_opencv_intrinsics(path, rectified=True)
    assert (rect.fx, rect.fy, rect.has_distortion) == (600, 601, False)
    with pytest.raises(CalibrationError, match="intrinsics only") as e:
        load_calibration(path)
    assert e.value.field == "T_cam_lidar"
    assert load_calibration(path, require_extrinsics=False).camera.fx == 615.5


def test_block_list_yaml():
    doc = parse_opencv_yaml("a:\n  data:\n  - 1\n  - 2.5\nb: 'x: y'\n")
    assert doc == {"a": {"data": [1, 2.5]}, "b": "x: y"}


@pytest.mark.parametrize("ext", ["yaml", "xml"])
def test_opencv_filestorage_written_by_cv2(tmp_path, ext):
    K = np.array([[700.0, 0, 630.5], [0, 702.0, 355.25], [0, 0, 1]])
    dist = np.array([[-0.3, 0.1, 0.001, 0.002, -0.02, 0.0, 0.0, 0.01]])
    path = str(tmp_path / f"cam.{ext}")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.write("avg_reprojection_error", 0.21)
    fs.release()
    cam = load_intrinsics(path)
    np.testing.assert_allclose(cam.K, K)
    np.testing.assert_allclose(cam.dist, dist.ravel())
    assert cam.size == (1280, 720)


@pytest.mark.parametrize(
    "edit, field, words",
    [
        (lambda s: s.replace("image_width: 640\n", ""), "image_width/image_height", "missing"),
        (
            lambda s: s.replace(
                "rows: 3\n  cols: 3\n  data: [615.5", "rows: 3\n  cols: 2\n  data: [615.5"
            ),
            "camera_matrix.data",
            "3x2",
        ),
        (lambda s: s.replace("plumb_bob", "equidistant"), "distortion_model", "unsupported"),
        (lambda s: s.replace("321.25", "nan"), "camera_matrix.data", "NaN"),
        (
            lambda s: s.replace("rows: 3\n  cols: 4", "rows: 3\n  cols: 3").replace(
                "data: [600, 0, 320, 0, 0, 601, 240, 0, 0, 0, 1, 0]",
                "data: [1, 0, 0, 0, 1, 0, 0, 0, 1]",
            ),
            "projection_matrix",
            "3x4",
        ),
        (
            lambda s: s.replace("image_width: 640", "image_width: 64"),
            "camera_matrix",
            "outside the 64x480 image",
        ),
    ],
)
def test_opencv_yaml_errors(tmp_path, edit, field, words):
    path = _write(tmp_path, "cam.yaml", edit(ROS_YAML))
    with pytest.raises(CalibrationError) as e:
        load_intrinsics(path)
    assert e.value.source == path and e.value.field == field and words in str(e.value), str(e.value)


def test_yaml_syntax_error_names_line(tmp_path):
    path = _write(tmp_path, "cam.yaml", "image_width: 640\nthis is not yaml\n")
    with pytest.raises(CalibrationError, match="line 2"):
        load_intrinsics(path)


@pytest.mark.parametrize(
    "text, words",
    [
        ("- 640\n- 480\n", "expected a YAML mapping of fields, got a list"),
        ("# only a comment\n", "empty file"),
        ("image_width: 640\ncamera_matrix: [1, 2\n", "line 2"),
        ("image_width: 640\n  image_height: 480\n", "line 2"),
    ],
)
def test_yaml_that_is_no_camera_document(tmp_path, text, words):
    path = _write(tmp_path, "cam.yaml", text)
    with pytest.raises(CalibrationError, match=words) as e:
        load_intrinsics(path)
    assert e.value.source == path


# ------------------------------------------------------------------------------ KITTI


def test_kitti_reproduces_P2_R0_Tr(shared_data):
    path = shared_data / "kitti_object_samples/training/calib/000001.txt"
    calib = load_calibration(path, image_size=(1242, 375))
    from wastedepth.calib_io import parse_kitti_calib

    d = parse_kitti_calib(path.read_text())
    P2 = d["P2"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = d["R0_rect"].reshape(3, 3)
    Tr = np.vstack([d["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    np.testing.assert_allclose(
        calib.camera.K @ calib.T_cam_lidar[:3], P2 @ R0 @ Tr, rtol=1e-10, atol=1e-9
    )
    assert calib.camera.fx == 721.5377 and calib.camera.size == (1242, 375)
    # camera 3 sits 0.53 m right of camera 2: points move 0.53 m to its left (-x)
    cam3 = load_kitti_calibration(path, image_size=(1242, 375), cam=3)
    assert abs(cam3.T_cam_lidar[0, 3] - calib.T_cam_lidar[0, 3] + 0.532) < 0.01


def test_kitti_needs_image_size(shared_data):
    path = shared_data / "kitti_object_samples/training/calib/000001.txt"
    with pytest.raises(CalibrationError, match="pass image_size") as e:
        load_calibration(path)
    assert e.value.field == "image_size"


def test_kitti_errors(tmp_path):
    good = "P2: " + " ".join(["700 0 600 0 0 700 180 0 0 0 1 0"]) + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
    path = _write(tmp_path, "k.txt", good + "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n")
    assert load_calibration(path, image_size=(1200, 360)).camera.fx == 700
    path = _write(tmp_path, "k.txt", good)
    with pytest.raises(CalibrationError, match="missing") as e:
        load_calibration(path, image_size=(1200, 360))
    assert e.value.field == "Tr_velo_to_cam"
    path = _write(tmp_path, "k.txt", good + "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0\n")
    with pytest.raises(CalibrationError, match="11") as e:
        load_calibration(path, image_size=(1200, 360))
    assert e.value.field == "Tr_velo_to_cam"
    path = _write(tmp_path, "k.txt", good + "Tr_velo_to_cam: 0 -2 0 0 0 0 -1 0 1 0 0 0\n")
    with pytest.raises(CalibrationError, match="orthonormal"):
        load_calibration(path, image_size=(1200, 360))


# ------------------------------------------------------------------------------ JSON intrinsics


def test_open3d_json_is_column_major(shared_data):
    path = shared_data / "rgbd_realsense_6dposeannotator/realsense_intrinsic.json"
    assert detect_kind(path) == "json_intrinsics"
    cam = load_intrinsics(path)
    assert cam.size == (640, 480)
    np.testing.assert_allclose(
        [cam.fx, cam.fy, cam.cx, cam.cy], [622.43927, 622.43933, 315.74634, 250.80446], atol=1e-4
    )


def test_rs2_json(tmp_path):
    doc = {
        "width": 640,
        "height": 480,
        "fx": 615.0,
        "fy": 615.5,
        "ppx": 320.5,
        "ppy": 240.5,
        "coeffs": [0, 0, 0, 0, 0],
        "model": "Inverse Brown Conrady",
    }
    cam = load_intrinsics(_write(tmp_path, "rs.json", doc))
    assert (cam.fx, cam.cy, cam.has_distortion) == (615.0, 240.5, False)
    doc.update(coeffs=[0.1, 0, 0, 0, 0], model="Brown Conrady")
    assert load_intrinsics(_write(tmp_path, "rs.json", doc)).has_distortion
    doc.update(model="Inverse Brown Conrady")  # accepted as the live camera is (it was refused)
    assert load_intrinsics(_write(tmp_path, "rs.json", doc)).has_distortion
    doc.update(model="rational")
    with pytest.raises(CalibrationError, match="unknown distortion model 'rational'") as e:
        load_intrinsics(_write(tmp_path, "rs.json", doc))
    assert e.value.field == "model"
    doc.update(model="none", serial="123")
    with pytest.raises(CalibrationError, match="unknown keys"):
        load_intrinsics(_write(tmp_path, "rs.json", doc))


@pytest.mark.parametrize(
    "model", ["brown_conrady", "modified_brown_conrady", "inverse_brown_conrady", "ftheta"]
)
def test_rs2_json_gives_the_intrinsics_of_the_live_camera(tmp_path, model):
    """One conversion: an rs2_intrinsics file saved from a camera loads as that camera's own
    intrinsics (calib_formats.realsense.camera_from_rs), whatever its distortion model."""
    from wastedepth.calib_formats.realsense import camera_from_rs

    c = {"ftheta": [0.02, 0, 0, 0, 0]}.get(model, [-0.0557, 0.0659, -0.0005, 0.0009, -0.0208])
    rs = dict(width=640, height=480, fx=615.3, fy=615.9, ppx=321.2, ppy=239.4)
    doc = {**rs, "model": "distortion." + model, "coeffs": c}
    cam = load_intrinsics(_write(tmp_path, "rs.json", doc))
    live = camera_from_rs(**rs, model=model, coeffs=c)
    np.testing.assert_array_equal(cam.K, live.K)
    np.testing.assert_array_equal(cam.dist, live.dist)
    assert cam.has_distortion and cam.size == (640, 480)


def test_unknown_json_intrinsics(tmp_path):
    with pytest.raises(CalibrationError, match="not a known intrinsics JSON"):
        load_intrinsics(_write(tmp_path, "x.json", {"w": 1}))


def test_ros_rectified_stream_with_empty_distortion(tmp_path):
    text = ROS_YAML.replace(
        "  rows: 1\n  cols: 5\n  data: [0.1, -0.25, 0.001, -0.002, 0.05]",
        "  rows: 1\n  cols: 0\n  data: []",
    )
    cam = load_intrinsics(_write(tmp_path, "cam.yaml", text))
    assert not cam.has_distortion and cam.fx == 615.5
