"""Fusion's objects as ROS 2 messages (pure): vision_msgs Detection3DArray and Detection2DArray,
a visualization_msgs MarkerArray for RViz and a geometry_msgs PoseArray (the centres, for robots
without vision_msgs), built as rosbags message objects of a
:func:`wastedepth.ros2.types.typestore` (serialize them with its ``serialize_cdr``).

Frames and units: the header is the camera frame's capture stamp and the camera's optical frame
(x right, y down, z forward, metres), as ``xyz_m``. A 3D box is centred on ``xyz_m``, sized
from the image box at the object's depth (width ``(x2 - x1) * z / fx``, height
``(y2 - y1) * z / fy``) and as deep as it is wide (a camera sees no object's depth extent).
Objects without a depth are left out of the 3D array, the markers and the poses, kept in the 2D
one.
Hypotheses: ``class_id`` is the class name, ``score`` the detector's score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wastedepth.ros2.types import DETECTION2D_ARRAY, DETECTION3D_ARRAY, MARKER_ARRAY, POSE_ARRAY

#: What ``--ros2-out`` publishes per robot: topic name under ``/wastedepth/<robot>/`` -> type.
OUT_TOPICS = {"detections_3d": DETECTION3D_ARRAY, "detections_2d": DETECTION2D_ARRAY,
              "markers": MARKER_ARRAY}  # fmt: skip
MARKER_LIFETIME_NS = 500_000_000  # markers of a robot that stops publishing fade within 0.5 s
_CLASS_COLOURS = {"plastic": (0.1, 0.5, 1.0), "carton": (0.8, 0.6, 0.2), "glass": (0.2, 0.9, 0.5),
                  "metal": (0.7, 0.7, 0.75)}  # fmt: skip


def out_topic(robot: str, name: str) -> str:
    """The ROS 2 topic of robot ``robot``'s output ``name``: ``/wastedepth/<robot>/<name>``."""
    return f"/wastedepth/{robot}/{name}"


@dataclass(frozen=True)
class Box3D:
    """An object's 3D box in the camera frame: centre (3,) and size (3,), metres."""

    centre: np.ndarray
    size: np.ndarray


def box_3d(box: tuple[float, float, float, float], xyz_m, fx: float, fy: float) -> Box3D:
    """The 3D box of an image box ``(x1, y1, x2, y2)`` px whose object is at ``xyz_m``."""
    z = float(xyz_m[2])
    w = abs(box[2] - box[0]) * z / fx
    h = abs(box[3] - box[1]) * z / fy
    return Box3D(np.asarray(xyz_m, dtype=float), np.array([w, h, w]))


