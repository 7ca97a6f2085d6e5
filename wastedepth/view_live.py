"""The live view: wire messages logged to a Foxglove WebSocket server (``wastedepth view``).

The channels are the recorded ``--view`` ones
(:func:`wastedepth.recording.foxglove_views.view_messages`, one
mapping for both): ``wastedepth/<robot>/view/camera`` (``foxglove.CompressedImage``),
``.../annotations`` (``foxglove.ImageAnnotations``: each box with its class, track id and
depth), ``.../scene`` (``foxglove.SceneUpdate``: an entity per object, at its 3D position),
``.../lidar`` (``foxglove.PointCloud``), ``.../tf`` (``foxglove.FrameTransform`` camera <- LiDAR),
``.../tf_odom`` (odometry frame <- camera, where the frames carry the robot's pose),
``.../map`` (``foxglove.SceneUpdate``: an entity per map entry, asked of ``query/map`` every
``MAP_PERIOD_S``), JSON-encoded with the JSON Schemas of
:mod:`wastedepth.recording.foxglove_views`; and
``.../status`` (``foxglove.Log``, the services' statuses). Only this module imports
foxglove-sdk (the ``view`` extra).

The viewer is one more subscriber: messages arrive through a latest-wins slot
(:class:`~wastedepth.transport.LatestSlot`), so a viewer that falls behind drops frames
(counted: ``overwritten``) and never slows fusion; the SDK in turn queues per browser and
drops for a slow one.
"""

from __future__ import annotations

import json
import time
from collections import Counter

from wastedepth.recording import foxglove_views as views
from wastedepth.recording.core import view_topic
from wastedepth.schemas import keys
from wastedepth.schemas.messages import ServiceStatus

LOG = "foxglove.Log"
# foxglove.LogLevel: INFO, WARNING.
INFO, WARNING = 2, 3
_LOG_SCHEMA = {
    "title": LOG,
    "type": "object",
    "properties": {
        "timestamp": views.SCHEMAS[views.COMPRESSED_IMAGE]["properties"]["timestamp"],
        "level": {"type": "integer"},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
}


def status_log(msg: ServiceStatus) -> dict:
    """A ``foxglove.Log`` line of one service status: state, rates, rejections."""
    rates = " ".join(f"{k}={v:.1f}/s" for k, v in sorted(msg.rates_hz.items()))
    rejected = sum(msg.rejected.values())
    dropped = sum(msg.dropped.values())
    return {
        "timestamp": views.timestamp(msg.stamp_ns),
        "level": WARNING if rejected or dropped else INFO,
        "message": f"{msg.state} {rates} dropped={dropped} rejected={rejected}".strip(),
        "name": f"{msg.robot}/{msg.instance}",
        "file": "",
        "line": 0,
    }


MAP_PERIOD_S = 2.0  # how often the live view asks for the map
MAP_TIMEOUT_S = 0.5  # and waits for it (the view's frames wait meanwhile; fusion never does)


class LiveView:
    """Channels created as their first message comes; ``log(key, msg)`` from one thread."""

    def __init__(self, context=None, jpeg_quality: int = 80):
        self.context = context
        self.jpeg_quality = jpeg_quality
        self.channels: dict[str, object] = {}
        self.logged: Counter = Counter()
        self.errors = 0

    def _channel(self, topic: str, schema: str, data: bytes):
        import foxglove

        ch = self.channels.get(topic)
        if ch is None:
            ch = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=schema, encoding="jsonschema", data=data),
                message_encoding="json",
                context=self.context,
            )
            self.channels[topic] = ch
        return ch

    def log(self, key: str, msg) -> str | None:
        """Log wire message ``msg`` of ``key`` on its view channels; returns the last topic
        logged, or None."""
        robot = keys.robot_of(key)
        if isinstance(msg, ServiceStatus):
            out = [(view_topic(robot, "status"), LOG, json.dumps(_LOG_SCHEMA), status_log(msg))]
        else:
            try:
                found = views.view_messages(key, msg, self.jpeg_quality)
            except ValueError:
                self.errors += 1
                return None
            out = [(view_topic(robot, name), schema, views.schema_text(schema).decode(), m)
                   for name, schema, m in found]  # fmt: skip
        topic = None
        for topic, schema, data, m in out:
            ch = self._channel(topic, schema, data.encode())
            ch.log(json.dumps(m), log_time=int(msg.stamp_ns))
            self.logged[topic] += 1
        return topic


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) names only this machine."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def log_maps(transport, robot: str, live: LiveView) -> None:
    """Ask ``query/map`` of ``robot`` (``*``: all) and log each map's entities (a reply that is
    no WasteMap: counted in ``live.errors``)."""
    from wastedepth.schemas.codec import RejectedMessage, decode
    from wastedepth.schemas.messages import WasteMap

    for r in transport.get(keys.query_map(robot), timeout=MAP_TIMEOUT_S):
        if r.error is not None:
            continue
        try:
            live.log(r.key, decode(r.payload, WasteMap))
        except RejectedMessage:
            live.errors += 1


def serve_view(transport, robot: str, host: str, port: int, stop, say=print) -> dict[str, int]:
    """Serve the live view of ``robot`` (``*``: all) from ``transport``'s subscriptions on a
    foxglove-sdk server at ``host:port`` until ``stop`` (a threading.Event) is set; returns
    the counts (logged, dropped: superseded before the viewer took them, bad)."""
    import foxglove

    from wastedepth.schemas.codec import RejectedMessage, decode_any
    from wastedepth.transport import LatestSlot

    server = foxglove.start_server(host=host, port=port, name="wastedepth")
    say(f"viewer on ws://{host}:{server.port} (the Foxglove app: open a WebSocket connection)")
    live = LiveView()
    slot = LatestSlot(max_keys=256)
    next_map = 0.0
    try:
        transport.subscribe_latest(keys.everything(robot), None, None, slot)
        while not stop.is_set():
            if time.monotonic() >= next_map:  # the map is asked for, never published
                next_map = time.monotonic() + MAP_PERIOD_S
                log_maps(transport, robot, live)
            item = slot.take(timeout=0.2)
            if item is None:
                continue
            try:
                msg = decode_any(item.value)
            except RejectedMessage:
                live.errors += 1
                continue
            live.log(item.key, msg)
    finally:
        server.stop()
    return {"logged": sum(live.logged.values()), "dropped": slot.overwritten, "bad": live.errors}
