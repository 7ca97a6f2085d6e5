"""The RealSense SDK side of :mod:`wastedepth.sources.realsense`: devices, stream choice, alignment.

Functions here take pyrealsense2 objects (the module as ``rs``, a device, profiles, frames) and
never import it themselves, so that the SDK stays an optional dependency loaded by the source.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.calib_formats.realsense import camera_from_rs
from wastedepth.errors import InputError
from wastedepth.sources.realsense_frames import COLOR_FORMATS


def device_ids(rs: Any, devices: list[Any]) -> list[tuple[str, str]]:
    """(serial, name) of each device (as ``rs.context().query_devices()`` lists them)."""
    out = []
    info = rs.camera_info
    for dev in devices:
        serial = dev.get_info(info.serial_number) if dev.supports(info.serial_number) else "?"
        name = dev.get_info(info.name) if dev.supports(info.name) else "?"
        out.append((serial, name))
    return out


def describe_devices(devices: list[tuple[str, str]]) -> str:
    """``connected: SERIAL (NAME), ...`` or ``connected: none``, for one-line errors."""
    if not devices:
        return "connected: none"
    return "connected: " + ", ".join(f"{serial} ({name})" for serial, name in devices)


@dataclass
class StreamChoice:
    """The colour and depth streams chosen on one device, and what events() needs of them."""

    color_sensor: Any
    color_profile: Any
    depth_sensor: Any | None
    depth_profile: Any | None
    color_format: str
    width: int
    height: int
    fps: int
    depth_scale_m: float
    needs_align: bool
    camera: CameraIntrinsics


def video_profiles(rs: Any, dev: Any, stream: Any) -> list[tuple[Any, Any]]:
    """(sensor, video profile) of every profile of ``stream`` (``rs.stream.color``, ...)."""
    return [
        (s, p.as_video_stream_profile())
        for s in dev.query_sensors()
        for p in s.get_stream_profiles()
        if p.stream_type() == stream and p.is_video_stream_profile()
    ]


def offers(profiles: list[tuple[Any, Any]]) -> str:
    """``rgb8 640x480@15, ...``: what a device offers, for an error naming what it lacks."""
    shown = sorted({f"{p.format().name} {p.width()}x{p.height()}@{p.fps()}" for _, p in profiles})
    return ", ".join(shown) or "nothing"


def _matching(profiles: list, fmt: Any, width: int, height: int, fps: int) -> list:
    return [
        sp
        for sp in profiles
        if (sp[1].format(), sp[1].width(), sp[1].height(), sp[1].fps()) == (fmt, width, height, fps)
    ]


def pick_profiles(rs: Any, dev: Any, where: str, *, live: bool, width: int, height: int, fps: int):
    """The (sensor, profile) of the colour stream and of the depth stream (or None) to play.

    Live: rgb8 and z16 at exactly ``width`` x ``height`` @ ``fps`` (the SDK converts the colour
    sensor's native YUYV to rgb8). A recording: its first colour stream in a format of
    :data:`COLOR_FORMATS` and its z16 depth stream if it has one; the size and rate are its own.
    """
    colors = video_profiles(rs, dev, rs.stream.color)
    depths = video_profiles(rs, dev, rs.stream.depth)
    if live:
        want_c = _matching(colors, rs.format.rgb8, width, height, fps)
        want_d = _matching(depths, rs.format.z16, width, height, fps)
        if not want_c:
            raise InputError(
                f"{where}: no rgb8 colour stream at {width}x{height}@{fps}; it offers "
                f"{offers(colors)}"
            )
        if not want_d:
            raise InputError(
                f"{where}: no z16 depth stream at {width}x{height}@{fps}; it offers "
                f"{offers(depths)}"
            )
        return want_c[0], want_d[0]
    usable = [sp for sp in colors if sp[1].format().name in COLOR_FORMATS]
    if not usable:
        raise InputError(
            f"{where}: the recording has no colour stream in {list(COLOR_FORMATS)} "
            f"(colour: {offers(colors)}; depth: {offers(depths)})"
        )
    z16 = [sp for sp in depths if sp[1].format() == rs.format.z16]
    return usable[0], (z16[0] if z16 else None)


def same_geometry(depth_profile: Any, color_profile: Any) -> bool:
    """Depth already registered to colour: equal intrinsics and identity extrinsics."""
    a, b = depth_profile.get_intrinsics(), color_profile.get_intrinsics()
    fields = ("width", "height", "fx", "fy", "ppx", "ppy", "model")
    if any(getattr(a, f) != getattr(b, f) for f in fields) or list(a.coeffs) != list(b.coeffs):
        return False
    try:
        e = depth_profile.get_extrinsics_to(color_profile)
    except RuntimeError:  # none registered: the SDK treats the streams as one viewpoint
        return True
    return np.allclose(e.rotation, np.eye(3).ravel()) and not np.any(e.translation)


def choose_streams(
    rs: Any, dev: Any, where: str, *, live: bool, width: int, height: int, fps: int
) -> StreamChoice:
    """The streams to play on ``dev`` with the colour intrinsics (OpenCV convention), the depth
    scale (metres per unit) and whether the depth needs ``rs.align``; ``where`` (a serial or a
    path) names the device in errors."""
    (cs, cp), depth = pick_profiles(rs, dev, where, live=live, width=width, height=height, fps=fps)
    ci = cp.get_intrinsics()
    camera = camera_from_rs(
        width=ci.width,
        height=ci.height,
        fx=ci.fx,
        fy=ci.fy,
        ppx=ci.ppx,
        ppy=ci.ppy,
        model=ci.model,
        coeffs=list(ci.coeffs),
        source=where,
    )
    ds = dp = None
    scale = 0.001  # no depth stream: a nominal z16 scale, which no depth image will use
    needs_align = False
    if depth is not None:
        ds, dp = depth
        if not ds.is_depth_sensor():
            raise InputError(f"{where}: the depth stream's sensor has no depth units option")
        scale = float(ds.as_depth_sensor().get_depth_scale())
        if not (scale > 0 and np.isfinite(scale)):
            raise InputError(f"{where}: depth units must be positive, got {scale}")
        needs_align = not same_geometry(dp, cp)
    return StreamChoice(
        color_sensor=cs,
        color_profile=cp,
        depth_sensor=ds,
        depth_profile=dp,
        color_format=cp.format().name,
        width=ci.width,
        height=ci.height,
        fps=int(cp.fps()),
        depth_scale_m=scale,
        needs_align=needs_align,
        camera=camera,
    )


class Aligner:
    """``rs.align(rs.stream.color)`` on one (colour, depth) pair.

    ``rs.align`` takes a frameset; a pair chosen by :class:`ColorDepthPairer` is made into one by
    a processing block that wraps the two frames in a composite frame.
    """

    def __init__(self, rs: Any):
        self._pair: list[Any] = []
        self._block = rs.processing_block(self._compose)
        self._out = rs.frame_queue(1)
        self._block.start(self._out)
        self._align = rs.align(rs.stream.color)

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame(self._pair))

    def depth(self, color: Any, depth: Any) -> np.ndarray:
        """(H, W) uint16 depth on the colour image, a fresh array."""
        self._pair = [color, depth]
        try:
            self._block.invoke(color)
            frameset = self._out.wait_for_frame(5000).as_frameset()
            aligned = self._align.process(frameset).get_depth_frame()
            return np.array(aligned.get_data(), dtype=np.uint16, copy=True)
        finally:
            self._pair = []
