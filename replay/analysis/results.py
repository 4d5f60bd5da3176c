"""The results of the analysis stages: frozen, numbers and domain objects only.

Frames and units throughout: local ENU metres from the dead-reckoning start (x east, y
north), headings ENU yaw in radians, times seconds from the log start (`SurveyLog.to_ns`
gives absolute log time), standard deviations metres, areas m^2.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crlb import Evaluation, PoseGraph, Replan, SensorModel, SurveyPattern
from crlb.calibration import Calibration, CameraLaw
from crlb.consistency import Consistency
from crlb.design import PlanResult
from crlb.mount import MountEstimate
from crlb.slam import SlamSolution

from ..coverage import Coverage
from ..geo.reference import GeoReference
from ..logs.samples import LogInfo, SurveyLog
from ..mosaic import Mosaic
from ..navigation import FlownTrajectory
from ..vision import ImageFeatures, MeasuredLinks, Region
from .config import AnalysisConfig


@dataclass(frozen=True)
class LogData:
    """The read stage: the log's summary, its sensor streams, and each image's features
    (in image-message order, `survey.image_t`; none in a navigation-only analysis)."""

    info: LogInfo
    survey: SurveyLog
    features: Sequence[ImageFeatures]
    navigation_only: bool = False
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class Camera:
    """The camera and sensor model of the mission, and where each value came from.

    model: the sensor model (noise, FOV, scene depth). fov_deg: horizontal field of view
    across the image width. scene_depth_m: altitude / stand-off, m. mount_yaw_deg: rotation
    of image +u from body forward, counter-clockwise about body +z (docs/camera.md).
    *_source and model_sources (sigma_v, sigma_h, sigma_c0, gamma_exponent): the option, the
    log's message or the default each value came from. C_thresh = 2 z tan(FOV / 2), metres.
    """

    model: SensorModel
    fov_deg: float
    scene_depth_m: float
    scene_depth_source: str
    fov_source: str = "default"
    mount_yaw_deg: float = 0.0
    mount_yaw_source: str = "default"
    model_sources: Mapping[str, str] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def c_thresh_m(self) -> float:
        return self.model.c_thresh

    @property
    def mount_yaw_rad(self) -> float:
        return math.radians(self.mount_yaw_deg)


@dataclass(frozen=True)
class NodeTexture:
    """Texture of each node's image: its ORB features, density score, and whether it is
    featureless (density below `threshold`, absolute or relative to the mission)."""

    features: Sequence[ImageFeatures]
    density: np.ndarray
    featureless: np.ndarray
    threshold: float
    threshold_kind: str

    @property
    def readable(self) -> np.ndarray:
        """(n,) bool: the node's image could be read."""
        ok = getattr(self.features, "ok", None)
        return np.asarray(ok, bool) if ok is not None else np.array([f.ok for f in self.features], bool)


@dataclass(frozen=True)
class NoiseCalibration:
    """The measurement noise of the analysis and where it came from (`replay.analysis.noise`).

    mode : what was asked, "calibrated" or "paper". status : "calibrated" (measured from the
        mission), "paper" (asked for) or "fallback" (asked to calibrate; the paper's law was used
        instead, for `reason`).
    camera : the Camera of the stages after it: its model holds the calibrated noise (sigma_v,
        sigma_h, the camera law fitted to the links) when calibrated, else the camera's model.
    paper_model : the model before calibration: the paper's camera law, the configured or
        logged odometry and compass noise.
    link_sigma : (k, 2) [bearing, relative heading] sigma of every measured link (MeasuredLinks
        order), rad: the calibrated ones, or the paper's law on both components.
    registered : (k,) bool, the links whose prior was their registration's own sigma (the
        others: the paper's law).
    calibration : the variance components (crlb.calibration.Calibration: factors, their
        uncertainties, the last SLAM solution), None unless calibrated.
    law : the camera law fitted to the registered links' calibrated sigmas (None: not fitted).
    heading_reference : (n,) rad, of the calibration's last solve (None unless calibrated).
    odometry_rate : median flown odometry variance per second per axis, m^2/s (before calibration).
    """

    mode: str
    status: str
    reason: str | None
    camera: Camera
    paper_model: SensorModel
    link_sigma: np.ndarray
    registered: np.ndarray
    calibration: Calibration | None = None
    law: CameraLaw | None = None
    heading_reference: np.ndarray | None = None
    odometry_rate: float = math.nan
    warnings: tuple[str, ...] = ()

    @property
    def calibrated(self) -> bool:
        return self.status == "calibrated"


