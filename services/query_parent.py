"""Fusion's side of its query process (:mod:`query_process`, the child side): starts it, hands
it each latest and each answer computed ahead, recomputes what it forwards, sums its counters
and restarts it when it dies (:func:`~wastedepth.supervise.restart_delay`'s backoff)."""

from __future__ import annotations

import argparse
import itertools
import logging
import queue
import socket
import subprocess
import sys
import threading
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable

from wastedepth.services.fusion_objects import Latest
from wastedepth.services.query_link import Link

from wastedepth.errors import WastedepthError
from wastedepth.supervise import describe_exit, restart_delay

log = logging.getLogger("wastedepth.fusion.query")

CHILD = "wastedepth.services.query_process"  # the module the process runs (python -m)
# fusion's flags that make its Zenoh session (transport/config.py), handed to the process.
TRANSPORT_FLAGS = ("mode", "connect", "listen", "config", "cfg", "multicast_scouting")
# Restarts of a dead process (supervise.restart_delay, never giving up): the first at once, then
# waits from RESTART_BACKOFF_S doubling to RESTART_MAX_S, afresh after a minute without deaths.
RESTART_BACKOFF_S = 0.2
RESTART_MAX_S = 5.0
RECENT = 8  # latests fusion remembers by token, for the recomputations forwarded for them
# Messages fusion queues for the process; a process this far behind is stuck: killed, restarted.
OUTBOX = 512


class Forwarded:
    """In fusion: a recomputation the query process forwarded, as a request that
    :class:`fusion_query.Recomputer` answers."""

    def __init__(self, qp: QueryProcess, rid: int):
        self._qp, self._rid = qp, rid

    def answer(self, replies: list) -> None:
        self._qp.send(("done", self._rid, replies, None, False))

    def fail(self, text: str) -> None:
        self._qp.send(("done", self._rid, None, text, text == self._qp.busy_text))


class ReportedRate:
    """Queries per second of the query process, from its reported ``queries`` counts, in the
    shape of :class:`common.RateMeter` for fusion's status (``rates_hz["queries"]``)."""

    def __init__(self):
        self._last: tuple[float, int] | None = None
        self.value = 0.0

    def report(self, queries: int, now: float) -> None:
        """``queries`` counted by ``now`` (monotonic s); a count that went down (a new process)
        only starts over."""
        if self._last is not None and now > self._last[0] and queries >= self._last[1]:
            self.value = (queries - self._last[1]) / (now - self._last[0])
        self._last = (now, queries)

    def rate(self) -> float:
        return self.value


