"""A simulated drive: the robot moves smoothly through a static field of waste, turning its
head from side to side, so that objects come into view, leave it and come back.

Unlike :mod:`.viewpoints` (independent jumps around one viewpoint), consecutive frames here are
one camera period apart along one path, as a tracker sees them. The world frame is the level
camera frame of the first pose (x right, y down, z forward, origin at the camera); each frame's
ground-truth pose ``T_world_cam`` is known exactly, and so is each object's identity (its index
in ``scene.objects``) and centre in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from wastedepth.simulate import SimRig, Simulator, random_scene
from wastedepth.simulate.render import R_level_cam
from wastedepth.simulate.scene import Scene


@dataclass(frozen=True)
class Pose:
    """The robot's pose on the ground of the world frame: position (m) and heading (deg,
    positive turns the view towards +x), with the camera's height, pitch and roll."""

    x_m: float
    z_m: float
    yaw_deg: float
    height_m: float
    pitch_deg: float
    roll_deg: float

    def T_world_cam(self, height0_m: float) -> np.ndarray:
        """(4, 4) camera -> world, for a world whose camera stood ``height0_m`` above ground."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        R_level_world = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
        T = np.eye(4)
        T[:3, :3] = R_level_world.T @ R_level_cam(self.pitch_deg, self.roll_deg)
        T[:3, 3] = [self.x_m, height0_m - self.height_m, self.z_m]
        return T


def seen_from(scene: Scene, pose: Pose) -> Scene:
    """``scene`` (laid out in the world frame) as the camera at ``pose`` sees it."""
    c, s = math.cos(math.radians(pose.yaw_deg)), math.sin(math.radians(pose.yaw_deg))

    def place(o):
        x, z = o.x_m - pose.x_m, o.z_m - pose.z_m
        return replace(o, x_m=c * x - s * z, z_m=s * x + c * z, yaw_deg=o.yaw_deg + pose.yaw_deg)

    cam = replace(
        scene.camera, height_m=pose.height_m, pitch_deg=pose.pitch_deg, roll_deg=pose.roll_deg
    )
    light = replace(scene.lighting, sun_azimuth_deg=scene.lighting.sun_azimuth_deg - pose.yaw_deg)
    return replace(
        scene,
        camera=cam,
        lighting=light,
        objects=tuple(place(o) for o in scene.objects),
        clutter=tuple(place(o) for o in scene.clutter),
    )


def waste_field(seed: int, n_sets: int = 2) -> Scene:
    """A scene of ``n_sets`` random scenes' objects (12 each), the sets turned apart by 45 deg
    about the first camera, objects closer than 0.35 m to an earlier one left out."""
    base = random_scene(seed, n_objects=12)
    objects: list = []
    for k in range(n_sets):
        part = base if k == 0 else random_scene(seed * 101 + k, n_objects=12)
        a = math.radians(45.0 * (k if k % 2 else -k))
        c, s = math.cos(a), math.sin(a)
        for o in part.objects:
            x, z = c * o.x_m + s * o.z_m, -s * o.x_m + c * o.z_m
            if all(math.hypot(x - p.x_m, z - p.z_m) >= 0.35 for p in objects):
                objects.append(replace(o, x_m=x, z_m=z))
    return replace(base, name=f"field_{seed}", objects=tuple(objects))


def drive_poses(
    scene: Scene,
    n_frames: int,
    fps: float = 15.0,
    speed_mps: float = 0.5,
    sweep_deg: float = 35.0,
    sweep_period_s: float = 6.0,
) -> list[Pose]:
    """``n_frames`` poses along a straight drive at ``speed_mps``, the heading swinging
    ``+-sweep_deg`` with period ``sweep_period_s``, the camera bobbing a little (seeded)."""
    rng = np.random.default_rng([scene.seed, 0xD41])
    cam = scene.camera
    phase = rng.uniform(0, 2 * math.pi)
    out = []
    for k in range(n_frames):
        t = k / fps
        w = 2 * math.pi / sweep_period_s
        yaw = sweep_deg * (math.sin(w * t + phase) - math.sin(phase))
        out.append(
            Pose(
                x_m=0.0,
                z_m=speed_mps * t,
                yaw_deg=yaw,
                height_m=cam.height_m + 0.01 * math.sin(2 * math.pi * 1.3 * t),
                pitch_deg=cam.pitch_deg + 0.5 * math.sin(2 * math.pi * 0.9 * t),
                roll_deg=cam.roll_deg + 0.3 * math.sin(2 * math.pi * 0.7 * t),
            )
        )
    return out


@dataclass(frozen=True, eq=False)
class DriveFrame:
    """One frame of a drive: the simulator frame (its ``truth`` ids are object indices), the
    ground-truth pose ``T_world_cam`` (4, 4) and the index ``k``."""

    k: int
    stamp_ns: int
    frame: object  # SimFrame
    T_world_cam: np.ndarray


def drive(scene: Scene, poses: list[Pose], rig: SimRig | None = None, fps: float = 15.0):
    """Yield the :class:`DriveFrame` of each pose (one render per pose: about 0.5 s each)."""
    rig = rig or SimRig.default()
    h0 = scene.camera.height_m
    for k, pose in enumerate(poses):
        # The same seed (textures) throughout; frame k's index draws fresh sensor noise.
        f = Simulator(seen_from(scene, pose), rig).frame(k)
        yield DriveFrame(k, f.stamp_ns, f, pose.T_world_cam(h0))


def world_centres(scene: Scene, frames) -> dict[int, np.ndarray]:
    """Object index -> (3,) world-frame centre, from the frames' truth (the same in each)."""
    out: dict[int, np.ndarray] = {}
    for d in frames:
        T = d.T_world_cam
        for t in d.frame.truth:
            out.setdefault(t.id, T[:3, :3] @ np.asarray(t.center_cam) + T[:3, 3])
    return out
