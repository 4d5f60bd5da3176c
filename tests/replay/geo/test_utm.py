"""The UTM zone of an origin and the affine map of the local frame into its grid, against the
zone rule, the spherical convergence formula and the exact conversion point by point."""
from __future__ import annotations

import math

import numpy as np
import pytest

from replay.geo import GeoOrigin, utm_grid


@pytest.mark.parametrize("lat,lon,epsg", [(-33.86, 151.21, 32756), (51.5, -0.12, 32630), (0.001, 2.0, 32631),
                                          (-0.001, 2.0, 32731), (60.0, 5.999, 32631), (60.0, 6.001, 32632),
                                          (45.0, 179.9, 32660), (-45.0, -179.9, 32701)])
def test_zone_and_epsg(lat: float, lon: float, epsg: int) -> None:
    g = utm_grid(lat, lon)
    assert g.epsg == epsg
    assert g.central_meridian_deg == -183 + 6 * g.zone       # zone k spans -180 + 6 (k - 1) .. + 6
    assert g.south == (lat < 0)


@pytest.mark.parametrize("lat,lon", [(-33.86, 151.21), (60.0, 5.999), (60.0, 6.001), (0.01, 4.0)])
def test_convergence_matches_the_spherical_formula(lat: float, lon: float) -> None:
    g = utm_grid(lat, lon)
    dl = math.radians(lon - g.central_meridian_deg)
    expected = math.degrees(math.atan(math.tan(dl) * math.sin(math.radians(lat))))
    assert g.convergence_deg(lat, lon) == pytest.approx(expected, abs=2e-3)


@pytest.mark.parametrize("lat,lon", [(-33.86, 151.21), (60.0, 5.999), (0.01, 4.0)])
def test_enu_affine_is_the_exact_map_within_a_millimetre(lat: float, lon: float) -> None:
    o = GeoOrigin(lat, lon)
    g = utm_grid(lat, lon)
    a = g.enu_affine(o, (-20.0, -10.0, 80.0, 60.0))
    assert a.max_residual_m < 1e-3
    assert a.rotation_deg == pytest.approx(g.convergence_deg(lat, lon), abs=1e-3)
    assert a.scale == pytest.approx(g.scale_factor(lat, lon), abs=1e-6)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-20, 80, 30), rng.uniform(-10, 60, 30)
    e, n = g.enu_to_grid(o, x, y)
    ea, na = a.apply(x, y)
    assert np.max(np.hypot(ea - e, na - n)) < 1e-3
    lat2, lon2 = g.to_geodetic(*g.to_grid(lat, lon))
    assert float(lat2) == pytest.approx(lat, abs=1e-9) and float(lon2) == pytest.approx(lon, abs=1e-9)
