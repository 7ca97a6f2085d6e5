"""Objects of one frame inform each other: a nearer object's pixels leave a farther one's region.

A partly hidden object's box holds its occluder, and when the occluder covers the box centre
even a centre-weighted cluster reads the occluder's depth (a can half behind a carton is read
0.44 m short). The occluder is usually another detected object, with its own box and its own
depth cluster, so:

for each object ``i`` and each other object ``j`` not read behind it whose box overlaps ``i``'s
region, nearest ``j`` first, the pixels of ``i``'s region that lie inside ``j``'s box *and*
whose depth falls in the core of ``j``'s own depth cluster (its support ``[lo_m, hi_m]`` cut to
``j``'s depth +- its spread and half the gap tolerance ``max(gap_abs_m, gap_rel * depth)``,
then widened by that half tolerance; a cluster chained along depth can reach past the object,
its core does not) are set aside and ``i`` is estimated again without them,
unless that depth fills most (over :data:`OWN_SHARE`) of the part of ``i``'s region outside
``j``'s box too: then it is ``i``'s own surface, two objects side by side at one range. (A
lower share would mistake the ground at the occluder's range, around every object, for it.)
The exclusion stands only when ``i``'s new depth lies outside ``j``'s core: behind it (then
``j`` is really in front of ``i``), or in front of it (``i`` was read at ``j``'s surface,
which lies behind ``i``: a loosely drawn box of ``i`` reaches over the farther ``j``, whose own
box says whose surface that is), and only for a ``j`` that owns its cluster: the cluster fills the
part of ``j``'s region outside ``i``'s box (:func:`_owns_its_cluster`). Two boxes on one
surface, or on two objects closer in depth than the gap tolerance (two pedestrians 0.5 m apart
at 21 m on KITTI), share one cluster, and taking it from either would leave the background.
Otherwise (side by side at one depth, or ``i`` in front and ``j`` read at ``i``'s depth) the
pixels are given back. Two rounds: an object freed of a wrong reading in the first round then
gives its true cluster to the second.

A small object in front of a large one is the common case where a region says nothing: ``j``'s
region lies inside ``i``'s box, and ``i``'s region inside ``j``'s (a can before a tall bottle, a
detection box drawn over both). Then ``j``'s cluster is its own when it is the majority of its
whole region, and whether ``j``'s depth is ``i``'s own surface is read from ``i``'s whole box
instead of its region: where that box leaves ``j``'s, ``j``'s depth must not outweigh ``i``'s
new one (:func:`_beside`; one object boxed twice, a whole and a part, fails it), and the
surface left to ``i`` must not fill a ring around ``i``'s box (:func:`_confined`): an object's
surface ends at its box, the wall behind a box drawn twice on one object does not. Two objects
read at one depth whose boxes nearly coincide (:data:`SAME_BOX_IOU`) are left as they are
(:func:`_keeps_shared`): the boxes cannot say which is in front, and a wrong guess would swap
the two depths. (Boxes were once left alone whenever their centres nearly coincided; that also
kept a tall bottle's depth in the box of the carton it stands before, 1.1 m short.)

``occluded`` is the fraction of ``i``'s depth pixels that belong to a nearer overlapping
object (inside its box, in its cluster, in front of ``i``'s final depth), whether or not they
had to be set aside. A mask,
when there is one, already bounds the region (see :mod:`~wastedepth.estimate.regions`); the
same rule then only acts where masks overlap.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import is_

import numpy as np

from wastedepth.boxes import box_iou
from wastedepth.estimate.paper import Support
from wastedepth.estimate.regions import Pixels
from wastedepth.estimate.robust import RobustParams
from wastedepth.estimate.status import Status

ROUNDS = 2
PRIVATE_SHARE = 0.1  # of j's depth pixels that must lie outside i's box to judge j's cluster
OWN_SHARE = 0.5  # of those that j's cluster must hold for it to be j's own
# Two boxes overlapping this much are one box as far as boxes can tell (COCO's strict match,
# AP75): which of two objects so boxed is in front, and owns a surface both read, is unknown.
SAME_BOX_IOU = 0.75
RING = 0.25  # of a box's width/height: the band around it that tells its surface from background
# Bounds on one frame's work, above what a real frame needs (the shipped and 10 random simulated
# scenes with the bundled detector at conf 0.1, up to 17 boxes: at most 25 pairs and 141,000
# box pixels a round, 5 others an object): an object is read against at most MAX_OTHERS
# overlapping objects, the nearest, and a round reads at most MAX_PAIRS (object, other) pairs,
# whose boxes hold at most MAX_PAIR_PIXELS pixels in all (a pair costs a few array passes over
# its two boxes); see refine. 1000 boxes then cost fusion tens of ms (benchmarks/bench_boxes.py).
MAX_OTHERS = 8
MAX_PAIRS = 48
MAX_PAIR_PIXELS = 2**20
SMALL_FRAME = 32  # boxes up to which overlapping() tests every pair at once


def _overlaps(box: np.ndarray, region: tuple[int, int, int, int]) -> bool:
    x0, y0, x1, y1 = region
    return bool(box[0] < x1 and box[2] > x0 and box[1] < y1 and box[3] > y0)


def refine(
    boxes: np.ndarray,
    pixels: Sequence[Pixels | Status],
    first: Sequence[Support | Status],
    support: Callable[[int, Pixels], Support | Status],
    params: RobustParams,
    depth_m: np.ndarray | None = None,
) -> tuple[list[Support | Status], np.ndarray]:
    """Each object's estimate without the pixels of the overlapping objects' own clusters.

    Only overlapping pairs are read (:func:`overlapping`), each object against at most
    :data:`MAX_OTHERS` of them (the nearest), and at most :data:`MAX_PAIRS` pairs of
    :data:`MAX_PAIR_PIXELS` box pixels per round and frame (:class:`_Budget`): an object past
    that budget keeps its reading of the round before (and its ``occluded`` is NaN, not
    assessed). A frame of a few objects never reaches either bound (the result is the same as
    reading every pair); a message of hundreds of overlapping boxes costs a bounded time
    instead of minutes.

    Args:
        boxes: (N, 4) xyxy boxes of the frame's objects, pixels.
        pixels: each object's region pixels (or the Status of why it has none).
        first: each object's estimate on its whole region, by the method being refined.
        support: ``support(i, pixels)``: the same method on object ``i``'s reduced pixels.
        params: the gap tolerances that widen a cluster.
        depth_m: (H, W) the frame's depth image (metres, 0 = none), for the tests that read
            whole boxes; None restricts them to the regions.

    Returns:
        (estimates, occluded): the refined estimates (N,) and (N,) float64 fraction of each
        object's depth pixels that belong to nearer overlapping objects, NaN where the object
        has no depth or was past the budget.
    """
    f = _Frame.of(boxes, pixels, first, support, params, depth_m)
    cur = list(first)
    # An object's reading without its others depends only on which others and their readings:
    # the same as in the round before, it is the same reading, and is not made again.
    last: dict[int, tuple[tuple, Support | Status]] = {}
    for _ in range(ROUNDS):
        cur = _exclusion_round(f, cur, last)
    return cur, _occluded_shares(f, cur)


@dataclass(frozen=True, slots=True)
class _Frame:
    """One frame's inputs to :func:`refine` and what they give once for all its rounds: which
    objects have depth pixels (``live``), the boxes overlapping each region (``near``), the
    boxes' pixel counts for the :class:`_Budget` (``area``) and the ownership memo."""

    boxes: np.ndarray
    pixels: Sequence[Pixels | Status]
    first: Sequence[Support | Status]
    support: Callable[[int, Pixels], Support | Status]
    params: RobustParams
    depth_m: np.ndarray | None
    live: list[bool]
    near: list
    area: np.ndarray
    owns: _OwnsMemo

    @classmethod
    def of(cls, boxes, pixels, first, support, params, depth_m) -> _Frame:
        live = [isinstance(px, Pixels) and len(px.vals) > 0 for px in pixels]
        near = overlapping(
            np.asarray(boxes, np.float64).reshape(-1, 4),
            [px.region if ok else None for px, ok in zip(pixels, live, strict=True)],
        )
        area = _areas(boxes, depth_m)
        owns = _OwnsMemo(pixels, boxes, params)
        return cls(boxes, pixels, first, support, params, depth_m, live, near, area, owns)


