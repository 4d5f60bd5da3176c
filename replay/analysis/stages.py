"""The stages of `survey-replay LOG`: each takes results and returns a frozen result.

Side effects happen only in observers (`replay.analysis.observers`): the read stage tells them
about each image as it streams, the matching stage about each batch of links.
Frames and units: see `replay.analysis.results`.
"""
from __future__ import annotations

import math

import numpy as np

from crlb import SensorModel, estimate_pattern, evaluate, replan
from crlb.consistency import consistency
from crlb.design import best_plan, sweep
from crlb.geometry import wrap_angle
from crlb.graph import separated
from crlb.marginals import SingularInformationError, UnboundedNodesError
from crlb.metrics import Evaluation
from crlb.replan import cross_track
from crlb.slam import expected_false_alarms, solve_dead_reckoned

from ..errors import MissingDataError
from ..logs.logfile import LogFile
from ..logs.samples import log_time_ns
from ..navigation import FlownTrajectory, dead_reckon
from ..navigation.ground_truth import truth_at_nodes
from ..vision import (
    FeatureExtractor,
    MeasuredLinks,
    StreamingExtractor,
    cumulative_drift_variance,
    featureless_nodes,
    featureless_regions,
    measure_links,
)
from .config import AnalysisConfig
from .observers import Observer
from .results import (
    Camera,
    FlownBounds,
    GroundTruth,
    LogData,
    NodeTexture,
    Replanned,
    ReplannedBounds,
    SlamEstimate,
    Suggestion,
)

#: Scene depth when neither the command line nor the log gives one, metres.
DEFAULT_SCENE_DEPTH_M = 1.5
READ = "read log + features"
MATCH = "vision links"
SWEEP = "design sweep"
SLAM = "slam"
GROUND_TRUTH = "ground truth"
#: A warning when more links than this many times the expected false alarms are outliers.
OUTLIER_EXCESS = 3.0


def read_log(log: LogFile, config: AnalysisConfig, observer: Observer) -> LogData:
    """Stream the log once: sensor series, and ORB features of every image as it is decoded.

    Observers get `image_read` for every image and `stage_progress` in messages.
    """
    info = log.info(config.topics)
    extractor = FeatureExtractor()
    with StreamingExtractor(extractor, workers=config.workers) as stream:
        def sink(index: int, t_s: float, gray: np.ndarray | None) -> None:
            stream.submit(index, gray)
            observer.image_read(index, int(log_time_ns(info.t0_ns, t_s)), gray)

        survey = log.read(config.topics, image_sink=sink,
                          progress=lambda done, total: observer.stage_progress(READ, done, total))
        features = stream.results(len(survey.image_t))
    return LogData(info, survey, tuple(features))


def dead_reckoning(data: LogData, config: AnalysisConfig) -> FlownTrajectory:
    """The flown pose graph (nodes at the image stamps) under the default noise model;
    MissingDataError (exit 4) if it has fewer than 3 nodes."""
    trajectory = dead_reckon(data.survey, base_model(config))
    n = trajectory.graph.n_nodes
    if n < 3:
        raise MissingDataError(f"{config.log}: only {n} node(s) (images with navigation); "
                               "the analysis needs at least 3")
    return trajectory


def base_model(config: AnalysisConfig) -> SensorModel:
    """The sensor model before the scene depth is known: defaults plus the camera's FOV and
    the camera measurement's frame."""
    return SensorModel(fov=math.radians(config.camera.fov_deg), camera_frame=config.camera_frame)


def camera(trajectory: FlownTrajectory, config: AnalysisConfig) -> Camera:
    """The camera model: scene depth from the configuration, else the median altitude of the
    nodes, else DEFAULT_SCENE_DEPTH_M; C_thresh follows."""
    z, source = _scene_depth(config.camera.scene_depth_m, trajectory.altitude)
    return Camera(base_model(config).with_(scene_depth=z), config.camera.fov_deg, z, source)


def _scene_depth(configured_m: float | None, node_altitude: np.ndarray) -> tuple[float, str]:
    if configured_m is not None:
        return float(configured_m), "option --scene-depth"
    a = np.asarray(node_altitude, dtype=float)
    a = a[np.isfinite(a) & (a > 0)]
    if len(a):
        return float(np.median(a)), f"median altitude at {len(a)} node(s) (DVL / altitude topic)"
    return DEFAULT_SCENE_DEPTH_M, f"default {DEFAULT_SCENE_DEPTH_M} m (no altitude in the log)"


def node_texture(data: LogData, trajectory: FlownTrajectory, config: AnalysisConfig) -> NodeTexture:
    """Each node's features and density; featureless nodes by the configured threshold."""
    features = tuple(data.features[i] for i in trajectory.image_index)
    density = np.array([f.density for f in features], dtype=float)
    mask, threshold = featureless_nodes(density, config.featureless_threshold,
                                        valid=[f.ok for f in features])
    kind = ("absolute (--featureless-threshold)" if config.featureless_threshold is not None
            else "relative to the mission")
    return NodeTexture(features, density, np.asarray(mask, dtype=bool), float(threshold), kind)


