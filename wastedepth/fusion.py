"""Merge the camera depth image with the projected LiDAR depth image (paper section 2.2, Fig. 2).

The paper uses the RGB-D camera for 0.3-3.0 m and the LiDAR beyond 3.0 m, each filling the
other's holes. Per pixel, with ``c`` the camera depth and ``l`` the projected LiDAR depth
(metres, 0 = no data), the rules are tried in this order and the first that matches wins:

1. ``camera_min_m <= c <= camera_max_m``           -> camera (its trusted band; it beats the
   LiDAR there because it is denser and sees thin near objects the beams miss);
2. ``l >= lidar_min_m``                            -> LiDAR (its trusted band, beyond 3 m);
3. ``camera_max_m < c <= camera_fill_max_m``       -> camera (hole filling: far camera depth,
   noisy but better than nothing where no beam landed);
4. ``0 < l < lidar_min_m``                         -> LiDAR (hole filling: a near LiDAR return
   where the camera has no valid depth);
5. otherwise                                        -> no data (0, ``SOURCE_NONE``).

Camera depths below ``camera_min_m`` (under the stereo minimum distance) or above
``camera_fill_max_m`` count as invalid, like the sensor's own 0. So with the defaults:
camera valid and in range -> camera (whatever the LiDAR says); camera valid beyond 3 m and a
LiDAR return beyond 3 m -> LiDAR; camera beyond 3 m and no LiDAR -> camera; camera invalid ->
LiDAR whatever its depth; neither -> none. The one conflict of two out-of-band readings, camera
beyond ``camera_max_m`` and a LiDAR return nearer than ``lidar_min_m`` at the same pixel, goes
to the camera: the camera is registered to the RGB image, and such a pair mostly comes from a
LiDAR point bleeding over an object edge (calibration error, interpolation across an edge);
set ``lidar_min_m=0`` to let every LiDAR return win outside the camera's band. Camera-only (no
LiDAR image) and LiDAR-only (no camera image) both work: the missing sensor never matches.

:class:`Fuser` holds preallocated frame-sized buffers and reuses them on every call, so a
stream of frames allocates nothing per frame beyond a few small temporaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wastedepth.errors import ConfigError, InputError
from wastedepth.types import SOURCE_LIDAR, SOURCE_NONE, FusedDepth


@dataclass(frozen=True)
class FusionConfig:
    """Thresholds of the fusion and of the LiDAR preparation before it.

    Attributes:
        camera_min_m, camera_max_m: the camera's trusted band (paper: 0.3-3.0 m).
        camera_fill_max_m: camera depths in (camera_max_m, camera_fill_max_m] fill LiDAR holes;
            beyond it camera depth is discarded (D435i-like streams stop at about 10 m).
        lidar_min_m: the LiDAR's trusted band starts here (paper: beyond 3.0 m); nearer returns
            only fill camera holes.
        lidar_min_depth_m: LiDAR points nearer than this along the optical axis are not
            projected (behind or grazing the camera).
        densify_factor: LiDAR densification factor between adjacent beams (1 = none; paper: 2).
        max_range_jump_m: densification rejects interpolated points between two beams whose
            ranges differ by more than this plus 10% (a depth discontinuity, unless one plane).
        crop_to_camera: crop the scan to the camera's azimuth window before densifying.
        fit_ground: fit each scan's ground (:func:`wastedepth.estimate.ground.fit_ground`, on
            the points that reach the image) and attach it to the fused depth, for
            ``segment3d``.
    """

    camera_min_m: float = 0.3
    camera_max_m: float = 3.0
    camera_fill_max_m: float = 10.0
    lidar_min_m: float = 3.0
    lidar_min_depth_m: float = 0.05
    densify_factor: int = 2
    max_range_jump_m: float = 0.3
    crop_to_camera: bool = True
    fit_ground: bool = True

    def __post_init__(self) -> None:
        for name in (
            "camera_min_m",
            "camera_max_m",
            "camera_fill_max_m",
            "lidar_min_m",
            "lidar_min_depth_m",
            "max_range_jump_m",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"FusionConfig.{name}: expected a finite number >= 0, got {v!r}")
        if not self.camera_min_m <= self.camera_max_m <= self.camera_fill_max_m:
            raise ConfigError(
                "FusionConfig: expected camera_min_m <= camera_max_m <= camera_fill_max_m, got "
                f"{self.camera_min_m} / {self.camera_max_m} / {self.camera_fill_max_m}"
            )
        if not (isinstance(self.densify_factor, int) and self.densify_factor >= 1):
            raise ConfigError(
                "FusionConfig.densify_factor: expected an integer >= 1, "
                f"got {self.densify_factor!r}"
            )


def fusion_config(
    *,
    densify: int | None = None,
    camera_range: tuple[float, float] | None = None,
    lidar_min_m: float | None = None,
) -> FusionConfig:
    """The one builder of a :class:`FusionConfig` from a user's choices (``wastedepth fuse``'s
    and the fusion service's flags, the evaluation's modalities); None keeps FusionConfig's
    default. A camera band reaching beyond ``camera_fill_max_m`` widens the fill band with it.

    >>> fusion_config(camera_range=(0.2, 12.0)).camera_fill_max_m
    12.0
    """
    d = FusionConfig()
    cmin, cmax = (d.camera_min_m, d.camera_max_m) if camera_range is None else camera_range
    return FusionConfig(
        camera_min_m=cmin,
        camera_max_m=cmax,
        camera_fill_max_m=max(d.camera_fill_max_m, cmax),
        lidar_min_m=d.lidar_min_m if lidar_min_m is None else lidar_min_m,
        densify_factor=d.densify_factor if densify is None else densify,
    )


class Fuser:
    """Fuses frames of one image size into reused buffers.

    The :class:`FusedDepth` returned by :meth:`fuse` is a view of this object's buffers: it is
    valid until the next call. Keep a frame with ``fused.copy()``.

    Args:
        width, height: the camera image size every frame must have.
        config: the fusion thresholds.
    """

    def __init__(self, width: int, height: int, config: FusionConfig | None = None):
        if width <= 0 or height <= 0:
            raise InputError(f"Fuser: image size must be positive, got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.config = config or FusionConfig()
        shape = (self.height, self.width)
        self._depth = np.zeros(shape, np.float32)
        self._source = np.zeros(shape, np.uint8)
        self._cam = np.zeros(shape, np.float32)
        self._m1 = np.zeros(shape, bool)
        self._m2 = np.zeros(shape, bool)
        self._m3 = np.zeros(shape, bool)
        self._m4 = np.zeros(shape, bool)
        self._m5 = np.zeros(shape, bool)
        self._bad = np.zeros(shape, bool)
        self._out = FusedDepth(self._depth, self._source)

    def _check(self, a: np.ndarray, name: str) -> None:
        if a.shape != (self.height, self.width):
            raise InputError(
                f"{name}: expected an image of {self.width}x{self.height} (the calibration's "
                "size), "
                f"got {a.shape[1] if a.ndim > 1 else '?'}x{a.shape[0]} (shape {a.shape})"
            )

    def camera_metres(self, depth: np.ndarray, depth_scale: float) -> np.ndarray:
        """Camera depth in metres, in the internal buffer: z16 x ``depth_scale`` or float metres."""
        self._check(depth, "camera depth")
        if depth.dtype == np.uint16:
            if not (math.isfinite(depth_scale) and depth_scale > 0):
                raise InputError(f"depth_scale: expected a positive number, got {depth_scale!r}")
            np.multiply(depth, np.float32(depth_scale), out=self._cam, casting="unsafe")
        elif depth.dtype.kind == "f":
            np.copyto(self._cam, depth, casting="same_kind")
            # NaN / inf mean "no data" in float depth maps.
            np.isfinite(self._cam, out=self._bad)
            np.logical_not(self._bad, out=self._bad)
            self._cam[self._bad] = 0.0
        else:
            raise InputError(
                f"camera depth: expected uint16 (z16) or float metres, got {depth.dtype}"
            )
        return self._cam

    def fuse(
        self,
        depth: np.ndarray | None,
        depth_scale: float = 0.001,
        lidar_depth_m: np.ndarray | None = None,
        *,
        lidar_flat: np.ndarray | None = None,
    ) -> FusedDepth:
        """Fuse one frame by the rules of the module docstring.

        Args:
            depth: (H, W) camera depth, uint16 z16 (0 = invalid, metres = value x depth_scale) or
                float metres (0 / NaN = invalid); None when the camera stream is missing.
            depth_scale: metres per z16 unit.
            lidar_depth_m: (H, W) float32 projected LiDAR depth, metres, 0 = no return; None
                when the LiDAR stream is missing.
            lidar_flat: optional (M,) flat indices (``row * W + col``) covering every non-zero
                pixel of ``lidar_depth_m`` (repeats allowed, e.g. the projection's hits before
                the z-buffer): the LiDAR rules then run on those pixels only (the fast path
                of :class:`wastedepth.pipeline.DepthPipeline`); same result as without.

        Returns:
            FusedDepth viewing this Fuser's buffers (valid until the next call).
        """
        # cv2's masked copy (cv2.copyTo) is 10-30x numpy's boolean-mask assignment here. Imported
        # here: ``up`` reads fusion's flags (FusionConfig) and runs no fusion (cv2: 15 MB of RSS).
        import cv2

        cfg = self.config
        d, s = self._depth, self._source
        cam_sel, lid_sel, taken, tmp, tmp2 = self._m1, self._m2, self._m3, self._m4, self._m5
        u8 = lambda m: m.view(np.uint8)  # noqa: E731  (bool buffers as 0/1 masks)
        lid = None
        if lidar_depth_m is not None:
            self._check(lidar_depth_m, "LiDAR depth image")
            lid = np.ascontiguousarray(lidar_depth_m, dtype=np.float32)
        d.fill(0.0)
        if depth is None:
            return self._fuse_lidar_only(lid)
        c = self.camera_metres(depth, depth_scale)
        if lid is not None and lidar_flat is not None:
            return self._fuse_sparse(c, lid, np.asarray(lidar_flat, dtype=np.intp))
        cmax = np.float32(cfg.camera_max_m)
        # Rule 1: the camera's trusted band.
        np.greater_equal(c, np.float32(cfg.camera_min_m), out=cam_sel)
        np.less_equal(c, cmax, out=tmp)
        np.logical_and(cam_sel, tmp, out=cam_sel)
        # Rule 3 candidates: far camera depth (masked by what rule 2 takes, below).
        np.greater(c, cmax, out=tmp)
        np.less_equal(c, np.float32(cfg.camera_fill_max_m), out=tmp2)
        np.logical_and(tmp, tmp2, out=tmp)
        if lid is None:
            np.logical_or(cam_sel, tmp, out=cam_sel)
            cv2.copyTo(c, u8(cam_sel), d)
            np.copyto(u8(s), u8(cam_sel))  # 1 == SOURCE_CAMERA
            return self._out
        # Rule 2: the LiDAR's trusted band where the camera is not in its band.
        if np.float32(cfg.lidar_min_m) > 0:
            np.greater_equal(lid, np.float32(cfg.lidar_min_m), out=lid_sel)
        else:
            np.greater(lid, 0.0, out=lid_sel)
        np.logical_not(cam_sel, out=taken)
        np.logical_and(lid_sel, taken, out=lid_sel)
        np.logical_or(cam_sel, lid_sel, out=taken)
        # Rule 3: far camera depth where nothing was taken yet.
        np.logical_not(taken, out=tmp2)  # free
        np.logical_and(tmp, tmp2, out=tmp)
        np.logical_or(cam_sel, tmp, out=cam_sel)
        # Rule 4: any LiDAR return in what is still free.
        np.logical_not(tmp, out=tmp)
        np.logical_and(tmp2, tmp, out=tmp2)
        np.greater(lid, 0.0, out=tmp)
        np.logical_and(tmp, tmp2, out=tmp)
        np.logical_or(lid_sel, tmp, out=lid_sel)
        cv2.copyTo(c, u8(cam_sel), d)
        cv2.copyTo(lid, u8(lid_sel), d)
        np.left_shift(u8(lid_sel), 1, out=s)
        np.bitwise_or(s, u8(cam_sel), out=s)
        return self._out

    def _fuse_lidar_only(self, lid: np.ndarray | None) -> FusedDepth:
        """No camera depth: every LiDAR return (none without a LiDAR image either)."""
        d, s, lid_sel = self._depth, self._source, self._m2
        if lid is None:
            s.fill(SOURCE_NONE)
        else:
            np.greater(lid, 0.0, out=lid_sel)
            import cv2  # see fuse()

            cv2.copyTo(lid, lid_sel.view(np.uint8), d)
            np.left_shift(lid_sel.view(np.uint8), 1, out=s)  # 1 -> 2 == SOURCE_LIDAR
        return self._out

    def _fuse_sparse(self, c: np.ndarray, lid: np.ndarray, flat: np.ndarray) -> FusedDepth:
        """The rules with the camera dense and the LiDAR only at its pixels ``flat``."""
        import cv2  # see fuse()

        cfg = self.config
        d, s = self._depth, self._source
        keep, tmp = self._m1, self._m4
        cmin, cmax = np.float32(cfg.camera_min_m), np.float32(cfg.camera_max_m)
        # Camera everywhere it is valid (rules 1 and 3), then the LiDAR where it wins.
        np.greater_equal(c, cmin, out=keep)
        np.less_equal(c, np.float32(cfg.camera_fill_max_m), out=tmp)
        np.logical_and(keep, tmp, out=keep)
        cv2.copyTo(c, keep.view(np.uint8), d)
        np.copyto(s.view(bool), keep)
        if len(flat) == 0:
            return self._out
        if flat.min() < 0 or flat.max() >= d.size:
            raise InputError(
                f"lidar_flat: indices must lie in [0, {d.size}), got {flat.min()}..{flat.max()}"
            )
        c_at = c.reshape(-1)[flat]
        l_at = lid.reshape(-1)[flat]
        band = (c_at >= cmin) & (c_at <= cmax)
        fill = (c_at > cmax) & (c_at <= np.float32(cfg.camera_fill_max_m))
        l_trusted = (
            l_at >= np.float32(cfg.lidar_min_m) if np.float32(cfg.lidar_min_m) > 0 else l_at > 0
        )
        win = (l_at > 0) & ~band & (l_trusted | ~fill)
        idx = flat[win]
        d.reshape(-1)[idx] = l_at[win]
        s.reshape(-1)[idx] = SOURCE_LIDAR
        return self._out


def fuse_depth(
    camera_depth_m: np.ndarray | None,
    lidar_depth_m: np.ndarray | None,
    config: FusionConfig | None = None,
) -> FusedDepth:
    """One-shot fusion of float metre images (0 = no data) into new arrays; see the module rules.

    Args:
        camera_depth_m: (H, W) camera depth in metres, or None.
        lidar_depth_m: (H, W) projected LiDAR depth in metres, or None.
        config: thresholds (defaults: the paper's 0.3 / 3.0 / 3.0 m).
    """
    if camera_depth_m is None and lidar_depth_m is None:
        raise InputError("fuse_depth: need a camera depth image, a LiDAR depth image, or both")
    ref = camera_depth_m if camera_depth_m is not None else lidar_depth_m
    ref = np.asarray(ref)
    if ref.ndim != 2:
        raise InputError(f"fuse_depth: expected (H, W) images, got shape {ref.shape}")
    fuser = Fuser(ref.shape[1], ref.shape[0], config)
    cam = None if camera_depth_m is None else np.asarray(camera_depth_m, dtype=np.float32)
    lid = None if lidar_depth_m is None else np.asarray(lidar_depth_m, dtype=np.float32)
    return fuser.fuse(cam, 1.0, lid).copy()
