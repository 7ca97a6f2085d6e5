"""Velodyne packet decoding: 1206-byte UDP payloads -> :class:`LidarScan` revolutions (no I/O).

The geometry is velodyne-decoder's (extra ``velodyne``); this module adds what a robot needs
around it: a model forced against a wrong factory byte, packets that do not decode counted
instead of raised, sensor timestamps resolved to absolute time, lost and out-of-order packets
counted from those timestamps, ring ids that index the reported :class:`LidarModel`, and the
azimuth to cut revolutions at (opposite the camera, so no object in view is split).

Conventions (Velodyne's, used by the packets and by ``cut_azimuth_deg``): the *azimuth* is in
degrees, clockwise seen from above, 0 along the LiDAR's +x (forward), 90 along -y (right); the
points come out in the LiDAR frame (x forward, y left, z up), metres.

Sensor time: a packet carries microseconds past the hour of the sensor's clock (UTC when the
sensor has GPS/PPS, else its free-running clock). The first packet's hour is taken as the one
that puts it nearest its host arrival time (or, with no arrival time, hour 0 of the epoch); every
later packet is unwrapped against the previous one (the signed difference modulo one hour), so the
resolved clock is continuous across hour boundaries and never flips an hour on host jitter. The
offset from this clock to the host clock is then within +-30 min plus the sensor's own error, for
the ingest's clock mapper to estimate; with a GPS-synchronised sensor it is the true UTC.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wastedepth.errors import CalibrationError, InputError
from wastedepth.sensors import LidarModel
from wastedepth.sources.clock import StreamMonitor
from wastedepth.types import LidarScan
from wastedepth.yaml_text import load_yaml

PAYLOAD_BYTES = 1206
_BLOCKS = 12
_BLOCK_BYTES = 100
_BLOCK_FLAG = 0xEEFF  # bytes FF EE read as little-endian uint16
_RETURN_MODES = {0x37: "strongest", 0x38: "last", 0x39: "dual"}
_HOUR_US = 3_600_000_000
_HALF_HOUR_US = _HOUR_US // 2
# A timestamp this far behind the newest one is a reset of the sensor clock, not a late packet;
# one this far ahead is a jump (a reboot, a GPS fix) rather than a minute of lost packets.
_RESET_BACK_US = 1_000_000
_RESET_AHEAD_US = 60_000_000
_ARRIVALS_KEPT = 4096  # (sensor, host) time pairs of recent packets, a few revolutions' worth

# What velodyne-decoder's default Config keeps; the reported LidarModel says so.
MIN_RANGE_M = 0.1
MAX_RANGE_M = 200.0


@dataclass(frozen=True)
class ModelSpec:
    """A supported Velodyne model.

    Attributes:
        name: the LidarModel name, e.g. ``"VLP-16"``.
        factory_byte: the product id in byte 1205 of its packets.
        decoder_model: the ``velodyne_decoder.Model`` member name.
        azimuth_step_deg: horizontal angle between two firings of one laser at 10 Hz.
        packet_us: time between two packets in single-return mode, microseconds (half in dual).
        range_noise_m: 1-sigma range accuracy from the data sheet.
        n_lasers: lasers (rings).
    """

    name: str
    factory_byte: int
    decoder_model: str
    azimuth_step_deg: float
    packet_us: float
    range_noise_m: float
    n_lasers: int


# Firing cycles from the manuals: VLP-16 / Puck Hi-Res 55.296 us, two per block; VLP-32C one
# 55.296 us cycle per block; HDL-32E 46.08 us per block; 12 blocks a packet.
MODELS: dict[str, ModelSpec] = {
    "vlp16": ModelSpec("VLP-16", 0x22, "VLP16", 0.2, 24 * 55.296, 0.03, 16),
    "puckhires": ModelSpec("Puck Hi-Res", 0x24, "PuckHiRes", 0.2, 24 * 55.296, 0.03, 16),
    "vlp32c": ModelSpec("VLP-32C", 0x28, "VLP32C", 0.2, 12 * 55.296, 0.03, 32),
    "hdl32e": ModelSpec("HDL-32E", 0x21, "HDL32E", 0.1659, 12 * 46.08, 0.02, 32),
}
_BY_BYTE = {spec.factory_byte: key for key, spec in MODELS.items()}


def model_key(name: str) -> str:
    """The :data:`MODELS` key of a model name: ``"VLP-16"``, ``"vlp16"``, ``"Puck Hi-Res"``...

    >>> model_key("VLP-16")
    'vlp16'
    """
    key = "".join(ch for ch in str(name).lower() if ch.isalnum())
    key = {"vlp16hires": "puckhires", "puckhr": "puckhires"}.get(key, key)
    if key not in MODELS:
        known = ", ".join(spec.name for spec in MODELS.values())
        raise InputError(f"unknown Velodyne model {name!r}: expected one of {known}")
    return key


def point_azimuth_deg(xyz: np.ndarray) -> np.ndarray:
    """(N,) Velodyne azimuth of (N, 3) LiDAR-frame points: degrees in [0, 360), clockwise from +x.

    >>> point_azimuth_deg(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0]]))
    array([  0.,  90., 270.])
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    return _wrap360(np.degrees(-np.arctan2(xyz[:, 1], xyz[:, 0])))


