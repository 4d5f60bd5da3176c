"""Geo-referencing of the local ENU frame: the geodetic origin of node 0 and where it came
from (`origin`), the library conversions between local ENU and geodetic coordinates
(`frames`), the local UTM zone and the affine map of the local frame into its grid (`utm`),
and the choice of the origin from the log's fixes (`anchor`).

Frames: local ENU metres anchored at node 0 (docs/model.md); geodetic WGS 84 latitude,
longitude in degrees and ellipsoidal height in metres; UTM grid easting, northing in metres.
"""
from __future__ import annotations

from .frames import enu_to_geodetic, geodetic_to_enu
from .origin import GeoOrigin, OriginError, check_lat_lon, parse_lat_lon
from .utm import UtmGrid, utm_grid

__all__ = ["GeoOrigin", "OriginError", "UtmGrid", "check_lat_lon", "enu_to_geodetic", "geodetic_to_enu",
           "parse_lat_lon", "utm_grid"]
