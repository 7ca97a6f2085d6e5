"""LiDAR points onto the camera image (paper eq. 1-2), with lens distortion and a z-buffer.

``[u, v, e]^T = K [R | t] [X, Y, Z, 1]^T`` and ``(u_l, v_l) = (u / e, v / e)``: eq. 2 then eq. 1,
with ``T_cam_lidar = [R | t]``. ``e`` is the camera-frame depth Z (metres along the optical
axis), which is what the depth image stores.

Pixel convention: OpenCV's, pixel centres at integer coordinates, so a point at ``(u, v)``
lands in pixel ``(col, row) = (floor(u + 0.5), floor(v + 0.5))``; it is inside the image when
``0 <= col < width`` and ``0 <= row < height``. Where several points land in one pixel the
z-buffer keeps the nearest (smallest Z), so background never shows through an object (the
paper and the authors' node omit this).

Non-finite points (NaN/inf) are never projected: they fail the depth test. Empty input gives
an all-zero depth image. Cleaning and counting NaN points is :func:`wastedepth.io.clean_scan`.
"""

from __future__ import annotations

import numpy as np

from wastedepth.calib import Calibration, CameraIntrinsics
from wastedepth.errors import InputError


def _points(xyz, name: str = "xyz", dtype=np.float64) -> np.ndarray:
    a = np.asarray(xyz)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {a.shape}")
    return a.astype(dtype, copy=False)