class Builder:
    """Builds the three messages of one ObjectDepths with the classes of ``store``."""

    def __init__(self, store):
        self.s = store
        self.T = store.types

    def _t(self, name: str):
        return self.T[name]

    def header(self, stamp_ns: int, frame_id: str):
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        Time = self._t("builtin_interfaces/msg/Time")
        return self._t("std_msgs/msg/Header")(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id)

    def pose(self, xyz=(0.0, 0.0, 0.0)):
        P = self._t("geometry_msgs/msg/Point")
        Q = self._t("geometry_msgs/msg/Quaternion")
        x, y, z = (float(v) for v in xyz)
        return self._t("geometry_msgs/msg/Pose")(
            position=P(x=x, y=y, z=z), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)
        )

    def hypothesis(self, obj, xyz=(0.0, 0.0, 0.0)):
        H = self._t("vision_msgs/msg/ObjectHypothesis")
        PwC = self._t("geometry_msgs/msg/PoseWithCovariance")
        return self._t("vision_msgs/msg/ObjectHypothesisWithPose")(
            hypothesis=H(class_id=obj.class_name, score=float(obj.score)),
            pose=PwC(pose=self.pose(xyz), covariance=np.zeros(36)),
        )

    def vec3(self, v):
        x, y, z = (float(a) for a in v)
        return self._t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)

    def detections_3d(self, msg, frame_id: str, fx: float, fy: float):
        header = self.header(msg.stamp_ns, frame_id)
        D = self._t("vision_msgs/msg/Detection3D")
        B = self._t("vision_msgs/msg/BoundingBox3D")
        dets = []
        for obj in msg.objects:
            if obj.depth_m is None or obj.xyz_m is None:
                continue
            b = box_3d(tuple(obj.box), obj.xyz_m, fx, fy)
            dets.append(D(header=header, results=[self.hypothesis(obj, b.centre)],
                          bbox=B(center=self.pose(b.centre), size=self.vec3(b.size)),
                          id=str(obj.id)))  # fmt: skip
        return self._t(DETECTION3D_ARRAY)(header=header, detections=dets)

    def detections_2d(self, msg, frame_id: str):
        header = self.header(msg.stamp_ns, frame_id)
        D = self._t("vision_msgs/msg/Detection2D")
        B = self._t("vision_msgs/msg/BoundingBox2D")
        P2 = self._t("vision_msgs/msg/Pose2D")
        Pt = self._t("vision_msgs/msg/Point2D")
        dets = []
        for obj in msg.objects:
            x1, y1, x2, y2 = (float(v) for v in obj.box)
            centre = P2(position=Pt(x=(x1 + x2) / 2, y=(y1 + y2) / 2), theta=0.0)
            dets.append(D(header=header, results=[self.hypothesis(obj)],
                          bbox=B(center=centre, size_x=x2 - x1, size_y=y2 - y1),
                          id=str(obj.id)))  # fmt: skip
        return self._t(DETECTION2D_ARRAY)(header=header, detections=dets)

    def markers(self, msg, frame_id: str, fx: float, fy: float, ns: str):
        """A DELETEALL first (the previous frame's markers go), then per object with a depth a
        translucent CUBE (id 2i) and a TEXT_VIEW_FACING label ``"<class> <depth> m"`` (2i+1)."""
        header = self.header(msg.stamp_ns, frame_id)
        M = self._t("visualization_msgs/msg/Marker")
        out = [self.marker(M, header, ns, 0, M.DELETEALL, self.pose(), (0, 0, 0), (0, 0, 0, 0))]
        for obj in msg.objects:
            if obj.depth_m is None or obj.xyz_m is None:
                continue
            b = box_3d(tuple(obj.box), obj.xyz_m, fx, fy)
            rgb = _CLASS_COLOURS.get(obj.class_name, (1.0, 0.3, 0.3))
            out.append(self.marker(M, header, ns, 2 * obj.id, M.CUBE, self.pose(b.centre), b.size,
                                   (*rgb, 0.4)))  # fmt: skip
            label = (b.centre[0], b.centre[1] - b.size[1] / 2 - 0.05, b.centre[2])
            out.append(self.marker(M, header, ns, 2 * obj.id + 1, M.TEXT_VIEW_FACING,
                                   self.pose(label), (0, 0, 0.12), (1, 1, 1, 1),
                                   text=f"{obj.class_name} {obj.depth_m:.2f} m"))  # fmt: skip
        return self._t(MARKER_ARRAY)(markers=out)

    def poses(self, msg, frame_id: str):
        """Each object's centre ``xyz_m`` (identity orientation), in the objects' order."""
        with_depth = [o for o in msg.objects if o.depth_m is not None and o.xyz_m is not None]
        return self._t(POSE_ARRAY)(header=self.header(msg.stamp_ns, frame_id),
                                   poses=[self.pose(o.xyz_m) for o in with_depth])  # fmt: skip

    def marker(self, M, header, ns, mid, kind, pose, scale, rgba, text=""):
        C = self._t("std_msgs/msg/ColorRGBA")
        Dur = self._t("builtin_interfaces/msg/Duration")
        CI = self._t("sensor_msgs/msg/CompressedImage")
        MF = self._t("visualization_msgs/msg/MeshFile")
        r, g, b, a = (float(v) for v in rgba)
        action = M.DELETEALL if kind == M.DELETEALL else M.ADD
        return M(
            header=header, ns=ns, id=int(mid), type=0 if action == M.DELETEALL else int(kind),
            action=action, pose=pose, scale=self.vec3(scale), color=C(r=r, g=g, b=b, a=a),
            lifetime=Dur(sec=0, nanosec=MARKER_LIFETIME_NS), frame_locked=False, points=[],
            colors=[], texture_resource="",
            texture=CI(header=self.header(0, ""), format="", data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text=text, mesh_resource="",
            mesh_file=MF(filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False,
        )  # fmt: skip


DEFAULT_TYPES = (DETECTION3D_ARRAY, DETECTION2D_ARRAY, MARKER_ARRAY)


def messages(
    store, msg, frame_id: str, K, ns: str = "wastedepth", types=DEFAULT_TYPES
) -> dict[str, Any]:
    """``{type name: message}`` of the arrays ``types`` (the vision_msgs ones and the markers by
    default; :data:`POSE_ARRAY` too) for one ObjectDepths ``msg``; ``K`` (3, 3) the camera
    matrix its boxes are in."""
    fx, fy = float(K[0][0]), float(K[1][1])
    b = Builder(store)
    build = {
        DETECTION3D_ARRAY: lambda: b.detections_3d(msg, frame_id, fx, fy),
        DETECTION2D_ARRAY: lambda: b.detections_2d(msg, frame_id),
        MARKER_ARRAY: lambda: b.markers(msg, frame_id, fx, fy, ns),
        POSE_ARRAY: lambda: b.poses(msg, frame_id),
    }
    return {ty: build[ty]() for ty in types}
