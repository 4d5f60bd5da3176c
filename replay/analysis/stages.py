"""The stages of `survey-replay LOG`: each takes results and returns a frozen result.

Side effects happen only in observers (`replay.analysis.observers`): the read stage tells them
about each image as it streams, the matching stage about each batch of links.
Frames and units: see `replay.analysis.results`.
"""
from __future__ import annotations

import math

import numpy as np

from crlb import SensorModel, estimate_pattern, evaluate, replan
from crlb.design import best_plan, sweep
from crlb.graph import separated
from crlb.marginals import SingularInformationError, UnboundedNodesError
from crlb.metrics import Evaluation
from crlb.replan import cross_track

from ..errors import MissingDataError
from ..logs.logfile import LogFile
from ..logs.samples import log_time_ns
from ..navigation import FlownTrajectory, dead_reckon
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
from .results import Camera, FlownBounds, LogData, NodeTexture, Replanned, ReplannedBounds, SeabedMosaic, Suggestion

#: Scene depth when neither the command line nor the log gives one, metres.
DEFAULT_SCENE_DEPTH_M = 1.5
READ = "read log + features"
MATCH = "vision links"
SWEEP = "design sweep"
MOSAIC = "mosaic"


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
    """The sensor model before the scene depth is known: defaults plus the camera's FOV."""
    return SensorModel(fov=math.radians(config.camera.fov_deg))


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


def build_mosaic(log: LogFile, config: AnalysisConfig, data: LogData, trajectory: FlownTrajectory,
                 bounds: FlownBounds, texture: NodeTexture, cam: Camera, observer: Observer) -> SeabedMosaic | None:
    """The seabed photomosaic: the images read a second time, decoded at about the mosaic's
    resolution, placed at the dead-reckoned node poses with the node's altitude (the scene
    depth where unknown), blended latest on top; the measured links' photometric agreement.
    None when the mosaic is off or no image was decoded."""
    from ..mosaic import MosaicBuilder, MosaicParams, footprint_polygons, reduction_for

    resolution = config.mosaic_resolution_m
    shape = data.survey.image_shape
    if resolution is None or shape is None:
        return None
    width = shape[1]
    k = reduction_for(width, cam.c_thresh_m, resolution)
    graph = bounds.graph
    node_of = {int(img): i for i, img in enumerate(trajectory.image_index)}
    depth = np.where(np.isfinite(trajectory.altitude) & (trajectory.altitude > 0), trajectory.altitude,
                     cam.scene_depth_m)
    builder = MosaicBuilder(cam.model.fov, 0.0, graph.camera_links, MosaicParams(resolution_m=resolution))
    total = len(data.survey.image_t)

    def sink(index: int, t_s: float, image: np.ndarray | None) -> None:
        node = node_of.get(index)
        if node is not None:
            builder.add(node, image, graph.states[node], float(depth[node]))
        observer.stage_progress(MOSAIC, index + 1, total)

    try:
        log.read_images(config.topics, sink, k)
    except BaseException:
        builder.canvas.close()
        raise
    f = texture.featureless
    footprints = footprint_polygons(graph.states[f], depth[f], cam.model.fov, (shape[1], shape[0]))
    return SeabedMosaic(builder.finish(), resolution, k, "dead reckoning", footprints)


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
