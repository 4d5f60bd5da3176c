"""`survey-replay LOG` as data flow: stage after stage, each once (docs/architecture.md).

    read log + features -> dead reckoning -> geo origin -> camera -> texture -> vision links
      -> noise calibration -> crlb flown -> slam [-> ground truth] [-> camera mount] -> coverage
      -> featureless + re-plan -> crlb re-planned
      -> mosaic (on the SLAM poses) [-> design sweep]
      -> Analysis

A navigation-only analysis (`AnalysisConfig.node_period_s`) goes through the same stages:
no image is read, nodes are every node_period_s seconds, texture and vision measure nothing,
and the flown bounds are the dead-reckoning one and the one with every predicted link.

Every stage is a function of earlier results (`replay.analysis.stages`); the observer hears
each stage start and finish (with its result) and the events streamed inside the read and
matching stages. Writing files, recording and printing happen in sinks, after (or, through
the observer, during) the run.

Degrade, don't die. The stages up to the flown bound are what the analysis is for: a problem
there ends the run (a `replay.errors` exception, exit 3 or 4). Every stage after it is
optional (`_Stages.optional`): if it raises, its result is None, its outcome (status
"failed", the exception's type and message, and for a bug its traceback) goes to
`Analysis.stages` and the report, the run warns, and the other stages still run. A stage
that needs the missing result is skipped (status "skipped"), or falls back: ground truth
compares dead reckoning alone, the mosaic is placed at the dead-reckoned poses, the
suggestion's sweep uses a trackline of 20 scene depths when the re-plan's pattern is missing.
Only an `Exception` is caught: an interrupt still ends the run.
"""
from __future__ import annotations

import traceback
from collections.abc import Callable
from typing import Any, TypeVar

from ..coverage.stage import coverage_of
from ..errors import SurveyReplayError
from ..geo.stage import geo_reference
from ..logs.logfile import LogFile
from . import stages as S
from .config import AnalysisConfig
from .implementations import LOCAL, StageImplementations
from .memory import release_freed_memory
from .observers import Observer
from .results import Analysis, StageOutcome
from .stage_names import Stage

R = TypeVar("R")


def run_analysis(log: LogFile, config: AnalysisConfig, observer: Observer | None = None, *,
                 stages: StageImplementations = LOCAL) -> Analysis:
    """Analyse an open survey log; user problems raise `replay.errors` exceptions.

    stages: the implementations of the read and matching stages, e.g. the ones that run on a
    cluster's workers (`replay.distributed.mission.ClusterStages.stages()`)."""
    stage = _Stages(observer or Observer())
    data = stage(Stage.READ, stages.read_log, log, config, stage.observer)
    trajectory = stage(Stage.DEAD_RECKONING, S.dead_reckoning, data, config)
    geo = stage(Stage.GEO, geo_reference, data.survey, float(trajectory.t[0]), config.origin,
                config.origin_required)
    cam = stage(Stage.CAMERA, S.camera, data, trajectory, config)
    texture = stage(Stage.TEXTURE, S.node_texture, data, trajectory, config)
    links = stage(Stage.MATCH, stages.match_images, texture, trajectory, cam, config, stage.observer)
    # the noise of the bounds and the estimate: measured from the mission, or the paper's (its
    # own fallback, with a warning); the stages after it use its camera (the calibrated model)
    noise = stage(Stage.CALIBRATION, S.calibrate_noise, trajectory, links, cam, config)
    cam = noise.camera
    bounds = stage(Stage.BOUND_FLOWN, S.bound_flown, trajectory, links, cam, data.survey.image_shape,
                   data.navigation_only, noise)
    # Optional from here on (module docstring): each result may be None.
    slam = stage.optional(Stage.SLAM, S.estimate_slam, trajectory, links, bounds, cam, noise)
    truth = (stage.optional(Stage.GROUND_TRUTH, S.compare_ground_truth, data, trajectory, bounds, slam)
             if data.survey.ground_truth is not None else None)
    mount = (stage.optional(Stage.MOUNT, S.check_mount, trajectory, links, bounds, slam, cam)
             if not data.navigation_only else None)
    states = slam.states if slam is not None else trajectory.graph.states
    coverage = stage.optional(Stage.COVERAGE, coverage_of, states, trajectory.altitude, texture.readable,
                              cam.model.fov, None if data.navigation_only else data.survey.image_shape,
                              cam.mount_yaw_rad, cam.scene_depth_m, cam.c_thresh_m)
    replanned = stage.optional(Stage.REPLAN, S.replan_survey, bounds, texture, cam, coverage)
    replanned_bounds = stage.optional(Stage.BOUND_REPLANNED, S.bound_replanned, replanned, cam,
                                      needs={Stage.REPLAN: replanned})
    mosaic = stage.optional(Stage.MOSAIC, S.build_mosaic, log, config, data, trajectory, slam, texture, cam,
                            stage.observer, bounds.graph.camera_links)
    suggestion = None
    if config.suggest_max_std_m is not None:
        suggestion = stage.optional(Stage.SWEEP, S.suggest_plan, config.suggest_max_std_m, cam,
                                    trajectory.graph.n_nodes, replanned, stage.observer)
    return Analysis(config, data, trajectory, cam, texture, links, bounds, slam, truth, replanned,
                    replanned_bounds, mosaic, suggestion, geo, coverage, noise, tuple(stage.outcomes), mount=mount)