def finite_rows(xyz: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of (N, 3) points whose three coordinates are all finite.

    The columns are and-ed directly: ``np.isfinite(xyz).all(axis=1)`` reduces along a
    3-long axis, which numpy does several times slower (0.39 against 0.06 ms per VLP-16 scan).

    >>> finite_rows(np.array([[0.0, 1, 2], [np.nan, 1, 2]])).tolist()
    [True, False]
    """
    f = np.isfinite(xyz)
    return f[:, 0] & f[:, 1] & f[:, 2]


def transform_points(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(N, 3) points ``xyz`` mapped by the (4, 4) rigid transform ``T`` (same dtype as xyz)."""
    xyz = _points(xyz, dtype=np.result_type(np.asarray(xyz).dtype, np.float32))
    T = np.asarray(T, dtype=xyz.dtype)
    return xyz @ T[:3, :3].T + T[:3, 3]


def distort_normalized(
    x: np.ndarray, y: np.ndarray, dist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply OpenCV's lens model to normalized coordinates ``x = X/Z``, ``y = Y/Z`` (same shape).

    ``dist`` = (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]), the
    rational radial, tangential, thin-prism and tilted-sensor terms exactly as
    ``cv2.projectPoints``. Returns the distorted normalized coordinates (dtype of ``x``).
    """
    d = np.zeros(14)
    d[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = d
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if k4 or k5 or k6:
        radial = radial / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2 + s3 * r2 + s4 * r4
    if tx or ty:
        ctx, stx, cty, sty = np.cos(tx), np.sin(tx), np.cos(ty), np.sin(ty)
        rot_x = np.array([[1, 0, 0], [0, ctx, stx], [0, -stx, ctx]])
        rot_y = np.array([[cty, 0, -sty], [0, 1, 0], [sty, 0, cty]])
        rxy = rot_y @ rot_x
        proj_z = np.array([[rxy[2, 2], 0, -rxy[0, 2]], [0, rxy[2, 2], -rxy[1, 2]], [0, 0, 1]])
        m = proj_z @ rxy
        w = m[2, 0] * xd + m[2, 1] * yd + m[2, 2]
        xd, yd = (
            (m[0, 0] * xd + m[0, 1] * yd + m[0, 2]) / w,
            (m[1, 0] * xd + m[1, 1] * yd + m[1, 2]) / w,
        )
    return xd.astype(x.dtype, copy=False), yd.astype(x.dtype, copy=False)


def project_points(xyz: np.ndarray, calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Project LiDAR-frame points to pixel coordinates (eq. 1-2, plus lens distortion).

    Args:
        xyz: (N, 3) points in the LiDAR frame, metres.
        calib: camera intrinsics (distortion applied when present) and ``T_cam_lidar``.

    Returns:
        uv: (N, 2) float64 sub-pixel coordinates (u right, v down); NaN where Z <= 0.
        z: (N,) float64 camera-frame depth, metres (negative behind the camera).

    >>> import numpy as np
    >>> from wastedepth.calib import Calibration, CameraIntrinsics
    >>> cam = CameraIntrinsics(K=[[500, 0, 320], [0, 500, 240], [0, 0, 1]], width=640, height=480)
    >>> uv, z = project_points(np.array([[0.1, 0.2, 2.0]]), Calibration(cam, np.eye(4)))
    >>> uv.tolist(), z.tolist()
    ([[345.0, 290.0]], [2.0])
    """
    p = transform_points(calib.T_cam_lidar, _points(xyz))
    z = p[:, 2].copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(z > 0, 1.0 / z, np.nan)
    x, y = p[:, 0] * inv, p[:, 1] * inv
    cam = calib.camera
    if cam.has_distortion:
        x, y = distort_normalized(x, y, cam.dist)
    K = cam.K
    uv = np.empty((len(p), 2))
    uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    uv[:, 1] = K[1, 1] * y + K[1, 2]
    return uv, z


def unproject(
    uv: np.ndarray, z: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None
) -> np.ndarray:
    """Camera-frame points (N, 3) from pixel coordinates ``uv`` (N, 2) and depths ``z`` (N,).

    The inverse of :func:`project_points` in the camera frame. With ``dist`` the pixels are
    first undistorted (``cv2.undistortPoints``, 50 fixed-point iterations: accurate to
    about 1e-9 inside the image for moderate distortion).
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    if len(z) != len(uv):
        raise InputError(f"z: expected shape ({len(uv)},), got {z.shape}")
    K = np.asarray(K, dtype=np.float64)
    if dist is not None and np.size(dist) and np.any(dist) and len(uv):
        import cv2  # here: importing the projections (``up`` does) loads no OpenCV

        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        n = cv2.undistortPoints(
            uv[:, None, :], K, np.asarray(dist, np.float64), None, None, None, crit
        ).reshape(-1, 2)
        x, y = n[:, 0], n[:, 1]
    else:
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=1)


def image_border(camera: CameraIntrinsics, n: int) -> np.ndarray:
    """(4n, 2) pixel coordinates (u, v) along the image's outer edges, ``n`` per side.

    The edges are those of the pixel area (``-0.5`` to ``width - 0.5`` with pixel centres at
    integers), so rays through them bound everything the camera can see.
    """
    w, h = camera.width, camera.height
    t = np.linspace(0.0, 1.0, n)
    zero, one = np.zeros_like(t), np.ones_like(t)
    return (
        np.concatenate(
            [
                np.stack([t * w, zero], 1),
                np.stack([t * w, one * h], 1),
                np.stack([zero, t * h], 1),
                np.stack([one * w, t * h], 1),
            ]
        )
        - 0.5
    )


def normalized_bounds(
    camera: CameraIntrinsics, margin: float = 0.05
) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the image in undistorted normalized coordinates (X/Z, Y/Z).

    Points outside this window cannot land in the image; testing it first stops the
    distortion polynomial from folding far off-axis points back into the picture. The
    window is widened by ``margin`` (fraction of its size) on each side.
    """
    border = image_border(camera, 33)
    n = unproject(border, np.ones(len(border)), camera.K, camera.dist)
    x0, x1, y0, y1 = n[:, 0].min(), n[:, 0].max(), n[:, 1].min(), n[:, 1].max()
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    return float(x0 - mx), float(x1 + mx), float(y0 - my), float(y1 + my)


def project_to_pixels(
    xyz: np.ndarray, calib: Calibration, *, min_depth_m: float = 0.05, max_depth_m: float = np.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points that land in the image: their flat pixel index, depth and input index.

    Args:
        xyz: (N, 3) LiDAR-frame points, metres (float32 is kept float32).
        calib: calibration; the image is ``calib.camera``'s size.
        min_depth_m, max_depth_m: keep ``min_depth_m < Z <= max_depth_m``.

    Returns:
        flat: (M,) intp ``row * width + col`` of each kept point (before the z-buffer).
        z: (M,) float32 camera-frame depth, metres.
        index: (M,) intp index of each kept point into ``xyz``.
    """
    xyz = _points(xyz, dtype=np.result_type(np.asarray(xyz).dtype, np.float32))
    cam = calib.camera
    w, h = cam.width, cam.height
    dt = xyz.dtype
    if cam.has_distortion:
        q = np.matmul(calib.T_cam_lidar[:3, :3].astype(dt), xyz.T)
        q += calib.T_cam_lidar[:3, 3:].astype(dt)
        x, y, z = q
        x0, x1, y0, y1 = normalized_bounds(cam)
        # inside the undistorted window: x0 <= X/Z <= x1 etc., tested without dividing
        ok = (z > min_depth_m) & (z <= max_depth_m)
        ok &= (x >= x0 * z) & (x <= x1 * z) & (y >= y0 * z) & (y <= y1 * z)
        index = np.flatnonzero(ok)
        z = z[index]
        xd, yd = distort_normalized(x[index] / z, y[index] / z, cam.dist)
        K = cam.K
        u = K[0, 0] * xd + K[0, 1] * yd + (K[0, 2] + 0.5)
        v = K[1, 1] * yd + (K[1, 2] + 0.5)
        keep = np.flatnonzero((u >= 0) & (u < w) & (v >= 0) & (v < h))
        col, row = u[keep].astype(np.intp), v[keep].astype(np.intp)
        z, index = z[keep], index[keep]
    else:
        # Eq. 2 with K folded into the transform, and +0.5 so that truncation rounds:
        # [u', v', Z] = (K T) p with u' = Z (u + 0.5). One (N,3)x(3,3) product for all points.
        P = cam.K @ calib.T_cam_lidar[:3]
        P[:2] += 0.5 * P[2]
        # (3, N) layout: each coordinate a contiguous row, so every later pass is unit-stride
        full = np.matmul(P[:, :3].astype(dt), xyz.T)
        full += P[:, 3:].astype(dt)
        u, v, z = full
        # 0 <= u'/Z < W tested as 0 <= u' < W Z (Z > 0): no division for points that miss.
        ok = (z > min_depth_m) & (z <= max_depth_m)
        ok &= u >= 0
        ok &= v >= 0
        ok &= u < w * z
        ok &= v < h * z
        index = np.flatnonzero(ok)
        z = z[index]
        col = (u[index] / z).astype(np.intp)
        row = (v[index] / z).astype(np.intp)
        # u' < W Z can still round to u'/Z == W for the last float ulp
        np.minimum(col, w - 1, out=col)
        np.minimum(row, h - 1, out=row)
    flat = row * w + col
    return flat, z.astype(np.float32, copy=False), index


def zbuffer(flat: np.ndarray, z: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Write the nearest depth per pixel into ``out`` (H, W) float32; all other pixels become 0.

    ``flat`` (M,) are flat pixel indices, ``z`` (M,) positive depths. Uses ``np.minimum.at``,
    whose result does not depend on the order of the points (unbuffered, every point applied),
    unlike a fancy assignment with repeated indices, whose winner numpy does not define.
    """
    buf = out.reshape(-1)
    buf[flat] = np.inf
    np.minimum.at(buf, flat, z)
    nearest = buf[flat]
    buf.fill(0.0)
    buf[flat] = nearest
    return out


def _check_out(out: np.ndarray | None, camera: CameraIntrinsics) -> np.ndarray:
    shape = (camera.height, camera.width)
    if out is None:
        return np.zeros(shape, np.float32)
    if out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise InputError(
            f"out: expected a C-contiguous float32 array of shape {shape} (the calibration's "
            f"image size), got {out.dtype} {out.shape}"
        )
    return out


def lidar_depth_image(
    xyz: np.ndarray,
    calib: Calibration,
    *,
    min_depth_m: float = 0.05,
    max_depth_m: float = np.inf,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Sparse LiDAR depth image in the camera's pixel grid (float32 metres, 0 = no data).

    Args:
        xyz: (N, 3) LiDAR-frame points, metres (N may be 0).
        calib: calibration; the output has ``calib.camera``'s size (H, W).
        min_depth_m: points with camera-frame Z at or below this are dropped (behind/too near).
        max_depth_m: points beyond this Z are dropped.
        out: optional (H, W) float32 buffer to fill (reused between frames: no allocation).

    Returns:
        (H, W) float32: per pixel the nearest projected Z (z-buffer), 0 where none landed.
    """
    out = _check_out(out, calib.camera)
    flat, z, _ = project_to_pixels(xyz, calib, min_depth_m=min_depth_m, max_depth_m=max_depth_m)
    return zbuffer(flat, z, out)
