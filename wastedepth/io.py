"""File readers and writers: LiDAR scans (PCD, KITTI .bin, .npy), depth images and RGB images.

Readers take a path or a binary stream (PCD) and return the in-process types of
:mod:`wastedepth.types`. Where NaN points go: readers keep every point as stored (organised
clouds mark missing returns with NaN), and :func:`clean_scan` drops the non-finite ones and
says how many, so the caller can report it. Files with no points at all raise
:class:`InputError` unless ``allow_empty=True`` (an empty file passed by a user is a mistake;
an empty scan inside a running pipeline is not, and the library handles it: projection gives an
all-zero depth image and densification an empty point set).
"""

from __future__ import annotations

import io as _io
import re
from pathlib import Path
from typing import BinaryIO

import numpy as np

from wastedepth.errors import InputError
from wastedepth.types import LidarScan

# PCD TYPE+SIZE -> numpy dtype
_PCD_DTYPES = {
    ("F", 4): np.float32,
    ("F", 8): np.float64,
    ("U", 1): np.uint8,
    ("U", 2): np.uint16,
    ("U", 4): np.uint32,
    ("U", 8): np.uint64,
    ("I", 1): np.int8,
    ("I", 2): np.int16,
    ("I", 4): np.int32,
    ("I", 8): np.int64,
}
# PCD field names accepted for the optional channels (first match wins).
_INTENSITY_NAMES = ("intensity", "reflectivity", "i")
_RING_NAMES = ("ring", "laser_id", "line")
_TIME_NAMES = ("time", "t", "timestamp")  # "t" (uint) is Ouster-style nanoseconds


def _name(src) -> str:
    return str(src) if isinstance(src, str | Path) else getattr(src, "name", "<stream>")


def _check_empty(scan: LidarScan, src: str, allow_empty: bool) -> LidarScan:
    if len(scan) == 0 and not allow_empty:
        raise InputError(f"{src}: the scan holds no points (pass allow_empty=True to accept)")
    return scan


def clean_scan(scan: LidarScan) -> tuple[LidarScan, int]:
    """The scan without its non-finite points (NaN/inf in x, y or z), and how many were dropped."""
    finite = np.isfinite(scan.xyz @ np.ones(3, np.float32))  # NaN/inf in any coordinate
    n_bad = int(len(finite) - np.count_nonzero(finite))
    return (scan if n_bad == 0 else scan.select(finite)), n_bad


# --------------------------------------------------------------------------------------------
# PCD


def _lzf_decompress(data: bytes, out_size: int) -> bytes:
    """LZF (liblzf) decompression, as used by PCD ``binary_compressed``."""
    out = bytearray(out_size)
    i = o = 0
    n = len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if o + length > out_size or i + length > n:
                raise InputError("PCD binary_compressed: corrupt LZF data (literal overrun)")
            out[o : o + length] = data[i : i + length]
            i += length
            o += length
        else:  # back reference
            length = ctrl >> 5
            if length == 7:
                length += data[i]
                i += 1
            ref = o - ((ctrl & 0x1F) << 8) - data[i] - 1
            i += 1
            length += 2
            if ref < 0 or o + length > out_size:
                raise InputError("PCD binary_compressed: corrupt LZF data (bad back reference)")
            for k in range(length):  # may overlap: byte by byte
                out[o + k] = out[ref + k]
            o += length
    if o != out_size:
        raise InputError(f"PCD binary_compressed: decompressed {o} bytes, header says {out_size}")
    return bytes(out)


def _parse_pcd_header(f: BinaryIO, src: str) -> dict:
    header: dict = {}
    while True:
        line = f.readline()
        if not line:
            raise InputError(f"{src}: PCD header ends before its DATA line")
        text = line.decode("ascii", errors="replace").strip()
        if not text or text.startswith("#"):
            continue
        key, _, rest = text.partition(" ")
        header[key.upper()] = rest.split()
        if key.upper() == "DATA":
            return header


