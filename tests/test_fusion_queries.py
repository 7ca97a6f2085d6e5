"""The fusion service's query endpoint under load: real Zenoh sessions through a router on
loopback, the real pipeline (slowed down where a test needs the worker full), fusion in this
process; the queryable served by fusion's query process (a real child process, the default) or
by fusion itself (``--no-query-process``): every test runs against both.

Recomputing queries run on a bounded worker: those asking for what is being recomputed wait for
that result (one estimation for all of them), those finding the worker full are answered
``busy`` at once; none goes unanswered. The parameter sets asked lately are computed for each
new frame before they are asked again, and the answers for one frame are not evicted by a late
computation for the frame before. Bad parameters are refused quoting at most 80 characters.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from factories import detections_message, make_calibration, make_camera, small_lidar
from harness import Collector, Service, free_port, scaled, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Array, Image
from wastedepth.schemas.codec import decode, decode_json, encode
from wastedepth.schemas.convert import calibration_to_msg
from wastedepth.schemas.messages import CameraFrame, ObjectDepthsMsg, ServiceStatus
from wastedepth.services.common import ServiceRuntime
from wastedepth.services.fusion import FusionService, build_parser, check_arguments
from wastedepth.services.fusion_objects import parse_query_params, query_answer
from wastedepth.services.fusion_query import AnswerCache

from wastedepth.commands.status import format_status
from wastedepth.errors import ConfigError
from wastedepth.transport import Transport, make_config, open_router
from wastedepth.transport.session import parse_parameters

ROBOT = "qy"
W, H = 160, 120


class SlowPipeline:
    """The real pipeline; its estimation takes ``delay_s`` longer (only for the (method,
    shrink) ``only`` when given) and is counted (``asked``: the (method, shrink) of each)."""

    def __init__(self, pipe, delay_s: float, only: tuple | None = None, gate=None):
        self._pipe, self.delay_s, self.only, self.estimates = pipe, delay_s, only, 0
        self.gate = gate  # a threading.Event: when given, estimation waits for it, not delay_s
        self.asked: list[tuple] = []

    def estimate(self, *args, **kw):
        self.estimates += 1
        asked = (kw.get("method"), kw.get("shrink"))
        self.asked.append(asked)
        if self.only is None or asked == self.only:
            if self.gate is not None:
                assert self.gate.wait(60), "the test never opened the gate"
            else:
                time.sleep(self.delay_s)
        return self._pipe.estimate(*args, **kw)

    def __getattr__(self, name):
        return getattr(self._pipe, name)


# The computations ahead are fusion's Recomputer's on either path: tested on the default one.
DEFAULT_PATH_ONLY = pytest.mark.parametrize("path", ["process"])


@pytest.fixture(params=["process", "in-process"])
def path(request) -> str:
    """Who serves the queryable: fusion's query process, or fusion itself."""
    return request.param


def _serve(path: str, *flags: str):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    conf = make_config(connect=[ep], multicast_scouting=False)
    t, client = Transport.open(conf), Transport.open(conf)
    rt = ServiceRuntime(t, service="fusion", robot=ROBOT, instance="fusion")
    own = ["--connect", ep, "--robot", ROBOT]
    svc = FusionService(rt, build_parser().parse_args([*own, *flags]))
    svc.pub = t.publisher(keys.objects(ROBOT))
    rt.extra_counters = svc.query_process_counters
    rt.extra_refused = svc.query_process_refused
    calib = make_calibration(make_camera(W, H, 150.0))
    svc.apply_calibration("test", calibration_to_msg(ROBOT, calib, small_lidar(), time.time_ns()))
    if path == "process":
        svc.start_query_process()
    else:
        t.queryable(keys.query_objects(ROBOT), svc.on_query)
    _publish_frame(svc, 0)

    def close():
        rt.stop.set()
        if svc.query_process is not None:
            svc.query_process.close()
        svc.query_worker.close()
        client.close()
        t.close()
        router.close()

    wait_for(
        lambda: any(r.error is None for r in client.get(keys.query_objects(ROBOT), timeout=0.5)),
        10,
        "the queryable",
    )
    return svc, client, close