def _exclusion_round(f: _Frame, cur: list, last: dict) -> list:
    """One round: each live object read again without the clusters of the nearer overlapping
    objects that own them, against the readings ``cur`` of the round before, until the round's
    :class:`_Budget` is spent (the objects after that keep ``cur``). ``last``: each object's
    previous (others, their readings) and its reading then, reused when they are the same."""
    nxt = list(cur)
    budget = _Budget(f.area)
    boxes, first, params, depth_m, owns = f.boxes, f.first, f.params, f.depth_m, f.owns
    for i in range(len(boxes)):
        if not f.live[i]:
            continue
        own = first[i]
        others = _nearest(
            [
                j
                for j in f.near[i]
                if j != i and isinstance(cur[j], Support) and _not_behind(own, cur[j], params)
            ],
            cur,
        )
        if not others:
            continue
        if not budget.take(i, others):
            break
        others = [
            j
            for j in others
            if owns(i, j, cur[j]) and not _keeps_shared(depth_m, boxes, i, j, cur, params)
        ]
        if others:
            nxt[i] = _reading_without(f, i, others, cur, last)
    return nxt


def _reading_without(
    f: _Frame, i: int, others: list[int], cur: list, last: dict
) -> Support | Status:
    """Object ``i`` read without ``others`` (:func:`_without_nearer`), or the same reading as
    the round before when ``others`` and their readings are the same objects."""
    key = (tuple(others), tuple(cur[j] for j in others))
    hit = last.get(i)
    if hit is not None and hit[0][0] == key[0] and all(map(is_, hit[0][1], key[1])):
        return hit[1]
    nested = {j for j in others if _region_inside(f.pixels[j], f.boxes[i], f.params)}
    est = _without_nearer(
        i, f.pixels[i], f.first[i], others, f.boxes, cur, f.support, f.params, f.depth_m, nested
    )
    last[i] = (key, est)
    return est


