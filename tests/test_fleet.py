"""A fleet on one detector (issue 12): batched inference across robots, replicas sharing the
robots, the onboard fallback. Real detector processes, real Zenoh on loopback, the bundled model
(dynamic batch) and its 320x256 fallback."""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import FramePump, sim_rgbs
from harness import Collector, Pipeline, interrupt, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.convert import msg_to_detections
from wastedepth.schemas.messages import DetectionsMsg, ServiceStatus
from wastedepth.services.detector_state import rendezvous_owner

import wastedepth
from wastedepth.detect import Detector, default_model_path
from wastedepth.errors import ConfigError

SMALL = Path(wastedepth.__file__).resolve().parent / "models" / "wastedet_320x256.onnx"


@pytest.fixture(scope="module")
def rgbs():
    return sim_rgbs(4)


@pytest.fixture(scope="module")
def single(rgbs):
    det = Detector.load(default_model_path())
    return [det.detect(r) for r in rgbs]


def _same_boxes(a, b) -> None:
    np.testing.assert_array_equal(a.class_id, b.class_id)
    np.testing.assert_allclose(a.xyxy, b.xyxy, atol=1e-4)
    np.testing.assert_allclose(a.score, b.score, atol=1e-4)


def test_the_bundled_model_batches_in_one_call_like_single_images(rgbs, single):
    det = Detector.load(default_model_path())
    assert det.batch_size is None and det.batching == "dynamic"
    odd = np.ascontiguousarray(rgbs[0][40:400, 10:600])  # letterboxed: another transform
    batch = det.detect_batch([*rgbs, odd])
    for b, s in zip(batch, [*single, det.detect(odd)], strict=True):
        _same_boxes(b, s)
    assert sum(len(s) for s in single) > 10


def test_a_batch_in_smaller_session_calls_gives_the_same_boxes(rgbs, single):
    det = Detector.load(default_model_path())
    assert det.tune_session_batch(8) in (1, 2, 4, 8)
    det.session_batch = 2  # 5 frames: session calls of 2, 2 and 1
    batch = det.detect_batch([*rgbs, rgbs[0]])
    for b, s in zip(batch, [*single, single[0]], strict=True):
        _same_boxes(b, s)


def test_session_batch_flag_is_checked_at_start_up():
    from wastedepth.services import detector

    for bad in ("0", "x", "-2"):
        args = detector.build_parser().parse_args(["--session-batch", bad])
        with pytest.raises(ConfigError, match="--session-batch"):
            detector.check_arguments(args)
    detector.check_arguments(detector.build_parser().parse_args(["--session-batch", "4"]))


def _statuses(p: Pipeline, robot: str = "*") -> Collector:
    return Collector(p.client, keys.status(robot), ServiceStatus)


def _last(statuses: Collector, instance: str) -> ServiceStatus | None:
    mine = [s for s in statuses.snapshot() if s.instance == instance]
    return mine[-1] if mine else None


def test_one_detector_batches_four_robots_and_gives_each_its_single_image_boxes(
    tmp_path, rgbs, single
):
    p = Pipeline(tmp_path)
    robots = ["b1", "b2", "b3", "b4"]
    try:
        dets = Collector(p.client, keys.detections("*", "wastedet"), DetectionsMsg)
        st = _statuses(p)
        # Session calls of 2: a batch of four robots is two jobs through the staged detector.
        p.start("detector", "*", "--detector-id", "wastedet", "--max-batch", "8",
                "--session-batch", "2", "--max-wait-ms", "100", "--threads", "1")  # fmt: skip
        with FramePump(p.client, robots, rgbs, fps=4):

            def all_four():
                got = dets.snapshot()
                return {m.robot for m in got} >= set(robots) and len(got) >= 24

            wait_for(all_four, 90, "detections of all four robots", p.logs)
        for m in dets.snapshot():
            k = robots.index(m.robot)
            _same_boxes(msg_to_detections(m), single[k])
        seen = Counter((m.robot, m.frame_id) for m in dets.snapshot())
        assert max(seen.values()) == 1
        s = wait_for(lambda: _last(st, "detector-wastedet"), 10, "status")
        assert s.info["batching"] == "dynamic" and s.info["session_batch"] == "2"
        assert s.info["stages"].startswith("gather+prepare | session")  # the staged path ran
        assert s.counters["batched_frames"] > s.counters["batches"]  # some batches held several
    finally:
        p.close()


