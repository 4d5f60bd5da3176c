"""`survey-replay LOG` as data flow: stage after stage, each once (docs/architecture.md).

    read log + features -> dead reckoning -> camera -> texture -> vision links
      -> noise calibration -> crlb flown -> slam [-> ground truth] -> featureless + re-plan -> crlb re-planned
      -> mosaic (on the SLAM poses) [-> design sweep]
      -> Analysis

A navigation-only analysis (`AnalysisConfig.node_period_s`) goes through the same stages:
no image is read, nodes are every node_period_s seconds, texture and vision measure nothing,
and the flown bounds are the dead-reckoning one and the one with every predicted link.

Every stage is a function of earlier results (`replay.analysis.stages`); the observer hears
each stage start and finish (with its result) and the events streamed inside the read and
matching stages. Writing files, recording and printing happen in sinks, after (or, through
the observer, during) the run.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from ..coverage.stage import coverage_of
from ..geo.stage import geo_reference
from ..logs.logfile import LogFile
from . import stages as S
from .config import AnalysisConfig
from .implementations import LOCAL, StageImplementations
from .memory import release_freed_memory
from .observers import Observer
from .results import Analysis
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
    # the noise of the bounds and the estimate: measured from the mission, or the paper's; the
    # stages after it use its camera (the calibrated model)
    noise = stage(Stage.CALIBRATION, S.calibrate_noise, trajectory, links, cam, config)
    cam = noise.camera
    bounds = stage(Stage.BOUND_FLOWN, S.bound_flown, trajectory, links, cam, data.survey.image_shape,
                   data.navigation_only, noise)
    slam = stage(Stage.SLAM, S.estimate_slam, trajectory, links, bounds, cam, noise)
    truth = (stage(Stage.GROUND_TRUTH, S.compare_ground_truth, data, trajectory, bounds, slam)
             if data.survey.ground_truth is not None else None)
    coverage = stage(Stage.COVERAGE, coverage_of, slam.states, trajectory.altitude, texture.readable,
                     cam.model.fov, None if data.navigation_only else data.survey.image_shape,
                     cam.mount_yaw_rad, cam.scene_depth_m, cam.c_thresh_m)
    replanned = stage(Stage.REPLAN, S.replan_survey, bounds, texture, cam, coverage)
    replanned_bounds = stage(Stage.BOUND_REPLANNED, S.bound_replanned, replanned, cam)
    mosaic = stage(Stage.MOSAIC, S.build_mosaic, log, config, data, trajectory, slam, texture, cam,
                   stage.observer)
    suggestion = None
    if config.suggest_max_std_m is not None:
        suggestion = stage(Stage.SWEEP, S.suggest_plan, config.suggest_max_std_m, cam,
                           trajectory.graph.n_nodes, replanned, stage.observer)
    return Analysis(config, data, trajectory, cam, texture, links, bounds, slam, truth, replanned,
                    replanned_bounds, mosaic, suggestion, geo, coverage, noise)


class _Stages:
    """Runs one stage between `stage_started` and `stage_finished` events, and gives the pages
    it freed back to the system (`release_freed_memory`): before the observers hear of its
    result, and again after them, so that the next stage starts from the results alone (the
    recorder's temporaries for the flown bounds of a 100,000-image mission are about 200 MB)."""

    def __init__(self, observer: Observer) -> None:
        self.observer = observer

    def __call__(self, name: Stage, fn: Callable[..., R], *args: Any) -> R:
        self.observer.stage_started(name)
        result = fn(*args)
        release_freed_memory()
        self.observer.stage_finished(name, result)
        release_freed_memory()
        return result
