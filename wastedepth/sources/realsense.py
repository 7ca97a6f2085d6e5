"""A RealSense D400 camera, live or recorded, as a camera source (pyrealsense2, extra realsense).

``RealSenseSource(device)`` takes the only connected camera (``device`` None), the camera with a
serial number, or a recording the SDK reads (its own ``.db3``, which SDK 2.59 writes, or an older
ROS 1 ``.bag``). Both run through one code path: the device's colour sensor and depth sensor are
started directly (no ``rs.pipeline``), each frame is queued, :class:`ColorDepthPairer` pairs each
colour frame with the depth frame nearest in time, and the depth is aligned to the colour image
with ``rs.align(rs.stream.color)``.

- Live: colour ``rgb8`` and depth ``z16`` at ``width`` x ``height`` and ``fps``; sensors that
  support ``global_time_enabled`` get it, so frame timestamps are in the SDK's global time domain
  (device time mapped to the host clock) where the firmware allows it.
- A recording plays in non-real-time mode: the SDK waits for each frame to be taken, so
  :meth:`RealSenseSource.events` yields every recorded frame as fast as it can read them and
  :class:`~wastedepth.sources.base.Pacer` sets the timing (``--rate``, ``--loop``; each call of
  ``events()`` plays the file again from the start). ``width``, ``height`` and ``fps`` are not
  used: the recording's colour stream (rgb8, bgr8, rgba8, bgra8 or yuyv) and z16 depth stream
  are played as recorded; other streams (infrared, IMU) are left closed.

Alignment is skipped when the depth stream already has the colour stream's geometry (equal
intrinsics and an identity depth-to-colour transform): ``rs.align`` splats each depth pixel's
footprint onto the colour image and keeps the nearest, which on identical geometry moves about
5 % of the pixels by one (15,294 of 307,200 on the real D435 frame of the tests), while the
identity mapping leaves the depth exactly as recorded.

Each event carries ``stamp_ns`` = the colour frame's timestamp (ms -> ns), ``seq`` = its frame
number, and ``arrival_ns`` = host time on arrival (live only). :meth:`RealSenseSource.stats`
counts frame-number gaps (``frames_dropped``, ``depth_frames_dropped``) and colour timestamps not
after the previous one (``out_of_order``), both by :class:`~wastedepth.sources.clock.StreamMonitor`;
colour frames with no depth within half a frame period (``depth_unmatched``), frames dropped
because the host fell behind (``frames_overrun``) and frames that did not convert
(``decode_errors``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from wastedepth.errors import InputError
from wastedepth.sources.base import CAMERA, CalibParts, CameraEvent, Event, Source
from wastedepth.sources.clock import StreamMonitor
from wastedepth.sources.pairing import ColorDepthPairer
from wastedepth.sources.realsense_frames import rgb_from_color
from wastedepth.sources.realsense_streams import (
    Aligner,
    StreamChoice,
    choose_streams,
    describe_devices,
    device_ids,
)

log = logging.getLogger(__name__)

#: file name endings taken as a recording (the SDK reads both; 2.59 writes only ``.db3``).
RECORDING_SUFFIXES = (".db3", ".bag")
_POLL_S = 0.05  # how often a waiting events() looks at close() and the end of a recording
_QUEUE_FRAMES = 8  # frames (of both streams) held between the SDK's threads and events()


def _import_rs():
    """pyrealsense2, imported only when a RealSense source is asked for (an optional extra)."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        if "libusb" in str(e):
            raise InputError(
                "realsense: pyrealsense2 needs the system's libusb-1.0 "
                "(Debian: apt-get install libusb-1.0-0)"
            ) from None
        raise InputError(
            "realsense: pyrealsense2 is not installed (pip install 'wastedepth[realsense]')"
        ) from None
    return rs


def _one_line(err: BaseException | str) -> str:
    return " ".join(str(err).split())


def is_recording_path(device: str) -> bool:
    """Whether ``--realsense DEVICE`` names a file (a serial number has no suffix or slash)."""
    p = Path(device)
    return p.suffix.lower() in RECORDING_SUFFIXES or "/" in device or p.exists()


