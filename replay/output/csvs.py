"""`*.nodes.csv` (one row per flown node) and `*.waypoints.csv` (the re-planned survey).

Positions local ENU metres, headings yaw in radians counter-clockwise from east, times
seconds from the log start.
"""
from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..analysis.results import Analysis
from .files import write_atomic

NODES_COLUMNS = ("node", "time", "x", "y", "heading", "std_m", "det_std_m", "feature_density",
                 "featureless", "measured_links", "slam_x", "slam_y", "slam_heading", "slam_outlier_links",
                 "truth_x", "truth_y", "dr_error_m", "slam_error_m", "slam_nees", "lat", "lon")
NODES_UNITS = {"node": "index", "time": "s from log start", "x": "m (ENU east)",
               "y": "m (ENU north)", "heading": "rad (yaw, CCW from east)",
               "std_m": "m (1-sigma semi-major axis)", "det_std_m": "m (det(S_xy)^(1/4))",
               "feature_density": "vision score (higher = more texture)",
               "featureless": "0/1", "measured_links": "count of measured camera links",
               "slam_x": "m (ENU east), maximum-likelihood estimate", "slam_y": "m (ENU north), maximum-likelihood "
               "estimate", "slam_heading": "rad (yaw, CCW from east), maximum-likelihood estimate",
               "slam_outlier_links": "count of the node's camera links left out as outliers",
               "truth_x": "m (ENU east), ground truth translated to node 0 at the origin (empty: no ground truth)",
               "truth_y": "m (ENU north), as truth_x",
               "dr_error_m": "m, |dead reckoning - truth| with the gauge at node 0 (empty: no ground truth)",
               "slam_error_m": "m, |SLAM estimate - truth| with the gauge at node 0 (empty: no ground truth)",
               "slam_nees": "e^T S^-1 e of the SLAM error against the flown CRLB (empty: no ground truth; "
                            "node 0, the anchor)",
               "lat": "deg WGS 84 of x, y (empty: no geodetic origin; docs/geo.md)", "lon": "deg WGS 84, as lat"}
WAYPOINT_COLUMNS = ("waypoint", "x", "y", "camera", "segment", "lat", "lon")
#: Decimal places of the lat / lon columns (1e-9 deg is 0.1 mm).
LAT_LON_FORMAT = ".9f"


def _cell(v: float, fmt: str) -> str:
    """A number, or an empty cell where it is unknown (NaN)."""
    return format(v, fmt) if np.isfinite(v) else ""


def nodes_csv_text(*, time_s: np.ndarray, states: np.ndarray, std_m: np.ndarray,
                   det_std_m: np.ndarray, feature_density: np.ndarray,
                   featureless: np.ndarray, measured_links: np.ndarray,
                   slam_states: np.ndarray | None = None, slam_outlier_links: np.ndarray | None = None,
                   truth_xy: np.ndarray | None = None, dr_error_m: np.ndarray | None = None,
                   slam_error_m: np.ndarray | None = None, slam_nees: np.ndarray | None = None,
                   lat_lon: np.ndarray | None = None) -> str:
    """nodes.csv for the flown nodes (columns `NODES_COLUMNS`); the slam, truth and lat / lon
    (n, 2) columns are empty where not given (or NaN)."""
    n = len(states)
    nan2, nan3, nan1 = np.full((n, 2), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan)
    slam = nan3 if slam_states is None else np.asarray(slam_states, dtype=float)
    out_links = np.zeros(n, dtype=np.int64) if slam_outlier_links is None else slam_outlier_links
    truth = nan2 if truth_xy is None else np.asarray(truth_xy, dtype=float)
    e_dr = nan1 if dr_error_m is None else np.asarray(dr_error_m, dtype=float)
    e_slam = nan1 if slam_error_m is None else np.asarray(slam_error_m, dtype=float)
    q = nan1 if slam_nees is None else np.asarray(slam_nees, dtype=float)
    geo = nan2 if lat_lon is None else np.asarray(lat_lon, dtype=float)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(NODES_COLUMNS)
    for i in range(n):
        w.writerow([i, f"{time_s[i]:.6f}", f"{states[i, 0]:.6f}", f"{states[i, 1]:.6f}",
                    f"{states[i, 2]:.6f}", f"{std_m[i]:.6g}", f"{det_std_m[i]:.6g}",
                    f"{feature_density[i]:.6g}", int(bool(featureless[i])), int(measured_links[i]),
                    _cell(slam[i, 0], ".6f"), _cell(slam[i, 1], ".6f"), _cell(slam[i, 2], ".6f"),
                    "" if slam_states is None else int(out_links[i]),
                    _cell(truth[i, 0], ".6f"), _cell(truth[i, 1], ".6f"), _cell(e_dr[i], ".6g"),
                    _cell(e_slam[i], ".6g"), _cell(q[i], ".6g"),
                    _cell(geo[i, 0], LAT_LON_FORMAT), _cell(geo[i, 1], LAT_LON_FORMAT)])
    return buf.getvalue()


