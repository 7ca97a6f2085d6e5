"""The fusion service's worker in this process: a real Zenoh session (loopback, no scouting), the
real pipeline, its callbacks fed directly and its rounds run by the test.

An error that is no WastedepthError (a failing pipeline, a failing publication) is counted as
rejected ``internal`` and the worker goes on; a clock stepped back restarts publication; every
scan wait ends counted as met or missed; a bad ``--stale-after`` fails at start-up.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest
from factories import detections_message, make_calibration, make_camera, small_lidar
from harness import wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.convert import calibration_to_msg, scan_to_msg
from wastedepth.schemas.messages import CameraFrame
from wastedepth.services.common import ServiceRuntime
from wastedepth.services.fusion import FusionService, build_parser, main

from wastedepth.transport import Transport, make_config
from wastedepth.types import LidarScan

ROBOT = "wk"
W, H = 160, 120
MS = 1_000_000


class Recorder:
    """Stands in for the objects publisher: keeps what is put; the next ``fail`` puts raise,
    as a closing session's would."""

    def __init__(self):
        self.msgs: list = []
        self.fail = 0

    def put(self, msg) -> int:
        if self.fail:
            self.fail -= 1
            raise RuntimeError("session closing")
        self.msgs.append(msg)
        return 0


class FailingPipeline:
    """The real pipeline, but its fusion fails with a numpy error (not a WastedepthError)."""

    def __init__(self, pipe):
        self._pipe = pipe

    def fuse(self, *args, **kw):
        raise FloatingPointError("overflow encountered in multiply")

    def __getattr__(self, name):
        return getattr(self._pipe, name)


@contextlib.contextmanager
def service(*flags: str):
    t = Transport.open(make_config(listen=["tcp/127.0.0.1:0"], multicast_scouting=False))
    try:
        rt = ServiceRuntime(t, service="fusion", robot=ROBOT, instance="fusion")
        svc = FusionService(rt, build_parser().parse_args(["--robot", ROBOT, *flags]))
        svc.pub = Recorder()
        calib = make_calibration(make_camera(W, H, 150.0))
        msg = calibration_to_msg(ROBOT, calib, small_lidar(), time.time_ns())
        svc.apply_calibration(keys.camera_calibration(ROBOT), msg)
        assert svc.pipeline is not None
        yield svc
    finally:
        rt.stop.set()
        t.close()


def _frame(svc, k: int, stamp_ns: int) -> None:
    depth = Image.depth(np.full((H, W), 1500, np.uint16))
    msg = CameraFrame(
        robot=ROBOT, frame_id=f"w-{k}", seq=k, stamp_ns=stamp_ns, depth=depth, published_ns=0
    )
    svc.on_frame(keys.camera_frame(ROBOT), msg)


def _detect(svc, k: int, stamp_ns: int, detector: str = "det") -> None:
    det = detections_message(
        f"w-{k}", stamp_ns, [[40, 30, 80, 60]], robot=ROBOT, size=(W, H), detector_id=detector
    )
    svc.on_detections(keys.detections(ROBOT, detector), det)


def _scan(svc, j: int, stamp_ns: int) -> None:
    xyz = np.array([[2.0, 0.0, 0.0]], np.float32)
    svc.on_scan(keys.lidar_scan(ROBOT), scan_to_msg(ROBOT, j, LidarScan(xyz, stamp_ns=stamp_ns)))


def _internal(svc) -> int:
    return svc.rt.rejects.snapshot().get("internal", 0)


def test_worker_survives_errors_that_are_not_wastedepth_errors():
    with service() as svc:
        worker = threading.Thread(target=svc.run, daemon=True)
        worker.start()
        good, t0 = svc.pipeline, time.time_ns()
        svc.pipeline = FailingPipeline(good)  # a numerical error inside the fusion
        _frame(svc, 0, t0)
        _detect(svc, 0, t0)
        wait_for(lambda: _internal(svc) == 1, 10, "the failure counted")
        assert "FloatingPointError" in svc.rt.rejects.last and svc.pub.msgs == []
        svc.pipeline, svc.pub.fail = good, 1  # now the publication fails
        _frame(svc, 1, t0 + 67 * MS)
        _detect(svc, 1, t0 + 67 * MS)
        wait_for(lambda: _internal(svc) == 2, 10, "the failed publication counted")
        _frame(svc, 2, t0 + 133 * MS)
        _detect(svc, 2, t0 + 133 * MS)
        wait_for(lambda: svc.pub.msgs, 10, "objects of the next frame")
        assert [m.frame_id for m in svc.pub.msgs] == ["w-2"]
        # Outside any one detection: republishing the objects as stale fails once.
        svc.pub.fail = 1
        wait_for(lambda: svc.rt.counters["stale_published"], 10, "stale objects")
        assert _internal(svc) == 3 and worker.is_alive()
        svc.rt.stop.set()
        worker.join(5)
        assert not worker.is_alive()


