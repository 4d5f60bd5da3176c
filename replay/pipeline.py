"""The run of `survey-replay LOG` (DESIGN.md §6-§9), stage by stage.

    read log (+ ORB features and recorded images, streamed)  ->  dead reckoning
    ->  vision links  ->  CRLB flown (measured links) and flown (all predicted links)
    ->  featureless regions + re-plan + CRLB  ->  report.json, nodes.csv,
    waypoints.csv, summary PNG, .rrd  ->  summary table.

Positions are local ENU metres from the dead-reckoning start, headings ENU yaw
(rad), times seconds from the log start. Every user problem is a
`replay.errors` exception (exit codes of DESIGN.md §7).
"""
from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from crlb import SensorModel
from crlb import evaluate as _evaluate
from crlb.marginals import SingularInformationError, UnboundedNodesError
from crlb.metrics import METRIC_DEFINITION

from . import report as rep
from .errors import MissingDataError, OutputError, UsageError
from .logs.reader import inspect_log, read_survey
from .navigation import dead_reckon
from .outputs import _check_target, ensure_output_dir, protect_inputs
from .replan import Replan, cross_track, replan, with_predicted_links
from .vision import (FeatureExtractor, StreamingExtractor, cumulative_drift_variance, featureless_nodes,
                     featureless_regions, measure_links)
from .viz import Recorder, visibility_scale

DEFAULT_SCENE_DEPTH_M = 1.5


@dataclass
class Options:
    """Options of one analysis (the command line of `survey-replay LOG`).

    fov_deg: horizontal field of view, degrees. scene_depth_m: altitude / stand-off
    (None: median altitude of the nodes, else 1.5 m). featureless_threshold:
    absolute density threshold (None: relative to the mission). rrd: recording
    path (None: beside the outputs); no_rrd: do not save one.
    """

    log: Path
    out_dir: Path | None = None
    rrd: Path | None = None
    no_rrd: bool = False
    spawn: bool = False
    connect: str | None = None
    dvl: str | None = None
    heading: str | None = None
    images: str | None = None
    altitude: str | None = None
    frame: str = "enu"
    heading_units: str = "deg"
    fov_deg: float = 40.0
    scene_depth_m: float | None = None
    featureless_threshold: float | None = None
    suggest_max_std: float | None = None
    quiet: bool = False
    workers: int = 2
    png: bool = True


@dataclass
class Outputs:
    """Paths of the output files of one run."""

    report: Path
    nodes_csv: Path
    waypoints_csv: Path
    png: Path | None
    rrd: Path | None

    @staticmethod
    def for_log(opts: Options) -> "Outputs":
        log = Path(opts.log)
        stem = log.name if log.is_dir() else log.stem
        out = Path(opts.out_dir) if opts.out_dir is not None else (log.resolve().parent)
        rrd = None if opts.no_rrd else (Path(opts.rrd) if opts.rrd else out / f"{stem}.rrd")
        return Outputs(out / f"{stem}.report.json", out / f"{stem}.nodes.csv",
                       out / f"{stem}.waypoints.csv", out / f"{stem}.png" if opts.png else None, rrd)


@dataclass
class RunResult:
    """Everything a run computed (for tests and the benchmark)."""

    report: dict
    outputs: Outputs
    timings: dict[str, float] = field(default_factory=dict)
    flown: Any = None
    replanned: Replan | None = None


class StageTimer:
    """Wall-clock seconds per stage, in order."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _area_fn() -> tuple[Callable[[np.ndarray, float], float], str]:
    """The coverage-area function for flown / re-planned trajectories and its definition:
    crlb's exact union of the camera footprints, applied to the nodes that take images."""
    from crlb.metrics import AREA_DEFINITION, footprint_union_area

    return footprint_union_area, (AREA_DEFINITION + "; flown: every node; re-planned: the kept "
                                  "and added camera nodes")


def evaluate(graph, model: SensorModel, what: str = "the flown pose graph"):
    """crlb.evaluate, with a graph the CRLB cannot bound reported as missing data (exit 4)."""
    try:
        return _evaluate(graph, model)
    except (UnboundedNodesError, SingularInformationError) as exc:
        raise MissingDataError(f"cannot bound {what}: {exc}; the log's navigation does not tie "
                               "every node to the start (check DVL and heading coverage)") from None


def _probe_writable(directory: Path) -> None:
    """Fail early (exit 5) if files cannot be created in `directory` (os.access lies to root)."""
    ensure_output_dir(directory)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".survey-replay-probe.", dir=directory)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"cannot write in output directory {directory}: "
                          f"{exc.strerror or exc}; choose another with --out") from None


