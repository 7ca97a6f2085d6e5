"""The noise-free renders: camera (depth, ids, shaded RGB) and LiDAR (ranges, reflectivity).

Both are computed once per :class:`~wastedepth.simulate.Simulator` by casting rays against the
:class:`~wastedepth.simulate.build.World` in the level camera frame. Camera rays go through
pixel centres at integer coordinates (the OpenCV convention: pixel ``(u, v)`` sees the ray
``K^-1 [u, v, 1]``, undistorted where the intrinsics carry distortion) and are scaled so that the
ray parameter is the camera-frame Z. Primitives are culled to the image rectangle their
bounding box projects to, so each ray meets only the primitives that can cover it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from wastedepth.calib import CameraIntrinsics
from wastedepth.simulate.build import World
from wastedepth.simulate.raycast import Prim, intersect, local_normals
from wastedepth.simulate.scene import Lighting, Scene
from wastedepth.simulate.textures import MATERIALS, Surface, fbm

GROUND, SKY = -1, -2
MAX_GROUND_RANGE_M = 120.0


def R_level_cam(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) rotation camera -> level frame for a camera pitched down and rolled (degrees)."""
    t, r = np.radians(pitch_deg), np.radians(roll_deg)
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), np.sin(t)], [0.0, -np.sin(t), np.cos(t)]])
    roll = np.array([[np.cos(r), -np.sin(r), 0.0], [np.sin(r), np.cos(r), 0.0], [0.0, 0.0, 1.0]])
    return pitch @ roll


