"""A supervised service's link to its supervisor: the heartbeat it writes, and its end with it.

**The heartbeat** is a pipe the supervisor (``wastedepth up``, :mod:`wastedepth.supervise`)
opens for each process it starts, its write end handed over as file descriptor
``$WASTEDEPTH_HEARTBEAT_FD``. A thread of the service writes, every :data:`BEAT_PERIOD_S`, one
record: the ``time.monotonic()`` (CLOCK_MONOTONIC, one clock for every process of the host) at
which the service's work loop last made progress (:meth:`Heartbeat.progress`, called by the
loop each round: fusion's worker, the detector's gathering of frames, ingest's main loop), or
the time of writing while no loop is watched yet (start-up, a spare waiting to take over) or
once the service is stopping. The supervisor restarts a service whose last reported progress is
older than ``--stall-after``. Why this and not the status the service already publishes: the
status is written by a thread of its own over Zenoh, which goes on while the work loop spins
forever (Python switches threads) and which the supervisor could only read through the router;
a pipe needs no Zenoh and no router, and the progress time it carries stops advancing both when
the whole process stops (SIGSTOP: nothing is written, the last time stands) and when only the
work loop does (an endless loop, a step that never returns: the time written stops moving).
The status says ``stuck`` meanwhile (:meth:`Heartbeat.stuck`), for whoever still hears it.

**Its end with the supervisor**: a service started under a supervisor (``$WASTEDEPTH_SUPERVISOR_
PID``) asks Linux for SIGKILL when its parent ends (``prctl(PR_SET_PDEATHSIG)``; spares
included), so that ``kill -9`` of ``up`` leaves no orphan serving beside a later ``up``. The
kernel sends that signal when the *thread* that started the process ends, which is why the
supervisor starts every process from one thread that lives as long as it does. If the parent is
gone already when the service asks (it died in between), or the heartbeat pipe breaks (its read
end closed: the supervisor is gone; also where there is no ``prctl``), the service ends itself.

The record layout and the pipe are the whole protocol: :class:`BeatReader` is the supervisor's
side, pure (bytes in, a time out).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import struct
import threading
import time
from collections.abc import Callable

HEARTBEAT_FD_ENV = "WASTEDEPTH_HEARTBEAT_FD"
SUPERVISOR_PID_ENV = "WASTEDEPTH_SUPERVISOR_PID"
RECORD = struct.Struct("<d")  # monotonic seconds of the work loop's last progress
BEAT_PERIOD_S = 0.25
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class Heartbeat:
    """A service's heartbeat: the time its work loop last made progress, written to its
    supervisor's pipe ``fd`` every ``period_s`` by a thread (none without a pipe: standalone,
    only :meth:`stuck` is of use). ``stuck_after_s``: how long without progress the service
    reports itself ``stuck``."""

    def __init__(
        self, fd: int | None = None, stuck_after_s: float = 1.5, period_s: float = BEAT_PERIOD_S
    ):
        self.fd = fd
        self.stuck_after_s = stuck_after_s
        self.period_s = period_s
        self._last: float | None = None  # None: no loop watched yet
        self._ended: Callable[[], bool] = lambda: False
        self._thread: threading.Thread | None = None
        self._closed = threading.Event()

    @classmethod
    def from_environment(cls, stuck_after_s: float = 1.5) -> Heartbeat:
        """The heartbeat to this process's supervisor (``$WASTEDEPTH_HEARTBEAT_FD``), started;
        without a supervisor, one that writes nothing."""
        fd = os.environ.pop(HEARTBEAT_FD_ENV, None)  # not for the processes we start
        beat = cls(int(fd) if fd and fd.isdigit() else None, stuck_after_s)
        if beat.fd is not None:
            os.set_blocking(beat.fd, False)  # a supervisor that reads nothing never blocks us
            beat._thread = threading.Thread(target=beat._run, name="heartbeat", daemon=True)
            beat._thread.start()
        return beat

    def progress(self) -> None:
        """The work loop made progress (call once a round): from the first call on, the
        heartbeat carries the time of the latest."""
        self._last = time.monotonic()

    def stops_with(self, ended: Callable[[], bool]) -> None:
        """Once ``ended()`` (the service's stop event is set), no loop is watched any more: a
        service winding down (closing sources, its session) is not stuck."""
        self._ended = ended

    def progress_time(self, now: float | None = None) -> float:
        """The monotonic time the heartbeat reports: the last progress of the watched loop, or
        ``now`` when none is watched (start-up, standby) or the service is stopping."""
        now = time.monotonic() if now is None else now
        return now if self._last is None or self._ended() else self._last

    def age_s(self, now: float | None = None) -> float:
        """Seconds since the watched loop last made progress (0 when none is watched)."""
        now = time.monotonic() if now is None else now
        return now - self.progress_time(now)

    def stuck(self) -> bool:
        """Whether the watched loop has made no progress for ``stuck_after_s``."""
        return self.age_s() > self.stuck_after_s

    def close(self) -> None:
        """Stop writing (the process then ends; a test's heartbeat)."""
        self._closed.set()
        if self._thread is not None:
            self._thread.join()

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                os.write(self.fd, RECORD.pack(self.progress_time()))
            except BlockingIOError:  # the supervisor is behind reading: this beat is skipped
                pass
            except OSError:  # the read end is closed: the supervisor is gone
                _end_orphan()
            self._closed.wait(self.period_s)


class BeatReader:
    """The supervisor's side of one heartbeat pipe: bytes in (:meth:`feed`), the latest
    progress time reported out (``last``, None before the first record)."""

    def __init__(self):
        self.last: float | None = None
        self._rest = b""

    def feed(self, data: bytes) -> float | None:
        """Take ``data`` read from the pipe (any split: records may straddle reads).

        >>> r = BeatReader()
        >>> r.feed(RECORD.pack(1.5) + RECORD.pack(2.0)[:3]), r.feed(RECORD.pack(2.0)[3:])
        (1.5, 2.0)
        """
        data = self._rest + data
        whole = len(data) - len(data) % RECORD.size
        if whole:
            self.last = RECORD.unpack_from(data, whole - RECORD.size)[0]
        self._rest = data[whole:]
        return self.last


def stalled_for(last: float | None, now: float) -> float:
    """Seconds a process whose heartbeat last reported progress at ``last`` has been stalled
    at ``now`` (0 before its first record: a process still starting is not judged)."""
    return 0.0 if last is None else max(0.0, now - last)


def bind_to_supervisor() -> None:
    """Under a supervisor (``$WASTEDEPTH_SUPERVISOR_PID``): end with it (SIGKILL from the
    kernel when it dies, Linux), and end now if it is gone already. Elsewhere: nothing."""
    pid = os.environ.pop(SUPERVISOR_PID_ENV, None)  # not for the processes we start
    if not (pid and pid.isdigit()):
        return
    libc_name = ctypes.util.find_library("c")
    if libc_name is not None:
        libc = ctypes.CDLL(libc_name, use_errno=True)
        if hasattr(libc, "prctl"):
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != int(pid):  # it died before we asked: we were handed to init already
        _end_orphan()


def _end_orphan() -> None:
    """End this process as its supervisor's death would have (SIGKILL, no clean-up): an
    orphan must not go on serving."""
    os.kill(os.getpid(), signal.SIGKILL)
