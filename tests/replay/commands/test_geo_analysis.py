"""`survey-replay LOG` with a geodetic origin, end to end on a simulated mission with a known
coverage holiday (images lost mid-line): the lat/lon columns, the GeoJSON (RFC 7946), the KML,
the .plan, the GeoTIFF and the holiday's area against independent derivations."""
from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

from replay.cli import main

pytestmark = pytest.mark.e2e      # whole analyses of simulated missions

ORIGIN = (-33.86, 151.21)
# 80 images 0.3 m apart on 5 m lines 0.8 m apart, no current nor heading wander (footprints
# along the lines) and quiet sensors (the estimate within a few mm of the truth, so the truth's
# geometry is the estimate's); images 26..33 lost on the second line (y = 0.8 m, flown westwards).
SIM = ["--nodes", "80", "--line-length", "5", "--image-size", "320x240", "--current", "0,0",
       "--heading-wander", "0", "--sigma-v", "0.002", "--sigma-h", "0.05", "--drop-images", "26:33",
       "--origin", f"{ORIGIN[0]},{ORIGIN[1]}", "--quiet"]
D, H, L, Z, FOV, W, HPX = 0.3, 0.8, 5.0, 1.5, 40.0, 320, 240


def expected_holiday() -> tuple[float, tuple[float, float]]:
    """(area m^2, centre) of the gap: along the line, between the footprints of images 25 and
    34 (C_thresh long along the track, the image width); across, between the neighbouring
    lines' footprints (C_thresh H / W wide) within the line's band (h / 2 either side)."""
    c = 2 * Z * math.tan(math.radians(FOV) / 2)
    b = c * HPX / W
    x_of = lambda k: L - (k * D - (L + H))            # second line: from x = L back to 0
    along = (x_of(25) - c / 2) - (x_of(34) + c / 2)
    half_band = 0.5 * min(H, b)
    across = min(H + half_band, H + H - b / 2) - max(H - half_band, b / 2)
    return along * across, (0.5 * (x_of(25) + x_of(34)), H)


