"""rmw_zenoh's wire format, as ros2/rmw_zenoh ``docs/design.md`` and its sources define it (pure).

- A topic is the key ``<domain>/<name without leading and trailing slash>/<DDS type>/<hash>``,
  e.g. ``0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31d...``; the inner
  slashes of the name stay. Humble's rmw_zenoh writes ``TypeHashNotSupported`` as the hash.
- Entities announce liveliness tokens: a node
  ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`` and a publisher
  (``MP``) or subscription (``MS``)
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``
  where every ``/`` inside a chunk is mangled to ``%`` (an empty enclave or the root namespace
  is ``%``).
- The QoS chunk ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,
  <ns>:<liveliness>,<lease s>,<ns>`` leaves empty what equals rmw_zenoh's default (reliable,
  volatile, keep-last, depth 42, infinite durations, automatic liveliness): a talker of depth 7
  is ``::,7:,:,:,,``. Non-default values are rmw's enum numbers (reliable 1, best effort 2;
  volatile 2, transient local 1; keep last 1, keep all 2).
- Every sample carries a 33-byte attachment: sequence number (int64 LE, from 1 per publisher),
  source timestamp (int64 LE, ns since the epoch), then the 16-byte publisher GID as zenoh's
  serializer writes a sequence: a LEB128 length byte ``0x10`` first. rmw_zenoh drops a sample
  that has no attachment.
- The GID is the XXH3-128 of the publisher's liveliness key, low 64 bits first, little-endian.
- Payloads are CDR with the 4-byte encapsulation header (``00 01 00 00`` little-endian).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
ENTITY_KINDS = (NODE, PUBLISHER, SUBSCRIPTION, "SS", "SC")
HASH_NOT_SUPPORTED = "TypeHashNotSupported"  # rmw_zenoh on Humble
ATTACHMENT_SIZE = 33
GID_SIZE = 16
DEFAULT_DEPTH = 42  # rmw_zenoh's default keep-last depth: left out of the QoS chunk
_RELIABILITY = {"reliable": 1, "best_effort": 2}
_DURABILITY = {"transient_local": 1, "volatile": 2}
_DEFAULT_RELIABILITY, _DEFAULT_DURABILITY = "reliable", "volatile"


class WireError(ValueError):
    """A key, token or attachment that is not in rmw_zenoh's format; the message says which."""


def mangle(name: str) -> str:
    """A name as one key chunk: every ``/`` becomes ``%`` (``""`` too, as rmw_zenoh's ``%``)."""
    return name.replace("/", "%") or "%"


def unmangle(chunk: str) -> str:
    return chunk.replace("%", "/")


def dds_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_``."""
    pkg, kind, name = _split_type(msgtype)
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type(dds: str) -> str:
    """``sensor_msgs::msg::dds_::Image_`` -> ``sensor_msgs/msg/Image``."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise WireError(f"not a DDS type name: {dds!r} (expected pkg::msg::dds_::Name_)")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def _split_type(msgtype: str) -> tuple[str, str, str]:
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise WireError(f"not a ROS 2 type name: {msgtype!r} (expected pkg/msg/Name)")
    return parts[0], parts[1], parts[2]


def topic_name(topic: str) -> str:
    """A fully qualified topic name: one leading slash, none trailing."""
    return "/" + topic.strip("/")


def topic_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The data key of ``topic`` (e.g. ``/camera/color/image_raw``) in ``domain``."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


def topic_key_any_hash(domain: int, topic: str, msgtype: str) -> str:
    """The data key with any hash: a subscriber that counts a wrong hash rather than miss it."""
    return topic_key(domain, topic, msgtype, "*")


