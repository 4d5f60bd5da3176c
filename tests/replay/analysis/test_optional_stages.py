"""Degrade, don't die: a stage after the flown bound that raises is recorded in the report
(`stages`, and its own block's `status` / `reason`), warned about, and every other output is
written, with exit code 0 (through the real command, in this process so that the stage can be
made to fail). A stage that needs the failed one's result is skipped or falls back."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

import replay.analysis.stages as S
from replay.cli import main
from replay.errors import MissingDataError

from mission_logs import small_mission

pytestmark = pytest.mark.e2e

OUTPUTS = ("report.json", "nodes.csv", "waypoints.csv", "png", "rrd", "mosaic.png", "mosaic.pgw")


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    return small_mission(tmp_path_factory.mktemp("optional") / "m.mcap")


def run(log: Path, out: Path) -> tuple[int, dict]:
    code = main([str(log), "--out", str(out), "--quiet", "--suggest-max-std", "0.05"])
    return code, json.loads((out / "m.report.json").read_text())


def fail_with(exc: Exception):
    def raising(*args, **kwargs):
        raise exc
    return raising


@pytest.mark.parametrize("function,stage,key", [
    ("estimate_slam", "slam", "slam"),
    ("compare_ground_truth", "ground truth", "ground_truth"),
    ("check_mount", "camera mount", "camera"),
    ("replan_survey", "featureless + re-plan", "replanned"),
    ("bound_replanned", "crlb re-planned", "replanned"),
    ("build_mosaic", "mosaic", "mosaic"),
    ("suggest_plan", "design sweep", "suggestion"),
])
def test_a_failing_stage_leaves_every_other_output_written(log, tmp_path, monkeypatch, function: str, stage: str,
                                                            key: str) -> None:
    monkeypatch.setattr(S, function, fail_with(RuntimeError(f"injected into {function}")))
    code, rep = run(log, tmp_path)
    assert code == 0
    for suffix in OUTPUTS:
        if not (function == "build_mosaic" and suffix.startswith("mosaic")):
            assert (tmp_path / f"m.{suffix}").stat().st_size > 0, suffix
    outcome = rep["stages"][stage]
    assert outcome["status"] == "failed" and outcome["reason"] == f"RuntimeError: injected into {function}"
    tb = outcome["traceback"].splitlines()
    assert outcome["input_problem"] is False and tb[0].startswith("Traceback") and tb[-1] == outcome["reason"]
    assert any("in raising" in line for line in tb)
    block = {"replanned": rep["replanned"] if function == "replan_survey" else rep["replanned"].get("bound"),
             "camera": rep["camera"].get("mount_yaw_measured")}.get(key, rep.get(key))
    assert block is not None and block["status"] == "failed" and block["reason"] == outcome["reason"]
    warning = next(w for w in rep["warnings"] if w.startswith(f"{stage}: failed"))
    assert "RuntimeError: injected" in warning and "bug in survey-replay" in warning
    others = {name: o["status"] for name, o in rep["stages"].items() if name != stage}
    expected = {name: "skipped" if (stage, name) == ("featureless + re-plan", "crlb re-planned") else "ok"
                for name in others}
    assert others == expected


def test_without_slam_the_mosaic_and_ground_truth_use_dead_reckoning(log, tmp_path, monkeypatch) -> None:
    """An input problem (a replay.errors exception) is said as such: no traceback, no bug."""
    monkeypatch.setattr(S, "estimate_slam", fail_with(MissingDataError("cannot solve the flown pose graph: test")))
    code, rep = run(log, tmp_path)
    assert code == 0
    assert rep["stages"]["slam"] == {"status": "failed", "input_problem": True,
                                     "reason": "MissingDataError: cannot solve the flown pose graph: test"}
    warning = next(w for w in rep["warnings"] if w.startswith("slam: failed"))
    assert "bug" not in warning
    assert rep["mosaic"]["poses"].startswith("dead reckoning")
    gt = rep["ground_truth"]
    assert gt["available"] and gt["slam"] is None and gt["dead_reckoning"]["rms_error_m"] > 0
    rows = list(csv.DictReader((tmp_path / "m.nodes.csv").open()))
    assert all(r["slam_x"] == "" and r["slam_error_m"] == "" for r in rows)
    assert any(r["dr_error_m"] != "" for r in rows)


def test_when_every_stage_runs_each_says_ok(log, tmp_path) -> None:
    code, rep = run(log, tmp_path)
    assert code == 0
    assert rep["stages"] == {name: {"status": "ok"} for name in
                             ("slam", "ground truth", "camera mount", "coverage", "featureless + re-plan",
                              "crlb re-planned", "mosaic", "design sweep")}
    for key in ("slam", "ground_truth", "replanned", "mosaic", "suggestion"):
        assert rep[key]["status"] == "ok", key
    rows = list(csv.DictReader((tmp_path / "m.waypoints.csv").open()))
    assert rows
