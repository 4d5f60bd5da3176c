"""End to end: `survey-replay LOG` on the sample mission (MCAP, through the real
command) and on simulated ROS 1 and ROS 2 bags (80 images, 320x240)."""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from replay.output.csvs import NODES_COLUMNS, WAYPOINT_COLUMNS
from replay.output.report import GRAPH_KEYS, TOP_KEYS

from repo import ROOT, SAMPLE

pytestmark = pytest.mark.e2e

RERUN = Path(sys.executable).parent / "rerun"


def _sample_settings() -> dict:
    """The `simulate` options that made the sample (from sample_data/README.md), so these
    tests follow a regenerated sample."""
    import re

    text = (ROOT / "sample_data" / "README.md").read_text()
    cmd = text[text.index("```\nsurvey-replay simulate") + 3:].split("```")[0]
    get = lambda opt: re.search(rf"--{opt}\s+(\S+)", cmd).group(1)
    return {"rect": tuple(float(v) for v in get("featureless").split(",")), "d": float(get("d")),
            "h": float(get("h")), "line_length": float(get("line-length"))}


SAMPLE_SET = _sample_settings()
SAMPLE_RECT = SAMPLE_SET["rect"]
SIM_RECT = (1.5, 0.4, 3.5, 1.2)
#: The re-planned survey (predicted links) may have a max std at most this factor
#: of the flown trajectory's with all predicted links (the like-for-like comparison).
STD_FACTOR = 1.5


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "replay.cli", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    if check and p.returncode != 0:
        raise AssertionError(f"exit {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


def simulate(out: Path, fmt: str) -> Path:
    cli("simulate", out, "--format", fmt, "--nodes", 80, "--line-length", 5, "--image-size",
        "320x240", "--featureless", ",".join(map(str, SIM_RECT)), "--seed", 3, "--quiet")
    return out


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("sample")
    return out, cli(SAMPLE, "--out", out)


@pytest.fixture(scope="module", params=["ros1", "ros2"])
def bag_run(request, tmp_path_factory) -> tuple[Path, str]:
    d = tmp_path_factory.mktemp(request.param)
    log = simulate(d / ("m.bag" if request.param == "ros1" else "m"), request.param)
    before = sorted(p.name for p in d.iterdir())
    # Default output location: beside the log, named after it.
    cli(log, "--quiet")
    return d, request.param, before


def _report(path: Path) -> dict:
    return json.loads(path.read_text())


def check_contract(rep: dict) -> None:
    for k in TOP_KEYS:
        assert k in rep, k
    assert rep["schema"] == "survey-replay/report/1"
    assert set(rep["input"]) >= {"path", "format", "topics"}
    assert set(rep["input"]["topics"]) >= {"dvl", "heading", "images", "altitude"}
    assert set(rep["camera"]) >= {"fov_deg", "scene_depth_m", "c_thresh_m"}
    assert set(rep["model"]) >= {"sigma_v_mps", "sigma_h_deg", "sigma_c0_deg", "sigma_floor_deg",
                                 "metric", "area_definition"}
    for block in ("flown", "replanned", "flown_predicted"):
        for k in GRAPH_KEYS:
            assert k in rep[block], (block, k)
    assert {"removed_nodes", "added_nodes"} <= set(rep["replanned"])
    assert set(rep["featureless"]) >= {"nodes", "fraction", "threshold", "regions"}
    for r in rep["featureless"]["regions"]:
        assert set(r) >= {"bbox_m", "nodes"} and len(r["bbox_m"]) == 4
    assert set(rep["outputs"]) >= {"rrd", "nodes_csv", "waypoints_csv"}
    assert isinstance(rep["warnings"], list)
    # C_thresh = 2 z tan(FOV / 2)
    c = rep["camera"]
    assert c["c_thresh_m"] == pytest.approx(2 * c["scene_depth_m"] * np.tan(np.deg2rad(c["fov_deg"]) / 2))


def verify_rrd(path: Path) -> None:
    p = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                       timeout=120)
    text = p.stdout + p.stderr
    assert p.returncode == 0, text
    assert "1 file verified" in text, text     # rerun exits 0 even on junk ("0 files verified")