def _publish_frame(svc, i: int, boxes=((40, 30, 80, 60),), scores=None) -> None:
    """Frame ``q-<i>`` and its detections (``boxes`` xyxy px, ``scores``: 1 each unless given)
    into the service, fused and published (and read by the query process, when there is one)."""
    now = time.time_ns()
    depth = Image.depth(np.full((H, W), 1500 + 10 * i, np.uint16))
    frame = CameraFrame(
        robot=ROBOT, frame_id=f"q-{i}", seq=i, stamp_ns=now, depth=depth, published_ns=0
    )
    svc.on_frame(keys.camera_frame(ROBOT), frame)
    det = detections_message(f"q-{i}", now, boxes, robot=ROBOT, size=(W, H))
    if scores is not None:
        det = det.model_copy(update={"scores": Array.from_numpy(np.asarray(scores, np.float32))})
    svc.on_detections(keys.detections(ROBOT, "det"), det)
    svc.step(0.0)
    assert svc.latest is not None and svc.latest.msg.frame_id == f"q-{i}"
    if svc.query_process is not None:
        svc.query_process.sync()


def counters(svc) -> dict[str, int]:
    """Fusion's status counters, the query process's included (as they are once it has handled
    everything sent to it)."""
    if svc.query_process is not None:
        svc.query_process.sync()
    return Counter(svc.rt.status_message().counters)


def settle(svc) -> None:
    """Let the query process handle what fusion handed it so far. :func:`counters` syncs before
    it reads fusion's own counts, so a count it shows (``precomputed``) may be newer than the
    hand-over of that answer: sync again before asking for it."""
    if svc.query_process is not None:
        svc.query_process.sync()


def _ask_all(client, selectors: list[str]) -> list:
    """Send every selector at once (a thread each); the replies of each."""
    out: list = [None] * len(selectors)

    def one(i):
        out[i] = client.get(selectors[i], timeout=5.0)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(selectors))]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return out


def test_recomputing_queries_coalesce_or_are_busy_never_unanswered(path):
    svc, client, close = _serve(path, "--query-workers", "1", "--query-backlog", "2")
    try:
        slow = svc.pipeline = SlowPipeline(svc.pipeline, 0.3)
        key = keys.query_objects(ROBOT)
        same = [f"{key}?method=median;shrink=0.3"] * 20
        replies = _ask_all(client, same)
        assert all(len(r) == 1 and r[0].error is None for r in replies), replies
        assert slow.estimates == 1, "twenty identical queries, one estimation"
        distinct = [f"{key}?method=median;shrink=0.{i}" for i in range(1, 9)]
        replies = _ask_all(client, distinct)
        assert all(len(r) == 1 for r in replies), "every query answered, once"
        busy = [r[0] for r in replies if r[0].error and r[0].error.startswith("busy")]
        ok = [r[0] for r in replies if r[0].error is None]
        assert len(ok) + len(busy) == 8 and busy and len(ok) >= 3, replies
        assert counters(svc)["queries_busy"] == len(busy)
        (plain,) = client.get(key, timeout=2.0)  # no recomputing: never waits for the worker
        assert plain.error is None
    finally:
        close()


def test_bad_parameters_are_refused_briefly(path):
    svc, client, close = _serve(path)
    try:
        key = keys.query_objects(ROBOT)
        for params in ("shrink=nan", "min_score=-1", "max_age=-5", "x" * 5000 + "=1"):
            (r,) = client.get(f"{key}?{params}", timeout=2.0)
            assert r.payload is None and r.error, r
            assert len(r.error) < 250 and "x" * 81 not in r.error, r.error
    finally:
        close()


