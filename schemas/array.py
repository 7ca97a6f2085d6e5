"""Arrays and images on the wire: dtype + shape + bytes, decoded as numpy views without copies.

An :class:`Array` is the only way a message carries a numeric array: the dtype is an explicit
little-endian numpy type string (``"<f4"``), the shape a list of sizes, and ``data`` the C-order
bytes (a msgpack ``bin``). ``to_numpy()`` is ``np.frombuffer`` over those bytes: a read-only view,
no copy. An :class:`Image` is a camera image, raw (``rgb8``, ``z16``) or compressed (``jpeg``,
``png``); the compression helpers import OpenCV only when called.

Byte fields are :data:`Blob`: ``bytes`` on the wire and in the JSON Schema, but a received message
holds a read-only ``memoryview`` of the payload there (no copy), and a message built with
``from_numpy`` / ``Image.rgb`` / ``Image.depth`` holds a view of the caller's array until it is
encoded (one copy, straight into the payload): do not modify the array meanwhile.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    WrapSerializer,
    WrapValidator,
    model_validator,
)

# The dtypes a message may carry; all explicit little-endian (or byte-sized) so that a client
# in any language knows the byte order without asking.
DTYPES = ("|u1", "|i1", "|b1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f4", "<f8")

WIRE_CONFIG = ConfigDict(
    frozen=True, extra="forbid", ser_json_bytes="base64", val_json_bytes="base64"
)


def _keep_view(value, handler):
    """A memoryview stays a 1-D read-only byte view; anything else goes to pydantic's bytes."""
    if isinstance(value, memoryview):
        try:
            return value.cast("B").toreadonly() if value.format != "B" else value.toreadonly()
        except TypeError as e:  # not C-contiguous
            raise ValueError(f"a byte view must be C-contiguous ({e})") from None
    return handler(value)


def _dump_view(value, handler, info: SerializationInfo):
    """Python dumps keep views (the encoder copies them once); JSON dumps base64 them."""
    if isinstance(value, memoryview):
        return handler(value.tobytes()) if info.mode_is_json() else value
    return handler(value)


# bytes, or a zero-copy view of a payload or of an array (see the module docstring).
Blob = Annotated[bytes, WrapValidator(_keep_view), WrapSerializer(_dump_view)]


def _view(a: np.ndarray) -> memoryview:
    """A read-only byte view of the C-contiguous array ``a``."""
    return memoryview(a.reshape(-1).view(np.uint8)).toreadonly()


