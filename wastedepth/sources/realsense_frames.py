"""Pure helpers for RealSense frames: colour conversion, colour/depth pairing and stream counters.

A RealSense colour sensor and depth sensor are separate sensors with their own frame counters and
(unless hardware-synchronised) their own exposure times. :class:`ColorDepthPairer` pairs each
colour frame with the depth frame nearest in time, the way the SDK's syncer means to, but
deterministically and without dropping or repeating colour frames (the SDK's pipeline syncer, fed
from a non-real-time playback, repeats colour frames with the next depth frame and loses the first
ones). :class:`StreamCounter` counts what a stream's counter and clock say about it: frame-number
gaps (frames the device dropped) and timestamps that go back.

No pyrealsense2 here: frames are opaque items with a stamp; pixels are numpy arrays.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from wastedepth.errors import InputError

#: colour formats (``rs.format.<name>``) a recording may hold, with their OpenCV conversion to RGB.
COLOR_FORMATS: dict[str, int | None] = {
    "rgb8": None,
    "bgr8": cv2.COLOR_BGR2RGB,
    "rgba8": cv2.COLOR_RGBA2RGB,
    "bgra8": cv2.COLOR_BGRA2RGB,
    "yuyv": cv2.COLOR_YUV2RGB_YUYV,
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
    return img.copy() if code is None else cv2.cvtColor(img, code)


@dataclass
class StreamCounter:
    """Counts gaps in a stream's frame numbers and back-steps of its timestamps.

    ``frames_dropped`` adds ``n - last - 1`` for each number ``n`` that skips ahead of the last
    one; a number at or below the last (the device or the recording restarted) starts counting
    afresh. ``stamps_back`` counts timestamps earlier than the previous frame's.
    """

    frames_dropped: int = 0
    stamps_back: int = 0
    _last_number: int | None = None
    _last_stamp_ns: int | None = None

    def update(self, number: int | None, stamp_ns: int) -> None:
        if number is not None and self._last_number is not None and number > self._last_number:
            self.frames_dropped += number - self._last_number - 1
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            self.stamps_back += 1
        self._last_number = number
        self._last_stamp_ns = stamp_ns

    def restart(self) -> None:
        """Forget the last frame (a new pass over a recording), keeping the counts."""
        self._last_number = self._last_stamp_ns = None


class ColorDepthPairer:
    """Pairs each colour frame with the depth frame nearest in time, within ``tolerance_ns``.

    Frames are pushed in arrival order. A colour frame is decided once a depth frame at or after
    its stamp has arrived (later ones can only be farther, for a depth stream whose stamps
    increase), or once ``max_pending`` newer colour frames wait behind it (the depth stream has
    stalled), or at :meth:`flush`. A depth frame is used at most once; depth frames older than
    one used are discarded. A colour frame with no depth within the tolerance is paired with
    None and counted in ``unmatched``.

    Each pair is ``(color_item, depth_item | None)``; items are whatever the caller pushed.
    """

    def __init__(self, tolerance_ns: int, *, max_pending: int = 2, keep_depth: int = 4):
        if tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
        self.tolerance_ns = int(tolerance_ns)
        self.max_pending = max_pending
        self.unmatched = 0
        self._colors: deque[tuple[int, Any]] = deque()
        self._depths: deque[tuple[int, Any]] = deque(maxlen=keep_depth)

    def push(self, kind: Hashable, stamp_ns: int, item: Any) -> list[tuple[Any, Any]]:
        """Add a ``"color"`` or ``"depth"`` frame; returns the pairs it decides, oldest first."""
        if kind == "color":
            self._colors.append((int(stamp_ns), item))
        elif kind == "depth":
            self._depths.append((int(stamp_ns), item))
        else:
            raise ValueError(f"kind must be 'color' or 'depth', got {kind!r}")
        out = []
        while self._colors:
            stamp = self._colors[0][0]
            depth_past = bool(self._depths) and self._depths[-1][0] >= stamp
            if not (depth_past or len(self._colors) > self.max_pending):
                break
            out.append(self._decide())
        return out

    def flush(self) -> list[tuple[Any, Any]]:
        """Decide every waiting colour frame (end of a recording or of a stream)."""
        out = [self._decide() for _ in range(len(self._colors))]
        self._depths.clear()
        return out

    def _decide(self) -> tuple[Any, Any]:
        stamp, color = self._colors.popleft()
        if self._depths:
            gaps = [abs(s - stamp) for s, _ in self._depths]
            best = int(np.argmin(gaps))
            if gaps[best] <= self.tolerance_ns:
                depth = self._depths[best][1]
                for _ in range(best + 1):
                    self._depths.popleft()
                return color, depth
        self.unmatched += 1
        return color, None
