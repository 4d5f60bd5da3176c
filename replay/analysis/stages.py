"""The stages of `survey-replay LOG`: each takes results and returns a frozen result.

Side effects happen only in observers (`replay.analysis.observers`): the read stage tells them
about each image as it streams, the matching stage about each batch of links.
Frames and units: see `replay.analysis.results`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from threadpoolctl import threadpool_limits

from crlb import SensorModel, estimate_pattern, evaluate, replan
from crlb.consistency import Consistency, consistency
from crlb.design import best_plan, sweep
from crlb.geometry import wrap_angle
from crlb.graph import PoseGraph, separated
from crlb.marginals import SingularInformationError, UnboundedNodesError
from crlb.metrics import Evaluation
from crlb.mount import mount_offset
from crlb.replan import cross_track
from crlb.slam import SlamSolution, expected_false_alarms, robust_heading_reference, solve_dead_reckoned

from ..coverage import Coverage
from ..coverage.infill import with_holiday_infill
from ..errors import ConfigError, MissingDataError
from ..logs.logfile import LogFile
from ..logs.samples import SurveyLog, log_time_ns
from ..navigation import FlownTrajectory, dead_reckon
from ..navigation.ground_truth import truth_at_nodes
from ..vision import (
    FeatureExtractor,
    ImageFeatures,
    MeasuredLinks,
    StreamingExtractor,
    cumulative_drift_variance,
    featureless_nodes,
    featureless_regions,
    measure_links,
)
from ..vision.matching import MatchParams
from ..vision.store import FeatureStore, FeatureView
from .config import MAX_NAVIGATION_NODES, AnalysisConfig
from .model_sources import camera_info, field_of_view, model_from_config, mount_yaw, noise_sources, scene_depth
from .noise import calibrate_noise  # noqa: F401  (the noise stage, `run_analysis` calls it from here)
from .observers import Observer
from .results import (
    Camera,
    FlownBounds,
    GroundTruth,
    LogData,
    MountCheck,
    NodeTexture,
    NoiseCalibration,
    Replanned,
    ReplannedBounds,
    SeabedMosaic,
    SlamEstimate,
    Suggestion,
)
from .stage_names import Stage

#: A warning when more links than this many times the expected false alarms are outliers.
OUTLIER_EXCESS = 3.0
#: The odometry residuals' chi-square is warned about above its (1 - this) quantile.
ODOMETRY_PULL_P = 1e-3
#: An assumed camera mount this many sigma from the one the links measure is warned about.
MOUNT_SIGMA = 3.0


def read_log(log: LogFile, config: AnalysisConfig, observer: Observer) -> LogData:
    """Stream the log once: sensor series, and ORB features of every image as it is decoded.
    A navigation-only analysis (`config.node_period_s`) reads no image.

    Observers get `image_read` for every image as it is decoded, `image_features` when its
    features are in (in image order), and `stage_progress` in messages. The features go to a
    FeatureStore (compact, on disk): memory does not grow with the number of images.
    """
    info = log.info(config.topics)
    progress = lambda done, total: observer.stage_progress(Stage.READ, done, total)
    if config.navigation_only:
        survey = log.read(config.topics, progress=progress, images=False)
        notes: tuple[str, ...] = ()
        if info.roles.images is not None:
            notes = (f"{info.roles.images}: the log has images, but --node-period analyses the navigation "
                     "alone: no image was read",)
        return LogData(info, survey, FeatureStore(), navigation_only=True, warnings=notes)
    stamps: dict[int, int] = {}       # images whose features are still being extracted -> t_ns

    def features_in(index: int, f: ImageFeatures) -> None:
        observer.image_features(index, stamps.pop(index, 0), f)

    store = FeatureStore()
    with StreamingExtractor(FeatureExtractor(), workers=config.workers, store=store,
                            on_features=features_in) as stream:
        def sink(index: int, t_s: float, gray: np.ndarray | None) -> None:
            t_ns = int(log_time_ns(info.t0_ns, t_s))
            stamps[index] = t_ns
            observer.image_read(index, t_ns, gray)
            stream.submit(index, gray)

        try:
            survey = log.read(config.topics, image_sink=sink, progress=progress)
            stream.results(len(survey.image_t))
        except BaseException:
            store.close()
            raise
    return LogData(info, survey, store)


def navigation_node_times(survey: SurveyLog, period_s: float) -> np.ndarray:
    """Node times (s since the log start) every `period_s` seconds over the span that has both
    a valid DVL velocity and a heading; MissingDataError when there is none, ConfigError
    (`node_period_s`) when the period would make more than MAX_NAVIGATION_NODES nodes."""
    dvl_t = np.asarray(survey.dvl.t, dtype=float)[np.asarray(survey.dvl.valid, dtype=bool)]
    h_t = np.asarray(survey.heading.t, dtype=float)
    dvl_t, h_t = dvl_t[np.isfinite(dvl_t)], h_t[np.isfinite(h_t)]
    if not len(dvl_t) or not len(h_t):
        what = "valid DVL velocity" if not len(dvl_t) else "heading"
        raise MissingDataError(f"{survey.path}: no {what} to put navigation nodes on")
    start, end = max(dvl_t.min(), h_t.min()), min(dvl_t.max(), h_t.max())
    if not end > start:
        raise MissingDataError(f"{survey.path}: the DVL ({dvl_t.min():.1f}-{dvl_t.max():.1f} s) and the heading "
                               f"({h_t.min():.1f}-{h_t.max():.1f} s) do not overlap in time")
    n = int(math.floor((end - start) / period_s * (1 + 1e-12))) + 1
    if n > MAX_NAVIGATION_NODES:
        raise ConfigError("node_period_s", f"{period_s:g} s puts {n} nodes on the {end - start:.1f} s of "
                                           f"navigation (limit {MAX_NAVIGATION_NODES}): use a longer period")
    return start + period_s * np.arange(n)


def dead_reckoning(data: LogData, config: AnalysisConfig) -> FlownTrajectory:
    """The flown pose graph: nodes at the image stamps, or every `node_period_s` seconds in a
    navigation-only analysis. The configured sigma_v / sigma_h replace the messages'
    covariances. MissingDataError (exit 4) if it has fewer than 3 nodes."""
    node_t = navigation_node_times(data.survey, config.node_period_s) if config.node_period_s else None
    trajectory = dead_reckon(data.survey, base_model(config),
                             use_message_covariance=config.model.sigma_v_mps is None,
                             use_heading_sigma=config.model.sigma_h_deg is None, node_t=node_t)
    n = trajectory.graph.n_nodes
    if n < 3:
        what = "navigation nodes" if node_t is not None else "images with navigation"
        raise MissingDataError(f"{config.log}: only {n} node(s) ({what}); the analysis needs at least 3")
    return trajectory


def base_model(config: AnalysisConfig) -> SensorModel:
    """The sensor model before the log's camera is known: defaults, the configured noise, the
    configured FOV (if any) and the camera measurement's frame."""
    return model_from_config(config.model, config.camera.fov_deg).with_(camera_frame=config.camera_frame)