def test_a_clock_stepped_back_restarts_publication():
    with service("--max-stamp-ahead", "10") as svc:
        now = time.time_ns()
        ahead = now + 5 * 10**9  # one bogus future stamp (or the clock before NTP stepped it)
        for k, stamp in enumerate((ahead, now, now + 67 * MS)):
            _frame(svc, k, stamp)
            _detect(svc, k, stamp)
            svc.step(0.0)
        assert [m.frame_id for m in svc.pub.msgs] == ["w-0", "w-1", "w-2"]
        assert svc.rt.counters["clock_jumps"] == 1 and svc.latest.msg.stamp_ns == now + 67 * MS
        # A late detection after the restart is still dropped, not counted as a jump; a
        # second detection of a frame by one detector is refused before (the first wins).
        _frame(svc, 3, now + 33 * MS)
        _detect(svc, 3, now + 33 * MS)
        _detect(svc, 1, now)
        svc.step(0.0)
        assert svc.rt.dropped["older_than_published"] == 1
        assert svc.rt.rejects.snapshot()["duplicate_detection"] == 1
        assert svc.rt.counters["clock_jumps"] == 1 and len(svc.pub.msgs) == 3


def test_scan_waits_are_met_or_missed_even_when_dropped():
    """Frames far in the future so that no deadline passes while the test runs."""
    with service("--history", "1", "--max-stamp-ahead", "120") as svc:
        t = time.time_ns() + 60 * 10**9
        for j, s in enumerate((t - 190 * MS, t - 90 * MS)):  # 10 Hz; the t+10 ms scan is late
            _scan(svc, j, s)
        _frame(svc, 0, t)
        _detect(svc, 0, t)
        svc.step(0.0)
        assert svc.queue.held() == 1 and svc.pub.msgs == []
        _scan(svc, 2, t + 10 * MS)  # the nearer scan comes
        svc.step(0.0)
        assert [m.lidar_offset_ms for m in svc.pub.msgs] == [10.0]
        _frame(svc, 1, t + 100 * MS)  # the t+10 ms scan in, the t+110 ms one due: held
        _detect(svc, 1, t + 100 * MS)
        svc.step(0.0)
        assert svc.queue.held() == 1
        _frame(svc, 2, t + 167 * MS)  # pushes frame 1 out of the one-frame history
        svc.step(0.0)
        c = svc.rt.counters
        assert svc.rt.dropped["frame_not_in_history"] == 1 and svc.queue.held() == 0
        assert (c["scan_waits"], c["scan_waits_met"], c["scan_waits_missed"]) == (2, 1, 1)


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_stale_after_must_be_positive(value, capsys):
    assert main(["--robot", ROBOT, f"--stale-after={value}"]) == 2
    assert "--stale-after" in capsys.readouterr().err


def test_a_bad_detection_is_refused_before_it_takes_its_frame():
    """Issue 24: a NaN box was found invalid only when fused, after its message had taken the
    frame, so the detector's own detections of that frame were refused as duplicates. Checked
    whole first, a bad message (under the detector's id or another) claims nothing."""
    with service() as svc:
        t0 = time.time_ns()
        _frame(svc, 0, t0)
        for det_id, box in (
            ("evil", [10, 10, 50, np.inf]),  # first: would have made "evil" the detector used
            ("det", [10, 10, np.nan, 50]),
            ("det", [-5, 10, 50, 50]),  # outside the image
            ("det", [50, 10, 50, 60]),  # empty
        ):
            bad = detections_message("w-0", t0, [box], robot=ROBOT, size=(W, H), detector_id=det_id)
            svc.on_detections(keys.detections(ROBOT, det_id), bad)
        _detect(svc, 0, t0)
        svc.step(0.0)
        rejected = svc.rt.rejects.snapshot()
        assert rejected.get("invalid") == 4 and "duplicate_detection" not in rejected, rejected
        assert [(m.frame_id, m.detector_id) for m in svc.pub.msgs] == [("w-0", "det")]
        assert svc.policy.current == "det"  # the bad messages made no detector current


def test_a_message_of_many_boxes_is_fused_for_its_best_boxes_only():
    with service("--max-boxes", "3") as svc:
        t0 = time.time_ns()
        _frame(svc, 0, t0)
        boxes = [[4 * i, 30, 4 * i + 30, 60] for i in range(8)]
        det = detections_message("w-0", t0, boxes, robot=ROBOT, size=(W, H))
        scores = np.array([0.1, 0.2, 0.9, 0.3, 0.8, 0.4, 0.7, 0.5], np.float32)
        det = det.model_copy(update={"scores": det.scores.from_numpy(scores)})
        svc.on_detections(keys.detections(ROBOT, "det"), det)
        svc.step(0.0)
        (msg,) = svc.pub.msgs
        assert [o.id for o in msg.objects] == [2, 4, 6]  # the best three, in message order
        assert [o.box for o in msg.objects] == [tuple(map(float, boxes[i])) for i in (2, 4, 6)]
        assert svc.rt.counters["boxes_capped"] == 5


def test_max_boxes_must_be_positive():
    from wastedepth.services.fusion import check_arguments

    from wastedepth.errors import ConfigError

    with pytest.raises(ConfigError, match="--max-boxes"):
        check_arguments(build_parser().parse_args(["--robot", ROBOT, "--max-boxes", "0"]))
