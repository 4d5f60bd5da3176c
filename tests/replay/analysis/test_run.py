"""run_analysis hands the pages an observer freed back to the system before the next stage:
measured on this process's RSS, with an observer that makes and drops 200 MB of small blocks."""
from __future__ import annotations

import sys

import pytest

from replay.analysis import AnalysisConfig, run_analysis
from replay.analysis.observers import Observer
from replay.cli import main
from replay.logs.logfile import open_log


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


class LitteringObserver(Observer):
    """After the camera stage: 200 MB in 2 KiB blocks (below glibc's mmap threshold), one
    block kept on top of them, the rest dropped; the next stage's start reads the RSS."""

    def __init__(self) -> None:
        self.kept: list[bytearray] = []
        self.freed_mb = self.next_stage_mb = float("nan")
        self.armed = False

    def stage_finished(self, stage: str, result: object) -> None:
        if stage == "camera":
            blocks = [bytearray(b"x" * 2048) for _ in range(100_000)]
            self.kept.append(bytearray(b"y" * 2048))
            del blocks
            self.freed_mb = rss_mb()
            self.armed = True

    def stage_started(self, stage: str, total: float | None = None) -> None:
        if self.armed:
            self.next_stage_mb = rss_mb()
            self.armed = False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_pages_an_observer_freed_are_returned_before_the_next_stage(tmp_path) -> None:
    path = tmp_path / "m.mcap"
    assert main(["simulate", str(path), "--nodes", "30", "--line-length", "3", "--image-size", "320x240",
                 "--seed", "2", "--quiet"]) == 0
    observer = LitteringObserver()
    with open_log(path) as log:
        analysis = run_analysis(log, AnalysisConfig(log=path, mosaic_resolution_m=None), observer)
    analysis.close()
    assert observer.freed_mb - observer.next_stage_mb > 150, (observer.freed_mb, observer.next_stage_mb)