def test_refused_queries_are_counted_by_reason_in_fusions_status(path):
    """Every refused query, whichever process refused it (the query process serves
    query/objects, fusion itself query/map), in the status fusion publishes."""
    svc, client, close = _serve(path)
    try:
        svc.rt.transport.queryable(keys.query_map(ROBOT), svc.on_map_query)
        key, kmap = keys.query_objects(ROBOT), keys.query_map(ROBOT)
        wait_for(lambda: client.get(kmap, timeout=0.5), 10, "the map queryable")
        asked = [
            (key, {"payload": b"\x00" * (600 << 10)}),
            (key, {"attachment": b"a"}),
            (f"{key}?{'x' * 5000}=1", {}),
            (f"{key}?colour=red", {}),
            (f"{key}?shrink=2", {}),
            (f"{kmap}?colour=red", {}),
            (f"{kmap}?radius=nan", {}),
        ]
        for selector, kw in asked:
            replies = list(client.session.get(selector, timeout=scaled(5), **kw))
            assert len(replies) == 1 and replies[0].err is not None, selector[:80]
        assert all(r.error is None for r in client.get(key, timeout=2.0))  # a good one: none
        settle(svc)
        status = decode(encode(svc.rt.status_message()), ServiceStatus)  # as it is published
        assert status.refused_queries == {
            "payload": 1,
            "attachment": 1,
            "parameters_too_long": 1,
            "unknown_parameter": 2,
            "bad_parameter": 2,
        }
        assert "refused queries: attachment=1 bad_parameter=2" in format_status(status, True)
    finally:
        close()


@DEFAULT_PATH_ONLY
def test_a_new_frame_computes_what_was_asked_lately_before_it_is_asked_again(path):
    svc, client, close = _serve(path)
    try:
        slow = svc.pipeline = SlowPipeline(svc.pipeline, 0.0)
        sel = f"{keys.query_objects(ROBOT)}?method=median;shrink=0.3"
        (r,) = client.get(sel, timeout=2.0)
        assert r.error is None and slow.asked.count(("median", 0.3)) == 1
        _publish_frame(svc, 1)
        wait_for(lambda: counters(svc)["precomputed"] == 1, 10, "the computation ahead")
        settle(svc)
        assert slow.asked.count(("median", 0.3)) == 2, slow.asked
        (r,) = client.get(sel, timeout=2.0)  # from the cache: no third estimation
        msg = decode(r.payload, ObjectDepthsMsg)
        assert (msg.frame_id, msg.method, msg.shrink) == ("q-1", "median", 0.3)
        assert slow.asked.count(("median", 0.3)) == 2, slow.asked
        c = counters(svc)
        assert c["recompute_cached"] == 1
        assert c["recompute_queued"] == 1  # the first query only
    finally:
        close()


@DEFAULT_PATH_ONLY
def test_without_query_ahead_a_new_frame_computes_nothing_until_asked(path):
    svc, client, close = _serve(path, "--query-ahead", "0")
    try:
        slow = svc.pipeline = SlowPipeline(svc.pipeline, 0.0)
        sel = f"{keys.query_objects(ROBOT)}?method=median;shrink=0.3"
        (r,) = client.get(sel, timeout=2.0)
        assert r.error is None
        _publish_frame(svc, 1)
        (r,) = client.get(sel, timeout=2.0)
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-1"
        c = counters(svc)
        assert c["precomputed"] == 0
        assert c["recompute_queued"] == 2, "each frame's first query computes"
        assert slow.asked.count(("median", 0.3)) == 2, slow.asked
    finally:
        close()


@DEFAULT_PATH_ONLY
def test_a_computation_ahead_for_a_frame_already_replaced_is_skipped(path):
    svc, client, close = _serve(path)
    try:
        sel = f"{keys.query_objects(ROBOT)}?method=median;shrink=0.3"
        (r,) = client.get(sel, timeout=2.0)
        assert r.error is None
        gate = threading.Event()
        slow = svc.pipeline = SlowPipeline(svc.pipeline, 0.0, only=("median", 0.3), gate=gate)
        for i in (1, 2, 3):  # frame 1's computation holds the worker (or has not begun): 2 waits
            _publish_frame(svc, i)
        gate.set()  # frame 3 is out: a computation for 2 (and for 1, if it had not begun) is moot
        c = svc.rt.counters  # fusion's own: the computations ahead are its
        wait_for(
            lambda: c["precomputed"] + c["precompute_skipped"] == 3,
            20,
            "the computations ahead of frames 1-3 done or skipped",
            logs=lambda: f"{dict(c)} {slow.asked}",
        )
        assert c["precompute_skipped"] in (1, 2), dict(c)  # frame 2's always, 1's if not begun
        assert slow.asked.count(("median", 0.3)) == c["precomputed"], slow.asked
        (r,) = client.get(sel, timeout=2.0)
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-3"
        assert slow.asked.count(("median", 0.3)) == c["precomputed"], "frame 3's came from cache"
    finally:
        close()