def camera(data: LogData, trajectory: FlownTrajectory, config: AnalysisConfig) -> Camera:
    """The camera and sensor model, each value with its source (`replay.analysis.model_sources`):
    FOV from the configuration, else the image topic's CameraInfo, else 40 deg; the mount yaw
    from the configuration, else /tf_static, else 0; the scene depth from the configuration,
    else the median altitude of the nodes, else DEFAULT_SCENE_DEPTH_M (C_thresh follows);
    sigma_h the median of the nodes' compass sigma (the heading messages' covariance where
    filled)."""
    survey = data.survey
    info, how = camera_info(survey, data.info.roles.images)
    fov_deg, fov_source, w_fov = field_of_view(config.camera.fov_deg, survey, info, how)
    w_yaw: list[str] = []
    if data.navigation_only and config.camera.mount_yaw_deg is None:
        yaw_deg, yaw_source = 0.0, "not used (no images measured)"
    else:
        yaw_deg, yaw_source, w_yaw = mount_yaw(config.camera.mount_yaw_deg, survey, info)
    z, z_source = scene_depth(config.camera.scene_depth_m, trajectory.altitude)
    model = base_model(config).with_(fov=math.radians(fov_deg), scene_depth=z)
    compass = trajectory.graph.compass_sigma
    if trajectory.stats.get("heading_sigma_nodes", 0) and np.all(np.isfinite(compass)):
        model = model.with_(sigma_h=float(np.median(compass)))
    sources = noise_sources(config.model, trajectory, survey, model)
    return Camera(model, fov_deg, z, z_source, fov_source, yaw_deg, yaw_source, sources,
                  tuple(w_fov + w_yaw))


