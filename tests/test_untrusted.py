"""The attacks of issue 11 against real service processes on loopback, each beating the number
measured there before the fix.

One pipeline (router, ingest on ``tests/data/e2e_scene.toml`` with LiDAR, the bundled detector,
fusion) serves every test; an attacker is the test's own Zenoh session, publishing where any
client on the network could. What was measured before (issue 11):

- 100,000 boxes in one Detections blocked fusion for 10.3 s; one 60 MB array for 13 s;
- a 498 KB PNG that decodes to 16000x16000 added 440 MB to fusion, a 4 MB JPEG bomb took the
  detector to 1.65 GB;
- re-published frame ids with fake depth made 944 of 968 objects wrong, and nothing counted it
  (now the first copy wins and the second is counted; the attacker wins only the frames whose
  own copy comes late or is lost: the access control of issue 11 item 2 decides who may publish
  frames at all);
- frames stamped a day ahead or an hour behind were published;
- a second queryable on ``query/objects`` made ``wastedepth query`` print forged objects, exit 0;
- a calibration published at 20 Hz by anyone dropped objects from 14 to 0.25 Hz;
- a flood of detections under the real detector's id cut objects from 14 to 1.4 Hz.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from factories import detections_message
from harness import Collector, Pipeline, scaled, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import encode
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    GroundTruth,
    ObjectDepthsMsg,
    ServiceStatus,
)

from wastedepth.transport import Transport, make_config

pytestmark = pytest.mark.timeout(240)
R = "atk"
DET = "det"
SCENE = Path(__file__).parent / "data" / "e2e_scene.toml"
W, H = 640, 480


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid``, MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u if u > 0 else 0.0


class Attack:
    """The running pipeline, with the attacker's session and what the client sees."""

    def __init__(self, p: Pipeline):
        self.p = p
        self.objects = Collector(p.client, keys.objects(R), ObjectDepthsMsg)
        self.truth = Collector(p.client, keys.sim_truth(R), GroundTruth)
        self.status = Collector(p.client, keys.status(R), ServiceStatus)
        self.frames = Collector(p.client, keys.camera_frame(R), CameraFrame)
        self.fusion = p.start("fusion", R)
        self.detector = p.start("detector", R, "--detector-id", DET, "--threads", "1")
        self.ingest = p.start(  # a client: see the duplicate frames' test
            "ingest", R, "--mode", "client", "--scenario", str(SCENE), "--camera-fps", "10"
        )

    def put(self, key: str, payload) -> None:
        """Publish as an attacker would, without dropping under congestion."""
        data = payload if isinstance(payload, bytes) else encode(payload)
        self.p.client.session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def fresh(self, since: float, until: float = float("inf")) -> list[ObjectDepthsMsg]:
        """The objects messages with objects, not stale, that came between the two times."""
        with self.objects.lock:
            got = [m for t, m in self.objects.items if since <= t <= until]
        return [m for m in got if m.objects and not m.stale]

    def rate(self, seconds: float) -> float:
        """Objects messages per second over the next ``seconds``."""
        t0 = time.monotonic()
        time.sleep(seconds)
        return len(self.fresh(t0)) / seconds

    def rejected(self, instance: str, since: float) -> dict:
        last = [s for s in self.status.since(since) if s.instance == instance]
        return last[-1].rejected if last else {}

    def wait_rejected(self, instance: str, reason: str, n: int, since: float) -> dict:
        return wait_for(
            lambda: (r := self.rejected(instance, since)).get(reason, 0) >= n and r,
            30,
            f"{n} {reason} rejections counted by {instance}",
            self.p.logs,
        )

    def max_gap(self, t0: float, t1: float) -> float:
        """The longest time without fresh objects between ``t0`` and ``t1`` (monotonic s)."""
        with self.objects.lock:
            ts = [t for t, m in self.objects.items if t0 <= t <= t1 and m.objects]
        edges = [t0, *ts, t1]
        return max(b - a for a, b in zip(edges, edges[1:], strict=False))

    def errors(self, msgs: list[ObjectDepthsMsg]) -> list[float]:
        """|depth - truth| of each object matched (IoU >= 0.5) to the simulator's truth."""
        truth = {t.frame_id: t for t in self.truth.snapshot()}
        out = []
        for m in msgs:
            t = truth.get(m.frame_id)
            for o in m.objects if t is not None else ():
                best = max(t.objects, key=lambda g: _iou(o.box, g.box), default=None)
                if best is not None and _iou(o.box, best.box) >= 0.5 and o.depth_m is not None:
                    out.append(abs(o.depth_m - best.depth_m))
        return out


