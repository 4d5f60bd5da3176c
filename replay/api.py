"""The Python API of survey-replay: `analyse` a survey log and write its outputs, as
`survey-replay LOG` does (docs/api.md).

The analysis runs with its observers (the Rerun recorder, the progress bars, the stage timer,
and any of the caller's); then the sinks write the photomosaic, the CSVs, the summary PNG,
the recording's report text, and the report JSON last (it carries every stage's timing, the
recording's included). A bad configuration value raises `replay.errors.ConfigError` naming its
field; the command line words it with the flag that sets it.
"""
from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .analysis import Analysis, AnalysisConfig, Observers, OutputConfig, StageTimer, run_analysis
from .analysis.implementations import LOCAL, StageImplementations
from .analysis.memory import release_freed_memory
from .analysis.observers import ObservedImage, Observer
from .analysis.stage_names import Stage
from .logs.logfile import LogFile, open_log
from .output.geo_outputs import GeoPaths
from .output.paths import OutputPaths
from .output.progress import ProgressBars
from .record.budget import ImageBudget

if TYPE_CHECKING:
    from .record import Recorder


class OutputStep(StrEnum):
    """The steps outside the stages that the report's `timings_s` times (its keys)."""

    INSPECT = "inspect"
    MOSAIC = "write mosaic"
    GEO = "write geo"
    REPORT = "report"
    CSV = "write csv"
    SUMMARY = "summary png"
    RECORDING = "write rrd"


@dataclass(frozen=True)
class Outcome:
    """What `analyse` did: the analysis (its results stay readable; the features' store is
    closed), the report as written, the paths of the outputs and the timings (s, by stage and
    output step)."""

    analysis: Analysis
    report: dict
    paths: OutputPaths
    timings: dict[str, float]


class StageProgress(Observer):
    """Progress bars of the long stages: reading (images/s), matching (pairs), sweeping (plans),
    the mosaic (images)."""

    def __init__(self, bars: ProgressBars) -> None:
        self.bars = bars
        self.images = 0
        self.tasks: dict[Stage, Any] = {}

    def stage_started(self, stage: Stage, total: float | None = None) -> None:
        if stage == Stage.READ:
            self.tasks[stage] = self.bars.task("reading log", total, "images", rate_count=lambda: self.images)

    def stage_progress(self, stage: Stage, done: float, total: float | None = None) -> None:
        # The other bars appear when their work starts (a log without images matches nothing).
        bars = {Stage.MATCH: ("matching images", "pairs"), Stage.SWEEP: ("design sweep", "plans"),
                Stage.MOSAIC: ("mosaic", "images")}
        if stage not in self.tasks and stage in bars:
            self.tasks[stage] = self.bars.task(bars[stage][0], total, bars[stage][1])
        if stage in self.tasks:
            self.tasks[stage](done, total)

    def image_read(self, index: int, t_ns: int, image: ObservedImage) -> None:
        self.images += 1


@contextmanager
def _output_step(timer: StageTimer, name: OutputStep) -> Iterator[None]:
    """Time one output's writing, then give the pages it freed back to the system, as between
    the stages: the next output's peak would come on top of what the last one left in the heap
    (the mosaic picture's 70 MB at 10,000 images; the summary figure takes about 300 MB at
    100,000)."""
    with timer.timed(name):
        yield
    release_freed_memory()