def test_onboard_fallback_takes_over_when_the_remote_detector_dies_and_hands_back(tmp_path, rgbs):
    p = Pipeline(tmp_path)
    r = "fb1"
    try:
        remote_dets = Collector(p.client, keys.detections(r, "remote"), DetectionsMsg)
        onboard_dets = Collector(p.client, keys.detections(r, "onboard"), DetectionsMsg)
        st = _statuses(p, r)
        remote_args = ("--detector-id", "remote", "--threads", "1")
        remote = p.start("detector", r, *remote_args)
        # 1.5 s, not the default 0.5: on 2 loaded cores the remote itself may pause for 0.5 s,
        # and the fallback then rightly steps in (bench_fleet.py measures the default).
        p.start("detector", r, "--detector-id", "onboard", "--model", SMALL, "--fallback-for",
                "remote", "--fallback-after-ms", "1500", "--threads", "1")  # fmt: skip
        with FramePump(p.client, [r], rgbs, fps=8):
            wait_for(lambda: len(remote_dets.snapshot()) >= 3, 60, "remote detections", p.logs)
            # The remote delivers: the fallback stands by (it may have run before the remote came).
            t_quiet = time.monotonic() + 0.3
            wait_for(lambda: time.monotonic() > t_quiet + 1.0, 5, "a second of remote service")
            assert onboard_dets.since(t_quiet) == []
            s = wait_for(lambda: _last(st, "detector-onboard"), 10, "onboard status")
            assert s.info["fallback"] == f"{r}=standby" and s.info["input_size"] == "320x256"

            remote.stop(signal.SIGKILL)
            t_kill = time.monotonic()
            wait_for(lambda: onboard_dets.since(t_kill), 10, "fallback detections", p.logs)
            wait_for(
                lambda: f"{r}=active" in (_last(st, "detector-onboard").info.get("fallback", "")),
                10, "fallback active in its status",
            )  # fmt: skip

            p.start("detector", r, *remote_args)
            t_back = time.monotonic()
            wait_for(lambda: remote_dets.since(t_back), 60, "remote detections again", p.logs)
            t_returned = time.monotonic()
            wait_for(lambda: time.monotonic() > t_returned + 1.5, 5, "remote service again")
            late = [m for m in onboard_dets.since(t_returned + 0.3)]
            assert late == [], "the fallback kept detecting after the remote came back"
    finally:
        p.close()