def node_texture(data: LogData, trajectory: FlownTrajectory, config: AnalysisConfig) -> NodeTexture:
    """Each node's features and density; featureless nodes by the configured threshold. In a
    navigation-only analysis no node has an image: density NaN, none featureless."""
    n = trajectory.graph.n_nodes
    if data.navigation_only:
        return NodeTexture(FeatureView(data.features, np.full(n, -1)), np.full(n, np.nan),
                           np.zeros(n, dtype=bool), math.nan, "none: no images (navigation-only analysis)")
    features = FeatureView(data.features, trajectory.image_index)
    density = features.density
    mask, threshold = featureless_nodes(density, config.featureless_threshold, valid=features.ok)
    kind = ("absolute (--featureless-threshold)" if config.featureless_threshold is not None
            else "relative to the mission")
    return NodeTexture(features, density, np.asarray(mask, dtype=bool), float(threshold), kind)


def match_images(texture: NodeTexture, trajectory: FlownTrajectory, cam: Camera,
                 config: AnalysisConfig, observer: Observer) -> MeasuredLinks:
    """Measured camera links among the nodes' images, with the camera's mount yaw (image +u is
    body forward rotated by it; `replay.vision.matching`). The search margin of each pair grows
    with the odometry variance flown between its two images (neighbouring tracklines of a
    long survey are minutes of drift apart). A navigation-only analysis measures nothing."""
    if config.navigation_only:
        return MeasuredLinks.empty()
    graph = trajectory.graph
    drift = (cumulative_drift_variance(graph.odometry_cov)
             if len(graph.odometry_cov) == graph.n_nodes - 1 else None)
    # Processes, not threads, with the native thread pools (OpenMP, BLAS) at one thread:
    # registering a pair is mostly Python and small numpy calls that hold the GIL, so a second
    # thread made the stage slower (1,000 images: 11.4 s against 7.5 s), and idle pool threads
    # spin. Small missions stay in this thread (`replay.vision.process_matching`).
    # --noise paper registers as the paper-law analyses always did (RANSAC's model as OpenCV
    # refines it), so that it reproduces them; the calibrated noise needs the least-squares
    # refit, whose Fisher information gives each link's own sigma (replay.vision.matching)
    params = MatchParams(refit_rounds=0) if config.noise == "paper" else MatchParams()
    with threadpool_limits(1):
        return measure_links(texture.features, graph.states, cam.model, params=params, workers=1,
                             processes=config.workers,
                             progress=lambda done, total: observer.stage_progress(Stage.MATCH, done, total),
                             drift_var=drift, on_links=observer.links_matched, camera_yaw=cam.mount_yaw_rad)