def _wrap360(deg):
    """Degrees into [0, 360) (a tiny negative angle modulo 360 rounds to 360.0 in floats)."""
    deg = np.mod(deg, 360.0)
    return np.where(deg >= 360.0, 0.0, deg)


def camera_azimuth_deg(T_cam_lidar: np.ndarray) -> float:
    """Velodyne azimuth (degrees in [0, 360)) of the camera's optical axis, in the LiDAR frame.

    ``T_cam_lidar`` (4, 4) maps LiDAR points to the camera optical frame (z forward), so the
    optical axis in the LiDAR frame is the third row of its rotation. Cut revolutions at this
    + 180 to keep everything the camera sees in one scan. A camera looking straight up or down
    has no azimuth and is an error.

    >>> R = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])  # camera looking along LiDAR +x
    >>> T = np.eye(4); T[:3, :3] = R
    >>> camera_azimuth_deg(T)
    0.0
    >>> T[:3, :3] = R @ np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])  # looking left (+y)
    >>> camera_azimuth_deg(T)
    270.0
    """
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise CalibrationError(
            f"expected a finite (4, 4) matrix, got shape {T.shape}", field="T_cam_lidar"
        )
    axis = T[2, :3] / max(np.linalg.norm(T[2, :3]), 1e-12)
    if np.hypot(axis[0], axis[1]) < 1e-3:
        raise CalibrationError(
            "the camera looks straight up or down the LiDAR's axis: its view has no azimuth",
            field="T_cam_lidar",
        )
    return float(_wrap360(np.degrees(-np.arctan2(axis[1], axis[0]))))


def _vd():
    """velodyne_decoder, imported on first use: it is an optional extra, and this module's pure
    helpers (:func:`camera_azimuth_deg`) must import without it."""
    try:
        import velodyne_decoder
    except ImportError:
        raise InputError(
            "velodyne-decoder is not installed: pip install 'wastedepth[velodyne]'"
        ) from None
    return velodyne_decoder


