"""Pictures of the pipeline: projected depth on the image (paper Fig. 1), the fused depth with its
sensor sources (Fig. 2c), boxes labelled with their depth (Fig. 5), colour bars and legends.

All images are RGB uint8 (H, W, 3) in and out; depths are float32 metres with 0 = no data.
Colours run from warm (near) to cold (far) on OpenCV's TURBO map. Nothing here writes files.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from wastedepth.types import SOURCE_CAMERA, SOURCE_LIDAR, FusedDepth

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_OK = (40, 220, 90)
_BAD = (235, 60, 60)


def turbo_rgb() -> np.ndarray:
    """(256, 3) uint8 RGB, index 0 = near (red) ... 255 = far (blue): the depth colours."""
    ramp = np.arange(255, -1, -1, dtype=np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(ramp, cv2.COLORMAP_TURBO)[:, 0, ::-1].copy()


def depth_range(
    *depths: np.ndarray, default: tuple[float, float] = (0.3, 10.0)
) -> tuple[float, float]:
    """A colour range (metres) covering the 2nd-98th percentile of the non-zero depths given."""
    vals = [d[d > 0] for d in depths if d is not None]
    vals = [v for v in vals if v.size]
    if not vals:
        return default
    v = np.concatenate(vals)
    lo, hi = np.percentile(v, [2, 98])
    lo, hi = float(max(lo, 0.0)), float(hi)
    return (lo, hi) if hi > lo + 1e-3 else (lo, lo + 1.0)


def colorize(depth_m: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) RGB on the near-warm TURBO map; black where there is no data."""
    lut = turbo_rgb()
    t = np.clip((depth_m - vmin) / max(vmax - vmin, 1e-6), 0.0, 1.0)
    rgb = lut[(t * 255).astype(np.uint8)]
    rgb[~(depth_m > 0)] = 0
    return rgb


def splat(depth_m: np.ndarray, radius: int) -> np.ndarray:
    """Grow each sparse depth pixel into a disc, the nearest depth winning where discs overlap."""
    if radius <= 0:
        return depth_m
    inv = np.zeros_like(depth_m, dtype=np.float32)
    np.divide(1.0, depth_m, out=inv, where=depth_m > 0)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    grown = cv2.dilate(inv, k)
    out = np.zeros_like(grown)
    np.divide(1.0, grown, out=out, where=grown > 0)
    return out


def draw_depth_points(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    *,
    vrange: tuple[float, float] | None = None,
    radius: int = 2,
    dim: float = 0.55,
) -> np.ndarray:
    """The image, dimmed, with every non-zero pixel of a sparse depth image drawn as a dot
    coloured by depth (the paper's Fig. 1: LiDAR projections on the image)."""
    vmin, vmax = vrange or depth_range(depth_m)
    dots = splat(depth_m, radius)
    out = (rgb.astype(np.float32) * dim).astype(np.uint8)
    have = dots > 0
    out[have] = colorize(dots, vmin, vmax)[have]
    return out


def draw_sources(
    fused: FusedDepth,
    *,
    vrange: tuple[float, float] | None = None,
    lidar_radius: int = 1,
    legend: bool = True,
) -> np.ndarray:
    """The fused depth image with its sources told apart (the paper's Fig. 2c): camera pixels in
    grey levels (bright = near), LiDAR pixels in colour (warm = near); black = no data."""
    d, s = fused.depth_m, fused.source
    vmin, vmax = vrange or depth_range(d)
    t = np.clip((d - vmin) / max(vmax - vmin, 1e-6), 0.0, 1.0)
    grey = (250 - 190 * t).astype(np.uint8)
    out = np.zeros(d.shape + (3,), np.uint8)
    cam = s == SOURCE_CAMERA
    out[cam] = grey[cam, None]
    lid = np.where(s == SOURCE_LIDAR, d, 0).astype(np.float32)
    dots = splat(lid, lidar_radius)
    have = dots > 0
    out[have] = colorize(dots, vmin, vmax)[have]
    if legend:
        n_cam, n_lid = int(cam.sum()), int((s == SOURCE_LIDAR).sum())
        out = draw_legend(
            out,
            [
                (f"camera  {n_cam} px (grey, bright = near)", (200, 200, 200)),
                (f"LiDAR  {n_lid} px", (255, 120, 40)),
                ("no data", (0, 0, 0)),
            ],
        )
        out = draw_colorbar(out, vmin, vmax)
    return out


def _text_scale(img: np.ndarray) -> tuple[float, int]:
    s = max(0.4, min(img.shape[0], img.shape[1] * 0.75) / 900.0)
    return s, max(1, int(round(2 * s)))


