"""Procedural materials: seeded value noise, tiles and prints evaluated at surface points.

A material maps surface points to an albedo (display-space RGB in [0, 1]) and carries the
constants the shader and the LiDAR need (specular strength, shininess, translucency,
LiDAR reflectivity in VLP-16 calibrated units, 0-100 diffuse). Textures are functions of the
3D point, so there is no texture image to sample and no seam; the finest octaves fade out
where a pixel covers more than their wavelength (``footprint_m``), which avoids aliasing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    albedo: Callable  # (Surface) -> (N, 3) float32
    spec: float = 0.05
    shininess: float = 20.0
    translucency: float = 0.0
    reflectivity: float = 20.0
    metallic: float = 0.0


@dataclass
class Surface:
    """Surface samples handed to a material: world points ``wp`` (N, 3, level frame), local points
    ``lp`` and local normals ``nl`` of the primitive, pixel ``footprint_m`` (N,), the primitive's
    texture ``params`` and a ``seed``."""

    wp: np.ndarray
    lp: np.ndarray
    nl: np.ndarray
    footprint_m: np.ndarray
    params: dict
    seed: int


def _hash(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    h = ix.astype(np.int64).astype(np.uint32) * np.uint32(0x8DA6B343)
    h ^= iy.astype(np.int64).astype(np.uint32) * np.uint32(0xD8163841)
    h ^= np.uint32((seed * 0x9E3779B1 + 0x632BE5AB) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0x5BD1E995)
    h ^= h >> np.uint32(15)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def cell_hash(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """A uniform [0, 1) value per integer cell (ix, iy)."""
    return _hash(ix, iy, seed)


def value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth lattice value noise in [0, 1] at float coordinates (any equal shapes)."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = _hash(x0, y0, seed), _hash(x0 + 1, y0, seed)
    c, d = _hash(x0, y0 + 1, seed), _hash(x0 + 1, y0 + 1, seed)
    return a + (b - a) * fx + (c - a) * fy + (a - b - c + d) * fx * fy


def fbm(
    x, y, seed: int, freq: float, octaves: int, footprint=None, gain: float = 0.5
) -> np.ndarray:
    """Fractal sum of ``octaves`` of value noise from ``freq`` cycles/m, centred on 0 (+-0.5)."""
    out = np.zeros(np.shape(x), np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        f = freq * 2.0**k
        if footprint is None:
            out += amp * (value_noise(x * f, y * f, seed + 7919 * k) - 0.5)
        else:
            # Where the footprint fades an octave out entirely its noise is not computed: it
            # would add amp * 0 (the same image, at a fraction of the cost for far ground).
            w = np.clip(1.5 - 2.0 * footprint * f, 0.0, 1.0)
            on = w > 0
            if on.all():
                out += amp * ((value_noise(x * f, y * f, seed + 7919 * k) - 0.5) * w)
            elif on.any():
                xs, ys = np.asarray(x)[on], np.asarray(y)[on]
                n = (value_noise(xs * f, ys * f, seed + 7919 * k) - 0.5) * w[on]
                out[on] += amp * n
        total += amp
        amp *= gain
    return out / total


def _rgb(c) -> np.ndarray:
    return np.asarray(c, np.float32).reshape(1, 3)


def _mix(a, b, w) -> np.ndarray:
    w = np.clip(w, 0, 1)[:, None]
    return a * (1 - w) + b * w


def face_uv(s: Surface) -> tuple[np.ndarray, np.ndarray]:
    """2D coordinates (u along, v up) on a face of an upright box (local z up), metres."""
    ax = np.abs(s.nl).argmax(-1)
    u = np.where(ax == 0, s.lp[:, 1], s.lp[:, 0])
    v = np.where(ax == 2, s.lp[:, 1], s.lp[:, 2])
    return u, v


def cyl_uv(s: Surface) -> tuple[np.ndarray, np.ndarray]:
    """Arc length around a cylinder (m, from its radius param) and height along its axis (m)."""
    r = float(s.params.get("r", 0.03))
    return np.arctan2(s.lp[:, 1], s.lp[:, 0]) * r, s.lp[:, 2]


# ----------------------------------------------------------------------------- grounds


def asphalt(s: Surface) -> np.ndarray:
    x, z, fp = s.wp[:, 0], s.wp[:, 2], s.footprint_m
    tone = float(s.params.get("tone", 0.27))
    g = tone + 0.10 * fbm(x, z, s.seed, 0.4, 3) + 0.05 * fbm(x, z, s.seed + 1, 6.0, 2, fp)
    grain = fbm(x, z, s.seed + 2, 90.0, 2, fp)
    g = g + 0.16 * grain + 0.20 * np.clip(grain - 0.22, 0, None) * 4 * np.clip(1.5 - 200 * fp, 0, 1)
    col = np.stack([g, g * 0.99, g * 0.97], -1)
    return col + _rgb(s.params.get("tint", (0.0, 0.0, 0.0)))


def grass(s: Surface) -> np.ndarray:
    x, z, fp = s.wp[:, 0], s.wp[:, 2], s.footprint_m
    base = _rgb(s.params.get("color", (0.20, 0.36, 0.11)))
    dry = _rgb((0.46, 0.42, 0.22))
    col = _mix(
        base, dry, 0.5 + 2.0 * fbm(x, z, s.seed, 0.3, 3) + float(s.params.get("dryness", 0.0))
    )
    blades = fbm(x * 3.0, z, s.seed + 3, 25.0, 3, fp)
    lum = 1.0 + 1.1 * blades + 0.25 * fbm(x, z, s.seed + 4, 2.0, 2, fp)
    return col * lum[:, None]


def pavement(s: Surface) -> np.ndarray:
    x, z, fp = s.wp[:, 0], s.wp[:, 2], s.footprint_m
    tw, th = float(s.params.get("tile_w", 0.30)), float(s.params.get("tile_h", 0.20))
    row = np.floor(z / th)
    xs = x / tw + 0.5 * (row % 2)
    col = np.floor(xs)
    rnd = cell_hash(col, row, s.seed)
    base = _rgb(s.params.get("color", (0.55, 0.53, 0.50)))
    tile = base * (0.82 + 0.3 * rnd)[:, None]
    tile = tile + 0.10 * fbm(x, z, s.seed + 5, 40.0, 2, fp)[:, None]
    gu = np.minimum(xs - col, 1 - (xs - col)) * tw
    gv = np.minimum(z / th - row, 1 - (z / th - row)) * th
    gap = np.minimum(gu, gv)
    grout = np.clip(1.0 - (gap - 0.004) / np.maximum(fp, 0.002), 0, 1)
    return _mix(tile, base * 0.45, grout * np.clip(1.2 - 80 * fp, 0.3, 1))


def voronoi(x: np.ndarray, y: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cellular noise on a unit lattice: distances to the nearest and second-nearest jittered
    feature point (F1, F2) and a [0, 1) value of the nearest feature's cell."""
    cx, cy = np.floor(x), np.floor(y)
    f1 = np.full(np.shape(x), 9.0, np.float32)
    f2 = f1.copy()
    cell = np.zeros(np.shape(x), np.float32)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            gx, gy = cx + dx, cy + dy
            px = gx + _hash(gx, gy, seed)
            py = gy + _hash(gx, gy, seed + 1)
            d = np.hypot(px - x, py - y).astype(np.float32)
            closer = d < f1
            f2 = np.where(closer, f1, np.minimum(f2, d))
            cell = np.where(closer, _hash(gx, gy, seed + 2), cell)
            f1 = np.where(closer, d, f1)
    return f1, f2, cell


