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
import time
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


class RmwNode:
    """A ROS 2 node as rmw_zenoh announces one: its ``NN`` token now, an ``MP`` token per
    publisher, so that ``ros2 node list`` / ``ros2 topic list`` on the robot see them. Ids count
    from 0 per session, the node's own first, as rmw_zenoh's context does."""

    def __init__(self, t: Transport, domain: int, name: str, namespace: str = "/"):
        from wastedepth.ros2 import wire

        self._t, self.domain, self.name, self.namespace = t, int(domain), name, namespace
        self._next_id = 0
        self.node_id = self._new_id()
        self.entity = wire.Entity(
            domain=self.domain, zid=t.zid, node_id=self.node_id, entity_id=self.node_id,
            kind=wire.NODE, enclave="", namespace=namespace, node=name,
        )  # fmt: skip
        t.alive_token(self.entity.key())

    def _new_id(self) -> int:
        n, self._next_id = self._next_id, self._next_id + 1
        return n

    def publisher(
        self, topic: str, msgtype: str, type_hash: str, *, depth: int = 10, latched: bool = False
    ) -> RmwPublisher:
        """A reliable keep-last publisher of ``msgtype`` on ``topic``; ``latched``: transient
        local (the last ``depth`` samples cached for late subscribers, as ``/tf_static``)."""
        from wastedepth.ros2 import wire

        e = wire.Entity(
            domain=self.domain, zid=self._t.zid, node_id=self.node_id,
            entity_id=self._new_id(), kind=wire.PUBLISHER, enclave="",
            namespace=self.namespace, node=self.name, topic=wire.topic_name(topic),
            msgtype=msgtype, type_hash=type_hash,
            qos=wire.qos_chunk(depth, transient_local=latched),
        )  # fmt: skip
        key = wire.topic_key(self.domain, topic, msgtype, type_hash)
        pub = AttachedPublisher(self._t, key, cache=depth if latched else 0)
        self._t.alive_token(e.key())
        return RmwPublisher(pub, wire.gid_of(e.key()), e)


class RmwPublisher:
    """Publishes serialized CDR messages with rmw_zenoh's attachment (seq from 1, source time,
    GID)."""

    def __init__(self, pub: AttachedPublisher, gid: bytes, entity):
        self._pub, self.gid, self.entity = pub, gid, entity
        self.key = pub.key
        self.seq = 0

    def publish(self, cdr: bytes | bytearray | memoryview, stamp_ns: int | None = None) -> int:
        """Publish one CDR payload (with its encapsulation header); returns its size."""
        from wastedepth.ros2 import wire

        self.seq += 1
        att = wire.Attachment(self.seq, time.time_ns() if stamp_ns is None else stamp_ns, self.gid)
        return self._pub.put(_whole_buffer(cdr), att.to_bytes())


def _whole_buffer(cdr: bytes | bytearray | memoryview) -> bytes | bytearray:
    """What zenoh takes, without a copy where possible: rosbags' ``serialize_cdr`` gives a
    memoryview over the whole of a fresh bytearray, which is passed as it is (copying a
    640x480 image into new bytes cost 0.6-1 ms of fresh pages a message; bench_ros2.py)."""
    if isinstance(cdr, memoryview):
        obj = cdr.obj
        if isinstance(obj, bytearray) and cdr.contiguous and cdr.nbytes == len(obj):
            return obj
        return cdr.tobytes()
    return cdr