#: What the rest of the run does without a stage's result (for its warning).
WITHOUT = {
    Stage.SLAM: "the report has no SLAM estimate, ground truth compares dead reckoning alone and the mosaic "
                "is placed at the dead-reckoned poses",
    Stage.GROUND_TRUTH: "the report has no comparison with the ground truth",
    Stage.MOUNT: "the camera mount is not checked against the links",
    Stage.REPLAN: "the report has no re-planned survey (nor its bound), and waypoints.csv has no waypoint",
    Stage.BOUND_REPLANNED: "the report has the re-planned survey without its bound",
    Stage.MOSAIC: "no photomosaic is written",
    Stage.COVERAGE: "the report has no coverage check and the re-plan does not pass over holidays",
    Stage.SWEEP: "the report has no suggested plan",
}


class _Stages:
    """Runs one stage between `stage_started` and `stage_finished` events, and gives the pages
    it freed back to the system (`release_freed_memory`): before the observers hear of its
    result, and again after them, so that the next stage starts from the results alone (the
    recorder's temporaries for the flown bounds of a 100,000-image mission are about 200 MB)."""

    def __init__(self, observer: Observer) -> None:
        self.observer = observer
        self.outcomes: list[StageOutcome] = []

    def __call__(self, name: Stage, fn: Callable[..., R], *args: Any) -> R:
        self.observer.stage_started(name)
        result = fn(*args)
        self._finished(name, result)
        return result

    def _finished(self, name: Stage, result: object) -> None:
        release_freed_memory()
        self.observer.stage_finished(name, result)
        release_freed_memory()

    def optional(self, name: Stage, fn: Callable[..., R], *args: Any,
                 needs: dict[Stage, object] | None = None) -> R | None:
        """A stage after the flown bound: its result, or None (skipped when a result it
        `needs` is None, failed when it raises an Exception), with its outcome recorded
        (module docstring)."""
        missing = [str(k) for k, v in (needs or {}).items() if v is None]
        if missing:
            why = f"needs the result of {', '.join(missing)}, which did not complete"
            self.outcomes.append(StageOutcome(str(name), "skipped", why,
                                              warning=f"{name}: skipped: it {why}; {WITHOUT.get(name, '')}"))
            return None
        self.observer.stage_started(name)
        try:
            result: R | None = fn(*args)
        except Exception as exc:        # an interrupt (BaseException) still ends the run
            result = None
            self.outcomes.append(_failure(name, exc))
        else:
            self.outcomes.append(StageOutcome(str(name), "ok"))
        self._finished(name, result)     # outside the try: an observer's error is not the stage's
        return result


def _failure(name: Stage, exc: Exception) -> StageOutcome:
    """The outcome of a stage that raised: an input problem (a `replay.errors` exception: what
    the log lacks, said by its message), or a bug, which keeps its traceback and asks to be
    reported."""
    reason = f"{type(exc).__name__}: {exc}"
    known = isinstance(exc, SurveyReplayError)
    tb = None if known else "".join(traceback.format_exception(exc)).rstrip()
    then = f"the other stages ran and every other output is written; {WITHOUT.get(name, '')}"
    if known:
        warning = f"{name}: failed: {exc}; {then}"
    else:
        warning = (f"{name}: failed ({reason}); {then}. This is a bug in survey-replay, not a problem of the "
                   "input: please report it with this message (the report's `stages` block holds the traceback)")
    return StageOutcome(str(name), "failed", reason, input_problem=known, traceback=tb, warning=warning)
