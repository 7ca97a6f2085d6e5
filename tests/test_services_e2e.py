"""End to end on loopback: router + ingest + detector + fusion as real processes over real Zenoh.

Robot ``e2e`` runs the full pipeline on ``tests/data/e2e_scene.toml`` (six unoccluded objects the
bundled detector finds in every frame, so that a miss here is the pipeline's fault, not the
detector's recall); robot ``deg`` runs ``paper_exp1`` with no camera
depth and loses its LiDAR after a few seconds (degraded streams). One detector serves both robots
(``--robot '*'``). The query endpoint must return every visible object with a depth within the
simulator accuracy, honour its parameters, and answer wildcard queries across robots.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from harness import Collector, Pipeline, cli, wait_for
from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode, decode_json
from wastedepth.schemas.messages import GroundTruth, ObjectDepthsMsg, ServiceStatus, WasteMap

from wastedepth.boxes import box_iou, greedy_match

pytestmark = pytest.mark.timeout(180)
E2E_SCENE = Path(__file__).parent / "data" / "e2e_scene.toml"


@pytest.fixture(scope="module")
def pipe(tmp_path_factory):
    # The detector runs its default, the bundled model that ships in the package: no shared data.
    p = Pipeline(tmp_path_factory.mktemp("e2e"), query_process=True)
    p.objects = Collector(p.client, keys.objects("*"), ObjectDepthsMsg)
    p.truth = Collector(p.client, keys.sim_truth("e2e"), GroundTruth)
    p.status = Collector(p.client, keys.status("*"), ServiceStatus)
    p.start("fusion", "e2e")
    p.start("fusion", "deg", "--stale-after", "5")
    p.start("detector", "*", "--detector-id", "det", "--threads", "1")
    p.start("ingest", "e2e", "--scenario", str(E2E_SCENE))
    p.start(
        "ingest",
        "deg",
        "--scenario",
        "paper_exp1",
        "--camera-fps",
        "5",
        "--no-depth",
        "--stop-lidar-after",
        "8",
    )
    try:
        wait_for(
            lambda: [m for m in p.objects.snapshot() if m.robot == "e2e" and m.objects],
            60,
            "objects from robot e2e",
            p.logs,
        )
        yield p
    finally:
        p.close()


def _query(pipe, robot="e2e", **params):
    replies = pipe.client.get(keys.query_objects(robot), params or None, timeout=3.0)
    assert replies, f"no reply to the query on {robot}"
    return replies


def test_query_returns_every_visible_object_with_depth(pipe):
    (reply,) = _query(pipe)
    assert reply.error is None, reply.error
    msg = decode(reply.payload, ObjectDepthsMsg)
    assert reply.key == keys.query_objects("e2e")
    truth = {t.frame_id: t for t in pipe.truth.snapshot()}[msg.frame_id]
    assert msg.camera_depth and msg.lidar
    iou = box_iou([o.box for o in msg.objects], [t.box for t in truth.objects])
    truth_of = greedy_match(iou, 0.5, score=[o.score for o in msg.objects])
    matched = [(o, truth.objects[j]) for o, j in zip(msg.objects, truth_of, strict=True) if j >= 0]
    tol = lambda d: max(0.05, 0.02 * d)  # noqa: E731  (evaluation: median error ~ 0.005 m here)
    for o, t in matched:
        assert o.depth_m is not None and abs(o.depth_m - t.depth_m) <= tol(t.depth_m), (o, t)
        assert o.xyz_m is not None and abs(o.xyz_m[2] - o.depth_m) < 1e-6
        assert 0.0 <= o.frac_camera <= 1.0 and o.n_points > 0
    assert len(matched) == len(truth.objects) == 6, (msg.objects, truth.objects)
    assert all(o.class_name == t.class_name for o, t in matched)


def test_query_parameters_recompute_and_filter(pipe):
    base = decode(_query(pipe)[0].payload, ObjectDepthsMsg)
    rep = _query(pipe, method="median", shrink=0.2)[0]
    med = decode(rep.payload, ObjectDepthsMsg)
    assert (med.method, med.shrink) == ("median", 0.2)
    assert [o.box for o in med.objects] == [o.box for o in base.objects] or med.seq != base.seq
    assert all(o.method == "median" for o in med.objects)
    # URL-style '&' separators as users type them, and JSON output.
    r = pipe.client.session.get(keys.query_objects("e2e") + "?method=average&format=json")
    j = [x.ok.payload.to_bytes() for x in r if x.ok is not None]
    msg = decode_json(j[0], ObjectDepthsMsg)
    assert msg.method == "average" and json.loads(j[0])["type"] == "ObjectDepths"
    hi = decode(_query(pipe, min_score=0.99)[0].payload, ObjectDepthsMsg)
    assert all(o.score >= 0.99 for o in hi.objects)
    old = decode(_query(pipe, max_age=1e-6)[0].payload, ObjectDepthsMsg)
    assert old.objects == []
    bad = _query(pipe, method="nonsense")[0]
    assert bad.payload is None and "nonsense" in bad.error
    bad = _query(pipe, shrink=1.5)[0]
    assert bad.error and "shrink" in bad.error


def test_objects_keep_their_track_ids_and_the_map_has_each_once(pipe, tmp_path):
    # A still camera on a still scene: every object keeps one id from frame to frame.
    def tracked():
        msgs = [m for m in pipe.objects.snapshot() if m.robot == "e2e" and len(m.objects) == 6]
        return msgs if len(msgs) >= 6 else None

    msgs = wait_for(tracked, 60, "six tracked frames of robot e2e", pipe.logs)
    ids = [sorted(o.track_id for o in m.objects) for m in msgs[-5:]]
    assert all(i == ids[0] for i in ids) and None not in ids[0], ids
    last = msgs[-1].objects[0]
    assert last.track.frames_seen >= 5 and last.track.ref_frame == "camera"
    assert abs(last.track.depth_m - last.depth_m) < 0.05
    one = decode(_query(pipe, track_id=last.track_id)[0].payload, ObjectDepthsMsg)
    assert [o.track_id for o in one.objects] == [last.track_id]
    rep = pipe.client.get(keys.query_map("e2e"), timeout=3.0)
    wmap = decode(rep[0].payload, WasteMap)
    assert wmap.frame == "camera" and len(wmap.entries) == 6, wmap
    for params, text in [
        ({"near": "0,0,0", "radius": "1e12"}, "radius"),
        ({"near": "nan,0,0", "radius": "1"}, "finite"),
        ({"id": "987654"}, "no map entry"),
    ]:
        (bad,) = pipe.client.get(keys.query_map("e2e"), params, timeout=3.0)
        assert bad.payload is None and text in bad.error, (params, bad.error)
    out = cli("query", "--connect", pipe.endpoint, "--robot", "e2e", "--map")
    assert out.returncode == 0 and "map frame camera" in out.stdout, out.stderr
    geo = tmp_path / "map.geojson"
    out = cli("map", "--connect", pipe.endpoint, "--robot", "e2e", "export", str(geo))
    assert out.returncode == 0, out.stderr
    assert len(json.loads(geo.read_text())["features"]) == 6
    out = cli("map", "--connect", pipe.endpoint, "--robot", "e2e", "remove", "987654")
    assert out.returncode == 1 and "no map entry with id 987654" in out.stderr


def test_wildcard_query_across_robots(pipe):
    wait_for(
        lambda: [m for m in pipe.objects.snapshot() if m.robot == "deg"],
        30,
        "objects from robot deg",
        pipe.logs,
    )
    replies = pipe.client.get(keys.query_objects("*"), timeout=3.0)
    assert {r.key for r in replies if r.error is None} >= {
        keys.query_objects("e2e"),
        keys.query_objects("deg"),
    }


def test_streams_that_stop_are_flagged_and_fusion_goes_on(pipe):
    # deg: no camera depth at all (LiDAR-only), then the LiDAR stops too.
    lidar_only = wait_for(
        lambda: [
            m
            for m in pipe.objects.snapshot()
            if m.robot == "deg" and m.lidar and not m.camera_depth
        ],
        30,
        "LiDAR-only objects",
    )
    far = [o for m in lidar_only for o in m.objects if o.depth_m is not None]
    assert all(o.frac_lidar == 1.0 for o in far)
    none = wait_for(
        lambda: [
            m
            for m in pipe.objects.snapshot()
            if m.robot == "deg" and not m.lidar and not m.camera_depth and not m.stale
        ],
        30,
        "objects after both depth streams stopped",
        pipe.logs,
    )
    assert all(o.depth_m is None and o.xyz_m is None for m in none for o in m.objects)


def test_cli_query_and_status(pipe):
    env_cmd = [sys.executable, "-m", "wastedepth"]
    out = subprocess.run(
        [
            *env_cmd,
            "query",
            "--connect",
            pipe.endpoint,
            "--robot",
            "e2e",
            "--json",
            "--method",
            "median",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    msg = decode_json(out.stdout.strip().splitlines()[0], ObjectDepthsMsg)
    assert msg.robot == "e2e" and msg.method == "median"
    # The same command's table and the status command, in this process (the entry point is
    # the one above: a fresh interpreter each would cost 0.5 s of CPU for nothing new).
    out = cli("query", "--connect", pipe.endpoint, "--robot", "e2e")
    assert out.returncode == 0 and "depth m" in out.stdout, out.stderr
    out = cli("status", "--connect", pipe.endpoint)
    assert out.returncode == 0, out.stderr
    for name in ("e2e/ingest", "e2e/fusion", "_shared/detector-det", "deg/fusion"):
        assert name in out.stdout, out.stdout
    assert "GONE" not in out.stdout


def test_status_reports_rates_and_latencies(pipe):
    # Wait for a status of every expected (robot, instance) that already shows the rates: a
    # service's first statuses come before its streams do, and a loaded machine delays them.
    def ready():
        last = {(s.robot, s.instance): s for s in pipe.status.snapshot()}
        fusion, ingest = last.get(("e2e", "fusion")), last.get(("e2e", "ingest"))
        detector = last.get(("_shared", "detector-det"))
        if fusion is None or ingest is None or detector is None:
            return None
        if fusion.rates_hz.get("published", 0) <= 1 or "total" not in fusion.latencies_ms:
            return None
        if ingest.rates_hz.get("frames", 0) <= 5:
            return None
        return fusion, ingest, detector

    fusion, ingest, detector = wait_for(
        ready,
        60,
        "a running status from e2e/fusion, e2e/ingest and _shared/detector-det",
        pipe.logs,
    )
    assert fusion.latencies_ms["total"].n > 0 and fusion.state == "running"
    assert ingest.rates_hz["frames"] > 5
    assert detector.model_id


def test_services_stop_cleanly_on_sigint_and_sigterm(pipe):
    services = list(pipe.services)
    for i, s in enumerate(services):
        rc = s.stop(signal.SIGTERM if i % 2 else signal.SIGINT)
        assert rc == 0, f"{s.name} exited {rc}:\n{s.output()[-2000:]}"
        assert "Traceback" not in s.output(), s.output()[-3000:]
