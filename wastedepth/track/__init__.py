"""Tracking and the waste map: each fused object keeps one ``track_id`` while it is seen
(:mod:`.tracker`), and tracks go into a map in a fixed frame that outlives the view
(:mod:`.wastemap`). Pure: arrays in, arrays out; the fusion service wires them."""

from wastedepth.track.tracker import (
    Track,
    Tracker,
    TrackerConfig,
    TrackFrame,
    new_tracker,
    valid_xyz,
)
from wastedepth.track.wastemap import MapObject, WasteMap, map_frame

__all__ = [
    "MapObject",
    "WasteMap",
    "map_frame",
    "Track",
    "TrackFrame",
    "Tracker",
    "TrackerConfig",
    "new_tracker",
    "valid_xyz",
]
