"""Multi-object tracking of a frame's fused objects: one ``track_id`` per object while it is seen.

Each frame's objects (boxes, classes, camera-frame positions from the depth estimate) are
associated with the live tracks by image overlap and depth: a track's box is predicted into the
frame (moved with the robot when its pose ``T_world_cam`` is known: the track's 3D position is
re-projected and the box scaled with its range; without a pose it moves with its image velocity),
pairs whose IoU is below ``min_iou`` or whose
3D distance is beyond the gate (``gate_m + gate_frac * depth``) are refused, and the rest matched
greedily, most similar first (:func:`wastedepth.boxes.greedy_match`). An unmatched object starts
a track; a track unmatched for ``max_missed_s`` ends, so a short occlusion keeps the id.

An estimate's point is on the object's visible surface (its depth is the surface's, along the
box's ray); the object's centre lies behind it. Each measured point is moved back along its ray
by the track's centre offset (``centre_offset`` times half the box's smaller side at its depth:
bottles, cans and cartons are about as thick as their narrower side, a flat wrapper is not and
lands a few cm too deep; boxes cut by the image's border are not believed while uncut ones are
known), so that a track's position is the centre, which stays put while the robot moves round
it, and its depth is the surface's again: the centre moved back towards the current camera by
the same offset.

Each track carries a constant-position Kalman filter of the centre (waste lies still): in the
world frame when the pose is known, in the camera frame when not (with a larger process noise,
since the camera may move). The filter forgets (``process_world_m``): the visible surface, and
with it the estimate's error, changes with the view, and the depth it gives follows. With a
pose the position answered is the still mean instead, the information-weighted mean of every
accepted measurement (``still``): the map's. A measurement whose Mahalanobis distance is beyond
``outlier_chi2`` is left out (a depth caught on an occluder); ``reset_after`` such in a row
restart the filter and the mean (the object moved).

Why our own: the candidates (ByteTrack of ``trackers``, norfair, motpy) associate in the image
only, pull opencv-python (which conflicts with opencv-python-headless) or scipy into the
service, and none uses the depth or the robot's pose; this one is ~550 lines of numpy, costs
about half a millisecond a frame of 10 objects (``benchmarks/bench_fusion.py``) and is measured
with motmetrics on simulated drives (``wastedepth.eval.tracking``). Greedy rather than Hungarian
assignment: with gating a frame's few objects (at most tens) rarely compete for one track, and
greedy needs no scipy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wastedepth.boxes import box_iou, greedy_match
from wastedepth.errors import InputError


@dataclass(frozen=True)
class TrackerConfig:
    """Association gates and filter noises (metres, seconds).

    Attributes:
        min_iou: least IoU of a detection with a track's predicted box to be associated.
        gate_m, gate_frac: a pair's 3D distance must be within ``gate_m + gate_frac * depth``.
        class_penalty: subtracted from the similarity of a pair of different classes (a
            detector's class may flip between frames; the object stays the same).
        occluded_gate: the gate's factor for a measured depth nearer than the track's (an
            occluder's depth caught in the box).
        max_shift_px: without a pose, the farthest a frame's common image shift is looked for.
        max_missed_s: a track unseen for longer ends, while it should be seen (with a pose and
            K: while its position projects into the image, a box's size from the border).
        min_missed_frames: ... and missed in more than this many frames (a fusion that skips
            frames under load does not end its tracks).
        max_lost_s: with a pose, a track whose position is out of the view ends after this
            long unseen (the robot turned away; it keeps its id when it turns back).
        image_size: (width, height) px for that test (None: every track is "in view").
        sigma_xy_m, sigma_xy_frac: lateral measurement noise, ``a + b * depth`` (1 sigma).
        sigma_z_m, sigma_z_sq: depth measurement noise, ``a + b * depth**2`` (stereo-like).
        process_world_m: random walk of a still object in the world frame, m per sqrt(s).
        process_camera_m: the same in the camera frame, without a pose (the camera moves).
        outlier_chi2: squared Mahalanobis distance beyond which a measurement is left out
            (16.3: 3 degrees of freedom at 0.999).
        reset_after: consecutive outliers that restart the filter at the measurement.
        centre_offset: the object's centre lies this many times half its box's smaller side
            (in metres at its depth) behind the measured point, along the ray (the estimate
            is a depth of the visible surface; 0.87 for a lying cylinder, 0.71 for a sphere;
            0: the track's position is the surface point). Needs K.
        still: with a pose, the position answered is the information-weighted mean of all the
            track's accepted measurements (a still object; the filter, which forgets at
            ``process_world_m`` to follow the view-dependent surface, gives the depth).
        border_px: a box within this of the image's border is cut by it: its size is not the
            object's (the centre offset is taken from uncut boxes when there are any).
    """

    min_iou: float = 0.1
    gate_m: float = 0.3
    gate_frac: float = 0.15
    class_penalty: float = 0.5
    occluded_gate: float = 3.0
    max_shift_px: float = 80.0
    max_missed_s: float = 1.0
    max_lost_s: float = 30.0
    min_missed_frames: int = 3
    image_size: tuple[int, int] | None = None
    sigma_xy_m: float = 0.01
    sigma_xy_frac: float = 0.005
    sigma_z_m: float = 0.005
    sigma_z_sq: float = 0.002
    process_world_m: float = 0.05
    process_camera_m: float = 0.5
    outlier_chi2: float = 16.3
    reset_after: int = 3
    centre_offset: float = 0.85
    still: bool = True
    border_px: float = 2.0


@dataclass(eq=False)
class Track:
    """One tracked object. ``x`` (3,) and ``P`` (3, 3) are its filtered position and covariance
    in the reference frame (``world`` when the pose was known at its start, else ``camera``)."""

    track_id: int
    class_votes: dict[int, int]
    box: np.ndarray  # (4,) the last observed box, xyxy pixels
    box_z: float  # depth of the box's object when it was observed (NaN: unknown)
    first_ns: int
    last_ns: int
    frames_seen: int = 1
    x: np.ndarray | None = None
    P: np.ndarray | None = None
    outliers: int = 0
    stamp_ns: int = 0  # time of the filter's state
    world: bool = False
    last_uv: np.ndarray | None = None  # (2,) where its position projected when last observed
    last_frame: int = 0  # the tracker's frame count when it was last seen
    velocity: np.ndarray | None = None  # (2,) the box's image motion, px/s (without a pose)
    offset_m: float = 0.0  # mean of its boxes' centre offsets (uncut boxes when there are any)
    offset_n: int = 0  # how many uncut boxes went into it (0: cut ones only, or none)
    info: np.ndarray | None = None  # (3, 3) sum of the accepted measurements' information
    info_x: np.ndarray | None = None  # (3,) sum of information times measurement

    @property
    def class_id(self) -> int:
        """The class seen most often (ties: the lowest id)."""
        return max(sorted(self.class_votes), key=lambda c: self.class_votes[c])


@dataclass(frozen=True)
class TrackFrame:
    """The tracker's answer for one frame's N detections (row i = detection i).

    Attributes:
        track_id: (N,) int64.
        depth_m: (N,) float64 smoothed camera-frame Z of the visible surface (as the
            estimate's); NaN when the track has no depth yet.
        depth_sigma_m: (N,) its 1-sigma uncertainty along the camera's Z.
        xyz_cam: (N, 3) smoothed position of the object's centre, camera frame (NaN rows: no
            depth).
        xyz_ref: (N, 3) the same in the reference frame (the world frame with a pose: the
            still mean of all the track's views).
        cov_ref: (N, 3, 3) the filter's covariance, m^2 (also for the still mean, whose own
            would claim independent views: the views' errors are not).
        sigma_m: (N,) 1-sigma along the least certain axis (sqrt of cov's largest eigenvalue).
        frames_seen: (N,) int64; first_ns, last_ns: (N,) int64 when the track was first/last seen.
        world: True when ``xyz_ref`` is in the world frame (the pose was given).
    """

    track_id: np.ndarray
    depth_m: np.ndarray
    depth_sigma_m: np.ndarray
    xyz_cam: np.ndarray
    xyz_ref: np.ndarray
    cov_ref: np.ndarray
    sigma_m: np.ndarray
    frames_seen: np.ndarray
    first_ns: np.ndarray
    last_ns: np.ndarray
    world: bool


def _check(boxes, class_ids, xyz_cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(b)
    c = np.asarray(class_ids, np.int64).reshape(-1)
    x = np.asarray(xyz_cam, np.float64)
    if c.shape != (n,) or x.shape != (n, 3):
        raise InputError(
            f"tracker: expected boxes (N, 4), class_ids (N,), xyz_cam (N, 3); got {b.shape}, "
            f"{c.shape}, {x.shape}"
        )
    return b, c, x


@dataclass(eq=False)
class Tracker:
    """Tracks across the frames of one camera (see the module docstring). ``update`` once per
    frame, in stamp order; a frame older than the last is refused (InputError)."""

    config: TrackerConfig = field(default_factory=TrackerConfig)
    K: np.ndarray | None = None  # (3, 3) intrinsics: with a pose, boxes move with the robot
    tracks: list[Track] = field(default_factory=list)
    next_id: int = 1
    last_ns: int | None = None
    frames: int = 0  # updates so far
    ended: list[Track] = field(default_factory=list)  # tracks ended by the last update
    # The median image velocity (2,) px/s of the tracks seen in the last frame: the camera's
    # own turn, lent to tracks with no velocity of their own yet (without a pose).
    scene_velocity: np.ndarray | None = None

    def update(
        self,
        stamp_ns: int,
        boxes,
        class_ids,
        xyz_cam,
        T_world_cam: np.ndarray | None = None,
    ) -> TrackFrame:
        """Associate one frame's detections: ``boxes`` (N, 4) xyxy px, ``class_ids`` (N,),
        ``xyz_cam`` (N, 3) camera-frame positions in metres (NaN rows: no depth),
        ``T_world_cam`` (4, 4) the camera's pose, or None. Returns their :class:`TrackFrame`."""
        b, c, meas = _check(boxes, class_ids, xyz_cam)
        if self.last_ns is not None and stamp_ns < self.last_ns:
            raise InputError(f"tracker: frame at {stamp_ns} ns is older than the last one")
        T = None if T_world_cam is None else np.asarray(T_world_cam, np.float64)
        self.frames += 1
        self.ended = [t for t in self.tracks if self._expired(t, stamp_ns, T)]
        if self.ended:
            self.tracks = [t for t in self.tracks if t not in self.ended]
        self.last_ns = stamp_ns
        off, cut = self._offsets(b, meas)
        assigned = self._associate(stamp_ns, b, c, _behind(meas, off), T)
        live = list(self.tracks)
        out = [live[j] if j >= 0 else self._start(stamp_ns, T) for j in assigned]
        self._observe(out, stamp_ns, b, c, meas, T, off, cut)
        return self._frame(out, T)

    def _offsets(self, b, meas) -> tuple[np.ndarray, np.ndarray]:
        """(N,) each detection's centre offset (m, ``centre_offset`` times half its box's
        smaller side at its depth; 0 without K or depth) and (N,) whether its box is cut by
        the image's border."""
        cfg = self.config
        n = len(b)
        cut = np.zeros(n, bool)
        if cfg.image_size is not None:
            w, h = cfg.image_size
            m = cfg.border_px
            cut = (b[:, 0] <= m) | (b[:, 1] <= m) | (b[:, 2] >= w - m) | (b[:, 3] >= h - m)
        if self.K is None or cfg.centre_offset == 0 or n == 0:
            return np.zeros(n), cut
        side = np.minimum((b[:, 2] - b[:, 0]) / self.K[0, 0], (b[:, 3] - b[:, 1]) / self.K[1, 1])
        off = cfg.centre_offset * 0.5 * side * np.abs(meas[:, 2])
        return np.where(np.isfinite(off), off, 0.0), cut

    # ------------------------------------------------------------------ association

    def _expired(self, t: Track, stamp_ns: int, T) -> bool:
        """Whether ``t`` ends: unseen for ``max_missed_s`` while in view, ``max_lost_s`` out."""
        cfg = self.config
        unseen = (stamp_ns - t.last_ns) / 1e9
        # Time and frames both: an overloaded fusion that skips frames does not end tracks.
        if unseen <= cfg.max_missed_s or self.frames - t.last_frame <= cfg.min_missed_frames:
            return False
        if T is None or not t.world or t.x is None or self.K is None or cfg.image_size is None:
            return True
        c = (t.x - T[:3, 3]) @ T[:3, :3]
        w, h = cfg.image_size
        if c[2] > 0.05:
            u = self.K[0, 0] * c[0] / c[2] + self.K[0, 2]
            v = self.K[1, 1] * c[1] / c[2] + self.K[1, 2]
            # Wholly inside, its box's size away from the border (a box cut by the border
            # may be too small a part of it for the detector).
            scale = t.box_z / c[2] if np.isfinite(t.box_z) and t.box_z > 0 else 1.0
            m = float(np.max(t.box[2:] - t.box[:2])) * scale
            if m <= u < w - m and m <= v < h - m:
                return True  # it should have been seen: gone (picked up, or never there)
        return unseen > cfg.max_lost_s

    def _predict(self, stamp_ns: int, T) -> tuple[np.ndarray, np.ndarray]:
        """(M, 4) each live track's box predicted into this frame and (M, 3) its position in
        the camera frame (NaN: unknown). With a pose and K a world track's position is
        re-projected, its box moved there (keeping the box's offset from the projection) and
        scaled with the range; otherwise the box moves with its image velocity."""
        ts = self.tracks
        nan3 = np.full(3, np.nan)
        box = np.stack([t.box for t in ts])
        x = np.stack([nan3 if t.x is None else t.x for t in ts])
        world = np.array([t.world for t in ts])
        cam = np.where(world[:, None], np.nan, x)
        if T is not None and world.any():
            cam[world] = (x[world] - T[:3, 3]) @ T[:3, :3]
        pose = world & (cam[:, 2] > 0.05) if self.K is not None else np.zeros(len(ts), bool)
        pose &= np.array([t.last_uv is not None for t in ts])
        v0 = np.zeros(2) if self.scene_velocity is None else self.scene_velocity
        vel = np.stack([v0 if t.velocity is None else t.velocity for t in ts])
        dt = np.array([(stamp_ns - t.last_ns) / 1e9 for t in ts])
        pred = box + np.tile(vel * dt[:, None], 2)
        if pose.any():
            K = self.K
            c = cam[pose]
            uv = c[:, :2] / c[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
            bz = np.array([t.box_z for t in ts])[pose]
            scale = np.where(np.isfinite(bz) & (bz > 0), bz / c[:, 2], 1.0)[:, None]
            bb = box[pose]
            last_uv = np.stack([t.last_uv for t, p in zip(ts, pose, strict=True) if p])
            centre = uv + (0.5 * (bb[:, :2] + bb[:, 2:]) - last_uv) * scale
            half = 0.5 * (bb[:, 2:] - bb[:, :2]) * scale
            pred[pose] = np.concatenate([centre - half, centre + half], axis=1)
        return pred, cam

    def _shift_to_scene(self, b, meas, pred, free) -> np.ndarray:
        """``pred`` with the ``free`` (camera-frame) tracks' boxes moved by the frame's common
        image shift: the median offset of each detection from its nearest such box of a
        similar depth, when two or more agree (the camera turned, which no track's own velocity
        knows on its first frames). Unchanged otherwise."""
        if free.sum() < 2 or len(b) < 2:
            return pred
        cfg = self.config
        cb = 0.5 * (b[:, :2] + b[:, 2:])
        cp = 0.5 * (pred[free, :2] + pred[free, 2:])
        off = cb[:, None, :] - cp[None, :, :]
        dist = np.linalg.norm(off, axis=2)
        bz = np.array([t.box_z for t, f in zip(self.tracks, free, strict=True) if f])
        dz = np.abs(meas[:, 2][:, None] - bz[None, :])
        gate = cfg.gate_m + cfg.gate_frac * np.abs(meas[:, 2])[:, None]
        dist = np.where(dz > gate, np.inf, dist)  # NaN depth compares False: kept
        j = np.argmin(dist, axis=1)
        ok = dist[np.arange(len(b)), j] <= cfg.max_shift_px
        if ok.sum() < 2:
            return pred
        shift = np.median(off[np.arange(len(b))[ok], j[ok]], axis=0)
        out = pred.copy()
        out[free] += np.tile(shift, 2)
        return out

    def _associate(self, stamp_ns: int, b, c, meas, T) -> np.ndarray:
        """(N,) index into ``self.tracks`` per detection, or -1."""
        n, m = len(b), len(self.tracks)
        if n == 0 or m == 0:
            return np.full(n, -1, np.int64)
        cfg = self.config
        pred, tcam = self._predict(stamp_ns, T)
        world = np.array([t.world for t in self.tracks]) & (T is not None)
        pred = self._shift_to_scene(b, meas, pred, ~world)
        iou = box_iou(b, pred)
        # A box of a few pixels (a far sliver) loses all overlap to a pixel of jitter: a centre
        # within 8 px (or half the predicted box's diagonal) counts as the least overlap.
        dc = (
            np.linalg.norm(
                (b[:, None, :2] + b[:, None, 2:]) - (pred[None, :, :2] + pred[None, :, 2:]), axis=2
            )
            / 2
        )
        diag = np.linalg.norm(pred[:, 2:] - pred[:, :2], axis=1)
        close = dc <= np.maximum(8.0, 0.5 * diag)[None, :]
        iou = np.where(close, np.maximum(iou, cfg.min_iou), iou)
        tc = np.array([t.class_id for t in self.tracks])
        sim = iou - cfg.class_penalty * (c[:, None] != tc[None, :])
        # World tracks: the 3D distance (their position is known in this camera); others:
        # the depth only (the camera may move sideways), against the last measured one.
        d3 = np.linalg.norm(meas[:, None, :] - tcam[None, :, :], axis=2)  # NaN: unknown
        bz = np.array([t.box_z for t in self.tracks])
        d = np.where(world[None, :], d3, np.abs(meas[:, 2][:, None] - bz[None, :]))
        gate = cfg.gate_m + cfg.gate_frac * np.abs(meas[:, 2])[:, None]
        near = d <= 0.5 * gate
        # A depth nearer than the track's may be an occluder's (the box's pixels are a nearer
        # object's): such a pair keeps a wider gate; the filter leaves that depth out.
        tz = np.where(world, tcam[:, 2], bz)
        gate = np.where(meas[:, 2][:, None] < tz[None, :], cfg.occluded_gate * gate, gate)
        # A world track close in 3D needs no overlap (a box cut by the image border moves).
        sim = np.where(world[None, :] & near, sim + 0.5 * (1 - d / gate), sim)
        sim[d > gate] = -1.0  # NaN compares False: no depth, no depth gate
        sim[(iou < cfg.min_iou) & ~(world[None, :] & near)] = -1.0
        cols = greedy_match(sim.T, 0.0)  # rows = tracks; best pair first
        out = np.full(n, -1, np.int64)
        for j, i in enumerate(cols):
            if i >= 0:
                out[i] = j
        return out

    # ------------------------------------------------------------------ filter

    def _start(self, stamp_ns: int, T) -> Track:
        t = Track(self.next_id, {}, np.zeros(4), np.nan, stamp_ns, stamp_ns, frames_seen=0)
        t.world = T is not None
        self.next_id += 1
        self.tracks.append(t)
        return t

    def _observe(self, tracks: list[Track], stamp_ns: int, b, c, meas, T, off, cut) -> None:
        """Book-keep each detection's track (its centre offset: the mean over its uncut
        boxes, else the largest of its cut ones), then one batched Kalman step for all, of the
        measured points moved back along their rays by their track's offset."""
        K = self.K
        has = np.isfinite(meas).all(axis=1)
        z = meas[:, 2]
        r = np.zeros(len(tracks))
        if K is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = meas[:, :2] / z[:, None] * K[[0, 1], [0, 1]] + K[:2, 2]
        centres = 0.5 * (b[:, :2] + b[:, 2:])
        for i, t in enumerate(tracks):
            cls = int(c[i])
            t.class_votes[cls] = t.class_votes.get(cls, 0) + 1
            dt = (stamp_ns - t.last_ns) / 1e9
            if t.frames_seen and dt > 0:
                v = (centres[i] - 0.5 * (t.box[:2] + t.box[2:])) / dt
                t.velocity = v if t.velocity is None else 0.5 * (t.velocity + v)
            t.box = b[i]
            t.last_ns = stamp_ns
            t.last_frame = self.frames
            t.frames_seen += 1
            if t.world != (T is not None):  # the pose came or went: restart in the new frame
                t.world, t.x, t.P, t.info, t.info_x = T is not None, None, None, None, None
            ok = has[i] and z[i] > 0.05
            if has[i] and not cut[i]:
                t.offset_m = (t.offset_m * t.offset_n + off[i]) / (t.offset_n + 1)
                t.offset_n += 1
            elif has[i] and t.offset_n == 0:
                t.offset_m = max(t.offset_m, float(off[i]))
            r[i] = t.offset_m
            t.last_uv = uv[i] if ok and K is not None else centres[i]
        cen = _behind(meas, r)
        for t, zc in zip(tracks, cen[:, 2].tolist(), strict=True):
            t.box_z = zc  # NaN without depth
        idx = np.flatnonzero(has)
        if len(idx):
            self._kalman([tracks[i] for i in idx], stamp_ns, cen[idx], T)
        moving = [t.velocity for t in tracks if t.velocity is not None and t.last_ns == stamp_ns]
        self.scene_velocity = np.median(moving, axis=0) if moving else None

    def _kalman(self, tracks: list[Track], stamp_ns: int, meas: np.ndarray, T) -> None:
        """Constant-position update of ``tracks`` with camera-frame ``meas`` (M, 3) (and, with
        a pose, of their still means)."""
        cfg = self.config
        d = np.abs(meas[:, 2])
        sxy = cfg.sigma_xy_m + cfg.sigma_xy_frac * d
        sz = cfg.sigma_z_m + cfg.sigma_z_sq * d * d
        var = np.stack([sxy * sxy, sxy * sxy, sz * sz], axis=1)  # (M, 3) camera-frame diagonal
        if T is not None:
            R = T[:3, :3]
            z = meas @ R.T + T[:3, 3]
            Rm = (R * var[:, None, :]) @ R.T  # R diag(var) R^T per measurement
            Ri = (R * (1.0 / var)[:, None, :]) @ R.T if cfg.still else None
        else:
            z = meas
            Rm = var[:, :, None] * np.eye(3)
            Ri = None
        take = np.zeros(len(tracks), bool)  # measurements that start or join the still mean
        fresh = np.array([t.x is None for t in tracks])
        for i in np.flatnonzero(fresh):
            t = tracks[i]
            t.x, t.P, t.stamp_ns, t.outliers = z[i].copy(), Rm[i].copy(), stamp_ns, 0
            t.info = None
            take[i] = True
        old = np.flatnonzero(~fresh)
        if len(old):
            self._step([tracks[i] for i in old], stamp_ns, z[old], Rm[old], T, take, old)
        if Ri is not None:
            Riz = np.einsum("mij,mj->mi", Ri, z)
            for i in np.flatnonzero(take):
                t = tracks[i]
                if t.info is None:
                    t.info, t.info_x = Ri[i], Riz[i]
                else:
                    t.info, t.info_x = t.info + Ri[i], t.info_x + Riz[i]

    def _step(self, ts: list[Track], stamp_ns: int, z, Rm, T, take, idx) -> None:
        """The Kalman step of tracks ``ts`` with reference-frame ``z`` (M, 3) of covariance
        ``Rm`` (M, 3, 3); ``take[idx[j]]`` set where measurement j is accepted."""
        cfg = self.config
        x = np.stack([t.x for t in ts])
        P = np.stack([t.P for t in ts])
        q = cfg.process_world_m if T is not None else cfg.process_camera_m
        dt = np.array([max((stamp_ns - t.stamp_ns) / 1e9, 0.0) for t in ts])
        P = P + (q * q * dt)[:, None, None] * np.eye(3)
        Si = np.linalg.inv(P + Rm)
        y = z - x
        d2 = np.einsum("mi,mij,mj->m", y, Si, y)
        G = P @ Si
        xn = x + np.einsum("mij,mj->mi", G, y)
        Pn = P - G @ P
        for j, t in enumerate(ts):
            t.stamp_ns = stamp_ns
            if d2[j] <= cfg.outlier_chi2:
                t.x, t.P, t.outliers = xn[j], Pn[j], 0
                take[idx[j]] = True
                continue
            t.outliers += 1
            if t.outliers >= cfg.reset_after:  # it moved: start again from the measurement
                t.x, t.P, t.outliers, t.info = z[j].copy(), Rm[j].copy(), 0, None
                take[idx[j]] = True
            else:  # left out; the prediction's uncertainty stays
                t.P = P[j]

    # ------------------------------------------------------------------ answer

    def _frame(self, tracks: list[Track], T) -> TrackFrame:
        n = len(tracks)
        xyz_ref = np.full((n, 3), np.nan)
        cov = np.full((n, 3, 3), np.nan)
        for i, t in enumerate(tracks):
            if t.x is not None:
                xyz_ref[i], cov[i] = t.x, t.P
        fast = xyz_ref.copy()
        still = [i for i, t in enumerate(tracks) if t.info is not None and t.x is not None]
        if T is not None and still:
            # The still mean's covariance would claim n independent looks; the views' errors
            # are not independent (the surface changes with the view): the filter's P stays.
            info = np.stack([tracks[i].info for i in still])
            vec = np.stack([tracks[i].info_x for i in still])
            xyz_ref[still] = np.linalg.solve(info, vec[:, :, None])[:, :, 0]
        if T is not None:
            R = T[:3, :3]
            xyz_cam = (xyz_ref - T[:3, 3]) @ R
            fast = (fast - T[:3, 3]) @ R
            depth_var = np.einsum("i,mij,j->m", R[:, 2], cov, R[:, 2])
        else:
            xyz_cam = xyz_ref.copy()
            depth_var = cov[:, 2, 2]
        sigma = np.full(n, np.nan)
        ok = np.isfinite(xyz_ref[:, 0])
        if ok.any():
            sigma[ok] = np.sqrt(np.linalg.eigvalsh(cov[ok])[:, -1])
        # The depth is of the visible surface, as the estimate's: the centre moved back
        # towards this camera by the track's offset.
        surface = _behind(fast, -np.array([t.offset_m for t in tracks]).reshape(n))
        return TrackFrame(
            track_id=np.array([t.track_id for t in tracks], np.int64),
            depth_m=surface[:, 2].copy(),
            depth_sigma_m=np.sqrt(depth_var),
            xyz_cam=xyz_cam,
            xyz_ref=xyz_ref,
            cov_ref=cov,
            sigma_m=sigma,
            frames_seen=np.array([t.frames_seen for t in tracks], np.int64),
            first_ns=np.array([t.first_ns for t in tracks], np.int64),
            last_ns=np.array([t.last_ns for t in tracks], np.int64),
            world=T is not None,
        )


def _behind(xyz: np.ndarray, offset_m: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points ``xyz`` moved ``offset_m`` (N,) further along their rays
    from the camera (negative: towards it)."""
    rng = np.sqrt(np.einsum("ij,ij->i", xyz, xyz))
    return xyz * (1.0 + offset_m / np.where(rng > 0, rng, np.inf))[:, None]  # NaN rows stay


def valid_xyz(est) -> np.ndarray:
    """(N, 3) the camera-frame positions of an estimate's objects, NaN rows where it found no
    depth (what :meth:`Tracker.update` takes)."""
    return np.where(np.asarray(est.valid, bool)[:, None], est.xyz_m, np.nan)


def new_tracker(old: Tracker | None, K, image_size=None, max_missed_s: float = 1.0) -> Tracker:
    """A tracker for a camera of intrinsics ``K`` (3, 3) and ``image_size`` (width, height);
    after ``old`` (a calibration that changed), its ids go on where ``old``'s stopped, so that
    no id is given twice."""
    size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
    cfg = TrackerConfig(max_missed_s=float(max_missed_s), image_size=size)
    t = Tracker(cfg, K=np.asarray(K, np.float64))
    if old is not None:
        t.next_id = old.next_id
    return t
