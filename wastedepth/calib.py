"""Camera intrinsics and the LiDAR-to-camera transform, as immutable validated objects.

Frames and conventions (used everywhere in wastedepth):

- camera frame: OpenCV optical frame, x right, y down, z forward (depth = z), metres;
- LiDAR frame: Velodyne/REP-103, x forward, y left, z up, metres;
- ``T_cam_lidar`` (4, 4) maps homogeneous LiDAR points into the camera frame:
  ``p_cam = T_cam_lidar @ p_lidar``;
- ``K`` (3, 3) the pinhole matrix, ``dist`` OpenCV distortion coefficients
  (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]), empty when the image is rectified.

File loaders for OpenCV/ROS YAML, KITTI, RealSense/Open3D JSON and the project format live
in :mod:`wastedepth.calib_io`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wastedepth.errors import CalibrationError

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """Pinhole intrinsics of one camera stream.

    Attributes:
        K: (3, 3) float64 camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        width, height: image size in pixels the matrix refers to.
        dist: (0|4|5|8|12|14,) OpenCV distortion coefficients; empty = no distortion.
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise CalibrationError(f"expected a 3x3 matrix, got shape {K.shape}", field="K")
        if not np.all(np.isfinite(K)):
            raise CalibrationError("contains NaN or infinity", field="K")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationError(
                f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}", field="K"
            )
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
            raise CalibrationError(
                f"not an upper-triangular camera matrix: {K.tolist()}", field="K"
            )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(
                f"image size must be positive, got {self.width}x{self.height}", field="width/height"
            )
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if dist.size not in _DIST_LENGTHS:
            raise CalibrationError(
                f"expected {', '.join(map(str, _DIST_LENGTHS))} coefficients, got {dist.size}",
                field="dist",
            )
        if not np.all(np.isfinite(dist)):
            raise CalibrationError("contains NaN or infinity", field="dist")
        if dist.size and not np.any(dist):
            dist = np.zeros(0)
        object.__setattr__(self, "K", _readonly(K))
        object.__setattr__(self, "dist", _readonly(dist))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        return self.dist.size > 0

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera resampled to another image size (for example a half-size stream)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return CameraIntrinsics(K=K, width=width, height=height, dist=self.dist)

    def __repr__(self) -> str:
        return (
            f"CameraIntrinsics({self.width}x{self.height}, fx={self.fx:.3f}, fy={self.fy:.3f}, "
            f"cx={self.cx:.3f}, cy={self.cy:.3f}, dist={self.dist.tolist()})"
        )


def _check_rigid(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise CalibrationError(f"expected a 4x4 (or 3x4) matrix, got shape {T.shape}", field=name)
    if not np.all(np.isfinite(T)):
        raise CalibrationError("contains NaN or infinity", field=name)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise CalibrationError(f"last row must be [0, 0, 0, 1], got {T[3].tolist()}", field=name)
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > 1e-3:
        raise CalibrationError(
            f"rotation part is not orthonormal (|R R^T - I| = {err:.3g})", field=name
        )
    if np.linalg.det(R) < 0:
        raise CalibrationError("rotation part is a reflection (det < 0)", field=name)
    return T


@dataclass(frozen=True, eq=False)
class Calibration:
    """Everything needed to put LiDAR points on the camera image.

    Attributes:
        camera: intrinsics of the stream the depth image and detections refer to.
        T_cam_lidar: (4, 4) rigid transform, LiDAR frame -> camera frame.
    """

    camera: CameraIntrinsics
    T_cam_lidar: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraIntrinsics):
            raise CalibrationError(
                f"expected CameraIntrinsics, got {type(self.camera).__name__}", field="camera"
            )
        object.__setattr__(
            self, "T_cam_lidar", _readonly(_check_rigid(self.T_cam_lidar, "T_cam_lidar"))
        )

    @property
    def T_lidar_cam(self) -> np.ndarray:
        """(4, 4) inverse transform, camera frame -> LiDAR frame."""
        R, t = self.T_cam_lidar[:3, :3], self.T_cam_lidar[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    def __repr__(self) -> str:
        return f"Calibration({self.camera!r}, T_cam_lidar={np.round(self.T_cam_lidar, 6).tolist()})"


def rpy_xyz_to_T(
    roll: float, pitch: float, yaw: float, xyz: tuple[float, float, float]
) -> np.ndarray:
    """(4, 4) transform from roll-pitch-yaw (radians; ``R = Rz(yaw) Ry(pitch) Rx(roll)``), xyz."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = xyz
    return T


# The rotation from the LiDAR frame (x fwd, y left, z up) to the camera optical frame
# (x right, y down, z fwd) for sensors that are co-located and looking the same way.
R_OPTICAL_FROM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
