"""What the fusion service publishes and serves, without Zenoh: ObjectDepths messages built
from the pipeline's estimates, and the query endpoint's parameters and answers.

The query endpoint (``wastedepth/<robot>/query/objects``, see ``schemas/README.md``) serves the
latest ObjectDepths; ``method`` and ``shrink`` are recomputed on the stored fused depth of that
frame, ``min_score``, ``max_age`` (s) and ``track_id`` filter, ``format=json`` switches the
encoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from wastedepth.schemas.codec import encode, encode_json
from wastedepth.schemas.convert import msg_to_detections
from wastedepth.schemas.messages import Latencies, ObjectDepth, ObjectDepthsMsg, TrackState
from wastedepth.services.fusion_state import BOX_IMAGES, cap_boxes

from wastedepth.errors import InputError, QueryRefused

QUERY_PARAMETERS = ("method", "shrink", "min_score", "max_age", "track_id", "format")
# The parameters that filter the objects of the latest message.
FILTERS = frozenset({"min_score", "max_age", "track_id"})
# At most this many characters of a sent key or value appear in an error text.
QUOTE = 80
# The longest value any parameter takes (a method name, a number, a format).
MAX_VALUE = 64
# Numeric parameters: (lowest, highest, whether the highest is allowed).
RANGES = {"shrink": (0.0, 1.0, False), "min_score": (0.0, 1.0, True), "max_age": (0.0, 1e9, True)}


def quote(text: str, limit: int = QUOTE) -> str:
    """``repr(text)``, cut to ``limit`` characters (ending in ``...``) when longer."""
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 3] + "..."


@dataclass(eq=False)
class Latest:
    """What the query endpoint serves: the last published message, its inputs and encodings."""

    msg: ObjectDepthsMsg
    fused: object  # FusedDepth
    dets: object  # types.Detections
    published_mono: float
    payload: dict[str, bytes] = field(default_factory=dict)
    # Names this latest between fusion and its query process (0: not handed over).
    token: int = 0

    def encoded(self, fmt: str) -> bytes:
        p = self.payload.get(fmt)
        if p is None:
            p = self.payload[fmt] = encode_json(self.msg) if fmt == "json" else encode(self.msg)
        return p


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _vec(v) -> tuple | None:
    t = tuple(float(x) for x in v)
    return t if all(map(math.isfinite, t)) else None


def track_states(tf) -> list[tuple[int, TrackState]]:
    """(track_id, TrackState) per detection of a tracker's ``TrackFrame`` (NaN -> None)."""
    ref = "world" if tf.world else "camera"
    # Plain Python numbers first: one tolist() per array, not a numpy scalar per field.
    depth, dsd, sig = tf.depth_m.tolist(), tf.depth_sigma_m.tolist(), tf.sigma_m.tolist()
    cam, xref = tf.xyz_cam.tolist(), tf.xyz_ref.tolist()
    ids, seen = tf.track_id.tolist(), tf.frames_seen.tolist()
    first, last = tf.first_ns.tolist(), tf.last_ns.tolist()
    return [
        (
            ids[i],
            TrackState(
                depth_m=_num(depth[i]),
                depth_sigma_m=_num(dsd[i]),
                xyz_m=_vec(cam[i]),
                ref_xyz_m=_vec(xref[i]),
                ref_frame=ref,
                sigma_m=_num(sig[i]),
                frames_seen=seen[i],
                first_seen_ns=first[i],
                last_seen_ns=last[i],
            ),
        )
        for i in range(len(ids))
    ]