def split_topic_key(key: str) -> tuple[int, str, str, str]:
    """``(domain, topic, ros type, hash)`` of a data key; WireError when it is not one."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        raise WireError(f"not an rmw_zenoh topic key: {key!r}")
    return int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type(parts[-2]), parts[-1]


def qos_chunk(depth: int = 10, reliable: bool = True, transient_local: bool = False) -> str:
    """The QoS chunk of a keep-last endpoint (defaults left empty, as rmw_zenoh writes them)."""
    rel = "" if reliable else str(_RELIABILITY["best_effort"])
    dur = str(_DURABILITY["transient_local"]) if transient_local else ""
    dep = "" if depth == DEFAULT_DEPTH else str(int(depth))
    return f"{rel}:{dur}:,{dep}:,:,:,,"


@dataclass(frozen=True)
class Entity:
    """One liveliness token's fields. ``topic``, ``msgtype``, ``type_hash`` and ``qos`` are
    empty for a node. Names are unmangled (``namespace`` ``/``, ``topic`` ``/camera/...``)."""

    domain: int
    zid: str
    node_id: int
    entity_id: int
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str = ""
    msgtype: str = ""
    type_hash: str = ""
    qos: str = ""

    def key(self) -> str:
        """The token's key expression."""
        head = (
            f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{self.entity_id}/{self.kind}/"
            f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.node)}"
        )
        if self.kind == NODE:
            return head
        return f"{head}/{mangle(self.topic)}/{dds_type(self.msgtype)}/{self.type_hash}/{self.qos}"


def parse_token(key: str) -> Entity:
    """The fields of a liveliness token key; WireError when it is not rmw_zenoh's. Chunks past
    the QoS (rolling's optional backends) are ignored."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or parts[5] not in ENTITY_KINDS:
        raise WireError(f"not an rmw_zenoh liveliness token: {key!r}")
    try:
        domain, nid, eid = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        raise WireError(f"not an rmw_zenoh liveliness token (ids): {key!r}") from None
    fields = dict(
        domain=domain,
        zid=parts[2],
        node_id=nid,
        entity_id=eid,
        kind=parts[5],
        enclave=unmangle(parts[6]),
        namespace=unmangle(parts[7]),
        node=unmangle(parts[8]),
    )
    if parts[5] == NODE:
        return Entity(**fields)
    if len(parts) < 13:
        raise WireError(f"an endpoint token without topic, type, hash and QoS: {key!r}")
    return Entity(
        **fields,
        topic=unmangle(parts[9]),
        msgtype=ros_type(parts[10]),
        type_hash=parts[11],
        qos=parts[12],
    )


def gid_of(token_key: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives the entity of ``token_key``: its XXH3-128, low half
    first (``xxhash``, installed with zenoh-ros2-sdk's users; a BLAKE2 digest without it, which
    is unique all the same but not what rmw_zenoh computes)."""
    try:
        import xxhash
    except ImportError:
        import hashlib

        return hashlib.blake2b(token_key.encode(), digest_size=GID_SIZE).digest()
    h = xxhash.xxh3_128_intdigest(token_key.encode())
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


_ATTACHMENT = struct.Struct("<qqB16s")


@dataclass(frozen=True)
class Attachment:
    """A sample's attachment: ``seq`` (from 1), ``stamp_ns`` (source time, ns since the epoch)
    and the publisher's 16-byte ``gid``."""

    seq: int
    stamp_ns: int
    gid: bytes

    def to_bytes(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise WireError(f"GID: expected {GID_SIZE} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(int(self.seq), int(self.stamp_ns), GID_SIZE, bytes(self.gid))

    @classmethod
    def from_bytes(cls, data: bytes) -> Attachment:
        """WireError for anything but the 33-byte layout with a 16-byte GID."""
        if len(data) != ATTACHMENT_SIZE:
            raise WireError(f"attachment: expected {ATTACHMENT_SIZE} bytes, got {len(data)}")
        seq, stamp, n, gid = _ATTACHMENT.unpack(data)
        if n != GID_SIZE:
            raise WireError(f"attachment: GID length byte {n}, expected {GID_SIZE}")
        return cls(seq, stamp, gid)
