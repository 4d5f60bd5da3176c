"""Local ENU <-> geodetic (WGS 84) through pymap3d: never written by hand here.

x east, y north, z up in metres from the origin's tangent plane; latitude, longitude in
degrees, height in metres above the ellipsoid.
"""
from __future__ import annotations

import numpy as np
import pymap3d

from .origin import GeoOrigin


def enu_to_geodetic(origin: GeoOrigin, x: np.ndarray | float, y: np.ndarray | float,
                    z: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, height_m) of local ENU points (metres from node 0); NaN stays NaN."""
    x, y, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float))
    lat, lon, h = pymap3d.enu2geodetic(x, y, z, origin.lat_deg, origin.lon_deg, origin.height_m)
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def geodetic_to_enu(origin: GeoOrigin, lat: np.ndarray | float, lon: np.ndarray | float,
                    height: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z) local ENU metres of geodetic points (height: the origin's where not given)."""
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    h = np.full(lat.shape, origin.height_m) if height is None else np.broadcast_to(np.asarray(height, float),
                                                                                   lat.shape)
    e, n, u = pymap3d.geodetic2enu(lat, lon, h, origin.lat_deg, origin.lon_deg, origin.height_m)
    return np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)
