"""One frame of the paper's depth pipeline: LiDAR cleaning, densification, projection, fusion,
then per-object estimation. Used by ``wastedepth fuse``, the fusion service and the evaluation.

A :class:`DepthPipeline` is built once per camera (calibration, LiDAR model, thresholds) and holds
the frame-sized buffers it reuses on every frame, so a stream allocates nothing frame-sized per
frame. The :class:`FusedDepth` it returns views those buffers: it is valid until the next call
to :meth:`DepthPipeline.fuse`; keep one with ``fused.copy()``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.calib import Calibration
from wastedepth.densify import camera_azimuth_window, densify_counted
from wastedepth.errors import InputError
from wastedepth.estimate import (
    DEFAULT_METHOD,
    DEFAULT_SHRINK,
    ObjectDepths,
    RobustParams,
    canonical_method,
    estimate_methods,
)
from wastedepth.estimate.ground import LazyGround
from wastedepth.fusion import Fuser, FusionConfig
from wastedepth.projection import finite_rows, project_to_pixels, zbuffer
from wastedepth.sensors import VLP16, LidarModel
from wastedepth.types import SOURCE_LIDAR, Detections, FusedDepth, LidarScan


@dataclass
class PipelineStats:
    """Counters since the pipeline was built (the services publish them in their status).

    Attributes:
        frames: calls to :meth:`DepthPipeline.fuse`.
        camera_frames, lidar_frames: frames that had a camera depth image / a LiDAR scan.
        points_in: LiDAR points received; nonfinite_points: of those, dropped as NaN/inf.
        points_projected: points (original + interpolated) sent to the projection.
        last_nonfinite: NaN/inf points of the latest scan.
    """

    frames: int = 0
    camera_frames: int = 0
    lidar_frames: int = 0
    points_in: int = 0
    nonfinite_points: int = 0
    points_projected: int = 0
    last_nonfinite: int = 0


class DepthPipeline:
    """Fusion and estimation for one calibrated camera + LiDAR pair.

    Args:
        calib: intrinsics of the camera image (depth and detections are in its pixels) and
            ``T_cam_lidar``.
        lidar_model: beam geometry for the densification (VLP-16 by default).
        config: fusion and densification thresholds.
    """

    def __init__(
        self,
        calib: Calibration,
        lidar_model: LidarModel | None = VLP16,
        config: FusionConfig | None = None,
    ):
        if not isinstance(calib, Calibration):
            raise InputError(f"calib: expected a Calibration, got {type(calib).__name__}")
        self.calib = calib
        self.lidar_model = lidar_model
        self.config = config or FusionConfig()
        cam = calib.camera
        self._fuser = Fuser(cam.width, cam.height, self.config)
        self._lidar = np.zeros((cam.height, cam.width), np.float32)
        self._interp = np.zeros((cam.height, cam.width), bool)
        self._interp_hits = None  # pixels the latest scan's interpolated points won
        self._azimuth = camera_azimuth_window(calib) if self.config.crop_to_camera else None
        self._in_image = None  # the latest scan's points in the image, until fuse hands them on
        self.stats = PipelineStats()

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) every camera depth image must have."""
        return self.calib.camera.size

    def lidar_points(self, scan: LidarScan) -> np.ndarray:
        """(M, 3) float32 LiDAR-frame points to project: the finite points inside the camera's
        azimuth window, plus the densified ones (``config.densify_factor``).

        Non-finite points are dropped and counted (``stats.last_nonfinite``). Scans without
        ring ids get each point's ring from its elevation (see :mod:`wastedepth.densify`), so the
        LiDAR model must match the sensor (``lidar_model_from_scan`` infers one).
        """
        return self._lidar_points(scan)[0]

    def _lidar_points(self, scan: LidarScan) -> tuple[np.ndarray, int]:
        """:meth:`lidar_points` and how many of them, first, are the scan's own returns."""
        xyz = scan.xyz
        finite = finite_rows(xyz)
        n_bad = len(xyz) - int(np.count_nonzero(finite))
        self.stats.points_in += len(xyz)
        self.stats.nonfinite_points += n_bad
        self.stats.last_nonfinite = n_bad
        if n_bad:
            scan = scan.select(finite)
        if self.lidar_model is None or len(scan) == 0:
            return scan.xyz, len(scan)
        return densify_counted(
            scan,
            self.lidar_model,
            self.config.densify_factor,
            max_range_jump_m=self.config.max_range_jump_m,
            azimuth_range_deg=self._azimuth,
        )

    def lidar_depth(self, scan: LidarScan) -> np.ndarray:
        """(H, W) float32 sparse LiDAR depth of ``scan`` (z-buffered; a reused buffer)."""
        return self._project(scan)[0]

    def _project(self, scan: LidarScan) -> tuple[np.ndarray, np.ndarray]:
        """The z-buffered LiDAR depth image (reused buffer) and the flat pixel index of each hit.

        Also keeps the pixels whose nearest point is an interpolated one and no return
        (``_interp_hits``), for :meth:`fuse`'s ``FusedDepth.interpolated``.
        """
        pts, n_measured = self._lidar_points(scan)
        self.stats.points_projected += len(pts)
        flat, z, index = project_to_pixels(
            pts, self.calib, min_depth_m=self.config.lidar_min_depth_m
        )
        if self.config.fit_ground:
            self._in_image = pts[index]
        img = zbuffer(flat, z, self._lidar)
        self._interp_hits = None
        if n_measured < len(pts) and len(flat):
            won = z == img.reshape(-1)[flat]  # the z-buffer's winners (ties: both)
            made = index >= n_measured
            hits = flat[won & made]
            if len(hits):
                buf = self._interp.reshape(-1)
                buf[hits] = True
                buf[flat[won & ~made]] = False  # a return as near as the interpolated point
                self._interp_hits = hits[buf[hits]]
                buf[hits] = False
        return img, flat

    def _interpolated(self, source: np.ndarray) -> np.ndarray:
        """(H, W) bool (a reused buffer): the fused pixels the LiDAR gave an interpolated point."""
        buf = self._interp.reshape(-1)
        buf.fill(False)
        hits = self._interp_hits
        if hits is not None:
            buf[hits[source.reshape(-1)[hits] == SOURCE_LIDAR]] = True
        return self._interp

    def fuse(
        self,
        depth_raw: np.ndarray | None,
        depth_scale: float = 0.001,
        scan: LidarScan | None = None,
    ) -> FusedDepth:
        """The fused depth of one frame (see :mod:`wastedepth.fusion` for the per-pixel rules).

        Args:
            depth_raw: (H, W) camera depth, uint16 z16 or float metres, of the calibration's
                size; None when the camera stream is missing (LiDAR-only).
            depth_scale: metres per z16 unit.
            scan: the LiDAR scan (LiDAR frame), None when the LiDAR stream is missing
                (camera-only); an empty scan is fine.

        Returns:
            FusedDepth viewing the pipeline's buffers (valid until the next call), with the
            scan's ground (``config.fit_ground``: a :class:`LazyGround`, fitted when an
            estimator first asks; None without a scan) and, with a scan, which pixels hold an
            interpolated LiDAR point (``interpolated``; None without a scan).
        """
        w, h = self.image_size
        if depth_raw is not None:
            depth_raw = np.asarray(depth_raw)
            if depth_raw.shape != (h, w):
                got = (
                    f"{depth_raw.shape[1]}x{depth_raw.shape[0]}"
                    if depth_raw.ndim == 2
                    else str(depth_raw.shape)
                )
                raise InputError(
                    f"camera depth image is {got} but the calibration is for {w}x{h}: "
                    "align the depth to the colour stream or load the matching calibration"
                )
        self.stats.frames += 1
        lid = flat = None
        if scan is not None:
            self.stats.lidar_frames += 1
            lid, flat = self._project(scan)
        else:
            self._lidar.fill(0.0)
        if depth_raw is not None:
            self.stats.camera_frames += 1
        out = self._fuser.fuse(depth_raw, depth_scale, lid, lidar_flat=flat)
        if scan is None:
            return out
        interp = self._interpolated(out.source)
        # The points go with this frame's fused depth, not the pipeline: a frame kept
        # (``fused.copy()``) keeps its own ground, and the pipeline keeps nothing per frame.
        pts, self._in_image = self._in_image, None
        ground = None
        if self.config.fit_ground and pts is not None:
            ground = LazyGround(pts, self.calib.T_cam_lidar)
        return FusedDepth(out.depth_m, out.source, ground, interp)

    @property
    def last_lidar_depth(self) -> np.ndarray:
        """(H, W) the projected LiDAR depth of the latest frame (for pictures; reused buffer)."""
        return self._lidar

    def estimate(
        self,
        fused: FusedDepth,
        boxes,
        masks: np.ndarray | None = None,
        method: str = DEFAULT_METHOD,
        shrink: float = DEFAULT_SHRINK,
        params: RobustParams | None = None,
    ) -> ObjectDepths:
        """Per-object depths by one method (see :mod:`wastedepth.estimate`).

        Args:
            fused: a fused depth image of this camera's size.
            boxes: (N, 4) xyxy pixels or :class:`Detections`; ``masks=True`` uses the
                detections' own masks.
            masks: (N, H, W) bool masks, True (the detections' masks), or None (boxes).
            method, shrink, params: as :func:`wastedepth.estimate.estimate_depths`.
        """
        name = canonical_method(method)
        return self.estimate_methods(fused, boxes, masks, (name,), shrink, params)[name]

    def estimate_methods(
        self,
        fused: FusedDepth,
        boxes,
        masks=None,
        methods=(DEFAULT_METHOD,),
        shrink: float = DEFAULT_SHRINK,
        params: RobustParams | None = None,
    ) -> dict[str, ObjectDepths]:
        """Per-object depths by several methods at once (shared pixel extraction)."""
        if fused.shape != (self.calib.camera.height, self.calib.camera.width):
            raise InputError(
                f"fused depth is {fused.shape[1]}x{fused.shape[0]} but the calibration is for "
                f"{self.calib.camera.width}x{self.calib.camera.height}"
            )
        if masks is True:
            if not isinstance(boxes, Detections) or boxes.masks is None:
                raise InputError("masks=True needs Detections that carry masks")
            masks = boxes.masks
        return estimate_methods(
            fused,
            boxes,
            self.calib.camera,
            methods=methods,
            masks=masks,
            shrink=shrink,
            params=params,
        )


