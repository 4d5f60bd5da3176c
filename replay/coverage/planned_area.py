"""The area a boustrophedon survey set out to image, inferred from its flown pattern.

`crlb.estimate_pattern` gives the trackline axis, the lines, their spacing h and their common
extent [u_lo, u_hi] along the axis (the median line ends). Each trackline is meant to image a
band centred on it, half the across-track swath w wide on either side, but never more than h / 2
(the band meets its neighbour's): w < h leaves gaps by design, which are not holidays.
Along the axis a band spans [u_lo, u_hi] for the inner lines, and the first and last lines
their own flown extent within it (a survey may start or stop mid-line). The area is the union
of the bands; the turns between lines are not part of it. Local ENU metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crlb import SurveyPattern

DEFINITION = ("union of one band per detected trackline (crlb.estimate_pattern of the SLAM positions: axis, "
              "tracklines, spacing h, "
              "extent [u_lo, u_hi] = the median line ends): across, the line's median position +- min(h, w) / 2 "
              "with w the median across-track width of the image footprints; along, [u_lo, u_hi], the first "
              "and last lines only over their own flown extent; turns excluded")


@dataclass(frozen=True)
class PlannedArea:
    """Bands (k, 4) of (u0, u1, v0, v1) metres in the pattern frame (u = p . axis,
    v = p . cross), with the frame's axis and cross unit vectors (ENU)."""

    axis: np.ndarray
    cross: np.ndarray
    bands: np.ndarray
    swath_m: float

    @property
    def area_m2(self) -> float:
        """Area of the union of the bands (they meet but do not overlap), m^2."""
        b = self.bands
        return float(np.sum((b[:, 1] - b[:, 0]) * (b[:, 3] - b[:, 2]))) if len(b) else 0.0

    def to_enu(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(k, 2) ENU metres of pattern-frame points."""
        return np.outer(u, self.axis) + np.outer(v, self.cross)

    def outlines_m(self) -> list[np.ndarray]:
        """Each band as a (4, 2) ENU polygon, counter-clockwise."""
        out = []
        for u0, u1, v0, v1 in self.bands:
            ring = self.to_enu(np.array([u0, u1, u1, u0]), np.array([v0, v0, v1, v1]))
            if self.axis[0] * self.cross[1] - self.axis[1] * self.cross[0] < 0:
                ring = ring[::-1]
            out.append(ring)
        return out


def across_swath(footprints: np.ndarray, cross: np.ndarray) -> float:
    """Median across-track width (m) of footprints (n, 4, 2) along the unit vector `cross`."""
    f = np.asarray(footprints, float)
    ok = np.all(np.isfinite(f), axis=(1, 2))
    if not ok.any():
        return float("nan")
    proj = f[ok] @ np.asarray(cross, float)
    return float(np.median(proj.max(axis=1) - proj.min(axis=1)))


def planned_area(pattern: SurveyPattern, positions: np.ndarray, swath_m: float) -> PlannedArea | None:
    """The planned area of a boustrophedon (module docstring); None for another pattern or
    without a swath."""
    if pattern.kind != "boustrophedon" or not len(pattern.lines) or not np.isfinite(swath_m) or swath_m <= 0:
        return None
    pos = np.asarray(positions, float)[:, :2]
    u, v = pos @ pattern.axis, pos @ pattern.cross
    lo, hi = pattern.u_range
    half = 0.5 * min(pattern.spacing_h_m, swath_m)
    bands = []
    for k, (a0, b0) in enumerate(pattern.lines):
        vc = float(np.median(v[a0:b0 + 1]))
        u0, u1 = lo, hi
        if k == 0 or k == len(pattern.lines) - 1:
            u0, u1 = max(lo, float(u[a0:b0 + 1].min())), min(hi, float(u[a0:b0 + 1].max()))
        if u1 > u0:
            bands.append((u0, u1, vc - half, vc + half))
    if not bands:
        return None
    return PlannedArea(pattern.axis.copy(), pattern.cross.copy(), np.array(bands, float), float(swath_m))
