"""Colour and depth of a bag or a ROS 2 stream paired into camera events
(:class:`~wastedepth.sources.pairing.ColorDepthPairer`'s decisions converted), and the window
that releases a bag's events in stamp order."""

from __future__ import annotations

import heapq
from collections.abc import Iterator

from wastedepth.errors import WastedepthError
from wastedepth.sources import rosmsg
from wastedepth.sources.base import CameraEvent, Event
from wastedepth.sources.pairing import ColorDepthPairer, Paired


def paired_event(pair: Paired, stats: dict[str, int]) -> CameraEvent | None:
    """A colour frame and its depth (``pair.color`` = (stamp, Image msg), ``pair.depth`` an
    Image msg or None) as a CameraEvent; None when an image's encoding is not read (counted in
    ``stats["unsupported_encoding"]``), or it does not convert or the depth is not on the colour
    image (``stats["decode_errors"]``)."""
    stamp, msg = pair.color
    try:
        rgb = rosmsg.to_rgb(msg)
        depth = None if pair.depth is None else rosmsg.to_depth(pair.depth)
        if depth is not None and depth.shape != rgb.shape[:2]:
            raise rosmsg.RosMessageError(f"depth {depth.shape} does not match rgb {rgb.shape}")
    except rosmsg.UnsupportedEncoding:  # the camera's format, not a broken message
        stats["unsupported_encoding"] = stats.get("unsupported_encoding", 0) + 1
        return None
    except (WastedepthError, ValueError, ArithmeticError):
        stats["decode_errors"] += 1
        return None
    seq = getattr(msg.header, "seq", None)
    return CameraEvent(rgb, depth, rosmsg.DEPTH_SCALE_M, stamp, seq=seq)


def decided_events(decided: list, stats: dict[str, int]) -> Iterator[Event]:
    """The events of what a :class:`ColorDepthPairer` decided: each pair converted (see
    :func:`paired_event`), each other item (a ScanEvent) as it is."""
    for item in decided:
        event = paired_event(item, stats) if isinstance(item, Paired) else item
        if event is not None:
            yield event


def pairer_stats(pairer: ColorDepthPairer) -> dict[str, int]:
    """A pairer's counts under the names a bag or ROS 2 source reports them."""
    return {"rgb_without_depth": pairer.unmatched, "unpaired_depth": pairer.unpaired_depth}


class StampOrder:
    """Events released in stamp order once the newest stamp seen is ``window_ns`` past them."""

    def __init__(self, window_ns: int):
        self.window = window_ns
        self.heap: list = []
        self.n = 0  # ties keep arrival order
        self.newest: int | None = None

    def push(self, event) -> None:
        t = int(event.stamp_ns)
        heapq.heappush(self.heap, (t, self.n, event))
        self.n += 1
        self.newest = t if self.newest is None else max(self.newest, t)

    def ready(self) -> Iterator[Event]:
        while self.heap and self.heap[0][0] <= self.newest - self.window:
            yield heapq.heappop(self.heap)[2]

    def flush(self) -> Iterator[Event]:
        while self.heap:
            yield heapq.heappop(self.heap)[2]