def lidar_model_from_scan(
    scan: LidarScan | np.ndarray, *, name: str = "inferred", resolution_deg: float = 0.02
) -> LidarModel:
    """A :class:`LidarModel` whose rings are the elevation peaks of a ring-less scan (KITTI).

    Each beam of a spinning LiDAR sweeps a cone of constant elevation, so the histogram of the
    points' elevations shows one sharp peak per beam (HDL-64E: 64 peaks between about -25 and
    +2 degrees). Peaks holding fewer than 0.2% of the points are noise; peaks closer than 0.25
    degrees are merged. The azimuth step is 360 degrees over the median points per ring.
    """
    xyz = scan.xyz if isinstance(scan, LidarScan) else np.asarray(scan, np.float32)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    r_h = np.hypot(xyz[:, 0], xyz[:, 1])
    far = r_h > 2.0  # near points carry the beams' vertical offsets in the housing
    if np.count_nonzero(far) < 100:
        raise InputError(
            f"cannot infer LiDAR rings from a scan of {len(xyz)} points: too few returns"
        )
    el = np.degrees(np.arctan2(xyz[far, 2], r_h[far]))
    lo, hi = float(el.min()) - 0.1, float(el.max()) + 0.1
    bins = np.arange(lo, hi + resolution_deg, resolution_deg)
    counts, edges = np.histogram(el, bins=bins)
    sm = np.convolve(counts, np.ones(5) / 5, mode="same")
    left, right = np.r_[-1.0, sm[:-1]], np.r_[sm[1:], -1.0]
    peaks = np.flatnonzero((sm >= left) & (sm > right) & (sm >= 0.002 * len(el) / 5))
    merged: list[int] = []
    for k in peaks:
        if merged and (k - merged[-1]) * resolution_deg < 0.25:
            if sm[k] > sm[merged[-1]]:
                merged[-1] = int(k)
        else:
            merged.append(int(k))
    if len(merged) < 2:
        raise InputError("cannot infer LiDAR rings: the scan's elevations show fewer than 2 beams")
    elevations = tuple(float((edges[k] + edges[k + 1]) / 2) for k in merged)
    per_ring = len(el) / len(elevations)
    step = float(np.clip(360.0 / max(per_ring, 1.0), 0.05, 2.0))
    return LidarModel(name=name, elevations_deg=elevations, azimuth_step_deg=step)
