"""Zenoh transport: the only module of wastedepth that imports zenoh.

- :func:`add_config_arguments` / :func:`config_from_args` / :func:`make_config`: the Zenoh session
  configuration, laid out as in zenoh-python's examples: a JSON5 file (``--config``, or the
  ``WASTEDEPTH_ZENOH_CONFIG`` environment variable), then flags over it (``--mode``,
  ``--connect``, ``--listen``, ``--no-multicast-scouting``, ``--cfg KEY:VALUE`` with a JSON5 value).
- :class:`Transport`: an open session with typed helpers: publish a message, subscribe with a
  decoded callback, subscribe into a :class:`LatestSlot` (latest sample wins, one slot per key,
  never an unbounded queue), serve a queryable, query, liveliness tokens and subscribers.
- :class:`Rejects`: decode payloads and count the rejected ones by reason, for status.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import zenoh

from wastedepth.errors import ConfigError
from wastedepth.schemas.codec import RejectedMessage, decode, encode, encode_json
from wastedepth.schemas.messages import Message

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

CONFIG_ENV = "WASTEDEPTH_ZENOH_CONFIG"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MSGPACK = "application/msgpack"
JSON = "application/json"


# --------------------------------------------------------------------------- configuration


def add_config_arguments(parser: argparse.ArgumentParser, mode_choices=("peer", "client")) -> None:
    """The Zenoh flags every wastedepth process takes (zenoh-python's common example flags)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", choices=mode_choices, help="the zenoh session mode")
    g.add_argument(
        "--connect",
        "-e",
        metavar="ENDPOINT",
        action="append",
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        "-l",
        metavar="ENDPOINT",
        action="append",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7448 (repeatable)",
    )
    g.add_argument(
        "--config",
        "-c",
        metavar="FILE",
        help=f"a zenoh JSON5 configuration file (default: ${CONFIG_ENV})",
    )
    g.add_argument(
        "--cfg",
        metavar="KEY:VALUE",
        action="append",
        help="a config change, KEY a config path, VALUE JSON5, "
        "e.g. --cfg='transport/unicast/max_links:2' (repeatable)",
    )
    g.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="disable multicast scouting (find peers only through --connect)",
    )


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The session config given by :func:`add_config_arguments` flags."""
    return make_config(
        mode=args.mode,
        connect=args.connect or (),
        listen=args.listen or (),
        config_file=args.config,
        cfg=args.cfg or (),
        multicast_scouting=False if args.no_multicast_scouting else None,
    )


def make_config(
    *,
    mode: str | None = None,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    config_file: str | os.PathLike | None = None,
    cfg: Iterable[str] = (),
    multicast_scouting: bool | None = None,
) -> zenoh.Config:
    """A zenoh.Config: the JSON5 file (or ``$WASTEDEPTH_ZENOH_CONFIG``), then the given overrides.

    Raises ConfigError naming the file or the ``--cfg`` entry that is wrong.
    """
    path = config_file or os.environ.get(CONFIG_ENV) or None
    try:
        conf = zenoh.Config.from_file(str(path)) if path else zenoh.Config()
    except (zenoh.ZError, OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a valid zenoh JSON5 config ({e})") from None
    overrides: list[tuple[str, str]] = []
    if mode:
        overrides.append(("mode", json.dumps(mode)))
    connect, listen = list(connect), list(listen)
    if connect:
        overrides.append(("connect/endpoints", json.dumps(connect)))
    if listen:
        overrides.append(("listen/endpoints", json.dumps(listen)))
    if multicast_scouting is not None:
        overrides.append(("scouting/multicast/enabled", json.dumps(bool(multicast_scouting))))
    for item in cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r}: expected KEY:VALUE, e.g. 'mode:\"client\"'")
        overrides.append((key, value))
    for key, value in overrides:
        try:
            conf.insert_json5(key, value)
        except (zenoh.ZError, ValueError) as e:
            raise ConfigError(f"zenoh config {key}={value}: {e}") from None
    return conf


def config_text(conf: zenoh.Config) -> str:
    """The effective configuration as JSON (for ``--print-config`` and logs)."""
    return str(conf)


def load_json5_file(path: str | os.PathLike) -> zenoh.Config:
    """Parse a zenoh JSON5 file (used by tests and ``deploy/`` checks); ConfigError when invalid."""
    return make_config(config_file=Path(path))


# --------------------------------------------------------------------------- delivery


@dataclass(frozen=True)
class Received:
    """One sample: its key, decoded message (or raw payload bytes) and arrival time (ns)."""

    key: str
    value: object
    received_ns: int


class LatestSlot:
    """Latest-wins delivery: one slot per key, a newer sample overwrites an unread one.

    The zenoh callback stores the (validated) message only, so it never blocks the session. ``take``
    returns the oldest pending key's sample first, so several robots on a wildcard are served in
    turn. ``overwritten`` counts the samples dropped because a newer one arrived first.
    """

    def __init__(self, max_keys: int = 64):
        self._slots: dict[str, Received] = {}
        self._cond = threading.Condition()
        self._max_keys = max_keys
        self.overwritten = 0
        self.received = 0
        self.dropped_keys = 0

    def put(self, item: Received) -> None:
        with self._cond:
            self.received += 1
            if item.key in self._slots:
                self.overwritten += 1
            elif len(self._slots) >= self._max_keys:
                self.dropped_keys += 1
                return
            self._slots[item.key] = item
            self._cond.notify()

    def take(self, timeout: float | None = None) -> Received | None:
        """The next pending sample, waiting up to ``timeout`` s; None when none came."""
        with self._cond:
            if not self._slots and not self._cond.wait_for(lambda: bool(self._slots), timeout):
                return None
            key = min(self._slots, key=lambda k: self._slots[k].received_ns)
            return self._slots.pop(key)

    def wake(self) -> None:
        """Wake a waiting ``take`` (at shutdown) without a sample."""
        with self._cond:
            self._cond.notify_all()


class Rejects:
    """Decode payloads into messages, counting rejections by reason (thread-safe).

    ``decode`` returns None for a rejected payload after logging (rate-limited) and counting it:
    a service drops a bad message and carries on.
    """

    def __init__(self, logger: logging.Logger | None = None):
        self.by_reason: Counter[str] = Counter()
        self.last: str | None = None
        self._lock = threading.Lock()
        self._log = logger or log
        self._last_log = 0.0

    def decode(self, payload: bytes, model: type[M], key: str = "") -> M | None:
        try:
            return decode(payload, model)
        except RejectedMessage as e:
            self.count(e.reason, f"{key}: {e}")
            return None

    def count(self, reason: str, message: str, exc_info: bool = False) -> None:
        """Count a rejection; log it (with the traceback being handled, given ``exc_info``) at
        most once a second."""
        with self._lock:
            self.by_reason[reason] += 1
            self.last = message[:300]
            now = time.monotonic()
            loud = now - self._last_log > 1.0
            if loud:
                self._last_log = now
        if loud:
            self._log.warning("rejected message (%s): %s", reason, message[:300], exc_info=exc_info)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.by_reason)


# --------------------------------------------------------------------------- queries


@dataclass(frozen=True)
class Request:
    """A query received by a queryable: the selector's key and its parameters as a dict."""

    key: str
    params: dict[str, str]
    selector: str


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