def objects_from_estimate(
    est, dets, stale: bool = False, ids=None, tracks=None
) -> list[ObjectDepth]:
    """One ObjectDepth per detection from the pipeline's ObjectDepths (NaN -> None); ``ids``
    (one per detection) the indices of ``dets`` in their message, when fusion kept only some
    (default: 0..N-1); ``tracks`` one (track_id, TrackState) per detection (None: untracked)."""
    labels = dets.labels
    ids = range(len(dets)) if ids is None else [int(k) for k in ids]
    valid = np.asarray(est.valid)
    out = []
    for i in range(len(dets)):
        track_id, track = (None, None) if tracks is None else tracks[i]
        ok = bool(valid[i])
        xyz = est.xyz_m[i]
        out.append(
            ObjectDepth(
                id=ids[i],
                class_id=int(dets.class_id[i]),
                class_name=labels[i],
                score=round(float(dets.score[i]), 4),
                box=tuple(float(v) for v in dets.xyxy[i]),
                depth_m=_num(est.depth_m[i]) if ok else None,
                xyz_m=tuple(float(v) for v in xyz) if ok and np.all(np.isfinite(xyz)) else None,
                method=est.method,
                n_points=int(est.n_points[i]),
                spread_m=_num(est.spread_m[i]),
                frac_camera=_num(est.frac_camera[i]) or 0.0,
                frac_lidar=_num(est.frac_lidar[i]) or 0.0,
                occluded=_num(est.occluded[i]) if ok else None,
                confidence=_num(est.confidence[i]) if ok else None,
                track_id=track_id,
                track=track,
                stale=stale,
            )
        )
    return out


def estimate_detections(pipe, fused, det, *, max_boxes: int, method: str, shrink: float):
    """``(est, dets, ids)``: the depths of the wire Detections ``det`` on the fused depth
    ``fused`` by ``pipe`` (a DepthPipeline), of its ``max_boxes`` best-scored boxes at most,
    of :data:`fusion_state.BOX_IMAGES` images' pixels at most (:func:`fusion_state.cap_boxes`,
    so that a message of any box count costs a bounded time); ``dets`` the arrays of those
    boxes, ``ids`` (K,) their indices in ``det``."""
    dets = msg_to_detections(det)
    max_pixels = BOX_IMAGES * det.image_width * det.image_height
    ids = cap_boxes(dets.xyxy, dets.score, max_boxes, max_pixels)
    if len(ids) < len(dets):
        dets = dets[ids]
    est = pipe.estimate(fused, dets, masks=dets.masks, method=method, shrink=shrink)
    return est, dets, ids


def objects_message(
    robot: str,
    det,
    entry,
    est,
    dets,
    *,
    camera_depth: bool,
    scan,
    times: tuple,
    now_ns: int,
    ids=None,
    tracks=None,
) -> ObjectDepthsMsg:
    """The ObjectDepths of detections ``det`` (wire) / ``dets`` (arrays) fused with their frame
    ``entry`` and ``scan`` ((seq, scan) or None), estimated as ``est``; ``times`` is (received
    ns, fusion ms, estimation ms) and ``now_ns`` the publication time; ``ids``: the indices in
    ``det`` of the boxes of ``dets`` (None: all of them); ``tracks`` as for
    :func:`objects_from_estimate`."""
    recv_ns, fusion_ms, estimate_ms = times
    return ObjectDepthsMsg(
        robot=robot,
        frame_id=entry.frame_id,
        seq=entry.seq,
        stamp_ns=entry.stamp_ns,
        detector_id=det.detector_id,
        model_id=det.model_id,
        method=est.method,
        shrink=float(est.shrink),
        objects=objects_from_estimate(est, dets, ids=ids, tracks=tracks),
        camera_depth=camera_depth,
        lidar=scan is not None,
        lidar_seq=None if scan is None else scan[0],
        lidar_offset_ms=None if scan is None else (scan[1].stamp_ns - entry.stamp_ns) / 1e6,
        latency=Latencies(
            inference_ms=det.inference_ms,
            detection_ms=(recv_ns - entry.stamp_ns) / 1e6,
            fusion_ms=fusion_ms,
            estimate_ms=estimate_ms,
            total_ms=(now_ns - entry.stamp_ns) / 1e6,
        ),
        published_ns=now_ns,
    )


def stale_copy(msg: ObjectDepthsMsg, now_ns: int) -> ObjectDepthsMsg:
    """``msg`` republished as the last known objects: ``stale`` set on it and every object."""
    objs = [o.model_copy(update={"stale": True}) for o in msg.objects]
    return msg.model_copy(update={"stale": True, "objects": objs, "published_ns": now_ns})