def camera_rays(cam: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) float64 ray directions in the camera frame with z = 1, one per pixel."""
    u, v = np.meshgrid(
        np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64)
    )
    if cam.has_distortion:
        pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        n = cv2.undistortPointsIter(
            pts,
            cam.K,
            cam.dist,
            None,
            None,
            (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10),
        )
        x, y = n[:, 0, 0].reshape(u.shape), n[:, 0, 1].reshape(u.shape)
    else:
        Kinv = np.linalg.inv(cam.K)
        x = Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2]
        y = Kinv[1, 1] * v + Kinv[1, 2]
    return np.stack([x, y, np.ones_like(x)], -1)


def _image_rect(
    p: Prim, R_cl: np.ndarray, cam: CameraIntrinsics
) -> tuple[int, int, int, int] | None:
    """Pixel rectangle (v0, v1, u0, u1) that ``p`` can cover, None if it is behind the camera."""
    pc = p.corners() @ R_cl.T
    if pc[:, 2].max() <= 1e-3:
        return None
    if pc[:, 2].min() <= 0.02 or cam.has_distortion:
        return 0, cam.height, 0, cam.width
    uv = pc[:, :2] / pc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
    uv[:, 0] += pc[:, 1] / pc[:, 2] * cam.K[0, 1]
    u0, v0 = np.floor(uv.min(0)).astype(int) - 2
    u1, v1 = np.ceil(uv.max(0)).astype(int) + 3
    u0, u1 = max(u0, 0), min(u1, cam.width)
    v0, v1 = max(v0, 0), min(v1, cam.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


@dataclass
class CameraRender:
    """Noise-free camera render. ``depth_m`` (H, W) float32 camera Z (0 = sky), ``prim`` (H, W)
    int32 primitive index (``GROUND`` / ``SKY``), ``object_id`` (H, W) int16 (-1 = none),
    ``solo_pixels`` (n_objects,) pixels each object covers ignoring occluders, ``rgb`` (H, W, 3)
    float32 0-255, ``albedo`` (H, W, 3), ``normal`` (H, W, 3) level frame, ``spec`` (H, W)
    specular highlight, ``material`` (H, W) uint8 index into ``names``."""

    depth_m: np.ndarray
    prim: np.ndarray
    object_id: np.ndarray
    solo_pixels: np.ndarray
    rgb: np.ndarray
    albedo: np.ndarray
    normal: np.ndarray
    spec: np.ndarray
    material: np.ndarray
    names: tuple[str, ...]


def sun_direction(light: Lighting) -> np.ndarray:
    """(3,) unit vector towards the sun, level frame."""
    e, a = np.radians(light.sun_elevation_deg), np.radians(light.sun_azimuth_deg)
    return np.array([np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)])


def sky_color(dirs: np.ndarray, light: Lighting, seed: int) -> np.ndarray:
    """(N, 3) sky radiance (display RGB 0-1) for unit level-frame directions (N, 3)."""
    up = np.clip(-dirs[:, 1], 0.0, 1.0)
    if light.sky == "overcast":
        hor, zen = np.array([0.80, 0.81, 0.82]), np.array([0.70, 0.71, 0.74])
    elif light.sky == "hazy":
        hor, zen = np.array([0.88, 0.88, 0.86]), np.array([0.62, 0.70, 0.82])
    else:
        hor, zen = np.array([0.82, 0.87, 0.93]), np.array([0.33, 0.53, 0.86])
    w = np.sqrt(up)[:, None]
    col = hor * (1 - w) + zen * w
    k = np.maximum(up, 0.03)
    cx, cz = dirs[:, 0] / k, dirs[:, 2] / k
    cloud = np.clip(
        fbm(cx, cz, seed + 77, 0.6, 4) * 2.5 + (0.1 if light.sky == "overcast" else -0.15), 0, 1
    )
    cloud = cloud * np.clip(up * 8, 0, 1)
    return (col * (1 - cloud[:, None]) + np.array([0.96, 0.96, 0.97]) * cloud[:, None]).astype(
        np.float32
    )


def render_camera(
    world: World, scene: Scene, cam: CameraIntrinsics, R_lc: np.ndarray
) -> CameraRender:
    """Cast one ray per pixel; shade with the sun (and shadows), sky ambient and highlights."""
    H, W = cam.height, cam.width
    dirs = camera_rays(cam) @ R_lc.T  # level frame, t = camera Z
    flat = dirs.reshape(-1, 3)
    zbuf, pid, solo = _cast(world, cam, dirs, R_lc)
    owners = np.array([p.owner for p in world.prims] + [-1, -1], np.int16)
    object_id = owners[pid]  # GROUND/SKY index the trailing -1 entries
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)

    names = tuple(MATERIALS)
    pidf = pid.ravel()
    pts = flat * np.where(np.isfinite(zbuf.ravel()), zbuf.ravel(), 0.0)[:, None]
    rng_m = np.linalg.norm(pts, axis=1)
    unit = flat / np.linalg.norm(flat, axis=1)[:, None]
    albedo, normal, material = _surfaces(world, scene, cam, pidf, pts, rng_m, unit, names)
    rgb, spec = _shade(world, scene, pts, rng_m, unit, normal, albedo, material, names, pidf, H, W)
    return CameraRender(
        depth,
        pid,
        object_id.astype(np.int16),
        solo,
        rgb,
        albedo.reshape(H, W, 3),
        normal.reshape(H, W, 3).astype(np.float32),
        spec.reshape(H, W),
        material.reshape(H, W),
        names,
    )


def _cast(
    world: World, cam: CameraIntrinsics, dirs: np.ndarray, R_lc: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest hit of every pixel's ray (``dirs`` (H, W, 3), level frame, t = camera Z).

    Returns: zbuf (H, W) the hit's camera Z (inf: sky), pid (H, W) int32 the primitive hit
    (``GROUND``, ``SKY`` or an index of ``world.prims``), solo (N_objects,) the pixels each
    object would cover with nothing in front of it.
    """
    H, W = cam.height, cam.width
    flat = dirs.reshape(-1, 3)
    o = np.zeros(3)
    h = world.height_m
    with np.errstate(divide="ignore"):
        tg = np.where(flat[:, 1] > 1e-9, h / flat[:, 1], np.inf)
    rng_scale = np.linalg.norm(flat, axis=1)
    tg[tg * rng_scale > MAX_GROUND_RANGE_M] = np.inf
    zbuf = tg.reshape(H, W).copy()
    pid = np.where(np.isfinite(zbuf), GROUND, SKY).astype(np.int32)
    n_obj = len(world.objects)
    solo = np.zeros(n_obj, np.int64)
    solo_masks = [np.zeros((H, W), bool) for _ in range(n_obj)]
    R_cl = R_lc.T
    for k, p in enumerate(world.prims):
        rect = _image_rect(p, R_cl, cam)
        if rect is None:
            continue
        v0, v1, u0, u1 = rect
        t = intersect(p, o, dirs[v0:v1, u0:u1].reshape(-1, 3)).reshape(v1 - v0, u1 - u0)
        if p.owner >= 0:
            solo_masks[p.owner][v0:v1, u0:u1] |= np.isfinite(t)
        zb = zbuf[v0:v1, u0:u1]
        win = t < zb
        zb[win] = t[win]
        pid[v0:v1, u0:u1][win] = k
    for i in range(n_obj):
        solo[i] = int(solo_masks[i].sum())
    return zbuf, pid, solo