def _occluded_shares(f: _Frame, cur: list) -> np.ndarray:
    """(N,) :func:`_hidden_share` of each live object at its final reading ``cur``, against its
    nearest nearer overlapping objects; NaN (the wire's null: not assessed) for objects without
    a depth, with or without depth pixels, and for those past the :class:`_Budget`."""
    n = len(f.boxes)
    occluded = np.full(n, np.nan)
    budget = _Budget(f.area)
    for i in range(n):
        if not f.live[i]:
            continue
        if not isinstance(cur[i], Support):
            continue
        d = cur[i].depth_m
        others = _nearest(
            [j for j in f.near[i] if j != i and isinstance(cur[j], Support) and cur[j].depth_m < d],
            cur,
        )
        if not budget.take(i, others):
            break
        occluded[i] = _hidden_share(
            i, f.pixels[i], cur, f.pixels, f.boxes, f.params, others, f.owns
        )
    return occluded


class _OwnsMemo:
    """:func:`_owns_its_cluster` of each (object ``i``, other ``j``) pair, kept while ``j``'s
    reading stays the same object: the rounds and the ``occluded`` pass ask it again."""

    def __init__(self, pixels: Sequence[Pixels | Status], boxes: np.ndarray, p: RobustParams):
        self.pixels, self.boxes, self.p = pixels, boxes, p
        self.memo: dict[tuple[int, int], tuple[Support, bool]] = {}

    def __call__(self, i: int, j: int, sj: Support) -> bool:
        hit = self.memo.get((i, j))
        if hit is not None and hit[0] is sj:
            return hit[1]
        ok = _owns_its_cluster(self.pixels[j], sj, self.boxes[i], self.p)
        self.memo[(i, j)] = (sj, ok)
        return ok


