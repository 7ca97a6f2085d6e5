"""Image pre-processing for detectors: resize or letterbox, colour order, normalisation, NCHW.

Each model family fixes these choices (Ultralytics: centred letterbox padded with 114, RGB,
divided by 255; YOLOX: top-left letterbox, BGR, 0-255; NanoDet: plain resize, BGR, mean/std),
so they are data (:class:`PreprocessSpec`), not code paths. :func:`prepare` also returns the
:class:`Transform` that maps boxes from network-input pixels back to original-image pixels;
:func:`prepare_batch` does the same for several images into one batch tensor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from wastedepth.errors import InputError

LETTERBOX_CENTRE = "letterbox"
LETTERBOX_TOPLEFT = "letterbox-topleft"
RESIZE = "resize"
MODES = (LETTERBOX_CENTRE, LETTERBOX_TOPLEFT, RESIZE)


@dataclass(frozen=True)
class PreprocessSpec:
    """How a model wants its input.

    Attributes:
        size: (h, w) network input size, pixels.
        mode: ``"letterbox"`` (keep aspect, centred, Ultralytics), ``"letterbox-topleft"``
            (keep aspect, pasted at the top-left corner, YOLOX) or ``"resize"`` (stretch).
        pad_value: grey level of the letterbox padding (0-255).
        bgr: feed channels in BGR order (OpenCV-trained models) instead of RGB.
        scale: multiply pixel values (0-255) by this first (1/255 for Ultralytics).
        mean, std: per channel (fed order): ``(x * scale - mean) / std``; None = 0 / 1.
    """

    size: tuple[int, int]
    mode: str = LETTERBOX_CENTRE
    pad_value: int = 114
    bgr: bool = False
    scale: float = 1.0 / 255.0
    mean: tuple[float, float, float] | None = None
    std: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"preprocess mode: expected one of {MODES}, got {self.mode!r}")
        h, w = self.size
        if h <= 0 or w <= 0:
            raise InputError(f"preprocess size: expected positive (h, w), got {self.size}")

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-channel gain and offset (3,) float32 so that fed value = pixel * gain + offset."""
        mean = np.zeros(3) if self.mean is None else np.asarray(self.mean, np.float64)
        std = np.ones(3) if self.std is None else np.asarray(self.std, np.float64)
        return (self.scale / std).astype(np.float32), (-mean / std).astype(np.float32)

    @cached_property
    def gain_offset(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`affine`, computed once (read-only arrays): each frame needs it."""
        gain, offset = self.affine()
        gain.flags.writeable = offset.flags.writeable = False
        return gain, offset

    @cached_property
    def pad_fed(self) -> np.ndarray:
        """(3,) float32 fed value of the padding, channels in fed order: what
        :func:`to_tensor` makes of a ``pad_value`` pixel."""
        grey = np.full((1, 1, 3), self.pad_value, np.uint8)
        return to_tensor(grey, self)[:, 0, 0]


@dataclass(frozen=True)
class Transform:
    """Original-image pixels -> network-input pixels: ``x_in = x * sx + pad_x`` (same for y).

    Attributes:
        sx, sy: scale factors (equal for letterbox).
        pad_x, pad_y: padding added on the left and top, network-input pixels.
        orig_hw: (h, w) of the original image.
        input_hw: (h, w) of the network input.
    """

    sx: float
    sy: float
    pad_x: float
    pad_y: float
    orig_hw: tuple[int, int]
    input_hw: tuple[int, int]

    def boxes_to_original(self, xyxy: np.ndarray) -> np.ndarray:
        """Map (N, 4) boxes from network-input pixels to original pixels, clipped to the image."""
        out = np.empty_like(xyxy, dtype=np.float32)
        out[:, 0::2] = (xyxy[:, 0::2] - self.pad_x) / self.sx
        out[:, 1::2] = (xyxy[:, 1::2] - self.pad_y) / self.sy
        h, w = self.orig_hw
        np.clip(out[:, 0::2], 0, w, out=out[:, 0::2])
        np.clip(out[:, 1::2], 0, h, out=out[:, 1::2])
        return out

    def content_box(self) -> tuple[float, float, float, float]:
        """The (x1, y1, x2, y2) region of the network input that holds the image (no padding)."""
        h, w = self.orig_hw
        return self.pad_x, self.pad_y, self.pad_x + w * self.sx, self.pad_y + h * self.sy


def _check_image(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` as a C-contiguous (H, W, 3) uint8 array; InputError otherwise."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"image: expected shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise InputError(f"image: expected dtype uint8, got {rgb.dtype}")
    return np.ascontiguousarray(rgb)  # OpenCV refuses negative strides (a BGR <-> RGB view)


def _place(orig_hw: tuple[int, int], spec: PreprocessSpec):
    """Where an image of ``orig_hw`` (h, w) lands in the network input: its
    :class:`Transform` and the (top, left, h, w) integer window its resized pixels fill."""
    h0, w0 = orig_hw
    ht, wt = spec.size
    if spec.mode == RESIZE:
        return Transform(wt / w0, ht / h0, 0.0, 0.0, (h0, w0), (ht, wt)), (0, 0, ht, wt)
    r = min(ht / h0, wt / w0)
    nw, nh = min(wt, int(round(w0 * r))), min(ht, int(round(h0 * r)))
    if spec.mode == LETTERBOX_CENTRE:
        # Ultralytics' rounding: the odd pixel of padding goes to the bottom/right.
        left, top = int(round((wt - nw) / 2 - 0.1)), int(round((ht - nh) / 2 - 0.1))
    else:
        left, top = 0, 0
    tf = Transform(nw / w0, nh / h0, float(left), float(top), (h0, w0), (ht, wt))
    return tf, (top, left, nh, nw)


def _resized(rgb: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 resized to ``hw`` (h, w), bilinear; the image itself when it has that
    size already."""
    if hw == rgb.shape[:2]:
        return rgb
    import cv2  # here, not at the top: see the package's docstring

    return cv2.resize(rgb, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)


def resize_and_pad(rgb: np.ndarray, spec: PreprocessSpec) -> tuple[np.ndarray, Transform]:
    """Resize (H, W, 3) uint8 to ``spec.size`` per ``spec.mode`` -> (uint8 canvas, transform)."""
    rgb = _check_image(rgb)
    tf, (top, left, nh, nw) = _place(rgb.shape[:2], spec)
    img = _resized(rgb, (nh, nw))
    if (nh, nw) != tuple(spec.size):
        canvas = np.full((*spec.size, 3), spec.pad_value, np.uint8)
        canvas[top : top + nh, left : left + nw] = img
        img = canvas
    return img, tf


def to_tensor(img: np.ndarray, spec: PreprocessSpec, out: np.ndarray | None = None) -> np.ndarray:
    """(h, w, 3) uint8 RGB -> (3, h, w) float32 in the model's channel order and value range.

    ``out`` (3, h, w) float32 (it may be a strided window of a bigger tensor), if given, is
    filled in place. The channels are split into contiguous planes first (``cv2.split``) so
    that each conversion reads contiguously: 0.46 against 0.73 ms for a 640 x 480 image through
    a strided (h, w, 3) -> (3, h, w) view, measured on this 2-core machine. (A ``cv2.LUT`` of
    the 256 fed values per channel gives the same values but ran slower: 0.21 against 0.14 ms
    for 512 x 384, and ``cv2.dnn.blobFromImage`` took 2-3 ms.)
    """
    gain, offset = spec.gain_offset
    import cv2  # here, not at the top: see the package's docstring

    planes = cv2.split(np.ascontiguousarray(img))
    if spec.bgr:
        planes = planes[::-1]
    if out is None:
        out = np.empty((3, *img.shape[:2]), np.float32)
    for c, plane in enumerate(planes):
        np.multiply(plane, gain[c], out=out[c], dtype=np.float32)
        if offset[c]:
            out[c] += offset[c]
    return out


def prepare(rgb: np.ndarray, spec: PreprocessSpec, out: np.ndarray | None = None):
    """One image -> ((3, h, w) float32 input, :class:`Transform`) for a model with ``spec``.

    The resized image is converted straight into its window of the input (``out`` if given)
    and only the letterbox's borders are set to the padding's fed value: no padded uint8
    canvas is built and converted (the values are those of :func:`resize_and_pad` then
    :func:`to_tensor`, bit for bit).
    """
    rgb = _check_image(rgb)
    tf, (top, left, nh, nw) = _place(rgb.shape[:2], spec)
    if out is None:
        out = np.empty((3, *spec.size), np.float32)
    to_tensor(_resized(rgb, (nh, nw)), spec, out[:, top : top + nh, left : left + nw])
    if (nh, nw) != tuple(spec.size):
        pad = spec.pad_fed[:, None, None]
        out[:, :top] = pad
        out[:, top + nh :] = pad
        out[:, top : top + nh, :left] = pad
        out[:, top : top + nh, left + nw :] = pad
    return out, tf


def prepare_batch(
    images: Sequence[np.ndarray], spec: PreprocessSpec, out: np.ndarray
) -> list[Transform]:
    """Several (H, W, 3) uint8 RGB images (any sizes) -> ``out[:B]`` (B, 3, h, w) float32 filled
    and their :class:`Transform` s: each image resized or letterboxed and converted straight
    into its slot of the batch tensor (the values :func:`prepare` gives it alone).

    Not one conversion over a stacked (B, h, w, 3) canvas: measured on 8 simulator frames at
    640 x 480 that costs an extra copy per image and ran no faster (1.72 against 1.65 ms an
    image, the machine loaded), the per-image work being one ufunc call over the image anyway.
    """
    n = len(images)
    ht, wt = spec.size
    if out.shape[0] < n or out.shape[1:] != (3, ht, wt):
        raise InputError(f"batch: expected ({n}+, 3, {ht}, {wt}), got {out.shape}")
    return [prepare(np.asarray(rgb), spec, out=out[i])[1] for i, rgb in enumerate(images)]