class RealSenseSource(Source):
    """A RealSense camera or recording (see the module docstring).

    Args:
        device: None (the only connected camera), a serial number, or a recording's path.
        width, height, fps: the live colour and depth streams' size and rate (a recording's
            own are used for a file).

    Raises:
        InputError: pyrealsense2 missing; no camera, several, or none with that serial (the
            message lists the connected ones); a missing file or one the SDK cannot read; no
            stream of the asked kind; a distortion model OpenCV's cannot follow.
    """

    kinds = frozenset({CAMERA})

    def __init__(
        self, device: str | None = None, *, width: int = 640, height: int = 480, fps: int = 15
    ):
        self._rs = rs = _import_rs()
        self._ctx = rs.context()
        self._closed = threading.Event()
        self._stats_lock = threading.Lock()  # frames_overrun is counted on the SDK's threads
        self._stats = dict.fromkeys(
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
        self._pass_base = dict(self._stats)
        self._path: Path | None = None
        self._device = None
        if device is not None and is_recording_path(str(device)):
            self._path = Path(device)
            self.live = False
            self.name = f"realsense:{device}"
            dev = self._load()
            try:
                self._info = choose_streams(
                    rs, dev, str(device), live=False, width=0, height=0, fps=0
                )
            finally:
                self._unload()
        else:
            self.live = True
            self._device, serial = self._find_camera(device)
            self.name = f"realsense:{serial}"
            self._info = choose_streams(
                rs, self._device, self.name, live=True, width=width, height=height, fps=fps
            )
        log.info(
            "%s: colour %s %dx%d@%d, depth %s%s, scale %g m",
            self.name,
            self._info.color_format,
            self._info.width,
            self._info.height,
            self._info.fps,
            "z16" if self._info.depth_profile is not None else "none",
            " (aligned to colour)" if self._info.needs_align else "",
            self._info.depth_scale_m,
        )

    # -- opening -------------------------------------------------------------------------------

    def _find_camera(self, serial: str | None) -> tuple[Any, str]:
        rs = self._rs
        devices = list(self._ctx.query_devices())
        listed = device_ids(rs, devices)
        if serial is None:
            if len(devices) == 1:
                return devices[0], listed[0][0]
            problem = "no camera connected" if not devices else "several cameras: name a serial"
            raise InputError(f"realsense: {problem}; {describe_devices(listed)}")
        for dev, (s, _) in zip(devices, listed, strict=True):
            if s == serial:
                return dev, s
        raise InputError(f"realsense: no camera with serial {serial}; {describe_devices(listed)}")

    def _load(self) -> Any:
        path = self._path
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if not path.is_file():
            raise InputError(f"{path}: not a file (expected a RealSense recording, .db3 or .bag)")
        try:
            dev = self._ctx.load_device(str(path))
        except RuntimeError as e:
            raise InputError(
                f"{path}: not a RealSense recording the SDK can read ({_one_line(e)})"
            ) from None
        return dev

    def _unload(self) -> None:
        try:
            self._ctx.unload_device(str(self._path))
        except RuntimeError as e:  # already gone; nothing left to release
            log.debug("%s: unload: %s", self.name, _one_line(e))

    # -- Source --------------------------------------------------------------------------------

    def calib_parts(self) -> CalibParts:
        info = self._info
        return CalibParts(
            camera=info.camera,
            depth_scale_m=info.depth_scale_m if info.depth_profile is not None else None,
        )

    def stats(self) -> dict[str, int]:
        with self._stats_lock:
            return dict(self._stats)

    def close(self) -> None:
        self._closed.set()

    def events(self) -> Iterator[Event]:
        if self._closed.is_set():
            return
        dev = self._load() if self._path is not None else self._device
        try:
            info = self._streams_on(dev)
            frames: queue.Queue = queue.Queue(maxsize=_QUEUE_FRAMES)
            stopping = threading.Event()
            started = self._start(dev, info, frames, stopping)
            try:
                yield from self._stream(dev, info, frames)
            finally:
                stopping.set()
                _drain(frames)
                for sensor in started:
                    sensor.stop()
                    sensor.close()
        finally:
            if self._path is not None:
                self._unload()

    def _streams_on(self, dev: Any) -> StreamChoice:
        """The streams of this events() call's device (a recording is opened afresh each pass)."""
        if self._path is None:
            return self._info
        w, h, f = self._info.width, self._info.height, self._info.fps
        return choose_streams(self._rs, dev, str(self._path), live=False, width=w, height=h, fps=f)

    def _start(self, dev: Any, info: StreamChoice, frames: queue.Queue, stopping: threading.Event):
        rs = self._rs
        depth_type = rs.stream.depth

        def on_frame(frame: Any) -> None:  # on the SDK's threads
            arrival = time.time_ns() if self.live else None
            kind = "depth" if frame.get_profile().stream_type() == depth_type else "color"
            frame.keep()
            item = (kind, frame, arrival)
            if self.live:
                try:
                    frames.put_nowait(item)
                except queue.Full:  # the host fell behind: drop, never stall the SDK's thread
                    with self._stats_lock:
                        self._stats["frames_overrun"] += 1
                return
            # Non-real-time playback waits for this callback: blocking here paces the reader.
            while not stopping.is_set():
                try:
                    frames.put(item, timeout=_POLL_S)
                    return
                except queue.Full:
                    continue

        pairs = [(info.color_sensor, info.color_profile)]
        if info.depth_sensor is not None:
            pairs.append((info.depth_sensor, info.depth_profile))
        playback = dev.as_playback() if self._path is not None else None
        started = []
        try:
            if playback is not None:
                playback.set_real_time(False)
                # Paused until every sensor is started, or the first frames of a sensor not yet
                # started are lost.
                playback.pause()
            for sensor, profile in pairs:
                if self.live:
                    self._enable_global_time(sensor)
                sensor.open(profile)
                sensor.start(on_frame)
                started.append(sensor)
            if playback is not None:
                playback.resume()
        except RuntimeError as e:
            stopping.set()
            for sensor in started:
                sensor.stop()
                sensor.close()
            raise InputError(f"{self.name}: cannot start streaming: {_one_line(e)}") from None
        return started

    def _enable_global_time(self, sensor: Any) -> None:
        """Stamps in the global time domain where the sensor can; else its own clock (the
        ingest maps any sensor clock to the host's), said once in the log."""
        opt = self._rs.option.global_time_enabled
        name = sensor.get_info(self._rs.camera_info.name)
        if not sensor.supports(opt):
            log.info("%s: %s has no global time; stamps are in its own clock", self.name, name)
            return
        try:
            sensor.set_option(opt, 1)
        except RuntimeError as e:
            log.warning("%s: %s: global time not enabled: %s", self.name, name, _one_line(e))

    def _stream(self, dev: Any, info: StreamChoice, frames: queue.Queue) -> Iterator[CameraEvent]:
        rs = self._rs
        playback = dev.as_playback() if self._path is not None else None
        # colour only: nothing to wait for (tolerance None)
        tolerance_ns = None if info.depth_profile is None else int(1e9 / max(info.fps, 1) / 2)
        pairer = ColorDepthPairer(tolerance_ns, max_pending=2, max_depth=4)
        aligner = Aligner(rs) if info.needs_align else None
        color_count, depth_count = StreamMonitor(), StreamMonitor()
        arrivals: dict[int, int | None] = {}  # id(colour frame) -> its arrival_ns
        self._pass_base = dict(self._stats)
        ended = False
        while not self._closed.is_set():
            try:
                batch = [frames.get(timeout=_POLL_S)]
            except queue.Empty:
                if playback is None or playback.current_status() != rs.playback_status.stopped:
                    continue
                batch = _drain(frames)  # the reader has stopped: what is queued is all there is
                if not batch:
                    ended = True
                    break
            for kind, frame, arrival in batch:
                stamp_ns = round(frame.get_timestamp() * 1e6)
                number = int(frame.get_frame_number())
                if kind == "color":
                    color_count.check(stamp_ns, seq=number)  # counted, never dropped
                    arrivals[id(frame)] = arrival
                else:
                    depth_count.check(stamp_ns, seq=number)
                for color, depth in pairer.push(kind, stamp_ns, frame):
                    event = self._event(info, aligner, color, depth, arrivals.pop(id(color)))
                    if event is not None:
                        yield event
                self._count(color_count, depth_count, pairer.unmatched)
        if not ended:
            return  # closed
        for color, depth in pairer.flush():
            event = self._event(info, aligner, color, depth, arrivals.pop(id(color)))
            if event is not None:
                yield event
        self._count(color_count, depth_count, pairer.unmatched)

    def _count(self, color: StreamMonitor, depth: StreamMonitor, unmatched: int) -> None:
        # Counters of this pass, added to those of earlier passes (loops) at the pass's start.
        base = self._pass_base
        dropped, depth_dropped = color.count("dropped_upstream"), depth.count("dropped_upstream")
        self._stats["frames_dropped"] = base["frames_dropped"] + dropped
        self._stats["out_of_order"] = base["out_of_order"] + color.count("out_of_order")
        self._stats["depth_frames_dropped"] = base["depth_frames_dropped"] + depth_dropped
        self._stats["depth_unmatched"] = base["depth_unmatched"] + unmatched

    def _event(
        self,
        info: StreamChoice,
        aligner: Aligner | None,
        color: Any,
        depth: Any,
        arrival: int | None,
    ) -> CameraEvent | None:
        try:
            rgb = rgb_from_color(
                np.asanyarray(color.get_data()), info.color_format, info.width, info.height
            )
            depth_raw = None
            if depth is not None:
                if aligner is not None:
                    depth_raw = aligner.depth(color, depth)
                else:
                    depth_raw = np.array(depth.get_data(), dtype=np.uint16, copy=True)
                if depth_raw.shape != rgb.shape[:2]:
                    raise InputError(f"depth {depth_raw.shape} is not on the {rgb.shape} image")
        except (InputError, RuntimeError, ValueError) as e:
            self._stats["decode_errors"] += 1
            log.warning("%s: frame %s dropped: %s", self.name, color.get_frame_number(), e)
            return None
        return CameraEvent(
            rgb=rgb,
            depth_raw=depth_raw,
            depth_scale_m=info.depth_scale_m,
            stamp_ns=round(color.get_timestamp() * 1e6),
            arrival_ns=arrival,
            seq=int(color.get_frame_number()),
        )


def _drain(frames: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(frames.get_nowait())
        except queue.Empty:
            return out