def read_pcd(source: str | Path | BinaryIO, *, allow_empty: bool = False) -> LidarScan:
    """Read a PCD v0.5-0.7 file (DATA ascii, binary or binary_compressed) into a :class:`LidarScan`.

    Fields ``x y z`` are required; ``intensity``, ``ring`` and ``time`` (float seconds, or ``t``
    as integer nanoseconds) are read when present, in any order; others are ignored. Organised
    clouds (HEIGHT > 1) are flattened row by row; VIEWPOINT is not applied.
    """
    src = _name(source)
    if isinstance(source, str | Path):
        try:
            with open(source, "rb") as f:
                return read_pcd(f, allow_empty=allow_empty)
        except FileNotFoundError:
            raise InputError(f"{src}: file not found") from None
    f = source
    h = _parse_pcd_header(f, src)
    try:
        fields = h["FIELDS"]
        sizes = [int(s) for s in h["SIZE"]]
        types = [t.upper() for t in h["TYPE"]]
        counts = [int(c) for c in h.get("COUNT", ["1"] * len(fields))]
        n = int(h["POINTS"][0]) if "POINTS" in h else int(h["WIDTH"][0]) * int(h["HEIGHT"][0])
        data = h["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise InputError(f"{src}: PCD header is missing or has a bad {e}") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise InputError(f"{src}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ")
    for k in ("x", "y", "z"):
        if k not in fields:
            raise InputError(f"{src}: PCD has no '{k}' field (FIELDS {' '.join(fields)})")
    try:
        dt = np.dtype(
            [
                (name if name != "_" else f"_pad{i}", _PCD_DTYPES[(t, s)], (c,) if c > 1 else ())
                for i, (name, s, t, c) in enumerate(zip(fields, sizes, types, counts, strict=True))
            ]
        )
    except KeyError as e:
        raise InputError(f"{src}: unsupported PCD TYPE/SIZE {e}") from None
    if data == "ascii":
        text = f.read().decode("ascii", errors="replace")
        ncols = sum(counts)
        try:
            flat = np.array(text.split(), dtype=np.float64)
        except ValueError:
            raise InputError(f"{src}: PCD ascii data holds a non-number") from None
        if flat.size != n * ncols:
            raise InputError(
                f"{src}: PCD ascii data has {flat.size} values, expected {n} x {ncols}"
            )
        table = flat.reshape(n, ncols)
        cols: dict[str, np.ndarray] = {}
        j = 0
        for name, c in zip(fields, counts, strict=True):
            cols[name] = table[:, j]
            j += c
    elif data in ("binary", "binary_compressed"):
        if data == "binary":
            raw = f.read(n * dt.itemsize)
            if len(raw) != n * dt.itemsize:
                raise InputError(
                    f"{src}: PCD binary data is {len(raw)} bytes, expected {n * dt.itemsize}"
                )
            rec = np.frombuffer(raw, dtype=dt, count=n)
            cols = {name: rec[dt.names[i]] for i, name in enumerate(fields)}
        else:
            sizes_hdr = np.frombuffer(f.read(8), dtype="<u4")
            if len(sizes_hdr) != 2:
                raise InputError(f"{src}: PCD binary_compressed data is truncated")
            comp, raw_size = int(sizes_hdr[0]), int(sizes_hdr[1])
            if raw_size != n * dt.itemsize:
                raise InputError(
                    f"{src}: PCD binary_compressed holds {raw_size} bytes, "
                    f"expected {n * dt.itemsize}"
                )
            raw = _lzf_decompress(f.read(comp), raw_size) if raw_size else b""
            # column-major: all of field 0, then all of field 1, ...
            cols, off = {}, 0
            for i, name in enumerate(fields):
                fdt = dt.fields[dt.names[i]][0]
                cols[name] = np.frombuffer(
                    raw, dtype=fdt.base, count=n * max(1, counts[i]), offset=off
                )
                off += fdt.itemsize * n
    else:
        raise InputError(
            f"{src}: unknown PCD DATA {data!r} (expected ascii, binary, binary_compressed)"
        )

    def pick(names):
        return next((cols[k] for k in names if k in cols), None)

    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float32)
    intensity = pick(_INTENSITY_NAMES)
    ring = pick(_RING_NAMES)
    time_s = None
    if "time" in cols:
        time_s = cols["time"]
    elif "t" in cols:
        time_s = np.asarray(cols["t"], np.float64) * 1e-9
    elif "timestamp" in cols:
        ts = np.asarray(cols["timestamp"], np.float64)
        time_s = ts - ts.min() if len(ts) else ts
    if ring is not None and len(ring) and (np.min(ring) < 0 or not np.all(np.isfinite(ring))):
        raise InputError(f"{src}: PCD ring field holds negative or non-finite values")
    scan = LidarScan(xyz=xyz, intensity=intensity, ring=ring, time_s=time_s)
    return _check_empty(scan, src, allow_empty)


