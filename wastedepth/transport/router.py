"""The in-process Zenoh router: a zenoh-python session in router mode (no external zenohd)."""

from __future__ import annotations

from collections.abc import Iterable

from wastedepth.transport.config import DEFAULT_ROUTER, make_config
from wastedepth.transport.limits import raise_open_file_limit
from wastedepth.transport.session import Transport


def open_router(
    listen: Iterable[str] = (DEFAULT_ROUTER,),
    config_file: str | None = None,
    cfg: Iterable[str] = (),
    multicast_scouting: bool = False,
) -> Transport:
    """A zenoh-python session in router mode listening on ``listen`` (no external zenohd), with
    the connection limits of :mod:`wastedepth.transport.limits` and the open files they need."""
    raise_open_file_limit()
    conf = make_config(
        mode="router",
        listen=listen,
        config_file=config_file,
        cfg=cfg,
        multicast_scouting=multicast_scouting,
    )
    return Transport.open(conf)