def parse_query_params(req_params: dict[str, str]) -> dict:
    """The query's parameters, parsed; the one check of them (fusion's queryable and its
    query process alike), before anything is computed: QueryRefused (-> reply error, counted by
    reason: ``unknown_parameter`` or ``bad_parameter``) naming the
    first that is unknown, longer than :data:`MAX_VALUE`, not a finite number or out of its
    range (``shrink`` in [0, 1), ``min_score`` in [0, 1], ``max_age`` >= 0 s), an unknown method
    or format. The error quotes at most :data:`QUOTE` characters of what was sent (an error text
    echoing 10 kB of a selector helps nobody)."""
    from wastedepth.estimate import canonical_method

    out: dict = {}
    for k, v in req_params.items():
        if k not in QUERY_PARAMETERS:
            raise QueryRefused(
                "unknown_parameter",
                f"unknown query parameter {quote(k)} (known: {', '.join(QUERY_PARAMETERS)})",
            )
        if len(v) > MAX_VALUE:
            raise QueryRefused(
                "bad_parameter",
                f"query parameter {k}={quote(v)}: longer than {MAX_VALUE} characters",
            )
        try:
            if k in RANGES:
                out[k] = _number(v, *RANGES[k])
            elif k == "track_id":
                out[k] = _track_id(v)
            elif k == "method":
                out[k] = canonical_method(v)
            elif v in ("json", "msgpack"):  # format
                out[k] = v
            else:
                raise ValueError("expected json or msgpack")
        except ValueError as e:
            raise QueryRefused("bad_parameter", f"query parameter {k}={quote(v)}: {e}") from None
    return out


def _track_id(text: str) -> int:
    """``text`` as a track id: a decimal integer >= 1."""
    if not text.isdigit() or int(text) < 1:
        raise ValueError("expected a track id, an integer >= 1")
    return int(text)


def _number(text: str, lo: float, hi: float, hi_ok: bool) -> float:
    """``text`` as a finite float in ``[lo, hi]`` (``[lo, hi)`` unless ``hi_ok``)."""
    try:
        x = float(text)
    except ValueError:
        raise ValueError("not a number") from None
    if not math.isfinite(x):
        raise ValueError("must be a finite number")
    if x < lo or x > hi or (x == hi and not hi_ok):
        raise ValueError(f"must be in [{lo:g}, {hi:g}{']' if hi_ok else ')'}")
    return x


def needs_recompute(msg, p: dict) -> bool:
    """Whether parsed parameters ``p`` ask ``msg`` (the latest ObjectDepths) for another method
    or shrink, which costs an estimation; filters and formats cost an encoding only. The one
    decision of the query endpoint (cache, coalescing) and of :func:`query_answer`."""
    return p.get("method", msg.method) != msg.method or p.get("shrink", msg.shrink) != msg.shrink


def query_answer(latest: Latest, p: dict, pipe, now_ns: int) -> tuple[bytes, str]:
    """(payload, encoding) answering parsed parameters ``p`` from ``latest``; ``pipe`` (the
    current DepthPipeline) recomputes another method or shrink."""
    fmt = p.get("format", "msgpack")
    enc = "application/json" if fmt == "json" else "application/msgpack"
    msg = latest.msg
    method = p.get("method", msg.method)
    shrink = p.get("shrink", msg.shrink)
    recompute = needs_recompute(msg, p)
    if not recompute and not FILTERS.intersection(p):
        return latest.encoded(fmt), enc
    if recompute:
        if pipe is None:
            raise InputError("no calibration: cannot recompute the depths")
        est = pipe.estimate(
            latest.fused, latest.dets, masks=latest.dets.masks, method=method, shrink=shrink
        )
        msg = msg.model_copy(
            update={
                "method": est.method,
                "shrink": float(shrink),
                "objects": objects_from_estimate(
                    est,
                    latest.dets,
                    stale=msg.stale,
                    ids=[o.id for o in msg.objects],
                    tracks=[(o.track_id, o.track) for o in msg.objects],
                ),
            }
        )
    objs = msg.objects
    if "min_score" in p:
        objs = [o for o in objs if o.score >= p["min_score"]]
    if "track_id" in p:
        objs = [o for o in objs if o.track_id == p["track_id"]]
    if "max_age" in p and (now_ns - msg.stamp_ns) / 1e9 > p["max_age"]:
        objs = []
    msg = msg.model_copy(update={"objects": objs})
    return (encode_json(msg) if fmt == "json" else encode(msg)), enc
