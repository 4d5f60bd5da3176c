"""`survey-replay design` under an endurance budget (--duration-s, --energy-wh with --power-w,
--max-images), through the installed console script; the numbers against formulas written
out here."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.e2e

EXE = Path(sys.executable).parent / "survey-replay"
GRID = ["--line-length", "3", "--d", "0.3:0.9:0.3", "--h", "0.3:1.2:0.3", "--scene-depth", "1.0", "--quiet"]


def run(*args):
    return subprocess.run([str(EXE), "design", *args], capture_output=True, text=True, timeout=120)


def test_duration_budget_json_and_summary(tmp_path):
    js = tmp_path / "b.json"
    # 60 s at 0.2 m/s: 12 m of path; d = 0.3, 0.6, 0.9 get floor(12 / d) + 1 = 41, 21, 14 images.
    p = run(*GRID, "--duration-s", "60", "--speed", "0.2", "--max-std", "0.1", "--mark", "C=0.6,0.6",
            "--mark", "Y=0.45,0.3", "--json", str(js), "--png", str(tmp_path / "b.png"))
    assert p.returncode == 0, p.stderr
    doc = json.loads(js.read_text())
    b = doc["survey"]["budget"]
    assert b["kind"] == "duration" and b["duration_s"] == 60 and b["path_length_m"] == pytest.approx(12.0)
    nodes = np.array(doc["survey"]["nodes"])
    assert nodes.shape == (4, 3) and (nodes == [41, 21, 14]).all()     # a grid: rows h, columns d
    assert doc["survey"]["limited_by"] == ["path"] * 3
    area, std = np.array(doc["area_m2"], float), np.array(doc["max_std_m"], float)
    for i, h in enumerate(doc["grid"]["h_m"]):
        for j, d in enumerate(doc["grid"]["d_m"]):
            n = math.floor(12.0 / d + 1e-9) + 1
            k = ((n - 1) * d + h) / (3 + h)
            assert area[i, j] == pytest.approx(3 * h * (k - 1), rel=1e-9)
    ok = std <= 0.1
    assert doc["best"]["area_m2"] == pytest.approx(area[ok].max())
    assert doc["marks"]["C"]["nodes"] == 21 and doc["marks"]["Y"]["nodes"] == math.floor(12 / 0.45) + 1
    assert "duration budget 60 s at 0.2 m/s: 12 m of path" in p.stdout
    assert "mark Y: d = 0.45 m, h = 0.3 m, 27 nodes" in p.stdout
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


def test_energy_budget_is_its_duration_and_storage_caps(tmp_path):
    e, t, c = tmp_path / "e.json", tmp_path / "t.json", tmp_path / "c.json"
    # 10 Wh at 600 W: 60 s.
    assert run(*GRID, "--energy-wh", "10", "--power-w", "600", "--json", str(e)).returncode == 0
    assert run(*GRID, "--duration-s", "60", "--json", str(t)).returncode == 0
    de, dt = json.loads(e.read_text()), json.loads(t.read_text())
    assert de["survey"]["budget"]["kind"] == "energy" and de["survey"]["budget"]["duration_s"] == pytest.approx(60)
    assert de["survey"]["nodes"] == dt["survey"]["nodes"] and de["max_std_m"] == dt["max_std_m"]
    assert run(*GRID, "--duration-s", "60", "--max-images", "25", "--json", str(c)).returncode == 0
    dc = json.loads(c.read_text())
    assert dc["survey"]["nodes"][0] == [25, 21, 14] and dc["survey"]["limited_by"] == ["images", "path", "path"]


def test_design_title_names_the_budget_kind():
    from crlb import SensorModel
    from crlb.design import Budget, sweep
    from replay.output.design_plot import design_title

    m = SensorModel(scene_depth=1.0)
    for budget, kind in ((Budget.for_duration(60, 0.2), "duration budget"),
                         (Budget.for_energy(10, 600, 0.2), "energy budget")):
        r = sweep([0.3, 0.6], [0.5], None, m, line_length=3.0, budget=budget)
        assert kind in design_title(r, m, False, 3.0, None)
    fixed = sweep([0.3], [0.5], 40, m, line_length=3.0)
    assert "40 nodes" in design_title(fixed, m, False, 3.0, None)


@pytest.mark.parametrize("args,option", [
    (["--nodes", "40", "--duration-s", "60"], "--duration-s"),
    (["--duration-s", "60", "--energy-wh", "10", "--power-w", "5"], "--energy-wh"),
    (["--energy-wh", "10"], "--power-w"),
    (["--power-w", "10"], "--energy-wh"),
    (["--nodes", "40", "--max-images", "10"], "--max-images"),
    (["--duration-s", "0"], "--duration-s"),
    (["--duration-s", "60", "--max-images", "1"], "--max-images"),
    (["--duration-s", "1e9", "--d", "0.001"], "--d"),
])
def test_bad_budgets_exit_2_naming_the_option(args, option, tmp_path):
    p = run("--line-length", "2", "--d", "0.5", "--h", "0.5", "--quiet", *args, "--json", str(tmp_path / "x.json"))
    assert p.returncode == 2, (args, p.stdout, p.stderr)
    assert option in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "x.json").exists()