def _scene_depth(opts: Options, node_altitude: np.ndarray | None) -> tuple[float, str]:
    if opts.scene_depth_m is not None:
        if not opts.scene_depth_m > 0:
            raise UsageError(f"--scene-depth must be positive, got {opts.scene_depth_m}")
        return float(opts.scene_depth_m), "option --scene-depth"
    if node_altitude is not None:
        a = np.asarray(node_altitude, dtype=float)
        a = a[np.isfinite(a) & (a > 0)]
        if len(a):
            return float(np.median(a)), f"median altitude at {len(a)} node(s) (DVL / altitude topic)"
    return DEFAULT_SCENE_DEPTH_M, f"default {DEFAULT_SCENE_DEPTH_M} m (no altitude in the log)"


class _Progress:
    """A rich progress bar (stderr) or nothing when quiet."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar = None
        if not quiet:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
                                TimeElapsedColumn(), TimeRemainingColumn(),
                                console=Console(stderr=True), transient=False)

    def __enter__(self) -> "_Progress":
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self.bar is not None:
            if exc_type is not None:          # an error: leave only its one-line message
                self.bar.live.transient = True
            self.bar.stop()

    def task(self, description: str, total: float | None, unit: str,
             rate_count: Callable[[], float] | None = None) -> Callable[..., None]:
        """A callback update(done, total=None) for one stage. The rate column shows
        `rate_count()` (default: done) per second, in `unit`."""
        if self.bar is None:
            return lambda *a, **k: None
        tid = self.bar.add_task(description, total=total, rate="")
        t0 = time.perf_counter()
        bar = self.bar

        def update(done: float, total: float | None = None, *_: Any) -> None:
            dt = time.perf_counter() - t0
            count = rate_count() if rate_count is not None else done
            rate = f"{count / dt:,.1f} {unit}/s" if dt > 0 and count else ""
            bar.update(tid, completed=done, rate=rate, **({"total": total} if total else {}))
        return update


def run(opts: Options) -> RunResult:
    """Run the whole analysis; write the outputs; return what was computed."""
    timer = StageTimer()
    warnings: list[str] = []
    log_path = Path(opts.log)
    if not 0 < opts.fov_deg < 180:
        raise UsageError(f"--fov must be between 0 and 180 degrees, got {opts.fov_deg}")
    if opts.frame not in ("enu", "ned"):
        raise UsageError(f"--frame must be enu or ned, got {opts.frame!r}")
    outputs = Outputs.for_log(opts)
    with timer("inspect"):
        info = inspect_log(str(log_path))          # InputError (exit 3) if unreadable
    protect_inputs([log_path])
    targets = [outputs.report, outputs.nodes_csv, outputs.waypoints_csv, outputs.png, outputs.rrd]
    for t in targets:             # refuse outputs over / inside the input before touching anything
        if t is not None:
            _check_target(t)
    for p in {t.parent for t in targets if t is not None}:
        _probe_writable(p)
    rec = Recorder(rrd_path=outputs.rrd, spawn=opts.spawn, connect=opts.connect,
                   recording_name=log_path.name)
    ok = False
    try:
        result = _run_stages(opts, info, outputs, rec, timer, warnings)
        ok = True
    finally:
        with timer("write rrd"):
            rec.close(ok=ok)
    result.report["warnings"] += rec.warnings
    result.timings = dict(timer.timings)
    result.report["timings_s"] = {k: round(v, 3) for k, v in timer.timings.items()}
    # The report is written last so it carries every stage's timing (rrd included).
    rep.write_report(outputs.report, result.report)
    return result


def _run_stages(opts: Options, info: Any, outputs: Outputs, rec: Recorder, timer: StageTimer,
                warnings: list[str]) -> RunResult:
    """Every stage after the log was opened; `warnings` collects the run's warnings."""
    log_path = Path(opts.log)
    extractor = FeatureExtractor()
    with _Progress(opts.quiet) as prog:
        # ---------------------------------------------------------------- read + features
        with timer("read log + features"):
            count = [0]
            upd = prog.task("reading log", getattr(info, "message_count", None) or None, "images",
                            rate_count=lambda: count[0])
            t0 = int(getattr(info, "t0_ns", 0))
            with StreamingExtractor(extractor, workers=opts.workers) as stream:
                def sink(index: int, t_s: float, gray: np.ndarray | None) -> None:
                    stream.submit(index, gray)
                    rec.image(index, int(t0 + round(t_s * 1e9)), gray)
                    count[0] += 1

                log = read_survey(str(log_path), dvl=opts.dvl, heading=opts.heading,
                                  images=opts.images, altitude=opts.altitude, frame=opts.frame,
                                  heading_units=opts.heading_units, image_sink=sink, progress=upd)
                features_all = stream.results(len(log.image_t))
            total_msgs = getattr(info, "message_count", 0) or 1
            upd(total_msgs, total_msgs)
            img_t_ns = (log.t0_ns + np.round(np.asarray(log.image_t) * 1e9)).astype(np.int64)
            rec.keypoints(np.arange(len(features_all)), img_t_ns[:len(features_all)], features_all)
        warnings += list(log.warnings)
        # ---------------------------------------------------------------- dead reckoning
        with timer("dead reckoning"):
            base_model = SensorModel(fov=float(np.deg2rad(opts.fov_deg)))
            traj = dead_reckon(log, base_model)
            warnings += list(traj.warnings)
            z, z_source = _scene_depth(opts, traj.altitude)
            model = base_model.with_(scene_depth=z)
        graph0 = traj.graph
        n = graph0.n_nodes
        if n < 3:
            raise MissingDataError(f"{log_path}: only {n} node(s) (images with navigation); "
                                   "the analysis needs at least 3")
        pos = graph0.positions
        t_ns = (log.t0_ns + np.round(np.asarray(traj.t) * 1e9)).astype(np.int64)
        img_idx = np.asarray(traj.image_index, dtype=np.int64)
        if not np.array_equal(img_idx, np.arange(n)):
            warnings.append("some image stamps were dropped or reordered: in the recording, "
                            "camera/image is indexed by the image's position in the log on the "
                            "`node` timeline (use the `time` timeline to match it to a node)")
        feats = [features_all[i] for i in img_idx]
        density = np.array([f.density for f in feats], dtype=float)
        node_ids = np.arange(n)
        rec.trajectory("world/flown", pos, density=density)
        rec.vehicle(node_ids, t_ns, pos)
        rec.scalars("plots/feature_density", node_ids, density, t_ns, name="feature density",
                    color=(60, 170, 90))
        # ---------------------------------------------------------------- vision links
        with timer("vision links"):
            upd = prog.task("matching images", None, "pairs")
            # Per-pair search margin from the odometry flown between the two images: the
            # neighbouring trackline of a long survey is minutes of drift away.
            drift = (cumulative_drift_variance(graph0.odometry_cov)
                     if len(graph0.odometry_cov) == graph0.n_nodes - 1 else None)
            live = _LiveLinks(rec, pos)
            ml = measure_links(feats, graph0.states, model, workers=opts.workers, progress=upd,
                               drift_var=drift, on_links=live.add)
            links, sigma = np.asarray(ml.links).reshape(-1, 2), np.asarray(ml.sigma)
            r = np.linalg.norm(pos[links[:, 1]] - pos[links[:, 0]], axis=1) if len(links) else np.zeros(0)
            if np.any(r <= 1e-9):      # a bearing between coincident dead-reckoned nodes is undefined
                warnings.append(f"{int(np.sum(r <= 1e-9))} measured link(s) join nodes at the same "
                                "dead-reckoned position (vehicle stationary): left out of the CRLB")
                links, sigma = links[r > 1e-9], sigma[r > 1e-9]
            flown = graph0.with_camera_links(links, sigma)
        rec.links("world/flown/links/measured", pos, flown.camera_links, (40, 120, 255, 160))
        # ---------------------------------------------------------------- CRLB flown
        with timer("crlb flown"):
            ev_flown = evaluate(flown, model)
            flown_pred = with_predicted_links(graph0, model)
            ev_pred = evaluate(flown_pred, model)
        rec.links("world/flown/links/predicted", pos, flown_pred.camera_links, (160, 160, 160, 60))
        spacing = float(np.median(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
        scale = visibility_scale(np.concatenate([ev_flown.std_m, ev_pred.std_m]), spacing)
        rec.ellipses("world/flown/ellipses", pos, ev_flown.cov, ev_flown.std_m, scale)
        rec.scalars("plots/std/flown", node_ids, ev_flown.std_m, t_ns, name="flown (measured links)",
                    color=(40, 120, 255))
        rec.scalars("plots/std/flown_predicted", node_ids, ev_pred.std_m, t_ns,
                    name="flown (predicted links)", color=(150, 150, 150))
        # ---------------------------------------------------------------- featureless + re-plan
        with timer("featureless + re-plan"):
            mask, threshold = featureless_nodes(density, opts.featureless_threshold,
                                                valid=[f.ok for f in feats])
            mask = np.asarray(mask, dtype=bool)
            regions = featureless_regions(pos, mask, model.c_thresh)
            remove = np.zeros(n, dtype=bool)
            for r in regions:
                remove[np.asarray(r.nodes, dtype=np.int64)] = True
            bboxes = [list(map(float, r.bbox_m)) for r in regions]
            rp = replan(flown, remove, model, regions_bbox=bboxes)
            warnings += rp.warnings
        rec.regions(bboxes, [f"featureless region {k} ({len(r.nodes)} nodes)"
                             for k, r in enumerate(regions)])
        rec.trajectory("world/flown", pos, density=density, featureless=mask)
        with timer("crlb re-planned"):
            ev_rp = evaluate(rp.graph, model, "the re-planned survey")
        rpos = rp.graph.positions
        rdens = np.full(rp.graph.n_nodes, np.nan)
        src = rp.source >= 0
        rdens[src] = density[rp.source[src]]
        rec.trajectory("world/replanned", rpos, color=(255, 170, 60))
        rec.points("world/replanned/added", rpos[~src], (255, 120, 0, 255), radius=0.03)
        rec.points("world/replanned/removed", pos[rp.removed], (120, 120, 120, 255), radius=0.02)
        rec.links("world/replanned/links/predicted", rpos, rp.graph.camera_links, (255, 170, 60, 60))
        rec.ellipses("world/replanned/ellipses", rpos, ev_rp.cov, ev_rp.std_m, scale)
        rec.scalars("plots/std/replanned", np.arange(rp.graph.n_nodes), ev_rp.std_m,
                    name="re-planned (predicted links)", color=(255, 140, 0))
        # ---------------------------------------------------------------- report
        with timer("report"):
            area_fn, area_def = _area_fn()
            flown_area = area_fn(pos, model.c_thresh)
            rp_area = area_fn(rpos[rp.camera], model.c_thresh)
            report = _build_report(opts, log, info, model, z, z_source, outputs, flown, ev_flown,
                                   flown_pred, ev_pred, ml, rp, ev_rp, mask, threshold, regions,
                                   flown_area, rp_area, area_def, scale, warnings)
        if opts.suggest_max_std is not None:
            with timer("design sweep"):
                report["suggestion"] = _suggest(opts.suggest_max_std, model, n, rp, prog)
        rec.text(_markdown(report))
        with timer("write csv"):
            counts = rep.measured_link_counts(n, flown.camera_links)
            rep.write_atomic(outputs.nodes_csv, rep.nodes_csv_text(
                time_s=np.asarray(traj.t), states=flown.states, std_m=ev_flown.std_m,
                det_std_m=ev_flown.det_std_m, feature_density=density, featureless=mask,
                measured_links=counts))
            rep.write_atomic(outputs.waypoints_csv, rep.waypoints_csv_text(
                rp.waypoints, rp.waypoint_camera, rp.waypoint_segment))
        if outputs.png is not None:
            with timer("summary png"):
                from .summary_plot import render_summary

                render_summary(outputs.png, flown_xy=pos, flown_cov=ev_flown.cov,
                               flown_std=ev_flown.std_m, replanned_xy=rpos, replanned_cov=ev_rp.cov,
                               replanned_std=ev_rp.std_m, replanned_camera=rp.camera,
                               removed_xy=pos[rp.removed], regions_bbox=bboxes,
                               measured_links=flown.camera_links, ellipse_scale=scale,
                               featureless=mask, replanned_added=~src, title=f"{log_path.name}: CRLB, flown vs re-planned "
                               f"(C_thresh {model.c_thresh:.3f} m, ellipses x{scale:g})")
    return RunResult(report, outputs, flown=flown, replanned=rp)


def _build_report(opts, log, info, model: SensorModel, z, z_source, outputs: Outputs, flown,
                  ev_flown, flown_pred, ev_pred, ml, rp: Replan, ev_rp, mask, threshold, regions,
                  flown_area, rp_area, area_def, scale, warnings) -> dict:
    roles = log.roles
    n = flown.n_nodes
    fl_len = rep.path_length(flown.positions)
    topics = {"dvl": roles.dvl, "heading": roles.heading, "images": roles.images,
              "altitude": roles.altitude}
    # Cross-track links (nodes > 2 C_thresh apart along the path) carry the survey's
    # cross-line constraints; compare measured with predicted (a field diagnostic).
    x_meas = int(cross_track(flown.positions, flown.camera_links, 2 * model.c_thresh).sum())
    x_pred = int(cross_track(flown.positions, flown_pred.camera_links, 2 * model.c_thresh).sum())
    if x_pred >= 10 and x_meas < 0.05 * x_pred:
        shape = getattr(log, "image_shape", None)
        aspect = (f" (images are {shape[1]}x{shape[0]} px: across-track they span only "
                  f"{shape[0] / shape[1]:.2f} C_thresh = {model.c_thresh * shape[0] / shape[1]:.3f} m)"
                  if shape else "")
        warnings.append(f"only {x_meas} of {x_pred} predicted cross-track links were measured: "
                        "adjacent tracklines overlap less than the circular-footprint model assumes"
                        f"{aspect}; the flown bound is much larger than the predicted one")
    block_flown = rep.graph_block(
        nodes=n, links_predicted=len(flown_pred.camera_links), links_measured=len(flown.camera_links),
        std_m=ev_flown.std_m, det_std_m=ev_flown.det_std_m, area_m2=flown_area, path_length_m=fl_len,
        camera_links="measured", measured_inliers_median=(float(np.median(ml.inliers))
                                                          if len(ml.inliers) else None),
        links_measured_cross_track=x_meas, links_predicted_cross_track=x_pred,
        cross_track_definition="links between nodes more than 2 C_thresh apart along the path")
    block_pred = rep.graph_block(
        nodes=n, links_predicted=len(flown_pred.camera_links), links_measured=None,
        std_m=ev_pred.std_m, det_std_m=ev_pred.det_std_m, area_m2=flown_area, path_length_m=fl_len,
        camera_links="predicted (every pair closer than C_thresh)")
    block_rp = rep.graph_block(
        nodes=rp.graph.n_nodes, links_predicted=len(rp.graph.camera_links), links_measured=None,
        std_m=ev_rp.std_m, det_std_m=ev_rp.det_std_m, area_m2=rp_area,
        path_length_m=rp.path_length_m, removed_nodes=rp.removed_nodes, added_nodes=rp.added_nodes,
        removed_node_ids=[int(i) for i in rp.removed],
        camera_nodes=int(rp.camera.sum()), waypoints=int(len(rp.waypoints)),
        pattern=rp.pattern.as_dict(),
        camera_links="predicted among camera nodes (none in featureless regions)",
        odometry=("flown legs kept, merged across removed nodes (covariances summed); extension "
                  "legs at the flown median odometry variance per metre"))
    n_feat = int(np.count_nonzero(mask))
    return {
        "schema": rep.SCHEMA,
        "input": {"path": str(opts.log), "format": log.format, "topics": topics,
                  "duration_s": float(log.duration_s), "t0_ns": int(log.t0_ns),
                  "frame": opts.frame, "frame_applied": ("NED input converted to ENU" if opts.frame == "ned"
                                                         else "ENU (ROS REP 103), as recorded"),
                  "heading_units": opts.heading_units, "images": int(len(log.image_t)),
                  "role_notes": list(getattr(roles, "notes", []))},
        "camera": {"fov_deg": float(opts.fov_deg), "scene_depth_m": float(z),
                   "scene_depth_source": z_source, "c_thresh_m": float(model.c_thresh)},
        "model": {"sigma_v_mps": model.sigma_v, "sigma_h_deg": float(np.rad2deg(model.sigma_h)),
                  "sigma_c0_deg": float(np.rad2deg(model.sigma_c0)),
                  "sigma_floor_deg": float(np.rad2deg(model.sigma_floor)),
                  "gamma_exponent": model.gamma_exponent, "dvl_period_s": model.dvl_period,
                  "anchor_information": model.anchor_information, "camera_frame": model.camera_frame,
                  "metric": METRIC_DEFINITION, "area_definition": area_def,
                  "ellipse_scale": scale},
        "flown": block_flown,
        "flown_predicted": block_pred,
        "replanned": block_rp,
        "featureless": {"nodes": n_feat, "fraction": n_feat / n if n else 0.0,
                        "threshold": None if threshold is None else float(threshold),
                        "threshold_kind": ("absolute (--featureless-threshold)"
                                           if opts.featureless_threshold is not None
                                           else "relative to the mission"),
                        "removed_nodes": rp.removed_nodes,
                        "regions": [{"bbox_m": [float(v) for v in r.bbox_m],
                                     "nodes": int(len(r.nodes))} for r in regions]},
        "outputs": {"rrd": None if outputs.rrd is None else str(outputs.rrd),
                    "nodes_csv": str(outputs.nodes_csv), "waypoints_csv": str(outputs.waypoints_csv),
                    "report": str(outputs.report),
                    "png": None if outputs.png is None else str(outputs.png)},
        "nodes_csv_columns": rep.NODES_UNITS,
        "warnings": list(warnings),
    }


def _suggest(max_std: float, model: SensorModel, n: int, rp: Replan, prog: _Progress) -> dict:
    """Design sweep at the mission's scene depth and node count; the best (d, h) within max_std."""
    from crlb.design import best_plan, sweep

    if not max_std > 0:
        raise UsageError(f"--suggest-max-std must be positive, got {max_std}")
    z = model.scene_depth
    L = rp.pattern.line_length_m if rp.pattern.kind == "boustrophedon" and rp.pattern.line_length_m > 0 \
        else None
    width = None
    if L is None:
        L = 20.0 * z
    d_values = np.round(np.arange(0.1, 1.01, 0.1) * z, 6)
    h_values = np.round(np.arange(0.1, 1.51, 0.1) * z, 6)
    upd = prog.task("design sweep", len(d_values) * len(h_values), "plans")
    res = sweep(d_values, h_values, n, model, line_length=L, width=width, progress=upd)
    best = best_plan(res, max_std)
    edge = None
    if best is not None:
        edge = [name for name, v, grid in (("d", best.d, d_values), ("h", best.h, h_values))
                if np.isclose(v, grid.min()) or np.isclose(v, grid.max())]
    return {"max_std_m": max_std, "nodes": n, "line_length_m": L,
            "d_grid_m": d_values.tolist(), "h_grid_m": h_values.tolist(),
            "grid": "d 0.1..1.0 x scene depth, h 0.1..1.5 x scene depth (paper Fig. 6 range)",
            "best": None if best is None else best.to_dict(),
            "best_at_grid_edge": edge or []}


def _markdown(report: dict) -> str:
    c, f = report["camera"], report["featureless"]
    lines = [f"# survey-replay: {Path(report['input']['path']).name}", "",
             rep.summary_markdown(report), "",
             f"- camera: FOV {c['fov_deg']:g} deg, scene depth {c['scene_depth_m']:.3g} m "
             f"({c['scene_depth_source']}), C_thresh {c['c_thresh_m']:.4g} m",
             f"- featureless: {f['nodes']} node(s) ({100 * f['fraction']:.1f} %), "
             f"{len(f['regions'])} region(s); {report['replanned']['removed_nodes']} removed, "
             f"{report['replanned']['added_nodes']} added",
             f"- ellipses: 1-sigma CRLB, drawn x{report['model']['ellipse_scale']:g} for visibility",
             f"- metric: {report['model']['metric']}",
             f"- area: {report['model']['area_definition']}"]
    if report.get("suggestion", {}).get("best"):
        b = report["suggestion"]["best"]
        lines.append(f"- suggested plan within {report['suggestion']['max_std_m']} m: d = {b['d']:.3g} m, "
                     f"h = {b['h']:.3g} m (max std {b['max_std_m']:.4g} m, area {b['area_m2']:.4g} m^2)")
    if report["warnings"]:
        lines += ["", "## warnings", *[f"- {w}" for w in report["warnings"][:30]]]
    return "\n".join(lines) + "\n"


class _LiveLinks:
    """Streams measured links to the recording while matching runs.

    Rerun shows the latest logged set of an entity, so the growing set is re-logged,
    but only when it has grown by a quarter since the last time: the recording then
    holds at most about five times the final link set, however long the mission.
    """

    GROWTH = 1.25

    def __init__(self, rec: Recorder, positions: np.ndarray, entity: str = "world/flown/links/measured"):
        self.rec, self.pos, self.entity = rec, positions, entity
        self.chunks: list[np.ndarray] = []
        self.count = 0
        self.logged = 0

    def add(self, links: np.ndarray) -> None:
        self.chunks.append(np.asarray(links, dtype=np.int64).reshape(-1, 2))
        self.count += len(self.chunks[-1])
        if self.count >= max(32, self.GROWTH * self.logged):
            self.chunks = [np.concatenate(self.chunks)]
            self.rec.links(self.entity, self.pos, self.chunks[0], (40, 120, 255, 160))
            self.logged = self.count
