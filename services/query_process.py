"""Fusion's query process: the queryable ``wastedepth/<robot>/query/objects`` served by a
process of its own, so that a query never waits for the GIL behind fusion's frame work or its
recomputations, and a query flood cannot slow fusion's objects.

Fusion (:class:`query_parent.QueryProcess`) starts it as ``python -m
wastedepth.services.query_process --fd N``; N is its end of a local socket pair, the only link
between the two (pickled tuples, see :class:`query_link.Link`). Over it fusion sends its own
Zenoh flags (the same endpoints and TLS identity, so the ACL sees the same robot; the process
listens nowhere), then each new latest (the ObjectDepths payload it published) and each answer
it computed ahead for the parameter sets asked lately. The process answers plain, filtered and
cached queries itself (:class:`fusion_query.QueryEndpoint`, the same code as fusion's in-process
queryable) and forwards a recomputing miss, once per frame and parameter set however many ask
(:class:`Forwarder`), to fusion's :class:`fusion_query.Recomputer`, whose answer (or ``busy``
when its worker is full) it hands to every query waiting for it. Its counters (``queries``,
``queries_busy``, ``recompute_cached``, ``recompute_joined``, ``recompute_forwarded``) reach
fusion's status, and so do the queries it refused (``refused_queries``: a payload, an unknown or
bad parameter, ...). It exits when the link closes: fusion stopped or was killed (``kill -9``
included); fusion restarts a process that died, after a backoff (``query_process_restarts``,
logged). This module is the process's side; fusion's is :mod:`query_parent`, the link
:mod:`query_link`.

Messages, fusion -> process: ``("init", flags, robot, busy_text, answer_before, verbose,
stale_after)``,
``("latest", token, payload)``, ``("answer", token, p, replies)``, ``("done", rid, replies,
error, busy)``, ``("sync", n)``. Process -> fusion: ``("ready", zid)``, ``("asked", p)``,
``("recompute", rid, token, p)``, ``("counters", counters)``, ``("synced", n, counters)``.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import os
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable

from wastedepth.schemas import keys
from wastedepth.schemas.codec import decode
from wastedepth.schemas.messages import ObjectDepthsMsg
from wastedepth.services.common import open_transport, setup_logging
from wastedepth.services.fusion_objects import Latest
from wastedepth.services.fusion_query import Coalescer, QueryEndpoint, params_key
from wastedepth.services.query_link import REFUSED_PREFIX, Link

from wastedepth.errors import WastedepthError

log = logging.getLogger("wastedepth.fusion.query")

REPORT_PERIOD_S = 0.5  # the process reports its counters this often
ASKED_PERIOD_S = 0.5  # a parameter set asked again is told to fusion at most this often


class Forwarder:
    """In the query process: recomputing misses sent to fusion, at most one per (latest token,
    parameters) at a time; the queries asking the same wait for that one (``recompute_joined``).
    :meth:`submit` is :class:`QueryEndpoint`'s ``recompute``; :meth:`done` hands fusion's answer
    to every query waiting for it and keeps it in ``cache``."""

    def __init__(self, link: Link, cache, count: Callable[[str, int], None]):
        self._link, self._cache, self._count = link, cache, count
        self.coalescer = Coalescer()
        self._ids = itertools.count(1)
        self._pending: dict[int, tuple] = {}
        self._lock = threading.Lock()

    def submit(self, req, latest: Latest, p: dict) -> bool:
        pk = params_key(p)
        key = None if pk is None else (latest.token, pk)
        if (shared := self.coalescer.admit(key, req, self._count)) is not None:
            return shared
        rid = next(self._ids)
        with self._lock:
            self._pending[rid] = (key, req, latest, p)
        if not self._link.send(("recompute", rid, latest.token, p)):
            self.done(rid, None, "fusion is gone", False)
            return True
        self._count("recompute_forwarded", 1)
        return True

    def done(self, rid: int, replies: list | None, error: str | None, busy: bool) -> None:
        with self._lock:
            key, req, latest, p = self._pending.pop(rid)
        reqs = [req] if key is None else self.coalescer.finish(key)
        if replies is not None:
            self._cache.put(latest, p, replies)
        if busy:
            self._count("queries_busy", len(reqs))
        for r in reqs:
            if replies is not None:
                r.answer(replies)
            else:
                r.fail(error)


class QueryServer:
    """The query process's state: the latest handed over, the answer cache, the counters, and
    the messages from fusion (:meth:`handle`)."""

    def __init__(
        self,
        link: Link,
        robot: str,
        busy_text: str,
        answer_before: float = 0.0,
        stale_after: float = 0.0,
    ):
        self.link = link
        self.counters: Counter[str] = Counter()
        # the session's queries refused by reason (Transport.refused_queries, once it is open)
        self.refused: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._asked: dict[tuple, float] = {}
        self.endpoint = QueryEndpoint(
            robot,
            recompute=lambda req, latest, p: self.forwarder.submit(req, latest, p),
            asked=self.asked,
            count=self.count,
            busy_text=busy_text,
            answer_before=answer_before,
            stale_after=stale_after,
        )
        self.forwarder = Forwarder(link, self.endpoint.answers, self.count)

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    def snapshot(self) -> dict[str, int]:
        """The counters, and the refused queries as ``refused_queries/<reason>``."""
        with self._lock:
            out = dict(self.counters)
        out.update({REFUSED_PREFIX + k: v for k, v in list(self.refused.items())})
        return out

    def asked(self, p: dict) -> None:
        """A recomputing query asked ``p``: told to fusion (it computes ``p`` ahead for the next
        frames), at once when it is new, then at most every :data:`ASKED_PERIOD_S`."""
        key, now = params_key(p), time.monotonic()
        if key is None or now - self._asked.get(key, -1e9) < ASKED_PERIOD_S:
            return
        if len(self._asked) > 256:
            self._asked.clear()
        self._asked[key] = now
        self.link.send(("asked", p))

    def handle(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "latest":
            _, token, payload = msg
            obj = decode(payload, ObjectDepthsMsg)
            latest = Latest(obj, None, None, time.monotonic(), {"msgpack": payload}, token)
            self.endpoint.serve(latest)
        elif kind == "answer":
            _, token, p, replies = msg
            latest = self.endpoint.latest
            if latest is not None and latest.token == token:
                self.endpoint.answers.put(latest, p, replies)
        elif kind == "done":
            self.forwarder.done(*msg[1:])
        elif kind == "sync":
            self.link.send(("synced", msg[1], self.snapshot()))
        else:
            log.warning("query process: unknown message %r from fusion", kind)

    def report_loop(self, stop: threading.Event) -> None:
        while not stop.wait(REPORT_PERIOD_S):
            if not self.link.send(("counters", self.snapshot())):
                return


def serve(
    link: Link,
    flags: dict,
    robot: str,
    busy_text: str,
    answer_before: float,
    stale_after: float = 0.0,
) -> int:
    """Open the session (fusion's flags, listening nowhere), serve the queryable, and handle
    fusion's messages until the link closes. They are read from the start, so that the end of
    the link ends the process even while it waits for the router to take its session."""
    ns = argparse.Namespace(**flags)
    ns.cfg = [*(ns.cfg or []), "listen/endpoints:[]"]
    server = QueryServer(link, robot, busy_text, answer_before, stale_after)
    gone = threading.Event()
    session_open = threading.Event()

    def read() -> None:
        while True:
            try:
                msg = link.recv()
            except EOFError:
                break
            try:
                server.handle(msg)
            except Exception:  # a bug: logged, the process goes on serving
                log.exception("query process: handling %r failed", msg[0])
        gone.set()
        if not session_open.is_set():  # still retrying to connect: nothing to close
            os._exit(0)

    threading.Thread(target=read, name="link", daemon=True).start()
    with open_transport(ns, log) as t:
        session_open.set()
        server.refused = t.refused_queries
        t.queryable(keys.query_objects(robot), server.endpoint.on_query)
        link.send(("ready", t.zid))
        threading.Thread(target=server.report_loop, args=(gone,), daemon=True).start()
        gone.wait()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wastedepth-fusion-query", description=__doc__.splitlines()[0])
    p.add_argument("--fd", type=int, required=True, help="fusion's end of the link (inherited)")
    args = p.parse_args(argv)
    # Fusion ends this process by closing the link; a Ctrl-C to the group is fusion's to handle.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    link = Link(socket.socket(fileno=args.fd))
    try:
        kind, flags, robot, busy_text, answer_before, verbose, stale_after = link.recv()
    except EOFError:
        return 0
    setup_logging(verbose)
    if kind != "init":
        log.error("query process: expected init from fusion, got %r", kind)
        return 2
    try:
        return serve(link, flags, robot, busy_text, answer_before, stale_after)
    except WastedepthError as e:
        log.error("query process: %s", e)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
