"""Why an object has, or has not, a depth: the status codes every method reports."""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """Why an object has, or has not, a depth."""

    OK = 0
    NO_DEPTH = 1  # the region holds no non-zero pixel
    CENTRE_NO_DEPTH = 2  # the centre pixel holds 0 (eq. 7)
    EMPTY_BOX = 3  # x2 <= x1 or y2 <= y1
    OUTSIDE_IMAGE = 4  # the region (or, for centre, the centre pixel) lies outside the image
    EMPTY_MASK = 5  # the mask selects no pixel inside the image
    GROUND_ONLY = 6  # the region holds only the ground between two LiDAR beams (segment3d)


REASONS = {
    Status.OK: "ok",
    Status.NO_DEPTH: "no depth data in the region",
    Status.CENTRE_NO_DEPTH: "no depth data at the centre pixel",
    Status.EMPTY_BOX: "empty box",
    Status.OUTSIDE_IMAGE: "region outside the image",
    Status.EMPTY_MASK: "empty mask",
    Status.GROUND_ONLY: "no LiDAR return on the object: only the ground interpolated between "
    "two beams in the region",
}