def write_pcd(dest: str | Path | BinaryIO, scan: LidarScan, *, binary: bool = True) -> None:
    """Write ``scan`` as PCD v0.7 (``binary`` or ``ascii``): x y z [intensity] [ring] [time]."""
    if isinstance(dest, str | Path):
        with open(dest, "wb") as f:
            write_pcd(f, scan, binary=binary)
        return
    cols = [("x", scan.xyz[:, 0]), ("y", scan.xyz[:, 1]), ("z", scan.xyz[:, 2])]
    if scan.intensity is not None:
        cols.append(("intensity", scan.intensity))
    if scan.ring is not None:
        cols.append(("ring", scan.ring))
    if scan.time_s is not None:
        cols.append(("time", scan.time_s))
    n = len(scan)
    dt = np.dtype([(name, np.uint16 if name == "ring" else np.float32) for name, _ in cols])
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(name for name, _ in cols)}\n"
        f"SIZE {' '.join(str(dt[name].itemsize) for name, _ in cols)}\n"
        f"TYPE {' '.join('U' if name == 'ring' else 'F' for name, _ in cols)}\n"
        f"COUNT {' '.join('1' for _ in cols)}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    dest.write(header.encode("ascii"))
    if binary:
        rec = np.empty(n, dtype=dt)
        for name, v in cols:
            rec[name] = v
        dest.write(rec.tobytes())
    else:
        buf = _io.StringIO()
        fmt = " ".join("%d" if name == "ring" else "%.9g" for name, _ in cols)
        np.savetxt(buf, np.stack([np.asarray(v, np.float64) for _, v in cols], axis=1), fmt=fmt)
        dest.write(buf.getvalue().encode("ascii"))


# --------------------------------------------------------------------------------------------
# other point formats


def read_kitti_bin(path: str | Path, *, allow_empty: bool = False) -> LidarScan:
    """A KITTI velodyne ``.bin``: float32 N x 4 (x, y, z, reflectance), LiDAR frame, metres."""
    try:
        raw = np.fromfile(path, dtype="<f4")
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    if raw.size % 4:
        raise InputError(
            f"{path}: {raw.size * 4} bytes is not a whole number of 16-byte x,y,z,r points"
        )
    pts = raw.reshape(-1, 4)
    return _check_empty(LidarScan(xyz=pts[:, :3], intensity=pts[:, 3]), str(path), allow_empty)


def read_npy_points(path: str | Path, *, allow_empty: bool = False) -> LidarScan:
    """Points from ``.npy``: (N, 3) xyz, (N, >=4) xyz + intensity, or a structured array with
    fields ``x y z`` [``intensity`` ``ring`` ``time``]."""
    try:
        a = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except ValueError as e:
        raise InputError(f"{path}: not a plain .npy array ({e})") from None
    if a.dtype.names:
        missing = [k for k in "xyz" if k not in a.dtype.names]
        if missing:
            raise InputError(f"{path}: structured array lacks fields {missing}")
        get = lambda names: next((a[k] for k in names if k in a.dtype.names), None)  # noqa: E731
        scan = LidarScan(
            np.stack([a["x"], a["y"], a["z"]], 1),
            get(_INTENSITY_NAMES),
            get(_RING_NAMES),
            get(("time",)),
        )
    elif a.ndim == 2 and a.shape[1] >= 3:
        scan = LidarScan(a[:, :3], a[:, 3] if a.shape[1] >= 4 else None)
    else:
        raise InputError(f"{path}: expected points of shape (N, 3) or (N, 4+), got {a.shape}")
    return _check_empty(scan, str(path), allow_empty)