def gravel(s: Surface) -> np.ndarray:
    x, z, fp = s.wp[:, 0], s.wp[:, 2], s.footprint_m
    f = 40.0
    f1, f2, cell = voronoi(x * f, z * f, s.seed)
    b = 0.36 + 0.34 * cell
    warm = 0.9 + 0.12 * ((cell * 7.31) % 1.0)
    tone = np.stack([b * warm, b * 0.97, b * (1.9 - warm) * 0.9], -1)
    dome = np.clip(1.15 - 0.9 * f1, 0.5, 1.15)
    gap = np.clip((f2 - f1) / 0.12, 0, 1)
    stone = tone * (dome * (0.45 + 0.55 * gap))[:, None]
    lod = np.clip(1.5 - 1.2 * f * fp, 0, 1)[:, None]
    far = _rgb((0.50, 0.47, 0.42)) * 0.78
    col = stone * lod + far * (1 - lod)
    return col * (1 + 0.25 * fbm(x, z, s.seed + 2, 0.8, 2))[:, None]


def dirt(s: Surface) -> np.ndarray:
    x, z, fp = s.wp[:, 0], s.wp[:, 2], s.footprint_m
    base = _rgb(s.params.get("color", (0.42, 0.32, 0.22)))
    lum = 1 + 0.5 * fbm(x, z, s.seed, 0.7, 3) + 0.35 * fbm(x, z, s.seed + 1, 30.0, 2, fp)
    return base * lum[:, None]


