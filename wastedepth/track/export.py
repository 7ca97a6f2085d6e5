"""The waste map written out: GeoJSON and CSV texts of a WasteMap message's entries.

GeoJSON coordinates are metres in the map's frame (``WasteMap.frame``), not longitude and
latitude, the ground plane first: in the camera frame a point is ``[x, z, -y]`` (right, forward,
up); in the robot's odometry frame (``world``, REP 103: x forward, y left, z up) ``[x, y, z]``.
The FeatureCollection says which in its ``frame`` and ``units`` members. A GIS that wants WGS84
needs the map frame's origin on the globe, which the robot's odometry does not know.
"""

from __future__ import annotations

import csv
import io
import json

CSV_COLUMNS = (
    "id",
    "class_name",
    "x_m",
    "y_m",
    "z_m",
    "sigma_m",
    "observations",
    "first_seen_ns",
    "last_seen_ns",
    "track_ids",
)


def to_geojson(msg) -> str:
    """The GeoJSON FeatureCollection text of a WasteMap message ``msg``."""
    feats = []
    for e in msg.entries:
        x, y, z = e.xyz_m
        ground = [x, y, z] if msg.frame == "world" else [x, z, -y]
        feats.append(
            {
                "type": "Feature",
                "id": e.id,
                "geometry": {"type": "Point", "coordinates": ground},
                "properties": {
                    "class": e.class_name,
                    "class_id": e.class_id,
                    "xyz_m": [x, y, z],
                    "sigma_m": e.sigma_m,
                    "observations": e.observations,
                    "first_seen_ns": e.first_seen_ns,
                    "last_seen_ns": e.last_seen_ns,
                    "track_ids": list(e.track_ids),
                },
            }
        )
    doc = {
        "type": "FeatureCollection",
        "robot": msg.robot,
        "frame": msg.frame,
        "units": "m (coordinates: x forward, y left, z up of the odometry frame)"
        if msg.frame == "world"
        else "m (coordinates: x right, z forward, -y up of the camera frame)",
        "features": feats,
    }
    return json.dumps(doc, indent=1) + "\n"


def to_csv(msg) -> str:
    """The CSV text of a WasteMap message ``msg``: a header row of :data:`CSV_COLUMNS`."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for e in msg.entries:
        x, y, z = e.xyz_m
        w.writerow(
            [
                e.id,
                e.class_name,
                f"{x:.4f}",
                f"{y:.4f}",
                f"{z:.4f}",
                f"{e.sigma_m:.4f}",
                e.observations,
                e.first_seen_ns,
                e.last_seen_ns,
                " ".join(str(t) for t in e.track_ids),
            ]
        )
    return buf.getvalue()
