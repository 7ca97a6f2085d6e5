"""Encode messages to msgpack payloads and decode them back, rejecting anything malformed.

``encode(msg)`` packs the model as a msgpack map (field name -> value; ``bytes`` as msgpack
``bin``; nested models as maps; ``None`` as nil). ``decode(payload, Model)`` checks, in order,
that the payload is within its size, msgpack, a map, of the expected ``type``, of a compatible
``schema_version``, and valid for the model; each failure raises :class:`RejectedMessage`
(a :class:`~wastedepth.errors.SchemaError`) whose ``reason`` is one short word a service counts.
What a payload may cost is bounded by :class:`~.limits.Limits` (``limits=``): its size before
anything is decoded (reason ``too_large``), msgpack element counts in the decoder and the boxes,
points and pixels a message announces in its validators (reason ``limit``).

No copies beyond the one into the payload: ``encode`` copies each large byte string once, from
the array it views into the payload; ``decode`` of a large payload (>= :data:`VIEWS_FROM` bytes)
leaves every large ``bin`` as a read-only view of the payload (see :mod:`.views`), which
``Array.to_numpy`` / ``Image.to_numpy`` view in turn. Small payloads (status, detections) go
through msgpack's C unpacker, where copying a few bytes is cheaper than walking them in Python.
"""

from __future__ import annotations

import json
from typing import TypeVar

import msgpack
from pydantic import BaseModel, ValidationError
from wastedepth.schemas.limits import DEFAULT_LIMITS, Limits
from wastedepth.schemas.messages import MESSAGES, SCHEMA_VERSION, Message
from wastedepth.schemas.views import MsgpackLimit, pack_parts, unpack_views

from wastedepth.errors import SchemaError

M = TypeVar("M", bound=Message)

# Schema versions this code reads: its own and every older one whose messages still validate (the
# fields added since are optional), such as recordings written by version 1. A newer version is
# rejected with reason "version".
COMPATIBLE_VERSIONS = frozenset({1, 2, SCHEMA_VERSION})

# Rejection reasons (the keys of ServiceStatus.rejected).
REASONS = ("too_large", "msgpack", "limit", "not_a_map", "wrong_type", "version", "invalid")

BY_TYPE: dict[str, type[Message]] = {m.wire_type(): m for m in MESSAGES}

# Payloads at least this big are decoded with zero-copy views of their byte strings.
VIEWS_FROM = 32 * 1024


class RejectedMessage(SchemaError):
    """A payload that is not a valid expected message; ``reason`` is in :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg`` (the same bytes as ``msgpack.packb`` of its python dump).

    The model's fields are packed as they are held (a Blob's view by reference, see
    :func:`~.views.pack`), without ``model_dump`` first building a dict of them: on a camera
    frame that walk cost as much again as packing (issue 25's per-hop overhead)."""
    out: list = []
    _model_parts(msg, out, msgpack.Packer(use_bin_type=True, autoreset=True))
    return b"".join(out)


def _model_parts(model: BaseModel, out: list, packer: msgpack.Packer) -> None:
    """Append the msgpack parts of ``model``'s python dump to ``out``: a map of its fields in
    order, nested models as maps, lists and tuples as arrays (the field types of
    :mod:`.messages`: none has a custom serializer but :data:`~.array.Blob`, which keeps views)."""
    fields = type(model).__pydantic_fields__
    values = model.__dict__
    out.append(packer.pack_map_header(len(fields)))
    for name in fields:
        out.append(packer.pack(name))
        _value_parts(values[name], out, packer)


def _value_parts(v, out: list, packer: msgpack.Packer) -> None:
    if isinstance(v, BaseModel):
        _model_parts(v, out, packer)
    elif isinstance(v, list | tuple) and any(isinstance(x, BaseModel) for x in v):
        out.append(packer.pack_array_header(len(v)))
        for x in v:
            _value_parts(x, out, packer)
    elif isinstance(v, dict) and any(isinstance(x, BaseModel) for x in v.values()):
        out.append(packer.pack_map_header(len(v)))
        for k, x in v.items():
            out.append(packer.pack(k))
            _value_parts(x, out, packer)
    else:  # scalars, byte strings, lists and maps of them (msgpack's packer in one call)
        pack_parts(v, out, packer)


def encode_json(msg: Message) -> bytes:
    """The JSON form of ``msg``, UTF-8; ``bytes`` fields as base64url (RFC 4648 s. 5, padded)."""
    return msg.model_dump_json().encode()