@pytest.mark.parametrize("before", [True, False], ids=["query-before", "no-query-before"])
def test_while_a_new_frame_is_computed_ahead_its_queries_get_the_frame_before(path, before):
    # --stale-after: how long the frame before may answer (a loaded machine's wait included)
    flags = ["--stale-after", "30"] if before else ["--no-query-before"]
    svc, client, close = _serve(path, *flags)
    gate = threading.Event()
    try:
        sel = f"{keys.query_objects(ROBOT)}?method=median;shrink=0.3"
        (r,) = client.get(sel, timeout=5.0)
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-0"
        svc.pipeline = SlowPipeline(svc.pipeline, 0.0, only=("median", 0.3), gate=gate)
        _publish_frame(svc, 1)  # its computation ahead waits for the gate
        got: list = []
        asking = threading.Thread(target=lambda: got.extend(client.get(sel, timeout=30.0)))
        asking.start()
        if before:
            asking.join(scaled(10))
            assert not asking.is_alive(), "answered without waiting for the estimation"
            (r,) = got
            assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-0", "the frame before"
            assert counters(svc)["recompute_before"] == 1
        gate.set()
        asking.join(scaled(30))
        wait_for(lambda: counters(svc)["precomputed"] == 1, 10, "the computation ahead")
        if not before:
            (r,) = got
            assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-1", "waited for the newest"
            assert counters(svc)["recompute_before"] == 0
        settle(svc)
        (r,) = client.get(sel, timeout=5.0)
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-1"
    finally:
        gate.set()
        close()


def test_an_answer_for_the_frame_before_does_not_evict_this_frames():
    cache, older, newer = AnswerCache(), object(), object()
    p = {"method": "median", "shrink": 0.3}
    cache.advance(older)
    cache.advance(newer)
    cache.put(newer, p, ["new"])
    cache.put(older, p, ["old"])  # a slow recomputation for the frame before, finishing late
    assert cache.get(newer, p) == ["new"]
    assert cache.get(older, p) is None
    assert cache.get(newer, {**p, "max_age": 1.0}) is None  # depends on when it is asked
    cache.advance(older)
    assert cache.get(older, p) is None


def test_query_ahead_must_not_be_negative():
    args = build_parser().parse_args(["--robot", ROBOT, "--query-ahead", "-1"])
    with pytest.raises(ConfigError, match="--query-ahead"):
        check_arguments(args)


# ------------------------------------------------------------------- the query process


def test_the_query_process_answers_plain_and_filtered_queries_as_fusion_would():
    svc, client, close = _serve("process")
    try:
        _publish_frame(svc, 1, boxes=[[20, 20, 60, 60], [90, 40, 140, 100]], scores=[0.9, 0.4])
        key = keys.query_objects(ROBOT)
        qp = svc.query_process
        assert qp.zid and qp.zid != svc.rt.transport.zid
        for params in ("", "min_score=0.5", "max_age=0", "max_age=100", "format=json",
                       "min_score=0.5;format=json"):  # fmt: skip
            sel = f"{key}?{params}" if params else key
            (r,) = client.get(sel, timeout=5.0)
            assert r.error is None and r.replier == qp.zid, (params, r)
            p = parse_query_params(parse_parameters(params))
            ref_payload, ref_enc = query_answer(svc.latest, p, None, time.time_ns())
            json_fmt = p.get("format") == "json"
            assert r.encoding == ref_enc, params
            got = (decode_json if json_fmt else decode)(r.payload, ObjectDepthsMsg)
            ref = (decode_json if json_fmt else decode)(ref_payload, ObjectDepthsMsg)
            assert got == ref, params
            n = {"min_score=0.5": 1, "max_age=0": 0}.get(params.split(";")[0], 2)
            assert len(got.objects) == n and got.frame_id == "q-1", (params, got.objects)
        assert counters(svc)["queries"] >= 6
    finally:
        close()


