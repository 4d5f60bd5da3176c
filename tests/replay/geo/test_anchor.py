"""Which fix becomes the origin: the last valid one at the surface, moved to node 0 by dead
reckoning; fixes that are NaN, 0,0, without a fix or only after the dive give none."""
from __future__ import annotations

import numpy as np
import pytest

from replay.geo import GeoOrigin
from replay.geo.anchor import Fixes, NoOrigin, dead_reckoned_offset, origin_from_fixes, valid_fixes
from replay.geo.frames import geodetic_to_enu


def fixes(t, lat, lon, status=None, kind="navsat") -> Fixes:
    t = np.asarray(t, float)
    return Fixes("/gps/fix", kind, t, np.asarray(lat, float), np.asarray(lon, float), np.zeros(len(t)),
                 np.zeros(len(t), int) if status is None else np.asarray(status))


def test_last_valid_fix_before_the_dive() -> None:
    f = fixes([0, 1, 2, 3, 50], [10.0, 10.1, np.nan, 10.3, 10.4], [20.0, 20.1, 20.2, 20.3, 20.4],
              status=[0, 0, 0, -1, 0])
    o = origin_from_fixes(f, dive_start_s=5.0, node0_s=5.0)
    assert (o.lat_deg, o.lon_deg, o.fix_time_s, o.source) == (10.1, 20.1, 1.0, "navsat")


def test_offset_to_node0_is_applied() -> None:
    f = fixes([0.0], [-33.86], [151.21])
    o = origin_from_fixes(f, 0.0, 10.0, offset_of=lambda a, b: (np.array([3.0, -4.0]), b - a))
    x, y, _ = geodetic_to_enu(GeoOrigin(-33.86, 151.21), o.lat_deg, o.lon_deg, 0.0)
    assert (float(x), float(y)) == pytest.approx((3.0, -4.0), abs=1e-6)


@pytest.mark.parametrize("lat,lon,status,why", [([np.nan], [np.nan], [0], "NaN"), ([0.0], [0.0], [0], "0,0"),
                                                ([10.0], [10.0], [-1], "no-fix"), ([95.0], [10.0], [0], "range")])
def test_invalid_fixes_give_no_origin(lat, lon, status, why) -> None:
    with pytest.raises(NoOrigin, match=why):
        origin_from_fixes(fixes([0.0], lat, lon, status), 5.0, 5.0)


def test_fixes_only_after_the_dive_give_no_origin() -> None:
    with pytest.raises(NoOrigin, match="after the dive"):
        origin_from_fixes(fixes([10.0, 11.0], [1.0, 1.0], [2.0, 2.0]), 5.0, 6.0)


def test_a_declared_origin_topic_is_node0_whatever_its_time() -> None:
    o = origin_from_fixes(fixes([30.0, 31.0], [np.nan, 45.0], [7.0, 7.5], kind="origin_topic"), 5.0, 6.0)
    assert (o.lat_deg, o.lon_deg, o.source, o.offset_m) == (45.0, 7.5, "origin_topic", (0.0, 0.0))


def test_valid_fix_counts() -> None:
    ok, counts = valid_fixes(fixes([0, 1, 2, 3], [np.nan, 0, 1, 1], [1, 0, 1, 200], [0, 0, -1, 0]))
    assert not ok.any()
    assert counts == {"not finite (NaN)": 1, "no-fix status": 1, "0,0": 1, "out of range": 1}


def test_dead_reckoned_offset_of_a_straight_run() -> None:
    # heading 90 deg (north) at 0.5 m/s forward for 4 s: 2 m north
    t = np.linspace(0.0, 4.0, 21)
    v = np.column_stack([np.full(21, 0.5), np.zeros(21), np.zeros(21)])
    off, covered = dead_reckoned_offset(0.0, 4.0, t, v, np.ones(21, bool), np.array([0.0, 4.0]),
                                        np.full(2, np.pi / 2))
    assert off == pytest.approx([0.0, 2.0], abs=1e-12) and covered == 4.0
