"""The re-plan for vehicles: QGroundControl's .plan has the fields of its documented schema and
reads back as a mission (count, commands, frames, order, positions); the QGC WPL 110 text parses
line by line; the MOOS behaviour's points are the UTM-grid offsets from the origin (or ENU
without one). Positions against PROJ's topocentric conversion and pyproj's UTM, not the code's."""
from __future__ import annotations

import json

import numpy as np
import pytest
from pyproj import Transformer

from replay.geo import GeoOrigin
from replay.geo.reference import GeoReference
from replay.output.vehicle_exports import moos_text, qgc_plan, route_of, wpl_text

ORIGIN = (-33.86, 151.21)
WAYPOINTS = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.8], [0.0, 0.8], [0.0, 1.6], [10.0, 1.6]])
CAMERA = np.array([True, True, False, True, True, True])     # off from waypoint 2 to 3
SEGMENT = ["flown"] * 4 + ["extension"] * 2


def route(kind: str = "terrain"):
    return route_of(WAYPOINTS, CAMERA, SEGMENT, 0.3, kind, 1.5, "test", 0.2)


def geo() -> GeoReference:
    return GeoReference.at(GeoOrigin(*ORIGIN))


def lat_lon(x: float, y: float) -> tuple[float, float]:
    tr = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={ORIGIN[0]} +lon_0={ORIGIN[1]} +h_0=0")
    lon, lat, _ = tr.transform(x, y, 0.0, direction="INVERSE")
    return float(lat), float(lon)


# The mission expected: each waypoint (16), the camera trigger (206) after the waypoint where the
# camera state changes: on at 0, off at 2, on at 3, off at the last waypoint.
EXPECTED: list[tuple[int, int | str]] = [(16, 0), (206, "on"), (16, 1), (16, 2), (206, "off"), (16, 3),
                                         (206, "on"), (16, 4), (16, 5), (206, "off")]


def test_plan_has_qgcs_schema_fields() -> None:
    plan = json.loads(qgc_plan(route(), geo()))
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and isinstance(plan["groundStation"], str)
    m = plan["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 3 and m["vehicleType"] == 12
    assert m["cruiseSpeed"] == 0.2 and m["hoverSpeed"] == 0.2
    assert m["plannedHomePosition"] == [ORIGIN[0], ORIGIN[1], 0]
    assert plan["geoFence"] == {"version": 2, "circles": [], "polygons": []}
    assert plan["rallyPoints"] == {"version": 2, "points": []}
    for item in m["items"]:
        assert item["type"] == "SimpleItem" and item["autoContinue"] is True
        assert set(item) == {"type", "autoContinue", "doJumpId", "command", "frame", "params"}
        assert len(item["params"]) == 7


def test_plan_loads_as_the_mission() -> None:
    items = json.loads(qgc_plan(route(), geo()))["mission"]["items"]
    assert [it["doJumpId"] for it in items] == list(range(1, len(EXPECTED) + 1))
    got: list[tuple[int, int | str]] = []
    for it in items:
        if it["command"] == 16:
            k = sum(1 for c, _ in got if c == 16)
            got.append((16, k))
            assert it["frame"] == 10                                  # altitude above the seabed
            hold, accept, pass_r, yaw, lat, lon, alt = it["params"]
            assert (hold, pass_r, yaw, alt) == (0, 0, None, 1.5) and accept > 0
            want = lat_lon(*WAYPOINTS[k])
            assert (lat, lon) == pytest.approx(want, abs=2e-9)
        else:
            assert it["command"] == 206 and it["frame"] == 2
            got.append((206, "on" if it["params"][0] > 0 else "off"))
            assert it["params"][0] in (0.3, 0)
    assert got == EXPECTED


def test_depth_mode_is_frame_3_with_negative_altitude() -> None:
    items = json.loads(qgc_plan(route("depth"), geo()))["mission"]["items"]
    navs = [it for it in items if it["command"] == 16]
    assert all(it["frame"] == 3 and it["params"][6] == -1.5 for it in navs)


def test_wpl_parses_line_by_line() -> None:
    lines = wpl_text(route(), geo()).splitlines()
    assert lines[0] == "QGC WPL 110"
    rows = [ln.split("\t") for ln in lines[1:]]
    assert all(len(r) == 12 for r in rows)
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    home = rows[0]
    assert (home[1], home[2], home[3]) == ("1", "0", "16")
    assert (float(home[8]), float(home[9])) == pytest.approx(ORIGIN, abs=1e-9)
    body = [(int(r[3]), r) for r in rows[1:]]
    assert [c for c, _ in body] == [c for c, _ in EXPECTED]
    navs = [r for c, r in body if c == 16]
    for k, r in enumerate(navs):
        assert int(r[1]) == 0 and int(r[2]) == 10 and float(r[10]) == 1.5 and r[11] == "1"
        assert (float(r[8]), float(r[9])) == pytest.approx(lat_lon(*WAYPOINTS[k]), abs=2e-9)


def _points(text: str) -> np.ndarray:
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("points"))
    body = line.split("pts={", 1)[1].rstrip("}")
    return np.array([[float(v) for v in p.split(",")] for p in body.split(":")])


def test_moos_points_are_utm_offsets_from_the_origin() -> None:
    text = moos_text(route(), geo(), "m.mcap")
    assert "Behavior = BHV_Waypoint" in text and f"LatOrigin = {ORIGIN[0]:.9f}" in text
    utm = Transformer.from_crs("EPSG:4326", "EPSG:32756", always_xy=True)
    e0, n0 = utm.transform(ORIGIN[1], ORIGIN[0])
    want = []
    for x, y in WAYPOINTS:
        lat, lon = lat_lon(x, y)
        e, n = utm.transform(lon, lat)
        want.append((e - e0, n - n0))
    assert _points(text) == pytest.approx(np.array(want), abs=1.5e-3)
    # grid axes: turned by the convergence (about 1 degree here) from ENU
    assert not np.allclose(_points(text), WAYPOINTS, atol=0.05)
    assert "camera off from point 2" in text and "camera on from point 3" in text


def test_moos_without_an_origin_is_local_enu_left_to_fill_in() -> None:
    text = moos_text(route(), GeoReference(None, None, "none"), "m.mcap")
    assert "LatOrigin = <fill in>" in text
    assert _points(text) == pytest.approx(WAYPOINTS, abs=1e-3)