class Array(BaseModel):
    """An n-dimensional array: ``dtype`` (one of :data:`DTYPES`), ``shape``, C-order ``data``."""

    model_config = WIRE_CONFIG

    dtype: Literal[DTYPES]  # type: ignore[valid-type]
    shape: tuple[int, ...] = Field(max_length=8)
    data: Blob

    @model_validator(mode="after")
    def _check_size(self) -> Array:
        if any(s < 0 for s in self.shape):
            raise ValueError(f"shape must be non-negative, got {list(self.shape)}")
        want = math.prod(self.shape) * np.dtype(self.dtype).itemsize
        if len(self.data) != want:
            raise ValueError(
                f"data holds {len(self.data)} bytes, dtype {self.dtype} x shape "
                f"{list(self.shape)} needs {want}"
            )
        return self

    @classmethod
    def from_numpy(cls, a: np.ndarray) -> Array:
        """Wrap ``a`` (any shape; converted to its little-endian dtype, C order)."""
        a = np.asarray(a)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        a = np.ascontiguousarray(a, dtype=dt)
        if a.dtype.str not in DTYPES:
            raise ValueError(f"dtype {a.dtype.str} cannot go on the wire; allowed: {DTYPES}")
        if len(a.shape) > 8:
            raise ValueError(f"at most 8 dimensions, got {a.ndim}")
        # dtype, shape and size come from the array itself: nothing left to validate.
        return cls.model_construct(dtype=a.dtype.str, shape=tuple(a.shape), data=_view(a))

    def to_numpy(self) -> np.ndarray:
        """A read-only numpy view of ``data`` (no copy)."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype)).reshape(self.shape)


_RAW = {"rgb8": ("|u1", 3), "z16": ("<u2", 1)}


class Image(BaseModel):
    """One camera image.

    ``encoding``: ``rgb8`` (H, W, 3) uint8 RGB, C order; ``z16`` (H, W) uint16 little-endian depth
    units (times ``CameraFrame.depth_scale_m`` = metres, 0 = no data); ``jpeg`` an RGB picture
    compressed as JPEG; ``png`` a 16-bit single-channel PNG of z16 depth.
    """

    model_config = WIRE_CONFIG

    encoding: Literal["rgb8", "z16", "jpeg", "png"]
    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    data: Blob

    @model_validator(mode="after")
    def _check_size(self) -> Image:
        if self.encoding in _RAW:
            dtype, ch = _RAW[self.encoding]
            want = self.width * self.height * ch * np.dtype(dtype).itemsize
            if len(self.data) != want:
                raise ValueError(
                    f"{self.encoding} {self.width}x{self.height} needs {want} bytes, "
                    f"got {len(self.data)}"
                )
        return self

    @classmethod
    def rgb(cls, rgb: np.ndarray, jpeg_quality: int | None = None) -> Image:
        """An RGB image (H, W, 3) uint8, raw or JPEG-compressed at ``jpeg_quality`` (1-100)."""
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb: expected shape (H, W, 3), got {rgb.shape}")
        h, w = rgb.shape[:2]
        if jpeg_quality is None:
            return cls._raw("rgb8", rgb)
        import cv2

        ok, buf = cv2.imencode(
            ".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        )
        if not ok:
            raise ValueError("JPEG encoding failed")
        return cls(encoding="jpeg", width=w, height=h, data=buf.tobytes())

    @classmethod
    def depth(cls, depth_raw: np.ndarray, png: bool = False) -> Image:
        """A depth image (H, W) uint16 in depth units, raw z16 or lossless 16-bit PNG."""
        d = np.ascontiguousarray(depth_raw, dtype="<u2")
        if d.ndim != 2:
            raise ValueError(f"depth: expected shape (H, W), got {d.shape}")
        h, w = d.shape
        if not png:
            return cls._raw("z16", d)
        import cv2

        ok, buf = cv2.imencode(".png", d.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ValueError("PNG encoding failed")
        return cls(encoding="png", width=w, height=h, data=buf.tobytes())

    @classmethod
    def _raw(cls, encoding: str, a: np.ndarray) -> Image:
        h, w = a.shape[:2]
        if not (0 < h <= 16384 and 0 < w <= 16384):
            raise ValueError(f"{encoding}: image size {w}x{h} out of range 1-16384")
        # Encoding, size and byte count come from the array itself: nothing left to validate.
        return cls.model_construct(encoding=encoding, width=w, height=h, data=_view(a))

    def to_numpy(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB for rgb8/jpeg, (H, W) uint16 for z16/png.

        Raw encodings are read-only views of ``data`` (no copy); compressed ones are decoded.
        Raises ValueError when the compressed bytes do not decode to the announced size.
        """
        if self.encoding in _RAW:
            dtype, ch = _RAW[self.encoding]
            shape = (self.height, self.width, ch) if ch > 1 else (self.height, self.width)
            return np.frombuffer(self.data, dtype=np.dtype(dtype)).reshape(shape)
        import cv2

        flag = cv2.IMREAD_COLOR if self.encoding == "jpeg" else cv2.IMREAD_UNCHANGED
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), flag)
        if img is None:
            raise ValueError(f"{self.encoding}: the bytes do not decode as an image")
        if self.encoding == "jpeg":
            img = img[..., ::-1]
        elif img.dtype != np.uint16 or img.ndim != 2:
            raise ValueError(
                f"png: expected a 16-bit single-channel image, got {img.dtype} {img.shape}"
            )
        if img.shape[:2] != (self.height, self.width):
            raise ValueError(
                f"{self.encoding}: decodes to {img.shape[1]}x{img.shape[0]}, "
                f"announced {self.width}x{self.height}"
            )
        return img