def analyse(config: AnalysisConfig | str | os.PathLike[str], outputs: OutputConfig | None = None, *,
            stages: StageImplementations | None = None, observers: Sequence[Observer] = ()) -> Outcome:
    """Analyse a survey log and write every output (see the module docstring).

    config: the analysis's configuration, or the log's path for the defaults. outputs: where
    the results go (default `OutputConfig()`: beside the log, with a recording, the PNG and
    progress bars). stages: the implementations of the read and matching stages (default the
    single-process ones; a dask cluster's: `replay.distributed.mission.ClusterStages.stages()`).
    observers: more observers of the run (`replay.analysis.observers.Observer`), after the
    timer, the progress bars and the recorder.

    Raises the `replay.errors` exceptions, each with its exit code: ConfigError (a topic named
    for a role the log lacks, a node period that makes too many nodes), InputError,
    MissingDataError, OutputError (before any work when an output cannot be written)."""
    from .record import Recorder

    if not isinstance(config, AnalysisConfig):
        config = AnalysisConfig(log=Path(config))
    outputs = outputs or OutputConfig()
    timer = StageTimer()
    with timer.timed(OutputStep.INSPECT):
        log = open_log(config.log)                     # InputError (exit 3) if unreadable
    with log:
        # OutputError (exit 5) before any work
        paths = OutputPaths.plan(config.log, outputs, mosaic=config.mosaic_resolution_m is not None)
        geo_paths = GeoPaths.plan(paths.report, config.log, outputs.exports)    # geo-referenced files
        total_images = _image_count(log, config)
        recorder = Recorder.open(paths.rrd, spawn=outputs.spawn, connect=outputs.connect,
                                 recording_name=config.log.name, images=ImageBudget(outputs.rrd_images),
                                 total_images=total_images)
        ok = False
        analysis: Analysis | None = None
        try:
            with ProgressBars(outputs.quiet) as bars:
                watchers = Observers([timer, StageProgress(bars), recorder, *observers])
                analysis = run_analysis(log, config, watchers, stages=stages or LOCAL)
            paths, body = _write_outputs(analysis, paths, geo_paths, outputs, timer, recorder)
            ok = True
        finally:
            with timer.timed(OutputStep.RECORDING):
                recorder.close(ok=ok)
            if analysis is not None:
                analysis.close()
    report = _final_report(body, paths, timer, recorder, total_images,
                           {"analysis": config.to_dict(), "outputs": outputs.to_dict()})
    return Outcome(analysis, report, paths, dict(timer.timings))


def _image_count(log: LogFile, config: AnalysisConfig) -> int:
    """Image messages of the log's image topic (0 for a navigation-only analysis), for the
    recording's image budget. ConfigError for a topic named for a role the log lacks."""
    images = log.info(config.topics).roles.images if not config.navigation_only else None
    return next((t.count for t in log.topics() if t.name == images), 0) if images else 0


def _write_outputs(analysis: Analysis, paths: OutputPaths, geo_paths: GeoPaths, outputs: OutputConfig,
                   timer: StageTimer, recorder: Recorder) -> tuple[OutputPaths, dict]:
    """Every output but the report JSON: the mosaic (its paths dropped when nothing was seen),
    the geo-referenced files and vehicle exports, the recording's report text, the CSVs and the
    summary PNG. Returns the paths as written and the report's body."""
    from .output.csvs import write_nodes_csv, write_waypoints_csv
    from .output.geo_outputs import mosaic_picture, with_geo_outputs, write_geo_outputs
    from .output.report import report_body
    from .output.tables import report_markdown

    if paths.mosaic_png is not None:
        from .output.mosaic import write_mosaic

        with _output_step(timer, OutputStep.MOSAIC):
            if analysis.mosaic is None or write_mosaic(paths.mosaic_png, analysis.mosaic) is None:
                paths = replace(paths, mosaic_png=None, mosaic_pgw=None)
    with _output_step(timer, OutputStep.GEO):
        geo_written = write_geo_outputs(analysis, geo_paths, outputs, mosaic_picture(analysis))
    with _output_step(timer, OutputStep.REPORT):
        body = with_geo_outputs(report_body(analysis, paths), geo_written)
    recorder.report(report_markdown(body))
    with _output_step(timer, OutputStep.CSV):
        write_nodes_csv(paths.nodes_csv, analysis)
        write_waypoints_csv(paths.waypoints_csv, analysis)
    if paths.png is not None:
        from .output.summary import render_summary

        with _output_step(timer, OutputStep.SUMMARY):
            render_summary(paths.png, analysis)
    return paths, body


def _final_report(body: dict, paths: OutputPaths, timer: StageTimer, recorder: Recorder,
                  total_images: int, configuration: dict[str, Any]) -> dict:
    """The report as written: the body, the recording's block, the timings and the provenance
    (versions, and the configuration it ran with); written last."""
    from .output.provenance import provenance
    from .output.report import final_report, write_report

    recording = {"images_logged": recorder.images_logged, "images": total_images,
                 "image_policy": recorder.image_policy()} if recorder.enabled else None
    report = final_report(body, timer.timings, recorder.warnings,
                          {"recording": recording} if recording else None, provenance(configuration))
    write_report(paths.report, report)
    return report
