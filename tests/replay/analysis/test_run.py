"""The analysis hands freed pages back to the system between its steps: the pages an observer
freed before the next stage, and those an output's writer freed before the next output.
Measured on this process's RSS, with a step that makes and drops 200 MB of small blocks."""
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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_pages_an_output_freed_are_returned_before_the_next_output(tmp_path, monkeypatch) -> None:
    """The mosaic's writer makes and drops 200 MB of small blocks; the summary picture's
    writer, which comes after it, starts with them given back."""
    import replay.output.mosaic as mosaic_output
    import replay.output.summary as summary_output
    from replay.analysis import OutputConfig
    from replay.commands.analyze import analyse_log

    path = tmp_path / "m.mcap"
    assert main(["simulate", str(path), "--nodes", "30", "--line-length", "3", "--image-size", "320x240",
                 "--seed", "2", "--quiet"]) == 0
    seen: dict[str, float] = {}
    kept: list[bytearray] = []
    write_mosaic, render_summary = mosaic_output.write_mosaic, summary_output.render_summary

    def littering_write_mosaic(*args, **kwargs):
        out = write_mosaic(*args, **kwargs)
        blocks = [bytearray(b"x" * 2048) for _ in range(100_000)]
        kept.append(bytearray(b"y" * 2048))
        del blocks
        seen["freed"] = rss_mb()
        return out

    def measuring_render_summary(*args, **kwargs):
        seen["next"] = rss_mb()
        return render_summary(*args, **kwargs)

    monkeypatch.setattr(mosaic_output, "write_mosaic", littering_write_mosaic)
    monkeypatch.setattr(summary_output, "render_summary", measuring_render_summary)
    outcome = analyse_log(AnalysisConfig(log=path), OutputConfig(out_dir=tmp_path / "out", record=False, quiet=True))
    outcome.analysis.close()
    assert seen["freed"] - seen["next"] > 150, seen
