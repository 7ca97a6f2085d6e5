"""The waste map endpoint of fusion, without Zenoh: its parameters checked and its answer.

``get("wastedepth/<robot>/query/map?<parameters>")`` answers the robot's
:class:`~wastedepth.schemas.messages.WasteMap`; parameters (``;``-separated, as for
``query/objects``): ``near=x,y,z`` and ``radius`` (m, both or neither), ``class`` (a class
name), ``max_age`` (s), ``id`` (one entry), ``format`` (``msgpack`` or ``json``). A bad value (not
a finite number, a radius over :data:`wastemap.MAX_RADIUS_M`, an unknown id) is one InputError
(the reply error) naming it. ``wastedepth/<robot>/map/remove?id=N`` forgets entry N and answers
the map without it.
"""

from __future__ import annotations

import math

from wastedepth.schemas.codec import encode, encode_json
from wastedepth.schemas.messages import WasteEntry, WasteMap
from wastedepth.services.fusion_objects import MAX_VALUE, quote

from wastedepth.errors import InputError, QueryRefused
from wastedepth.track.wastemap import MAX_RADIUS_M

MAP_PARAMETERS = ("near", "radius", "class", "max_age", "id", "format")


def _finite(k: str, v: str) -> float:
    try:
        x = float(v)
    except ValueError:
        raise QueryRefused("bad_parameter", f"map parameter {k}={quote(v)}: not a number") from None
    if not math.isfinite(x):
        raise QueryRefused(
            "bad_parameter", f"map parameter {k}={quote(v)}: must be a finite number"
        )
    return x


def parse_map_params(req: dict[str, str]) -> dict:
    """The map query's parameters as keyword arguments of ``WasteMap.objects`` (plus
    ``format``); QueryRefused (``unknown_parameter``, ``bad_parameter``) naming the first
    bad one."""
    out: dict = {}
    for k, v in req.items():
        if k not in MAP_PARAMETERS:
            raise QueryRefused(
                "unknown_parameter",
                f"unknown map parameter {quote(k)} (known: {', '.join(MAP_PARAMETERS)})",
            )
        if len(v) > MAX_VALUE * 3:
            raise QueryRefused("bad_parameter", f"map parameter {k}={quote(v)}: too long")
        if k == "near":
            parts = v.split(",")
            if len(parts) != 3:
                raise QueryRefused(
                    "bad_parameter", f"map parameter near={quote(v)}: expected x,y,z metres"
                )
            out["centre"] = tuple(_finite(k, p) for p in parts)
        elif k == "radius":
            r = _finite(k, v)
            if not 0 <= r <= MAX_RADIUS_M:
                raise QueryRefused(
                    "bad_parameter",
                    f"map parameter radius={quote(v)}: must be in [0, {MAX_RADIUS_M:g}] m",
                )
            out["radius_m"] = r
        elif k == "class":
            out["class_name"] = v
        elif k == "max_age":
            a = _finite(k, v)
            if a < 0:
                raise QueryRefused(
                    "bad_parameter", f"map parameter max_age={quote(v)}: must be >= 0 s"
                )
            out["max_age_s"] = a
        elif k == "id":
            if not v.isdigit() or int(v) < 1:
                raise QueryRefused(
                    "bad_parameter", f"map parameter id={quote(v)}: expected an integer >= 1"
                )
            out["map_id"] = int(v)
        elif v in ("json", "msgpack"):
            out["format"] = v
        else:
            raise QueryRefused(
                "bad_parameter", f"map parameter format={quote(v)}: expected json or msgpack"
            )
    if ("centre" in out) != ("radius_m" in out):
        raise QueryRefused("bad_parameter", "map parameters near and radius go together")
    return out


def map_message(robot: str, wmap, p: dict, now_ns: int) -> WasteMap:
    """The WasteMap of ``wmap`` (a :class:`wastedepth.track.WasteMap`) filtered by ``p``."""
    kw = {k: v for k, v in p.items() if k != "format"}
    objs = wmap.objects(now_ns=now_ns, **kw)
    return WasteMap(
        robot=robot,
        frame=wmap.frame,
        stamp_ns=now_ns,
        entries=[
            WasteEntry(
                id=o.map_id,
                class_id=o.class_id,
                class_name=o.class_name,
                xyz_m=o.xyz_m,
                sigma_m=o.sigma_m,
                observations=o.observations,
                first_seen_ns=o.first_seen_ns,
                last_seen_ns=o.last_seen_ns,
                track_ids=list(o.track_ids[-4096:]),
            )
            for o in objs
        ],
    )


def map_answer(robot: str, wmap, req: dict[str, str], now_ns: int) -> tuple[bytes, str]:
    """(payload, encoding) of a map query's parameters ``req``; InputError when bad."""
    p = parse_map_params(req)
    msg = map_message(robot, wmap, p, now_ns)
    if p.get("format") == "json":
        return encode_json(msg), "application/json"
    return encode(msg), "application/msgpack"


def remove_answer(robot: str, wmap, req: dict[str, str], now_ns: int) -> tuple[bytes, str]:
    """Remove entry ``id`` of ``req`` from ``wmap`` and answer the map left (JSON)."""
    extra = set(req) - {"id"}
    if extra or "id" not in req:
        raise InputError("map remove: expected exactly one parameter, id=N")
    mid = parse_map_params({"id": req["id"]})["map_id"]
    if not wmap.remove(mid):
        raise InputError(f"no map entry with id {mid}")
    return encode_json(map_message(robot, wmap, {}, now_ns)), "application/json"
