"""Two hosts: ingest + fusion (and the robot's router) in one network namespace, the detector in
another, joined only by a veth pair on a private 10.200.x.0/24 link created for the test.

The detector is a Zenoh client of the robot's router at its configured endpoint; multicast
scouting is off everywhere, so nothing but the configured endpoints can join the two. Needs root
and ``ip netns`` (CI runs as root); skipped with the reason otherwise.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest
from harness import YOLOX, YOLOX_NAMES, Service, wait_for
from wastedepth.schemas.codec import decode_json
from wastedepth.schemas.messages import ObjectDepthsMsg

pytestmark = [pytest.mark.netns, pytest.mark.timeout(180)]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture()
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces")
    if shutil.which("ip") is None:
        pytest.skip("the ip tool (iproute2) is not installed")
    tag = f"{os.getpid() % 100000}"
    a, b = f"wdrobot{tag}", f"wdgpu{tag}"
    net = f"10.200.{os.getpid() % 250}"
    try:
        _ip("netns", "add", a)
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot create network namespaces here: {e.stderr.strip()}")
    try:
        _ip("netns", "add", b)
        _ip("link", "add", f"wda{tag}", "type", "veth", "peer", "name", f"wdb{tag}")
        _ip("link", "set", f"wda{tag}", "netns", a)
        _ip("link", "set", f"wdb{tag}", "netns", b)
        for ns, dev, host in ((a, f"wda{tag}", 1), (b, f"wdb{tag}", 2)):
            _ip("-n", ns, "addr", "add", f"{net}.{host}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield a, b, f"{net}.1"
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


def test_robot_and_gpu_host_over_a_veth_link(two_hosts, tmp_path, shared_data):
    robot_ns, gpu_ns, robot_ip = two_hosts
    router_ep = f"tcp/{robot_ip}:7447"
    in_robot, in_gpu = ["ip", "netns", "exec", robot_ns], ["ip", "netns", "exec", gpu_ns]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    router = subprocess.Popen(
        [
            *in_robot,
            sys.executable,
            "-m",
            "wastedepth",
            "router",
            "--listen",
            router_ep,
            "--no-multicast-scouting",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env=env,
    )
    common = ["--connect", router_ep, "--no-multicast-scouting", "--robot", "r1"]
    services = []
    try:
        services.append(Service("fusion", common, tmp_path, prefix=in_robot))
        services.append(
            Service(
                "ingest",
                [*common, "--camera-fps", "10", "--rgb-jpeg", "80"],
                tmp_path,
                prefix=in_robot,
            )
        )
        services.append(
            Service(
                "detector",
                [
                    *common,
                    "--mode",
                    "client",
                    "--model",
                    str(YOLOX),
                    "--names",
                    str(YOLOX_NAMES),
                    "--conf",
                    "0.2",
                    "--threads",
                    "1",
                ],
                tmp_path,
                prefix=in_gpu,
            )
        )
        logs = lambda: "\n".join(f"--- {s.name}\n{s.output()[-2000:]}" for s in services)  # noqa: E731

        def query():
            out = subprocess.run(
                [
                    *in_robot,
                    sys.executable,
                    "-m",
                    "wastedepth",
                    "query",
                    "--connect",
                    router_ep,
                    "--no-multicast-scouting",
                    "--robot",
                    "r1",
                    "--json",
                    "--timeout",
                    "2",
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
            if out.returncode != 0:
                return None
            msg = decode_json(out.stdout.strip().splitlines()[0], ObjectDepthsMsg)
            return msg if msg.objects and not msg.stale else None

        msg = wait_for(query, 90, "objects fused from the remote detector", logs, period=1.0)
        assert msg.model_id.startswith("yolox_nano@") and msg.camera_depth and msg.lidar
        assert all(s.alive() for s in services), logs()
        # The GPU host cannot reach anything but the robot's address.
        ping = subprocess.run([*in_gpu, "ip", "route"], capture_output=True, text=True)
        assert "default" not in ping.stdout
    finally:
        codes = [s.stop() for s in reversed(services)]
        router.send_signal(2)
        router.wait(10)
    assert codes == [0, 0, 0]
