"""Zenoh transport: the only package of wastedepth that imports zenoh.

- :mod:`.config`: the session configuration (JSON5 file < environment < flags).
- :mod:`.session`: :class:`Transport`, the open session with typed publishers, subscribers,
  queryables, queries and liveliness.
- :mod:`.delivery`: :class:`Received`, :class:`LatestSlot` (latest wins per key, never an
  unbounded queue) and :class:`Rejects` (rejected payloads counted by reason, for status).
- :mod:`.router`: :func:`open_router`, a router in this process (no external zenohd).
- :mod:`.limits`: the router's connection limits (``ROUTER_LIMITS``) and every session's
  message-size limit (``SESSION_LIMITS``), laid over zenoh's defaults by :func:`make_config`,
  and :func:`raise_open_file_limit`.

Every public name is importable from ``wastedepth.transport``.
"""

from wastedepth.transport.config import (
    CONFIG_ENV,
    DEFAULT_ROUTER,
    add_config_arguments,
    config_from_args,
    config_text,
    make_config,
)
from wastedepth.transport.delivery import LatestSlot, Received, Rejects
from wastedepth.transport.limits import ROUTER_LIMITS, SESSION_LIMITS, raise_open_file_limit
from wastedepth.transport.router import open_router
from wastedepth.transport.session import (
    MSGPACK,
    Publisher,
    Reply,
    Request,
    Transport,
    parse_parameters,
)

__all__ = [
    "CONFIG_ENV",
    "DEFAULT_ROUTER",
    "MSGPACK",
    "LatestSlot",
    "Publisher",
    "Received",
    "Rejects",
    "ROUTER_LIMITS",
    "Reply",
    "Request",
    "SESSION_LIMITS",
    "Transport",
    "add_config_arguments",
    "config_from_args",
    "config_text",
    "make_config",
    "open_router",
    "parse_parameters",
    "raise_open_file_limit",
]
