"""msgpack with zero-copy byte strings: large ``bin`` values packed by reference, unpacked as views.

:func:`pack` produces exactly what ``msgpack.packb(obj, use_bin_type=True)`` produces, but a
large byte string (an image, a point array) is copied once, straight from its buffer into the
payload, instead of twice (into the packer's buffer, then into the returned ``bytes``).
:func:`unpack_views` reads a payload like ``msgpack.unpackb(payload, raw=False,
strict_map_key=True)`` except that each ``bin`` of at least :data:`VIEW_MIN` bytes comes back as
a read-only ``memoryview`` slice of the payload: no copy, so ``np.frombuffer`` over it views the
received bytes. It raises :class:`MsgpackError` (a ``ValueError``) for any malformed input, and
:class:`MsgpackLimit` (one of those) for a payload over its :class:`~.limits.Limits`: an array,
map or string longer than allowed is refused at its header, before anything is built from it,
and so is the value that exceeds the payload's budget of values.
"""

from __future__ import annotations

import struct

import msgpack
from wastedepth.schemas.limits import DEFAULT_LIMITS, Limits

# Byte strings at least this long are packed by reference and unpacked as views.
VIEW_MIN = 1024
MAX_DEPTH = 64

_BIN_HDR = ((0xFF, struct.Struct(">BB"), 0xC4), (0xFFFF, struct.Struct(">BH"), 0xC5))
_BIN32 = struct.Struct(">BI")


class MsgpackError(ValueError):
    """A payload that is not well-formed msgpack (truncated, bad byte, extra data, bad key)."""


class MsgpackLimit(MsgpackError):
    """Well-formed msgpack over a limit (an array, map or string too long; too many values)."""


def _bin_header(n: int) -> bytes:
    for limit, st, code in _BIN_HDR:
        if n <= limit:
            return st.pack(code, n)
    return _BIN32.pack(0xC6, n)


def _parts(obj, out: list, packer: msgpack.Packer) -> None:
    if isinstance(obj, dict):
        out.append(packer.pack_map_header(len(obj)))
        for k, v in obj.items():
            out.append(packer.pack(k))
            _parts(v, out, packer)
    else:
        pack_parts(obj, out, packer)


def pack_parts(obj, out: list, packer: msgpack.Packer) -> None:
    """Append the msgpack of ``obj`` (not a dict) to ``out``: a large byte string as its ``bin``
    header and a reference to its buffer, anything else packed by ``packer``."""
    if isinstance(obj, bytes | bytearray | memoryview) and _nbytes(obj) >= VIEW_MIN:
        mv = memoryview(obj).cast("B") if isinstance(obj, memoryview) else obj
        out.append(_bin_header(len(mv)))
        out.append(mv)
    else:
        out.append(packer.pack(obj))


def _nbytes(b) -> int:
    return b.nbytes if isinstance(b, memoryview) else len(b)


def pack(obj) -> bytes:
    """``obj`` (dicts, lists, scalars, str, bytes or memoryviews) as one msgpack payload."""
    out: list = []
    _parts(obj, out, msgpack.Packer(use_bin_type=True, autoreset=True))
    return b"".join(out)


# ------------------------------------------------------------------------------- unpacking

_U8, _U16, _U32, _U64 = (struct.Struct(f">{c}") for c in "BHIQ")
_I8, _I16, _I32, _I64 = (struct.Struct(f">{c}") for c in "bhiq")
_F32, _F64 = struct.Struct(">f"), struct.Struct(">d")
_FIXED = {  # first byte -> (struct, kind) of the values with a fixed-size body
    0xCA: _F32, 0xCB: _F64, 0xCC: _U8, 0xCD: _U16, 0xCE: _U32, 0xCF: _U64,
    0xD0: _I8, 0xD1: _I16, 0xD2: _I32, 0xD3: _I64,
}  # fmt: skip
_LEN = {  # first byte -> (length struct, kind)
    0xC4: (_U8, "bin"), 0xC5: (_U16, "bin"), 0xC6: (_U32, "bin"),
    0xD9: (_U8, "str"), 0xDA: (_U16, "str"), 0xDB: (_U32, "str"),
    0xDC: (_U16, "array"), 0xDD: (_U32, "array"), 0xDE: (_U16, "map"), 0xDF: (_U32, "map"),
    0xC7: (_U8, "ext"), 0xC8: (_U16, "ext"), 0xC9: (_U32, "ext"),
}  # fmt: skip
_FIXEXT = {0xD4: 1, 0xD5: 2, 0xD6: 4, 0xD7: 8, 0xD8: 16}