@pytest.fixture(scope="module")
def atk(tmp_path_factory):
    p = Pipeline(tmp_path_factory.mktemp("untrusted"), query_process=True)
    try:
        a = Attack(p)
        wait_for(lambda: a.fresh(0), 90, "objects", p.logs)
        yield a
        assert all(s.alive() for s in p.services), p.logs()
    finally:
        codes = p.close()
    assert all(c == 0 for c in codes.values()), codes


@pytest.fixture(scope="module")
def calm(atk) -> tuple[float, float]:
    """A window of 3 s (monotonic start, end) with no attack: the baseline of the attack tests
    (the longest gap between objects, the share of objects off by 0.2 m anyway)."""
    t0 = time.monotonic()
    time.sleep(3.0)
    return t0, time.monotonic()


def _detections(frame_id: str, stamp_ns: int, n_boxes: int) -> bytes:
    rng = np.random.default_rng(n_boxes)
    xy = rng.uniform(0, 400, (n_boxes, 2))
    boxes = np.hstack([xy, xy + 40]).astype(np.float32)
    return encode(detections_message(frame_id, stamp_ns, boxes, robot=R, detector_id=DET))


def test_oversized_detections_and_arrays_are_refused_before_their_cost(atk, calm):
    base_gap = atk.max_gap(*calm)  # the longest gap between objects on this machine as it is
    t0 = time.monotonic()
    frame = wait_for(lambda: atk.frames.since(t0), 10, "a camera frame")[-1]
    huge = _detections(frame.frame_id, frame.stamp_ns, 100_000)  # 1.6 MB, was 10.3 s of fusion
    for _ in range(3):
        atk.put(keys.detections(R, DET), huge)
    # Over the payload limit (16 MiB) but under the links' message limit (33 MiB, which drops a
    # bigger one in the router: test_memory_limits): fusion refuses it unread.
    atk.put(keys.lidar_scan(R), b"\xc6" + struct.pack(">I", 24 * 2**20) + bytes(24 * 2**20))
    # Within the payload limit: a msgpack array of 15 M small integers (one object each).
    atk.put(keys.camera_frame(R), b"\xdd" + struct.pack(">I", 15 * 2**20) + bytes(15 * 2**20))
    t1 = time.monotonic()
    r = atk.wait_rejected("fusion", "limit", 4, t0)
    r = atk.wait_rejected("fusion", "too_large", 1, t0)
    time.sleep(1.0)
    gap = atk.max_gap(t0, time.monotonic())
    print(f"oversized: longest gap in objects {gap:.2f} s ({base_gap:.2f} s before); rejected {r}")
    # 2 s on an idle machine, stretched by the load like every wait (the stalls measured before
    # the fix were fusion's CPU time, stretched alike).
    limit = max(scaled(2.0), 3 * base_gap)
    assert gap < limit, f"objects stopped for {gap:.1f} s (was 10.3 and 13 s), limit {limit:.1f}"
    assert r["limit"] >= 4 and r["too_large"] >= 1, r
    wait_for(lambda: atk.fresh(t1), 10, "objects after the attack", atk.p.logs)