def label_origin(
    placed: list[tuple[int, int, int, int]],
    size: tuple[int, int],
    box: tuple[float, float, float, float],
    shape: tuple[int, ...],
    margin: int = 3,
) -> tuple[int, int]:
    """Bottom-left corner for a ``size`` = (w, h) label of ``box`` that overlaps no label already
    in ``placed`` (its rectangle, grown by ``margin`` px below and right, is appended).

    Tried in order: just above the box, just below it, then stepping further up and down, then
    the same heights shifted right and left by a label's width; always inside the image. Only
    when the image has no free place at all does a label overlap another. The margin covers
    drawers whose box reaches a few pixels past the corner (text descenders).
    """
    H, W = shape[:2]
    w, h = size
    x0 = int(min(max(box[0], 0), max(W - w, 0)))
    above, below = int(box[1]) - 2, int(box[3]) + h + 2
    steps = max(12, H // (h + 2) + 1)
    shifts = [0] + [s * k * (w + margin) for k in range(1, W // max(w, 1) + 1) for s in (1, -1)]
    for dx in shifts:
        x = x0 + dx
        if x < 0 or x + w > W:
            continue
        for k in range(steps):
            for y in (above - k * (h + 2), below + k * (h + 2)):
                if y - h < 0 or y > H - 1:
                    continue
                r = (x, y - h, x + w + margin, y + margin)
                if not any(_overlap(r, p) for p in placed):
                    placed.append(r)
                    return x, y
    y = int(min(max(above, h), H - 1))
    placed.append((x0, y - h, x0 + w + margin, y + margin))
    return x0, y


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    """Whether rectangles (x0, y0, x1, y1) overlap (touching edges do not)."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _label(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    color: tuple[int, int, int],
    placed: list | None = None,
    box=None,
) -> None:
    """Text on a filled box of ``color`` at ``org`` (bottom-left corner), kept inside the image;
    with ``placed`` and ``box``, moved off the labels placed before (see :func:`label_origin`)."""
    scale, th = _text_scale(img)
    (tw, tht), base = cv2.getTextSize(text, _FONT, scale, th)
    if placed is not None and box is not None:
        org = label_origin(placed, (tw + 4, tht + base + 4), box, img.shape)
    x = int(min(max(org[0], 0), max(img.shape[1] - tw - 4, 0)))
    y = int(min(max(org[1], tht + base + 4), img.shape[0] - 1))
    cv2.rectangle(img, (x, y - tht - base - 4), (x + tw + 4, y), color, -1)
    ink = (0, 0, 0) if sum(color) > 380 else (255, 255, 255)
    cv2.putText(img, text, (x + 2, y - base - 1), _FONT, scale, ink, th, cv2.LINE_AA)


def format_depth(depth_m: float, valid: bool, reason: str = "no depth") -> str:
    """``"2.43 m"``, or the reason there is none."""
    return f"{depth_m:.2f} m" if valid and math.isfinite(depth_m) else reason


def draw_boxes(
    rgb: np.ndarray,
    xyxy: np.ndarray,
    labels: list[str] | None = None,
    objects=None,
    *,
    show_region: bool = True,
) -> np.ndarray:
    """Boxes labelled ``"<label> <depth> m"`` (paper Fig. 5); objects without depth get a red
    label saying why. ``objects`` is an :class:`wastedepth.estimate.ObjectDepths` or None; with
    ``show_region`` the shrunk region the depth came from is drawn dashed inside each box."""
    out = np.ascontiguousarray(rgb.copy())
    scale, th = _text_scale(out)
    xyxy = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4)
    tags = []
    for i, b in enumerate(xyxy):
        if not np.isfinite(b).all():
            continue
        ok = objects is None or bool(objects.valid[i])
        color = _OK if ok else _BAD
        p1 = (int(round(b[0])), int(round(b[1])))
        p2 = (int(round(b[2])) - 1, int(round(b[3])) - 1)
        cv2.rectangle(out, p1, p2, color, th + 1, cv2.LINE_AA)
        if objects is not None and show_region:
            _dashed_rect(out, objects.region_xyxy[i], color)
        text = labels[i] if labels else ""
        if objects is not None:
            dep = format_depth(float(objects.depth_m[i]), ok, "no depth")
            text = f"{text} {dep}".strip()
        if text:
            tags.append((text, (p1[0], p1[1] - 2), color, tuple(b)))
    placed: list = []
    for text, org, color, box in tags:  # labels last, so that no box line crosses one
        _label(out, text, org, color, placed, box)
    return out


def _dashed_rect(img: np.ndarray, region, color, dash: int = 6) -> None:
    x0, y0, x1, y1 = (int(v) for v in region)
    if x1 <= x0 or y1 <= y0:
        return
    x1, y1 = x1 - 1, y1 - 1
    for a, b2, fixed, horiz in (
        (x0, x1, y0, True),
        (x0, x1, y1, True),
        (y0, y1, x0, False),
        (y0, y1, x1, False),
    ):
        for s in range(a, b2 + 1, 2 * dash):
            e = min(s + dash, b2)
            p, q = ((s, fixed), (e, fixed)) if horiz else ((fixed, s), (fixed, e))
            cv2.line(img, p, q, color, 1, cv2.LINE_AA)


def draw_colorbar(
    img: np.ndarray, vmin: float, vmax: float, *, title: str = "depth [m]", ticks: int = 5
) -> np.ndarray:
    """A vertical colour bar with ticks, inset at the right edge on a translucent panel."""
    out = img.copy()
    h, w = out.shape[:2]
    scale, th = _text_scale(out)
    scale *= 0.8
    bar_h = int(h * 0.6)
    bar_w = max(8, w // 60)
    (tw, tht), _ = cv2.getTextSize(f"{vmax:.1f}", _FONT, scale, th)
    (ttw, _), _ = cv2.getTextSize(title, _FONT, scale, th)
    panel_w = max(bar_w + tw + 18, ttw + 12)
    x0, y0 = w - panel_w - 6, (h - bar_h) // 2 + tht // 2
    if x0 < 0 or bar_h < 20:
        return out
    pan = out[max(y0 - 2 * tht - 16, 0) : y0 + bar_h + 8, x0 : x0 + panel_w]
    pan[:] = (pan.astype(np.float32) * 0.35).astype(np.uint8)
    lut = turbo_rgb()
    rows = lut[np.linspace(0, 255, bar_h).astype(int)]
    out[y0 : y0 + bar_h, x0 + 6 : x0 + 6 + bar_w] = rows[:, None, :]
    cv2.putText(out, title, (x0 + 4, y0 - tht - 6), _FONT, scale, (255, 255, 255), th, cv2.LINE_AA)
    for k in range(ticks):
        f = k / (ticks - 1)
        y = y0 + int(f * (bar_h - 1))
        val = vmin + f * (vmax - vmin)
        cv2.line(out, (x0 + 6 + bar_w, y), (x0 + 9 + bar_w, y), (255, 255, 255), 1)
        cv2.putText(
            out,
            f"{val:.1f}",
            (x0 + 12 + bar_w, y + tht // 2),
            _FONT,
            scale,
            (255, 255, 255),
            th,
            cv2.LINE_AA,
        )
    return out


def draw_legend(img: np.ndarray, items: list[tuple[str, tuple[int, int, int]]]) -> np.ndarray:
    """A legend of coloured swatches with names, top-left, on a translucent panel."""
    out = img.copy()
    scale, th = _text_scale(out)
    scale *= 0.8
    sizes = [cv2.getTextSize(t, _FONT, scale, th)[0] for t, _ in items]
    lh = max(s[1] for s in sizes) + 10
    pw = max(s[0] for s in sizes) + lh + 16
    ph = lh * len(items) + 8
    if pw >= out.shape[1] or ph >= out.shape[0]:
        return out
    pan = out[4 : 4 + ph, 4 : 4 + pw]
    pan[:] = (pan.astype(np.float32) * 0.35 + 40).astype(np.uint8)
    for k, (text, color) in enumerate(items):
        y = 8 + k * lh
        cv2.rectangle(out, (10, y + 2), (10 + lh - 8, y + lh - 6), color, -1)
        cv2.rectangle(out, (10, y + 2), (10 + lh - 8, y + lh - 6), (255, 255, 255), 1)
        cv2.putText(
            out, text, (10 + lh, y + lh - 8), _FONT, scale, (255, 255, 255), th, cv2.LINE_AA
        )
    return out


def overlay(
    rgb: np.ndarray,
    lidar_depth_m: np.ndarray | None = None,
    xyxy: np.ndarray | None = None,
    labels: list[str] | None = None,
    objects=None,
    *,
    fused: FusedDepth | None = None,
    vrange: tuple[float, float] | None = None,
) -> np.ndarray:
    """The picture ``wastedepth fuse --overlay`` writes, of the image's own size: the image with
    the projected LiDAR depth as coloured dots (or, without LiDAR, the fused depth's camera part
    faintly), each box labelled with its depth, and a colour bar."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb: expected (H, W, 3), got {rgb.shape}")
    vr = vrange or depth_range(
        *(a for a in (lidar_depth_m, None if fused is None else fused.depth_m))
    )
    if lidar_depth_m is not None and np.any(lidar_depth_m > 0):
        out = draw_depth_points(rgb, lidar_depth_m, vrange=vr, radius=max(1, rgb.shape[1] // 640))
    elif fused is not None:
        col = colorize(fused.depth_m, *vr)
        have = (fused.depth_m > 0)[..., None]
        out = np.where(
            have, (0.45 * rgb + 0.55 * col).astype(np.uint8), (rgb * 0.6).astype(np.uint8)
        )
    else:
        out = rgb.copy()
    out = draw_colorbar(out, *vr)  # first, so that no label hides under it
    if xyxy is not None and len(xyxy):
        out = draw_boxes(out, xyxy, labels, objects)
    return out
