"""Where an object's depth is read, and where its 3D position is put.

The region of an object is its bounding box shrunk about its centre, or its mask. We read the
paper's "BB reduced by 40%" as *each side scaled by 1 - 0.4 = 0.6 about the box centre* (the
area falls to 36%); ``shrink=0`` is the whole box. Boxes are ``xyxy`` in pixels with exclusive
right/bottom edges (the integer box [10, 20) covers columns 10..19); the shrunk box is rounded
to whole pixels, keeps at least one pixel when the box is not empty, and is clipped to the
image. Masks are used as given (no shrink), restricted to their box.

The 3D position back-projects the box centre (or the mask centroid) at the estimated depth
with ``K`` (undistorting the pixel first when the intrinsics carry distortion), in the camera
frame: x right, y down, z forward, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.errors import InputError
from wastedepth.estimate.robust import centre_weights
from wastedepth.estimate.status import Status
from wastedepth.types import Detections, FusedDepth

DEFAULT_SHRINK = 0.4  # the paper's reduced BB


def shrink_boxes(xyxy: np.ndarray, shrink: float, width: int, height: int) -> np.ndarray:
    """Integer pixel regions of boxes shrunk about their centres and clipped to the image.

    Args:
        xyxy: (N, 4) float boxes, pixels, exclusive right/bottom edges.
        shrink: fraction in [0, 1) removed from each side length (0.4 -> sides x 0.6).
        width, height: image size.

    Returns:
        (N, 4) int32 ``[x0, y0, x1, y1]`` with exclusive ends; ``x1 <= x0`` means empty.

    >>> shrink_boxes(np.array([[10.0, 10.0, 20.0, 30.0]]), 0.4, 640, 480).tolist()
    [[12, 14, 18, 26]]
    """
    b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    scale = 1.0 - shrink
    c = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1)
    half = np.stack([(b[:, 2] - b[:, 0]), (b[:, 3] - b[:, 1])], axis=1) * (scale / 2)
    lo = np.floor(c - half + 0.5)
    hi = np.floor(c + half + 0.5)
    # A non-empty box keeps at least its centre pixel.
    thin = (hi <= lo) & (half > 0)
    lo = np.where(thin, np.floor(c), lo)
    hi = np.where(thin, lo + 1, hi)
    lim = np.array([width, height], dtype=np.float64)
    lo = np.clip(lo, 0, lim)
    hi = np.clip(hi, 0, lim)
    return np.concatenate([lo, hi], axis=1).astype(np.int32)


def as_boxes(boxes, masks) -> tuple[np.ndarray, np.ndarray | None]:
    """Checked (N, 4) float64 boxes and (N, H, W) bool masks (or None) from the caller's input.

    ``boxes`` is (N, 4) xyxy, one (4,) box, :class:`Detections`, or None when ``masks`` is
    given (each box is then its mask's bounding box); raises InputError on a wrong shape, a
    mask count that does not match the boxes, or a non-finite box.
    """
    if isinstance(boxes, Detections):
        xyxy = boxes.xyxy
    elif boxes is None:
        if masks is None:
            raise InputError("estimate: need boxes, masks, or both")
        xyxy = None
    else:
        xyxy = np.asarray(boxes, dtype=np.float64)
        if xyxy.size == 0:
            xyxy = xyxy.reshape(0, 4)
        if xyxy.ndim == 1 and xyxy.shape[0] == 4:
            xyxy = xyxy[None]
        if xyxy.ndim != 2 or xyxy.shape[1] != 4:
            raise InputError(f"boxes: expected shape (N, 4) xyxy, got {np.shape(boxes)}")
    m = None
    if masks is not None:
        m = np.asarray(masks)
        if m.ndim == 2:
            m = m[None]
        if m.ndim != 3:
            raise InputError(f"masks: expected shape (N, H, W), got {m.shape}")
        m = m.astype(bool, copy=False)
        if xyxy is None:
            rows, cols = m.any(axis=2), m.any(axis=1)
            xyxy = np.zeros((len(m), 4))
            for i in range(len(m)):
                r, c = np.flatnonzero(rows[i]), np.flatnonzero(cols[i])
                if len(r):
                    xyxy[i] = (c[0], r[0], c[-1] + 1, r[-1] + 1)
        elif len(m) != len(xyxy):
            raise InputError(f"masks: expected {len(xyxy)} masks (one per box), got {len(m)}")
    xyxy = np.asarray(xyxy, dtype=np.float64)
    bad = ~np.isfinite(xyxy).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"boxes: box {i} has non-finite coordinates {xyxy[i].tolist()}")
    return xyxy, m


def back_project(uv: np.ndarray, z: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(N, 2) pixels (centres at integers) at depths (N,) -> (N, 3) camera-frame points."""
    if camera.has_distortion and len(uv):
        import cv2  # here: ``up`` reads the method names from this package and needs no OpenCV

        xn = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    else:
        K = camera.K
        yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xn = np.stack([(uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0], yn], axis=1)
    return np.concatenate([xn * z[:, None], z[:, None]], axis=1)


@dataclass(frozen=True)
class Pixels:
    """The non-zero depths of one object's region, extracted once for every method.

    Attributes:
        vals: (n,) float32 depths (m) in row-major pixel order; srcs: (n,) their source codes.
        vs: ``vals`` sorted ascending, or None when no method needs them.
        sel: (h, w) bool, which pixels of the region ``vals`` are.
        region: (x0, y0, x1, y1) the region's pixels, exclusive ends.
        centroid: (2,) pixel where the object's 3D position is put (box centre, mask centroid).
        interp_region: (h, w) bool, ``FusedDepth.interpolated`` over the region (a view), or
            None when the fused depth does not say; :attr:`interp` reads it at ``sel``.
    """

    vals: np.ndarray
    srcs: np.ndarray
    vs: np.ndarray | None
    sel: np.ndarray
    region: tuple[int, int, int, int]
    centroid: np.ndarray
    interp_region: np.ndarray | None = None

    @cached_property
    def interp(self) -> np.ndarray | None:
        """(n,) bool, which of ``vals`` are interpolated LiDAR points, or None when not known
        (read only where a method asks: most regions never need it)."""
        return None if self.interp_region is None else self.interp_region[self.sel]

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) image columns and (n,) rows of ``vals`` (read-only; computed once: the
        occlusion step asks for them once per pair of overlapping objects)."""
        return self._coords

    @cached_property
    def _coords(self) -> tuple[np.ndarray, np.ndarray]:
        ys, xs = np.nonzero(self.sel)
        xs, ys = xs + self.region[0], ys + self.region[1]
        xs.flags.writeable = ys.flags.writeable = False
        return xs, ys

    @cached_property
    def _memo(self) -> dict:
        """What :meth:`inside` and :meth:`weights` computed, by their arguments: a frame's
        occlusion step asks the same of one region once per pair and round."""
        return {}

    def inside(self, box: np.ndarray) -> np.ndarray:
        """(n,) bool, read-only: which of ``vals`` lie in ``box`` (4,) xyxy, exclusive ends
        (``x0 <= x < x1``, ``y0 <= y < y1`` for the pixel's integer column and row).

        >>> px = Pixels(np.ones(4, np.float32), np.zeros(4, np.uint8), None,
        ...             np.ones((2, 2), bool), (10, 20, 12, 22), np.zeros(2))
        >>> px.inside(np.array([10.5, 19.0, 13.0, 21.0])).tolist()
        [False, True, False, False]
        """
        # For integer pixels, x >= b <=> x >= ceil(b) and x < b <=> x < ceil(b).
        c = tuple(math.ceil(float(v)) for v in box[:4])
        key = ("inside", *c)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        xs, ys = self.coords()
        out = np.zeros(len(xs), bool)
        # The pixels are in row-major order: the rows of the box are one run of them.
        r0, r1 = np.searchsorted(ys, (c[1], c[3]), side="left")
        if r1 > r0:
            x = xs[r0:r1]
            out[r0:r1] = (x >= c[0]) & (x < c[2])
        out.flags.writeable = False
        self._memo[key] = out
        return out

    def weights(self, box: np.ndarray, sigma: float) -> np.ndarray:
        """(n,) read-only centre weights of ``vals`` for ``box`` (4,) xyxy
        (:func:`~wastedepth.estimate.robust.centre_weights` of the region at ``sel``)."""
        key = ("weights", *(float(v) for v in box[:4]), float(sigma))
        hit = self._memo.get(key)
        if hit is None:
            hit = centre_weights(box, self.region, sigma)[self.sel]
            hit.flags.writeable = False
            self._memo[key] = hit
        return hit

    def without(self, drop: np.ndarray) -> Pixels:
        """The same region less the pixels ``drop`` (n,) bool marks (the centre weights
        already computed go with them)."""
        keep = ~drop
        sel = self.sel.copy()
        flat = sel.reshape(-1)
        flat[np.flatnonzero(flat)[drop]] = False
        vals = self.vals[keep]
        vs = np.sort(vals) if self.vs is not None else None
        out = Pixels(vals, self.srcs[keep], vs, sel, self.region, self.centroid, self.interp_region)
        memo = out._memo
        for key, w in self._memo.items():
            if key[0] == "weights":
                sub = w[keep]
                sub.flags.writeable = False
                memo[key] = sub
        return out


def box_centres(xyxy: np.ndarray) -> np.ndarray:
    """(N, 2) box centres in pixel-centre coordinates (where a 3D position is put)."""
    return np.stack(
        [(xyxy[:, 0] + xyxy[:, 2]) / 2 - 0.5, (xyxy[:, 1] + xyxy[:, 3]) / 2 - 0.5], axis=1
    )


def object_pixels(
    fused: FusedDepth,
    box: np.ndarray,
    region: np.ndarray,
    mask: np.ndarray | None,
    need_sort: bool,
) -> Pixels | Status:
    """The :class:`Pixels` of one object, or the :class:`Status` that says why it has none.

    Args:
        box: (4,) its xyxy box; region: (4,) int its pixel region (shrunk, clipped box).
        mask: (H, W) bool its mask, or None; when given it bounds the region.
        need_sort: also sort the values (for the methods that need ranks).
    """
    x0, y0, x1, y1 = region.tolist()
    if box[2] <= box[0] or box[3] <= box[1]:
        return Status.EMPTY_MASK if mask is not None and not mask.any() else Status.EMPTY_BOX
    if x1 <= x0 or y1 <= y0:
        return Status.OUTSIDE_IMAGE
    crop = fused.depth_m[y0:y1, x0:x1]
    sel = crop > 0
    centroid = box_centres(box[None])[0]
    if mask is not None:
        mc = mask[y0:y1, x0:x1]
        if not mc.any():
            return Status.EMPTY_MASK
        sel &= mc
        ys, xs = np.nonzero(mc)
        centroid = np.array([xs.mean() + x0, ys.mean() + y0])
    vals = crop[sel]
    srcs = fused.source[y0:y1, x0:x1][sel]
    vs = np.sort(vals) if len(vals) and need_sort else None
    interp = None if fused.interpolated is None else fused.interpolated[y0:y1, x0:x1]
    return Pixels(vals, srcs, vs, sel, (x0, y0, x1, y1), centroid, interp)