def overlapping(boxes: np.ndarray, regions: Sequence[tuple[int, int, int, int] | None]) -> list:
    """For each region (None: none), the indices (ascending) of the ``boxes`` (N, 4) xyxy that
    overlap it. The boxes are sorted by left edge once, and each region reads only those that
    start left of its right edge: O(N log N) and the candidates, not N x N box tests; a frame
    of up to :data:`SMALL_FRAME` boxes is tested N x N in one pass (the same sets, fewer calls)."""
    if len(boxes) <= SMALL_FRAME:
        live = [k for k, r in enumerate(regions) if r is not None]
        r = np.array([regions[k] for k in live], np.float64).reshape(-1, 4)
        hit = (
            (boxes[None, :, 0] < r[:, 2:3])
            & (boxes[None, :, 2] > r[:, 0:1])
            & (boxes[None, :, 1] < r[:, 3:4])
            & (boxes[None, :, 3] > r[:, 1:2])
        ).tolist()
        out: list[list[int]] = [[] for _ in regions]
        for k, row in zip(live, hit, strict=True):
            out[k] = [j for j, h in enumerate(row) if h]
        return out
    order = np.argsort(boxes[:, 0], kind="stable")
    left = boxes[order, 0]
    out = []
    for r in regions:
        if r is None:
            out.append([])
            continue
        x0, y0, x1, y1 = r
        c = order[: int(np.searchsorted(left, x1, side="left"))]
        b = boxes[c]
        out.append(np.sort(c[(b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0)]).tolist())
    return out


def _areas(boxes: np.ndarray, depth_m: np.ndarray | None) -> np.ndarray:
    """(N,) pixels of each box, clipped to the image when its size is known."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    if depth_m is not None:
        H, W = depth_m.shape
        b = np.clip(b, 0, [W, H, W, H])
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


class _Budget:
    """What is left of a round's :data:`MAX_PAIRS` pairs and :data:`MAX_PAIR_PIXELS` pixels."""

    def __init__(self, area: np.ndarray):
        self.area, self.pairs, self.pixels = area, MAX_PAIRS, float(MAX_PAIR_PIXELS)

    def take(self, i: int, others: list[int]) -> bool:
        """Spend the pairs of object ``i`` with ``others``; False (nothing spent) when they
        exceed what is left: the round reads no more pairs."""
        px = len(others) * self.area[i] + float(self.area[others].sum())
        if len(others) > self.pairs or px > self.pixels:
            return False
        self.pairs -= len(others)
        self.pixels -= px
        return True


def _nearest(js: list[int], cur: list) -> list[int]:
    """``js`` (ascending) cut to its :data:`MAX_OTHERS` nearest by current depth, in the same
    order (ties keep the lower index, as the exclusions' nearest-first order does)."""
    if len(js) <= MAX_OTHERS:
        return js
    keep = sorted(js, key=lambda k: cur[k].depth_m)[:MAX_OTHERS]
    return sorted(keep)


def _tol(p: RobustParams, depth_m: float) -> float:
    """Half the gap tolerance at ``depth_m``: how far a cluster is widened to match pixels."""
    return 0.5 * max(p.gap_abs_m, p.gap_rel * depth_m)


def _core(sj: Support, p: RobustParams) -> tuple[float, float]:
    """The depths that are ``j``'s own: its cluster within a tolerance plus its spread of its
    median. A cluster chained along depth (to the ground, to what stands behind) can reach far
    past the object; only its core is matched to other objects' pixels."""
    w = _tol(p, sj.depth_m) + (sj.spread_m if np.isfinite(sj.spread_m) else 0.0)
    return max(sj.lo_m, sj.depth_m - w) - _tol(p, sj.depth_m), min(sj.hi_m, sj.depth_m + w) + _tol(
        p, sj.depth_m
    )


def _not_behind(own: Support | Status, sj: Support, p: RobustParams) -> bool:
    """Whether ``j`` can be in front of ``i``: not read behind ``i``'s own reading."""
    return isinstance(own, Support) and sj.depth_m <= own.depth_m + _tol(p, own.depth_m)


