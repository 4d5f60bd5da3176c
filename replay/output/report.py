"""The report of `survey-replay LOG` (`*.report.json`, schema `survey-replay/report/1`;
docs/report.md), built from an `Analysis`.

`report_body` is everything the analysis decided; `final_report` adds what the run's sinks
learnt afterwards (stage timings, the recorder's warnings) and the run's provenance. Positions are local ENU metres
(x east, y north, origin at the dead-reckoning start), headings yaw in radians
counter-clockwise from east, times seconds from the log start.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from crlb import Evaluation, SensorModel, path_length
from crlb.consistency import CHI2_2DOF_95, Consistency
from crlb.metrics import FOOTPRINT_AREA_DEFINITION, METRIC_DEFINITION

from ..analysis.results import Analysis
from ..analysis.stage_names import Stage
from .csvs import NODES_UNITS
from .files import write_atomic
from .paths import OutputPaths
from .plain_json import json_float, plain_json

SCHEMA = "survey-replay/report/1"

#: The contract keys of docs/report.md (tests check every one is present).
GRAPH_KEYS = ("nodes", "links_predicted", "links_measured", "max_std_m", "mean_std_m",
              "max_det_std_m", "area_m2", "path_length_m")
TOP_KEYS = ("schema", "input", "analysis", "camera", "model", "flown", "replanned", "featureless",
            "outputs", "warnings")
AREA_DEFINITION = (FOOTPRINT_AREA_DEFINITION + "; flown: every node; re-planned: the kept "
                   "and added camera nodes")
CROSS_TRACK_DEFINITION = "links between nodes more than 2 C_thresh apart along the path"
NAVIGATION_ONLY_NOTE = ("No images were measured (navigation-only analysis, a node every {period:g} s): "
                        "`flown` is the dead-reckoning bound (DVL odometry and compass alone, no camera "
                        "link), `flown_predicted` the bound with every camera link the model predicts for "
                        "this track, that is what a camera with the stated field of view and scene depth "
                        "would have given. Nothing was featureless or removed, so `replanned` is the "
                        "flown track with predicted links.")
SLAM_METHOD = ("maximum likelihood of the flown pose graph (DVL odometry, compass, each measured camera link "
               "as the model's [azimuth, relative heading] with its sigma, node 0 anchored as in the CRLB) by "
               "scipy.optimize.least_squares (trf, analytic sparse Jacobian, preconditioned LSMR steps), "
               "started from dead reckoning")
SLAM_AZIMUTH = {
    "world": ("world azimuth = bearing of node j in node i's body frame (registration) + the reference "
              "heading of node i; relative heading as registered"),
    "body": "the registration's body-frame bearing itself; relative heading as registered",
}
HEADING_REFERENCE = ("maximum-likelihood headings of the compass and the links' relative headings alone (no "
                     "anchor); also the prior mean of the anchor's heading and the start headings")
OUTLIER_DEFINITION = ("robust solve: the heading reference with a Cauchy loss on the relative headings (the links "
                      "it rejects left out of the first pass), least squares, then a Cauchy pass over every link at "
                      "3 x the residuals' robust scale s (1.4826 median |residual|, at least 1); a link is an outlier "
                      "when its chi2 = (r_azimuth / s_azimuth)^2 + (r_heading / s_heading)^2 at that solution exceeds "
                      "chi2_gate (the 2-dof quantile with the false-alarm rate of gate_sigma on the larger of two "
                      "N(0, 1) rows); the graph is re-solved by least squares without the outliers, and links left "
                      "out re-tested at each new solution (each may come back once); r = residual / sigma")
OUTLIER_DEFINITION_GATE_ONLY = ("a link's normalised residual is the larger |residual| / sigma of its two rows at "
                                "the solution; links beyond the gate are left out and the graph re-solved, the "
                                "worst first (those within half the largest residual per round), left-out links "
                                "re-tested each round")
MOUNT_METHOD = ("each measured link's body-frame bearing against the bearing the dead-reckoned positions and the "
                "heading reference (compass and relative headings, no bearing) predict; weighted circular mean of "
                "the differences (weights: the link's bearing variance plus the dead-reckoned offset's variance "
                "across the line of sight over the distance squared), links beyond 3 robust scales left out; "
                "sigma: the larger of the model's and the scatter's, with the heading reference's common error; "
                "`disagrees`: the assumed mount_yaw_deg is more than 3 sigma from it (warned). The links are not "
                "matched again with it")
DAMPING_DEFINITION = ("the largest Levenberg-Marquardt lambda of a factorisation of the steps' normal matrix A that "
                      "broke down (A + lambda diag A factorised instead; 0: none did)")
ODOMETRY_CHI2_DEFINITION = ("sum of the squared whitened odometry residuals at the solution; under the model its "
                            "mean is the odometry's redundancy, at most `rows`: far above the chi-square(rows) "
                            "99.9 % quantile, the camera links pull against the DVL (warned)")
ALIGNMENT = ("ground truth translated so that it shares node 0 (the anchor) with the estimate: e_i = (x_i - x_0) "
             "- (g_i - g_0); no rotation (the compass and the world-frame odometry observe it, the CRLB counts "
             "it); node 0, zero by construction, is left out of the statistics")
NOISE_METHOD = ("variance-component estimation (Helmert, Foerstner) at the SLAM solution: each group's noise "
                "scaled by its whitened residuals' sum of squares over its redundancy (rows minus leverages, from "
                "the selected inversion of J), iterated with a SLAM solve per iteration; the camera groups from the "
                "links inside the 3-sigma gate, their redundancy truncated there (crlb.calibration)")
OWN_SIGMA_RULE = ("a link uses its registration's bearing and relative-heading sigma (the least-squares similarity's "
                  "Fisher information) when both are finite and neither is below the model's floors (sigma_floor, "
                  "and lateral_floor / r for the bearing); otherwise the paper's law on both")
NEES_DEFINITION = ("NEES_i = e_i^T S_i^-1 e_i with S_i the node's xy block of the flown CRLB (measured links); "
                   "chi-square with 2 degrees of freedom for an efficient estimator (mean 2)")


def _degrees(rad: float) -> float:
    return float(f"{math.degrees(rad):.12g}")     # 1.0, not 1.0000000000000002


def model_dict(model: SensorModel) -> dict[str, Any]:
    """The sensor model's parameters (SI, angles in degrees) and the metric's definition."""
    return {"sigma_v_mps": model.sigma_v, "dvl_period_s": model.dvl_period, "speed_mps": model.speed,
            "sigma_h_deg": _degrees(model.sigma_h), "sigma_c0_deg": _degrees(model.sigma_c0),
            "gamma_exponent": model.gamma_exponent, "sigma_floor_deg": _degrees(model.sigma_floor),
            "anchor_information": model.anchor_information, "camera_frame": model.camera_frame,
            "lateral_floor_m": model.lateral_floor, "metric": METRIC_DEFINITION}


def graph_block(*, nodes: int, links_predicted: int, links_measured: int | None,
                std_m: np.ndarray, det_std_m: np.ndarray, area_m2: float,
                path_length_m: float, **extra: Any) -> dict:
    """One `flown` / `replanned` block of the report (the GRAPH_KEYS), plus extras."""
    std = np.asarray(std_m, dtype=float)
    det = np.asarray(det_std_m, dtype=float)
    block = {
        "nodes": int(nodes),
        "links_predicted": int(links_predicted),
        "links_measured": None if links_measured is None else int(links_measured),
        "max_std_m": json_float(np.max(std)) if std.size else None,
        "mean_std_m": json_float(np.mean(std)) if std.size else None,
        "max_det_std_m": json_float(np.max(det)) if det.size else None,
        "area_m2": json_float(area_m2),
        "path_length_m": json_float(path_length_m),
    }
    block.update(extra)
    return block


def _evaluation_block(ev: Evaluation, *, nodes: int, links_predicted: int, links_measured: int | None,
                      path_length_m: float, **extra: Any) -> dict:
    return graph_block(nodes=nodes, links_predicted=links_predicted, links_measured=links_measured,
                       std_m=ev.std_m, det_std_m=ev.det_std_m, area_m2=ev.area_m2,
                       path_length_m=path_length_m, **extra)


def _input(a: Analysis) -> dict:
    s, roles, topics = a.log.survey, a.log.survey.roles, a.config.topics
    return {"path": str(a.config.log), "format": s.format,
            "topics": {"dvl": roles.dvl, "heading": roles.heading, "images": roles.images,
                       "altitude": roles.altitude},
            "duration_s": float(s.duration_s), "t0_ns": int(s.t0_ns), "frame": topics.frame,
            "frame_applied": ("NED input converted to ENU" if topics.frame == "ned"
                              else "ENU (ROS REP 103), as recorded"),
            "heading_units": topics.heading_units, "images": int(len(s.image_t)),
            "dvl_velocity_field": roles.dvl_layout.velocity_path if roles.dvl_layout else None,
            "camera_info": roles.camera_info, "tf_static": roles.tf_static,
            "role_notes": list(roles.notes)}


def _analysis(a: Analysis) -> dict:
    """What kind of analysis ran: with images, or the navigation alone."""
    if a.navigation_only:
        period = float(a.config.node_period_s or 0.0)
        return {"mode": "navigation-only", "node_period_s": period, "images_measured": False,
                "note": NAVIGATION_ONLY_NOTE.format(period=period)}
    return {"mode": "images", "node_period_s": None, "images_measured": True,
            "note": "a node per image; `flown` uses the camera links measured between the images"}


def _noise(a: Analysis) -> dict:
    """The noise block: which noise the bounds and the estimate used, the calibrated sigmas beside
    the paper's, each group's factor with its uncertainty, and each link's source."""
    nz = a.noise
    if nz is None:
        return {"mode": "paper", "status": "paper", "reason": None}
    paper, model = nz.paper_model, nz.camera.model
    pair = lambda p, c: {"paper": json_float(p), "calibrated": json_float(c) if nz.calibrated else None}
    # the flown odometry's own noise before calibration (the logged covariances), as the model's
    # sigma_v at its ping period: what the paper-law bound used
    rate = nz.odometry_rate
    sigma_v = math.sqrt(rate / paper.dvl_period) if math.isfinite(rate) and rate > 0 else paper.sigma_v
    block: dict[str, Any] = {
        "mode": nz.mode, "status": nz.status, "reason": nz.reason,
        "sigmas": {"sigma_v_mps": pair(sigma_v, model.sigma_v),
                   "sigma_h_deg": pair(_degrees(paper.sigma_h), _degrees(model.sigma_h)),
                   "camera_sigma0_deg": pair(_degrees(paper.sigma_c0), _degrees(model.sigma_c0)),
                   "gamma_exponent": pair(paper.gamma_exponent, model.gamma_exponent)},
        "links": {"measured": int(len(nz.registered)), "registration_sigma": int(np.count_nonzero(nz.registered)),
                  "paper_law": int(len(nz.registered) - np.count_nonzero(nz.registered)), "rule": OWN_SIGMA_RULE},
        "odometry_variance_rate_m2_per_s": json_float(nz.odometry_rate)}
    if len(nz.link_sigma):
        med = np.degrees(np.median(nz.link_sigma, axis=0))
        block["links"]["median_sigma_deg"] = {"bearing": json_float(med[0]), "relative_heading": json_float(med[1])}
    cal = nz.calibration
    if cal is not None and nz.calibrated:
        block.update({"method": NOISE_METHOD, "iterations": cal.iterations, "converged": cal.converged,
                      "groups": {g: {"estimated": g in cal.estimated, "variance_factor": json_float(cal.factors[g]),
                                     "variance_factor_std": json_float(cal.factor_std[g]),
                                     "sigma_factor": json_float(cal.sigma_scale(g)),
                                     "redundancy": json_float(cal.redundancy[g]), "rows": int(cal.rows[g]),
                                     "note": cal.skipped.get(g)} for g in cal.factors}})
        law = nz.law
        block["camera_law_fit"] = None if law is None else {
            "sigma0_deg": _degrees(law.sigma0), "exponent": law.exponent, "exponent_std": law.exponent_std,
            "log_sigma0_std": law.log_sigma0_std, "links": law.links, "log_scatter": law.log_scatter}
    return block


