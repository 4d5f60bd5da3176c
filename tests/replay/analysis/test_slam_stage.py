"""End to end: the SLAM and ground-truth stages on a small simulated log (80 images, 640x480,
tracklines 0.5 m apart so that cross-track links are measured), through every sink.

The simulator puts each image exactly on the node of crlb.survey.boustrophedon(d, h, n, L)
and writes that pose as ground truth, so the truth columns are checked against the plan; the
errors and NEES of the report are recomputed here from the CSV columns; and without ground
truth the report and CSV say so instead of inventing numbers.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crlb import boustrophedon

pytestmark = pytest.mark.e2e

RERUN = Path(sys.executable).parent / "rerun"
SIM = dict(nodes=80, d=0.3, h=0.5, line_length=5.0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    from replay import AnalysisConfig, OutputConfig, analyse
    from replay.cli import main

    d = tmp_path_factory.mktemp("slam")
    log = d / "sim.mcap"
    assert main(["simulate", str(log), "--nodes", str(SIM["nodes"]), "--d", str(SIM["d"]), "--h", str(SIM["h"]),
                 "--line-length", str(SIM["line_length"]), "--image-size", "640x480", "--seed", "3",
                 "--quiet"]) == 0
    out = {}
    for frame in ("world", "body"):
        o = analyse(AnalysisConfig(log=log, camera_frame=frame),
                    OutputConfig(out_dir=d / frame, quiet=True, png=frame == "world", record=frame == "world"))
        out[frame] = o
    return out


def _rows(outcome) -> list[dict]:
    return list(csv.DictReader(Path(outcome.paths.nodes_csv).open()))


def _col(rows: list[dict], name: str) -> np.ndarray:
    return np.array([float(r[name]) if r[name] != "" else np.nan for r in rows])


def test_slam_report_and_csv(runs) -> None:
    o = runs["world"]
    rep = json.loads(Path(o.paths.report).read_text())
    assert rep == json.loads(json.dumps(o.report))             # the file is the report
    sl = rep["slam"]
    assert sl["solver"]["success"] and sl["solver"]["status"] > 0 and sl["solver"]["iterations"] >= 1
    assert sl["links"] == rep["flown"]["links_measured"] > 50
    assert sl["outliers"]["count"] == len(sl["outliers"]["links"])
    assert sl["links_used"] == sl["links"] - sl["outliers"]["count"]
    assert {"slam", "ground truth"} <= set(rep["timings_s"])
    rows = _rows(o)
    slam_xy = np.column_stack([_col(rows, "slam_x"), _col(rows, "slam_y")])
    assert np.all(np.isfinite(slam_xy))
    # each left-out link counts at both of its nodes
    assert _col(rows, "slam_outlier_links").sum() == 2 * sl["outliers"]["count"]


def test_ground_truth_errors_nees_and_alignment(runs) -> None:
    o = runs["world"]
    gt = o.report["ground_truth"]
    n = o.report["flown"]["nodes"]
    assert gt["available"] and gt["nodes_with_truth"] == n and gt["nodes_compared"] == n - 1
    rows = _rows(o)
    truth = np.column_stack([_col(rows, "truth_x"), _col(rows, "truth_y")])
    plan = boustrophedon(SIM["d"], SIM["h"], SIM["nodes"], line_length=SIM["line_length"])
    np.testing.assert_allclose(truth, plan[:, :2], atol=1e-6)  # the simulator's ground truth
    slam = np.column_stack([_col(rows, "slam_x"), _col(rows, "slam_y")])
    dr = np.column_stack([_col(rows, "x"), _col(rows, "y")])
    e_slam = np.linalg.norm(slam - slam[0] - truth, axis=1)      # gauge at node 0
    e_dr = np.linalg.norm(dr - dr[0] - truth, axis=1)
    np.testing.assert_allclose(_col(rows, "slam_error_m"), e_slam, rtol=1e-4, atol=2e-6)
    np.testing.assert_allclose(_col(rows, "dr_error_m"), e_dr, rtol=1e-4, atol=2e-6)
    rms = lambda e: math.sqrt(np.mean(e[1:] ** 2))
    assert gt["slam"]["rms_error_m"] == pytest.approx(rms(e_slam), rel=1e-3)
    assert gt["dead_reckoning"]["rms_error_m"] == pytest.approx(rms(e_dr), rel=1e-3)
    assert gt["slam"]["rms_error_m"] < 0.5 * gt["dead_reckoning"]["rms_error_m"]
    q = _col(rows, "slam_nees")
    assert math.isnan(q[0]) and np.all(np.isfinite(q[1:]))        # node 0 is the anchor
    assert gt["slam"]["mean_nees"] == pytest.approx(np.mean(q[1:]), rel=1e-4)
    assert gt["slam"]["fraction_inside_95"] == pytest.approx(np.mean(q[1:] <= 5.991464547), abs=1e-9)
    std = _col(rows, "std_m")
    assert gt["slam"]["rms_crlb_std_m"] >= math.sqrt(np.mean(std[1:] ** 2)) * 0.999   # trace >= major axis^2


def test_body_frame_bound_is_met_on_the_simulated_log(runs) -> None:
    # The registration measures a body-frame bearing: with the body-frame model the estimate
    # has errors the size and shape of its CRLB (the world-frame model's cross-track axis
    # assumes a perfectly known heading, docs/model.md).
    world, body = runs["world"].report["ground_truth"]["slam"], runs["body"].report["ground_truth"]["slam"]
    assert body["mean_nees"] < 4.0 and body["fraction_inside_95"] >= 0.8
    assert body["rms_error_over_rms_crlb_std"] < 1.5
    assert body["mean_nees"] < world["mean_nees"]
    assert runs["body"].report["model"]["camera_frame"] == "body"


def test_recording_and_picture_hold_the_estimate(runs) -> None:
    o = runs["world"]
    rrd = Path(o.paths.rrd)
    v = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0 and "1 file verified" in v.stdout + v.stderr
    p = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(rrd)], capture_output=True, text=True, timeout=120)
    for entity in ("/world/slam/path", "/world/truth/path", "/plots/error/slam", "/plots/error/dead_reckoning",
                   "/plots/error/crlb", "/plots/nees/slam", "/plots/nees/ellipse_95"):
        assert f"- {entity} -" in p.stdout, entity
    assert Path(o.paths.png).stat().st_size > 10_000


def test_without_ground_truth_the_outputs_say_so(runs, tmp_path: Path) -> None:
    from replay.output.csvs import write_nodes_csv
    from replay.output.report import report_body
    from replay.output.tables import slam_lines

    a = runs["world"].analysis
    bare = dataclasses.replace(a, ground_truth=None)
    body = report_body(bare, runs["world"].paths)
    assert body["ground_truth"]["available"] is False
    assert "no ground-truth topic" in body["ground_truth"]["reason"]
    assert "slam" in body and body["slam"]["solver"]["success"]
    assert any("ground truth: not available" in line for line in slam_lines(body))
    path = write_nodes_csv(tmp_path / "n.csv", bare)
    rows = list(csv.DictReader(path.open()))
    assert all(r["truth_x"] == r["slam_error_m"] == r["slam_nees"] == "" for r in rows)
    assert all(r["slam_x"] != "" for r in rows)