def check_mosaic(png: Path, rep: dict) -> None:
    """The mosaic PNG covers the flown nodes where its world file puts them, and the report
    scores the measured links."""
    import cv2

    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)          # grey + alpha
    a, d, b, e, c, f = map(float, png.with_suffix(".pgw").read_text().split())
    assert d == b == 0 and a == -e == pytest.approx(rep["mosaic"]["resolution_m"])
    rows = list(csv.DictReader(io.StringIO(Path(rep["outputs"]["nodes_csv"]).read_text())))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    col = np.rint((xy[:, 0] - c) / a).astype(int)
    row = np.rint((xy[:, 1] - f) / e).astype(int)
    assert np.all((col >= 0) & (col < img.shape[1]) & (row >= 0) & (row < img.shape[0]))
    assert img.ndim == 3 and np.all(img[row, col, -1] == 255)     # every node's centre was seen (alpha)
    m = rep["mosaic"]
    assert m["images_drawn"] == rep["flown"]["nodes"]
    assert m["links_scored"] == rep["flown"]["links_measured"] and 0 < m["link_ncc_median"] <= 1
    assert rep["outputs"]["mosaic_png"] == str(png)


def check_replan(rep: dict) -> None:
    f, r, fp = rep["flown"], rep["replanned"], rep["flown_predicted"]
    assert r["nodes"] == f["nodes"]                                   # same node budget
    assert r["removed_nodes"] == r["added_nodes"] > 0
    assert r["area_m2"] > f["area_m2"]                                # covers more
    assert r["max_std_m"] <= STD_FACTOR * fp["max_std_m"]
    # flown CRLB with measured links and with all predicted links are both reported
    assert f["links_measured"] > 0 and fp["links_predicted"] >= f["links_measured"] * 0.5
    assert np.isfinite(f["max_std_m"]) and np.isfinite(fp["max_std_m"])
    assert f["links_predicted"] == fp["links_predicted"]


def test_sample_mission_outputs_and_contract(sample_run) -> None:
    out, proc = sample_run
    names = {p.name for p in out.iterdir()}
    assert {"mission.rrd", "mission.report.json", "mission.nodes.csv", "mission.waypoints.csv",
            "mission.png", "mission.mosaic.png", "mission.mosaic.pgw"} <= names
    assert not [n for n in names if n.startswith(".")]               # no temp files left
    rep = _report(out / "mission.report.json")
    check_contract(rep)
    assert rep["input"]["format"] == "mcap"
    assert rep["camera"]["scene_depth_m"] == pytest.approx(1.5, abs=0.02)   # DVL altitude 1.5 m
    assert "altitude" in rep["camera"]["scene_depth_source"]
    verify_rrd(out / "mission.rrd")
    check_mosaic(out / "mission.mosaic.png", rep)
    # terminal: summary table and output paths
    assert "flown vs re-planned" in proc.stdout and "mission.rrd" in proc.stdout
    assert "Traceback" not in proc.stderr
    assert set(rep["timings_s"]) >= {"read log + features", "vision links", "crlb flown"}


def test_sample_mission_replan_removes_the_declared_region(sample_run) -> None:
    out, _ = sample_run
    rep = _report(out / "mission.report.json")
    removed = set(rep["replanned"]["removed_node_ids"])
    # Nodes whose image centre lies inside the declared rectangle (the dead-reckoned track
    # is within a few cm of the truth on this short mission).
    rows = list(csv.DictReader((out / "mission.nodes.csv").open()))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    x0, y0, x1, y1 = SAMPLE_RECT
    inside = set(np.flatnonzero((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)))
    tp = len(removed & inside)
    assert len(inside) >= 10
    assert tp / len(inside) >= 0.9 and tp / max(len(removed), 1) >= 0.9
    (x0, y0, x1, y1), = [r["bbox_m"] for r in rep["featureless"]["regions"]]
    c = rep["camera"]["c_thresh_m"]
    assert SAMPLE_RECT[0] - c / 2 <= x0 < x1 <= SAMPLE_RECT[2] + c / 2
    assert SAMPLE_RECT[1] - c / 2 <= y0 < y1 <= SAMPLE_RECT[3] + c / 2
    check_replan(rep)
    # The pattern estimated from the dead-reckoned track is the simulated one (README: d, h,
    # tracklines along +x), so the extension continues it.
    pat = rep["replanned"]["pattern"]
    assert pat["kind"] == "boustrophedon"
    assert pat["spacing_d_m"] == pytest.approx(SAMPLE_SET["d"], rel=0.03)
    assert pat["spacing_h_m"] == pytest.approx(SAMPLE_SET["h"], rel=0.03)
    assert pat["line_length_m"] == pytest.approx(SAMPLE_SET["line_length"], rel=0.03)
    assert abs(pat["axis"][0]) == pytest.approx(1.0, abs=1e-3)