class _Reader:
    def __init__(self, payload, limits: Limits):
        self.buf = memoryview(payload).cast("B").toreadonly()
        self.n = len(self.buf)
        self.limits = limits
        self.values_left = limits.max_values

    def check_len(self, kind: str, n: int, cap: int, name: str) -> None:
        if n > cap:
            raise MsgpackLimit(f"a msgpack {kind} of {n} exceeds the limit {cap} ({name})")

    def take(self, pos: int, n: int) -> memoryview:
        end = pos + n
        if end > self.n:
            raise MsgpackError(f"truncated: needs {end} bytes, payload has {self.n}")
        return self.buf[pos:end]

    def read(self, pos: int, depth: int):
        """(value, position after it) of the value at ``pos``."""
        if pos >= self.n:
            raise MsgpackError(f"truncated at byte {pos}")
        self.values_left -= 1
        if self.values_left < 0:
            raise MsgpackLimit(
                f"more than {self.limits.max_values} msgpack values in the payload (max_values)"
            )
        b = self.buf[pos]
        pos += 1
        if b <= 0x7F:
            return b, pos
        if b >= 0xE0:
            return b - 0x100, pos
        if 0xA0 <= b <= 0xBF:
            return self.text(pos, b & 0x1F)
        if 0x80 <= b <= 0x8F:
            return self.map(pos, b & 0x0F, depth)
        if 0x90 <= b <= 0x9F:
            return self.array(pos, b & 0x0F, depth)
        if b == 0xC0:
            return None, pos
        if b == 0xC2 or b == 0xC3:
            return b == 0xC3, pos
        st = _FIXED.get(b)
        if st is not None:
            return st.unpack(self.take(pos, st.size))[0], pos + st.size
        if b in _LEN:
            st, kind = _LEN[b]
            n = st.unpack(self.take(pos, st.size))[0]
            pos += st.size
            if kind == "bin":
                v = self.take(pos, n)
                return (v if n >= VIEW_MIN else bytes(v)), pos + n
            if kind == "str":
                return self.text(pos, n)
            if kind == "array":
                return self.array(pos, n, depth)
            if kind == "map":
                return self.map(pos, n, depth)
            return self.ext(pos, n)
        if b in _FIXEXT:
            return self.ext(pos, _FIXEXT[b])
        raise MsgpackError(f"byte 0x{b:02x} at {pos - 1} starts no msgpack value")

    def text(self, pos: int, n: int):
        self.check_len("string", n, self.limits.max_str_len, "max_str_len")
        try:
            return str(self.take(pos, n), "utf-8"), pos + n
        except UnicodeDecodeError as e:
            raise MsgpackError(f"a str that is not UTF-8 ({e})") from None

    def ext(self, pos: int, n: int):
        self.check_len("ext", n, self.limits.max_str_len, "max_str_len")
        code = _I8.unpack(self.take(pos, 1))[0]
        return msgpack.ExtType(code, bytes(self.take(pos + 1, n))), pos + 1 + n

    def array(self, pos: int, n: int, depth: int):
        self.check_len("array", n, self.limits.max_array_len, "max_array_len")
        if depth >= MAX_DEPTH:
            raise MsgpackError(f"nested deeper than {MAX_DEPTH}")
        out = []
        for _ in range(n):
            v, pos = self.read(pos, depth + 1)
            out.append(v)
        return out, pos

    def map(self, pos: int, n: int, depth: int):
        self.check_len("map", n, self.limits.max_map_len, "max_map_len")
        if depth >= MAX_DEPTH:
            raise MsgpackError(f"nested deeper than {MAX_DEPTH}")
        out = {}
        for _ in range(n):
            k, pos = self.read(pos, depth + 1)
            if not isinstance(k, str | bytes):
                raise MsgpackError(f"map key {k!r}: only str keys are allowed")
            out[k], pos = self.read(pos, depth + 1)
        return out, pos


def unpack_views(payload: bytes | bytearray | memoryview, limits: Limits = DEFAULT_LIMITS):
    """The object in ``payload``; ``bin`` values of >= :data:`VIEW_MIN` bytes as views of it."""
    r = _Reader(payload, limits)
    obj, pos = r.read(0, 0)
    if pos != r.n:
        raise MsgpackError(f"extra data: {r.n - pos} bytes after the value")
    return obj
