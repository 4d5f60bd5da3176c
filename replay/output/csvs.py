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
                 "featureless", "measured_links")
NODES_UNITS = {"node": "index", "time": "s from log start", "x": "m (ENU east)",
               "y": "m (ENU north)", "heading": "rad (yaw, CCW from east)",
               "std_m": "m (1-sigma semi-major axis)", "det_std_m": "m (det(S_xy)^(1/4))",
               "feature_density": "vision score (higher = more texture)",
               "featureless": "0/1", "measured_links": "count of measured camera links"}
WAYPOINT_COLUMNS = ("waypoint", "x", "y", "camera", "segment")


def nodes_csv_text(*, time_s: np.ndarray, states: np.ndarray, std_m: np.ndarray,
                   det_std_m: np.ndarray, feature_density: np.ndarray,
                   featureless: np.ndarray, measured_links: np.ndarray) -> str:
    """nodes.csv for the flown nodes (columns `NODES_COLUMNS`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(NODES_COLUMNS)
    for i in range(len(states)):
        w.writerow([i, f"{time_s[i]:.6f}", f"{states[i, 0]:.6f}", f"{states[i, 1]:.6f}",
                    f"{states[i, 2]:.6f}", f"{std_m[i]:.6g}", f"{det_std_m[i]:.6g}",
                    f"{feature_density[i]:.6g}", int(bool(featureless[i])), int(measured_links[i])])
    return buf.getvalue()


def waypoints_csv_text(waypoints: np.ndarray, camera: np.ndarray, segment: Sequence[str]) -> str:
    """waypoints.csv of the re-planned survey: camera on/off from each waypoint on."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(WAYPOINT_COLUMNS)
    for k, (p, c, s) in enumerate(zip(waypoints, camera, segment)):
        w.writerow([k, f"{p[0]:.4f}", f"{p[1]:.4f}", "on" if c else "off", s])
    return buf.getvalue()


def measured_link_counts(n: int, links: np.ndarray) -> np.ndarray:
    """(n,) number of measured camera links touching each node."""
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.bincount(links.ravel(), minlength=n)[:n]


def write_nodes_csv(path: str | Path, a: Analysis) -> Path:
    """The flown nodes of an analysis: pose, CRLB, texture and measured links."""
    g, ev = a.bounds.graph, a.bounds.measured
    return write_atomic(path, nodes_csv_text(
        time_s=np.asarray(a.trajectory.t), states=g.states, std_m=ev.std_m, det_std_m=ev.det_std_m,
        feature_density=a.texture.density, featureless=a.texture.featureless,
        measured_links=measured_link_counts(g.n_nodes, g.camera_links)))


def write_waypoints_csv(path: str | Path, a: Analysis) -> Path:
    """The re-planned survey's waypoints."""
    rp = a.replanned.replan
    return write_atomic(path, waypoints_csv_text(rp.waypoints, rp.waypoint_camera, rp.waypoint_segment))