def _hidden_share(
    i: int,
    px: Pixels,
    cur: list,
    pixels: Sequence[Pixels | Status],
    boxes: np.ndarray,
    p: RobustParams,
    others: Sequence[int] | None = None,
    owns: Callable[[int, int, Support], bool] | None = None,
) -> float:
    """The fraction of ``i``'s depth pixels that belong to a nearer overlapping object: inside
    its box, in its depth cluster, and in front of ``i``'s (final) depth. ``others``: the
    objects to read (None: all of them); ``owns``: :func:`_owns_its_cluster` of (i, j, sj)
    (an :class:`_OwnsMemo`; None: asked directly)."""
    vals = px.vals
    si: Support = cur[i]
    front = hidden = None  # made when a first nearer object counts
    for j in range(len(cur)) if others is None else others:
        sj = cur[j]
        if j == i or not isinstance(sj, Support) or sj.depth_m >= si.depth_m:
            continue
        bx = boxes[j]
        if not _overlaps(bx, px.region):
            continue
        if not (
            owns(i, j, sj) if owns is not None else _owns_its_cluster(pixels[j], sj, boxes[i], p)
        ):
            continue
        lo, hi = _core(sj, p)
        if front is None:
            front = vals < si.depth_m - _tol(p, si.depth_m)
            hidden = np.zeros(len(vals), bool)
        hidden |= front & px.inside(bx) & (vals >= lo) & (vals <= hi)
    return 0.0 if hidden is None else float(np.count_nonzero(hidden)) / len(vals)


def _region_inside(pj: Pixels | Status, box_i: np.ndarray, p: RobustParams) -> bool:
    """Whether ``j``'s region leaves too little outside ``i``'s box to judge ``j``'s cluster by
    (fewer than :data:`PRIVATE_SHARE` of its depth pixels, or ``min_support_points``)."""
    if not isinstance(pj, Pixels) or not len(pj.vals):
        return True
    n = len(pj.vals)
    n_priv = n - np.count_nonzero(pj.inside(box_i))
    return bool(n_priv < max(p.min_support_points, PRIVATE_SHARE * n))


def _owns_its_cluster(pj: Pixels, sj: Support, box_i: np.ndarray, p: RobustParams) -> bool:
    """Whether ``j``'s depth cluster is ``j``'s own: it holds :data:`OWN_SHARE` of the part of
    ``j``'s region that ``i``'s box leaves free, a part that must hold :data:`PRIVATE_SHARE`
    of ``j``'s depth pixels. Two boxes on one surface, or on two
    objects closer in depth than the gap tolerance, share the cluster: neither may take it."""
    if not isinstance(pj, Pixels) or not len(pj.vals):
        return False
    private = ~pj.inside(box_i)
    n_priv = np.count_nonzero(private)
    lo, hi = _core(sj, p)
    at_j = (pj.vals >= lo) & (pj.vals <= hi)
    if n_priv < max(p.min_support_points, PRIVATE_SHARE * len(pj.vals)):
        # j's region lies inside i's box (a small object before a large one): its cluster is
        # its own when it is the majority of that region; whether the surface left to i is
        # i's own is then asked of i's whole box (_without_nearer, _confined).
        return bool(np.count_nonzero(at_j) >= OWN_SHARE * len(pj.vals))
    return bool(np.count_nonzero(private & at_j) >= OWN_SHARE * n_priv)


