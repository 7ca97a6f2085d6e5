"""RealSenseSource on recordings written here with pyrealsense2's software device and recorder.

The frames are the real D435 capture in ``../shared/data/rgbd_realsense_6dposeannotator`` (its
colour, its depth, its intrinsics read with the project's calibration loader). What the SDK needs
of such a recording for playback (found by trying, SDK 2.59):

- a colour and a depth sensor on one ``rs.software_device``, each with one ``rs.video_stream``
  carrying the real intrinsics; the depth sensor with the read-only option ``depth_units``
  (else the recording has no depth sensor and no depth scale); the depth-to-colour extrinsics
  registered (``register_extrinsics_to``), which ``rs.align`` uses;
- frames with their ``timestamp`` (ms), ``domain`` (global_time here, as a live D435 gives with
  ``global_time_enabled``) and ``frame_number``, all of which the recording keeps; no metadata;
- ``rs.recorder(path, device)`` before the sensors start, deleted to close the file; the name
  must end in ``.db3`` (``.bag`` is refused), colour and depth are stored losslessly.

On playback the SDK's pipeline syncer, fed in non-real-time mode, repeats colour frames and loses
the first ones, so the source starts the sensors itself, paused until all are started, and pairs
frames by time; these tests pin that every recorded frame comes out once, in order.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import cv2
import numpy as np
import pytest

from wastedepth.calib import CameraIntrinsics
from wastedepth.calib_io import load_intrinsics
from wastedepth.errors import InputError
from wastedepth.sources.base import Pacer
from wastedepth.sources.realsense import RealSenseSource
from wastedepth.sources.realsense_streams import choose_streams, describe_devices, device_ids

rs = pytest.importorskip("pyrealsense2")

FRAME_DIR = "rgbd_realsense_6dposeannotator"
T0_MS = 1_765_700_000_000.0  # global-time stamps are host-clock milliseconds since the epoch


@dataclass(frozen=True)
class Frame:
    """One recorded capture: the colour and depth images with their counter and stamp."""

    number: int
    stamp_ms: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) uint16, millimetres


def load_real_frame(shared_data: Path) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics]:
    """(rgb (480, 640, 3) uint8, depth (480, 640) uint16, CameraIntrinsics) of the D435 frame."""
    d = shared_data / FRAME_DIR
    rgb = cv2.cvtColor(cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == rgb.shape[:2]
    return rgb, depth, load_intrinsics(d / "realsense_intrinsic.json")


@pytest.fixture(scope="module")
def real(shared_data: Path):
    return load_real_frame(shared_data)


def rs_intrinsics(cam: CameraIntrinsics, model=None) -> object:
    i = rs.intrinsics()
    i.width, i.height = cam.width, cam.height
    i.fx, i.fy, i.ppx, i.ppy = cam.fx, cam.fy, cam.cx, cam.cy
    # What a D435's colour stream reports: "Inverse Brown Conrady" with zero coefficients.
    i.model = rs.distortion.inverse_brown_conrady if model is None else model
    i.coeffs = [0.0] * 5
    return i


def write_recording(
    path: Path,
    frames: list[Frame],
    camera: CameraIntrinsics,
    *,
    depth_camera: object | None = None,
    depth_to_color_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    depth_units: float = 0.001,
    serial: str = "838212070123",
    ir_and_imu: bool = False,
    with_depth: bool = True,
) -> Path:
    """A RealSense recording (``.db3``) of ``frames`` from a software colour + depth device.

    ``depth_camera`` (an ``rs.intrinsics``) gives the depth stream its own geometry, offset by
    ``depth_to_color_m`` from the colour camera; by default the depth stream has the colour
    stream's geometry (depth already registered to colour, as in the source files).
    ``ir_and_imu`` adds what a D435i recording also holds: an infrared stream on the stereo
    sensor and a Motion Module with an accelerometer at 90 Hz. ``with_depth=False`` records the
    colour stream alone.
    """
    w, h = camera.width, camera.height
    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Intel RealSense D435I (software)")
    dev.register_info(rs.camera_info.serial_number, serial)
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)

    def stream(kind, fmt, bpp, uid, intr, index=0):
        vs = rs.video_stream()
        vs.type, vs.fmt, vs.bpp, vs.uid, vs.index = kind, fmt, bpp, uid, index
        vs.width, vs.height, vs.fps, vs.intrinsics = w, h, 15, intr
        return vs

    color_intr = rs_intrinsics(camera)
    depth_intr = depth_camera if depth_camera is not None else color_intr
    dp = depth_sensor.add_video_stream(stream(rs.stream.depth, rs.format.z16, 2, 0, depth_intr))
    cp = color_sensor.add_video_stream(stream(rs.stream.color, rs.format.rgb8, 3, 1, color_intr))
    extr = rs.extrinsics()
    extr.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    extr.translation = list(depth_to_color_m)
    dp.register_extrinsics_to(cp, extr)
    opened = [(depth_sensor, [dp]), (color_sensor, [cp])] if with_depth else [(color_sensor, [cp])]
    if ir_and_imu:
        ir = stream(rs.stream.infrared, rs.format.y8, 1, 2, depth_intr, index=1)
        opened[0][1].append(depth_sensor.add_video_stream(ir))
        motion = dev.add_sensor("Motion Module")
        ms = rs.motion_stream()
        ms.type, ms.fmt, ms.fps, ms.uid, ms.index = (
            rs.stream.accel,
            rs.format.motion_xyz32f,
            90,
            3,
            0,
        )
        ms.intrinsics = rs.motion_device_intrinsic()
        opened.append((motion, [motion.add_motion_stream(ms)]))

    def video(sensor, profile, pixels, bpp, fr):
        f = rs.software_video_frame()
        f.pixels = np.ascontiguousarray(pixels)
        f.bpp, f.stride = bpp, bpp * w
        f.timestamp, f.domain = fr.stamp_ms, rs.timestamp_domain.global_time
        f.frame_number = fr.number
        f.profile = profile.as_video_stream_profile()
        if profile.stream_type() == rs.stream.depth:
            f.depth_units = depth_units
        sensor.on_video_frame(f)

    recorder = rs.recorder(str(path), dev)
    for sensor, profiles in opened:
        sensor.open(profiles)
        sensor.start(lambda f: None)
    for fr in frames:
        if with_depth:
            video(depth_sensor, dp, fr.depth, 2, fr)
        if ir_and_imu:
            video(depth_sensor, opened[0][1][1], (fr.depth >> 3).astype(np.uint8), 1, fr)
            for j in range(6):
                m = rs.software_motion_frame()
                m.data, m.domain = rs.vector(), rs.timestamp_domain.global_time
                m.timestamp, m.frame_number = fr.stamp_ms + 11.1 * j, fr.number * 6 + j
                m.profile = opened[2][1][0].as_motion_stream_profile()
                opened[2][0].on_motion_frame(m)
        video(color_sensor, cp, fr.rgb, 3, fr)
    for sensor, _ in opened:
        sensor.stop()
        sensor.close()
    del recorder  # closes the file
    return path


def shifted_frames(rgb, depth, numbers, stamps_ms) -> list[Frame]:
    """Frame k: the real images rolled k pixels right (frame 0 is the source files as they are),
    so that each yielded frame shows which recorded one it is."""
    return [
        Frame(n, t, np.roll(rgb, k, axis=1), np.roll(depth, k, axis=1))
        for k, (n, t) in enumerate(zip(numbers, stamps_ms, strict=True))
    ]


def test_playback_yields_the_recorded_frames_calibration_and_stamps(tmp_path, real):
    rgb, depth, cam = real
    numbers = [100, 101, 102, 103, 104]
    stamps = [T0_MS + 66.667 * k + 0.25 for k in range(5)]
    frames = shifted_frames(rgb, depth, numbers, stamps)
    path = write_recording(tmp_path / "d435.db3", frames, cam)

    src = RealSenseSource(str(path))
    assert (src.live, src.kinds, src.name) == (False, frozenset({"camera"}), f"realsense:{path}")
    parts = src.calib_parts()
    np.testing.assert_array_equal(parts.camera.K, cam.K)  # the float32 values round-trip exactly
    assert parts.camera.size == (640, 480) and not parts.camera.has_distortion
    assert parts.depth_scale_m == pytest.approx(0.001, rel=1e-6)
    assert parts.T_cam_lidar is None and parts.lidar is None

    events = list(src.events())
    assert [e.seq for e in events] == numbers
    assert [e.stamp_ns for e in events] == [round(t * 1e6) for t in stamps]
    np.testing.assert_array_equal(events[0].rgb, rgb)  # the source files, byte for byte
    np.testing.assert_array_equal(events[0].depth_raw, depth)
    for ev, fr in zip(events, frames, strict=True):
        assert ev.rgb.dtype == np.uint8 and ev.depth_raw.dtype == np.uint16
        np.testing.assert_array_equal(ev.rgb, fr.rgb)
        np.testing.assert_array_equal(ev.depth_raw, fr.depth)  # paired with its own depth
        assert ev.arrival_ns is None and ev.depth_scale_m == parts.depth_scale_m
    assert src.stats() == dict.fromkeys(
        (
            "frames_dropped",
            "depth_frames_dropped",
            "out_of_order",
            "depth_unmatched",
            "frames_overrun",
            "decode_errors",
        ),
        0,
    )
    # events() plays the file again (the pacer's --loop), with the same frames.
    again = list(src.events())
    assert [e.seq for e in again] == numbers
    np.testing.assert_array_equal(again[-1].depth_raw, frames[-1].depth)
    src.close()
    assert list(src.events()) == []


def test_dropped_frames_and_stamps_going_back_are_counted(tmp_path, real):
    rgb, depth, cam = real
    numbers = [7, 8, 11, 12, 13]  # 9 and 10 dropped by the device
    stamps = [T0_MS, T0_MS + 66.7, T0_MS + 266.7, T0_MS + 333.3, T0_MS + 320.0]  # 13 goes back
    frames = shifted_frames(rgb, depth, numbers, stamps)
    src = RealSenseSource(str(write_recording(tmp_path / "gaps.db3", frames, cam)))
    events = list(src.events())
    assert [e.seq for e in events] == numbers
    assert [e.stamp_ns for e in events] == [round(t * 1e6) for t in stamps]
    for ev, fr in zip(events, frames, strict=True):
        np.testing.assert_array_equal(ev.depth_raw, fr.depth)
    stats = src.stats()
    assert (stats["frames_dropped"], stats["depth_frames_dropped"], stats["out_of_order"]) == (
        2,
        2,
        1,
    )
    assert stats["depth_unmatched"] == 0 and stats["decode_errors"] == 0
    list(src.events())  # a second pass counts its own gaps, not the jump back to frame 7
    assert src.stats()["frames_dropped"] == 4 and src.stats()["out_of_order"] == 2


def test_depth_with_its_own_geometry_is_aligned_to_colour(tmp_path, real):
    """A D435 depth stream has its own intrinsics and sits beside the colour camera: the source
    runs rs.align, and each depth pixel lands where its 3D point projects in the colour image."""
    rgb, depth, cam = real
    d = rs.intrinsics()
    d.width, d.height, d.fx, d.fy, d.ppx, d.ppy = 640, 480, 385.2, 385.2, 321.4, 238.6
    d.model, d.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    t = (0.015, 0.0, 0.0)  # depth -> colour, metres
    frames = shifted_frames(rgb, depth, [1, 2], [T0_MS, T0_MS + 66.7])
    path = write_recording(
        tmp_path / "unaligned.db3", frames, cam, depth_camera=d, depth_to_color_m=t
    )
    src = RealSenseSource(str(path))
    np.testing.assert_array_equal(src.calib_parts().camera.K, cam.K)  # the colour stream's
    ev = list(src.events())[0]
    assert ev.depth_raw.shape == (480, 640) and ev.depth_raw.dtype == np.uint16

    v, u = np.nonzero(depth)
    z = depth[v, u].astype(np.float64) * 0.001
    X = (u - d.ppx) / d.fx * z + t[0]
    Y = (v - d.ppy) / d.fy * z + t[1]
    uc = np.round(cam.fx * X / z + cam.cx).astype(int)
    vc = np.round(cam.fy * Y / z + cam.cy).astype(int)
    inside = (uc >= 0) & (uc < 640) & (vc >= 0) & (vc < 480)
    got = ev.depth_raw[vc[inside], uc[inside]].astype(np.float64) * 0.001
    close = np.abs(got - z[inside]) <= 0.01 * z[inside]
    # rs.align keeps the nearest of the depth pixels landing on one colour pixel, so at depth
    # edges a farther point is hidden: most, not all, points are found where they project.
    assert close.mean() > 0.98, close.mean()  # measured 0.995
    assert np.count_nonzero(ev.depth_raw != depth) > 0.3 * depth.size  # it did move


def test_close_from_another_thread_ends_events(tmp_path, real):
    rgb, depth, cam = real
    frames = shifted_frames(rgb, depth, range(1, 7), [T0_MS + 66.7 * k for k in range(6)])
    src = RealSenseSource(str(write_recording(tmp_path / "six.db3", frames, cam)))
    it = src.events()
    first = next(it)
    assert first.seq == 1
    closer = threading.Thread(target=src.close)
    closer.start()
    closer.join()
    # The generator ends at its next look at close(), before reading further (the playback is
    # held back by the full queue, so it cannot have finished), and releases the file.
    rest = list(it)
    assert rest == []
    src.close()  # idempotent
    assert list(src.events()) == []


def test_no_camera_and_wrong_serial_are_one_line_listing_the_devices():
    # This machine has no RealSense connected: the listing says so.
    listed = "connected: none"
    with pytest.raises(InputError) as e:
        RealSenseSource()
    assert str(e.value) == f"realsense: no camera connected; {listed}"
    with pytest.raises(InputError) as e:
        RealSenseSource("838212070123")
    assert str(e.value) == f"realsense: no camera with serial 838212070123; {listed}"


def test_a_file_that_is_not_a_recording_is_one_line_naming_it(tmp_path, shared_data):
    missing = tmp_path / "missing.db3"
    with pytest.raises(InputError, match=r"missing\.db3: no such file$"):
        RealSenseSource(str(missing))
    for name, content in (("junk.db3", b"not sqlite " * 50), ("junk.bag", b"#ROSBAG V1.0\n")):
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(InputError) as e:
            RealSenseSource(str(p))
        msg = str(e.value)
        assert msg.startswith(f"{p}: not a RealSense recording the SDK can read (")
        assert "\n" not in msg
    png = shared_data / FRAME_DIR / "rgb.png"
    with pytest.raises(InputError, match="not a RealSense recording"):
        RealSenseSource(str(png))
    with pytest.raises(InputError, match="not a file"):
        RealSenseSource(str(tmp_path) + "/")


def software_camera(cam: CameraIntrinsics, color_modes, depth_modes):
    """A software device offering colour (fmt, fps) and depth (fmt, fps) streams of ``cam``'s
    size, as a live camera's sensors offer their profiles."""
    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.0001)
    uid = 0
    for sensor, kind, modes in (
        (color_sensor, rs.stream.color, color_modes),
        (depth_sensor, rs.stream.depth, depth_modes),
    ):
        for fmt, fps in modes:
            vs = rs.video_stream()
            vs.type, vs.fmt, vs.uid, vs.index = kind, fmt, uid, 0
            vs.bpp = {rs.format.rgb8: 3, rs.format.bgr8: 3}.get(fmt, 2)
            vs.width, vs.height, vs.fps, vs.intrinsics = (
                cam.width,
                cam.height,
                fps,
                rs_intrinsics(cam),
            )
            sensor.add_video_stream(vs)
            uid += 1
    return dev