def bound_flown(trajectory: FlownTrajectory, links: MeasuredLinks, cam: Camera,
                image_shape: tuple[int, int] | None = None, navigation_only: bool = False,
                noise: NoiseCalibration | None = None) -> FlownBounds:
    """CRLB of the flown trajectory with its measured links and with every predicted link,
    and the cross-track diagnostic (are the links across tracklines really measured?).
    image_shape: (height, width) of the decoded images, px, for the diagnostic's note.
    navigation_only: no images were measured, so the first bound is the dead-reckoning one
    (odometry and compass alone) and the diagnostic does not apply.
    noise: the noise stage's result; when calibrated, the bounds use its noise (each link's
    calibrated sigmas, the calibrated odometry and compass, `cam` its calibrated camera) and
    the paper-law bound is computed beside them (`FlownBounds.paper`)."""
    base = trajectory.graph
    pos = base.positions
    ok = separated(pos, links.links)
    warnings = []
    if not ok.all():
        warnings.append(f"{int(np.count_nonzero(~ok))} measured link(s) join nodes at the same "
                        "dead-reckoned position (vehicle stationary): left out of the CRLB")
    paper_flown = base.with_camera_links(links.links[ok], links.sigma[ok])
    calibration = noise.calibration if noise is not None and noise.calibrated else None
    if calibration is not None and noise is not None:
        cg = calibration.graph
        base = PoseGraph(base.states, base.odometry_edges, cg.odometry_cov, cg.compass_sigma)
        flown = base.with_camera_links(links.links[ok], noise.link_sigma[ok])
    else:
        flown = paper_flown
    measured = _evaluate(flown, cam.model, "the flown pose graph")
    predicted_graph = base.with_predicted_links(cam.model)
    predicted = _evaluate(predicted_graph, cam.model, "the flown pose graph")
    x_meas = int(cross_track(pos, flown.camera_links, 2 * cam.c_thresh_m).sum())
    x_pred = int(cross_track(pos, predicted_graph.camera_links, 2 * cam.c_thresh_m).sum())
    if not navigation_only and x_pred >= 10 and x_meas < 0.05 * x_pred:
        warnings.append(f"only {x_meas} of {x_pred} predicted cross-track links were measured: "
                        "adjacent tracklines overlap less than the circular-footprint model assumes"
                        f"{_aspect_note(image_shape, cam)}; the flown bound is much larger than the "
                        "predicted one")
    spacing = float(np.median(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
    scale = visibility_scale(np.concatenate([measured.std_m, predicted.std_m]), spacing)
    paper = (_evaluate(paper_flown, noise.paper_model, "the flown pose graph (paper's noise)")
             if calibration is not None and noise is not None else None)
    return FlownBounds(flown, measured, predicted_graph, predicted, x_meas, x_pred, scale,
                       int(np.count_nonzero(~ok)), tuple(warnings), paper)


def estimate_slam(trajectory: FlownTrajectory, links: MeasuredLinks, bounds: FlownBounds,
                  cam: Camera, noise: NoiseCalibration | None = None) -> SlamEstimate:
    """The maximum-likelihood estimate of the flown graph of the bound (odometry, compass and
    the measured links with their sigma; crlb.slam), started from dead reckoning: robust (a
    Cauchy pass), then a chi-square gate that leaves the false links out. With a calibrated
    noise it is the calibration's last solve (the same graph, its weights those of the
    calibrated noise to within the calibration's tolerance). MissingDataError if the graph does
    not determine it."""
    graph = bounds.graph
    ok = separated(trajectory.graph.positions, links.links)     # the links of the bound's graph
    calibration = noise.calibration if noise is not None and noise.calibrated else None
    try:
        if calibration is not None and noise is not None and noise.heading_reference is not None:
            sol, ref = calibration.solution, noise.heading_reference
        else:
            sol, ref = solve_dead_reckoned(graph, links.bearing_body[ok], links.rel_heading[ok], cam.model)
    except ValueError as exc:
        raise MissingDataError(f"cannot solve the flown pose graph: {exc}") from None
    expected = expected_false_alarms(len(graph.camera_links), sol.gate_sigma)
    return SlamEstimate(sol, graph.camera_links.copy(), ref, cam.model.camera_frame, expected,
                        tuple(slam_warnings(sol, len(graph.camera_links), expected)))


def slam_warnings(sol: SlamSolution, links: int, expected: float) -> list[str]:
    """What a solve's figures say is wrong (crlb.slam.SlamSolution): not converged, damped,
    parts given their own gauge, more links beyond the gate than the model expects, and the
    odometry pulled off by the camera links (`odometry_pull`)."""
    warnings = []
    if not sol.success:
        warnings.append(f"SLAM: the solve stopped without converging ({sol.message}, "
                        f"{sol.function_evaluations} evaluations); the estimate may be short of the optimum")
    if sol.damping > 0:
        warnings.append(f"SLAM: the pose graph's information was not numerically positive definite where the "
                        f"solve went (a direction it barely observes); its steps were damped as Levenberg-Marquardt "
                        f"does (lambda up to {sol.damping:.3g}), so that direction keeps its dead-reckoned value")
    if len(sol.gauges):
        nodes = np.unique(sol.gauges // 3)
        warnings.append(f"SLAM: {len(nodes)} part(s) of the pose graph are tied to node 0 by no measurement; each "
                        f"is held at its dead-reckoned start (nodes {nodes[:10].tolist()}"
                        f"{' ...' if len(nodes) > 10 else ''}): its estimate is relative to that")
    q = len(sol.outliers)
    if q > max(OUTLIER_EXCESS * expected, 3):
        warnings.append(f"SLAM: {q} of {links} camera links are beyond the gate ({sol.gate_sigma:g} sigma, "
                        f"at most {expected:.1f} expected under the model): false registrations, or registration "
                        f"noise above the model's sigma (chi2 per degree of freedom {sol.chi2_per_dof:.2f} without "
                        "them)")
    pull = odometry_pull(sol)
    if pull is not None:
        warnings.append(pull)
    return warnings


def odometry_pull(sol: SlamSolution) -> str | None:
    """A warning when the odometry residuals at the solution are far beyond the model: their
    chi-square has mean equal to their redundancy, at most their count R, under the model, and
    lies above the 99.9 % quantile of chi2(R) with probability below 0.1 %. Far beyond it, the
    camera links pull the estimate against the DVL: registrations noisier than their sigma (or
    false ones the gate let through) or a DVL noisier than its own: SLAM may then be worse
    than dead reckoning, and nothing without ground truth says by how much. None otherwise."""
    from scipy.special import chdtri  # chi-square's inverse survival (scipy.stats takes 0.5 s to import)

    rows = sol.odometry_rows
    if rows < 2 or not np.isfinite(sol.odometry_chi2):
        return None
    limit = float(chdtri(rows, ODOMETRY_PULL_P))
    if sol.odometry_chi2 <= limit:
        return None
    return (f"SLAM: the odometry residuals' chi-square is {sol.odometry_chi2:.0f} for {rows} rows (above "
            f"{limit:.0f} with probability {ODOMETRY_PULL_P:g} under the model): the camera links pull the estimate "
            "against the DVL (registrations noisier than their sigma, or a DVL noisier than its own); SLAM may be "
            "worse than dead reckoning here")


def compare_ground_truth(data: LogData, trajectory: FlownTrajectory, bounds: FlownBounds,
                         slam: SlamEstimate | None) -> GroundTruth | None:
    """Dead reckoning and the SLAM estimate against the log's ground truth (None without a
    ground_truth topic): errors with the gauge at node 0, NEES against the flown CRLB; dead
    reckoning alone when the SLAM stage failed. Warns when SLAM's RMS error exceeds dead
    reckoning's, with what the solve's figures say about why (`worse_than_dead_reckoning`)."""
    series = data.survey.ground_truth
    if series is None:
        return None
    truth = truth_at_nodes(series, trajectory.t)
    covered = np.all(np.isfinite(truth), axis=1)
    cov = bounds.measured.cov[:, :2, :2]
    bound = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    topic = data.survey.roles.ground_truth or "ground truth"
    dr = trajectory.graph.states
    nan = np.full(len(dr), np.nan)
    h_slam = np.where(covered, wrap_angle(slam.states[:, 2] - truth[:, 2]), np.nan) if slam is not None else nan
    h_dr = np.where(covered, wrap_angle(dr[:, 2] - truth[:, 2]), np.nan)
    if not covered[0]:
        return GroundTruth(topic, truth, covered, None, None, bound, h_slam, h_dr,
                           note=f"{topic} has no pose at node 0 (t = {trajectory.t[0]:.3f} s), the anchor: "
                                "the gauge cannot be aligned, so no errors are reported")
    if covered.sum() < 2:
        return GroundTruth(topic, truth, covered, None, None, bound, h_slam, h_dr,
                           note=f"{topic} covers only node 0: nothing to compare")
    c_dr = consistency(dr, truth, cov)
    c_slam = consistency(slam.states, truth, cov) if slam is not None else None
    warnings = () if c_slam is None or slam is None else worse_than_dead_reckoning(c_slam, c_dr, slam)
    return GroundTruth(topic, truth, covered, c_slam, c_dr, bound, h_slam, h_dr, warnings=warnings)


def worse_than_dead_reckoning(c_slam: Consistency, c_dr: Consistency, slam: SlamEstimate) -> tuple[str, ...]:
    """The warning when SLAM's RMS error against the ground truth exceeds dead reckoning's,
    with the solve's own evidence of why: the odometry pulled off (`odometry_pull`), the camera
    residuals' chi-square per degree of freedom above 1, the links beyond the gate."""
    if not c_slam.rms_error_m > c_dr.rms_error_m:
        return ()
    sol = slam.solution
    why = []
    if odometry_pull(sol) is not None:
        why.append(f"the camera links pull against the DVL (odometry chi-square {sol.odometry_chi2:.0f} for "
                   f"{sol.odometry_rows} rows)")
    if sol.chi2_per_dof > 1.5:
        why.append(f"the measurements scatter {math.sqrt(sol.chi2_per_dof):.2f} times their sigma (chi2 per degree "
                   f"of freedom {sol.chi2_per_dof:.2f})")
    if len(sol.outliers) > max(OUTLIER_EXCESS * slam.expected_false_alarms, 3):
        why.append(f"{len(sol.outliers)} links beyond the gate ({slam.expected_false_alarms:.1f} expected)")
    if not why:
        why.append("the solve's figures fit the model: the registrations may share an error the model does not "
                   "have (a camera mount or field of view off, a biased heading)")
    return (f"SLAM is worse than dead reckoning against the ground truth (RMS {c_slam.rms_error_m:.3g} m against "
            f"{c_dr.rms_error_m:.3g} m): " + "; ".join(why),)


def check_mount(trajectory: FlownTrajectory, links: MeasuredLinks, bounds: FlownBounds, slam: SlamEstimate | None,
                cam: Camera) -> MountCheck:
    """The mount yaw the measured links give against the dead reckoning (crlb.mount), and a
    warning when the assumed one (--camera-yaw, /tf_static or the default 0) is more than
    MOUNT_SIGMA sigma from it. The links the SLAM gate left out are not used; without SLAM,
    those the robust heading reference rejects. The headings are the SLAM's heading reference
    (compass and relative headings only: no bearing), or the robust one made here. The run
    does not re-match with the measured mount: the warning says how to."""
    graph = bounds.graph
    assumed, source = cam.mount_yaw_deg, cam.mount_yaw_source
    if not len(graph.camera_links):
        return MountCheck(None, assumed, source, note="no measured link")
    ok = separated(trajectory.graph.positions, links.links)
    bearing, rel = links.bearing_body[ok], links.rel_heading[ok]
    if slam is not None:
        ref, use = slam.heading_reference, ~np.isin(np.arange(len(graph.camera_links)), slam.solution.outliers)
    else:
        ref, suspect = robust_heading_reference(graph, graph.states[:, 2], rel)
        use = ~suspect
    tg = trajectory.graph
    compass = tg.compass_sigma[np.isfinite(tg.compass_sigma)]
    common = float(np.median(compass) / math.sqrt(len(compass))) if len(compass) else 0.0
    est = mount_offset(bearing, graph.camera_links, tg.positions, ref, graph.bearing_sigma, tg.odometry_cov,
                       common, use)
    if est is None:
        return MountCheck(None, assumed, source, note="too few usable links to measure the mount")
    check = MountCheck(est, assumed, source)
    if not est.disagrees(MOUNT_SIGMA):
        return check
    n_sigma = abs(est.offset_rad) / est.sigma_rad
    return dataclasses.replace(check, warnings=(
        f"camera mount: the measured links put image +u at {check.estimated_deg:.2f} +- {check.sigma_deg:.2f} deg "
        f"from body forward, {n_sigma:.0f} sigma from the "
        f"{assumed:g} deg assumed ({source}); if the mount is not known, re-run with --camera-yaw "
        f"{check.estimated_deg:.1f} (the links were matched with the assumed one)",))


def _aspect_note(shape: tuple[int, int] | None, cam: Camera) -> str:
    """Why a 4:3 image sees less across track than the circular footprint model assumes: the
    FOV spans the image width, which lies at the mount yaw psi from body forward, so across
    track (body y) the image spans (W |sin psi| + H |cos psi|) / W footprint widths."""
    if not shape:
        return ""
    psi = cam.mount_yaw_rad
    ratio = (shape[1] * abs(math.sin(psi)) + shape[0] * abs(math.cos(psi))) / shape[1]
    if ratio >= 0.99:
        return ""
    return (f" (images are {shape[1]}x{shape[0]} px at a mount yaw of {cam.mount_yaw_deg:g} deg: across-track "
            f"they span only {ratio:.2f} C_thresh = {cam.c_thresh_m * ratio:.3f} m)")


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


def replan_survey(bounds: FlownBounds, texture: NodeTexture, cam: Camera,
                  coverage: Coverage | None = None) -> Replanned:
    """Featureless regions (outlined along the survey's tracklines) and the re-plan that
    drops their camera nodes and spends the saved budget on the same pattern; with
    `coverage`, passes over its holidays are appended (replay.coverage.infill)."""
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
    infill = None
    if coverage is not None and coverage.area is not None:
        spacing = min(pattern.spacing_h_m or cam.c_thresh_m, coverage.area.swath_m)
        rp, infill = with_holiday_infill(rp, coverage, spacing, 0.5 * cam.c_thresh_m)
    return Replanned(pattern, regions, rp, infill)


def bound_replanned(replanned: Replanned, cam: Camera) -> ReplannedBounds:
    """CRLB of the re-planned survey; its area is that of the camera nodes' footprints."""
    rp = replanned.replan
    return ReplannedBounds(_evaluate(rp.graph, cam.model, "the re-planned survey", rp.camera))


def _evaluate(graph, model: SensorModel, what: str, camera_mask: np.ndarray | None = None) -> Evaluation:
    """crlb.evaluate, with a graph the CRLB cannot bound reported as missing data (exit 4)."""
    if not (np.all(np.isfinite(graph.states)) and np.all(np.isfinite(graph.odometry_cov))):
        raise MissingDataError(f"cannot bound {what}: its dead-reckoned poses or odometry are not finite "
                               "(check the DVL and heading values of the log)")
    try:
        return evaluate(graph, model, camera_mask=camera_mask)
    except (UnboundedNodesError, SingularInformationError) as exc:
        raise MissingDataError(f"cannot bound {what}: {exc}; the log's navigation does not tie "
                               "every node to the start (check DVL and heading coverage)") from None
    except np.linalg.LinAlgError:       # an odometry covariance that cannot be inverted
        raise MissingDataError(f"cannot bound {what}: an odometry covariance is singular (check the DVL's "
                               "velocity covariance in the log)") from None


def build_mosaic(log: LogFile, config: AnalysisConfig, data: LogData, trajectory: FlownTrajectory,
                 slam: SlamEstimate | None, texture: NodeTexture, cam: Camera,
                 observer: Observer, links: np.ndarray | None = None) -> SeabedMosaic | None:
    """The seabed photomosaic: the images read a second time, decoded at about the mosaic's
    resolution, placed at the SLAM estimate's node poses (the best estimate the run has:
    dead reckoning corrected by every registration; the dead-reckoned poses when SLAM failed)
    with the node's altitude (the scene depth where unknown), blended latest on top; the
    photometric agreement of the links (the SLAM estimate's; `links` (k, 2) without it, the
    flown bound's). None when the mosaic is off or no image was decoded."""
    from ..mosaic import MosaicBuilder, MosaicParams, footprint_polygons, reduction_for

    resolution = config.mosaic_resolution_m
    shape = data.survey.image_shape
    if resolution is None or shape is None or data.navigation_only:
        return None
    width = shape[1]
    k = reduction_for(width, cam.c_thresh_m, resolution)
    if slam is not None:
        states, pose_source, links = slam.states, "SLAM", slam.links
    else:
        states, pose_source = trajectory.graph.states, "dead reckoning (the SLAM stage failed)"
        if links is None:
            links = np.zeros((0, 2), dtype=np.int64)
    node_of = {int(img): i for i, img in enumerate(trajectory.image_index)}
    depth = np.where(np.isfinite(trajectory.altitude) & (trajectory.altitude > 0), trajectory.altitude,
                     cam.scene_depth_m)
    builder = MosaicBuilder(cam.model.fov, cam.mount_yaw_rad, links,
                            MosaicParams(resolution_m=resolution), worker_process=config.workers > 1)
    total = len(data.survey.image_t)

    def sink(index: int, t_s: float, image: np.ndarray | None) -> None:
        node = node_of.get(index)
        if node is not None:
            builder.add(node, image, states[node], float(depth[node]))
        observer.stage_progress(Stage.MOSAIC, index + 1, total)

    try:
        log.read_images(config.topics, sink, k)
    except BaseException:
        builder.abort()
        raise
    f = texture.featureless
    footprints = footprint_polygons(states[f], depth[f], cam.model.fov, (shape[1], shape[0]),
                                    cam.mount_yaw_rad)
    return SeabedMosaic(builder.finish(), resolution, k, pose_source, footprints)


def suggest_plan(max_std_m: float, cam: Camera, nodes: int, replanned: Replanned | None,
                 observer: Observer) -> Suggestion:
    """Design sweep at the mission's scene depth and node count (paper Fig. 6 range, in units
    of the scene depth); the best (d, h) within max_std_m. Trackline length: the flown
    pattern's (the re-plan's estimate of it), else 20 scene depths (also when the re-plan
    failed)."""
    z = cam.scene_depth_m
    pattern = replanned.pattern if replanned is not None else None
    L = pattern.line_length_m if pattern is not None and pattern.kind == "boustrophedon" \
        and pattern.line_length_m > 0 else 20.0 * z
    d_values = np.round(np.arange(0.1, 1.01, 0.1) * z, 6)
    h_values = np.round(np.arange(0.1, 1.51, 0.1) * z, 6)
    total = len(d_values) * len(h_values)
    observer.stage_progress(Stage.SWEEP, 0, total)
    res = sweep(d_values, h_values, nodes, cam.model, line_length=L,
                progress=lambda done, t: observer.stage_progress(Stage.SWEEP, done, t))
    best = best_plan(res, max_std_m)
    edge: tuple[str, ...] = ()
    if best is not None:
        edge = tuple(name for name, v, grid in (("d", best.d, d_values), ("h", best.h, h_values))
                     if np.isclose(v, grid.min()) or np.isclose(v, grid.max()))
    return Suggestion(max_std_m, nodes, L, d_values, h_values,
                      "d 0.1..1.0 x scene depth, h 0.1..1.5 x scene depth (paper Fig. 6 range)",
                      best, edge)