def test_recomputing_queries_are_computed_by_fusion_once_and_answered_by_the_process():
    svc, client, close = _serve("process")
    try:
        slow = svc.pipeline = SlowPipeline(svc.pipeline, 0.2)
        sel = f"{keys.query_objects(ROBOT)}?method=median;shrink=0.3;min_score=0.5"
        replies = _ask_all(client, [sel] * 10)
        assert all(len(r) == 1 and r[0].error is None for r in replies), replies
        assert {r[0].replier for r in replies} == {svc.query_process.zid}
        msg = decode(replies[0][0].payload, ObjectDepthsMsg)
        assert (msg.method, msg.shrink) == ("median", 0.3)
        assert slow.asked == [("median", 0.3)], "ten queries, one estimation, in fusion"
        c = counters(svc)
        assert c["recompute_forwarded"] == 1, dict(c)
        assert c["recompute_joined"] + c["recompute_cached"] == 9, dict(c)
    finally:
        close()


def test_a_dead_query_process_is_restarted_and_serves_the_latest_again():
    svc, client, close = _serve("process")
    try:
        qp = svc.query_process
        old_pid, old_zid = qp.proc.pid, qp.zid
        assert svc.rt.info["query_process_pid"] == str(old_pid)
        os.kill(old_pid, signal.SIGKILL)
        wait_for(lambda: qp.ready.is_set() and qp.zid != old_zid, 20, "a new query process")
        assert svc.rt.counters["query_process_restarts"] == 1
        assert svc.rt.info["query_process_pid"] == str(qp.proc.pid) != str(old_pid)
        (r,) = client.get(keys.query_objects(ROBOT), timeout=5.0)
        assert r.error is None and r.replier == qp.zid, r
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-0", "the latest handed over again"
        _publish_frame(svc, 1)
        (r,) = client.get(keys.query_objects(ROBOT), timeout=5.0)
        assert decode(r.payload, ObjectDepthsMsg).frame_id == "q-1"
    finally:
        close()


def _gone(pid: int) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie nobody reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "kill-9"])
def test_fusion_stopped_or_killed_leaves_no_query_process(tmp_path, sig):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    client = Transport.open(make_config(connect=[ep], multicast_scouting=False))
    flags = ["--connect", ep, "--no-multicast-scouting", "--robot", ROBOT, "--status-period", "0.2"]
    fusion = Service("fusion", flags, tmp_path)
    try:
        statuses = Collector(client, keys.status(ROBOT, "fusion"), ServiceStatus)
        st = statuses.wait(
            lambda items: next((m for _, m in items if "query_process_pid" in m.info), None),
            30,
            "fusion's status naming its query process",
            logs=fusion.output,
        )
        child = int(st.info["query_process_pid"])
        assert not _gone(child)
        # The process answers (no objects yet: an error reply, but a reply, from the process).
        wait_for(lambda: client.get(keys.query_objects(ROBOT), timeout=0.5), 20, "an answer")
        os.kill(fusion.pid, sig)
        fusion.proc.wait(scaled(20))
        wait_for(lambda: _gone(child), 10, f"the query process {child} to end", fusion.output)
        assert client.get(keys.query_objects(ROBOT), timeout=0.5) == [], "nobody answers"
    finally:
        fusion.stop()
        client.close()
        router.close()


def test_a_fusion_that_only_listens_serves_its_queries_itself(tmp_path):
    """The query process listens nowhere and connects where fusion connects: a fusion with no
    connect endpoint, which clients reach at its own listener, answers them from its own
    session (and names no query process)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    flags = ["--listen", ep, "--no-multicast-scouting", "--robot", ROBOT, "--status-period", "0.2"]
    fusion = Service("fusion", flags, tmp_path)
    client = None
    try:
        running = lambda: "running for robot" in fusion.output()  # noqa: E731
        wait_for(running, 30, "fusion running", fusion.output)
        client = Transport.open(make_config(connect=[ep], multicast_scouting=False))
        replies = wait_for(
            lambda: client.get(keys.query_objects(ROBOT), timeout=0.5), 20, "an answer",
            fusion.output,
        )  # fmt: skip
        assert "no objects yet" in (replies[0].error or ""), replies
        statuses = Collector(client, keys.status(ROBOT, "fusion"), ServiceStatus)
        st = statuses.wait(lambda items: items[-1][1] if items else None, 20, "fusion's status")
        assert "query_process_pid" not in st.info, st.info
        assert "served by this process" in fusion.output()
    finally:
        if client is not None:
            client.close()
        fusion.stop()
