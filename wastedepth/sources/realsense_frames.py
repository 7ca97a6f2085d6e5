"""Pure helpers for RealSense frames: colour conversion.

A RealSense colour sensor and depth sensor are separate sensors with their own frame counters and
(unless hardware-synchronised) their own exposure times. Their frames are paired by
:class:`wastedepth.sources.pairing.ColorDepthPairer` (the rule the bag and ROS 2 sources use too),
deterministically and without dropping or repeating colour frames (the SDK's pipeline syncer, fed
from a non-real-time playback, repeats colour frames with the next depth frame and loses the first
ones); each stream's frame-number gaps and timestamps that go back are counted by
:class:`wastedepth.sources.clock.StreamMonitor`, the counter of every sensor stream.

No pyrealsense2 here: frames are opaque items with a stamp; pixels are numpy arrays.
"""

from __future__ import annotations

import numpy as np

from wastedepth.errors import InputError

#: colour formats (``rs.format.<name>``) a recording may hold, with the name of their OpenCV
#: conversion to RGB (names, so that reading the table imports no OpenCV: ``up`` does).
COLOR_FORMATS: dict[str, str | None] = {
    "rgb8": None,
    "bgr8": "COLOR_BGR2RGB",
    "rgba8": "COLOR_RGBA2RGB",
    "bgra8": "COLOR_BGRA2RGB",
    "yuyv": "COLOR_YUV2RGB_YUYV",
}


def rgb_from_color(data: np.ndarray, fmt: str, width: int, height: int) -> np.ndarray:
    """A colour frame's pixels as a fresh (height, width, 3) uint8 RGB array.

    Args:
        data: the frame buffer as the SDK exposes it ((H, W, C) uint8, or any array of the
            right byte count; it is not modified and not kept).
        fmt: the stream's format name, a key of :data:`COLOR_FORMATS`.
        width, height: the stream's size in pixels.
    """
    if fmt not in COLOR_FORMATS:
        raise InputError(f"colour format {fmt!r} is not supported, expected {list(COLOR_FORMATS)}")
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "yuyv": 2}[fmt]
    buf = np.asarray(data, dtype=np.uint8)
    if buf.size != width * height * channels:
        raise InputError(
            f"{fmt} frame of {width}x{height} needs {width * height * channels} bytes, "
            f"got {buf.size}"
        )
    img = buf.reshape(height, width, channels)
    code = COLOR_FORMATS[fmt]
    if code is None:
        return img.copy()
    import cv2

    return cv2.cvtColor(img, getattr(cv2, code))
