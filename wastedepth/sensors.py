"""Sensor models: the geometry of a spinning multi-beam LiDAR and of an RGB-D depth stream.

Algorithms take these as arguments; nothing below the CLI hard-codes a ring count, an
elevation table or a frame size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wastedepth.errors import InputError


@dataclass(frozen=True)
class LidarModel:
    """A spinning LiDAR with one laser per ring.

    Attributes:
        name: model name, e.g. ``"VLP-16"``.
        elevations_deg: elevation of each ring, indexed by ring id (degrees, up positive).
        azimuth_step_deg: horizontal angle between two firings of one laser.
        rate_hz: revolutions per second.
        min_range_m, max_range_m: returns outside this interval are dropped.
        range_noise_m: 1-sigma range noise.
    """

    name: str
    elevations_deg: tuple[float, ...]
    azimuth_step_deg: float = 0.2
    rate_hz: float = 10.0
    min_range_m: float = 0.5
    max_range_m: float = 100.0
    range_noise_m: float = 0.03

    def __post_init__(self) -> None:
        if len(self.elevations_deg) < 1:
            raise InputError(f"{self.name}: a LiDAR needs at least one ring")
        if not 0 < self.azimuth_step_deg <= 10:
            raise InputError(
                f"{self.name}: azimuth_step_deg must be in (0, 10], got {self.azimuth_step_deg}"
            )
        if self.rate_hz <= 0:
            raise InputError(f"{self.name}: rate_hz must be positive, got {self.rate_hz}")

    @property
    def n_rings(self) -> int:
        return len(self.elevations_deg)

    @property
    def n_azimuth(self) -> int:
        """Firings of one laser per revolution."""
        return int(round(360.0 / self.azimuth_step_deg))

    @property
    def ring_order(self) -> np.ndarray:
        """(n_rings,) ring ids sorted by elevation, bottom to top."""
        return np.argsort(np.asarray(self.elevations_deg), kind="stable")

    def with_rate(self, rate_hz: float) -> LidarModel:
        """The same sensor spun at another rate; the azimuth step scales with it.

        (VLP-16: 0.2 deg at 10 Hz.)
        """
        from dataclasses import replace

        return replace(
            self, rate_hz=rate_hz, azimuth_step_deg=self.azimuth_step_deg * rate_hz / self.rate_hz
        )


def _vlp16_elevations() -> tuple[float, ...]:
    # Laser id order of the VLP-16: -15, +1, -13, +3, ... +15 degrees (interleaved).
    return tuple(float(-15 + 2 * (i // 2) + (16 if i % 2 else 0)) for i in range(16))


VLP16 = LidarModel(
    name="VLP-16",
    elevations_deg=_vlp16_elevations(),
    azimuth_step_deg=0.2,
    rate_hz=10.0,
    min_range_m=0.5,
    max_range_m=100.0,
    range_noise_m=0.03,
)


@dataclass(frozen=True)
class DepthCameraModel:
    """Range and noise of an active-stereo depth stream (RealSense D435i-like defaults).

    The depth noise is ``sigma(z) = noise_coeff * z**2`` (metres), the usual stereo law
    (``sigma_z = z**2 * sigma_d / (f * b)``: with the D435i's 50 mm baseline, f = 615 px and a
    subpixel disparity error of 0.05-0.08 px, ``noise_coeff`` is 0.0016-0.0026 per metre).
    ``baseline_m`` sets the width of the stereo-occlusion band left of near objects, where the
    second imager cannot see and the camera returns no depth; ``edge_invalid_prob`` the chance that
    a pixel on a depth discontinuity is invalid.
    """

    name: str = "D435i"
    min_depth_m: float = 0.3
    max_depth_m: float = 10.0
    noise_coeff: float = 0.0016
    invalid_fraction: float = 0.02
    depth_scale_m: float = 0.001
    baseline_m: float = 0.050
    edge_invalid_prob: float = 0.5