def lat_lon(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tr = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={ORIGIN[0]} +lon_0={ORIGIN[1]} +h_0=0")
    lon, lat, _ = tr.transform(x, y, np.zeros_like(x), direction="INVERSE")
    return np.asarray(lat), np.asarray(lon)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("geo")
    assert main(["simulate", str(d / "m.mcap"), *SIM]) == 0
    assert main([str(d / "m.mcap"), "--out", str(d / "out"), "--no-rrd", "--quiet",
                 "--export", "qgc,wpl,moos,geojson,kml"]) == 0
    return d / "out", json.loads((d / "out" / "m.report.json").read_text())


def test_origin_from_the_simulated_fix(run) -> None:
    _, rep = run
    o = rep["geo"]["origin"]
    assert o["source"] == "navsat" and o["topic"] == "/gps/fix" and o["fix_time_s"] == 0.0
    # the fix is at the vehicle's position 1 s before node 0; dead reckoning brings it back
    lat, lon = lat_lon(np.array([0.0]), np.array([0.0]))
    assert o["lat_deg"] == pytest.approx(lat[0], abs=5e-8) and o["lon_deg"] == pytest.approx(lon[0], abs=5e-8)
    assert rep["geo"]["utm"]["epsg"] == 32756


def test_lat_lon_columns(run) -> None:
    out, rep = run
    rows = list(csv.DictReader((out / "m.nodes.csv").open()))
    assert list(rows[0])[-2:] == ["lat", "lon"]
    x, y = np.array([[float(r["x"]), float(r["y"])] for r in rows]).T
    lat, lon = lat_lon(x, y)
    got = np.array([[float(r["lat"]), float(r["lon"])] for r in rows])
    o = rep["geo"]["origin"]
    # the origin is node 0's (within 5e-8 deg of the true one); the offsets are PROJ's
    assert np.allclose(got[:, 0] - (lat - lat[0] + o["lat_deg"]), 0, atol=2e-9)
    assert np.allclose(got[:, 1] - (lon - lon[0] + o["lon_deg"]), 0, atol=2e-9)
    wp = list(csv.DictReader((out / "m.waypoints.csv").open()))
    assert all(r["lat"] and r["lon"] for r in wp)


def _ring_ok(ring: list) -> None:
    assert len(ring) >= 4 and ring[0] == ring[-1]
    p = np.array(ring)
    area2 = np.dot(p[:-1, 0], p[1:, 1]) - np.dot(p[1:, 0], p[:-1, 1])
    assert area2 > 0                                          # exterior ring counter-clockwise


def test_geojson_is_rfc7946(run) -> None:
    out, _ = run
    doc = json.loads((out / "m.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    layers = set()
    for f in doc["features"]:
        assert f["type"] == "Feature" and set(f) >= {"geometry", "properties"}
        p, g = f["properties"], f["geometry"]
        layers.add(p["layer"])
        assert {"segment", "featureless"} <= set(p)
        assert g["type"] in ("Point", "LineString", "Polygon")
        pts = ([g["coordinates"]] if g["type"] == "Point" else g["coordinates"] if g["type"] == "LineString"
               else [c for ring in g["coordinates"] for c in ring])
        for lon, lat in pts:                                  # lon, lat order
            assert 151.2 < lon < 151.3 and -33.9 < lat < -33.8
        if g["type"] == "Polygon":
            _ring_ok(g["coordinates"][0])
        if g["type"] == "LineString":
            assert len(g["coordinates"]) >= 2
    assert {"flown_track", "slam_track", "image_footprint", "holiday", "replanned_survey",
            "replanned_waypoint"} <= layers
    fp = [f for f in doc["features"] if f["properties"]["layer"] == "image_footprint"]
    assert len(fp) == 80 - 8 and all(f["properties"]["std_m"] > 0 for f in fp)


def test_kml_has_the_same_features(run) -> None:
    out, _ = run
    doc = json.loads((out / "m.geojson").read_text())
    root = ET.parse(out / "m.kml").getroot()
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = root.findall(".//k:Placemark", ns)
    assert len(marks) == len(doc["features"])
    coords = marks[0].find(".//k:coordinates", ns)
    assert coords is not None and coords.text is not None
    first = coords.text.split()[0].split(",")
    assert float(first[0]) == pytest.approx(doc["features"][0]["geometry"]["coordinates"][0][0])


def test_plan_and_wpl_load(run) -> None:
    out, rep = run
    plan = json.loads((out / "m.plan").read_text())
    items = plan["mission"]["items"]
    navs = [it for it in items if it["command"] == 16]
    assert len(navs) == rep["geo"]["outputs"]["route"]["waypoints"]
    assert all(it["frame"] == 10 and it["params"][6] == pytest.approx(Z, abs=0.01) for it in navs)
    lines = (out / "m.waypoints").read_text().splitlines()
    assert lines[0] == "QGC WPL 110" and len(lines) == len(items) + 2
    assert "BHV_Waypoint" in (out / "m.bhv").read_text()


def test_geotiff_opens_in_the_utm_zone(run) -> None:
    rasterio = pytest.importorskip("rasterio")
    out, rep = run
    with rasterio.open(out / "m.mosaic.tif") as ds:
        assert ds.crs.to_epsg() == 32756 and ds.count == 2
        e, n = ds.transform @ (0, 0)
        assert e == pytest.approx(rep["geo"]["outputs"]["geotiff"]["top_left_easting_m"])


def test_the_lost_images_are_a_holiday(run) -> None:
    _, rep = run
    cov = rep["coverage"]
    assert cov["checked"] and cov["holiday_count"] >= 1
    area, centre = expected_holiday()
    h = cov["holidays"][0]
    assert h["area_m2"] == pytest.approx(area, rel=0.10)
    assert np.hypot(*(np.array(h["centroid_m"]) - centre)) < 0.1
    assert cov["holiday_infill"]["holidays"] == cov["holiday_count"]


def test_the_replan_passes_over_the_holiday(run) -> None:
    out, rep = run
    rows = list(csv.DictReader((out / "m.waypoints.csv").open()))
    passes = [r for r in rows if r["segment"] == "holiday"]
    assert len(passes) == rep["coverage"]["holiday_infill"]["waypoints"] >= 2
    h = rep["coverage"]["holidays"][0]
    x0, y0, x1, y1 = h["bbox_m"]
    ys = {round(float(r["y"]), 3) for r in passes}
    assert all(y0 <= y <= y1 for y in ys)                     # the lines run inside the holiday across
    xs = [float(r["x"]) for r in passes]
    assert min(xs) < x0 and max(xs) > x1                      # and beyond it along
    assert [r["camera"] for r in passes][-1] == "off" and passes[0]["camera"] == "on"


def test_depth_exports_take_the_logged_depth(tmp_path: Path) -> None:
    log = tmp_path / "d.mcap"
    assert main(["simulate", str(log), "--nodes", "30", "--line-length", "2", "--image-size", "160x120",
                 "--vehicle-depth", "12.5", "--quiet"]) == 0
    assert main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--no-mosaic", "--quiet",
                 "--origin", "-33.86,151.21", "--export", "qgc,wpl", "--export-altitude", "depth"]) == 0
    rep = json.loads((tmp_path / "o" / "d.report.json").read_text())
    assert rep["input"]["topics"] is not None
    route = rep["geo"]["outputs"]["route"]
    assert route["altitude"] == "depth" and route["altitude_m"] == 12.5 and route["frame"] == 3
    assert "/depth" in route["altitude_source"]
    items = json.loads((tmp_path / "o" / "d.plan").read_text())["mission"]["items"]
    assert all(it["frame"] == 3 and it["params"][6] == -12.5 for it in items if it["command"] == 16)
    rows = [ln.split("\t") for ln in (tmp_path / "o" / "d.waypoints").read_text().splitlines()[2:]]
    assert all(float(r[10]) == -12.5 for r in rows if r[3] == "16")