class QueryProcess:
    """Fusion's side of its query process: starts it, hands it each latest (:meth:`serve`) and
    each answer computed ahead, recomputes what it forwards (``recompute``: the
    :class:`fusion_query.Recomputer`, ``answers``: fusion's AnswerCache, ``latest()``: the
    current latest), and restarts it when it dies. ``count(name)`` counts
    ``query_process_restarts``; :meth:`counters` are the process's, summed over restarts;
    ``info["query_process_pid"]`` (fusion's status) is the pid of the one running."""

    def __init__(
        self,
        args: argparse.Namespace,
        *,
        recompute,
        answers,
        latest: Callable[[], Latest | None],
        count: Callable[[str], None],
        busy_text: str,
        answer_before: float = 0.0,
        info: dict[str, str] | None = None,
    ):
        flags = {k: getattr(args, k, None) for k in TRANSPORT_FLAGS}
        stale_after = getattr(args, "stale_after", 0.0)
        self._init = (
            "init", flags, args.robot, busy_text, answer_before, args.verbose, stale_after
        )  # fmt: skip
        self._info = info if info is not None else {}
        self.busy_text = busy_text
        self._recompute, self._answers, self._latest, self._count = (
            recompute,
            answers,
            latest,
            count,
        )
        self._lock = threading.Lock()
        self._link: Link | None = None
        self.proc: subprocess.Popen | None = None
        self._tokens = itertools.count(1)
        self._recent: OrderedDict[int, Latest] = OrderedDict()
        self._last_latest: tuple | None = None
        self._base: Counter[str] = Counter()  # the counters of processes that died
        self._current: dict[str, int] = {}
        self._synced: dict[int, dict] = {}
        self._sync_cond = threading.Condition()
        self._sync_ids = itertools.count(1)
        self.rate = ReportedRate()  # queries per second (a new process's counts start at 0)
        self.ready = threading.Event()  # the current process serves the queryable
        self.zid: str | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        # (link, message) to send, by a thread of its own: fusion's threads never block on a
        # process that reads slowly.
        self._outbox: queue.Queue[tuple[Link, tuple] | None] = queue.Queue(maxsize=OUTBOX)

    # lifetime ---------------------------------------------------------------------------
    def start(self) -> None:
        self._spawn()
        self._thread = threading.Thread(target=self._run, name="query-process", daemon=True)
        self._thread.start()
        threading.Thread(target=self._send_loop, name="query-process-send", daemon=True).start()

    def _send_loop(self) -> None:
        while (item := self._outbox.get()) is not None:
            link, msg = item
            if link is self._link:  # not one for a process already replaced
                link.send(msg)

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair()
        with theirs:
            proc = subprocess.Popen(
                [sys.executable, "-m", CHILD, "--fd", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
            )
        link = Link(ours)
        link.send(self._init)
        with self._lock:
            self.ready.clear()
            self.proc, self._link = proc, link
            self._info["query_process_pid"] = str(proc.pid)
            if self._last_latest is not None:
                link.send(self._last_latest)
        log.info("query process started (pid %d)", proc.pid)

    def _run(self) -> None:
        """Read the process's messages; when it ends, restart it (with
        :func:`~wastedepth.supervise.restart_delay`'s backoff, see :data:`RESTART_BACKOFF_S`)."""
        deaths: deque[float] = deque(maxlen=32)
        while True:
            with self._lock:
                proc, link = self.proc, self._link
            self._read(link)
            link.close()
            try:
                code = proc.wait(5.0)
            except subprocess.TimeoutExpired:  # it closed the link yet lingers
                proc.kill()
                code = proc.wait()
            if self._closing.is_set():
                return
            with self._lock:
                self._base.update(self._current)
                self._current = {}
            deaths.append(now := time.monotonic())
            delay = restart_delay(
                deaths,
                now,
                backoff_s=RESTART_BACKOFF_S,
                max_backoff_s=RESTART_MAX_S,
                max_failures=None,
            )
            self._count("query_process_restarts")
            log.warning(
                "query process (pid %d) %s; restarting it in %.1f s",
                proc.pid,
                describe_exit(code),
                delay,
            )
            if self._closing.wait(delay):
                return
            self._spawn()

    def _read(self, link: Link) -> None:
        while True:
            try:
                msg = link.recv()
            except EOFError:
                return
            try:
                self._handle(msg)
            except Exception:  # a bug: logged, fusion goes on
                log.exception("query process message %r: handling failed", msg[0])

    def close(self, timeout: float = 5.0) -> None:
        """Close the link (the process then exits) and wait for it."""
        self._closing.set()
        with self._lock:
            proc, link = self.proc, self._link
        try:
            self._outbox.put_nowait(None)
        except queue.Full:
            pass  # the sender is stuck on a process that is being ended: its thread is a daemon
        if link is not None:
            link.close()
        if proc is not None:
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    # messages ---------------------------------------------------------------------------
    def send(self, msg: tuple) -> bool:
        """Queue ``msg`` for the process (never blocks); a process :data:`OUTBOX` messages
        behind is stuck: it is killed (``query_process_stuck``), and restarted."""
        with self._lock:
            link, proc = self._link, self.proc
        if link is None:
            return False
        try:
            self._outbox.put_nowait((link, msg))
        except queue.Full:
            self._count("query_process_stuck")
            log.warning("query process (pid %d) %d messages behind: killing it", proc.pid, OUTBOX)
            proc.kill()
            return False
        return True

    def serve(self, latest: Latest) -> None:
        """Hand ``latest`` over (named by a new token); the process answers from it once it
        has read it."""
        latest.token = next(self._tokens)
        msg = ("latest", latest.token, latest.encoded("msgpack"))
        with self._lock:
            self._recent[latest.token] = latest
            while len(self._recent) > RECENT:
                self._recent.popitem(last=False)
            self._last_latest = msg
        self.send(msg)

    def computed_ahead(self, latest: Latest, p: dict, replies: list) -> None:
        if latest.token:
            self.send(("answer", latest.token, p, replies))

    def _handle(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "recompute":
            self._recompute_for(*msg[1:])
        elif kind == "asked":
            self._recompute.asked(msg[1])
        elif kind == "counters":
            with self._lock:
                self._current = msg[1]
            self.rate.report(msg[1].get("queries", 0), time.monotonic())
        elif kind == "synced":
            with self._sync_cond:
                with self._lock:
                    self._current = msg[2]
                self._synced[msg[1]] = msg[2]
                self._sync_cond.notify_all()
        elif kind == "ready":
            self.zid = msg[1]
            self.ready.set()
            log.info("query process serves the queryable (zenoh id %s)", self.zid)
        else:
            log.warning("query process: unknown message %r", kind)

    def _recompute_for(self, rid: int, token: int, p: dict) -> None:
        with self._lock:
            latest = self._recent.get(token)
        latest = latest if latest is not None else self._latest()
        if latest is None:
            self.send(("done", rid, None, "no objects yet", False))
            return
        hit = self._answers.get(latest, p)
        if hit is not None:
            self._count("recompute_cached")
            self.send(("done", rid, hit, None, False))
            return
        if not self._recompute.submit(Forwarded(self, rid), latest, p):
            self.send(("done", rid, None, self.busy_text, True))

    # status -----------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        """The query process's counters (those of processes that died included)."""
        with self._lock:
            out = Counter(self._base)
            out.update(self._current)
        return dict(out)

    def sync(self, timeout: float = 10.0) -> dict[str, int]:
        """Wait until the process has handled every message sent before this call; its
        counters then (summed over restarts). WastedepthError when it does not answer."""
        n = next(self._sync_ids)
        with self._sync_cond:
            if not self.send(("sync", n)) or not self._sync_cond.wait_for(
                lambda: n in self._synced, timeout
            ):
                raise WastedepthError(f"the query process did not answer within {timeout} s")
            self._synced.pop(n)
        return self.counters()