def _without_nearer(
    i: int,
    px: Pixels,
    own: Support | Status,
    others: list[int],
    boxes: np.ndarray,
    cur: list,
    support: Callable[[int, Pixels], Support | Status],
    p: RobustParams,
    depth_m: np.ndarray | None = None,
    nested: set[int] | frozenset[int] = frozenset(),
) -> Support | Status:
    """Object ``i``'s estimate less the clusters of the overlapping ``others`` (each not read
    behind ``i``'s first reading), nearest first; each exclusion kept only when it moves ``i``
    off ``j``'s core (see the module docstring)."""
    vals = px.vals
    removed = np.zeros(len(vals), bool)
    est = own
    for j in sorted(others, key=lambda k: cur[k].depth_m):
        sj: Support = cur[j]
        lo, hi = _core(sj, p)
        bx = boxes[j]
        inside = px.inside(bx)
        at_j = ~removed & (vals >= lo) & (vals <= hi)
        hit = inside & at_j
        if not hit.any():
            continue
        # Where i's region leaves j's box, j's depth must not fill it: if it does, it is i's
        # own surface (two objects side by side at one depth), not j's.
        outside = ~inside & ~removed
        n_out = np.count_nonzero(outside)
        if n_out and np.count_nonzero(outside & at_j) > OWN_SHARE * n_out:
            continue
        trial = removed | hit
        if np.count_nonzero(~trial) < p.min_support_points:
            continue
        s = support(i, px.without(trial))
        # i must leave j's surface: behind it (j occludes i), or in front of it (i was read at
        # the farther j's surface, which i's box reached over).
        if not (isinstance(s, Support) and (s.depth_m > hi or s.depth_m < lo)):
            continue
        # A region (nearly) inside j's box cannot say whether j's depth is i's own surface:
        # i's whole box can. Where it leaves j's box, j's depth must not outweigh the new one.
        small = n_out < max(p.min_support_points, PRIVATE_SHARE * len(vals))
        if small and depth_m is not None and _beside(depth_m, boxes[i], bx, (lo, hi), s, p):
            continue
        # When either region lay inside the other's box, the regions alone cannot tell a far
        # object's own surface from the background around a box drawn twice on one object: the
        # new depth must not fill the space around i's box.
        if (
            (small or j in nested)
            and depth_m is not None
            and not _confined(depth_m, boxes[i], s, p)
        ):
            continue
        removed, est = trial, s
    return est