def test_live_stream_choice_takes_rgb8_and_z16_at_the_asked_size_and_rate(real):
    _, _, cam = real
    dev = software_camera(
        cam,
        [(rs.format.bgr8, 15), (rs.format.rgb8, 30), (rs.format.rgb8, 15)],
        [(rs.format.y16, 15), (rs.format.z16, 15)],
    )
    got = choose_streams(rs, dev, "realsense:1", live=True, width=640, height=480, fps=15)
    assert (got.color_format, got.width, got.height, got.fps) == ("rgb8", 640, 480, 15)
    assert got.depth_profile.format() == rs.format.z16 and got.depth_profile.fps() == 15
    assert got.depth_scale_m == pytest.approx(0.0001) and not got.needs_align
    np.testing.assert_array_equal(got.camera.K, cam.K)
    with pytest.raises(InputError) as e:
        choose_streams(rs, dev, "realsense:1", live=True, width=1280, height=720, fps=15)
    assert str(e.value) == (
        "realsense:1: no rgb8 colour stream at 1280x720@15; it offers "
        "bgr8 640x480@15, rgb8 640x480@15, rgb8 640x480@30"
    )
    with pytest.raises(InputError, match="no z16 depth stream at 640x480@30; it offers"):
        choose_streams(rs, dev, "realsense:1", live=True, width=640, height=480, fps=30)