def match_images(texture: NodeTexture, trajectory: FlownTrajectory, cam: Camera,
                 config: AnalysisConfig, observer: Observer) -> MeasuredLinks:
    """Measured camera links among the nodes' images. The search margin of each pair grows
    with the odometry variance flown between its two images (neighbouring tracklines of a
    long survey are minutes of drift apart)."""
    graph = trajectory.graph
    drift = (cumulative_drift_variance(graph.odometry_cov)
             if len(graph.odometry_cov) == graph.n_nodes - 1 else None)
    return measure_links(list(texture.features), graph.states, cam.model, workers=config.workers,
                         progress=lambda done, total: observer.stage_progress(MATCH, done, total),
                         drift_var=drift, on_links=observer.links_matched)


def bound_flown(trajectory: FlownTrajectory, links: MeasuredLinks, cam: Camera,
                image_shape: tuple[int, int] | None = None) -> FlownBounds:
    """CRLB of the flown trajectory with its measured links and with every predicted link,
    and the cross-track diagnostic (are the links across tracklines really measured?).
    image_shape: (height, width) of the decoded images, px, for the diagnostic's note."""
    base = trajectory.graph
    pos = base.positions
    ok = separated(pos, links.links)
    warnings = []
    if not ok.all():
        warnings.append(f"{int(np.count_nonzero(~ok))} measured link(s) join nodes at the same "
                        "dead-reckoned position (vehicle stationary): left out of the CRLB")
    flown = base.with_camera_links(links.links[ok], links.sigma[ok])
    measured = _evaluate(flown, cam.model, "the flown pose graph")
    predicted_graph = base.with_predicted_links(cam.model)
    predicted = _evaluate(predicted_graph, cam.model, "the flown pose graph")
    x_meas = int(cross_track(pos, flown.camera_links, 2 * cam.c_thresh_m).sum())
    x_pred = int(cross_track(pos, predicted_graph.camera_links, 2 * cam.c_thresh_m).sum())
    if x_pred >= 10 and x_meas < 0.05 * x_pred:
        warnings.append(f"only {x_meas} of {x_pred} predicted cross-track links were measured: "
                        "adjacent tracklines overlap less than the circular-footprint model assumes"
                        f"{_aspect_note(image_shape, cam)}; the flown bound is much larger than the "
                        "predicted one")
    spacing = float(np.median(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
    scale = visibility_scale(np.concatenate([measured.std_m, predicted.std_m]), spacing)
    return FlownBounds(flown, measured, predicted_graph, predicted, x_meas, x_pred, scale,
                       int(np.count_nonzero(~ok)), tuple(warnings))


def estimate_slam(trajectory: FlownTrajectory, links: MeasuredLinks, bounds: FlownBounds,
                  cam: Camera) -> SlamEstimate:
    """The maximum-likelihood estimate of the flown graph of the bound (odometry, compass and
    the measured links with their sigma; crlb.slam), started from dead reckoning, with the
    3-sigma outlier gate. MissingDataError (exit 4) if the graph does not determine it."""
    graph = bounds.graph
    ok = separated(trajectory.graph.positions, links.links)     # the links of the bound's graph
    try:
        sol, ref = solve_dead_reckoned(graph, links.bearing_body[ok], links.rel_heading[ok], cam.model)
    except ValueError as exc:
        raise MissingDataError(f"cannot solve the flown pose graph: {exc}") from None
    expected = expected_false_alarms(len(graph.camera_links), sol.gate_sigma)
    warnings = []
    if not sol.success:
        warnings.append(f"SLAM: the solve stopped without converging ({sol.message}, "
                        f"{sol.function_evaluations} evaluations); the estimate may be short of the optimum")
    q = len(sol.outliers)
    if q > max(OUTLIER_EXCESS * expected, 3):
        warnings.append(f"SLAM: {q} of {len(graph.camera_links)} camera links are beyond "
                        f"{sol.gate_sigma:g} sigma (at most {expected:.1f} expected under the model): false "
                        f"registrations, or registration noise above the model's sigma (chi2 per degree "
                        f"of freedom {sol.chi2_per_dof:.2f} without them)")
    return SlamEstimate(sol, graph.camera_links.copy(), ref, cam.model.camera_frame, expected, tuple(warnings))


def compare_ground_truth(data: LogData, trajectory: FlownTrajectory, bounds: FlownBounds,
                         slam: SlamEstimate) -> GroundTruth | None:
    """Dead reckoning and the SLAM estimate against the log's ground truth (None without a
    ground_truth topic): errors with the gauge at node 0, NEES against the flown CRLB."""
    series = data.survey.ground_truth
    if series is None:
        return None
    truth = truth_at_nodes(series, trajectory.t)
    covered = np.all(np.isfinite(truth), axis=1)
    cov = bounds.measured.cov[:, :2, :2]
    bound = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    topic = data.survey.roles.ground_truth or "ground truth"
    dr, est = trajectory.graph.states, slam.states
    h_slam = np.where(covered, wrap_angle(est[:, 2] - truth[:, 2]), np.nan)
    h_dr = np.where(covered, wrap_angle(dr[:, 2] - truth[:, 2]), np.nan)
    if not covered[0]:
        return GroundTruth(topic, truth, covered, None, None, bound, h_slam, h_dr,
                           note=f"{topic} has no pose at node 0 (t = {trajectory.t[0]:.3f} s), the anchor: "
                                "the gauge cannot be aligned, so no errors are reported")
    if covered.sum() < 2:
        return GroundTruth(topic, truth, covered, None, None, bound, h_slam, h_dr,
                           note=f"{topic} covers only node 0: nothing to compare")
    return GroundTruth(topic, truth, covered, consistency(est, truth, cov), consistency(dr, truth, cov),
                       bound, h_slam, h_dr)


def _aspect_note(shape: tuple[int, int] | None, cam: Camera) -> str:
    """Why a 4:3 image sees less across track than the circular footprint model assumes."""
    if not shape:
        return ""
    ratio = shape[0] / shape[1]
    return (f" (images are {shape[1]}x{shape[0]} px: across-track they span only "
            f"{ratio:.2f} C_thresh = {cam.c_thresh_m * ratio:.3f} m)")


def visibility_scale(std_m: np.ndarray, spacing_m: float) -> float:
    """A 'nice' factor (1, 2, 5 x 10^k) making the median 1-sigma ellipse about a
    third of the node spacing, so ellipses are visible but do not overlap much."""
    std = np.asarray(std_m, dtype=float)
    std = std[np.isfinite(std) & (std > 0)]
    if not len(std) or not spacing_m > 0:
        return 1.0
    raw = 0.35 * spacing_m / float(np.median(std))
    if raw <= 1.0:
        return 1.0
    e = math.floor(math.log10(raw))
    for m in (5, 2, 1):
        if m * 10 ** e <= raw:
            return float(m * 10 ** e)
    return float(10 ** e)


def replan_survey(bounds: FlownBounds, texture: NodeTexture, cam: Camera) -> Replanned:
    """Featureless regions (outlined along the survey's tracklines) and the re-plan that
    drops their camera nodes and spends the saved budget on the same pattern."""
    flown = bounds.graph
    pos = flown.positions
    pattern = estimate_pattern(pos)
    cell = (pattern.spacing_d_m, pattern.spacing_h_m) if pattern.kind == "boustrophedon" \
        else (pattern.spacing_d_m, pattern.spacing_d_m)
    regions = tuple(featureless_regions(pos, texture.featureless, cam.c_thresh_m,
                                        axis=pattern.axis, cell_m=cell))
    remove = np.zeros(flown.n_nodes, dtype=bool)
    for r in regions:
        remove[np.asarray(r.nodes, dtype=np.int64)] = True
    rp = replan(flown, remove, cam.model, regions=[r.outline_m for r in regions], pattern=pattern)
    return Replanned(pattern, regions, rp)


def bound_replanned(replanned: Replanned, cam: Camera) -> ReplannedBounds:
    """CRLB of the re-planned survey; its area is that of the camera nodes' footprints."""
    rp = replanned.replan
    return ReplannedBounds(_evaluate(rp.graph, cam.model, "the re-planned survey", rp.camera))


def _evaluate(graph, model: SensorModel, what: str, camera_mask: np.ndarray | None = None) -> Evaluation:
    """crlb.evaluate, with a graph the CRLB cannot bound reported as missing data (exit 4)."""
    try:
        return evaluate(graph, model, camera_mask=camera_mask)
    except (UnboundedNodesError, SingularInformationError) as exc:
        raise MissingDataError(f"cannot bound {what}: {exc}; the log's navigation does not tie "
                               "every node to the start (check DVL and heading coverage)") from None


def suggest_plan(max_std_m: float, cam: Camera, nodes: int, replanned: Replanned,
                 observer: Observer) -> Suggestion:
    """Design sweep at the mission's scene depth and node count (paper Fig. 6 range, in units
    of the scene depth); the best (d, h) within max_std_m. Trackline length: the flown
    pattern's, else 20 scene depths."""
    z = cam.scene_depth_m
    pattern = replanned.pattern
    L = pattern.line_length_m if pattern.kind == "boustrophedon" and pattern.line_length_m > 0 \
        else 20.0 * z
    d_values = np.round(np.arange(0.1, 1.01, 0.1) * z, 6)
    h_values = np.round(np.arange(0.1, 1.51, 0.1) * z, 6)
    total = len(d_values) * len(h_values)
    observer.stage_progress(SWEEP, 0, total)
    res = sweep(d_values, h_values, nodes, cam.model, line_length=L,
                progress=lambda done, t: observer.stage_progress(SWEEP, done, t))
    best = best_plan(res, max_std_m)
    edge: tuple[str, ...] = ()
    if best is not None:
        edge = tuple(name for name, v, grid in (("d", best.d, d_values), ("h", best.h, h_values))
                     if np.isclose(v, grid.min()) or np.isclose(v, grid.max()))
    return Suggestion(max_std_m, nodes, L, d_values, h_values,
                      "d 0.1..1.0 x scene depth, h 0.1..1.5 x scene depth (paper Fig. 6 range)",
                      best, edge)
