"""The Zenoh transport on real sessions over loopback (multicast scouting off, free ports)."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from harness import free_port, wait_for
from wastedepth.schemas.array import Image
from wastedepth.schemas.codec import decode, encode
from wastedepth.schemas.messages import CameraFrame

from wastedepth.errors import ConfigError, InputError
from wastedepth.transport import (
    LatestSlot,
    Received,
    Rejects,
    Transport,
    add_config_arguments,
    config_from_args,
    make_config,
    open_router,
    parse_parameters,
)


def _put_all(t: Transport, key: str, *msgs: CameraFrame | bytes) -> None:
    """Publish ``msgs`` in order, waiting for room rather than dropping: the tests that count
    what arrives must not depend on how congested a loaded machine's link is (a publisher drops
    under congestion, by design)."""
    for m in msgs:
        data = m if isinstance(m, bytes) else encode(m)
        t.session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)


def _frame(seq: int) -> CameraFrame:
    return CameraFrame(
        robot="r1",
        frame_id=f"t-{seq}",
        seq=seq,
        stamp_ns=seq,
        depth=Image.depth(np.full((4, 4), seq, np.uint16)),
        published_ns=0,
    )


@pytest.fixture()
def net():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    a = Transport.open(make_config(connect=[ep], multicast_scouting=False))
    b = Transport.open(make_config(connect=[ep], multicast_scouting=False))
    yield a, b, ep
    a.close()
    b.close()
    router.close()


def test_config_flags_lay_over_a_json5_file(tmp_path, monkeypatch):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", // comment\n connect: { endpoints: ["tcp/127.0.0.9:7447"] } }')
    p = argparse.ArgumentParser()
    add_config_arguments(p)
    args = p.parse_args(
        [
            "--config",
            str(f),
            "--listen",
            "tcp/127.0.0.1:0",
            "--cfg",
            "transport/unicast/max_links:2",
            "--no-multicast-scouting",
        ]
    )
    conf = json.loads(str(config_from_args(args)))
    assert conf["mode"] == "client"
    assert conf["connect"]["endpoints"] == ["tcp/127.0.0.9:7447"]
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert conf["transport"]["unicast"]["max_links"] == 2
    assert conf["scouting"]["multicast"]["enabled"] is False
    args = p.parse_args(["--config", str(f), "--mode", "peer"])
    assert json.loads(str(config_from_args(args)))["mode"] == "peer"  # flags beat the file
    monkeypatch.setenv("WASTEDEPTH_ZENOH_CONFIG", str(f))
    assert json.loads(str(make_config()))["mode"] == "client"  # environment gives the file


def test_zenohs_own_shared_memory_pool_is_small_unless_the_file_or_a_flag_says(tmp_path):
    def pool(conf) -> int:
        return json.loads(str(conf))["transport"]["shared_memory"]["transport_optimization"][
            "pool_size"
        ]

    assert pool(make_config()) == 4 * 1024 * 1024  # zenoh's own default: 16 MB
    f = tmp_path / "z.json5"
    f.write_text(
        "{ transport: { shared_memory: { transport_optimization: { pool_size: 1048576 } } } }"
    )
    assert pool(make_config(config_file=f)) == 1 << 20
    key = "transport/shared_memory/transport_optimization/pool_size"
    assert pool(make_config(cfg=[f"{key}:33554432"])) == 32 << 20


def test_config_errors_name_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="KEY:VALUE"):
        make_config(cfg=["novalue"])
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="bad.json5"):
        make_config(config_file=bad)
    with pytest.raises(ConfigError, match="nonsense"):
        make_config(cfg=["nonsense/key:1"])


def test_deploy_configs_parse():
    from pathlib import Path

    deploy = Path(__file__).resolve().parents[1] / "deploy"
    files = sorted(deploy.glob("*.json5"))
    assert {f.name for f in files} >= {"router.json5", "robot.json5", "gpu.json5"}
    for f in files:
        make_config(config_file=f)


def test_parse_parameters_accepts_both_separators():
    assert parse_parameters("method=median;shrink=0.3&format=json") == {
        "method": "median",
        "shrink": "0.3",
        "format": "json",
    }
    assert parse_parameters("") == {}


def test_latest_slot_keeps_only_the_newest_per_key():
    slot = LatestSlot(max_keys=2)
    for i in range(5):
        slot.put(Received("a", i, i))
    slot.put(Received("b", "x", 10))
    slot.put(Received("c", "dropped", 11))  # a third key beyond max_keys
    assert slot.overwritten == 4 and slot.dropped_keys == 1
    assert slot.take(0).value == 4  # oldest pending key first
    assert slot.take(0).value == "x"
    assert slot.take(0.01) is None
    t = threading.Timer(0.05, lambda: slot.put(Received("a", "late", 20)))
    t.start()
    assert slot.take(2).value == "late"


def test_publish_subscribe_typed_and_rejects(net):
    a, b, _ = net
    got, rejects = [], Rejects()
    b.subscribe("test/frames", CameraFrame, lambda k, m: got.append((k, m)), rejects)
    time.sleep(0.3)
    pub = a.publisher("test/frames")
    wait_for(lambda: pub.put(_frame(1)) and got, 5, "a frame")
    a.put("test/frames", b"\x00garbage")
    a.put("test/frames", encode(_frame(2)))
    wait_for(lambda: len(got) >= 2 and rejects.snapshot(), 5, "a rejection and a frame")
    assert got[0][0] == "test/frames" and got[-1][1] == _frame(2)
    assert rejects.snapshot() == {"msgpack": 1} and "test/frames" in rejects.last


def test_a_failing_subscriber_callback_is_counted_and_the_next_message_served(net):
    a, b, _ = net
    got, rejects = [], Rejects()

    def callback(key, msg):
        if msg.seq == 1:
            raise ZeroDivisionError("a bug in the callback")
        got.append(msg.seq)

    b.subscribe("test/cb", CameraFrame, callback, rejects)
    time.sleep(0.3)
    pub = a.publisher("test/cb")
    wait_for(lambda: pub.put(_frame(0)) and got, 5, "a first frame")
    _put_all(a, "test/cb", _frame(1), _frame(2))
    wait_for(lambda: 2 in got, 5, "the frame after the failing one")
    assert rejects.snapshot() == {"internal": 1} and "ZeroDivisionError" in rejects.last


def test_subscribe_latest_never_queues(net):
    a, b, _ = net
    rejects = Rejects()
    slot = b.subscribe_latest("test/latest", CameraFrame, rejects)
    time.sleep(0.3)
    pub = a.publisher("test/latest")
    wait_for(lambda: pub.put(_frame(0)) and slot.received, 5, "the first frame")
    slot.take(0)
    # The last is rejected before the slot: it cannot displace the good frame.
    _put_all(a, "test/latest", *map(_frame, range(1, 51)), b"not a frame")
    wait_for(lambda: rejects.snapshot(), 5, "the rejection")
    item = slot.take(1)
    assert item.value.seq == 50 and slot.take(0.05) is None
    assert slot.overwritten >= 1


def test_queryable_replies_and_wildcard_get(net):
    a, b, _ = net

    def handler(key):
        def h(req):
            if "fail" in req.params:
                raise InputError("bad parameter fail")
            return [(key, json.dumps(req.params).encode(), "application/json")]

        return h

    a.queryable("wastedepth/r1/query/objects", handler("wastedepth/r1/query/objects"))
    b.queryable("wastedepth/r2/query/objects", handler("wastedepth/r2/query/objects"))
    time.sleep(0.3)
    replies = wait_for(
        lambda: (
            (r := a.get("wastedepth/*/query/objects", {"method": "median", "x": 1}))
            and len(r) == 2
            and r
        ),
        5,
        "two replies",
    )
    assert sorted(r.key for r in replies) == [
        "wastedepth/r1/query/objects",
        "wastedepth/r2/query/objects",
    ]
    assert json.loads(replies[0].payload) == {"method": "median", "x": "1"}
    (err,) = b.get("wastedepth/r1/query/objects", {"fail": 1})
    assert err.payload is None and "bad parameter" in err.error


def test_liveliness_tokens_appear_and_vanish(net, tmp_path):
    a, _, ep = net
    events = []
    a.on_alive("wastedepth/*/alive/*", lambda k, up: events.append((k, up)))
    c = Transport.open(make_config(connect=[ep], multicast_scouting=False))
    c.alive_token("wastedepth/r1/alive/fusion")
    wait_for(lambda: ("wastedepth/r1/alive/fusion", True) in events, 5, "token")
    wait_for(
        lambda: a.alive_keys("wastedepth/*/alive/*") == ["wastedepth/r1/alive/fusion"],
        5,
        "the token in a liveliness query",
    )
    c.close()
    wait_for(lambda: ("wastedepth/r1/alive/fusion", False) in events, 5, "token gone")


def test_round_trip_through_router_is_exact(net):
    a, b, _ = net
    got = []
    b.subscribe_raw("test/raw", lambda k, p: got.append(p))
    time.sleep(0.3)
    f = _frame(3)
    wait_for(lambda: a.put("test/raw", f) or got, 5, "raw payload")
    assert decode(got[0], CameraFrame) == f


def test_router_listens_where_the_readme_says():
    """`wastedepth router` with no flags listens on loopback only, as README's line says."""
    p = subprocess.run(
        [sys.executable, "-m", "wastedepth", "router", "--print-config"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    said = re.search(r"^wastedepth router +# a Zenoh router on (\S+)", readme, re.M)
    assert said and said.group(1) == "tcp/127.0.0.1:7447"


_STALLING_SUBSCRIBER = """
import sys, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", '["%s"]')
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
seen = []
def on(sample):
    if not seen:
        print("got", flush=True)
    seen.append(1)
sub = s.declare_subscriber("stall/big", on)
print("ready", flush=True)
sys.stdin.read()
"""


@pytest.mark.slow
def test_close_raises_nothing_while_a_large_put_blocks_on_a_stopped_subscriber():
    """A subscriber process that stops reading (SIGSTOP) holds the sender's congestion-BLOCK
    put; closing the publishing session must end and raise nothing (undeclaring the publisher
    under that put raised "Already borrowed", the session stayed open and a service hung at its
    exit: a replay under load did not stop on SIGINT). Slow: zenoh's own close waits for the
    stalled link, 17 s here (the put's 5 s ``wait_before_close``, then its 10 s close timeout)."""
    import os
    import signal

    from harness import scaled

    ep = f"tcp/127.0.0.1:{free_port()}"
    t = Transport.open(make_config(mode="peer", listen=[ep], multicast_scouting=False))
    sub = subprocess.Popen(
        [sys.executable, "-c", _STALLING_SUBSCRIBER % ep],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sub.stdout.readline().strip() == "ready"
        pub = t.publisher("stall/big")
        got = threading.Event()
        threading.Thread(target=lambda: sub.stdout.readline() and got.set(), daemon=True).start()
        while not got.wait(0.05):  # until the subscription is routed to this session
            pub.put(b"probe")
        os.kill(sub.pid, signal.SIGSTOP)
        big = b"\x02" * (8 << 20)
        wait_for(
            lambda: pub.put(big) and t.dropped_payloads["stall/big"] >= 3, 60,
            "large payloads dropped behind a put that blocks",
        )  # fmt: skip
        errors: list[BaseException] = []

        def close() -> None:
            try:
                t.close()
            except BaseException as e:  # noqa: BLE001 (the test reports what close raised)
                errors.append(e)

        closer = threading.Thread(target=close, daemon=True)
        closer.start()
        closer.join(scaled(40))
        assert not closer.is_alive(), "close() is still waiting for the blocked put"
        assert not errors, errors
        assert t.session.is_closed()
    finally:
        sub.kill()
        sub.wait()
        t.close()