def test_a_d435i_recording_with_infrared_and_imu_plays_its_colour_and_depth(tmp_path, real):
    rgb, depth, cam = real
    frames = shifted_frames(rgb, depth, range(1, 5), [T0_MS + 66.7 * k for k in range(4)])
    path = write_recording(tmp_path / "d435i.db3", frames, cam, ir_and_imu=True)
    src = RealSenseSource(str(path))
    events = list(src.events())
    assert [e.seq for e in events] == [1, 2, 3, 4]
    for ev, fr in zip(events, frames, strict=True):
        np.testing.assert_array_equal(ev.rgb, fr.rgb)
        np.testing.assert_array_equal(ev.depth_raw, fr.depth)
    assert not any(src.stats().values())


def test_connected_devices_are_listed_by_serial_and_name():
    devices = []
    for serial, name in (
        ("838212070123", "Intel RealSense D435I"),
        ("f1230450", "Intel RealSense L515"),
    ):
        d = rs.software_device()
        d.register_info(rs.camera_info.serial_number, serial)
        d.register_info(rs.camera_info.name, name)
        devices.append(d)
    devices.append(rs.software_device())  # one that tells neither
    assert describe_devices(device_ids(rs, devices)) == (
        "connected: 838212070123 (Intel RealSense D435I), f1230450 (Intel RealSense L515), ? (?)"
    )


