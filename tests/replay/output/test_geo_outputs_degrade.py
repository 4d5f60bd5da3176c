"""The geo outputs and vehicle exports when a stage after the flown bound fails: the files that
do not need the failed result are still written, the exports that need the re-plan are skipped
with a warning, and the report says which stage failed."""
from __future__ import annotations

import json

import pytest

import replay.analysis.stages as S
from replay import AnalysisConfig, OutputConfig, analyse

from repo import SAMPLE

pytestmark = pytest.mark.e2e      # whole analyses of the sample mission

EXPORTS = ("qgc", "wpl", "moos", "geojson", "kml")


def run(tmp_path, monkeypatch, stage: str) -> tuple[dict, set[str]]:
    def fails(*args, **kwargs):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(S, stage, fails)
    config = AnalysisConfig(log=SAMPLE, origin=(41.53, -70.67), mosaic_resolution_m=None)
    outcome = analyse(config, OutputConfig(out_dir=tmp_path, record=False, png=False, quiet=True, exports=EXPORTS))
    report = json.loads(outcome.paths.report.read_text())
    return report, {p.name for p in tmp_path.iterdir()}


def test_a_failed_replan_skips_the_vehicle_exports_and_keeps_the_gis_files(tmp_path, monkeypatch) -> None:
    report, files = run(tmp_path, monkeypatch, "replan_survey")
    assert report["stages"]["featureless + re-plan"]["status"] == "failed"
    assert report["stages"]["crlb re-planned"]["status"] == "skipped"
    assert {"mission.geojson", "mission.kml", "mission.nodes.csv", "mission.waypoints.csv"} <= files
    assert not files & {"mission.plan", "mission.waypoints", "mission.bhv"}
    assert any("--export: no re-planned survey" in w for w in report["warnings"])
    layers = {f["properties"]["layer"] for f in json.loads((tmp_path / "mission.geojson").read_text())["features"]}
    assert "flown_track" in layers and "featureless_region" not in layers


def test_a_failed_slam_still_writes_every_geo_file(tmp_path, monkeypatch) -> None:
    report, files = run(tmp_path, monkeypatch, "estimate_slam")
    assert report["stages"]["slam"]["status"] == "failed"
    assert report["coverage"]["checked"]
    assert {"mission.geojson", "mission.kml", "mission.plan", "mission.waypoints", "mission.bhv"} <= files
    layers = {f["properties"]["layer"] for f in json.loads((tmp_path / "mission.geojson").read_text())["features"]}
    assert "slam_track" not in layers and "flown_track" in layers