@dataclass(frozen=True)
class FlownBounds:
    """CRLB of the flown trajectory: with the measured camera links (`graph`, `measured`)
    and with every link the model predicts (`predicted_graph`, `predicted`).

    cross_track_measured / cross_track_predicted: links between nodes more than
    2 C_thresh apart along the path (across tracklines), measured and predicted.
    ellipse_scale: the factor 1-sigma ellipses are drawn at for visibility.
    coincident_links: measured links dropped because their nodes coincide.
    paper: the flown bound with the paper's noise (its camera law on the measured links, the
        configured or logged odometry and compass noise), when the first is calibrated (None:
        the first is the paper's).
    """

    graph: PoseGraph
    measured: Evaluation
    predicted_graph: PoseGraph
    predicted: Evaluation
    cross_track_measured: int
    cross_track_predicted: int
    ellipse_scale: float
    coincident_links: int
    warnings: tuple[str, ...] = ()
    paper: Evaluation | None = None


@dataclass(frozen=True)
class Replanned:
    """The re-plan: the survey pattern estimated from the flown track, the featureless regions
    (outlines along its tracklines) and the re-planned survey (crlb.replan)."""

    pattern: SurveyPattern
    regions: tuple[Region, ...]
    replan: Replan
    holiday_infill: dict | None = None      # the passes over the coverage holidays (replay.coverage.infill)


@dataclass(frozen=True)
class ReplannedBounds:
    """CRLB of the re-planned survey (predicted links among its camera nodes)."""

    evaluation: Evaluation


@dataclass(frozen=True)
class SeabedMosaic:
    """The photomosaic: every image placed on the seabed at its node's pose (`pose_source`),
    in tiles (`mosaic`, holding a temporary directory: close it when the sinks are done), the
    per-link photometric agreement in `mosaic.quality`, and the footprints (n, 4, 2) of the
    featureless nodes (ENU metres). `image_reduce`: images were decoded shrunk this many times."""

    mosaic: Mosaic
    resolution_m: float
    image_reduce: int
    pose_source: str
    featureless_footprints: np.ndarray

    def close(self) -> None:
        self.mosaic.close()


@dataclass(frozen=True)
class Suggestion:
    """A design sweep at the mission's scene depth and node count (`--suggest-max-std`).
    Lengths metres; `best` is None when no plan of the grid meets max_std_m."""

    max_std_m: float
    nodes: int
    line_length_m: float
    d_grid_m: np.ndarray
    h_grid_m: np.ndarray
    grid: str
    best: PlanResult | None
    best_at_grid_edge: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"max_std_m": self.max_std_m, "nodes": self.nodes, "line_length_m": self.line_length_m,
                "d_grid_m": self.d_grid_m.tolist(), "h_grid_m": self.h_grid_m.tolist(),
                "grid": self.grid, "best": None if self.best is None else self.best.to_dict(),
                "best_at_grid_edge": list(self.best_at_grid_edge)}


@dataclass(frozen=True)
class SlamEstimate:
    """The maximum-likelihood estimate of the flown pose graph with its measured links
    (crlb.slam.solve_dead_reckoned), started from dead reckoning.

    solution : states (n, 3) ENU m, m, rad; solver figures; normalised residuals of every
        link; outliers (indices into `links`).
    links : (k, 2) the camera links of the solve (those of the flown bound's graph).
    heading_reference : (n,) rad, the compass averaged through the relative headings (the
        heading that turns each registration's body-frame bearing into a world azimuth).
    camera_frame : "world" or "body", the model's camera measurement.
    expected_false_alarms : links expected beyond the gate under the model (at most).
    """

    solution: SlamSolution
    links: np.ndarray
    heading_reference: np.ndarray
    camera_frame: str
    expected_false_alarms: float
    warnings: tuple[str, ...] = ()

    @property
    def states(self) -> np.ndarray:
        return self.solution.states

    @property
    def outlier_links(self) -> np.ndarray:
        """(q, 2) node pairs of the links left out as outliers."""
        return self.links[self.solution.outliers]


