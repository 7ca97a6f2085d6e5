"""The fusion service's query endpoint, without Zenoh: what a query may ask, and who answers.

- :func:`~wastedepth.services.fusion_objects.needs_recompute` (beside the parameters it reads):
  whether a query asks for another method or shrink than published.
- :class:`AnswerCache`: the answers given for the latest objects, by their exact parameters, so
  that a thousand clients asking for the same method recompute it once per frame (answers are
  deterministic for one frame and one parameter set).
- :class:`Coalescer`: queries asking what is being recomputed wait for that one result
  instead of each queueing its own.
- :class:`BoundedWorker`: the threads that recompute, with a bounded backlog: a query that
  finds it full is answered ``busy`` at once instead of timing out behind the others.
- :class:`HotParams` + :class:`Recomputer`: the recomputing parameter sets asked lately are
  computed for each new frame as soon as it is published, before their queries come, so that
  those queries find their answer cached (or join the computation under way) instead of
  waiting for a fresh estimation each.
- :class:`QueryEndpoint`: how one query is answered (checks, cache, at once or recomputed),
  the same in fusion's own queryable and in its query process (:mod:`query_process`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from wastedepth.schemas import keys
from wastedepth.services.fusion_objects import (
    Latest,
    needs_recompute,
    parse_query_params,
    query_answer,
    stale_copy,
)

from wastedepth.errors import InputError, WastedepthError

log = logging.getLogger(__name__)


def params_key(p: dict) -> tuple | None:
    """A hashable key of parsed parameters whose answer depends only on the latest objects;
    None with ``max_age`` (the answer depends on when it is asked)."""
    return None if "max_age" in p else tuple(sorted(p.items()))


class Coalescer:
    """Requests waiting for a result being computed, by key (thread-safe, bounded).

    :meth:`join` says whether the caller starts the computation (``"first"``), waits for one
    already running (``"joined"``: the request is kept) or is refused (``"full"``: more than
    ``max_waiting`` wait already); :meth:`finish` hands over the requests to answer.
    """

    def __init__(self, max_waiting: int = 1024):
        self._d: dict[object, list] = {}
        self._max = max_waiting
        self._lock = threading.Lock()

    def join(self, key, req) -> str:
        with self._lock:
            waiting = self._d.get(key)
            if waiting is None:
                self._d[key] = [req]
                return "first"
            if len(waiting) >= self._max:
                return "full"
            waiting.append(req)
            return "joined"

    def finish(self, key) -> list:
        with self._lock:
            return self._d.pop(key, [])

    def admit(self, key, req, count: Callable[[str, int], None]) -> bool | None:
        """:meth:`join` for a recomputing query ``req`` (or :data:`PRECOMPUTE`): None when the
        caller starts the computation (also when ``key`` is None: nothing to share), True when
        it joined one under way (a query is counted ``recompute_joined``), False when too many
        wait already."""
        if key is None:
            return None
        joined = self.join(key, req)
        if joined == "joined" and req is not PRECOMPUTE:
            count("recompute_joined", 1)
        return None if joined == "first" else joined == "joined"


class AnswerCache:
    """Answers given for the latest objects, by their exact parameters (those without
    ``max_age``, whose answer depends on when it is asked); at most ``size``. Thread-safe.

    :meth:`advance` (a new latest) empties it; an answer computed for a latest that is no
    longer the current one is not kept (a slow recomputation for the frame before must not
    evict the answers for this one). Without any :meth:`advance`, the first :meth:`put` of
    another latest advances to it.
    """

    def __init__(self, size: int = 32):
        self._latest: object = None
        self._d: OrderedDict[tuple, list] = OrderedDict()
        self._size = size
        self._lock = threading.Lock()
        self._advanced = False

    def advance(self, latest) -> None:
        """``latest`` is now the one answered: the answers for any other are dropped."""
        with self._lock:
            self._advanced = True
            if latest is not self._latest:
                self._latest = latest
                self._d.clear()

    def get(self, latest, p: dict) -> list | None:
        key = params_key(p)
        with self._lock:
            if key is None or latest is not self._latest:
                return None
            return self._d.get(key)

    def answers_for(self, latest) -> dict[tuple, list]:
        """The answers kept for ``latest``, by :func:`params_key` (empty when it is not the
        current one)."""
        with self._lock:
            return dict(self._d) if latest is self._latest else {}

    def put(self, latest, p: dict, answer: list) -> None:
        key = params_key(p)
        if key is None:
            return
        with self._lock:
            if latest is not self._latest:
                if self._advanced:
                    return
                self._latest = latest
                self._d.clear()
            self._d[key] = answer
            while len(self._d) > self._size:
                self._d.popitem(last=False)


class BoundedWorker:
    """``threads`` daemon threads running submitted jobs, at most ``backlog`` waiting.

    :meth:`submit` never blocks: it returns False when the backlog is full, so that the caller
    (a Zenoh callback) answers ``busy`` at once. A job's exceptions are its own to handle.
    """

    def __init__(self, name: str, threads: int = 1, backlog: int = 8):
        self._q: queue.Queue[Callable[[], None] | None] = queue.Queue(maxsize=backlog)
        self._threads = [
            threading.Thread(target=self._run, name=f"{name}-{i}", daemon=True)
            for i in range(threads)
        ]
        for t in self._threads:
            t.start()

    def submit(self, job: Callable[[], None]) -> bool:
        try:
            self._q.put_nowait(job)
        except queue.Full:
            return False
        return True

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            try:
                job()
            except Exception:  # a job's own errors are its to count; the thread goes on
                log.exception("%s job failed", threading.current_thread().name)

    def close(self, timeout: float = 2.0) -> None:
        """Stop the threads once the jobs already waiting are done."""
        for _ in self._threads:
            try:
                self._q.put(None, timeout=timeout)
            except queue.Full:
                break
        for t in self._threads:
            t.join(timeout)

    def waiting(self) -> int:
        """Jobs submitted and not yet started (approximate: other threads move it)."""
        return self._q.qsize()

    @property
    def backlog(self) -> int:
        return self._q.maxsize


class HotParams:
    """The recomputing parameter sets (parsed, as :func:`params_key` keys them) asked within
    the last ``horizon_s`` seconds, at most ``size`` of them, the most recently asked kept.
    Thread-safe; the clock is ``time.monotonic`` unless told."""

    def __init__(self, size: int = 4, horizon_s: float = 2.0):
        self._d: OrderedDict[tuple, tuple[dict, float]] = OrderedDict()
        self._size, self._horizon = size, horizon_s
        self._lock = threading.Lock()

    def asked(self, p: dict, now: float | None = None) -> None:
        key = params_key(p)
        if key is None or self._size < 1:
            return
        now = time.monotonic() if now is None else now
        with self._lock:
            self._d[key] = (p, now)
            self._d.move_to_end(key)
            while len(self._d) > self._size:
                self._d.popitem(last=False)

    def recent(self, now: float | None = None) -> list[dict]:
        """The parameter sets asked within the horizon, the most recent first."""
        now = time.monotonic() if now is None else now
        with self._lock:
            for key in [k for k, (_, t) in self._d.items() if now - t > self._horizon]:
                del self._d[key]
            return [p for p, _ in reversed(self._d.values())]


class _Precompute:
    """The placeholder request of a computation started for a new frame, before any query."""

    def answer(self, replies) -> None:
        pass

    def fail(self, text: str) -> None:
        pass


PRECOMPUTE = _Precompute()


class Recomputer:
    """Recomputing queries: coalesced by (latest, parameters), run on ``worker``, answered
    ``busy`` at once when it is full, and computed ahead for the parameter sets asked lately.

    ``compute(latest, p)`` returns the replies (and caches them); :meth:`submit` takes a query
    that needs it (False: the worker is full, the caller answers ``busy``); :meth:`new_latest`
    is told each new latest and starts the computations of :class:`HotParams`' sets for it,
    using at most half of the worker's backlog, so that real queries keep room. A computation
    for a latest already replaced, that no query waits for, is skipped. :meth:`asked` is told
    every recomputing query, answered from the cache or not (what is asked stays hot).
    ``count(name, n)`` counts ``queries_busy``, ``recompute_joined`` (a query that joined a
    computation under way), ``recompute_queued`` (one that queued its own), ``precomputed`` and
    ``precompute_skipped``;
    ``internal(p, e)`` an unexpected exception of ``compute`` for ``p`` (a bug: the queries get
    an error, the worker goes on); ``ahead(latest, p, replies)``, when given, is told each answer
    computed ahead (fusion hands it to its query process).
    """

    def __init__(
        self,
        compute: Callable[[object, dict], list],
        worker: BoundedWorker,
        *,
        busy_text: str,
        count: Callable[[str, int], None],
        internal: Callable[[dict, Exception], None],
        hot: HotParams | None = None,
        ahead: Callable[[object, dict, list], None] | None = None,
    ):
        self._compute, self.worker, self._ahead = compute, worker, ahead
        self.busy_text, self._count, self._internal = busy_text, count, internal
        self.hot = hot if hot is not None else HotParams()
        self.coalescer = Coalescer()
        self._current: object = None

    def submit(self, req, latest, p: dict) -> bool:
        """Answer ``req`` (later) with ``compute(latest, p)``; False when the worker is full
        (``req`` is then the caller's to answer busy; queries that joined it are answered busy
        here)."""
        key = params_key(p)
        key = None if key is None else (latest, key)
        if (shared := self.coalescer.admit(key, req, self._count)) is not None:
            return shared
        if self.worker.submit(lambda: self._run(key, req, latest, p)):
            self._count("recompute_queued", 1)
            return True
        others = [r for r in self.coalescer.finish(key) if r is not req] if key else []
        others = [r for r in others if r is not PRECOMPUTE]
        for r in others:
            r.fail(self.busy_text)
        if others:
            self._count("queries_busy", len(others))
        return False

    def asked(self, p: dict) -> None:
        """A query asked to recompute ``p`` (keeps it among the sets computed ahead)."""
        self.hot.asked(p)

    def new_latest(self, latest) -> None:
        """``latest`` is served from now on: compute the lately asked parameter sets for it."""
        self._current = latest
        room = self.worker.backlog // 2
        for p in self.hot.recent():
            if self.worker.waiting() >= room:
                return
            key = (latest, params_key(p))
            if self.coalescer.join(key, PRECOMPUTE) != "first":
                continue
            if not self.worker.submit(lambda key=key, p=p: self._run(key, PRECOMPUTE, latest, p)):
                for r in self.coalescer.finish(key):
                    if r is not PRECOMPUTE:
                        r.fail(self.busy_text)
                        self._count("queries_busy", 1)
                return

    def _run(self, key, req, latest, p: dict) -> None:
        """On the worker: compute once, answer ``req`` and the queries that joined it."""
        reqs = None
        if req is PRECOMPUTE and latest is not self._current:
            reqs = [r for r in self.coalescer.finish(key) if r is not PRECOMPUTE]
            if not reqs:
                self._count("precompute_skipped", 1)
                return  # queries that joined it meanwhile are answered below
        try:
            result, error = self._compute(latest, p), None
        except WastedepthError as e:
            result, error = None, str(e)
        except Exception as e:  # a bug: counted by the service, answered, the worker goes on
            self._internal(p, e)
            result, error = None, f"internal error: {type(e).__name__}"
        if req is PRECOMPUTE:
            if error is None and self._ahead is not None:
                self._ahead(latest, p, result)  # before it counts: a test waits for the count
            self._count("precomputed", 1)
        if reqs is None:
            reqs = [req] if key is None else self.coalescer.finish(key)
        for r in reqs:
            if error is None:
                r.answer(result)
            else:
                r.fail(error)


class QueryBusy(InputError):
    """The recomputing worker is full: the query is answered ``busy`` instead of waiting."""


class QueryEndpoint:
    """How a query on ``keys.query_objects(robot)`` is answered, wherever it is served.

    :meth:`on_query` checks the parameters, answers from the latest (:meth:`serve`) at once
    (a plain or filtered query: an encoding at most), from the :class:`AnswerCache`, or hands a
    recomputing one to ``recompute(req, latest, p)`` (False: nothing can take it now, the query
    is answered ``busy_text``; ``req`` :data:`PRECOMPUTE`: computed for the queries to come,
    nobody waits); ``asked(p)`` is told every recomputing query, cached or not.

    With ``answer_before`` > 0 s (fusion computes the sets asked lately ahead for each new
    frame), a recomputing query that finds no answer for the newest frame yet is answered at
    once with the newest one given for an earlier frame (``recompute_before``; its ``frame_id``
    and ``stamp_ns`` say which), if that frame was the newest at most ``answer_before`` s ago
    (fusion: its ``--stale-after``) and neither is stale, instead of waiting for the estimation
    under way: usually one frame behind (67 ms at 15 FPS), rather than tens of ms more wait on
    a loaded machine.

    With ``stale_after`` > 0 s (fusion: its ``--stale-after``), a query finding the latest
    served that long ago, and not marked stale, is answered from its stale copy (``stale``
    set), which is served from then on: the fusion worker that marks it stale may itself be
    what is stuck (issue 24: one message held it for minutes while queries said fresh).

    ``pipeline()`` is the DepthPipeline that recomputes (None where there is none: fusion's
    query process only filters and encodes). ``count(name, n)`` counts ``queries``,
    ``recompute_cached``, ``recompute_before`` and ``queries_busy``.
    """

    def __init__(
        self,
        robot: str,
        *,
        recompute: Callable[[object, object, dict], bool],
        asked: Callable[[dict], None],
        count: Callable[[str, int], None],
        busy_text: str,
        pipeline: Callable[[], object] = lambda: None,
        answer_before: float = 0.0,
        stale_after: float = 0.0,
    ):
        self.robot, self.key = robot, keys.query_objects(robot)
        self._recompute, self._asked, self._count = recompute, asked, count
        self.busy_text, self._pipeline = busy_text, pipeline
        self.answer_before, self.stale_after = answer_before, stale_after
        self.answers = AnswerCache()
        self.latest = None
        self._serving = threading.Lock()  # serve() against the stale copy's swap
        # params_key -> (replies, when their latest stopped being the newest): earlier frames'.
        self._before: dict[tuple, tuple[list, float]] = {}

    def serve(self, latest) -> None:
        """Queries are answered from ``latest`` (a :class:`fusion_objects.Latest`) from now on."""
        with self._serving:
            self._serve(latest)

    def _serve(self, latest) -> None:
        old = self.latest
        if self.answer_before and old is not None and not old.msg.stale:
            t = time.monotonic()  # when ``old`` stops being the newest
            self._before = {
                **{k: v for k, v in self._before.items() if t - v[1] <= self.answer_before},
                **{k: (v, t) for k, v in self.answers.answers_for(old).items()},
            }
        else:
            self._before = {}
        self.latest = latest
        self.answers.advance(latest)

    def on_query(self, req) -> list[tuple[str, bytes, str]] | None:
        """The replies of ``req`` (a transport Request), or None: answered later by whoever
        recomputes; InputError (a reply error) for a bad parameter or no objects yet."""
        p = parse_query_params(req.params)
        latest = self.current()
        if latest is None:
            raise InputError(f"{self.robot}: no objects yet")
        self._count("queries", 1)
        recompute = needs_recompute(latest.msg, p)
        if recompute:
            self._asked(p)
        hit = self.answers.get(latest, p)
        if hit is not None:
            if recompute:
                self._count("recompute_cached", 1)
            return hit
        if not recompute:
            return self.answer(latest, p)
        before = self._before.get(params_key(p)) if not latest.msg.stale else None
        if before is not None and time.monotonic() - before[1] <= self.answer_before:
            self._recompute(PRECOMPUTE, latest, p)  # for the queries to come
            self._count("recompute_before", 1)
            return before[0]
        if not self._recompute(req, latest, p):
            self._count("queries_busy", 1)
            raise QueryBusy(self.busy_text)
        return None

    def current(self, now: float | None = None):
        """The latest to answer from at ``now`` (monotonic s): the one served, or its stale
        copy once it was served ``stale_after`` ago (see the class docstring)."""
        latest = self.latest
        if latest is None or not self.stale_after or latest.msg.stale:
            return latest
        now = time.monotonic() if now is None else now
        if now - latest.published_mono <= self.stale_after:
            return latest
        with self._serving:
            if self.latest is latest:  # else a newer one came meanwhile: answer from it
                old = latest
                self._serve(
                    Latest(
                        stale_copy(old.msg, time.time_ns()),
                        old.fused,
                        old.dets,
                        old.published_mono,
                        token=old.token,
                    )
                )
            return self.latest

    def answer(self, latest, p: dict) -> list[tuple[str, bytes, str]]:
        """The replies answering ``p`` from ``latest`` (recomputed with :meth:`pipeline` when
        ``p`` asks another method or shrink), kept in the cache."""
        payload, enc = query_answer(latest, p, self._pipeline(), time.time_ns())
        out = [(self.key, payload, enc)]
        self.answers.put(latest, p, out)
        return out