def test_a_colour_only_recording_gives_frames_without_depth_at_once(tmp_path, real):
    rgb, depth, cam = real
    frames = shifted_frames(rgb, depth, range(1, 4), [T0_MS + 66.7 * k for k in range(3)])
    src = RealSenseSource(str(write_recording(tmp_path / "c.db3", frames, cam, with_depth=False)))
    assert src.calib_parts().depth_scale_m is None
    np.testing.assert_array_equal(src.calib_parts().camera.K, cam.K)
    events = list(src.events())
    assert [e.seq for e in events] == [1, 2, 3]
    assert all(e.depth_raw is None and e.depth_scale_m > 0 for e in events)
    np.testing.assert_array_equal(events[2].rgb, frames[2].rgb)
    assert src.stats()["depth_unmatched"] == 0  # no depth stream: nothing was missing


def test_the_pacer_loops_a_recording_at_its_recorded_timing(tmp_path, real):
    rgb, depth, cam = real
    period_ms = 66.7
    frames = shifted_frames(rgb, depth, [1, 2, 3], [T0_MS + period_ms * k for k in range(3)])
    src = RealSenseSource(str(write_recording(tmp_path / "loop.db3", frames, cam)))
    # No late restamping (test_sources tests it): a busy machine may stall a frame past 0.5 s.
    pacer = Pacer(src, rate=4.0, loop=True, late_ns=10**12)
    got = list(islice(pacer.events(), 7))
    assert [e.seq for e in got] == [1, 2, 3, 1, 2, 3, 1]
    for ev, fr in zip(got, frames * 3, strict=False):
        np.testing.assert_array_equal(ev.depth_raw, fr.depth)
    # Restamped at the recorded spacing / rate, a loop continuing one period after the last.
    gaps_ms = np.diff([e.stamp_ns for e in got]) / 1e6
    np.testing.assert_allclose(gaps_ms, period_ms / 4, atol=1e-3)
    pacer.stop.set()
    src.close()
