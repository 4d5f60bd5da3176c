"""The geodetic origin of the local ENU frame (the position of node 0) and where it came from.

Latitude and longitude in degrees (WGS 84), height in metres above the ellipsoid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: Sources of an origin, for the report: given on the command line, or from a log topic.
SOURCES = ("option", "navsat", "origin_topic")


class OriginError(ValueError):
    """A latitude / longitude that cannot be an origin (the message says why)."""


def check_lat_lon(lat: float, lon: float, what: str = "origin") -> None:
    """OriginError unless lat is in [-90, 90], lon in [-180, 180], both finite and not the
    0,0 of a receiver that has no fix (null island is not a survey site)."""
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise OriginError(f"{what} {lat},{lon}: latitude and longitude must be finite numbers")
    if not -90.0 <= lat <= 90.0:
        raise OriginError(f"{what} {lat},{lon}: latitude must be in [-90, 90] degrees")
    if not -180.0 <= lon <= 180.0:
        raise OriginError(f"{what} {lat},{lon}: longitude must be in [-180, 180] degrees")
    if lat == 0.0 and lon == 0.0:
        raise OriginError(f"{what} 0,0: that is what a receiver without a fix reports, not a survey site")


def parse_lat_lon(text: str) -> tuple[float, float]:
    """'LAT,LON' in decimal degrees (e.g. '-33.86,151.21') -> (lat, lon), checked."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise OriginError(f"{text!r}: give LAT,LON in decimal degrees, e.g. -33.86,151.21")
    try:
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError:
        raise OriginError(f"{text!r}: give LAT,LON in decimal degrees, e.g. -33.86,151.21") from None
    check_lat_lon(lat, lon, "origin")
    return lat, lon


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of node 0 (the local ENU frame's origin).

    lat_deg, lon_deg: WGS 84 degrees; height_m: ellipsoidal height (0 for an origin given as
    LAT,LON: the local frame is taken as tangent there). source: one of SOURCES; topic: the
    log topic it came from (None for the option); fix_time_s: time of the fix used (s from
    the log start); offset_m: (east, north) metres dead-reckoned from the fix to node 0,
    already applied; note: how it was chosen, for the report.
    """

    lat_deg: float
    lon_deg: float
    height_m: float = 0.0
    source: str = "option"
    topic: str | None = None
    fix_time_s: float | None = None
    offset_m: tuple[float, float] = (0.0, 0.0)
    note: str = ""

    def __post_init__(self) -> None:
        check_lat_lon(self.lat_deg, self.lon_deg)
        if self.source not in SOURCES:
            raise ValueError(f"origin source {self.source!r}: one of {SOURCES}")
        if not math.isfinite(self.height_m):
            object.__setattr__(self, "height_m", 0.0)

    def as_dict(self) -> dict:
        """The report's `geo.origin` block."""
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "height_m": self.height_m,
                "source": self.source, "topic": self.topic, "fix_time_s": self.fix_time_s,
                "offset_to_node0_m": [float(v) for v in self.offset_m], "note": self.note}