def _png_bomb() -> bytes:
    """A 16-bit grey PNG whose header says 16000x16000 (512 MB decoded), a few hundred bytes."""
    ihdr = struct.pack(">IIBBBBB", 16000, 16000, 16, 0, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))  # noqa: E731
    body = zlib.compress(bytes(32001 * 64), 9)  # the first rows; a decoder allocates them all
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def _jpeg_bomb() -> bytes:
    """A real 640x480 JPEG whose frame header is rewritten to say 16000x16000 (768 MB)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.zeros((H, W, 3), np.uint8))
    b = bytearray(buf.tobytes())
    sof = b.index(b"\xff\xc0")
    b[sof + 5 : sof + 9] = struct.pack(">HH", 16000, 16000)
    return bytes(b)


def test_image_bombs_are_refused_before_decoding(atk):
    t0 = time.monotonic()
    fusion0, det0 = rss_mb(atk.fusion.pid), rss_mb(atk.detector.pid)
    now = time.time_ns()
    for i in range(5):
        stamp = now + i
        png = Image(encoding="png", width=W, height=H, data=_png_bomb())
        frame = CameraFrame(
            robot=R, frame_id=f"bomb-{i}", seq=i, stamp_ns=stamp, depth=png, published_ns=0
        )
        atk.put(keys.camera_frame(R), frame)
        atk.put(keys.detections(R, DET), _detections(f"bomb-{i}", stamp, 1))
        jpg = Image(encoding="jpeg", width=W, height=H, data=_jpeg_bomb())
        atk.put(keys.camera_rgb(R), frame.model_copy(update={"depth": None, "rgb": jpg}))
        time.sleep(0.15)  # latest frame wins at the detector: give each bomb its turn
    # Announcing the bomb's size instead is over the pixel limit.
    big = Image.model_construct(encoding="png", width=16000, height=16000, data=_png_bomb())
    atk.put(keys.camera_frame(R), CameraFrame.model_construct(**{**frame.__dict__, "depth": big}))
    atk.wait_rejected("fusion", "image", 5, t0)
    atk.wait_rejected("fusion", "limit", 1, t0)
    atk.wait_rejected(f"detector-{DET}", "image", 1, t0)
    grew = rss_mb(atk.fusion.pid) - fusion0, rss_mb(atk.detector.pid) - det0
    print(f"bombs: RSS growth fusion {grew[0]:.1f} MB, detector {grew[1]:.1f} MB")
    assert grew[0] < 50 and grew[1] < 50, f"RSS grew by {grew} MB (was 440 MB and 1.65 GB)"
    assert not [m for m in atk.objects.since(t0) if m.frame_id.startswith("bomb-")]


def test_duplicate_frame_ids_with_fake_depth_change_no_object(atk, calm):
    """The attacker re-publishes every frame it sees under the same id with a flat 0.4 m depth.

    The first copy of a frame id wins and the second is counted. Which comes first is a race the
    attacker wins where the camera's own frame is late or lost: taken after the copy by a
    starved fusion over two links, or dropped by a congested link (frames go latest-wins). Here
    ingest and the attacker are clients of the router, so that both copies of a frame reach
    fusion over one link, in the order the router got them: the attacker's comes second or, where
    the camera's was dropped, alone. Its copies go reliably, so each is refused (counted) or
    alone, and the test counts instead of bounding the race (which depends on the load): the
    frames whose objects the fake depth moved are no more than the copies not refused, and most
    copies are refused (before issue 11 none was, and the last copy won: 944 of 968 objects
    were wrong).
    """
    fake = Image.depth(np.full((H, W), 400, np.uint16))
    rogue = Transport.open(
        make_config(connect=[atk.p.endpoint], mode="client", multicast_scouting=False)
    )
    reliably = zenoh.CongestionControl.BLOCK
    stop = threading.Event()
    sent, done = [0], set()

    def on_frame(sample):
        if stop.is_set():
            return
        msg = CameraFrame.model_validate(msgpack.unpackb(sample.payload.to_bytes()))
        if msg.frame_id in done:  # our own copy, coming back
            return
        done.add(msg.frame_id)
        copy = encode(msg.model_copy(update={"depth": fake}))
        rogue.session.put(keys.camera_frame(R), copy, congestion_control=reliably)
        sent[0] += 1

    def fooled(msgs: list[ObjectDepthsMsg]) -> set[str]:
        """The frames of ``msgs`` with an object more than 0.2 m off its true depth."""
        return {m.frame_id for m in msgs if any(e > 0.2 for e in atk.errors([m]))}

    refused0 = atk.rejected("fusion", 0).get("duplicate_frame", 0)
    try:
        sub = rogue.session.declare_subscriber(keys.camera_frame(R), on_frame)
        try:
            t0 = time.monotonic()  # until 25 frames are copied and 40 objects can be told right
            wait_for(
                lambda: sent[0] >= 25 and len(atk.errors(atk.fresh(t0))) >= 40,
                20,
                "25 copied frames and 40 objects of them",
                atk.p.logs,
                period=0.2,
            )
        finally:
            stop.set()
            sub.undeclare()
        atk.wait_rejected("fusion", "duplicate_frame", refused0 + sent[0] // 2, t0)
        # Then a status published 2 s later, when the copies still on their way have come.
        t1 = time.monotonic() + 2.0
        wait_for(lambda: atk.rejected("fusion", t1), 20, "a fusion status 2 s later", atk.p.logs)
    finally:
        rogue.close()
    refused = atk.rejected("fusion", t1).get("duplicate_frame", 0) - refused0
    copied = [m for m in atk.fresh(t0) if m.frame_id in done]
    calm_msgs = atk.fresh(*calm)
    wrong, wrong0 = fooled(copied), fooled(calm_msgs)
    print(f"duplicates: {sent[0]} sent, {refused} refused, {len(wrong)} of {len(copied)} frames "
          f"wrong ({len(wrong0)} of {len(calm_msgs)} before)")  # fmt: skip
    assert len(copied) >= 10 and len(calm_msgs) >= 5, (len(copied), len(calm_msgs))
    assert sent[0] >= 20 and refused >= sent[0] / 2, (sent, refused)
    alone = sent[0] - refused  # the camera's copy was dropped on the way
    allowed = alone + math.ceil(len(wrong0) / len(calm_msgs) * len(copied))
    assert len(wrong) <= allowed, f"{len(wrong)} frames wrong, {alone} copies not refused"


def test_frames_stamped_a_day_ahead_or_an_hour_behind_are_never_published(atk):
    t0 = time.monotonic()
    now = time.time_ns()
    depth = Image.depth(np.full((H, W), 1500, np.uint16))
    for i, stamp in enumerate((now + 86_400 * 10**9, now - 3_600 * 10**9)):
        fid = f"skew-{i}"
        atk.put(
            keys.camera_frame(R),
            CameraFrame(robot=R, frame_id=fid, seq=0, stamp_ns=stamp, depth=depth, published_ns=0),
        )
        atk.put(keys.detections(R, DET), _detections(fid, stamp, 2))
    r = atk.wait_rejected("fusion", "stamp_skew", 4, t0)
    time.sleep(1.0)
    assert not [m for m in atk.objects.since(t0) if m.frame_id.startswith("skew-")]
    latest = atk.p.client.get(keys.query_objects(R), timeout=3.0)
    assert [
        ObjectDepthsMsg.model_validate(msgpack.unpackb(x.payload)).frame_id[:5] for x in latest
    ] != ["skew-"]
    assert r["stamp_skew"] >= 4, r


def _status_of(atk: Attack, instance: str, since: float, field: str) -> dict:
    last = [s for s in atk.status.since(since) if s.instance == instance]
    return getattr(last[-1], field) if last else {}


def _next_frames(atk: Attack, since: float, seen: set) -> list[CameraFrame]:
    """The camera frames come after ``since`` (monotonic s) that are not in ``seen`` (frame
    ids), waited for until there is one; they join ``seen``."""
    got = atk.frames.wait(
        lambda items: [m for t, m in items if t >= since and m.frame_id not in seen],
        5,
        "a new camera frame",
        atk.p.logs,
    )
    seen.update(m.frame_id for m in got)
    return got


def test_a_1000_box_message_does_not_stall_fusion(atk, calm):
    """Issue 24: one message of 1000 boxes (the schema's limit) held fusion for over 4 min and
    grew it by 1 GB, 50 boxes for 13 s: the occlusion step read every pair of boxes. Now the
    best --max-boxes (100, and 4 images' pixels) are fused, the rest counted, and the step's
    work is bounded."""
    base_gap = atk.max_gap(*calm)
    rng = np.random.default_rng(24)
    t0 = time.monotonic()
    seen: set[str] = set()
    attacked = set()
    for _ in range(6):
        frame = _next_frames(atk, t0, seen)[-1]
        attacked.add(frame.frame_id)
        # Large boxes all over the image (most overlap most), random scores, under the
        # detector's id on the newest frames, ahead of the detector's own (it infers first).
        xy = rng.uniform(0, [W - 80, H - 80], (1000, 2))
        boxes = np.hstack([xy, np.minimum(xy + rng.uniform(40, 400, (1000, 2)), [W, H])])
        det = detections_message(frame.frame_id, frame.stamp_ns, boxes, robot=R, detector_id=DET)
        det = det.model_copy(
            update={"scores": det.scores.from_numpy(rng.uniform(0, 1, 1000).astype(np.float32))}
        )
        atk.put(keys.detections(R, DET), det)
    capped = wait_for(
        lambda: (
            _status_of(atk, "fusion", t0, "counters").get("boxes_capped", 0) >= 900
            and _status_of(atk, "fusion", t0, "counters")["boxes_capped"]
        ),
        30,
        "a 1000-box message fused (boxes_capped counted)",
        atk.p.logs,
    )
    t1 = time.monotonic()
    atk.objects.wait(
        lambda items: len([m for t, m in items if t > t1 and m.objects and not m.stale]) >= 5,
        10,
        "fresh objects after the attack",
        atk.p.logs,
    )
    gap = atk.max_gap(t0, time.monotonic())
    # The attacker's messages that were fused: their objects are the best boxes, ids skipping.
    big = [
        m
        for m in atk.objects.since(t0)
        if m.frame_id in attacked and m.objects and max(o.id for o in m.objects) >= len(m.objects)
    ]
    est_ms = [round(m.latency.estimate_ms) for m in big]
    print(f"1000 boxes: gap {gap:.2f} s ({base_gap:.2f} before), {capped} capped, {est_ms} ms")
    limit = max(scaled(1.0), 3 * base_gap)
    assert gap < limit, f"objects stopped for {gap:.1f} s (was minutes), limit {limit:.1f}"
    assert big and all(0 <= o.id < 1000 for o in big[0].objects), "the capped message published"
    assert all(len(m.objects) <= 100 for m in big), [len(m.objects) for m in big]


def test_a_nan_box_flood_does_not_black_out_objects(atk, calm):
    """Issue 24: a detection with a NaN box took its frame before it was found invalid, so the
    detector's own detections of that frame were refused as duplicate_detection (225 bad
    messages in 15 s: no objects for 14.6 s). Each new frame gets NaN-box detections under the
    detector's id and under another id, ahead of the detector's: all are refused as invalid
    before they claim anything, and objects keep coming."""
    base_gap = atk.max_gap(*calm)
    before = len(atk.fresh(*calm)) / (calm[1] - calm[0])
    t0 = time.monotonic()
    dup0 = _status_of(atk, "fusion", calm[0], "rejected").get("duplicate_detection", 0)
    nan = np.array([[10, 10, np.nan, 50], [100, 100, 200, np.inf]], np.float32)
    sent, seen = 0, set()
    deadline = t0 + 1.0
    while time.monotonic() < deadline:
        for f in _next_frames(atk, t0, seen):
            for det_id in (DET, "evil"):
                msg = detections_message(f.frame_id, f.stamp_ns, nan, robot=R, detector_id=det_id)
                atk.put(keys.detections(R, det_id), msg)
                sent += 1
    t1 = time.monotonic()
    during = len(atk.fresh(t0, t1)) / (t1 - t0)
    gap = atk.max_gap(t0, t1)
    # What fusion counted by then: its first status after the flood.
    st = atk.status.wait(
        lambda items: [m for t, m in items if t > t1 + 0.3 and m.instance == "fusion"],
        10,
        "fusion's status after the flood",
        atk.p.logs,
    )[-1]
    dup = st.rejected.get("duplicate_detection", 0) - dup0
    print(
        f"NaN flood: {sent} sent, {before:.1f} -> {during:.1f} objects/s, longest gap {gap:.2f} s"
    )
    assert sent >= 10, sent
    assert dup <= 2, f"{dup} real detections refused as duplicates (the bad ones took frames)"
    assert during >= 0.5 * before, f"{during:.1f} objects/s under the flood, {before:.1f} before"
    assert gap < max(scaled(1.0), 3 * base_gap), f"objects stopped for {gap:.1f} s (was 14.6)"
    atk.wait_rejected("fusion", "invalid", sent, t0)  # each refused, before its frame


def test_a_forged_second_queryable_is_warned_about(atk):
    forged = atk.p.client.session.declare_queryable(
        keys.query_objects(R),
        lambda q: q.reply(keys.query_objects(R), b"{}"),
    )
    try:  # until the router routes queries to both (a fresh session sees two answerers)
        probe = Transport.open(make_config(connect=[atk.p.endpoint], multicast_scouting=False))
        with probe:
            wait_for(
                lambda: (
                    len({r.replier for r in probe.get(keys.query_objects(R), timeout=1.0)}) == 2
                ),
                20,
                "the forged queryable routed",
            )
        out = subprocess.run(
            [sys.executable, "-m", "wastedepth", "query", "--connect", atk.p.endpoint,
             "--robot", R, "--json", "--timeout", "3"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        forged.undeclare()
    assert out.returncode == 1, (out.returncode, out.stderr)
    assert "2 different instances answer for robot atk" in out.stderr, out.stderr


def test_a_calibration_flood_changes_nothing(atk):
    (reply,) = atk.p.client.get(keys.camera_calibration(R), timeout=3.0)
    real = CameraCalibration.model_validate(msgpack.unpackb(reply.payload))
    K = [row[:] for row in real.K]
    K[0][0] *= 2  # a wrong focal length: every LiDAR point lands elsewhere
    wrong = real.model_copy(update={"K": K})
    # The attacker also answers calibration queries, with the wrong one.
    forged = atk.p.client.session.declare_queryable(
        keys.camera_calibration(R),
        lambda q: q.reply(keys.camera_calibration(R), encode(wrong)),
    )
    before = atk.rate(3.0)
    t0 = time.monotonic()
    stop = threading.Event()

    def flood():
        i = 0
        while not stop.is_set():
            i += 1
            atk.put(
                keys.camera_calibration(R),
                wrong.model_copy(update={"stamp_ns": time.time_ns() + i}),
            )
            stop.wait(0.05)  # 20 Hz

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    try:
        during = atk.rate(4.0)
    finally:
        stop.set()
        th.join()
        forged.undeclare()
    r = atk.wait_rejected("fusion", "calibration_unverified", 1, t0)
    status = [s for s in atk.status.since(t0) if s.instance == "fusion"][-1]
    print(f"calibration flood: {before:.1f} -> {during:.1f} objects/s, rejected {r}")
    assert during >= 0.7 * before, (
        f"{during:.1f} objects/s under the flood, {before:.1f} before (was 14 -> 0.25)"
    )
    assert status.counters.get("calibrations") == 1, status.counters
    errs = np.asarray(atk.errors(atk.fresh(t0)))
    assert errs.size and np.median(errs) < 0.05, np.median(errs)
    assert r["calibration_unverified"] >= 1


def test_a_detection_flood_under_the_real_id_does_not_cut_objects(atk):
    before = atk.rate(3.0)
    t0 = time.monotonic()
    stop = threading.Event()
    sent = [0]

    def flood():
        rng = np.random.default_rng(1)
        while not stop.is_set():
            now = time.time_ns()
            for _ in range(20):  # made-up frame ids, stamps now: would wait for their frames
                fid = f"flood-{rng.integers(1 << 40)}"
                atk.put(keys.detections(R, DET), _detections(fid, now, 3))
                sent[0] += 1
            stop.wait(0.02)

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    try:
        during = atk.rate(5.0)
    finally:
        stop.set()
        th.join()
    print(f"detection flood: {sent[0]} sent, {before:.1f} -> {during:.1f} objects/s")
    assert sent[0] >= 1000, sent
    assert during >= 0.7 * before, (
        f"{during:.1f} objects/s under a flood of {sent[0]}, {before:.1f} before (was 14 -> 1.4)"
    )
    assert not [m for m in atk.objects.since(t0) if m.frame_id.startswith("flood-")]


def _cli(*args: str, pipe: str = "", timeout: float = 60) -> subprocess.CompletedProcess:
    """``python -m wastedepth ARGS`` (``| PIPE`` when given), its status that of wastedepth."""
    cmd = " ".join([sys.executable, "-m", "wastedepth", *args])
    return subprocess.run(
        ["bash", "-o", "pipefail", "-c", f"{cmd} | {pipe}" if pipe else cmd],
        capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def test_clients_tell_an_unreachable_router_from_a_missing_fusion(atk):
    from harness import free_port

    nowhere = f"tcp/127.0.0.1:{free_port()}"
    for cmd in (("query", "--timeout", "1"), ("status", "--wait", "0.5")):
        out = _cli(*cmd, "--connect", nowhere)
        assert out.returncode == 1 and f"router not reachable at {nowhere}" in out.stderr, out
    out = _cli("query", "--connect", atk.p.endpoint, "--robot", "nobody", "--timeout", "1")
    assert out.returncode == 1 and "no fusion answered" in out.stderr, out
    assert "not reachable" not in out.stderr


@pytest.mark.parametrize(
    "cmd",
    [("query", "--robot", R, "--watch", "0.1", "--json"), ("status", "--json", "--wait", "1.5")],
)
def test_clients_end_quietly_when_their_reader_goes(atk, cmd):
    out = _cli(*cmd, "--connect", atk.p.endpoint, pipe="head -1")
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr and "BrokenPipe" not in out.stderr, out.stderr
    assert out.stdout.count("\n") == 1 and out.stdout.startswith("{"), out.stdout


def test_query_json_says_one_line_for_a_reply_it_cannot_decode(atk):
    """Issue 24: ``query --json`` crashed with a UnicodeDecodeError traceback on a reply that
    is not UTF-8; now it is one line naming the byte, as the table's bad replies are, exit 1."""
    from harness import cli

    robot = "forged"  # a robot no fusion serves: the forged queryable is its only answerer
    forged = atk.p.client.session.declare_queryable(
        keys.query_objects(robot), lambda q: q.reply(keys.query_objects(robot), b"\xff\xfe{}")
    )
    try:
        out = cli("query", "--connect", atk.p.endpoint, "--robot", robot, "--json")
    finally:
        forged.undeclare()
    assert out.returncode == 1 and out.stdout == "", out
    assert out.stderr.strip().splitlines() == [
        f"{keys.query_objects(robot)}: bad reply: msgpack: not UTF-8 JSON: byte 0xff at offset 0 "
        "of 4"
    ], out.stderr