def _flown(a: Analysis) -> tuple[dict, dict]:
    b, n = a.bounds, a.trajectory.graph.n_nodes
    length = path_length(b.graph.positions)
    n_pred = len(b.predicted_graph.camera_links)
    inliers = a.links.inliers
    nav = a.navigation_only
    flown = _evaluation_block(
        b.measured, nodes=n, links_predicted=n_pred, links_measured=None if nav else len(b.graph.camera_links),
        path_length_m=length,
        camera_links="none: no images measured (the dead-reckoning bound)" if nav else "measured",
        measured_inliers_median=float(np.median(inliers)) if len(inliers) else None,
        links_measured_cross_track=b.cross_track_measured,
        links_predicted_cross_track=b.cross_track_predicted,
        cross_track_definition=CROSS_TRACK_DEFINITION)
    predicted = _evaluation_block(
        b.predicted, nodes=n, links_predicted=n_pred, links_measured=None, path_length_m=length,
        camera_links="predicted (every pair closer than C_thresh)")
    return flown, predicted


def _flown_paper(a: Analysis) -> dict | None:
    """The flown bound with the paper's noise, beside the calibrated one (None: `flown` is it)."""
    b = a.bounds
    if b.paper is None:
        return None
    return _evaluation_block(b.paper, nodes=a.trajectory.graph.n_nodes,
                             links_predicted=len(b.predicted_graph.camera_links),
                             links_measured=len(b.graph.camera_links), path_length_m=path_length(b.graph.positions),
                             camera_links="measured, with the paper's camera law; the configured or logged odometry "
                                          "and compass noise")