# ----------------------------------------------------------------------------- clutter


def brick(s: Surface) -> np.ndarray:
    u, v = face_uv(s)
    bw, bh = 0.225, 0.075
    row = np.floor(v / bh)
    us = u / bw + 0.5 * (row % 2)
    colx = np.floor(us)
    rnd = cell_hash(colx, row, s.seed)
    base = _rgb(s.params.get("color", (0.55, 0.27, 0.18)))
    b = (
        base
        * (0.75 + 0.45 * rnd)[:, None]
        * (1 + 0.3 * fbm(u, v, s.seed + 1, 30, 2, s.footprint_m))[:, None]
    )
    gap = np.minimum(
        np.minimum(us - colx, 1 - us + colx) * bw, np.minimum(v / bh - row, 1 - v / bh + row) * bh
    )
    mortar = np.clip(1.0 - (gap - 0.005) / np.maximum(s.footprint_m, 0.002), 0, 1)
    return _mix(b, _rgb((0.68, 0.66, 0.6)), mortar)


def concrete(s: Surface) -> np.ndarray:
    u, v = face_uv(s)
    base = _rgb(s.params.get("color", (0.62, 0.61, 0.58)))
    lum = (
        1
        + 0.35 * fbm(u + s.wp[:, 2], v, s.seed, 1.0, 4)
        + 0.25 * fbm(u, v, s.seed + 1, 40, 2, s.footprint_m)
    )
    return base * lum[:, None]


def plaster(s: Surface) -> np.ndarray:
    u, v = face_uv(s)
    base = _rgb(s.params.get("color", (0.85, 0.80, 0.68)))
    lum = 1 + 0.15 * fbm(u, v, s.seed, 0.8, 3) + 0.12 * fbm(u, v, s.seed + 1, 50, 2, s.footprint_m)
    dirt_ = np.clip(0.3 * (-0.6 - s.lp[:, 2] / max(s.params.get("hh", 1.0), 1e-3)), 0, 0.3)
    return base * lum[:, None] * (1 - dirt_)[:, None]


def wood(s: Surface) -> np.ndarray:
    u, v = face_uv(s)
    base = _rgb(s.params.get("color", (0.50, 0.33, 0.18)))
    streak = fbm(u * 0.5, v * 12, s.seed, 8.0, 3, s.footprint_m)
    return base * (1 + 0.6 * streak)[:, None]


