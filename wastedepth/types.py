"""The in-process data types passed between library stages: plain numpy arrays in frozen containers.

These are *not* the wire messages (those are the pydantic models in ``wastedepth.schemas``);
services convert at the edge. Shapes are checked on construction so that a bad array fails
where it enters, with a message naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wastedepth.errors import InputError

# Per-pixel sensor source codes of a fused depth image.
SOURCE_NONE = 0
SOURCE_CAMERA = 1
SOURCE_LIDAR = 2


def _as(a, dtype, name: str, shape: tuple) -> np.ndarray:
    """Convert ``a`` to ``dtype`` and check its shape; ``-1`` in ``shape`` matches any size."""
    arr = np.asarray(a)
    if arr.ndim != len(shape) or any(
        s != -1 and s != d for s, d in zip(shape, arr.shape, strict=False)
    ):
        want = "x".join("N" if s == -1 else str(s) for s in shape)
        raise InputError(f"{name}: expected shape ({want}), got {arr.shape}")
    return arr.astype(dtype, copy=False)


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One LiDAR revolution (or any point set) in the LiDAR frame.

    Attributes:
        xyz: (N, 3) float32 points, metres, LiDAR frame.
        intensity: (N,) float32 reflectivity (sensor units), or None.
        ring: (N,) uint16 ring (laser) id, indexes ``LidarModel.elevations_deg``; or None.
        time_s: (N,) float32 firing time relative to ``stamp_ns``, seconds; or None.
        stamp_ns: scan timestamp, integer nanoseconds.
    """

    xyz: np.ndarray
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    time_s: np.ndarray | None = None
    stamp_ns: int = 0

    def __post_init__(self) -> None:
        xyz = _as(self.xyz, np.float32, "xyz", (-1, 3))
        object.__setattr__(self, "xyz", xyz)
        n = len(xyz)
        for name, dtype in (("intensity", np.float32), ("ring", np.uint16), ("time_s", np.float32)):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _as(v, dtype, name, (n,)))

    def __len__(self) -> int:
        return len(self.xyz)

    def select(self, keep: np.ndarray) -> LidarScan:
        """A scan of the points where boolean ``keep`` (N,) is true (or at indices ``keep``)."""
        pick = lambda v: None if v is None else v[keep]  # noqa: E731
        return LidarScan(
            pick(self.xyz), pick(self.intensity), pick(self.ring), pick(self.time_s), self.stamp_ns
        )


@dataclass(frozen=True, eq=False)
class Detections:
    """Detections on one image as a struct of arrays (the supervision layout).

    Attributes:
        xyxy: (N, 4) float32 boxes, original-image pixels, x1 < x2, y1 < y2 (exclusive right and
            bottom edges).
        score: (N,) float32 confidence in [0, 1].
        class_id: (N,) int32 index into ``names``.
        names: class names of the model (index = class id).
        masks: (N, H, W) bool per-instance masks in original-image pixels, or None.
    """

    xyxy: np.ndarray
    score: np.ndarray
    class_id: np.ndarray
    names: tuple[str, ...] = ()
    masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        xyxy = _as(self.xyxy, np.float32, "xyxy", (-1, 4)).reshape(-1, 4)
        n = len(xyxy)
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "score", _as(self.score, np.float32, "score", (n,)))
        object.__setattr__(self, "class_id", _as(self.class_id, np.int32, "class_id", (n,)))
        object.__setattr__(self, "names", tuple(self.names))
        if self.masks is not None:
            m = np.asarray(self.masks)
            if m.ndim != 3 or len(m) != n:
                raise InputError(f"masks: expected shape ({n}, H, W), got {m.shape}")
            object.__setattr__(self, "masks", m.astype(bool, copy=False))
        if n and self.names and (self.class_id.min() < 0 or self.class_id.max() >= len(self.names)):
            raise InputError(
                f"class_id: values must be in [0, {len(self.names)}), "
                f"got {self.class_id.min()}..{self.class_id.max()}"
            )

    @classmethod
    def empty(cls, names: tuple[str, ...] = ()) -> Detections:
        return cls(
            np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32), names
        )

    def __len__(self) -> int:
        return len(self.xyxy)

    def __getitem__(self, index) -> Detections:
        """Select detections with a boolean mask, an index array or a slice."""
        if isinstance(index, int | np.integer):
            index = [int(index)]
        return Detections(
            self.xyxy[index],
            self.score[index],
            self.class_id[index],
            self.names,
            None if self.masks is None else self.masks[index],
        )

    @property
    def labels(self) -> list[str]:
        """Class name of each detection (``str(class_id)`` where the model has no names)."""
        return [self.names[c] if c < len(self.names) else str(c) for c in self.class_id.tolist()]


@dataclass(frozen=True, eq=False)
class FusedDepth:
    """A depth image in the camera's pixel grid, and where each pixel came from.

    Attributes:
        depth_m: (H, W) float32 metres along the optical axis (camera-frame Z); 0 = no data.
        source: (H, W) uint8, ``SOURCE_NONE`` / ``SOURCE_CAMERA`` / ``SOURCE_LIDAR`` per pixel.
        ground: the frame's LiDAR ground (a :class:`wastedepth.estimate.ground.GroundModel`
            or the ``LazyGround`` that fits it on first use), or None; ``segment3d`` reads it
            to drop ground returns.
        interpolated: (H, W) bool, True where the pixel's depth is a densified LiDAR point
            (made between two beams, :mod:`wastedepth.densify`) rather than a return; None when
            not known (no LiDAR, or not built by :class:`~wastedepth.pipeline.DepthPipeline`).
            Such a pixel says where the surface between two returns would be, not that
            something is there: ``segment3d`` does not read one near the ground as an object.
    """

    depth_m: np.ndarray
    source: np.ndarray = field(default=None)  # type: ignore[assignment]
    ground: object | None = None
    interpolated: np.ndarray | None = None

    def __post_init__(self) -> None:
        d = np.asarray(self.depth_m)
        if d.ndim != 2:
            raise InputError(f"depth_m: expected shape (H, W), got {d.shape}")
        object.__setattr__(self, "depth_m", d.astype(np.float32, copy=False))
        if self.source is None:
            object.__setattr__(
                self, "source", np.where(d > 0, SOURCE_CAMERA, SOURCE_NONE).astype(np.uint8)
            )
        else:
            object.__setattr__(self, "source", _as(self.source, np.uint8, "source", d.shape))
        if self.interpolated is not None:
            object.__setattr__(
                self, "interpolated", _as(self.interpolated, bool, "interpolated", d.shape)
            )

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape  # type: ignore[return-value]

    def copy(self) -> FusedDepth:
        """A copy owning its arrays (a fuser's output views buffers it reuses on the next frame)."""
        interp = None if self.interpolated is None else self.interpolated.copy()
        return FusedDepth(self.depth_m.copy(), self.source.copy(), self.ground, interp)