def _stage_status(a: Analysis, stage: Stage) -> dict[str, Any]:
    """The `status` (and `reason`) of an optional stage's block: {"status": "ok"} when it ran."""
    outcome = a.outcome(stage)
    if outcome is None:
        return {"status": "ok"}
    return {k: v for k, v in outcome.to_dict().items() if k in ("status", "reason")}


def _stages(a: Analysis) -> dict[str, Any]:
    """Every optional stage (after the flown bound) that ran or was skipped: status, reason,
    whether a failure is a problem of the input, and a bug's traceback."""
    return {o.stage: o.to_dict() for o in a.stages}


def _replanned(a: Analysis) -> dict:
    if a.replanned is None:
        return {**dict.fromkeys(GRAPH_KEYS), **_stage_status(a, Stage.REPLAN)}
    rp = a.replanned.replan
    if a.replanned_bounds is None:           # the re-plan without its bound: std and area unknown
        return graph_block(nodes=rp.graph.n_nodes, links_predicted=len(rp.graph.camera_links), links_measured=None,
                           std_m=np.zeros(0), det_std_m=np.zeros(0), area_m2=math.nan,
                           path_length_m=rp.path_length_m, removed_nodes=rp.removed_nodes,
                           added_nodes=rp.added_nodes, status="ok", bound=_stage_status(a, Stage.BOUND_REPLANNED))
    return _evaluation_block(
        a.replanned_bounds.evaluation, nodes=rp.graph.n_nodes, links_predicted=len(rp.graph.camera_links),
        links_measured=None, path_length_m=rp.path_length_m, removed_nodes=rp.removed_nodes,
        added_nodes=rp.added_nodes, removed_node_ids=[int(i) for i in rp.removed],
        camera_nodes=int(rp.camera.sum()), waypoints=int(len(rp.waypoints)),
        pattern=rp.pattern.as_dict(),
        camera_links="predicted among camera nodes (none in featureless regions)",
        odometry=("flown legs kept, merged across removed nodes (covariances summed); extension "
                  "legs at the flown median odometry variance per metre"), status="ok")


