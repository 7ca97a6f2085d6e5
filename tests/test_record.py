"""Record 5 s of ``wastedepth up``, then replay the recording through fresh detector + fusion.

All real: ``wastedepth up`` (router, simulator ingest, bundled detector, fusion) and ``wastedepth
record`` as subprocesses on a free loopback port; the replay service, a detector and fusion as
processes on another router, as robot ``rp`` (the recorded robot is ``r1``), so that the objects
the replay yields are recomputed, not the recorded ones. Every wait is on an event.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from harness import Pipeline, free_port, interrupt, wait_for
from mcap.reader import make_reader
from test_record_files import ROBOT, _kitti, _messages, validate_view
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode, decode_any, encode
from wastedepth.schemas.export import OUT as SCHEMA_DIR
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    DetectionsMsg,
    LidarScanMsg,
    ObjectDepthsMsg,
    ServiceStatus,
)

from wastedepth.recording.mcap_file import RecordingWriter, open_recording
from wastedepth.transport import Rejects

pytestmark = pytest.mark.timeout(300)

RECORD_S = 3
SENSOR_KEYS = {
    keys.camera_frame("r1"): "CameraFrame",
    keys.camera_rgb("r1"): "CameraFrame",
    keys.camera_calibration("r1"): "CameraCalibration",
    keys.lidar_scan("r1"): "LidarScan",
    keys.sim_truth("r1"): "GroundTruth",
}
ANSWER_KEYS = {
    keys.detections("r1", "wastedet"): "Detections",
    keys.objects("r1"): "ObjectDepths",
}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """(path, the recorder's stdout) of RECORD_S seconds of ``wastedepth up --view``."""
    tmp = tmp_path_factory.mktemp("record")
    port = free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    up_log = tmp / "up.out"
    with open(up_log, "wb") as f:
        up = subprocess.Popen(
            [
                sys.executable, "-m", "wastedepth", "up", "--no-tty", "--period", "0.5",
                "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(tmp),
                "--detector-args", "--threads 1",
                "--no-standby",  # spares are test_supervise's; here they would only take CPU
            ],
            stdout=f, stderr=subprocess.STDOUT, env=env,
        )  # fmt: skip
    out = tmp / "run.mcap"
    try:
        wait_for(lambda: "depth m" in up_log.read_text(), 120, "objects from wastedepth up",
                 up_log.read_text)  # fmt: skip
        rec = subprocess.run(
            [
                sys.executable, "-m", "wastedepth", "record", str(out), "--view",
                "--duration", str(RECORD_S), "--connect", f"tcp/127.0.0.1:{port}",
            ],
            capture_output=True, text=True, timeout=120, env=env,
        )  # fmt: skip
        assert rec.returncode == 0, rec.stdout + rec.stderr
    finally:
        interrupt(up)
    return out, rec.stdout


def _summary_counts(stdout: str) -> dict[str, int]:
    """Messages per key from the recorder's printed summary."""
    counts = {}
    for line in stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith("wastedepth/") and parts[1].isdigit():
            counts[parts[0]] = int(parts[1])
    return counts


def _read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        msgs = [(s, c, m) for s, c, m in reader.iter_messages()]
    return summary, msgs


def test_recording_is_a_finished_mcap_of_every_key(recording):
    path, stdout = recording
    summary, msgs = _read_all(path)
    assert summary is not None and summary.statistics.message_count == len(msgs)
    wire = {c.topic: c for c in summary.channels.values() if c.message_encoding == "msgpack"}
    for key, kind in {**SENSOR_KEYS, **ANSWER_KEYS}.items():
        schema = summary.schemas[wire[key].schema_id]
        assert (schema.name, schema.encoding) == (f"wastedepth.{kind}", "jsonschema")
        assert schema.data.decode() == (SCHEMA_DIR / f"{kind}.json").read_text()
    assert {k for k in wire if "/status/" in k} >= {keys.status("r1", "ingest")}
    # What the recorder printed is what the file holds, per key.
    counts = {
        c.topic: summary.statistics.channel_message_counts[cid]
        for cid, c in summary.channels.items()
    }
    assert _summary_counts(stdout) == counts, stdout
    frames, scans = counts[keys.camera_rgb("r1")], counts[keys.lidar_scan("r1")]
    assert frames >= 3 * RECORD_S and scans >= 2 * RECORD_S, counts  # 15 FPS, 10 Hz nominal
    # Every payload is a valid message as it was sent; publish time = its stamp.
    log_times = []
    for _schema, channel, m in msgs:
        if channel.message_encoding != "msgpack":
            continue
        msg = decode_any(m.data)
        assert m.publish_time == msg.stamp_ns and msg.robot in ("r1",)
        log_times.append(m.log_time)
    assert log_times == sorted(log_times)
    assert (log_times[-1] - log_times[0]) / 1e9 <= RECORD_S + 1


def test_view_channels_validate_against_foxglove_schemas(recording):
    path, _ = recording
    summary, msgs = _read_all(path)
    by_topic: dict[str, list] = {}
    for schema, channel, m in msgs:
        if channel.message_encoding == "json":
            body = json.loads(m.data)
            validate_view(schema.name, body)
            by_topic.setdefault(channel.topic, []).append((schema.name, body))
    names = {t: {n for n, _ in v} for t, v in by_topic.items()}
    assert names == {
        "wastedepth/r1/view/camera": {"foxglove.CompressedImage"},
        "wastedepth/r1/view/annotations": {"foxglove.ImageAnnotations"},
        "wastedepth/r1/view/lidar": {"foxglove.PointCloud"},
        "wastedepth/r1/view/tf": {"foxglove.FrameTransform"},
        "wastedepth/r1/view/scene": {"foxglove.SceneUpdate"},
    }
    counts = {
        c.topic: summary.statistics.channel_message_counts[cid]
        for cid, c in summary.channels.items()
    }
    assert counts["wastedepth/r1/view/camera"] == counts[keys.camera_rgb("r1")]
    assert counts["wastedepth/r1/view/lidar"] == counts[keys.lidar_scan("r1")]
    assert counts["wastedepth/r1/view/tf"] == counts[keys.camera_calibration("r1")]
    objects = [decode(m.data, ObjectDepthsMsg) for _, c, m in msgs if c.topic == keys.objects("r1")]
    fresh = [o for o in objects if not o.stale]
    anns = [b for _, b in by_topic["wastedepth/r1/view/annotations"]]
    assert len(anns) == len(fresh)
    for o, a in zip(fresh, anns, strict=True):
        assert len(a["points"]) == len(a["texts"]) == len(o.objects)
        for obj, text in zip(o.objects, a["texts"], strict=True):
            want = "no depth" if obj.depth_m is None else f"{obj.depth_m:.2f} m"
            assert text["text"].startswith(obj.class_name) and text["text"].endswith(want)
    # Each annotation pairs with an image of the same timestamp (Foxglove's image panel) when
    # its frame is in the recording: frames from before the start, or dropped by a recorder
    # that fell behind (counted), have objects but no image.
    stamps = {json.dumps(b["timestamp"]) for _, b in by_topic["wastedepth/r1/view/camera"]}
    recorded = {
        decode(m.data, CameraFrame).stamp_ns for _, c, m in msgs if c.topic == keys.camera_rgb("r1")
    }
    drawn = [a for a in anns if a["points"]]
    of_recorded = [
        t
        for t in (a["points"][0]["timestamp"] for a in drawn)
        if t["sec"] * 10**9 + t["nsec"] in recorded
    ]
    assert len(of_recorded) >= len(drawn) // 2 > 0
    assert all(json.dumps(t) in stamps for t in of_recorded)


class _Seen:
    """What arrives on the replayed robot's keys: frame metadata, scans, detections, objects."""

    def __init__(self, t, robot: str):
        self.lock = threading.Lock()
        self.frames, self.scans, self.dets, self.objects, self.status = [], [], [], [], {}
        self.rejects = Rejects()
        t.subscribe(keys.camera_rgb(robot), CameraFrame, self._frame, self.rejects)
        t.subscribe(keys.lidar_scan(robot), LidarScanMsg, self._scan, self.rejects)
        t.subscribe(keys.detections(robot), DetectionsMsg, self._add(self.dets), self.rejects)
        t.subscribe(keys.objects(robot), ObjectDepthsMsg, self._add(self.objects), self.rejects)
        t.subscribe(keys.status(robot), ServiceStatus, self._status, self.rejects)

    def _frame(self, key, m):
        with self.lock:
            self.frames.append((time.monotonic(), key, m.robot, m.frame_id, m.stamp_ns))

    def _scan(self, key, m):
        with self.lock:
            self.scans.append((m.seq, m.stamp_ns))

    def _add(self, items):
        def add(key, m):
            with self.lock:
                items.append(m)

        return add

    def _status(self, key, m):
        with self.lock:
            self.status[m.instance] = m

    def running(self, instance: str) -> bool:
        with self.lock:
            s = self.status.get(instance)
        return s is not None and s.state == "running"


def _recorded(path, kind, key):
    return [decode(r.payload, kind) for r in open_recording(path).messages() if r.key == key]


def test_replay_recomputes_the_same_objects_frame_for_frame(recording, tmp_path):
    path, _ = recording
    rec_frames = _recorded(path, CameraFrame, keys.camera_rgb("r1"))
    rec_scans = _recorded(path, LidarScanMsg, keys.lidar_scan("r1"))
    rec_objects = {
        o.frame_id: o for o in _recorded(path, ObjectDepthsMsg, keys.objects("r1")) if not o.stale
    }
    p = Pipeline(tmp_path)
    seen = _Seen(p.client, "rp")
    try:
        p.start("detector", "rp", "--threads", "1")
        p.start("fusion", "rp")
        wait_for(lambda: seen.running("fusion") and seen.running("detector-wastedet"), 90,
                 "detector and fusion running", p.logs)  # fmt: skip
        replay = p.start("replay", "rp", "--bag", str(path))
        assert replay.proc.wait(120) == 0, p.logs()
        # The detector always takes the newest frame (latest wins), so the last ones replayed
        # are detected; fusion answers detections in frame order: their objects come last.
        n_rgb = len(rec_frames)
        tail = {f.frame_id for f in rec_frames[-3:]}
        wait_for(lambda: any(o.frame_id in tail for o in list(seen.objects)), 90,
                 f"objects of one of the last frames {sorted(tail)}", p.logs)  # fmt: skip
    finally:
        p.close()

    # Every frame was replayed as robot rp, in recorded order, at recorded timing, with its
    # recorded frame id and its stamp moved by one constant onto the host clock.
    with seen.lock:
        frames, scans = list(seen.frames), list(seen.scans)
    assert {(k, r) for _, k, r, _, _ in frames} == {(keys.camera_rgb("rp"), "rp")}
    ids = [f for _, _, _, f, _ in frames]
    order = {f.frame_id: i for i, f in enumerate(rec_frames)}
    assert [order[f] for f in ids] == sorted(order[f] for f in ids), "replayed out of order"
    assert len(set(ids)) == len(ids) >= 0.9 * n_rgb, (len(ids), n_rgb)
    rec_stamp = {f.frame_id: f.stamp_ns for f in rec_frames}
    shifts = {s - rec_stamp[f] for _, _, _, f, s in frames}
    scan_shifts = {s - dict((r.seq, r.stamp_ns) for r in rec_scans)[q] for q, s in scans}
    assert len(shifts) == 1 and scan_shifts == shifts, (shifts, scan_shifts)
    sent = {f.frame_id: f.published_ns for f in rec_frames}
    rec_span_s = (sent[ids[-1]] - sent[ids[0]]) / 1e9
    assert frames[-1][0] - frames[0][0] >= 0.9 * rec_span_s, "replayed faster than recorded"

    # The same objects, frame for frame: same frame ids, boxes, classes and scores from the
    # detector on the same pixels; equal depths wherever fusion paired the frame with the same
    # LiDAR scan as in the recorded run (which scan is nearest "in time" may differ by one when
    # a scan arrived late in one run and fusion did not wait for it).
    new = {o.frame_id: o for o in seen.objects if not o.stale}
    common = sorted(set(new) & set(rec_objects), key=lambda f: rec_objects[f].seq)
    assert set(new) <= set(rec_stamp), "objects for a frame that was never replayed"
    assert len(common) >= max(5, 0.3 * min(len(new), len(rec_objects))), (len(new), len(common))
    same_scan = [f for f in common if new[f].lidar_seq == rec_objects[f].lidar_seq]
    assert len(same_scan) >= max(5, 0.6 * len(common)), (len(same_scan), len(common))
    for f in common:
        a, b = rec_objects[f], new[f]
        assert (b.robot, b.seq, b.detector_id, b.model_id, b.method, b.camera_depth) == (
            "rp",
            a.seq,
            a.detector_id,
            a.model_id,
            a.method,
            a.camera_depth,
        )
        assert [(o.box, o.class_name, o.score) for o in b.objects] == [
            (o.box, o.class_name, o.score) for o in a.objects
        ], f
    for f in same_scan:
        a, b = rec_objects[f], new[f]
        assert b.lidar_offset_ms == pytest.approx(a.lidar_offset_ms, abs=1e-6)
        # Each frame's estimate, exactly; not the tracks (track_id, track): those carry every
        # frame fusion saw before, and the live fusion and the replay's saw different ones.
        per_frame = lambda m: [o.model_dump(exclude={"track_id", "track"}) for o in m.objects]  # noqa: E731
        assert per_frame(b) == per_frame(a), f


def test_replay_loops_as_another_robot_without_repeating_ids(tmp_path, shared_data):
    path = tmp_path / "small.mcap"
    with open(path, "wb") as f:
        w = RecordingWriter(f, robot=ROBOT)
        for key, msg, t in _messages(_kitti(shared_data)):
            w.write(key, encode(msg), t)
        w.finish()
    p = Pipeline(tmp_path)
    seen = _Seen(p.client, "lp")
    try:
        replay = p.start("replay", "lp", "--bag", str(path), "--loop")
        wait_for(lambda: len(seen.frames) >= 4, 60, "four passes of the recording", p.logs)
        (reply,) = wait_for(lambda: p.client.get(keys.camera_calibration("lp")), 30, "calib")
        calib = decode(reply.payload, CameraCalibration)
        assert calib.robot == "lp" and reply.key == keys.camera_calibration("lp")
        assert replay.stop() == 0, p.logs()
    finally:
        p.close()
    with seen.lock:
        frames, scans = list(seen.frames), list(seen.scans)
    # Pass n's frame is run-0~n (run-0 on the first pass): each received once, in pass order.
    # (The first pass may be over before this client's subscription reached the new session.)
    ids = [f for _, _, _, f, _ in frames]
    passes = [0 if f == "run-0" else int(f.removeprefix("run-0~")) for f in ids]
    assert passes == sorted(set(passes)) and len(passes) >= 4, ids
    stamps = [s for _, _, _, _, s in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    seqs = [q for q, _ in scans]  # seq 7, then + 8 (the recording's span) per pass
    assert seqs == sorted(set(seqs)) and all((q - 7) % 8 == 0 for q in seqs), seqs


def test_ctrl_c_ends_a_recording_with_a_finished_file(tmp_path, shared_data):
    small = tmp_path / "small.mcap"
    with open(small, "wb") as f:
        w = RecordingWriter(f, robot=ROBOT)
        for key, msg, t in _messages(_kitti(shared_data)):
            w.write(key, encode(msg), t)
        w.finish()
    out = tmp_path / "again.mcap"
    p = Pipeline(tmp_path)
    seen = _Seen(p.client, "cc")
    log = tmp_path / "record.out"
    try:
        with open(log, "wb") as f:
            rec = subprocess.Popen(
                [sys.executable, "-m", "wastedepth", "record", str(out), "--robot", "cc",
                 "--connect", p.endpoint, "--no-multicast-scouting"],
                stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
            )  # fmt: skip
        wait_for(lambda: "recording" in log.read_text(), 60, "the recorder", log.read_text)
        p.start("replay", "cc", "--bag", str(small), "--loop")
        wait_for(lambda: len(seen.frames) >= 3, 60, "three passes replayed", p.logs)
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, log.read_text()
    finally:
        if rec.poll() is None:
            rec.kill()
        p.close()
    got = open_recording(out)
    counts = {c.topic: c.count for c in got.channels}
    assert _summary_counts(log.read_text()) == counts, log.read_text()
    assert got.robots == ("cc",) and counts[keys.camera_rgb("cc")] >= 1
    assert {c.message_type for c in got.channels} >= {"CameraFrame", "LidarScan", "GroundTruth"}