def _box_pixels(depth_m: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """The depth pixels of ``box`` (its integer pixels ``ceil(x0) <= x < ceil(x1)``, as the
    regions' inside tests count them), clipped to the image, and the crop's (x, y) origin."""
    H, W = depth_m.shape
    x0, y0 = min(max(int(np.ceil(box[0])), 0), W), min(max(int(np.ceil(box[1])), 0), H)
    x1, y1 = min(max(int(np.ceil(box[2])), x0), W), min(max(int(np.ceil(box[3])), y0), H)
    return depth_m[y0:y1, x0:x1], (x0, y0)


def _keeps_shared(
    depth_m: np.ndarray | None, boxes: np.ndarray, i: int, j: int, cur: list, p: RobustParams
) -> bool:
    """Whether ``i`` keeps a surface it reads together with ``j`` (each read within the other's
    core) because their boxes overlap by :data:`SAME_BOX_IOU` or more: such boxes are one box
    as far as boxes can tell, so nothing says which object is in front; were each to give the
    surface to the other in the same round, both would be read wrong (the two swap depths),
    while when both keep it at least the nearer is read right."""
    si, sj = cur[i], cur[j]
    if depth_m is None or not isinstance(si, Support):
        return False
    lo_j, hi_j = _core(sj, p)
    lo_i, hi_i = _core(si, p)
    if not (lo_j <= si.depth_m <= hi_j and lo_i <= sj.depth_m <= hi_i):
        return False
    return float(box_iou(boxes[i : i + 1], boxes[j : j + 1])[0, 0]) >= SAME_BOX_IOU


def _beside(
    depth_m: np.ndarray,
    box_i: np.ndarray,
    box_j: np.ndarray,
    core_j: tuple[float, float],
    s: Support,
    p: RobustParams,
) -> bool:
    """Whether ``j``'s depth (``core_j``) may be ``i``'s own surface beside ``j`` (one object
    boxed twice, a whole and a part, or two side by side), not an occluder: in ``i``'s whole
    box outside ``j``'s it holds more pixels than ``i``'s new depth ``s``. Where that part holds
    no depth at all nothing is concluded: sparse LiDAR leaves a pedestrian's head above a car
    without a point (KITTI at 16 beams), and the head is still there."""
    d, origin = _box_pixels(depth_m, box_i)
    in_j = _rect_in_crop(box_j, origin, d.shape)
    has = d > 0
    lo, hi = core_j
    lo_s, hi_s = _core(s, p)
    n_j = _count_outside(has & (d >= lo) & (d <= hi), in_j)
    n_s = _count_outside(has & (d >= lo_s) & (d <= hi_s), in_j)
    return bool(n_j > n_s)


def _rect_in_crop(box: np.ndarray, origin: tuple[int, int], shape: tuple[int, ...]):
    """The (rows, columns) slices of a crop at ``origin`` (x, y) of ``shape`` (h, w) whose
    integer pixels lie in ``box`` (4,) xyxy, exclusive ends: ``x0 <= x < x1`` is
    ``ceil(x0) <= x < ceil(x1)`` for integer x."""
    h, w = shape[:2]
    cx0, cy0, cx1, cy1 = (math.ceil(float(v)) for v in box[:4])
    c0, c1 = min(max(cx0 - origin[0], 0), w), min(max(cx1 - origin[0], 0), w)
    r0, r1 = min(max(cy0 - origin[1], 0), h), min(max(cy1 - origin[1], 0), h)
    return slice(r0, max(r1, r0)), slice(c0, max(c1, c0))


def _count_outside(mask: np.ndarray, rect: tuple[slice, slice]) -> int:
    """Pixels of the (h, w) bool ``mask`` that are True outside the slices ``rect``."""
    return int(np.count_nonzero(mask)) - int(np.count_nonzero(mask[rect]))


def _confined(depth_m: np.ndarray, box_i: np.ndarray, s: Support, p: RobustParams) -> bool:
    """Whether ``i``'s new depth ``s`` can be a surface of ``i``'s own rather than background:
    it holds less than :data:`OWN_SHARE` of the depth pixels of a ring around ``i``'s box
    (:data:`RING` of the box's size on each side, clipped to the image). A detector draws its
    box around what it sees, so an object's surface ends at the box, while the wall, ground or
    sky behind a box drawn twice on one object fills the space around it too. A ring without
    depth (a box as large as the image) shows nothing (False)."""
    bw, bh = box_i[2] - box_i[0], box_i[3] - box_i[1]
    mx, my = max(2.0, RING * bw), max(2.0, RING * bh)
    outer = np.array([box_i[0] - mx, box_i[1] - my, box_i[2] + mx, box_i[3] + my])
    d, origin = _box_pixels(depth_m, outer)
    in_i = _rect_in_crop(box_i, origin, d.shape)
    has = d > 0
    n_ring = _count_outside(has, in_i)
    if n_ring < p.min_support_points:
        return False
    lo, hi = _core(s, p)
    return bool(_count_outside(has & (d >= lo) & (d <= hi), in_i) < OWN_SHARE * n_ring)


def confidence(sup: Support | Status, occluded: float, n_pixels: int, p: RobustParams) -> float:
    """How far an estimate can be trusted, in [0, 1] (NaN without a depth).

    The product of three fractions the estimate can see: how much of the region's remaining
    depth pixels its support holds (a cluster that is a small minority may be the wrong one),
    how tight the support is against the gap tolerance at its depth (a spread as wide as the
    gap that separates objects is a blend), and how much of the object was not hidden.
    """
    if not isinstance(sup, Support):
        return float("nan")
    left = max(n_pixels * (1.0 - (0.0 if np.isnan(occluded) else occluded)), 1.0)
    share = min(sup.n_points / left, 1.0)
    tol = max(p.gap_abs_m, p.gap_rel * sup.depth_m)
    tight = 1.0 / (1.0 + (sup.spread_m / tol) ** 2) if np.isfinite(sup.spread_m) else 0.0
    shown = 1.0 - (0.0 if np.isnan(occluded) else occluded)
    return float(np.clip(share * tight * shown, 0.0, 1.0))