def waypoints_csv_text(waypoints: np.ndarray, camera: np.ndarray, segment: Sequence[str],
                       lat_lon: np.ndarray | None = None) -> str:
    """waypoints.csv of the re-planned survey: camera on/off from each waypoint on; lat / lon
    (w, 2) degrees, empty where not given."""
    geo = np.full((len(waypoints), 2), np.nan) if lat_lon is None else np.asarray(lat_lon, dtype=float)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(WAYPOINT_COLUMNS)
    for k, (p, c, s) in enumerate(zip(waypoints, camera, segment)):
        w.writerow([k, f"{p[0]:.4f}", f"{p[1]:.4f}", "on" if c else "off", s,
                    _cell(geo[k, 0], LAT_LON_FORMAT), _cell(geo[k, 1], LAT_LON_FORMAT)])
    return buf.getvalue()


def _lat_lon(a: Analysis, xy: np.ndarray) -> np.ndarray | None:
    """(k, 2) lat, lon degrees of local ENU points, None without an origin."""
    if a.geo is None or not a.geo.available:
        return None
    return np.column_stack(a.geo.lat_lon(xy))


def measured_link_counts(n: int, links: np.ndarray) -> np.ndarray:
    """(n,) number of measured camera links touching each node."""
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.bincount(links.ravel(), minlength=n)[:n]


def write_nodes_csv(path: str | Path, a: Analysis) -> Path:
    """The flown nodes of an analysis: pose, CRLB, texture, measured links, the SLAM estimate
    and, with ground truth, the errors."""
    g, ev = a.bounds.graph, a.bounds.measured
    extra: dict = {}
    if a.slam is not None:
        extra.update(slam_states=a.slam.states,
                     slam_outlier_links=measured_link_counts(g.n_nodes, a.slam.outlier_links))
    gt = a.ground_truth
    if gt is not None and gt.dead_reckoning is not None:
        extra.update(truth_xy=gt.truth[:, :2] - gt.truth[0, :2], dr_error_m=gt.dead_reckoning.error_norm_m)
        if gt.slam is not None:
            extra.update(slam_error_m=gt.slam.error_norm_m, slam_nees=gt.slam.nees)
    return write_atomic(path, nodes_csv_text(
        time_s=np.asarray(a.trajectory.t), states=g.states, std_m=ev.std_m, det_std_m=ev.det_std_m,
        feature_density=a.texture.density, featureless=a.texture.featureless,
        measured_links=measured_link_counts(g.n_nodes, g.camera_links), lat_lon=_lat_lon(a, g.states[:, :2]),
        **extra))


def write_waypoints_csv(path: str | Path, a: Analysis) -> Path:
    """The re-planned survey's waypoints (the header alone when the re-plan failed)."""
    if a.replanned is None:
        return write_atomic(path, waypoints_csv_text(np.zeros((0, 2)), np.zeros(0, dtype=bool), ()))
    rp = a.replanned.replan
    return write_atomic(path, waypoints_csv_text(rp.waypoints, rp.waypoint_camera, rp.waypoint_segment,
                                                 _lat_lon(a, rp.waypoints)))