def _featureless(a: Analysis) -> dict:
    t, n = a.texture, a.trajectory.graph.n_nodes
    count = int(np.count_nonzero(t.featureless))
    regions = a.replanned.regions if a.replanned is not None else ()
    return {"nodes": count, "fraction": count / n if n else 0.0, "threshold": float(t.threshold),
            "threshold_kind": t.threshold_kind,
            "removed_nodes": a.replanned.replan.removed_nodes if a.replanned is not None else None,
            "regions": [{"bbox_m": [float(v) for v in r.bbox_m], "nodes": int(len(r.nodes)),
                         "outline_m": np.round(r.outline_m, 6).tolist(),
                         "area_m2": json_float(_polygon_area(r.outline_m))}
                        for r in regions],
            "region_shape": ("outline_m: box along the survey's tracklines around the nodes, each "
                             "node standing for half a node spacing along and half a trackline "
                             "spacing across; bbox_m: axis-aligned box of the image centres")}


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _mosaic(a: Analysis) -> dict | None:
    m = a.mosaic
    if m is None:
        failed = a.outcome(Stage.MOSAIC)
        return None if failed is None or failed.ok else _stage_status(a, Stage.MOSAIC)
    q = m.mosaic.quality
    block: dict[str, Any] = {
        "resolution_m": m.resolution_m, "image_reduce": m.image_reduce, "poses": m.pose_source,
        "images_drawn": m.mosaic.n_drawn, "images_empty": m.mosaic.n_empty,
        "images_unplaced": m.mosaic.n_unplaced,
        "blend": "feathered, latest on top", "world_file": "PNG world file (.pgw): metres per pixel and "
                 "the ENU position of the top-left pixel centre, local frame of the report",
        "featureless_footprints_m": np.round(m.featureless_footprints, 4).tolist(), "status": "ok"}
    if q is not None:
        flagged = np.flatnonzero(q.disagree)
        links = a.slam.links if a.slam is not None else a.bounds.graph.camera_links
        block.update({
            "link_ncc_median": json_float(q.median),
            "links_scored": int(np.count_nonzero(np.isfinite(q.ncc))),
            "links_disagree": int(len(flagged)), "links_uncertain": int(np.count_nonzero(q.uncertain)),
            "disagreeing_links": [[int(i), int(j)] for i, j in links[flagged][:200]],
            "ncc_definition": ("zero-mean normalised cross-correlation of the two images' overlap in "
                               "the mosaic frame, after a local mean/std normalisation; a link whose "
                               "score is below the flag threshold disagrees (a wrong pose or a false "
                               "registration)")})
    return block


