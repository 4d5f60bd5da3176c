"""LAT,LON parsing and the checks every origin passes."""
from __future__ import annotations

import math

import pytest

from replay.geo import GeoOrigin, OriginError, check_lat_lon, parse_lat_lon


def test_parse_a_southern_origin() -> None:
    assert parse_lat_lon("-33.86,151.21") == (-33.86, 151.21)
    assert parse_lat_lon(" 60.5 , -3 ") == (60.5, -3.0)


@pytest.mark.parametrize("text", ["91,0", "-90.5,3", "10,181", "10,-180.01", "nan,3", "0,0", "1,2,3", "a,b", "12"])
def test_bad_origins_are_refused(text: str) -> None:
    with pytest.raises(OriginError):
        parse_lat_lon(text)


def test_edges_of_the_range_are_accepted() -> None:
    check_lat_lon(90.0, 180.0)
    check_lat_lon(-90.0, -180.0)
    check_lat_lon(0.0, 1e-9)


def test_origin_record() -> None:
    o = GeoOrigin(-33.86, 151.21, math.nan, "navsat", "/gps/fix", 0.0, (0.1, -0.2), "why")
    assert o.height_m == 0.0
    d = o.as_dict()
    assert d["source"] == "navsat" and d["topic"] == "/gps/fix" and d["offset_to_node0_m"] == [0.1, -0.2]
    with pytest.raises(OriginError):
        GeoOrigin(0.0, 0.0)
    with pytest.raises(ValueError):
        GeoOrigin(1.0, 1.0, source="guess")