# --------------------------------------------------------------------------- session


class Transport:
    """One open Zenoh session with wastedepth's typed helpers. Use as a context manager."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._declared: list = []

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
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except zenoh.ZError as e:  # already gone with a closing session
                log.debug("undeclare: %s", e)
        self._declared.clear()
        if not self.session.is_closed():
            self.session.close()

    @property
    def zid(self) -> str:
        return str(self.session.zid())

    def _keep(self, entity):
        self._declared.append(entity)
        return entity

    # publish -------------------------------------------------------------------------------
    def publisher(self, key: str, express: bool = True) -> Publisher:
        """A publisher of messages on ``key`` (congestion drops, so a slow link never blocks)."""
        pub = self.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(MSGPACK),
            congestion_control=zenoh.CongestionControl.DROP,
            express=express,
        )
        return Publisher(self._keep(pub), key)

    def put(self, key: str, msg: Message | bytes) -> None:
        """One-off publication of a message (or of raw bytes, for tests of bad payloads)."""
        payload = msg if isinstance(msg, bytes | bytearray) else encode(msg)
        self.session.put(key, bytes(payload), encoding=zenoh.Encoding(MSGPACK))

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
            msg = rejects.decode(sample.payload.to_bytes(), model, k)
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
            value = sample.payload.to_bytes()
            if model is not None:
                value = rejects.decode(value, model, k)
                if value is None:
                    return
            slot.put(Received(k, value, now))

        self._keep(self.session.declare_subscriber(key, on_sample))
        return slot

    def subscribe_raw(self, key: str, callback: Callable[[str, bytes], None]) -> None:
        """``callback(key, payload)`` for every sample on ``key`` (monitoring tools)."""
        self._keep(
            self.session.declare_subscriber(
                key, lambda s: callback(str(s.key_expr), s.payload.to_bytes())
            )
        )

    # query ---------------------------------------------------------------------------------
    def queryable(
        self, key: str, handler: Callable[[Request], list[tuple[str, bytes, str]]]
    ) -> None:
        """Serve queries on ``key``: ``handler(request)`` returns ``[(key, payload, encoding)]``.

        A handler that raises a WastedepthError (bad parameter) answers with a reply error
        carrying the message; other exceptions are logged and answered with an error too.
        """
        from wastedepth.errors import WastedepthError

        def on_query(query: zenoh.Query) -> None:
            req = Request(
                str(query.key_expr), parse_parameters(str(query.parameters)), str(query.selector)
            )
            try:
                replies = handler(req)
            except WastedepthError as e:
                query.reply_err(str(e).encode())
                return
            except Exception as e:
                log.exception("query handler for %s failed", req.selector)
                query.reply_err(f"internal error: {type(e).__name__}".encode())
                return
            for rkey, payload, enc in replies:
                query.reply(rkey, payload, encoding=zenoh.Encoding(enc or MSGPACK))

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
            if r.ok is not None:
                out.append(
                    Reply(str(r.ok.key_expr), r.ok.payload.to_bytes(), encoding=str(r.ok.encoding))
                )
            else:
                out.append(Reply(key, None, r.err.payload.to_string()))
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
    """Typed publisher: ``put(msg)`` encodes to msgpack (``put_json`` for JSON consumers)."""

    def __init__(self, pub, key: str):
        self._pub = pub
        self.key = key

    def put(self, msg: Message | bytes) -> int:
        """Publish; returns the payload size in bytes."""
        payload = msg if isinstance(msg, bytes) else encode(msg)
        self._pub.put(payload)
        return len(payload)

    def put_json(self, msg: Message) -> None:
        self._pub.put(encode_json(msg), encoding=zenoh.Encoding(JSON))


def open_router(
    listen: Iterable[str] = (DEFAULT_ROUTER,),
    config_file: str | None = None,
    cfg: Iterable[str] = (),
    multicast_scouting: bool = False,
) -> Transport:
    """A zenoh-python session in router mode listening on ``listen`` (no external zenohd)."""
    conf = make_config(
        mode="router",
        listen=listen,
        config_file=config_file,
        cfg=cfg,
        multicast_scouting=multicast_scouting,
    )
    return Transport.open(conf)
