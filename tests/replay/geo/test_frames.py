"""ENU <-> geodetic through pymap3d, checked against PROJ's topocentric conversion (an independent
implementation) and round-tripped within 1 cm."""
from __future__ import annotations

import numpy as np
import pytest
from pyproj import Transformer

from replay.geo import GeoOrigin, enu_to_geodetic, geodetic_to_enu

ORIGINS = [(0.01, 10.0), (-33.86, 151.21), (60.0, 5.9), (59.9, 6.0001), (-77.8, 166.7)]


def proj_topocentric(lat0: float, lon0: float, h0: float) -> Transformer:
    """Geodetic (lon, lat deg, h m) -> local ENU by PROJ: geocentric, then topocentric."""
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        f"+step +proj=cart +ellps=WGS84 +step +proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0={h0}")


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_enu_to_geodetic_agrees_with_proj(lat0: float, lon0: float) -> None:
    o = GeoOrigin(lat0, lon0, 12.0)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-500, 500, 50), rng.uniform(-500, 500, 50)
    lat, lon, h = enu_to_geodetic(o, x, y, 0.0)
    e, n, u = proj_topocentric(lat0, lon0, 12.0).transform(lon, lat, h)
    assert np.max(np.hypot(e - x, n - y)) < 1e-4
    assert np.max(np.abs(u)) < 1e-4


@pytest.mark.parametrize("lat0,lon0", ORIGINS)
def test_waypoints_round_trip_within_a_centimetre(lat0: float, lon0: float) -> None:
    o = GeoOrigin(lat0, lon0)
    x, y = np.array([0.0, 12.5, -300.2, 1500.0]), np.array([0.0, -7.25, 812.0, -40.0])
    lat, lon, _ = enu_to_geodetic(o, x, y)
    x2, y2, _ = geodetic_to_enu(o, lat, lon, 0.0)
    assert np.max(np.hypot(x2 - x, y2 - y)) < 0.01


def test_metres_per_degree_of_latitude_near_the_equator() -> None:
    # 1 degree of latitude on WGS 84 at the equator is 110,574 m (meridian arc, textbook value)
    lat, _, _ = enu_to_geodetic(GeoOrigin(0.0, 1.0), 0.0, 1105.74)
    assert float(lat) == pytest.approx(0.01, abs=1e-6)


def test_nan_stays_nan() -> None:
    lat, lon, _ = enu_to_geodetic(GeoOrigin(1.0, 1.0), np.array([np.nan, 1.0]), np.array([0.0, 1.0]))
    assert np.isnan(lat[0]) and np.isfinite(lat[1])
