"""The waste map: every piece of waste a robot has seen, in a fixed frame, outliving the view.

Fed with the tracker's tracks (their filtered position and covariance in the reference frame:
the world when the robot's pose is known, else the camera, which the map then says), each track
is linked to one map entry: the entry of its class whose position it fits within the gate
(squared Mahalanobis distance ``gate_chi2`` with both covariances plus ``floor_m`` squared per
axis) and not seen in the same frame (a frame's tracks already in the map are taken first),
else a new one. So an object that left the view and came back with a new track id is the same
entry. An entry's position is the information-weighted mean of its tracks' latest
estimates (each track one independent look at the object). A young track (under
``relink_frames`` frames) whose entry holds only itself moves to a better-fitting entry not
seen in the same frame, when its estimate firms up.

Pure: no I/O; :mod:`wastedepth.services.fusion` serves it on ``wastedepth/<robot>/query/map``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wastedepth.errors import InputError

# The widest radius a query may ask for, metres (a robot's map is a few km across at most).
MAX_RADIUS_M = 1e5


def map_frame(T_world_cam) -> str:
    """The map's frame for a frame with the camera's pose ``T_world_cam`` (or None): ``world``
    (the robot's odometry frame) with one, ``camera`` without."""
    return "camera" if T_world_cam is None else "world"


@dataclass(eq=False)
class MapEntry:
    """One piece of waste: ``tracks`` maps a track id to its latest (x (3,), P (3, 3))."""

    map_id: int
    class_votes: dict[int, int]
    tracks: dict[int, tuple[np.ndarray, np.ndarray]]
    observations: int
    first_ns: int
    last_ns: int
    cached: tuple[np.ndarray, np.ndarray] | None = None  # estimate() until a track changes

    def set_track(self, track_id: int, x: np.ndarray, P: np.ndarray) -> None:
        self.tracks[track_id] = (x, P)
        self.cached = None

    @property
    def class_id(self) -> int:
        return max(sorted(self.class_votes), key=lambda c: self.class_votes[c])

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x (3,), P (3, 3)): the information-weighted mean of the tracks' estimates."""
        if self.cached is not None:
            return self.cached
        if len(self.tracks) == 1:
            self.cached = next(iter(self.tracks.values()))
            return self.cached
        info = np.zeros((3, 3))
        vec = np.zeros(3)
        for x, P in self.tracks.values():
            Pi = np.linalg.inv(P)
            info += Pi
            vec += Pi @ x
        P = np.linalg.inv(info)
        self.cached = (P @ vec, P)
        return self.cached


@dataclass(frozen=True)
class MapObject:
    """One map entry as answered: id, class, position (m) with 1-sigma ``sigma_m`` along its
    least certain axis, how often and when it was seen, and its track ids."""

    map_id: int
    class_id: int
    class_name: str
    xyz_m: tuple[float, float, float]
    sigma_m: float
    observations: int
    first_seen_ns: int
    last_seen_ns: int
    track_ids: tuple[int, ...]


