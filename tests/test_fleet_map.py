"""A fleet's maps merged: ``wastedepth query --map --fleet`` asks every robot's ``query/map`` over
real Zenoh (each served as fusion serves it, from a real WasteMap) and merges the entries that are
the same piece of waste; a robot whose map is in its camera frame is left out, named."""

from __future__ import annotations

import json

import numpy as np
from harness import cli, free_port
from wastedepth.services.fusion_map import map_answer

from wastedepth.track import WasteMap
from wastedepth.track.fleet import merge_maps
from wastedepth.transport import Transport, make_config, open_router

NAMES = {0: "plastic", 1: "carton"}
P = np.eye(3) * 0.02**2


def robot_map(frame: str, objects) -> WasteMap:
    """A map of ``objects`` ((class, (x, y, z)), ...) each seen by its own track, 5 times."""
    m = WasteMap(frame=frame)
    for k in range(5):
        ids = list(range(1, len(objects) + 1))
        m.update(k + 1, ids, [c for c, _ in objects], [x for _, x in objects],
                 [P] * len(objects), [k + 1] * len(objects), NAMES)  # fmt: skip
    return m


def maps():
    return {
        "r1": robot_map("world", [(0, (1.0, 2.0, 0.0)), (1, (5.0, 0.0, 0.0))]),
        # r2 saw r1's bottle 3 cm off, a carton of its own, and a plastic where r1 saw carton
        "r2": robot_map(
            "world", [(0, (1.03, 2.0, 0.0)), (1, (-4.0, 1.0, 0.0)), (0, (5.0, 0.0, 0.0))]
        ),  # fmt: skip
        "r3": robot_map("camera", [(0, (0.0, 0.0, 2.0))]),
    }


def test_merge_maps_joins_the_same_object_and_keeps_the_rest():
    from wastedepth.schemas.codec import decode_json
    from wastedepth.schemas.messages import WasteMap as WasteMapMsg

    msgs = [decode_json(map_answer(r, m, {"format": "json"}, 10)[0], WasteMapMsg)
            for r, m in maps().items()]  # fmt: skip
    merged, left_out = merge_maps(msgs)
    assert left_out == ["robot r3: its map is in its camera frame (no pose): left out"]
    assert len(merged) == 4
    both = [f for f in merged if len(f.members) == 2]
    assert len(both) == 1 and both[0].robots == ["r1", "r2"] and both[0].observations == 10
    np.testing.assert_allclose(both[0].xyz_m, [1.015, 2.0, 0.0], atol=1e-6)
    assert both[0].sigma_m < min(e.sigma_m for m in msgs[:2] for e in m.entries)
    assert merge_maps([]) == ([], [])


def test_query_map_fleet_merges_every_robots_map_over_zenoh():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    robots = []
    try:
        for name, m in maps().items():
            t = Transport.open(make_config(connect=[endpoint], multicast_scouting=False))
            key = f"wastedepth/{name}/query/map"
            t.queryable(key, lambda req, n=name, m=m, k=key: [
                (k, *map_answer(n, m, req.params, 10))])  # fmt: skip
            robots.append(t)
        out = cli("query", "--connect", endpoint, "--map", "--fleet", "--json", "--timeout", "5")
        assert out.returncode == 0, out.stderr
        doc = json.loads(out.stdout)
        assert doc["type"] == "FleetMap" and len(doc["entries"]) == 4, doc
        assert doc["left_out"] == ["robot r3: its map is in its camera frame (no pose): left out"]
        table = cli("query", "--connect", endpoint, "--map", "--fleet", "--timeout", "5")
        assert "fleet map of 2 robots (r1, r2)  4 entries" in table.stdout, table.stdout
        assert "r1:1 r2:1" in table.stdout
    finally:
        for t in robots:
            t.close()
        router.close()
    bad = cli("query", "--fleet")
    assert bad.returncode == 2 and "--fleet: only with --map" in bad.stderr


def test_a_fleet_query_asks_again_until_no_new_robot_answers():
    """A new session's first answer can miss a robot whose route it has not learned yet (seen
    once at load 3: the fleet map of r2 alone): a wildcard key is asked again until an answer
    brings no new key; a robot's own key is answered by its first answer."""
    from wastedepth.commands.query import ask
    from wastedepth.transport.session import Reply

    class Answers:  # the session's answers in turn, as zenoh gave them in the failing run
        def __init__(self, *answers):
            self.answers, self.asked = list(answers), 0

        def get(self, key, params, timeout):
            self.asked += 1
            return self.answers.pop(0) if self.answers else []

    r1, r2 = (Reply(f"wastedepth/{r}/query/map", b"{}") for r in ("r1", "r2"))
    t = Answers([r2], [r1, r2], [r2, r1])
    assert sorted(x.key for x in ask(t, "wastedepth/*/query/map", {}, 5)) == [r1.key, r2.key]
    assert t.asked == 3
    t = Answers([r1])
    assert ask(t, "wastedepth/r1/query/map", {}, 5) == [r1] and t.asked == 1