def foliage(s: Surface) -> np.ndarray:
    p, fp = s.wp, s.footprint_m
    base = _rgb(s.params.get("color", (0.16, 0.30, 0.10)))
    n1 = fbm(p[:, 0] + 0.7 * p[:, 2], p[:, 1] - 0.3 * p[:, 2], s.seed, 9.0, 3, fp)
    n2 = fbm(p[:, 2] - 0.5 * p[:, 0], p[:, 1], s.seed + 1, 2.0, 2)
    lum = np.clip(1.0 + 1.8 * n1 + 0.6 * n2, 0.25, 2.0)
    return _mix(base, _rgb((0.35, 0.42, 0.14)), 0.5 + 2 * n2) * lum[:, None]


def bark(s: Surface) -> np.ndarray:
    a, z = cyl_uv(s)
    base = _rgb((0.30, 0.22, 0.15))
    return base * (1 + 0.7 * fbm(a * 10, z * 1.5, s.seed, 6.0, 3, s.footprint_m))[:, None]


def paint(s: Surface) -> np.ndarray:
    base = _rgb(s.params.get("color", (0.2, 0.35, 0.25)))
    n = fbm(s.wp[:, 0] + s.wp[:, 2], s.wp[:, 1], s.seed, 3.0, 2, s.footprint_m)
    return base * (1 + 0.12 * n)[:, None]


def rock(s: Surface) -> np.ndarray:
    base = _rgb(s.params.get("color", (0.48, 0.46, 0.43)))
    n = fbm(s.lp[:, 0] + s.lp[:, 2], s.lp[:, 1] - s.lp[:, 2], s.seed, 12.0, 3, s.footprint_m)
    return base * (1 + 0.8 * n)[:, None]


# ----------------------------------------------------------------------------- waste


def _stripes(u, v, seed, fp):
    """Print-like blocks: rectangles of a few cm with random on/off, used for labels and logos."""
    on = cell_hash(np.floor(u / 0.012), np.floor(v / 0.006), seed) > 0.55
    return on.astype(np.float32) * np.clip(1.5 - 60 * fp, 0, 1)


def plastic_body(s: Surface) -> np.ndarray:
    a, z = cyl_uv(s)
    p = s.params
    body = _rgb(p.get("color", (0.7, 0.82, 0.9)))
    lum = 1 + 0.06 * np.sin(z * 2 * np.pi / 0.012)
    col = body * lum[:, None]
    if p.get("label", True):
        lz, lh = float(p.get("label_z", 0.0)), float(p.get("label_h", 0.06))
        inl = np.abs(z - lz) < lh / 2
        lab = _rgb(p.get("label_color", (0.9, 0.2, 0.15)))
        ink = _stripes(a, z, s.seed + 11, s.footprint_m)
        band = np.abs(z - lz) > lh * 0.3
        lab_col = _mix(np.broadcast_to(lab, col.shape), _rgb((0.95, 0.95, 0.95)), 0.8 * ink * ~band)
        col = np.where(inl[:, None], lab_col, col)
    return col


def plain(s: Surface) -> np.ndarray:
    return np.broadcast_to(_rgb(s.params.get("color", (0.9, 0.9, 0.9))), (len(s.wp), 3)).copy()


def carton(s: Surface) -> np.ndarray:
    u, v = face_uv(s)
    p = s.params
    base = _rgb(p.get("color", (0.95, 0.95, 0.92)))
    accent = _rgb(p.get("accent", (0.1, 0.35, 0.8)))
    vv = v / max(float(p.get("hh", 0.1)), 1e-3)  # -1..1 bottom..top on the side faces
    side = (np.abs(s.nl[:, 2]) < 0.5).astype(np.float32)
    band = (np.abs(vv - float(p.get("band_z", 0.1))) < float(p.get("band_w", 0.25))) * side
    wave = 0.5 + 0.5 * np.sin(u * 40 + p.get("phase", 0.0))
    col = _mix(base, accent, band * (0.6 + 0.4 * wave))
    logo = (value_noise(u * 25, v * 25, s.seed + 3) > 0.72).astype(np.float32) * (1 - band)
    col = _mix(
        col, _rgb(p.get("logo", (0.85, 0.1, 0.1))), logo * np.clip(1.5 - 40 * s.footprint_m, 0, 1)
    )
    ink = _stripes(u, v, s.seed + 5, s.footprint_m) * (np.abs(vv - 0.55) < 0.12) * side
    col = _mix(col, _rgb((0.1, 0.1, 0.1)), 0.7 * ink)
    grime = 1 + 0.15 * fbm(u, v, s.seed + 9, 20, 2, s.footprint_m)
    return col * grime[:, None]