def test_sample_mission_csvs(sample_run) -> None:
    out, _ = sample_run
    rep = _report(out / "mission.report.json")
    rows = list(csv.DictReader((out / "mission.nodes.csv").open()))
    assert tuple(rows[0]) == NODES_COLUMNS and len(rows) == rep["flown"]["nodes"]
    t = np.array([float(r["time"]) for r in rows])
    assert np.all(np.diff(t) > 0) and 0 <= t[0] < 5                      # s from log start
    std = np.array([float(r["std_m"]) for r in rows])
    assert std.max() == pytest.approx(rep["flown"]["max_std_m"], rel=1e-5)
    feat = np.array([int(r["featureless"]) for r in rows])
    assert feat.sum() == rep["featureless"]["nodes"]
    links = np.array([int(r["measured_links"]) for r in rows])
    assert links.sum() == 2 * rep["flown"]["links_measured"]              # each link has two ends
    # Images were shot every d metres along the path: consecutive dead-reckoned nodes too.
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    assert np.median(np.linalg.norm(np.diff(xy, axis=0), axis=1)) == pytest.approx(SAMPLE_SET["d"], rel=0.05)
    wp = list(csv.DictReader((out / "mission.waypoints.csv").open()))
    assert tuple(wp[0]) == WAYPOINT_COLUMNS
    assert {w["camera"] for w in wp} == {"on", "off"} and wp[-1]["segment"] == "extension"


def test_simulated_bags(bag_run) -> None:
    d, fmt, before = bag_run
    stem = "m"
    for suffix in (".rrd", ".report.json", ".nodes.csv", ".waypoints.csv", ".png", ".mosaic.png", ".mosaic.pgw"):
        assert (d / f"{stem}{suffix}").is_file(), suffix
    rep = _report(d / f"{stem}.report.json")
    check_contract(rep)
    assert rep["input"]["format"] == fmt
    verify_rrd(d / f"{stem}.rrd")
    check_replan(rep)
    # removed nodes: their dead-reckoned positions lie in (or within half a footprint of)
    # the declared rectangle; the ROS 2 bag directory itself was not written into.
    rows = list(csv.DictReader((d / f"{stem}.nodes.csv").open()))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    rm = np.array(rep["replanned"]["removed_node_ids"])
    c = rep["camera"]["c_thresh_m"] / 2
    x0, y0, x1, y1 = SIM_RECT
    inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
    assert np.all((xy[rm, 0] > x0 - c) & (xy[rm, 0] < x1 + c) & (xy[rm, 1] > y0 - c)
                  & (xy[rm, 1] < y1 + c))
    assert len(set(rm) & set(np.flatnonzero(inside))) >= 0.8 * inside.sum()
    if fmt == "ros2":
        assert sorted(p.name for p in (d / "m").iterdir()) == sorted(
            p.name for p in (d / "m").iterdir() if not p.name.endswith((".rrd", ".json", ".csv", ".png")))


def test_mission_without_featureless_region_is_not_replanned(tmp_path: Path) -> None:
    from replay import AnalysisConfig, OutputConfig, analyse

    log = tmp_path / "plain.mcap"
    cli("simulate", log, "--nodes", 60, "--line-length", 4, "--image-size", "320x240", "--seed", 5,
        "--quiet")
    res = analyse(AnalysisConfig(log=log, suggest_max_std_m=0.05, mosaic_resolution_m=None),
                  OutputConfig(out_dir=tmp_path / "out", quiet=True, png=False, record=False))
    rep = res.report
    # --suggest-max-std: a sweep at this mission's node count and scene depth (grid in units of z)
    sug = rep["suggestion"]
    z = rep["camera"]["scene_depth_m"]
    assert sug["nodes"] == rep["flown"]["nodes"]
    assert sug["d_grid_m"][0] == pytest.approx(0.1 * z, rel=1e-4)
    assert sug["best"] is not None and sug["best"]["max_std_m"] <= 0.05
    assert sug["best"]["d"] in sug["d_grid_m"] and sug["best"]["h"] in sug["h_grid_m"]
    check_contract(rep)
    assert rep["featureless"]["regions"] == []
    assert rep["replanned"]["removed_nodes"] == rep["replanned"]["added_nodes"] == 0
    # Nothing removed: the re-plan is the flown trajectory with all predicted links.
    assert rep["replanned"]["max_std_m"] == pytest.approx(rep["flown_predicted"]["max_std_m"], rel=1e-9)
    assert rep["replanned"]["links_predicted"] == rep["flown_predicted"]["links_predicted"]
    assert rep["outputs"]["rrd"] is None and not list((tmp_path / "out").glob("*.rrd"))
    # --no-mosaic: no mosaic files, no report block
    assert "mosaic" not in rep and rep["outputs"]["mosaic_png"] is None
    assert not list((tmp_path / "out").glob("*.mosaic.*"))