def _slam(a: Analysis) -> dict | None:
    e = a.slam
    if e is None:
        failed = a.outcome(Stage.SLAM)
        return None if failed is None else _stage_status(a, Stage.SLAM)
    s = e.solution
    res = s.camera_residual
    q = s.link_chi2
    outliers = [{"link": [int(i), int(j)], "azimuth_sigma": json_float(res[k, 0]),
                 "relative_heading_sigma": json_float(res[k, 1]), "chi2": json_float(q[k])}
                for k, (i, j) in zip(s.outliers, e.links[s.outliers])]
    return {
        "status": "ok",
        "method": SLAM_METHOD,
        "camera_frame": e.camera_frame,
        "camera_measurement": SLAM_AZIMUTH.get(e.camera_frame, e.camera_frame),
        "heading_reference": HEADING_REFERENCE,
        "solver": {"success": s.success, "status": s.status, "message": s.message,
                   "iterations": s.iterations, "function_evaluations": s.function_evaluations,
                   "rounds": s.rounds, "factorisations": s.factorisations, "cost": json_float(s.cost),
                   "dof": s.dof, "chi2_per_dof": json_float(s.chi2_per_dof), "time_s": json_float(s.time_s),
                   "cpu_s": json_float(s.cpu_s), "damping": json_float(s.damping),
                   "damping_definition": DAMPING_DEFINITION},
        "gauges": _gauges(s.gauges),
        "odometry_residuals": {"chi2": json_float(s.odometry_chi2), "rows": s.odometry_rows,
                               "definition": ODOMETRY_CHI2_DEFINITION},
        "links": int(len(e.links)),
        "links_used": int(len(e.links) - len(s.outliers)),
        "outliers": {"gate_sigma": s.gate_sigma, "count": len(outliers),
                     "expected_false_alarms": json_float(e.expected_false_alarms),
                     "robust": s.robust, "chi2_gate": json_float(s.chi2_gate),
                     "residual_scale": {"azimuth": json_float(s.residual_scale[0]),
                                        "relative_heading": json_float(s.residual_scale[1])},
                     "definition": OUTLIER_DEFINITION if s.robust else OUTLIER_DEFINITION_GATE_ONLY,
                     "links": outliers},
        "path_length_m": json_float(path_length(e.states)),
    }


