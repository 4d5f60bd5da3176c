"""The recording holds the coverage holidays (`world/holidays`)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from replay.record import Recorder, layout

RERUN = Path(sys.executable).parent / "rerun"


def test_holidays_are_recorded(tmp_path: Path) -> None:
    from replay.analysis import AnalysisConfig, run_analysis
    from replay.cli import main
    from replay.logs.logfile import open_log

    log = tmp_path / "h.mcap"
    assert main(["simulate", str(log), "--nodes", "40", "--line-length", "3", "--h", "0.5", "--image-size",
                 "160x120", "--drop-images", "14:17", "--seed", "4", "--quiet"]) == 0
    rec = Recorder.open(tmp_path / "h.rrd")
    with open_log(log) as lf:
        a = run_analysis(lf, AnalysisConfig(log=log, mosaic_resolution_m=None), rec)
    assert a.coverage is not None and a.coverage.holidays
    rec.close()
    p = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(tmp_path / "h.rrd")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and f"- /{layout.HOLIDAYS} -" in p.stdout
