"""What the fusion service remembers, without Zenoh: frames and scans (bounded), the LiDAR's
period as its stamps show it, the detectors seen (policy), fused depths per pipeline."""

from __future__ import annotations

import numpy as np
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.messages import CameraFrame
from wastedepth.services.fusion_history import (
    DetectorPolicy,
    FrameEntry,
    FrameHistory,
    FusedCache,
    ScanHistory,
    detached,
    retained_bytes,
)

from wastedepth.types import LidarScan

MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # a frame stamp, ns


def _frame(i: int, stamp_ns: int) -> FrameEntry:
    return FrameEntry(f"f-{i}", i, stamp_ns, None, 0.001)


def _scan(stamp_ns: int) -> LidarScan:
    return LidarScan(np.zeros((0, 3), np.float32), stamp_ns=stamp_ns)


def test_frame_history_is_bounded_and_keeps_the_newest():
    h = FrameHistory(3)
    assert h.get("f-0") is None and h.newest_stamp() == 0 and h.newest() is None
    for i in range(5):
        h.add(_frame(i, T0 + i))
    assert h.get("f-0") is None and h.get("f-1") is None
    assert h.get("f-4").seq == 4 and h.newest_stamp() == T0 + 4
    h.add(_frame(5, T0 - 10**9))  # newest is the frame added last, whatever its stamp
    assert h.newest().frame_id == "f-5"


def test_a_received_depth_is_kept_as_its_own_bytes_not_the_whole_payload():
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 5000, (480, 640), dtype=np.uint16)
    frame = CameraFrame(
        robot="r1", frame_id="f", seq=0, stamp_ns=T0, published_ns=T0, sensor_frame="cam",
        rgb=Image.rgb(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)),
        depth=Image(encoding="z16", width=640, height=480, data=depth.tobytes()),
        depth_scale_m=0.001,
    )  # fmt: skip
    received = decode(bytes(encode(frame)), CameraFrame)
    assert retained_bytes(received.depth) > 2 * depth.nbytes  # a view of the RGB's payload too
    kept = detached(received.depth)
    assert retained_bytes(kept) == depth.nbytes and bytes(kept.data) == depth.tobytes()
    assert (kept.encoding, kept.width, kept.height) == ("z16", 640, 480)
    assert detached(kept) is kept and detached(frame.depth) is frame.depth  # own bytes already
    assert detached(None) is None


def test_scan_history_nearest_within_tolerance_and_newest():
    h = ScanHistory(3)
    assert h.nearest(T0, 10**9) is None and h.newest_stamp() is None
    for j, s in enumerate((T0 - 90 * MS, T0 + 30 * MS, T0 - 10 * MS)):
        h.add(j, _scan(s))
    seq, scan = h.nearest(T0, 100 * MS)
    assert seq == 2 and scan.stamp_ns == T0 - 10 * MS
    assert h.nearest(T0 + 500 * MS, 100 * MS) is None
    assert h.newest_stamp() == T0 + 30 * MS  # the latest stamp, not the last added
    h.add(3, _scan(T0 + 40 * MS))  # bounded: the oldest (seq 0) leaves
    assert h.nearest(T0 - 90 * MS, 5 * MS) is None


def test_scan_history_period_is_the_median_gap():
    h = ScanHistory(8)
    assert h.period_ns() is None
    h.add(0, _scan(T0))
    h.add(1, _scan(T0))  # a repeated stamp is no period
    assert h.period_ns() is None
    for j, s in enumerate((100, 200, 400, 500, 530), start=2):  # one scan lost, one early
        h.add(j, _scan(T0 + s * MS))
    assert h.period_ns() == 100 * MS


def test_detector_policy_any_sticks_then_moves_when_stale():
    p = DetectorPolicy("*", stale_after_s=0.5)
    assert p.accept("a", 0.0) and not p.accept("b", 0.1) and p.accept("a", 0.2)
    assert p.accept("b", 1.0)  # a stale since 0.7: b takes over
    assert not p.accept("a", 1.1)


def test_detector_policy_forgets_detectors_gone_stale():
    p = DetectorPolicy("*", stale_after_s=0.5)
    for i in range(100):  # detector ids that come once each (restarts with new ids)
        p.accept(f"d{i}", i * 1.0)
    assert set(p.last_seen) == {"d99"} and p.current == "d99"
    p = DetectorPolicy("gpu,cpu", stale_after_s=0.5)
    p.accept("gpu", 0.0)
    assert p.accept("cpu", 1.0) and set(p.last_seen) == {"cpu"}


def test_detector_policy_preference_order():
    p = DetectorPolicy("gpu,cpu", stale_after_s=0.5)
    assert not p.accept("other", 0.0)
    assert p.accept("cpu", 0.0) and p.accept("gpu", 0.1) and not p.accept("cpu", 0.2)
    assert p.accept("cpu", 1.0)  # gpu silent since 0.1


def test_fused_cache_belongs_to_one_pipeline():
    old, new = object(), object()
    c = FusedCache(size=2)
    c.reset(old)
    c.put(old, ("f-0", None), "a")
    assert c.get(old, ("f-0", None)) == "a" and c.get(old, ("f-0", 3)) is None
    c.reset(new)
    assert c.get(new, ("f-0", None)) is None
    c.put(old, ("f-1", None), "stale")  # computed with the replaced pipeline: not kept
    assert c.get(new, ("f-1", None)) is None and c.get(old, ("f-1", None)) is None
    for i in range(3):
        c.put(new, (f"f-{i}", 1), i)
    assert c.get(new, ("f-0", 1)) is None and c.get(new, ("f-2", 1)) == 2
