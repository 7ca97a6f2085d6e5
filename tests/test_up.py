"""``wastedepth up`` as a user runs it: a subprocess, stopped with Ctrl-C (SIGINT)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from harness import free_port, wait_for

pytestmark = pytest.mark.timeout(120)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def test_up_stops_cleanly_on_sigint(tmp_path):
    log = tmp_path / "up.out"
    with open(log, "wb") as f:
        up = subprocess.Popen(
            [
                sys.executable, "-m", "wastedepth", "up", "--no-tty", "--period", "0.5",
                "--listen", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path),
                "--detector-args", "--threads 1",
            ],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
    try:
        kids = wait_for(lambda: len(_children(up.pid)) >= 3 and _children(up.pid), 30, "services")
        wait_for(
            lambda: "depth m" in log.read_text(), 90, "the live table", lambda: log.read_text()
        )
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 0, log.read_text()[-3000:]
    finally:
        if up.poll() is None:
            up.kill()
    text = log.read_text()
    assert "wastedepth up: stopped" in text and "Traceback" not in text, text[-3000:]
    time.sleep(0.2)
    alive = [k for k in kids if Path(f"/proc/{k}").exists()]
    assert not alive, f"orphan service processes {alive}"
