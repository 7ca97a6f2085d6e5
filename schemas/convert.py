"""Conversions between wire messages and the library's in-process types (numpy containers).

The wire edge of every service goes through these: message -> plain arrays on the way in,
plain arrays -> message on the way out. Arrays coming in are read-only views of the payload.
"""

from __future__ import annotations

import numpy as np
from wastedepth.schemas.array import Array
from wastedepth.schemas.messages import (
    CameraCalibration,
    CameraFrame,
    CameraPose,
    DetectionsMsg,
    LidarScanMsg,
    LidarSpec,
    MaskBits,
)

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.sensors import LidarModel
from wastedepth.types import Detections as DetectionsArrays
from wastedepth.types import LidarScan as ScanArrays


def calibration_to_msg(
    robot: str, calib: Calibration, lidar: LidarModel, stamp_ns: int, depth_scale_m: float = 0.001
) -> CameraCalibration:
    cam = calib.camera
    return CameraCalibration(
        robot=robot,
        stamp_ns=stamp_ns,
        width=cam.width,
        height=cam.height,
        K=cam.K.tolist(),
        dist=cam.dist.tolist(),
        T_cam_lidar=calib.T_cam_lidar.tolist(),
        depth_scale_m=depth_scale_m,
        lidar=LidarSpec(
            name=lidar.name,
            elevations_deg=list(lidar.elevations_deg),
            azimuth_step_deg=lidar.azimuth_step_deg,
            rate_hz=lidar.rate_hz,
            min_range_m=lidar.min_range_m,
            max_range_m=lidar.max_range_m,
            range_noise_m=lidar.range_noise_m,
        ),
    )


def msg_to_calibration(msg: CameraCalibration) -> tuple[Calibration, LidarModel]:
    """The Calibration and LidarModel in a message; raises CalibrationError when inconsistent."""
    cam = CameraIntrinsics(
        K=np.array(msg.K), width=msg.width, height=msg.height, dist=np.array(msg.dist)
    )
    s = msg.lidar
    lidar = LidarModel(
        name=s.name,
        elevations_deg=tuple(s.elevations_deg),
        azimuth_step_deg=s.azimuth_step_deg,
        rate_hz=s.rate_hz,
        min_range_m=s.min_range_m,
        max_range_m=s.max_range_m,
        range_noise_m=s.range_noise_m,
    )
    return Calibration(camera=cam, T_cam_lidar=np.array(msg.T_cam_lidar)), lidar


def _opt(a: np.ndarray | None) -> Array | None:
    return None if a is None else Array.from_numpy(a)


def scan_to_msg(robot: str, seq: int, scan: ScanArrays, published_ns: int = 0) -> LidarScanMsg:
    return LidarScanMsg(
        robot=robot,
        seq=seq,
        stamp_ns=int(scan.stamp_ns),
        points=Array.from_numpy(scan.xyz.astype(np.float32, copy=False)),
        intensity=_opt(scan.intensity),
        ring=_opt(scan.ring),
        time_s=_opt(scan.time_s),
        published_ns=published_ns,
    )


def msg_to_scan(msg: LidarScanMsg) -> ScanArrays:
    arr = lambda a: None if a is None else a.to_numpy()  # noqa: E731
    return ScanArrays(
        msg.points.to_numpy(), arr(msg.intensity), arr(msg.ring), arr(msg.time_s), msg.stamp_ns
    )


def detections_to_msg(
    frame: CameraFrame,
    dets: DetectionsArrays,
    *,
    detector_id: str,
    model_id: str,
    inference_ms: float,
    received_ns: int,
    published_ns: int = 0,
) -> DetectionsMsg:
    """Detections computed on ``frame``, tagged with its robot, frame id, sequence and stamp."""
    img = frame.rgb
    return DetectionsMsg(
        robot=frame.robot,
        frame_id=frame.frame_id,
        seq=frame.seq,
        stamp_ns=frame.stamp_ns,
        detector_id=detector_id,
        model_id=model_id,
        names=list(dets.names),
        image_width=img.width,
        image_height=img.height,
        boxes=Array.from_numpy(dets.xyxy.astype(np.float32, copy=False)),
        scores=Array.from_numpy(dets.score.astype(np.float32, copy=False)),
        class_ids=Array.from_numpy(dets.class_id.astype(np.int32, copy=False)),
        masks=None if dets.masks is None else MaskBits.pack(dets.masks),
        inference_ms=inference_ms,
        received_ns=received_ns,
        published_ns=published_ns,
    )


def msg_to_detections(msg: DetectionsMsg) -> DetectionsArrays:
    return DetectionsArrays(
        msg.boxes.to_numpy(),
        msg.scores.to_numpy(),
        msg.class_ids.to_numpy(),
        tuple(msg.names),
        None if msg.masks is None else msg.masks.unpack(),
    )


def camera_pose(T_odom_cam: np.ndarray | None, frame: str = "odom") -> CameraPose | None:
    """The wire pose of a (4, 4) camera -> odometry-frame transform (None: None)."""
    if T_odom_cam is None:
        return None
    return CameraPose(frame=frame, T_frame_cam=np.asarray(T_odom_cam, np.float64).tolist())


def pose_of(frame: CameraFrame) -> np.ndarray | None:
    """(4, 4) ``T_odom_cam`` of a received frame, or None without one. ValueError when it is
    no rigid transform (a rotation off by more than 1e-3 from orthonormal, a last row other
    than 0 0 0 1, or a translation beyond 1e6 m): hostile input, refused at the edge."""
    if frame.pose is None:
        return None
    T = np.asarray(frame.pose.T_frame_cam, np.float64)
    R = T[:3, :3]
    if (
        not np.allclose(R @ R.T, np.eye(3), atol=1e-3)
        or np.linalg.det(R) < 0
        or not np.allclose(T[3], [0, 0, 0, 1])
        or np.abs(T[:3, 3]).max() > 1e6
    ):
        raise ValueError("pose: T_frame_cam is not a rigid transform")
    return T
