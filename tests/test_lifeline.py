"""A service's link to its supervisor (``wastedepth/lifeline.py``): the heartbeat carries the
time its work loop last made progress, which stops moving when the loop does while the heartbeat
thread goes on; a service under a supervisor ends when that supervisor is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from harness import wait_for

from wastedepth.lifeline import (
    HEARTBEAT_FD_ENV,
    RECORD,
    SUPERVISOR_PID_ENV,
    BeatReader,
    Heartbeat,
    stalled_for,
)

pytestmark = pytest.mark.timeout(60)


def test_records_are_read_across_any_split_and_the_newest_wins():
    r = BeatReader()
    assert r.feed(b"") is None
    data = b"".join(RECORD.pack(t) for t in (1.0, 2.0, 3.5))
    assert r.feed(data[:5]) is None
    assert r.feed(data[5:17]) == 2.0
    assert r.feed(data[17:]) == 3.5
    assert stalled_for(None, 100.0) == 0.0  # no record yet: still starting, not judged
    assert stalled_for(3.5, 6.5) == 3.0


def test_progress_time_is_now_until_a_loop_is_watched_and_again_once_stopping():
    stopping = False
    beat = Heartbeat(stuck_after_s=1.0)
    beat.stops_with(lambda: stopping)
    assert beat.progress_time(now=50.0) == 50.0 and beat.age_s(now=50.0) == 0.0
    beat.progress()
    last = beat.progress_time()
    assert beat.progress_time(now=last + 5.0) == last  # the loop stood still: the time stands
    assert beat.age_s(now=last + 5.0) == 5.0
    stopping = True
    assert beat.progress_time(now=last + 5.0) == last + 5.0  # winding down is not stuck


def test_the_pipe_carries_a_frozen_time_while_the_loop_is_stuck(monkeypatch):
    """The heartbeat thread goes on writing while the loop makes no progress: what it writes
    stops moving, and the service says stuck; the variables are not passed on to children."""
    r, w = os.pipe()
    monkeypatch.setenv(HEARTBEAT_FD_ENV, str(w))
    beat = Heartbeat.from_environment(stuck_after_s=0.2)
    try:
        assert HEARTBEAT_FD_ENV not in os.environ
        beat.period_s = 0.02
        beat.progress()
        reader = BeatReader()
        last = beat.progress_time()
        wait_for(lambda: reader.feed(os.read(r, 4096)) == last, 5, "the progress time")
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() - t0 > 0.3 and os.read(r, 4096), 5, "later records")
        assert reader.feed(os.read(r, 4096)) == last
        assert beat.stuck()
        beat.progress()
        assert not beat.stuck()
    finally:
        beat.close()
        os.close(r)
        os.close(w)


_SUPERVISOR = textwrap.dedent(
    """
    import os, subprocess, sys, time
    child = subprocess.Popen(
        [sys.executable, "-c", sys.argv[1]],
        env=dict(os.environ, {pid_env}=str(os.getpid())),
    )
    print(child.pid, flush=True)
    time.sleep(60)
    """
).format(pid_env=SUPERVISOR_PID_ENV)
_SERVICE = textwrap.dedent(
    """
    import time
    from wastedepth.lifeline import bind_to_supervisor
    bind_to_supervisor()
    print("bound", flush=True)
    time.sleep(60)
    """
)


def test_a_service_ends_when_its_supervisor_is_killed():
    """kill -9 of the supervisor: the kernel ends its child (PR_SET_PDEATHSIG), no orphan."""
    sup = subprocess.Popen(
        [sys.executable, "-c", _SUPERVISOR, _SERVICE], stdout=subprocess.PIPE, text=True
    )
    try:
        child = int(sup.stdout.readline())
        assert sup.stdout.readline().strip() == "bound"
        os.kill(sup.pid, signal.SIGKILL)
        sup.wait(10)
        t0 = time.monotonic()
        wait_for(lambda: not _alive(child), 2, "the child gone")
        print(f"supervisor killed -> child gone in {time.monotonic() - t0:.3f} s")
    finally:
        if sup.poll() is None:
            sup.kill()
            sup.wait()


def test_a_service_whose_supervisor_died_before_it_bound_ends_itself():
    """The supervisor's pid is not its parent's (it died, or this is a grandchild that
    inherited the variable): it ends at once rather than serve as an orphan."""
    proc = subprocess.run(
        [sys.executable, "-c", _SERVICE],
        env=dict(os.environ, **{SUPERVISOR_PID_ENV: "1"}),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == -signal.SIGKILL and "bound" not in proc.stdout


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (not a zombie waiting for init to reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
