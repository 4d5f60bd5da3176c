"""The geo-reference of an analysis: the origin of its local frame (or why there is none) and
the local UTM zone; converts local ENU positions to WGS 84 for the outputs."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .frames import enu_to_geodetic
from .origin import GeoOrigin
from .utm import UtmGrid, utm_grid

#: Output kinds that need an origin (geographic), and those in the local frame.
GEOGRAPHIC_EXPORTS = ("qgc", "wpl", "geojson", "kml")
LOCAL_EXPORTS = ("moos",)
EXPORTS = ("qgc", "wpl", "moos", "geojson", "kml")


@dataclass(frozen=True)
class GeoReference:
    """origin: the WGS 84 position of node 0 (None: no origin, `reason` says why); grid: its UTM
    zone; fix_topic: the navsat role's topic, if the log has one; warnings for the report."""

    origin: GeoOrigin | None
    grid: UtmGrid | None
    reason: str | None = None
    fix_topic: str | None = None
    warnings: tuple[str, ...] = ()

    @staticmethod
    def at(origin: GeoOrigin, fix_topic: str | None = None, warnings: tuple[str, ...] = ()) -> GeoReference:
        return GeoReference(origin, utm_grid(origin.lat_deg, origin.lon_deg), None, fix_topic, warnings)

    @property
    def available(self) -> bool:
        return self.origin is not None

    def lat_lon(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) degrees of local ENU points (m, shape (k, 2)); NaN without an origin."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if self.origin is None:
            nan = np.full(len(xy), np.nan)
            return nan, nan.copy()
        lat, lon, _ = enu_to_geodetic(self.origin, xy[:, 0], xy[:, 1], 0.0)
        return np.atleast_1d(lat), np.atleast_1d(lon)

    def as_dict(self) -> dict:
        """The report's `geo` block (origin, UTM zone), without the files."""
        if self.origin is None or self.grid is None:
            return {"available": False, "reason": self.reason, "navsat_topic": self.fix_topic}
        return {"available": True, "origin": self.origin.as_dict(), "utm": self.grid.as_dict(self.origin),
                "navsat_topic": self.fix_topic, "frames": FRAMES_NOTE}


FRAMES_NOTE = ("local ENU metres from node 0 -> WGS 84 (EPSG:4326) by pymap3d on the origin's tangent plane; "
               "UTM grid by pyproj; lat/lon columns and GeoJSON / KML coordinates in decimal degrees")