def _mount(a: Analysis) -> dict[str, Any]:
    """The camera block's `mount_yaw_measured`: the mount yaw the links give (crlb.mount), when
    the stage ran."""
    m = a.mount
    if m is None:
        outcome = a.outcome(Stage.MOUNT)
        return {} if outcome is None else {"mount_yaw_measured": _stage_status(a, Stage.MOUNT)}
    block: dict[str, Any] = {"status": "ok"}
    if m.estimate is None:
        block["note"] = m.note
    else:
        e = m.estimate
        block.update({"deg": json_float(m.estimated_deg), "sigma_deg": json_float(m.sigma_deg),
                      "offset_from_assumed_deg": json_float(math.degrees(e.offset_rad)),
                      "disagrees": e.disagrees(), "links_used": e.links, "links": e.links_given,
                      "scatter": json_float(e.scatter),
                      "sigma_common_deg": json_float(math.degrees(e.sigma_common_rad)),
                      "method": MOUNT_METHOD})
    return {"mount_yaw_measured": block}


def _gauges(gauges: np.ndarray) -> list[dict[str, Any]]:
    """The extra gauges of a solve (flat state indices 3 i + c) as nodes and their held states."""
    names = ("x", "y", "theta")
    nodes: dict[int, list[str]] = {}
    for g in np.asarray(gauges, dtype=np.int64):
        nodes.setdefault(int(g // 3), []).append(names[int(g % 3)])
    return [{"node": i, "held": held} for i, held in nodes.items()]


def _consistency_block(c: Consistency, with_nees: bool) -> dict:
    block = {"rms_error_m": json_float(c.rms_error_m),
             "max_error_m": json_float(np.max(c.error_norm_m[c.compared])) if c.nodes else None,
             "final_error_m": json_float(c.error_norm_m[-1]) if c.compared[-1] else None}
    if with_nees:
        block.update({"mean_nees": json_float(c.mean_nees),
                      "fraction_inside_95": json_float(c.fraction_inside_95),
                      "rms_crlb_std_m": json_float(c.rms_std_m),
                      "rms_error_over_rms_crlb_std": json_float(c.rms_ratio)})
    return block


def _ground_truth(a: Analysis) -> dict:
    g = a.ground_truth
    if g is None:
        failed = a.outcome(Stage.GROUND_TRUTH)
        if failed is not None and not failed.ok:
            return {"available": False, **_stage_status(a, Stage.GROUND_TRUTH)}
        return {"available": False,
                "reason": "the log has no ground-truth topic (ground_truth role): errors and NEES cannot be "
                          "computed"}
    if g.dead_reckoning is None:
        return {"available": False, "topic": g.topic, "reason": g.note}
    rms_deg = lambda v: json_float(np.degrees(np.sqrt(np.mean(v[g.covered] ** 2))))
    return {
        "available": True, "topic": g.topic, "alignment": ALIGNMENT, "nees_definition": NEES_DEFINITION,
        "ellipse_95_chi2": CHI2_2DOF_95,
        "status": "ok", "nodes": int(len(g.covered)), "nodes_with_truth": int(g.covered.sum()),
        "nodes_compared": g.dead_reckoning.nodes,
        "slam": _consistency_block(g.slam, True) if g.slam is not None else None,
        "dead_reckoning": _consistency_block(g.dead_reckoning, False),
        "rms_crlb_std_definition": "sqrt(mean over the compared nodes of trace S_i): the RMS error of an "
                                   "efficient estimator",
        "heading_rms_error_deg": {"slam": rms_deg(g.heading_error_slam_rad) if g.slam is not None else None,
                                  "dead_reckoning": rms_deg(g.heading_error_dr_rad)},
        **({} if g.slam is not None else {"slam_note": "the SLAM stage failed: dead reckoning alone is compared"}),
    }


def report_body(a: Analysis, paths: OutputPaths) -> dict:
    """Everything the analysis decided, as the report's JSON-ready dict (no timings)."""
    flown, predicted = _flown(a)
    c = a.camera
    sig_h = np.degrees(a.trajectory.graph.compass_sigma)
    body = {
        "schema": SCHEMA,
        "input": _input(a),
        "analysis": _analysis(a),
        "camera": {"fov_deg": float(c.fov_deg), "fov_source": c.fov_source,
                   "scene_depth_m": float(c.scene_depth_m), "scene_depth_source": c.scene_depth_source,
                   "c_thresh_m": float(c.c_thresh_m), "mount_yaw_deg": float(c.mount_yaw_deg),
                   "mount_yaw_source": c.mount_yaw_source, **_mount(a)},
        "model": {**model_dict(c.model), "sigma_h_nodes_deg": [json_float(sig_h.min()), json_float(sig_h.max())],
                  "sources": dict(c.model_sources), "area_definition": AREA_DEFINITION,
                  "ellipse_scale": a.bounds.ellipse_scale},
        "flown": flown,
        "flown_predicted": predicted,
        "flown_paper": _flown_paper(a),
        "noise": _noise(a),
        "replanned": _replanned(a),
        "featureless": _featureless(a),
        "outputs": paths.as_dict(),
        "nodes_csv_columns": NODES_UNITS,
        "warnings": list(a.warnings),
    }
    slam = _slam(a)
    if slam is not None:
        body["slam"] = slam
    body["ground_truth"] = _ground_truth(a)
    mosaic = _mosaic(a)
    if mosaic is not None:
        body["mosaic"] = mosaic
    if a.suggestion is not None:
        body["suggestion"] = {**a.suggestion.to_dict(), "status": "ok"}
    elif a.outcome(Stage.SWEEP) is not None:
        body["suggestion"] = _stage_status(a, Stage.SWEEP)
    body["stages"] = _stages(a)
    body.update(geo_blocks(a))
    return body


def geo_blocks(a: Analysis) -> dict[str, Any]:
    """The report's `geo` (origin, UTM zone) and `coverage` (planned area, holidays) blocks, and
    the re-plan's passes over the holidays (docs/report.md)."""
    out: dict[str, Any] = {}
    if a.geo is not None:
        out["geo"] = a.geo.as_dict()
    if a.coverage is not None:
        infill = a.replanned.holiday_infill if a.replanned is not None else None
        out["coverage"] = {**a.coverage.as_dict(), "holiday_infill": infill}
    return out


def final_report(body: Mapping[str, Any], timings: Mapping[str, float],
                 sink_warnings: Sequence[str] = (), sinks: Mapping[str, Any] | None = None,
                 provenance: Mapping[str, Any] | None = None) -> dict:
    """The report as written: the body, what the sinks report (e.g. `recording`), their warnings
    after the analysis's, the stage timings (s), and last the run's `provenance`
    (`replay.output.provenance`: versions and configuration), when given."""
    report = {**body, **(sinks or {}), "warnings": [*body["warnings"], *sink_warnings],
              "timings_s": {k: round(v, 3) for k, v in timings.items()}}
    if provenance is not None:
        report["provenance"] = dict(provenance)
    return report


def report_json(report: Mapping[str, Any]) -> str:
    """The report as JSON text (NaN -> null, numpy -> plain)."""
    missing = [k for k in TOP_KEYS if k not in report]
    if missing:
        raise ValueError(f"report lacks contract keys {missing}")
    return json.dumps(plain_json(report), indent=2, allow_nan=False) + "\n"


def write_report(path: str | Path, report: Mapping[str, Any]) -> Path:
    """Write `report` (a dict with the contract keys) as JSON, atomically."""
    return write_atomic(path, report_json(report))