def _read_calibration(vd, path: str):
    """(velodyne_decoder.Calibration, elevations by laser id in degrees) from a VLP16db.yaml-style
    file (``lasers: [{laser_id, vert_correction (rad), ...}]``)."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationError("file not found", source=str(path))
    try:
        calib = vd.Calibration.read(str(p))
    except RuntimeError as e:  # yaml-cpp's parse errors and missing keys
        raise CalibrationError(f"not a Velodyne calibration file ({e})", source=str(path)) from None
    return calib, _elevations(load_yaml(calib.to_string()), str(path))


def _elevations(doc: dict, source: str) -> tuple[float, ...]:
    lasers = doc.get("lasers") if isinstance(doc, dict) else None
    if not lasers:
        raise CalibrationError("no lasers", source=source, field="lasers")
    by_id = {int(las["laser_id"]): float(las["vert_correction"]) for las in lasers}
    if sorted(by_id) != list(range(len(by_id))):
        raise CalibrationError(
            f"laser_id must be 0..{len(by_id) - 1}, got {sorted(by_id)}", source=source
        )
    return tuple(float(np.degrees(by_id[i])) for i in range(len(by_id)))


class _SensorClock:
    """Microseconds past the hour -> absolute nanoseconds (see the module docstring)."""

    def __init__(self) -> None:
        self.last_us: int | None = None  # unwrapped microseconds of the newest packet
        self.resets = 0

    def resolve(self, us_past_hour: int, arrival_ns: int | None) -> tuple[int, int | None]:
        """(absolute microseconds, signed step from the newest packet or None for the first)."""
        if self.last_us is not None:
            d = (us_past_hour - self.last_us + _HALF_HOUR_US) % _HOUR_US - _HALF_HOUR_US
            if -_RESET_BACK_US < d <= _RESET_AHEAD_US:
                t = self.last_us + d
                self.last_us = max(self.last_us, t)
                return t, d
            self.resets += 1
        if arrival_ns is None:
            t = us_past_hour
        else:
            ref = arrival_ns // 1000
            t = ref - ref % _HOUR_US + us_past_hour
            if ref - t > _HALF_HOUR_US:
                t += _HOUR_US
            elif t - ref > _HALF_HOUR_US:
                t -= _HOUR_US
        self.last_us = t
        return t, None


class PacketDecoder:
    """Velodyne data packets -> LiDAR revolutions, with velodyne-decoder.

    Args:
        model: ``None`` (each packet's factory byte decides, the first one fixes it) or a model
            name (``"vlp16"``, ``"VLP-16"``, ``"Puck Hi-Res"``, ``"VLP-32C"``, ``"HDL-32E"``)
            that is decoded whatever the factory byte says (the shared VLP-16 capture carries the
            HDL-32E byte 0x21).
        calib_file: a calibration in the ros-drivers ``VLP16db.yaml`` layout (per-laser
            ``vert_correction`` in radians, offsets); ``None`` = velodyne-decoder's bundled one.
        cut_azimuth_deg: Velodyne azimuth at which revolutions end; ``None`` = velodyne-decoder's
            default (a new scan each 360 degrees from where the stream started). The cut falls at
            the end of the packet whose last block passes it, so a scan may run up to one packet
            (12 blocks, about 5 degrees for a VLP-16 at 10 Hz) beyond it.

    Points keep ``ring`` = laser id, indexing ``lidar_model.elevations_deg``; ``intensity`` (the
    reflectivity byte); ``time_s`` after ``stamp_ns`` = the first point's firing, in the sensor's
    clock (nanoseconds, resolved as the module docstring says). Nothing a packet holds raises:
    :attr:`stats` counts it (``decode_errors`` with its reason: ``bad_size``, ``bad_flags`` (block
    flag, return mode or timestamp), ``unknown_model`` (a factory byte of no supported model, of
    another model than the stream's, or of one the calibration file does not fit),
    ``decoder_errors`` (raised by velodyne-decoder); ``packets_dropped`` inferred from
    gaps in the packet timestamps; ``out_of_order``, dropped too, as a late packet would cut the
    revolution it falls into; ``clock_resets``, a sensor clock that jumped back by over 1 s or
    ahead by over a minute, after which the clock is anchored afresh).
    """

    def __init__(
        self,
        model: str | None = None,
        calib_file: str | None = None,
        cut_azimuth_deg: float | None = None,
    ):
        self._vd = _vd()
        self._forced = model is not None
        self._key: str | None = model_key(model) if model is not None else None
        if cut_azimuth_deg is not None and not np.isfinite(cut_azimuth_deg):
            raise InputError(f"cut_azimuth_deg must be a finite angle, got {cut_azimuth_deg}")
        self.cut_azimuth_deg = None if cut_azimuth_deg is None else float(cut_azimuth_deg) % 360.0
        self._calib = None
        self._elev: tuple[float, ...] | None = None
        if calib_file is not None:
            self._calib, self._elev = _read_calibration(self._vd, calib_file)
        self.lidar_model: LidarModel | None = None
        self._stream = self._scan_decoder = None
        self._laser_of_ring = np.zeros(0, np.uint16)
        self._clock = _SensorClock()
        self._arrivals: deque[tuple[int, int]] = deque(maxlen=_ARRIVALS_KEPT)
        self._stats = dict.fromkeys(
            (
                "packets",
                "scans",
                "decode_errors",
                "bad_size",
                "bad_flags",
                "unknown_model",
                "decoder_errors",
            ),
            0,
        )
        self._order = StreamMonitor()  # packets_dropped, out_of_order
        if self._key is not None:
            if not self._fits(self._key):
                raise CalibrationError(
                    f"{len(self._elev)} lasers, but a {MODELS[self._key].name} has "
                    f"{MODELS[self._key].n_lasers}",
                    source=str(calib_file),
                )
            self._set_model(self._key)

    def _fits(self, key: str) -> bool:
        """Whether the calibration file (if any) is one for this model's laser count."""
        return self._elev is None or len(self._elev) == MODELS[key].n_lasers

    @property
    def stats(self) -> dict[str, int]:
        """Counters (snake_case), a copy."""
        return {
            **self._stats,
            "packets_dropped": self._order.count("dropped_upstream"),
            "out_of_order": self._order.count("out_of_order"),
            "clock_resets": self._clock.resets,
        }

    def _set_model(self, key: str) -> None:
        spec = MODELS[key]
        vd = self._vd
        dmodel = getattr(vd.Model, spec.decoder_model)
        elev = self._elev
        if elev is None:
            doc = load_yaml(vd.Calibration.default_calibs[dmodel].to_string())
            elev = _elevations(doc, f"velodyne-decoder's {spec.name} calibration")
        self.lidar_model = LidarModel(
            name=spec.name,
            elevations_deg=elev,
            azimuth_step_deg=spec.azimuth_step_deg,
            rate_hz=10.0,
            min_range_m=MIN_RANGE_M,
            max_range_m=MAX_RANGE_M,
            range_noise_m=spec.range_noise_m,
        )
        # velodyne-decoder numbers rings by elevation, bottom up; ours are laser ids.
        self._laser_of_ring = np.argsort(np.asarray(elev), kind="stable").astype(np.uint16)
        config = dict(model=dmodel, calibration=self._calib, timestamp_first_packet=True)
        self._stream = vd.StreamDecoder(vd.Config(cut_angle=self.cut_azimuth_deg, **config))
        self._scan_decoder = vd.ScanDecoder(vd.Config(**config))
        self._key = key

    def _count(self, reason: str) -> None:
        self._stats[reason] += 1
        self._stats["decode_errors"] += 1

    def _admit(self, payload, arrival_ns: int | None) -> tuple[bytes, int] | None:
        """(the payload to decode, its absolute sensor time in us); None when it is dropped."""
        if len(payload) != PAYLOAD_BYTES:
            self._count("bad_size")
            return None
        payload = bytes(payload)
        flags = np.frombuffer(payload, np.uint16, count=_BLOCKS * _BLOCK_BYTES // 2)[::50]
        if (flags != _BLOCK_FLAG).any() or payload[1204] not in _RETURN_MODES:
            self._count("bad_flags")
            return None
        byte = payload[1205]
        if self._key is None:
            if byte not in _BY_BYTE or not self._fits(_BY_BYTE[byte]):
                self._count("unknown_model")
                return None
            self._set_model(_BY_BYTE[byte])
        spec = MODELS[self._key]
        if byte != spec.factory_byte:
            if not self._forced:
                self._count("unknown_model")
                return None
            payload = payload[:1205] + bytes((spec.factory_byte,))
        us = int.from_bytes(payload[1200:1204], "little")
        if us >= _HOUR_US:
            self._count("bad_flags")
            return None
        t_us, step = self._clock.resolve(us, arrival_ns)
        if step is None:  # the first packet, or the sensor clock was anchored afresh
            self._order.restart()
        period_us = spec.packet_us / (2 if payload[1204] == 0x39 else 1)
        if not self._order.check(t_us * 1000, period_ns=period_us * 1000):
            return None
        if arrival_ns is not None:
            self._arrivals.append((t_us * 1000, int(arrival_ns)))
        return payload, t_us

    def _to_scan(self, stamp, cloud: np.ndarray) -> LidarScan:
        """velodyne-decoder's (TimePair, (N, 8) float32 x y z intensity time column ring
        return_type) -> LidarScan stamped at its first point's firing."""
        base_ns = int(round(stamp.device * 1e6)) * 1000
        time = cloud[:, 4]
        t0 = float(time.min()) if len(cloud) else 0.0
        self._stats["scans"] += 1
        return LidarScan(
            xyz=np.ascontiguousarray(cloud[:, :3]),
            intensity=np.ascontiguousarray(cloud[:, 3]),
            ring=self._laser_of_ring[cloud[:, 6].astype(np.intp)],
            time_s=time - np.float32(t0),
            stamp_ns=base_ns + int(round(t0 * 1e9)),
        )

    def feed(self, payload: bytes, arrival_ns: int | None = None) -> list[LidarScan]:
        """Decode one UDP payload; the revolutions it completes (usually none, sometimes one).

        ``arrival_ns`` is the host time it arrived (``time.time_ns()``) or was captured; it
        anchors the sensor clock's hour and is remembered for :meth:`arrival_ns_of`.
        """
        admitted = self._admit(payload, arrival_ns)
        if admitted is None:
            return []
        data, t_us = admitted
        try:
            result = self._stream.decode(t_us * 1e-6, data)
        except (RuntimeError, ValueError):
            self._count("decoder_errors")
            return []
        self._stats["packets"] += 1
        return [] if result is None else [self._to_scan(*result)]

    def flush(self) -> list[LidarScan]:
        """The partial revolution still held (at the end of a recording); empty if none."""
        if self._stream is None:
            return []
        result = self._stream.finish()
        return [] if result is None or len(result[1]) == 0 else [self._to_scan(*result)]

    def decode_packets(
        self, payloads: Sequence[bytes], stamps_ns: Sequence[int] | None = None
    ) -> LidarScan:
        """One already-cut revolution (the packets of a ROS ``VelodyneScan``) -> one LidarScan.

        ``stamps_ns`` are the packets' host stamps (``VelodynePacket.stamp``), used like
        ``arrival_ns`` in :meth:`feed`. Packets that do not decode are counted and left out; with
        none left the scan is empty, stamped at the first packet's stamp (or 0).
        """
        if stamps_ns is not None and len(stamps_ns) != len(payloads):
            raise InputError(
                f"stamps_ns: expected one per payload ({len(payloads)}), got {len(stamps_ns)}"
            )
        vd = self._vd
        packets = []
        for i, payload in enumerate(payloads):
            admitted = self._admit(payload, None if stamps_ns is None else int(stamps_ns[i]))
            if admitted is not None:
                packets.append(vd.VelodynePacket(admitted[1] * 1e-6, admitted[0]))
        if packets:
            try:
                result = self._scan_decoder.decode(vd.PacketVector(packets))
            except (RuntimeError, ValueError):
                self._stats["decoder_errors"] += len(packets)
                self._stats["decode_errors"] += len(packets)
            else:
                self._stats["packets"] += len(packets)
                return self._to_scan(*result)
        stamp = int(stamps_ns[0]) if stamps_ns is not None and len(stamps_ns) else 0
        return LidarScan(np.zeros((0, 3), np.float32), np.zeros(0), np.zeros(0), np.zeros(0), stamp)

    def arrival_ns_of(self, stamp_ns: int) -> int | None:
        """Host arrival time of the packet that carried the firing at sensor time ``stamp_ns``
        (a scan's first point), so that (stamp, arrival) pairs differ by transport latency only;
        None when that packet is no longer remembered or came without an arrival time."""
        best = None
        for t_ns, arrival in reversed(self._arrivals):
            if t_ns <= stamp_ns:
                best = arrival
                break
        return best