@pytest.mark.slow
def test_three_replicas_share_six_robots_and_hand_over_within_a_second(tmp_path, rgbs):
    p = Pipeline(tmp_path)
    robots = [f"q{i}" for i in range(1, 7)]
    args = ("--detector-id", "wastedet", "--replicas", "--model", SMALL, "--threads", "1",
            "--max-wait-ms", "20")  # fmt: skip
    try:
        arrivals = Collector(p.client, keys.detections("*", "wastedet"), DetectionsMsg)
        st = _statuses(p)
        reps = [p.start("detector", "*", *args, "--instance", f"rep{i}") for i in range(3)]

        def replica_ids(names):
            out = {}
            for n in names:
                s = _last(st, n)
                if s is None or s.info.get("replicas") != str(len(names)):
                    return None
                out[n] = s.info["replica"]
            return out

        with FramePump(p.client, robots, rgbs, fps=4):
            ids = wait_for(lambda: replica_ids(["rep0", "rep1", "rep2"]), 90, "3 replicas", p.logs)
            t0 = time.monotonic() + 1.5  # steady state from here
            wait_for(lambda: time.monotonic() > t0 + 3, 10, "steady state")
            steady = arrivals.since(t0)
            assert {m.robot for m in steady} == set(robots)
            dup = Counter((m.robot, m.frame_id) for m in steady)
            assert max(dup.values()) == 1, "a frame detected twice in steady state"

            def served_by(name):
                s = _last(st, name)
                return set(filter(None, s.info.get("robots", "").split(",")))

            for n, zid in ids.items():
                mine = {r for r in robots if rendezvous_owner(r, ids.values()) == zid}
                assert served_by(n) == mine

            reps[0].stop(signal.SIGKILL)  # leave: its robots move to the other two
            leave = (time.time_ns(), time.monotonic())
            wait_for(lambda: time.monotonic() > leave[1] + 4, 10, "after the leave")
            # A new process starting burns the CPU for seconds (imports, the model): that is
            # no handover, so the join is measured from its token on (its status says so).
            reps.append(p.start("detector", "*", *args, "--instance", "rep3"))
            wait_for(lambda: replica_ids(["rep1", "rep2", "rep3"]), 90, "rep3 joined", p.logs)
            join = (time.time_ns(), time.monotonic())
            wait_for(lambda: time.monotonic() > join[1] + 4, 10, "after the join")
        t_kill, t_join = leave[1], join[1]
        after = [(t, m) for t, m in arrivals.items if t >= t_kill]
        for what, (w0, _), n_s in (("leave", leave, 4.0), ("join", join, 4.0)):
            for r in robots:
                # Capture stamps of the frames detected in the 4 s from the event: a gap is a
                # time no replica detected this robot's frames (the output latency, which the
                # loaded CPU makes vary by 0.5 s and more, left out).
                stamps = sorted(
                    m.stamp_ns
                    for _, m in after
                    if m.robot == r and w0 < m.stamp_ns < w0 + n_s * 1e9
                )
                gaps = np.diff([w0, *stamps]) / 1e9
                # 1 s without a detector, plus the frame period (4 FPS) before the next frame
                # comes, plus 50 ms for the pump thread's own timing on a loaded machine.
                at = ([w0, *stamps][int(gaps.argmax())] - w0) / 1e9
                assert gaps.max() <= 1.0 + 0.25 + 0.05, (
                    f"{r}: {gaps.max():.2f} s without detections from {at:.2f} s after the {what}"
                )
        late = [m for t, m in after if t >= t_join + 1.0]
        dup = Counter((m.robot, m.frame_id) for m in late)
        assert max(dup.values()) == 1, "a frame detected twice after the handover"
    finally:
        p.close()


def _detector_children(pid: int) -> dict[int, str]:
    """pid -> command line of the detector processes ``pid`` started."""
    out = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat[1]) == pid and "wastedepth.services.detector" in cmd:
            out[int(proc.name)] = cmd
    return out


@pytest.mark.slow
def test_up_with_a_fallback_objects_come_from_the_onboard_detector_while_the_shared_one_is_down(
    tmp_path,
):
    import subprocess
    import sys

    from harness import free_port
    from wastedepth.schemas.messages import ObjectDepthsMsg

    from wastedepth.transport import Transport, make_config

    port = free_port()
    argv = [sys.executable, "-m", "wastedepth", "up", "--no-tty", "--fallback", "--listen",
            f"tcp/127.0.0.1:{port}", "--detector-args", "--threads 1",
            "--log-dir", str(tmp_path), "--no-standby"]  # fmt: skip
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT)
    client = None
    try:
        wait_for(lambda: "router on" in log.read_text(), 60, "the router", log.read_text)
        client = Transport.open(
            make_config(connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
        )
        objs = Collector(client, keys.objects("r1"), ObjectDepthsMsg)

        def from_detector(d, t0=0.0):
            return [m for m in objs.since(t0) if m.detector_id == d and not m.stale]

        wait_for(
            lambda: from_detector("wastedet"), 120, "objects of the shared detector", log.read_text
        )
        shared = next(p for p, c in _detector_children(up.pid).items() if "--fallback-for" not in c)
        os.kill(shared, signal.SIGKILL)
        t_kill = time.monotonic()
        wait_for(
            lambda: from_detector("onboard", t_kill), 30, "objects of the fallback", log.read_text
        )
        wait_for(
            lambda: "service detector restarted" in log.read_text(), 60, "restart", log.read_text
        )
        t_back = time.monotonic()
        wait_for(
            lambda: from_detector("wastedet", t_back), 90, "the shared one again", log.read_text
        )
        t_shared = time.monotonic()
        wait_for(lambda: time.monotonic() > t_shared + 2.0, 5, "two seconds more")
        assert from_detector("onboard", t_shared + 1.0) == []
    finally:
        if client is not None:
            client.close()
        interrupt(up)