def glass_body(s: Surface) -> np.ndarray:
    a, z = cyl_uv(s)
    p = s.params
    body = _rgb(p.get("color", (0.10, 0.32, 0.12)))
    col = body * (1 + 0.1 * fbm(a, z, s.seed, 30, 2, s.footprint_m))[:, None]
    if p.get("label", False):
        lz, lh = float(p.get("label_z", 0.0)), float(p.get("label_h", 0.07))
        inl = (np.abs(z - lz) < lh / 2)[:, None]
        lab = _rgb(p.get("label_color", (0.92, 0.88, 0.75)))
        ink = _stripes(a, z, s.seed + 3, s.footprint_m)[:, None]
        col = np.where(inl, lab * (1 - 0.6 * ink), col)
    return col


def can_body(s: Surface) -> np.ndarray:
    a, z = cyl_uv(s)
    p = s.params
    hh = float(p.get("hh", 0.06))
    body = _rgb(p.get("color", (0.8, 0.1, 0.1)))
    rim = np.abs(z) > hh * 0.82
    wave = np.sin(a * 30 + 8 * z + p.get("phase", 0.0)) > 0.3
    col = _mix(
        np.broadcast_to(body, (len(z), 3)),
        _rgb(p.get("accent", (0.92, 0.92, 0.92))),
        wave * (np.abs(z) < hh * 0.3) * 0.9,
    )
    col = np.where(rim[:, None], _rgb((0.72, 0.72, 0.74)), col)
    return col


MATERIALS: dict[str, Material] = {
    "asphalt": Material(asphalt, spec=0.02, reflectivity=8.0),
    "grass": Material(grass, spec=0.01, reflectivity=30.0),
    "pavement": Material(pavement, spec=0.03, reflectivity=25.0),
    "gravel": Material(gravel, spec=0.02, reflectivity=22.0),
    "dirt": Material(dirt, spec=0.01, reflectivity=18.0),
    "brick": Material(brick, reflectivity=28.0),
    "concrete": Material(concrete, reflectivity=35.0),
    "plaster": Material(plaster, reflectivity=45.0),
    "wood": Material(wood, spec=0.04, reflectivity=30.0),
    "foliage": Material(foliage, spec=0.02, reflectivity=25.0),
    "bark": Material(bark, reflectivity=20.0),
    "paint": Material(paint, spec=0.25, shininess=30.0, reflectivity=40.0),
    "metal_pole": Material(paint, spec=0.5, shininess=40.0, reflectivity=60.0, metallic=0.3),
    "rock": Material(rock, spec=0.03, reflectivity=25.0),
    "plastic": Material(
        plastic_body, spec=0.6, shininess=60.0, translucency=0.35, reflectivity=35.0
    ),
    "cap": Material(plain, spec=0.3, shininess=30.0, reflectivity=40.0),
    "carton": Material(carton, spec=0.12, shininess=15.0, reflectivity=60.0),
    "glass": Material(glass_body, spec=0.9, shininess=120.0, translucency=0.15, reflectivity=15.0),
    "can": Material(can_body, spec=0.9, shininess=50.0, reflectivity=90.0, metallic=0.6),
    "can_end": Material(plain, spec=0.9, shininess=50.0, reflectivity=90.0, metallic=0.6),
}