@dataclass(eq=False)
class WasteMap:
    """The map of one robot (see the module docstring); ``frame`` names its frame."""

    frame: str = "camera"
    gate_chi2: float = 16.3
    floor_m: float = 0.05
    relink_frames: int = 10
    max_entries: int = 2000  # beyond, the entry seen longest ago is forgotten
    entries: dict[int, MapEntry] = field(default_factory=dict)
    by_track: dict[int, int] = field(default_factory=dict)
    next_id: int = 1
    names: dict[int, str] = field(default_factory=dict)  # class id -> name, as last seen

    def update(self, stamp_ns: int, track_ids, class_ids, xyz, cov, frames_seen, names=None):
        """One frame's tracks: ``track_ids`` (N,), ``class_ids`` (N,), ``xyz`` (N, 3) and
        ``cov`` (N, 3, 3) in the map's frame (NaN rows: no position yet, left out),
        ``frames_seen`` (N,); ``names`` class id -> name."""
        if names:
            self.names.update(names)
        here: set[int] = set()
        xyz, cov = np.asarray(xyz, np.float64), np.asarray(cov, np.float64)
        ok = np.isfinite(xyz).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
        # Tracks already in the map first: their entries are seen in this frame, so that a
        # new track of the frame is never linked to another object of the same frame.
        known = np.array([int(t) in self.by_track for t in track_ids], bool).reshape(-1)
        order = np.concatenate([np.flatnonzero(ok & known), np.flatnonzero(ok & ~known)])
        for i in order:
            x, P = xyz[i], cov[i]
            tid, cls = int(track_ids[i]), int(class_ids[i])
            mid = self.by_track.get(tid)
            e = self.entries.get(mid) if mid is not None else None
            if e is None:
                e = self._find(x, P, cls, exclude=here) or self._new(stamp_ns, cls)
                self.by_track[tid] = e.map_id
            elif int(frames_seen[i]) <= self.relink_frames and set(e.tracks) <= {tid}:
                better = self._find(x, P, cls, exclude=here | {e.map_id})
                if better is not None:
                    self._merge(e, better)
                    e = better
            e.set_track(tid, x, P)
            e.class_votes[cls] = e.class_votes.get(cls, 0) + 1
            e.observations += 1
            e.last_ns = max(e.last_ns, stamp_ns)
            here.add(e.map_id)

    def _new(self, stamp_ns: int, cls: int) -> MapEntry:
        if len(self.entries) >= self.max_entries:
            self.remove(min(self.entries.values(), key=lambda e: e.last_ns).map_id)
        e = MapEntry(self.next_id, {}, {}, 0, stamp_ns, stamp_ns)
        self.entries[e.map_id] = e
        self.next_id += 1
        return e

    def _find(self, x, P, cls: int, exclude: set[int]) -> MapEntry | None:
        """The entry of class ``cls`` that (x, P) fits best within the gate, not in
        ``exclude`` (entries already seen in this frame: two objects of one frame are two)."""
        best, best_d = None, self.gate_chi2
        floor = np.eye(3) * self.floor_m**2
        for e in self.entries.values():
            if e.map_id in exclude or e.class_id != cls:
                continue
            ex, eP = e.estimate()
            y = x - ex
            # |y|^2 <= chi2 * trace(S) bounds y' S^-1 y <= chi2: beyond it, no solve needed.
            if float(y @ y) > self.gate_chi2 * (np.trace(P + eP) + 3 * self.floor_m**2):
                continue
            d = float(y @ np.linalg.solve(P + eP + floor, y))
            if d <= best_d:
                best, best_d = e, d
        return best

    def _merge(self, src: MapEntry, dst: MapEntry) -> None:
        """Fold ``src`` into ``dst`` and drop ``src``."""
        dst.tracks.update(src.tracks)
        dst.cached = None
        for c, n in src.class_votes.items():
            dst.class_votes[c] = dst.class_votes.get(c, 0) + n
        dst.observations += src.observations
        dst.first_ns, dst.last_ns = min(dst.first_ns, src.first_ns), max(dst.last_ns, src.last_ns)
        for tid in src.tracks:
            self.by_track[tid] = dst.map_id
        del self.entries[src.map_id]

    def remove(self, map_id: int) -> bool:
        """Forget entry ``map_id`` (picked up); False when there is none. Its tracks stay
        linked to nothing, so a track still seen starts a new entry."""
        e = self.entries.pop(int(map_id), None)
        if e is None:
            return False
        for tid in e.tracks:
            self.by_track.pop(tid, None)
        return True

    def objects(
        self,
        *,
        now_ns: int,
        centre=None,
        radius_m: float | None = None,
        class_name: str | None = None,
        max_age_s: float | None = None,
        map_id: int | None = None,
    ) -> list[MapObject]:
        """The entries, filtered: within ``radius_m`` of ``centre`` (3,) (in the map's frame),
        of ``class_name``, seen within ``max_age_s`` of ``now_ns``, or the one ``map_id``
        (InputError when there is none). Ordered by id."""
        if radius_m is not None and centre is None:
            raise InputError("radius: needs a centre (x, y, z metres)")
        out = []
        if map_id is not None and map_id not in self.entries:
            raise InputError(f"no map entry with id {map_id}")
        for mid in sorted(self.entries):
            e = self.entries[mid]
            if map_id is not None and mid != map_id:
                continue
            name = self.names.get(e.class_id, str(e.class_id))
            if class_name is not None and name != class_name:
                continue
            if max_age_s is not None and (now_ns - e.last_ns) / 1e9 > max_age_s:
                continue
            x, P = e.estimate()
            if radius_m is not None and float(np.linalg.norm(x - np.asarray(centre))) > radius_m:
                continue
            sigma = math.sqrt(max(float(np.linalg.eigvalsh(P)[-1]), 0.0))
            out.append(
                MapObject(
                    mid,
                    e.class_id,
                    name,
                    tuple(float(v) for v in x),
                    sigma,
                    e.observations,
                    e.first_ns,
                    e.last_ns,
                    tuple(sorted(e.tracks)),
                )
            )
        return out
