"""`survey-replay design` through the installed console script."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.e2e

EXE = Path(sys.executable).parent / "survey-replay"
SMALL = ["--nodes", "40", "--line-length", "3", "--d", "0.3:0.9:0.3", "--h", "0.3:1.2:0.3", "--quiet"]


def run(*args, cwd=None):
    return subprocess.run([str(EXE), "design", *args], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_png_and_json(tmp_path):
    png, js = tmp_path / "d.png", tmp_path / "sub" / "d.json"
    p = run(*SMALL, "--scene-depth", "1.0", "--max-std", "0.1", "--mark", "C=0.6,0.6", "--mark", "X=0.45,0.3",
            "--png", str(png), "--json", str(js))
    assert p.returncode == 0, p.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(js.read_text())
    assert doc["schema"] == "survey-replay/design/1"
    assert doc["grid"]["d_m"] == [0.3, 0.6, 0.9] and doc["grid"]["h_m"] == [0.3, 0.6, 0.9, 1.2]
    std, area = np.array(doc["max_std_m"], float), np.array(doc["area_m2"], float)
    assert std.shape == (4, 3) and np.array(doc["max_det_std_m"], float).shape == (4, 3)
    # Areas from the paper's formula, computed here by hand: L h (k - 1), k = (39 d + h) / (L + h).
    for i, h in enumerate(doc["grid"]["h_m"]):
        for j, d in enumerate(doc["grid"]["d_m"]):
            assert area[i, j] == pytest.approx(3 * h * ((39 * d + h) / (3 + h) - 1), rel=1e-9)
    # Best plan: the largest area within the budget, found by brute force here.
    ok = std <= 0.1
    assert doc["best"]["area_m2"] == pytest.approx(area[ok].max())
    assert doc["best"]["max_std_m"] <= 0.1
    # C_thresh and definitions are stated.
    assert doc["camera"]["c_thresh_m"] == pytest.approx(2 * math.tan(math.radians(20)), rel=1e-12)
    assert "L * h * (k - 1)" in doc["model"]["area_definition"]
    assert "largest eigenvalue" in doc["model"]["metric"]
    # The mark on a grid cell equals the cell.
    c = doc["marks"]["C"]
    assert set(c) >= {"d", "h", "nodes", "max_std_m", "max_det_std_m", "area_m2"}
    assert c["nodes"] == 40 and c["max_std_m"] == pytest.approx(std[1, 1], rel=1e-9)
    # h < C_thresh: the footprints tile the swept strip and spill half a footprint beyond it.
    assert c["footprint_area_m2"] > c["area_m2"]
    assert doc["marks"]["X"]["area_m2"] == pytest.approx(3 * 0.3 * ((39 * 0.45 + 0.3) / 3.3 - 1))
    # Pareto front: more area costs more uncertainty.
    front = doc["pareto_front"]
    assert [p["area_m2"] for p in front] == sorted(p["area_m2"] for p in front)
    assert [p["max_std_m"] for p in front] == sorted(p["max_std_m"] for p in front)
    assert "best within max std" in p.stdout
    assert not list(tmp_path.glob("**/.*.part*"))           # no temporary files left behind


def test_normalised_options_are_scene_depths(tmp_path):
    js = tmp_path / "n.json"
    p = run("--nodes", "40", "--normalised", "--scene-depth", "2.0", "--line-length", "3", "--d", "0.7",
            "--h", "0.5", "--mark", "C=0.7,0.5", "--json", str(js), "--quiet")
    assert p.returncode == 0, p.stderr
    doc = json.loads(js.read_text())
    assert doc["grid"]["d_m"] == [1.4] and doc["grid"]["h_m"] == [1.0]
    assert doc["survey"]["line_length_m"] == 6.0
    # Plan C's normalised area 10.4 (paper §II.D), times z^2.
    assert doc["marks"]["C"]["area_m2"] / 4.0 == pytest.approx(10.4, rel=0.01)


def test_progress_bar_goes_to_stderr_when_not_a_tty(tmp_path):
    p = run("--nodes", "20", "--line-length", "2", "--d", "0.3:0.6:0.3", "--h", "0.5")
    assert p.returncode == 0, p.stderr
    assert "sweeping" in p.stderr and "sweeping" not in p.stdout


@pytest.mark.parametrize("args,option", [
    (["--d", "0:1:0.1"], "--d"),
    (["--h", "0.5:0.1:0.1"], "--h"),          # empty range
    (["--h", "0.1:0.5:0"], "--h"),
    (["--nodes", "1"], "--nodes"),
    (["--fov", "180"], "--fov"),
    (["--line-length", "0"], "--line-length"),
    (["--mark", "G=0.2"], "--mark"),
    (["--mark", "G=0.2,-1"], "--mark"),
    (["--mark", "G=0.2,0.5", "--mark", "G=0.3,0.5"], "--mark"),
    (["--d", "0.1:1000:0.0001"], "--d"),
])
def test_bad_values_exit_2_naming_the_option(args, option, tmp_path):
    p = run("--nodes", "20", "--line-length", "2", "--d", "0.5", "--h", "0.5", "--quiet", *args,
            "--json", str(tmp_path / "x.json"))
    assert p.returncode == 2, (args, p.stdout, p.stderr)
    assert option in p.stderr
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "x.json").exists()


def test_unwritable_output_exits_5(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    p = run("--nodes", "20", "--line-length", "2", "--d", "0.5", "--h", "0.5", "--quiet",
            "--json", str(blocker / "x.json"))
    assert p.returncode == 5, p.stderr
    assert "Traceback" not in p.stderr and str(blocker) in p.stderr


@pytest.mark.parametrize("args", [("--sigma-v", "0"), ("--sigma-h", "-1"), ("--camera-sigma0", "x"),
                                  ("--sigma-c0", "0"), ("--gamma-exponent", "-1")])
def test_bad_model_values_exit_2_naming_the_option(args):
    p = run(*SMALL, *args)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and args[0] in lines[0], p.stderr


def test_model_options_shared_with_the_analysis(tmp_path):
    """--camera-sigma0 (and its older name --sigma-c0), --gamma-exponent, --sigma-v, --sigma-h: the
    same declarations as `survey-replay LOG`; the JSON's model holds the values given."""
    js = tmp_path / "m.json"
    p = run(*SMALL, "--camera-sigma0", "2", "--gamma-exponent", "3", "--sigma-v", "0.02", "--sigma-h", "0.5",
            "--json", str(js))
    assert p.returncode == 0, p.stderr
    m = json.loads(js.read_text())["model"]
    assert (m["sigma_c0_deg"], m["gamma_exponent"], m["sigma_v_mps"], m["sigma_h_deg"]) == (2.0, 3.0, 0.02, 0.5)
    js2 = tmp_path / "alias.json"
    assert run(*SMALL, "--sigma-c0", "2", "--json", str(js2)).returncode == 0
    assert json.loads(js2.read_text())["model"]["sigma_c0_deg"] == 2.0
