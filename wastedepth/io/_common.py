"""What the point readers share: source names, the empty-scan rule, optional channel names."""

from __future__ import annotations

from pathlib import Path

from wastedepth.errors import InputError
from wastedepth.types import LidarScan

# Field names accepted for a point cloud's optional channels (first match wins), by the point
# readers and by the PointCloud2 conversion (wastedepth.sources.rosmsg) alike; nebula writes
# "channel".
INTENSITY_NAMES = ("intensity", "reflectivity", "i")
RING_NAMES = ("ring", "laser_id", "line", "channel")


def source_name(src) -> str:
    """A path's text, or a stream's ``name``, for error messages."""
    return str(src) if isinstance(src, str | Path) else getattr(src, "name", "<stream>")


def check_empty(scan: LidarScan, src: str, allow_empty: bool) -> LidarScan:
    """``scan``, or InputError naming ``src`` when it holds no points and that is not allowed."""
    if len(scan) == 0 and not allow_empty:
        raise InputError(f"{src}: the scan holds no points (pass allow_empty=True to accept)")
    return scan