@dataclass(frozen=True)
class GroundTruth:
    """The estimates against the log's ground-truth topic (crlb.consistency).

    topic : the ground_truth role's topic. truth : (n, 3) [x, y, yaw] at the nodes as logged
    (ENU m, rad; NaN where the topic does not cover a node). covered : (n,) bool.
    slam, dead_reckoning : errors aligned at node 0, NEES against the flown CRLB and RMS
        figures (None when node 0 has no truth: the gauge cannot be aligned; slam also None
        when the SLAM stage failed).
    bound_m : (n,) sqrt(trace S_xy) of the flown CRLB, the RMS error magnitude an efficient
        estimator would have at each node, metres.
    heading_error_slam_rad, heading_error_dr_rad : (n,) wrapped heading errors (NaN where
        not covered).
    note : why nothing was compared, or None. warnings : e.g. SLAM worse than dead reckoning.
    """

    topic: str
    truth: np.ndarray
    covered: np.ndarray
    slam: Consistency | None
    dead_reckoning: Consistency | None
    bound_m: np.ndarray
    heading_error_slam_rad: np.ndarray
    heading_error_dr_rad: np.ndarray
    note: str | None = None
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class MountCheck:
    """The camera's mount yaw as the measured links give it (crlb.mount), beside the one the
    analysis assumed (`Camera.mount_yaw_deg` and its source).

    estimate : the offset (true minus assumed) and its sigma, or None (note says why).
    Angles in degrees where the name says so; the mount yaw as in `Camera`.
    """

    estimate: MountEstimate | None
    assumed_deg: float
    assumed_source: str
    note: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def estimated_deg(self) -> float | None:
        """The mount yaw the links measure, degrees (wrapped to (-180, 180])."""
        if self.estimate is None:
            return None
        w = math.remainder(self.assumed_deg + math.degrees(self.estimate.offset_rad), 360.0)
        return 180.0 if w == -180.0 else w

    @property
    def sigma_deg(self) -> float | None:
        return None if self.estimate is None else math.degrees(self.estimate.sigma_rad)


@dataclass(frozen=True)
class StageOutcome:
    """How an optional stage (one after the flown bound, `replay.analysis.run`) ended.

    stage : its name (`replay.analysis.stage_names.Stage`). status : "ok", "failed" (it raised:
    reason is the exception's type and message; input_problem says whether it is one of the
    input (a `replay.errors` exception) or a bug, whose traceback is kept) or "skipped" (a
    result it needs is missing: reason says which). warning : what the run warns (None when
    ok).
    """

    stage: str
    status: str
    reason: str | None = None
    input_problem: bool = False
    traceback: str | None = None
    warning: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"status": self.status}
        if self.reason is not None:
            out["reason"] = self.reason
        if self.status == "failed":
            out["input_problem"] = self.input_problem
            if self.traceback is not None:
                out["traceback"] = self.traceback
        return out


@dataclass(frozen=True)
class Analysis:
    """Every result of one analysis, in the order the stages made them. A stage after the
    flown bound that failed (or was skipped because a result it needs is missing) leaves its
    result None, and `stages` says why."""

    config: AnalysisConfig
    log: LogData
    trajectory: FlownTrajectory
    camera: Camera
    texture: NodeTexture
    links: MeasuredLinks
    bounds: FlownBounds
    slam: SlamEstimate | None
    ground_truth: GroundTruth | None
    replanned: Replanned | None
    replanned_bounds: ReplannedBounds | None
    mosaic: SeabedMosaic | None
    suggestion: Suggestion | None
    # Geo-referencing and coverage (replay.geo, replay.coverage), after the stages above.
    geo: GeoReference | None = None
    coverage: Coverage | None = None
    noise: NoiseCalibration | None = None
    stages: tuple[StageOutcome, ...] = ()
    mount: MountCheck | None = None

    @property
    def navigation_only(self) -> bool:
        """No images were measured: nodes every `config.node_period_s` seconds."""
        return self.log.navigation_only

    def close(self) -> None:
        """Drop the temporary files the results hold (the feature store, the mosaic's tiles)."""
        close = getattr(self.log.features, "close", None)
        if close is not None:
            close()
        if self.mosaic is not None:
            self.mosaic.close()

    def outcome(self, stage: str) -> StageOutcome | None:
        """How the optional stage `stage` ended (None: it is not optional, or did not run)."""
        return next((o for o in self.stages if o.stage == stage), None)

    @property
    def warnings(self) -> list[str]:
        """The run's warnings, reader first, then each stage's, in stage order, then those of
        the optional stages that failed or were skipped."""
        return [*self.log.survey.warnings, *self.log.warnings, *self.trajectory.warnings,
                *self.camera.warnings, *self.links.warnings,
                *(self.noise.warnings if self.noise is not None else ()), *self.bounds.warnings,
                *(self.slam.warnings if self.slam is not None else ()),
                *(self.mount.warnings if self.mount is not None else ()),
                *(self.ground_truth.warnings if self.ground_truth is not None else ()),
                *(self.replanned.replan.warnings if self.replanned is not None else ()),
                *(self.mosaic.mosaic.warnings if self.mosaic is not None else ()),
                *(self.geo.warnings if self.geo is not None else ()),
                *(self.coverage.warnings if self.coverage is not None else ()),
                *(o.warning for o in self.stages if o.warning)]
