"""wastedepth.scan_wait: which frames are held for a scan to come, on real and on synthetic
stamp sequences (a 15 FPS camera beside a 10 Hz LiDAR)."""

from __future__ import annotations

import numpy as np
import pytest

from wastedepth.scan_wait import best_future_offset_ns, min_gain_ns, worth_waiting

MS = 1_000_000
TOL = 100 * MS  # fusion's default --lidar-tolerance


def _decisions(frame_stamps, scan_stamps, gain: float, tol: int = TOL):
    """For each frame as it comes (the scans stamped up to it held, as fusion holds them when
    scans arrive on time): (waits, |offset| of the best held scan or None, |offset| of the
    nearest scan of all within tolerance or None)."""
    scans = np.sort(np.asarray(scan_stamps, np.int64))
    out = []
    for f in frame_stamps:
        held = scans[scans <= f]
        if held.size == 0:
            continue
        gaps = np.diff(held)
        period = int(np.median(gaps[gaps > 0])) if (gaps > 0).any() else None
        d = np.abs(held - f)
        best = int(held[d.argmin()] - f) if d.min() <= tol else None
        wait = worth_waiting(f, best, int(held[-1]), period, tol, min_gain_ns(period, gain))
        every = np.abs(scans - f)
        nearest = int(every.min()) if every.min() <= tol else None
        out.append((wait, None if best is None else abs(best), nearest))
    return out


def test_future_offset_follows_the_period_from_the_newest_scan():
    assert best_future_offset_ns(66 * MS, 0, 100 * MS) == 34 * MS  # the next one, after
    assert best_future_offset_ns(160 * MS, 0, 100 * MS) == 40 * MS  # the next one, still before
    assert best_future_offset_ns(260 * MS, 0, 100 * MS) == 40 * MS  # one of the next two
    assert best_future_offset_ns(66 * MS, 0, None) == 0  # unknown period: any time after 0
    assert best_future_offset_ns(0, 0, 100 * MS) == 100 * MS


@pytest.mark.parametrize("phase_ms", [0, 7, 21, 33, 50, 66, 90])
def test_15_fps_beside_10_hz_waits_only_for_a_scan_due_within_a_quarter_period(phase_ms):
    frames = [int(1e9 + phase_ms * MS + i * 1e9 / 15) for i in range(60)]
    scans = [int(1e9 + j * 1e8) for j in range(-1, 42)]
    got = _decisions(frames, scans, gain=0.5)
    assert len(got) == 60
    for f, (wait, best, nearest) in zip(frames, got, strict=True):
        assert best is not None and nearest is not None  # the scan before is within tolerance
        due = -(f - int(1e9)) % (100 * MS)  # the scan after is this far
        # Held only when the scan before is over 3/4 of a period old: at most 25 ms of waiting.
        assert wait == (best > 75 * MS), (f, best)
        assert not wait or due < 25 * MS
    if phase_ms == 0:  # the simulator's sensors (both started at once): no frame waits
        assert not any(w for w, _, _ in got)
    # The former rule (any nearer scan is waited for) holds every frame past half a period:
    # a third of them in the simulator (33 ms each), up to two thirds at other phases.
    former = _decisions(frames, scans, gain=0)
    assert [w for w, _, _ in former] == [best > 50 * MS for _, best, _ in got]
    assert phase_ms != 0 or sum(w for w, _, _ in former) == 20


def test_a_frame_without_a_scan_within_tolerance_waits_for_one_that_may_come():
    # The scan at 0 is 120 ms before the frame; the next, due at 100, is within 20 ms.
    assert worth_waiting(120 * MS, None, 0, 100 * MS, TOL, min_gain_ns(100 * MS))
    # A LiDAR at 5 Hz: the next scan, due 80 ms after the frame, is within tolerance too.
    assert worth_waiting(120 * MS, None, 0, 200 * MS, TOL, min_gain_ns(200 * MS))
    # None can be within tolerance: no wait.
    assert not worth_waiting(120 * MS, None, 0, 300 * MS, TOL, min_gain_ns(300 * MS))


def test_real_vlp16_stamps_beside_a_15_fps_camera(shared_data):
    """The nebula bag's four real VLP-16 revolutions (stamps from the packets, ~10 Hz with the
    sensor's own jitter) beside camera frames at every phase: a frame is held only when the scan
    to come is really nearer by more than half a period (within 5 ms of jitter), and every frame
    that has a scan within tolerance gets one held or waited for."""
    from wastedepth.sources.bag import BagSource

    src = BagSource(
        shared_data / "velodyne_vlp16_rosbag2_nebula" / "1673400471837873222", lidar_model="vlp16"
    )
    scans = sorted(e.stamp_ns for e in src.events())
    assert len(scans) == 4 and 80 * MS < np.diff(scans).min() <= np.diff(scans).max() < 120 * MS
    period = int(np.median(np.diff(scans)))
    for phase_ms in range(0, 67, 3):
        frames = [scans[1] + phase_ms * MS + int(i * 1e9 / 15) for i in range(3)]
        for f, (wait, best, nearest) in zip(frames, _decisions(frames, scans, 0.5), strict=True):
            nxt = min((abs(s - f) for s in scans if s > f), default=None)
            if wait:
                assert best is None or best - nxt > period // 2 - 5 * MS, (phase_ms, f)
            else:
                assert nearest is None or best is not None, (phase_ms, f)
                assert nxt is None or best - nxt <= period // 2 + 5 * MS, (phase_ms, f)
