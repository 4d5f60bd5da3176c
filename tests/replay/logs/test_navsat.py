"""The navsat role: NavSatFix fixes and declared origins (geographic_msgs) are detected, ranked,
read in every format, and shown by `info`; `simulate --origin` writes a fix at the surface and
no-fix NaN messages under water."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer

from replay.commands.info import info_dict
from replay.logs import types as T
from replay.logs.logfile import inspect_log, open_log, read_survey
from replay.logs.selection import TopicSelection
from replay.sim.mission import FIX_PERIOD_S, MissionConfig, plan_mission
from replay.sim.writers import write_mission

from log_fixtures import T0, basic_log, header, write_log

ORIGIN = (-33.86, 151.21)
CFG = MissionConfig(nodes=20, line_length=2.0, d=0.25, h=0.5, image_size=(64, 48), origin=ORIGIN, seed=2)


def geodetic_of_enu(lat0: float, lon0: float, x: float, y: float) -> tuple[float, float]:
    """PROJ's topocentric conversion, inverted: an implementation other than pymap3d's."""
    tr = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0=0")
    lon, lat, _ = tr.transform(x, y, 0.0, direction="INVERSE")
    return float(lat), float(lon)


@pytest.mark.parametrize("name", ["m.mcap", "m.bag", "m"])
def test_simulated_fixes_in_every_format(tmp_path: Path, name: str) -> None:
    log = write_mission(CFG, tmp_path / name).path
    survey = read_survey(log)
    f = survey.navsat
    assert survey.roles.navsat == "/gps/fix" and f is not None and f.kind == "navsat"
    plan = plan_mission(CFG)
    assert len(f.t) == len(plan.fix_t)
    assert f.t[0] == 0.0                                   # the log's first message: at the surface
    assert np.allclose(np.diff(f.t[1:]), FIX_PERIOD_S)
    lat, lon = geodetic_of_enu(*ORIGIN, *plan.fix_xy[0])
    assert f.lat[0] == pytest.approx(lat, abs=1e-10) and f.lon[0] == pytest.approx(lon, abs=1e-10)
    assert f.status[0] == 0 and np.all(f.status[1:] == -1)
    assert np.all(np.isnan(f.lat[1:])) and np.all(np.isnan(f.lon[1:]))


def test_no_origin_no_fix_topic(tmp_path: Path) -> None:
    cfg = MissionConfig(nodes=6, line_length=1.0, d=0.25, h=0.5, image_size=(32, 24))
    log = write_mission(cfg, tmp_path / "m.mcap").path
    assert inspect_log(log).roles.navsat is None
    assert read_survey(log).navsat is None


def _geo_log(with_origin_topic: bool) -> list:
    log = basic_log(4)
    fixes = [(T0 + k * 500_000_000, {"header": header(T0 + k * 500_000_000, "gps"), "status": {"status": 0},
                                     "latitude": 59.9 + 1e-5 * k, "longitude": 10.7, "altitude": 3.0})
             for k in range(3)]
    log.append(("/gps/fix", T.NAVSAT, fixes))
    if with_origin_topic:
        log.append(("/datum", T.GEOPOSE_STAMPED, [(T0 + 100_000_000, {
            "header": header(T0 + 100_000_000, "map"),
            "pose": {"position": {"latitude": 60.1, "longitude": 10.5, "altitude": 1.0},
                     "orientation": {"w": 1.0}}})]))
    return log


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_a_declared_origin_ranks_over_fixes(tmp_path: Path, fmt: str) -> None:
    path = write_log(tmp_path / ("g.bag" if fmt == "ros1" else "g.mcap" if fmt == "mcap" else "g"), fmt,
                     _geo_log(True))
    info = inspect_log(path)
    assert info.roles.navsat == "/datum"
    d = info_dict(info)
    assert d["roles"]["navsat"] == "/datum"
    assert {t["name"]: t["role"] for t in d["topics"]}["/datum"] == "navsat"
    assert any(n.startswith("navsat: chose /datum") for n in d["notes"])
    f = read_survey(path).navsat
    assert f is not None
    assert f.kind == "origin_topic" and (f.lat[0], f.lon[0], f.height[0]) == (60.1, 10.5, 1.0)


def test_fixes_alone_and_the_topic_named(tmp_path: Path) -> None:
    path = write_log(tmp_path / "g.mcap", "mcap", _geo_log(False))
    f = read_survey(path).navsat
    assert f is not None
    assert f.kind == "navsat" and f.topic == "/gps/fix"
    assert np.allclose(f.lat, [59.9, 59.90001, 59.90002]) and np.all(f.height == 3.0)
    both = write_log(tmp_path / "b.mcap", "mcap", _geo_log(True))
    with open_log(both) as log:
        assert log.info(TopicSelection(navsat="/gps/fix")).roles.navsat == "/gps/fix"
    assert math.isfinite(f.t[0])


def test_info_table_shows_the_navsat_role(tmp_path: Path, capsys) -> None:
    from replay.cli import main

    log = write_mission(CFG, tmp_path / "m.mcap").path
    assert main(["info", str(log)]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if "/gps/fix" in line)
    assert "sensor_msgs/msg/NavSatFix" in row and "navsat" in row


def test_a_depth_topic_by_name(tmp_path: Path) -> None:
    log = basic_log(4)
    log.append(("/vehicle/depth", T.FLOAT64, [(T0 + k * 200_000_000, {"data": 10.0 + 0.1 * k}) for k in range(5)]))
    log.append(("/battery/voltage", T.FLOAT64, [(T0, {"data": 16.0})]))
    path = write_log(tmp_path / "d.mcap", "mcap", log)
    info = inspect_log(path)
    assert info.roles.depth == "/vehicle/depth"
    assert info_dict(info)["roles"]["depth"] == "/vehicle/depth"
    d = read_survey(path).depth
    assert d is not None
    assert d.topic == "/vehicle/depth" and np.allclose(d.depth, 10.0 + 0.1 * np.arange(5))
    with open_log(path) as lf:
        assert lf.info(TopicSelection(depth="/battery/voltage")).roles.depth == "/battery/voltage"
