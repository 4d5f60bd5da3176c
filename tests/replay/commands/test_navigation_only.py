"""`survey-replay LOG --node-period S` on a DVL + IMU log without a camera, through the real
command: a node every S seconds, the dead-reckoning bound and the bound with every predicted
camera link, printed, recorded and explained in the report. Checked against hand derivations
for a straight line at constant speed and heading."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from replay import AnalysisConfig, OutputConfig, analyse

from log_fixtures import basic_log, navigation_log, write_log
from repo import ROOT

pytestmark = pytest.mark.e2e

RERUN = Path(sys.executable).parent / "rerun"
SIGMA_V, PING_S, TAU_S = 0.02, 0.2, 1.0        # --sigma-v; the fixture's ping period; the model's tau


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "replay.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("nav")
    log = write_log(d / "nav.mcap", "mcap", navigation_log())
    # the world frame: the predicted bound's hand derivation below is the paper's azimuth's
    p = cli(log, "--node-period", "1", "--sigma-v", SIGMA_V, "--camera-frame", "world", "--out", d / "out")
    assert p.returncode == 0, p.stderr
    return d / "out", p, json.loads((d / "out" / "nav.report.json").read_text())


def test_nodes_every_period(run):
    out, _, rep = run
    # The log starts with the first IMU message (20 ms): DVL valid 0.48 .. 60.28 s, heading
    # 0 .. 60.9 s, so nodes at 0.48, 1.48, ... 59.48 s
    rows = list(csv.DictReader((out / "nav.nodes.csv").open()))
    t = np.array([float(r["time"]) for r in rows])
    np.testing.assert_allclose(t, 0.48 + np.arange(60), atol=1e-9)
    assert rep["flown"]["nodes"] == 60
    # 0.5 m/s at yaw 0.3 rad: nodes 0.5 m apart on a straight line (the CSV has 6 decimals)
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    np.testing.assert_allclose(xy, np.outer(np.arange(60) * 0.5, [math.cos(0.3), math.sin(0.3)]), atol=1e-6)
    assert all(int(r["measured_links"]) == 0 and r["featureless"] == "0" for r in rows)


def test_dead_reckoning_bound_and_predicted_bound(run):
    _, _, rep = run
    f, fp = rep["flown"], rep["flown_predicted"]
    # The trapezoid integral of independent pings (variance sigma_v^2 tau / h each, weight h,
    # half at both ends) over T = 59 s has per-axis variance sigma_v^2 tau (T - h / 2); plus the
    # anchor's 1e-6 on node 0. The last node is the farthest: the max std.
    T = 59.0
    expected = math.sqrt(1e-6 + SIGMA_V ** 2 * TAU_S * (T - PING_S / 2))
    assert f["max_std_m"] == pytest.approx(expected, rel=1e-6)
    assert f["max_det_std_m"] == pytest.approx(expected, rel=1e-6)      # isotropic: det^(1/4) = std
    assert f["links_measured"] is None and f["camera_links"].startswith("none")
    # Predicted links: C_thresh = 2 * 2.0 m * tan(20 deg) = 1.456 m, nodes 0.5 m apart: pairs
    # with |i - j| <= 2, that is 59 + 58 = 117 links.
    c = 2 * 2.0 * math.tan(math.radians(20))
    assert rep["camera"]["c_thresh_m"] == pytest.approx(c, rel=1e-12)
    assert fp["links_predicted"] == f["links_predicted"] == 117
    # Collinear nodes: bearings carry no along-track information (d atan2(dy, dx) / d dx = 0 on
    # the line), so the along-track std, the semi-major axis, is the dead-reckoning one; across
    # track the links pin the line, so the determinant reading falls far below it.
    assert fp["max_std_m"] == pytest.approx(expected, rel=1e-6)
    assert fp["max_det_std_m"] < 0.3 * expected
    assert rep["model"]["sigma_v_mps"] == SIGMA_V and rep["model"]["sources"]["sigma_v"].startswith("option --sigma-v")


def test_report_terminal_and_recording_explain_it(run):
    out, proc, rep = run
    a = rep["analysis"]
    assert a["mode"] == "navigation-only" and a["node_period_s"] == 1.0 and a["images_measured"] is False
    assert "No images were measured" in a["note"] and "dead-reckoning bound" in a["note"]
    assert rep["input"]["topics"]["images"] is None and rep["input"]["images"] == 0
    assert rep["replanned"]["removed_nodes"] == 0
    assert rep["featureless"]["nodes"] == 0 and rep["featureless"]["threshold"] is None
    text = proc.stdout
    assert "No images were measured" in text and "every predicted link" in text
    expected = math.sqrt(1e-6 + SIGMA_V ** 2 * TAU_S * (59.0 - PING_S / 2))
    assert f"dead-reckoning bound (no camera): max std {expected:.4g} m" in text
    assert "with every predicted camera link: max std" in text
    assert not [w for w in rep["warnings"] if "cross-track" in w]
    assert (out / "nav.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if RERUN.exists():
        v = subprocess.run([str(RERUN), "rrd", "verify", str(out / "nav.rrd")], capture_output=True, text=True,
                           timeout=120)
        assert v.returncode == 0 and "1 file verified" in v.stdout + v.stderr


def test_without_node_period_exit_4_naming_it(tmp_path):
    log = write_log(tmp_path / "nav.mcap", "mcap", navigation_log(duration_s=5.0))
    p = cli(log, "--out", tmp_path / "out")
    assert p.returncode == 4 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "no images topic" in lines[0] and "--node-period S" in lines[0]


def test_images_in_the_log_are_not_read(tmp_path):
    """--node-period on a log with images analyses the navigation alone, and says so."""
    log = write_log(tmp_path / "img.mcap", "mcap", basic_log(n_img=4))
    res = analyse(AnalysisConfig(log=log, node_period_s=0.5),
                  OutputConfig(out_dir=tmp_path / "out", record=False, png=False, quiet=True))
    rep = res.report
    assert rep["analysis"]["mode"] == "navigation-only" and rep["input"]["images"] == 0
    assert any("the log has images, but --node-period analyses the navigation alone" in w for w in rep["warnings"])
    # DVL 0 .. 3.8 s, heading 0.05 .. 3.95 s: nodes at 0.05, 0.55, ... 3.55 s
    np.testing.assert_allclose(res.analysis.trajectory.t, 0.05 + 0.5 * np.arange(8), atol=1e-9)
