"""Freed heap pages go back to the system: release_freed_memory itself, and the analysis
calling it between its steps (after a stage's observers, after each output's writer).
Measured on this process's RSS, with a step that makes and drops 200 MB of small blocks."""
from __future__ import annotations

import sys

import pytest

from replay.analysis import AnalysisConfig, OutputConfig, run_analysis
from replay.analysis.memory import release_freed_memory
from replay.analysis.observers import Observer
from replay.analysis.stage_names import Stage
from replay.cli import main
from replay.logs.logfile import open_log

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def litter(kept: list) -> float:
    """200 MB in 2 KiB blocks (malloc'd, below the mmap threshold), then one block kept on top
    of them (appended to `kept`): free() cannot shrink the heap past it, so the pages stay
    resident until trimmed. Returns the RSS after the blocks were dropped, MB."""
    blocks = [bytearray(b"x" * 2048) for _ in range(100_000)]
    kept.append(bytearray(b"y" * 2048))
    del blocks
    return rss_mb()


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("mem") / "m.mcap"
    assert main(["simulate", str(path), "--nodes", "30", "--line-length", "3", "--image-size", "320x240",
                 "--seed", "2", "--quiet"]) == 0
    return path


def test_freed_pages_below_a_live_block_go_back_to_the_system():
    kept: list = []
    before_free = rss_mb()
    freed = litter(kept)
    assert release_freed_memory()
    trimmed = rss_mb()
    assert before_free - freed < 50                 # free() alone kept most of the pages
    assert freed - trimmed > 150                    # the trim gave them back
    assert kept[0][0] == ord("y")


class LitteringObserver(Observer):
    """Litters after the camera stage; the next stage's start reads the RSS."""

    def __init__(self) -> None:
        self.kept: list = []
        self.freed_mb = self.next_stage_mb = float("nan")
        self.armed = False

    def stage_finished(self, stage: Stage, result: object) -> None:
        if stage == Stage.CAMERA:
            self.freed_mb = litter(self.kept)
            self.armed = True

    def stage_started(self, stage: Stage, total: float | None = None) -> None:
        if self.armed:
            self.next_stage_mb = rss_mb()
            self.armed = False


@pytest.mark.e2e
def test_pages_an_observer_freed_are_returned_before_the_next_stage(small_log) -> None:
    observer = LitteringObserver()
    with open_log(small_log) as log:
        analysis = run_analysis(log, AnalysisConfig(log=small_log, mosaic_resolution_m=None), observer)
    analysis.close()
    assert observer.freed_mb - observer.next_stage_mb > 150, (observer.freed_mb, observer.next_stage_mb)


@pytest.mark.e2e
def test_pages_an_output_freed_are_returned_before_the_next_output(small_log, tmp_path, monkeypatch) -> None:
    """The mosaic's writer litters; the summary picture's writer, which comes after it,
    starts with the pages given back."""
    import replay.output.mosaic as mosaic_output
    import replay.output.summary as summary_output
    from replay import analyse

    seen: dict[str, float] = {}
    kept: list = []
    write_mosaic, render_summary = mosaic_output.write_mosaic, summary_output.render_summary

    def littering_write_mosaic(*args, **kwargs):
        out = write_mosaic(*args, **kwargs)
        seen["freed"] = litter(kept)
        return out

    def measuring_render_summary(*args, **kwargs):
        seen["next"] = rss_mb()
        return render_summary(*args, **kwargs)

    monkeypatch.setattr(mosaic_output, "write_mosaic", littering_write_mosaic)
    monkeypatch.setattr(summary_output, "render_summary", measuring_render_summary)
    outcome = analyse(AnalysisConfig(log=small_log),
                      OutputConfig(out_dir=tmp_path / "out", record=False, quiet=True))
    outcome.analysis.close()
    assert seen["freed"] - seen["next"] > 150, seen
