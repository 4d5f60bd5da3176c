"""Sensor noise models of the paper's survey model (§II; docs/model.md).

All quantities are SI: metres, seconds, radians. Angles given in degrees on the
command line are converted at the edge (replay.cli), never here.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

DEG = np.pi / 180.0


@dataclass(frozen=True)
class SensorModel:
    """Noise model of DVL odometry, compass and camera (paper §II; docs/model.md).

    Attributes
    ----------
    sigma_v : DVL velocity noise, m/s (1-sigma, per axis).
    dvl_period : period tau of independent DVL pings, s. An odometry leg of
        duration dt then has covariance sigma_v**2 * dt * tau * I (m^2).
    speed : survey speed, m/s; converts along-path distance to time for plans.
    sigma_h : compass noise, rad.
    fov : camera field of view, rad (full angle of the circular footprint).
    scene_depth : altitude / stand-off z, m.
    sigma_c0 : camera bearing noise at full footprint separation (gamma = 1), rad.
    gamma_exponent : exponent of the law sigma = sigma_c0 * gamma**k.
    sigma_floor : lower clamp on the camera noise, rad. The gamma**5 law tends to
        zero for coincident images; no real registration does better than a
        fraction of a pixel (0.01 deg is about 0.16 px at 640 px over 40 deg).
    lateral_floor : lower clamp on the lateral noise r * sigma of a camera
        azimuth, m (near-coincident floor). An azimuth between nodes r metres
        apart with noise sigma places one node across the baseline to r * sigma
        metres; with only the angular floor that goes to zero with r, and the
        link's information, of order 1/(r sigma)**2, grows without bound (nodes
        4e-15 m apart in a cross-hatched survey got ~1e36). So
        sigma >= lateral_floor / r: the lateral information stays below
        1 / lateral_floor**2 and J stays finite as r -> 0. The default, 10 um, is
        about 1/170 of a pixel's footprint (C_thresh / 640 px = 1.7 mm at the
        defaults) and below what the gamma**5 law gives at any spacing a survey
        design uses (r * sigma_floor = 17 um at r = 0.1 m): it acts only on pairs
        closer than lateral_floor / sigma_floor (5.7 cm). Both camera components
        share one sigma, so such a pair's relative heading is down-weighted too.
    anchor_information : prior information added on node 0 (x, y, theta), fixing
        the gauge (paper §II.C uses 1e6).
    camera_frame : "world" (the paper's azimuth, atan2 in the world frame) or
        "body" (bearing relative to node i's heading: azimuth - theta_i).
    """

    sigma_v: float = 0.012
    dvl_period: float = 1.0
    speed: float = 0.2
    sigma_h: float = 1.0 * DEG
    fov: float = 40.0 * DEG
    scene_depth: float = 1.5
    sigma_c0: float = 1.0 * DEG
    gamma_exponent: float = 5.0
    sigma_floor: float = 0.01 * DEG
    lateral_floor: float = 1e-5
    anchor_information: float = 1e6
    camera_frame: Literal["world", "body"] = "world"

    def __post_init__(self) -> None:
        for name in ("sigma_v", "dvl_period", "speed", "sigma_h", "scene_depth",
                     "sigma_c0", "sigma_floor", "lateral_floor", "anchor_information"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"SensorModel.{name} must be positive and finite, got {value!r}")
        if not 0 < self.fov < np.pi:
            raise ValueError(f"SensorModel.fov must be in (0, pi) rad, got {self.fov!r}")
        if self.camera_frame not in ("world", "body"):
            raise ValueError(f"SensorModel.camera_frame must be 'world' or 'body', got {self.camera_frame!r}")

    @property
    def c_thresh(self) -> float:
        """Camera link threshold C_thresh = 2 z tan(FOV/2), metres (footprint diameter)."""
        return 2.0 * self.scene_depth * float(np.tan(self.fov / 2.0))

    def with_(self, **changes: Any) -> SensorModel:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def camera_sigma_from_gamma(self, gamma: np.ndarray | float) -> np.ndarray:
        """Camera noise sigma(gamma) = max(sigma_c0 * gamma**k, sigma_floor,
        lateral_floor / r), rad, with r = gamma * C_thresh the nodes' distance
        (gamma = 0, coincident images, gives inf: an azimuth with no direction)."""
        g = np.abs(np.asarray(gamma, dtype=float))
        law = np.maximum(self.sigma_c0 * g ** self.gamma_exponent, self.sigma_floor)
        r = g * self.c_thresh
        with np.errstate(divide="ignore"):
            near = np.where(r > 0, self.lateral_floor / np.where(r > 0, r, 1.0), np.inf)
        return np.maximum(law, near)

    def camera_sigma(self, distance: np.ndarray | float) -> np.ndarray:
        """Camera noise for nodes `distance` metres apart (gamma = r / C_thresh), rad."""
        return self.camera_sigma_from_gamma(np.asarray(distance, dtype=float) / self.c_thresh)

    @property
    def near_coincident_m(self) -> float:
        """Distance below which the lateral floor sets the camera noise, m:
        lateral_floor / sigma_floor (where r * sigma_floor = lateral_floor)."""
        return self.lateral_floor / self.sigma_floor

    def odometry_cov(self, dt: np.ndarray | float) -> np.ndarray:
        """Odometry covariance (..., 2, 2) of legs lasting dt seconds, m^2.

        sigma_v**2 * dt * tau * I: dt / tau independent pings, each contributing
        (sigma_v * tau)**2 of position variance.
        """
        dt = np.asarray(dt, dtype=float)
        var = self.sigma_v ** 2 * dt * self.dvl_period
        return var[..., None, None] * np.eye(2)


def overlap_ratio(gamma: np.ndarray | float) -> np.ndarray:
    """Area overlap fraction of two equal circular footprints whose centres are
    gamma diameters apart (paper Fig. 3a). 1 at gamma = 0, 0 for gamma >= 1."""
    g = np.clip(np.asarray(gamma, dtype=float), 0.0, 1.0)
    # Lens area of two unit-diameter circles (radius 1/2) at distance g, over the circle area.
    return (2.0 / np.pi) * (np.arccos(g) - g * np.sqrt(1.0 - g * g))


def gamma_from_overlap(overlap: np.ndarray | float, tol: float = 1e-12) -> np.ndarray:
    """Inverse of `overlap_ratio` (bisection, vectorised): gamma in [0, 1]."""
    target = np.clip(np.asarray(overlap, dtype=float), 0.0, 1.0)
    lo = np.zeros_like(target)
    hi = np.ones_like(target)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        too_much = overlap_ratio(mid) > target
        lo = np.where(too_much, mid, lo)
        hi = np.where(too_much, hi, mid)
        if np.all(hi - lo < tol):
            break
    return 0.5 * (lo + hi)
