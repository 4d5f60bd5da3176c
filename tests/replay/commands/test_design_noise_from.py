"""`survey-replay design --noise-from REPORT.json`: the values come from the report's calibrated
noise and camera (each with its source in the JSON), options override them, the sweep equals
one run with those values given as options, and the best plan is compared with the paper-law
design; a report whose noise is not calibrated gives its paper-law values, with a warning."""
from __future__ import annotations

import json
from pathlib import Path

from replay.cli import main

GRID = ["--nodes", "40", "--line-length", "3", "--d", "0.3:0.9:0.3", "--h", "0.3:1.2:0.3", "--quiet",
        "--max-std", "0.2", "--mark", "A=0.6,0.6"]


def report(tmp_path: Path, status: str = "calibrated") -> Path:
    """A minimal analysis report: camera, model and noise blocks as `survey-replay LOG` writes them."""
    calibrated = status == "calibrated"
    doc = {"schema": "survey-replay/report/1",
           "camera": {"fov_deg": 50.0, "scene_depth_m": 1.2},
           "model": {"camera_frame": "body", "dvl_period_s": 0.5},
           "noise": {"mode": "calibrated", "status": status, "reason": None if calibrated else "only 4 links",
                     "sigmas": {"sigma_v_mps": {"paper": 0.012, "calibrated": 0.02 if calibrated else None},
                                "sigma_h_deg": {"paper": 1.0, "calibrated": 0.6 if calibrated else None},
                                "camera_sigma0_deg": {"paper": 1.0, "calibrated": 0.2 if calibrated else None},
                                "gamma_exponent": {"paper": 5.0, "calibrated": 1.5 if calibrated else None}}}}
    path = tmp_path / f"{status}.report.json"
    path.write_text(json.dumps(doc))
    return path


def design(tmp_path: Path, name: str, *args: str) -> dict:
    out = tmp_path / f"{name}.json"
    assert main(["design", *GRID, *args, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_values_come_from_the_report_and_match_the_same_options(tmp_path: Path, capsys) -> None:
    rep = report(tmp_path)
    doc = design(tmp_path, "from", "--noise-from", str(rep))
    m, cam = doc["model"], doc["camera"]
    assert (m["sigma_v_mps"], m["sigma_h_deg"], m["sigma_c0_deg"], m["gamma_exponent"]) == (0.02, 0.6, 0.2, 1.5)
    assert (cam["fov_deg"], cam["scene_depth_m"], m["camera_frame"], m["dvl_period_s"]) == (50.0, 1.2, "body", 0.5)
    src = doc["sources"]
    assert src["sigma_v_mps"].endswith("noise.sigmas.sigma_v_mps.calibrated") and str(rep) in src["sigma_v_mps"]
    assert src["scene_depth"].endswith("camera.scene_depth_m") and src["camera_frame"].endswith("model.camera_frame")
    printed = capsys.readouterr().out
    assert "best plan with the mission's noise" in printed and "with the paper's" in printed
    same = design(tmp_path, "options", "--sigma-v", "0.02", "--sigma-h", "0.6", "--camera-sigma0", "0.2",
                  "--gamma-exponent", "1.5", "--fov", "50", "--scene-depth", "1.2", "--camera-frame", "body",
                  "--dvl-period", "0.5")
    assert doc["max_std_m"] == same["max_std_m"] and doc["best"] == same["best"]
    assert set(same["sources"].values()) == {"option"} and same["paper_law"] is None
    # the paper-law design: the report's paper values, the same geometry
    paper = design(tmp_path, "paper", "--sigma-v", "0.012", "--fov", "50", "--scene-depth", "1.2",
                   "--camera-frame", "body", "--dvl-period", "0.5")
    assert doc["paper_law"]["best"] == paper["best"]
    assert doc["paper_law"]["values"]["sigma_v_mps"] == 0.012
    # an option overrides the report
    over = design(tmp_path, "over", "--noise-from", str(rep), "--sigma-h", "2")
    assert over["model"]["sigma_h_deg"] == 2.0 and over["sources"]["sigma_h_deg"] == "option"


def test_a_report_without_calibrated_noise_gives_its_paper_values(tmp_path: Path, capfd) -> None:
    doc = design(tmp_path, "fallback", "--noise-from", str(report(tmp_path, "fallback")))
    assert doc["model"]["sigma_c0_deg"] == 1.0 and doc["model"]["sigma_v_mps"] == 0.012
    assert doc["sources"]["sigma_v_mps"].endswith("noise.sigmas.sigma_v_mps.paper")
    assert "not calibrated (only 4 links)" in capfd.readouterr().err


def test_a_file_that_is_not_a_report_exits_3(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{\"schema\": \"other\"}")
    assert main(["design", *GRID, "--noise-from", str(bad)]) == 3
    assert "not a survey-replay report" in capsys.readouterr().err
    assert main(["design", *GRID, "--noise-from", str(tmp_path / "missing.json")]) == 3


def test_defaults_without_a_report_are_the_paper_settings(tmp_path: Path) -> None:
    doc = design(tmp_path, "defaults")
    m, cam = doc["model"], doc["camera"]
    assert (cam["scene_depth_m"], cam["fov_deg"], m["camera_frame"], m["dvl_period_s"]) == (1.5, 40.0, "world", 1.0)
    assert (m["sigma_v_mps"], m["sigma_h_deg"], m["sigma_c0_deg"], m["gamma_exponent"]) == (0.012, 1.0, 1.0, 5.0)
    assert set(doc["sources"].values()) == {"default"}