def read_lidar(path: str | Path, *, allow_empty: bool = False) -> LidarScan:
    """Read a LiDAR file by extension: ``.bin`` (KITTI), ``.pcd``, ``.npy``."""
    ext = Path(path).suffix.lower()
    readers = {".bin": read_kitti_bin, ".pcd": read_pcd, ".npy": read_npy_points}
    if ext not in readers:
        raise InputError(
            f"{path}: unknown LiDAR file type {ext!r}, expected one of {sorted(readers)}"
        )
    return readers[ext](path, allow_empty=allow_empty)


# --------------------------------------------------------------------------------------------
# images


def _imread(path: str | Path, flags: int) -> np.ndarray:
    import cv2

    if not Path(path).is_file():
        raise InputError(f"{path}: file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise InputError(f"{path}: not an image OpenCV can read")
    return img


def read_image_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB image (grey and RGBA files converted; 16-bit files are an error)."""
    import cv2

    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        raise InputError(f"{path}: expected an 8-bit image, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def write_image_rgb(path: str | Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image (format by extension)."""
    import cv2

    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise InputError(f"{path}: OpenCV could not write this image")


_Z16_MAX = 65535


def depth_m_to_z16(depth_m: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """float metres -> uint16 raw units of ``depth_scale`` m; non-finite, <= 0 or too far -> 0."""
    d = np.asarray(depth_m, dtype=np.float64) / depth_scale
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d > 0) & (d <= _Z16_MAX)
    return np.where(ok, np.rint(np.where(ok, d, 0)), 0).astype(np.uint16)


def read_depth(path: str | Path, depth_scale: float | None = None) -> tuple[np.ndarray, float]:
    """A depth image as ``(raw (H, W) uint16, depth_scale metres per unit)``, 0 = no data.

    ``.png``: 16-bit single-channel, ``depth_scale`` required (RealSense: 0.001).
    ``.npy``: float metres (converted to millimetre units unless ``depth_scale`` says otherwise;
    NaN, <= 0 and beyond 65535 units become 0), or uint16 raw units (``depth_scale`` required).
    """
    ext = Path(path).suffix.lower()
    if ext == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise InputError(f"{path}: file not found") from None
        if a.ndim != 2:
            raise InputError(f"{path}: expected a (H, W) depth array, got shape {a.shape}")
        if a.dtype.kind == "f":
            scale = 0.001 if depth_scale is None else float(depth_scale)
            return depth_m_to_z16(a, scale), scale
        if a.dtype != np.uint16:
            raise InputError(f"{path}: expected float metres or uint16 depth, got {a.dtype}")
        raw = a
    elif ext == ".png":
        import cv2

        raw = _imread(path, cv2.IMREAD_UNCHANGED)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                f"{path}: expected a 16-bit single-channel depth PNG, got {raw.dtype} "
                f"with shape {raw.shape}"
            )
    else:
        raise InputError(f"{path}: unknown depth file type {ext!r}, expected .png or .npy")
    if depth_scale is None:
        raise InputError(
            f"{path}: raw 16-bit depth needs depth_scale (metres per unit, e.g. 0.001)"
        )
    if not depth_scale > 0:
        raise InputError(f"depth_scale must be positive, got {depth_scale}")
    return raw, float(depth_scale)


def read_depth_m(path: str | Path, depth_scale: float | None = None) -> np.ndarray:
    """A depth image as (H, W) float32 metres (0 = no data); see :func:`read_depth`."""
    raw, scale = read_depth(path, depth_scale)
    return raw.astype(np.float32) * np.float32(scale)


def write_depth_png(path: str | Path, depth: np.ndarray, depth_scale: float = 0.001) -> None:
    """Write a 16-bit depth PNG from uint16 raw units, or float metres (``depth_scale`` m/unit)."""
    import cv2

    d = np.asarray(depth)
    if d.ndim != 2:
        raise InputError(f"depth: expected shape (H, W), got {d.shape}")
    raw = d if d.dtype == np.uint16 else depth_m_to_z16(d, depth_scale)
    if not re.search(r"\.png$", str(path), re.I):
        raise InputError(f"{path}: depth images are written as .png")
    if not cv2.imwrite(str(path), raw):
        raise InputError(f"{path}: OpenCV could not write this image")