def _surfaces(
    world: World,
    scene: Scene,
    cam: CameraIntrinsics,
    pidf: np.ndarray,
    pts: np.ndarray,
    rng_m: np.ndarray,
    unit: np.ndarray,
    names: tuple[str, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Albedo (P, 3) float32, world normal (P, 3) and material index (P,) uint8 of every pixel
    from the primitive it hit (``pidf``, flat) and its point ``pts`` (level frame); sky is 0."""
    mat_index = {n: i for i, n in enumerate(names)}
    albedo = np.zeros((len(pidf), 3), np.float32)
    normal = np.zeros((len(pidf), 3), np.float64)
    material = np.zeros(len(pidf), np.uint8)
    order = np.argsort(pidf, kind="stable")
    keys, starts = np.unique(pidf[order], return_index=True)
    ends = np.append(starts[1:], len(order))
    for key, s0, s1 in zip(keys.tolist(), starts.tolist(), ends.tolist(), strict=True):
        idx = order[s0:s1]
        if key == SKY:
            continue
        wp = pts[idx]
        if key == GROUND:
            mname, params, seed = world.ground, world.ground_params, scene.seed * 31 + 5
            lp, nl = wp, np.tile([0.0, -1.0, 0.0], (len(idx), 1))
            nw = nl
        else:
            p = world.prims[key]
            mname, params, seed = p.material, p.params, scene.seed * 31 + 101 * key
            lp = (wp - p.c) @ p.R
            nl = local_normals(p, lp)
            nw = nl @ p.R.T
        cosi = np.abs((nw * unit[idx]).sum(1))
        fp = rng_m[idx] / cam.fx / np.maximum(cosi, 0.2)
        surf = Surface(wp, lp, nl, fp.astype(np.float32), params, seed)
        albedo[idx] = np.clip(MATERIALS[mname].albedo(surf), 0.0, 1.0)
        normal[idx] = nw
        material[idx] = mat_index[mname]
    return albedo, normal, material


def _shadow(
    world: World, pts: np.ndarray, normal: np.ndarray, lit: np.ndarray, L: np.ndarray
) -> np.ndarray:
    """(N,) 1 where the sun is blocked by a primitive, 0 elsewhere (tested where ``lit``).

    Points are projected along ``L`` onto a plane and sorted by one coordinate there, so each
    primitive tests only the points inside the shadow cylinder its bounding sphere sweeps.
    """
    sh = np.zeros(len(pts), np.float32)
    idx = np.nonzero(lit)[0]
    if len(idx) == 0:
        return sh
    e1 = np.cross(L, [0.0, 0.0, 1.0] if abs(L[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(L, e1)
    P = pts[idx] + normal[idx] * 2e-4
    a, b, s_ = P @ e1, P @ e2, P @ L
    order = np.argsort(a, kind="stable")
    a_sorted, b_sorted, s_sorted = a[order], b[order], s_[order]  # each strip is then a slice
    for p in world.prims:
        rad = p.radius
        ca, cb, cs = p.c @ e1, p.c @ e2, p.c @ L
        i0, i1 = np.searchsorted(a_sorted, [ca - rad, ca + rad])
        if i0 >= i1:
            continue
        da, db = a_sorted[i0:i1] - ca, b_sorted[i0:i1] - cb
        near = (da**2 + db**2 < rad * rad) & (cs - s_sorted[i0:i1] > -rad)
        cand = order[i0:i1][near]
        if len(cand) == 0:
            continue
        t = intersect(p, P[cand], L)
        sh[idx[cand[np.isfinite(t)]]] = 1.0
    return sh


def _shade(world, scene, pts, rng_m, unit, normal, albedo, material, names, pidf, H, W):
    """(rgb (H, W, 3) float32 0-255, spec (N,)) of the hit points ``pts`` (N, 3) at ranges
    ``rng_m`` (N,) seen along ``unit`` (N, 3), from their normals, albedo and materials."""
    light = scene.lighting
    L = sun_direction(light)
    hit = pidf != SKY
    n_dot_l = normal @ L
    lit = hit & (n_dot_l > 0)
    sh = _shadow(world, pts, normal, lit, L) if light.shadows else np.zeros(len(pts), np.float32)
    soft = 1.2 if light.sky == "clear" else 3.0
    sh = cv2.GaussianBlur(sh.reshape(H, W), (0, 0), soft).ravel()
    sun_scale = {"clear": 1.0, "hazy": 0.75, "overcast": 0.25}[light.sky]
    sun = light.sun_intensity * sun_scale * np.array([1.0, 0.96, 0.88], np.float32)
    amb = (
        light.ambient
        * (1.0 if light.sky == "clear" else 1.6)
        * np.array([0.82, 0.88, 1.0], np.float32)
    )
    ndl = np.clip(n_dot_l, 0, None).astype(np.float32) * (1 - sh)
    up = np.clip(-normal[:, 1], -1, 1).astype(np.float32)
    spec_k = np.array([MATERIALS[n].spec for n in names], np.float32)[material]
    shin = np.array([MATERIALS[n].shininess for n in names], np.float32)[material]
    trans = np.array([MATERIALS[n].translucency for n in names], np.float32)[material]
    metal = np.array([MATERIALS[n].metallic for n in names], np.float32)[material]
    hvec = L[None, :] - unit
    hvec /= np.maximum(np.linalg.norm(hvec, axis=1, keepdims=True), 1e-9)
    ndh = np.clip((normal * hvec).sum(1), 0, 1).astype(np.float32)
    spec = spec_k * ndh**shin * (1 - sh) * (light.sun_intensity * sun_scale)
    shiny = np.nonzero(metal > 0)[0]
    u_s, n_s = unit[shiny], normal[shiny]
    refl = u_s - 2 * (u_s * n_s).sum(1, keepdims=True) * n_s
    refl /= np.maximum(np.linalg.norm(refl, axis=1, keepdims=True), 1e-9)
    env = sky_color(refl, light, scene.seed)
    col = albedo * (amb[None] * (0.7 + 0.3 * up)[:, None] + sun[None] * ndl[:, None])
    col += albedo * trans[:, None] * (0.5 * sun[None] + 0.3 * amb[None])
    col[shiny] += metal[shiny, None] * 0.35 * env * (0.5 + 0.5 * albedo[shiny])
    col += spec[:, None] * np.array([1.0, 0.98, 0.95], np.float32)
    haze = (1 - np.exp(-rng_m / (250.0 if light.sky == "clear" else 90.0))).astype(np.float32)
    horizon = sky_color(np.array([[0.0, -0.01, 1.0]]), light, scene.seed)[0]
    col = col * (1 - haze[:, None]) + horizon * haze[:, None]
    sky = ~hit
    col[sky] = sky_color(unit[sky], light, scene.seed)
    col = col * light.exposure
    col = col / (1 + 0.25 * np.maximum(col - 0.8, 0))  # soft shoulder before clipping
    rgb = np.clip(col, 0, 1).reshape(H, W, 3).astype(np.float32) * 255.0
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.6)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    rgb *= (1 - 0.12 * r2)[..., None]
    return rgb, spec


@dataclass
class LidarRender:
    """Noise-free LiDAR returns in firing order (azimuth-major, laser id minor), hits only.

    ``dirs`` (N, 3) unit directions in the LiDAR frame, ``range_m`` (N,), ``ring`` (N,) uint16,
    ``az_index`` (N,) firing index in the revolution, ``reflectivity`` (N,) float32 0-255."""

    dirs: np.ndarray
    range_m: np.ndarray
    ring: np.ndarray
    az_index: np.ndarray
    reflectivity: np.ndarray
    n_rays: int


def render_lidar(
    world: World,
    elevations_deg,
    azimuth_step_deg: float,
    min_range_m: float,
    max_range_m: float,
    T_level_lidar: np.ndarray,
) -> LidarRender:
    """Cast the full revolution: rays start behind the sensor (azimuth 180 deg) and sweep clockwise
    seen from above, as a Velodyne does; every laser fires once per azimuth step."""
    el = np.radians(np.asarray(elevations_deg, np.float64))
    n_az = int(round(360.0 / azimuth_step_deg))
    phi = np.pi - np.arange(n_az) * np.radians(azimuth_step_deg)
    ce = np.cos(el)[None, :]
    d = np.stack(
        [
            ce * np.cos(phi)[:, None],
            ce * np.sin(phi)[:, None],
            np.broadcast_to(np.sin(el)[None, :], (n_az, len(el))),
        ],
        -1,
    ).reshape(-1, 3)
    ring = np.tile(np.arange(len(el), dtype=np.uint16), n_az)
    az = np.repeat(np.arange(n_az, dtype=np.int32), len(el))
    R, o = T_level_lidar[:3, :3], T_level_lidar[:3, 3]
    dl = d @ R.T
    with np.errstate(divide="ignore"):
        t = np.where(dl[:, 1] > 1e-9, (world.height_m - o[1]) / dl[:, 1], np.inf)
    which = np.full(len(d), -1, np.int32)
    for k, p in enumerate(world.prims):
        v = p.c - o
        s = dl @ v
        d2 = v @ v - s * s
        rad = p.radius
        cand = np.nonzero((s > -rad) & (d2 < rad * rad))[0]
        if len(cand) == 0:
            continue
        tk = intersect(p, o, dl[cand])
        better = tk < t[cand]
        t[cand[better]] = tk[better]
        which[cand[better]] = k
    keep = np.isfinite(t) & (t >= min_range_m) & (t <= max_range_m)
    refl = np.full(len(d), MATERIALS[world.ground].reflectivity, np.float32)
    pts = o + dl * np.where(np.isfinite(t), t, 0.0)[:, None]
    normals = np.tile([0.0, -1.0, 0.0], (len(d), 1))
    for k in np.unique(which[keep & (which >= 0)]).tolist():
        p = world.prims[k]
        sel = np.nonzero(keep & (which == k))[0]
        lp = (pts[sel] - p.c) @ p.R
        normals[sel] = local_normals(p, lp) @ p.R.T
        refl[sel] = MATERIALS[p.material].reflectivity
    cosi = np.abs((normals * dl).sum(1)).astype(np.float32)
    refl = np.clip(refl * (0.35 + 0.65 * cosi), 0, 255).astype(np.float32)
    return LidarRender(d[keep], t[keep], ring[keep], az[keep], refl[keep], len(d))
