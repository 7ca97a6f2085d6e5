"""The Zenoh session wrapper: :class:`Transport` and its publishers, subscribers, queryables.

:class:`Transport` is an open session with typed helpers: publish a message, subscribe with a
decoded callback, subscribe into a :class:`~wastedepth.transport.delivery.LatestSlot` (latest
sample wins per key), serve a queryable, query, liveliness tokens and subscribers.

Shared memory (``publisher(key, shm=True)``): a big payload is written once into a buffer of the
session's Zenoh SHM provider (zenoh-python 1.x ``zenoh.shm``, POSIX shared memory) and published
as that buffer; a subscriber on the same host that has SHM enabled (Zenoh's default) maps it
instead of receiving the bytes through a socket, and one that cannot (another host, SHM off)
gets the same bytes over the network: Zenoh chooses per link, by itself. The payload is the same
msgpack either way. ``Transport.paths`` counts the big payloads received by each path.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import zenoh

from wastedepth.errors import ConfigError, QueryRefused, WastedepthError
from wastedepth.schemas.codec import encode
from wastedepth.schemas.messages import Message
from wastedepth.transport.delivery import LatestSlot, Received, Rejects

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

MSGPACK = "application/msgpack"
# Payloads at least this big are sent with congestion control BLOCK, from a sender thread (see
# :class:`LargeSender`): under DROP, Zenoh gives a fragmented message 50 ms
# (transport/link/tx/queue/congestion_control/drop/max_wait_before_drop_fragments) to get all
# its 64 KB batches through a queue of 2 of them, hop by hop, and silently drops it if not: on
# 2 loaded cores 1 in 5 16 MB payloads and 4 in 5 32 MB ones vanished through one router.
LARGE_PAYLOAD = 1 << 20
# Payloads from this size go through shared memory on a publisher that asks for it (smaller ones
# cost more to allocate than to copy) and are counted by path on receipt.
SHM_MIN_BYTES = 64 * 1024
# Per session. A subscriber copies a payload out at receipt (``Rejects.decode``), so a buffer
# lives from its put to its last subscriber's callback: ~10 camera frames of 1.5 MB in flight.
# Every page of the pool ends up touched (buffers are taken in turn), and counted in the RSS of
# the publisher and of each subscriber that maps it: 64 MB cost one robot 128 MB (issue 25). A
# put that finds the pool full goes over the network instead (``Publisher.shm_full``).
SHM_POOL_BYTES = 16 * 1024 * 1024
# The longest parameter string a query may carry (``method=...;shrink=...``: tens of bytes).
MAX_QUERY_PARAMETERS = 4096


# --------------------------------------------------------------------------- queries


@dataclass(frozen=True)
class Request:
    """A query received by a queryable: the selector's key and its parameters as a dict.

    A handler that cannot answer at once (it queues the work) returns None and later calls
    :meth:`answer` or :meth:`fail`, once, from any thread: that ends the query for its querier.
    """

    key: str
    params: dict[str, str]
    selector: str
    query: object = field(default=None, repr=False, compare=False)

    def answer(self, replies: list[tuple[str, bytes, str]]) -> None:
        """Send ``[(key, payload, encoding)]`` and end the query."""
        with self.query:
            for rkey, payload, enc in replies:
                self.query.reply(rkey, payload, encoding=zenoh.Encoding(enc or MSGPACK))

    def fail(self, text: str) -> None:
        """Send an error reply carrying ``text`` and end the query."""
        with self.query:
            self.query.reply_err(text.encode())


def query_refusal(query: zenoh.Query) -> QueryRefused | None:
    """Why ``query`` is refused before any handler parses or queues it, or None: a wastedepth
    query carries parameters, never a payload or an attachment, and its parameters fit
    :data:`MAX_QUERY_PARAMETERS` bytes (issue 24: 600 KB query payloads from many client
    sessions grew the router and the query process by hundreds of MB)."""
    if query.payload is not None and len(query.payload):
        return QueryRefused("payload", "a query carries parameters, not a payload")
    if query.attachment is not None and len(query.attachment):
        return QueryRefused("attachment", "a query carries no attachment")
    if len(str(query.parameters)) > MAX_QUERY_PARAMETERS:
        return QueryRefused(
            "parameters_too_long", f"query parameters over {MAX_QUERY_PARAMETERS} bytes"
        )
    return None


def parse_parameters(text: str) -> dict[str, str]:
    """``"method=median;shrink=0.3"`` (zenoh) or ``"a=1&b=2"`` (URL style) -> dict."""
    out: dict[str, str] = {}
    for part in text.replace("&", ";").split(";"):
        if part:
            k, _, v = part.partition("=")
            out[k.strip()] = v.strip()
    return out


@dataclass(frozen=True)
class Reply:
    """One reply to a query: a payload from ``key``, or an error text."""

    key: str
    payload: bytes | None
    error: str | None = None
    encoding: str = ""
    replier: str | None = None  # the Zenoh id of the session that answered


# --------------------------------------------------------------------------- session


class Transport:
    """One open Zenoh session with wastedepth's typed helpers. Use as a context manager."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._declared: list = []
        self._senders: list[LargeSender] = []
        # Payloads this session's publishers dropped, by key (see LargeSender): for status.
        self.dropped_payloads: Counter[str] = Counter()
        self._shm = None
        self.paths: Counter[str] = Counter()  # big payloads received: "shm" or "net"
        # Queries refused, by reason: before their handler saw them (see query_refusal), or by
        # the handler for what they ask (a QueryRefused: an unknown or bad parameter).
        self.refused_queries: Counter[str] = Counter()

    @classmethod
    def open(cls, conf: zenoh.Config | None = None) -> Transport:
        try:
            return cls(zenoh.open(conf if conf is not None else zenoh.Config()))
        except zenoh.ZError as e:
            raise ConfigError(f"cannot open the zenoh session: {e}") from None

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        # A sender still in a blocking put (a subscriber that stopped reading) holds its
        # publisher: undeclaring it under the put raises "Already borrowed" (the session would
        # stay open and the process hang at exit). Closing the session ends that put instead.
        busy = {id(s.publisher) for s in self._senders if not s.close()}
        for d in reversed(self._declared):
            if id(d) in busy:
                log.warning("closing while a large payload is still being sent: it is dropped")
                continue
            try:
                d.undeclare()
            except zenoh.ZError as e:  # already gone with a closing session
                log.debug("undeclare: %s", e)
        self._declared.clear()
        if not self.session.is_closed():
            try:
                self.session.close()
            except zenoh.ZError as e:  # a link to a peer that stopped reading never flushed
                log.warning("closing the zenoh session: %s", e)

    @property
    def zid(self) -> str:
        return str(self.session.zid())

    def connected(self) -> list[str]:
        """Zenoh ids of the routers and peers this session is connected to now."""
        info = self.session.info
        return [str(z) for z in (*info.routers_zid(), *info.peers_zid())]

    def _keep(self, entity):
        self._declared.append(entity)
        return entity

    # publish -------------------------------------------------------------------------------
    def publisher(self, key: str, express: bool = True, shm: bool = False) -> Publisher:
        """A publisher of messages on ``key``: congestion drops, so a slow link never blocks the
        caller; payloads of :data:`LARGE_PAYLOAD` or more go through a :class:`LargeSender`
        (delivered, or dropped by it, counted and logged, never lost unseen). With ``shm``,
        payloads of :data:`SHM_MIN_BYTES` or more are published from shared memory."""
        pub = self.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(MSGPACK),
            congestion_control=zenoh.CongestionControl.DROP,
            express=express,
        )

        def large() -> LargeSender:
            big = self.session.declare_publisher(
                key,
                encoding=zenoh.Encoding(MSGPACK),
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_LOW,
            )
            sender = LargeSender(self._keep(big), key, self.dropped_payloads)
            self._senders.append(sender)
            return sender

        return Publisher(self._keep(pub), key, large, self._shm_provider() if shm else None)

    def _shm_provider(self):
        """The session's SHM provider (created on first use; None where Zenoh offers none)."""
        if self._shm is None:
            try:
                self._shm = zenoh.shm.ShmProvider.default_backend(SHM_POOL_BYTES)
            except zenoh.ZError as e:
                log.warning("no shared memory provider (%s): publishing over the network", e)
                self._shm = False
        return self._shm or None

    def _count_path(self, payload) -> None:
        if len(payload) >= SHM_MIN_BYTES:
            self.paths["shm" if payload.as_shm() is not None else "net"] += 1

    def put(self, key: str, msg: Message | bytes) -> None:
        """One-off publication of a message (or of raw bytes, for tests of bad payloads); a
        large one blocks until Zenoh has queued it rather than vanish."""
        payload = msg if isinstance(msg, bytes | bytearray) else encode(msg)
        cc = zenoh.CongestionControl.BLOCK if len(payload) >= LARGE_PAYLOAD else None
        self.session.put(
            key, bytes(payload), encoding=zenoh.Encoding(MSGPACK), congestion_control=cc
        )

    # subscribe -----------------------------------------------------------------------------
    def subscribe(
        self, key: str, model: type[M], callback: Callable[[str, M], None], rejects: Rejects
    ) -> None:
        """Call ``callback(key, message)`` in zenoh's thread for every valid message on ``key``.

        For small, low-rate messages (calibration, scans, detections, status); big streams go
        through :meth:`subscribe_latest`. Exceptions from ``callback`` are counted in
        ``rejects`` as ``internal`` and logged, not raised.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            self._count_path(sample.payload)
            msg = rejects.decode(sample.payload, model, k)
            if msg is None:
                return
            try:
                callback(k, msg)
            except Exception as e:  # a bug in one callback must not kill zenoh's thread
                rejects.count("internal", f"{k}: subscriber callback failed: {e!r}", exc_info=True)

        self._keep(self.session.declare_subscriber(key, on_sample))

    def subscribe_latest(
        self,
        key: str,
        model: type[Message] | None,
        rejects: Rejects | None,
        slot: LatestSlot | None = None,
    ) -> LatestSlot:
        """Deliver samples of ``key`` into a :class:`LatestSlot` (latest wins per key).

        With ``model``, each payload is decoded and validated in the callback (msgpack and
        pydantic only: a fraction of a millisecond for a camera frame) and only valid messages
        enter the slot, so a malformed sample is counted in ``rejects`` and never displaces a
        good one; without, the raw bytes are stored.
        """
        slot = slot or LatestSlot()

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            now = time.time_ns()
            value = sample.payload
            self._count_path(value)
            if model is not None:
                value = rejects.decode(value, model, k)
                if value is None:
                    return
            else:
                value = value.to_bytes()
            slot.put(Received(k, value, now))

        self._keep(self.session.declare_subscriber(key, on_sample))
        return slot

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        """``callback(key, payload)`` for every sample on ``key`` (monitoring tools)."""

        def on_sample(sample: zenoh.Sample) -> None:
            self._count_path(sample.payload)
            callback(str(sample.key_expr), sample.payload.to_bytes())

        self._keep(self.session.declare_subscriber(key, on_sample))

    # query ---------------------------------------------------------------------------------
    def queryable(
        self, key: str, handler: Callable[[Request], list[tuple[str, bytes, str]] | None]
    ) -> None:
        """Serve queries on ``key``: ``handler(request)`` returns ``[(key, payload, encoding)]``,
        or None when it answers later through :meth:`Request.answer` / :meth:`Request.fail`.

        A handler that raises a WastedepthError (bad parameter) answers with a reply error
        carrying the message; a QueryRefused among them, and every query refused before the
        handler (:func:`query_refusal`), is counted in :attr:`refused_queries` by its reason.
        Other exceptions are logged and answered with an error too.
        """

        def on_query(query: zenoh.Query) -> None:
            refused = query_refusal(query)
            if refused:
                self.refused_queries[refused.reason] += 1
                with query:
                    query.reply_err(str(refused).encode())
                return
            req = Request(
                str(query.key_expr),
                parse_parameters(str(query.parameters)),
                str(query.selector),
                query,
            )
            try:
                replies = handler(req)
            except QueryRefused as e:
                self.refused_queries[e.reason] += 1
                req.fail(str(e))
                return
            except WastedepthError as e:
                req.fail(str(e))
                return
            except Exception as e:
                log.exception("query handler for %s failed", req.selector[:200])
                req.fail(f"internal error: {type(e).__name__}")
                return
            if replies is not None:
                req.answer(replies)

        self._keep(self.session.declare_queryable(key, on_query))

    def get(
        self, key: str, params: dict[str, object] | None = None, timeout: float = 2.0
    ) -> list[Reply]:
        """Query ``key`` (wildcards allowed) with ``params``; every reply from every queryable."""
        selector = key
        if params:
            selector += "?" + ";".join(f"{k}={v}" for k, v in params.items() if v is not None)
        out = []
        for r in self.session.get(
            selector,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout,
        ):
            rid = r.replier_id
            replier = None if rid is None else str(rid.zid)
            if r.ok is not None:
                out.append(
                    Reply(
                        str(r.ok.key_expr),
                        r.ok.payload.to_bytes(),
                        encoding=str(r.ok.encoding),
                        replier=replier,
                    )
                )
            else:
                out.append(Reply(key, None, r.err.payload.to_string(), replier=replier))
        return out

    # liveliness ----------------------------------------------------------------------------
    def alive_token(self, key: str) -> None:
        """Declare a liveliness token on ``key`` for this session's lifetime."""
        self._keep(self.session.liveliness().declare_token(key))

    def alive_keys(self, key: str, timeout: float = 1.0) -> list[str]:
        """The keys of the liveliness tokens alive now that match ``key``."""
        return sorted(
            str(r.ok.key_expr)
            for r in self.session.liveliness().get(key, timeout=timeout)
            if r.ok is not None
        )

    def on_alive(self, key: str, callback: Callable[[str, bool], None]) -> None:
        """``callback(key, alive)`` when a matching token appears (True) or disappears (False)."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._keep(self.session.liveliness().declare_subscriber(key, on_sample, history=True))


class Publisher:
    """Typed publisher: ``put(msg)`` encodes to msgpack; given an SHM provider, a payload of
    :data:`SHM_MIN_BYTES` or more is copied once into a shared-memory buffer and that is
    published (``shm_puts``), or sent as plain bytes when the pool has no room (``shm_full``)."""

    def __init__(self, pub, key: str, large: Callable[[], LargeSender] | None = None, shm=None):
        self._pub = pub
        self.key = key
        self._make_large = large
        self._large: LargeSender | None = None
        self._shm = shm
        self.shm_puts = 0
        self.shm_full = 0

    def put(self, msg: Message | bytes) -> int:
        """Publish; returns the payload size in bytes."""
        payload = msg if isinstance(msg, bytes) else encode(msg)
        n = len(payload)
        if self._shm is not None and n >= SHM_MIN_BYTES:
            payload = self._in_shm(payload)
        if n >= LARGE_PAYLOAD and self._make_large is not None:
            if self._large is None:
                self._large = self._make_large()
            self._large.send(payload)
        else:
            self._pub.put(payload)
        return n

    def _in_shm(self, payload: bytes):
        """``payload`` copied into a shared-memory buffer (as ZBytes), or itself when the pool
        is full."""
        n = len(payload)
        try:
            buf = self._shm.alloc(n, policy=zenoh.shm.GarbageCollect())
        except zenoh.ZError:
            self.shm_full += 1
            return payload
        buf[0:n] = payload
        self.shm_puts += 1
        return zenoh.ZBytes(buf)


class LargeSender:
    """Sends a key's large payloads with congestion control BLOCK from its own thread.

    The caller never waits: :meth:`send` hands the payload over. While one is being sent, the
    next waits in a single slot; a newer one replaces it, and that dropped payload is counted
    (``dropped[key]``) and logged here, where it is dropped (latest wins, as for a camera).
    """

    def __init__(self, pub, key: str, dropped: Counter):
        self._pub, self.key, self._dropped = pub, key, dropped
        self._cond = threading.Condition()
        self._next: bytes | None = None
        self._closed = False
        self._last_log = 0.0
        self._thread = threading.Thread(target=self._run, name=f"send {key}", daemon=True)
        self._thread.start()

    def send(self, payload: bytes) -> None:
        with self._cond:
            if self._next is not None:
                self._drop(len(self._next), "a newer one came while the one before was sent")
            self._next = payload
            self._cond.notify()

    def _drop(self, nbytes: int, why: str) -> None:
        self._dropped[self.key] += 1
        now = time.monotonic()
        if now - self._last_log > 1.0:
            self._last_log = now
            log.warning("dropped a %d-byte payload on %s: %s (%d so far)", nbytes, self.key, why,
                        self._dropped[self.key])  # fmt: skip

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._next is not None or self._closed)
                if self._next is None:
                    return
                payload, self._next = self._next, None
            try:
                self._pub.put(payload)
            except zenoh.ZError as e:  # the session is closing
                with self._cond:
                    self._drop(len(payload), f"zenoh refused it ({e})")

    @property
    def publisher(self):
        return self._pub

    def close(self, timeout: float = 2.0) -> bool:
        """Send what waits (up to ``timeout`` s), then stop; False if a put still runs."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout)
        return not self._thread.is_alive()
