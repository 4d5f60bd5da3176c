"""Geo options through the real parser, and bad geo input: a clear message and exit 2 (a bad
option) or 4 (the log lacks an origin that geographic exports need), a warning and no geo files
where the analysis can go on; never a traceback."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from replay.cli import build_parser, main, normalise_argv
from replay.logs import types as T

from log_fixtures import T0, basic_log, header, write_log

pytestmark = pytest.mark.e2e      # whole analyses of simulated missions


def parse(*argv: str):
    return build_parser().parse_args(normalise_argv(list(argv)))


def test_a_southern_origin_as_typed() -> None:
    args = parse("m.mcap", "--origin", "-33.86,151.21")
    assert args.origin == (-33.86, 151.21)
    assert parse("m.mcap", "--origin=-33.86,-70.5").origin == (-33.86, -70.5)
    assert parse("m.mcap", "--origin", "-0.5,-0.25", "--export", "qgc,moos").export == ("qgc", "moos")


@pytest.mark.parametrize("value", ["-91,10", "45,181", "nan,10", "0,0", "45", "north,east"])
def test_bad_origin_exits_2(value: str, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["m.mcap", "--origin", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--origin" in err and "Traceback" not in err


@pytest.mark.parametrize("argv", [["--export", "kmz"], ["--export", ""], ["--export-altitude", "agl"]])
def test_bad_export_options_exit_2(argv: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["m.mcap", *argv])
    assert exc.value.code == 2 and argv[0] in capsys.readouterr().err


def _log(tmp_path: Path, fixes: list[tuple[float, float, float, int]] | None) -> Path:
    """basic_log (6 images, 1 s apart) with NavSatFix messages (t s, lat, lon, status)."""
    log = basic_log(6)
    if fixes is not None:
        log.append(("/gps/fix", T.NAVSAT, [(T0 + int(t * 1e9), {"header": header(T0 + int(t * 1e9), "gps"),
                                                                 "status": {"status": st}, "latitude": la,
                                                                 "longitude": lo}) for t, la, lo, st in fixes]))
    return write_log(tmp_path / "g.mcap", "mcap", log)


BAD_FIXES = {"NaN": [(0.0, float("nan"), float("nan"), 0)], "0,0": [(0.0, 0.0, 0.0, 0)],
             "no fix": [(0.0, 10.0, 20.0, -1)], "after the dive": [(3.0, 10.0, 20.0, 0), (4.0, 10.0, 20.0, 0)]}


@pytest.mark.parametrize("case", list(BAD_FIXES))
def test_a_bad_fix_is_a_warning_without_exports(tmp_path: Path, case: str) -> None:
    log = _log(tmp_path, BAD_FIXES[case])
    assert main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--quiet"]) == 0
    rep = json.loads((tmp_path / "o" / "g.report.json").read_text())
    assert rep["geo"]["available"] is False and "--origin" in rep["geo"]["reason"]
    assert sum("no origin from the log" in w for w in rep["warnings"]) == 1
    assert not (tmp_path / "o" / "g.geojson").exists()


@pytest.mark.parametrize("case", list(BAD_FIXES))
def test_a_bad_fix_with_geographic_exports_exits_4(tmp_path: Path, case: str, capsys) -> None:
    log = _log(tmp_path, BAD_FIXES[case])
    rc = main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--quiet", "--export", "qgc"])
    err = capsys.readouterr().err
    assert rc == 4 and "--origin" in err and "Traceback" not in err
    assert case.split()[0].lower() in err.lower() or "fix" in err


def test_the_option_overrides_a_bad_fix(tmp_path: Path) -> None:
    log = _log(tmp_path, BAD_FIXES["NaN"])
    assert main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--quiet", "--export", "kml",
                 "--origin", "-33.86,151.21"]) == 0
    rep = json.loads((tmp_path / "o" / "g.report.json").read_text())
    assert rep["geo"]["origin"]["source"] == "option" and (tmp_path / "o" / "g.kml").exists()


def test_no_origin_local_exports_written_geographic_skipped_once(tmp_path: Path) -> None:
    log = _log(tmp_path, None)
    assert main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--quiet",
                 "--export", "qgc,wpl,moos,geojson,kml"]) == 0
    out = tmp_path / "o"
    rep = json.loads((out / "g.report.json").read_text())
    named = [w for w in rep["warnings"] if "--origin" in w]
    assert len(named) == 1 and "qgc" in named[0] and "kml" in named[0]
    assert (out / "g.bhv").exists() and "<fill in>" in (out / "g.bhv").read_text()
    for suffix in (".plan", ".waypoints", ".geojson", ".kml", ".mosaic.tif"):
        assert not (out / f"g{suffix}").exists(), suffix
    assert (out / "g.nodes.csv").read_text().splitlines()[1].endswith(",,")     # lat, lon empty


def test_depth_altitude_without_a_depth_exits_4(tmp_path: Path, capsys) -> None:
    log = _log(tmp_path, None)
    rc = main([str(log), "--out", str(tmp_path / "o"), "--no-rrd", "--no-png", "--quiet", "--export", "moos",
               "--export-altitude", "depth", "--origin", "10,20"])
    assert rc == 4 and "--export-altitude" in capsys.readouterr().err