def check_size(n: int, limits: Limits = DEFAULT_LIMITS) -> None:
    """Raise :class:`RejectedMessage` (``too_large``) for a payload of ``n`` bytes over the limit:
    callers check the size Zenoh reports before copying the bytes out."""
    if n > limits.max_payload_bytes:
        raise RejectedMessage(
            "too_large",
            f"payload of {n} bytes exceeds the limit {limits.max_payload_bytes} "
            "(max_payload_bytes)",
        )


def _unpack(payload: bytes | bytearray | memoryview, limits: Limits) -> dict:
    check_size(len(payload), limits)
    try:
        if len(payload) >= VIEWS_FROM:
            obj = unpack_views(payload, limits)
        else:
            obj = msgpack.unpackb(
                payload,
                raw=False,
                strict_map_key=True,
                max_array_len=limits.max_array_len,
                max_map_len=limits.max_map_len,
                max_str_len=limits.max_str_len,
                max_bin_len=limits.max_payload_bytes,
                max_ext_len=limits.max_str_len,
            )
    except MsgpackLimit as e:
        raise RejectedMessage("limit", str(e)) from None
    except (ValueError, TypeError) as e:  # MsgpackError and msgpack's errors are ValueErrors
        if "exceeds max_" in str(e):  # msgpack's own "70000 exceeds max_array_len(65536)"
            raise RejectedMessage("limit", f"msgpack: {e}") from None
        raise RejectedMessage(
            "msgpack", f"not a msgpack payload ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(obj, dict):
        raise RejectedMessage("not_a_map", f"expected a msgpack map, got {type(obj).__name__}")
    return obj


def check_header(obj: dict, expected: type[Message]) -> None:
    """Raise :class:`RejectedMessage` unless ``obj`` is an ``expected`` at a version we read."""
    want = expected.wire_type()
    got = obj.get("type")
    if got != want:
        raise RejectedMessage("wrong_type", f"expected a {want} message, got type={got!r}")
    version = obj.get("schema_version")
    # Any msgpack value may come here, unhashable ones too (found by fuzzing).
    if type(version) is not int or version not in COMPATIBLE_VERSIONS:
        raise RejectedMessage(
            "version",
            f"{want} schema_version {version!r} is not one this reader understands "
            f"({sorted(COMPATIBLE_VERSIONS)})",
        )


def _validate(obj: dict, expected: type[M], limits: Limits) -> M:
    try:
        return expected.model_validate(obj, context={"limits": limits})
    except ValidationError as e:
        errors = e.errors(include_url=False, include_input=False)
        first = next((x for x in errors if x["type"] == "limit"), errors[0])
        where = ".".join(str(p) for p in first["loc"]) or expected.wire_type()
        raise RejectedMessage(
            "limit" if first["type"] == "limit" else "invalid",
            f"{expected.wire_type()}.{where}: {first['msg']} ({e.error_count()} errors)",
        ) from None


def decode(
    payload: bytes | bytearray | memoryview, expected: type[M], limits: Limits = DEFAULT_LIMITS
) -> M:
    """The ``expected`` message in a msgpack ``payload``, within ``limits``; raises
    :class:`RejectedMessage`."""
    obj = _unpack(payload, limits)
    check_header(obj, expected)
    return _validate(obj, expected, limits)


def decode_json(payload: bytes | str, expected: type[M], limits: Limits = DEFAULT_LIMITS) -> M:
    """The ``expected`` message in a JSON payload (what ``format=json`` queries return)."""
    check_size(len(payload), limits)
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as e:
        raise RejectedMessage("msgpack", f"not JSON ({e})") from None
    if not isinstance(obj, dict):
        raise RejectedMessage("not_a_map", f"expected a JSON object, got {type(obj).__name__}")
    check_header(obj, expected)
    try:
        return expected.model_validate_json(payload, context={"limits": limits})
    except ValidationError as e:
        first = e.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        reason = "limit" if first["type"] == "limit" else "invalid"
        raise RejectedMessage(reason, f"{expected.wire_type()}.{where}: {first['msg']}") from None


def decode_any(payload: bytes | bytearray | memoryview, limits: Limits = DEFAULT_LIMITS) -> Message:
    """Whatever known message ``payload`` holds (for tools that listen on wildcards)."""
    obj = _unpack(payload, limits)
    name = obj.get("type")
    model = BY_TYPE.get(name) if isinstance(name, str) else None
    if model is None:
        raise RejectedMessage("wrong_type", f"unknown message type {obj.get('type')!r}")
    check_header(obj, model)
    return _validate(obj, model, limits)
