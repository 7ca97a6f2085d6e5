"""The Zenoh side of rmw_zenoh interop: samples with attachments, in and out, and late-joiner
history for transient-local topics (``/tf_static``). The format itself (keys, tokens,
attachments) is :mod:`wastedepth.ros2.wire`, pure; this module only moves bytes.

rmw_zenoh publishes with zenoh-ext's AdvancedPublisher (a transient-local one keeps a cache of
``depth`` samples and announces itself for late subscribers) and subscribes with an
AdvancedSubscriber; plain publishers and subscribers interoperate with them for volatile topics,
and :func:`subscribe_with_history` is the subscriber that also gets a transient-local
publisher's cache.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import zenoh
import zenoh.ext

from wastedepth.transport.session import Transport

log = logging.getLogger(__name__)

#: ``callback(key, payload, attachment)``; attachment None when the sample had none.
SampleCallback = Callable[[str, bytes, bytes | None], None]


def _on_sample(callback: SampleCallback):
    def on_sample(sample: zenoh.Sample) -> None:
        att = sample.attachment
        try:
            callback(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                None if att is None else att.to_bytes(),
            )
        except Exception:  # a bug in one callback must not kill zenoh's thread
            log.exception("rmw sample callback on %s failed", sample.key_expr)

    return on_sample


def subscribe(t: Transport, key: str, callback: SampleCallback) -> None:
    """``callback(key, payload, attachment)`` for every sample on ``key`` (volatile topics)."""
    t._keep(t.session.declare_subscriber(key, _on_sample(callback)))


def subscribe_with_history(t: Transport, key: str, callback: SampleCallback) -> None:
    """As :func:`subscribe`, and also the cached samples of transient-local publishers, those
    already there and those that come later (zenoh-ext AdvancedSubscriber)."""
    sub = zenoh.ext.declare_advanced_subscriber(
        t.session,
        key,
        _on_sample(callback),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )
    t._keep(sub)


class AttachedPublisher:
    """Publishes CDR payloads on one rmw_zenoh key with each sample's attachment; with
    ``cache`` > 0, transient local: the last ``cache`` samples stay for late subscribers."""

    def __init__(self, t: Transport, key: str, cache: int = 0):
        self.key = key
        if cache > 0:
            pub = zenoh.ext.declare_advanced_publisher(
                t.session,
                key,
                congestion_control=zenoh.CongestionControl.DROP,
                cache=zenoh.ext.CacheConfig(max_samples=int(cache)),
                publisher_detection=True,
            )
        else:
            pub = t.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        self._pub = t._keep(pub)

    def put(self, payload: bytes, attachment: bytes) -> int:
        """Publish; returns the payload size in bytes."""
        self._pub.put(payload, attachment=attachment)
        return len(payload)
