"""Candidate image pairs from dead-reckoned positions (KD-tree), and the drift margin."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from crlb.sensors import SensorModel

#: Default drift margin as a fraction of C_thresh when nothing better is known.
DEFAULT_MARGIN_FRACTION = 0.25


def candidate_pairs(positions: np.ndarray, radius_m: float) -> np.ndarray:
    """(k, 2) int64 node pairs i < j whose positions (n, 2+) metres are closer than radius_m.

    Sequential, non-sequential and cross-trackline pairs alike (one KD-tree query);
    rows sorted by (i, j). Nodes with a non-finite position take no part. Use
    radius_m = C_thresh + margin, the margin covering the relative dead-reckoning
    error of the two nodes (`drift_margin`).
    """
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] < 2:
        raise ValueError(f"positions must be (n, 2), got shape {pos.shape}")
    pos = pos[:, :2]
    if not np.isfinite(radius_m) or radius_m <= 0 or len(pos) < 2:
        return np.zeros((0, 2), np.int64)
    finite = np.flatnonzero(np.all(np.isfinite(pos), axis=1))
    if len(finite) < 2:
        return np.zeros((0, 2), np.int64)
    sub = pos[finite]
    pairs = cKDTree(sub).query_pairs(r=float(radius_m), output_type="ndarray").astype(np.int64)
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64)
    d = np.linalg.norm(sub[pairs[:, 1]] - sub[pairs[:, 0]], axis=1)
    pairs = np.sort(finite[pairs[d < radius_m]], axis=1)   # strict: "closer than"
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def drift_margin(model: SensorModel, dt_s: float, k: float = 3.0,
                 min_fraction: float = 0.1) -> float:
    """Search margin (m) for pairs whose dead-reckoned positions were integrated over
    up to dt_s seconds apart: k times the relative odometry error
    sigma_v * sqrt(dt * tau) of the model (docs/model.md), never below
    min_fraction * C_thresh (headings, lever arms and altitude errors also move the
    footprints). For a boustrophedon pass dt_s as the time between neighbouring tracklines
    (about two trackline durations); a constant compass bias rotates the whole
    dead-reckoned path and barely changes the distance between neighbours, so it is
    not counted.
    """
    sigma = model.sigma_v * np.sqrt(max(float(dt_s), 0.0) * model.dvl_period)
    return float(max(k * sigma, min_fraction * model.c_thresh))


def cumulative_drift_variance(odometry_cov: np.ndarray) -> np.ndarray:
    """(n,) dead-reckoning variance accumulated along the path, m^2 per axis.

    odometry_cov: (n-1, 2, 2) covariances of the consecutive legs (a flown PoseGraph's
    `odometry_cov`). The relative dead-reckoning error of nodes i < j has variance
    about |c[j] - c[i]| per axis (legs are independent), which sets how far apart
    the two footprints may really be from where dead reckoning puts them.
    """
    cov = np.asarray(odometry_cov, dtype=float).reshape(-1, 2, 2)
    per_axis = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1])
    return np.concatenate([[0.0], np.cumsum(per_axis)])


def default_margin(model: SensorModel) -> float:
    """The margin used when the caller gives none: DEFAULT_MARGIN_FRACTION * C_thresh
    (0.27 m at 1.5 m stand-off and 40 deg FOV, about 3 sigma of the model's odometry drift
    over 60 s)."""
    return DEFAULT_MARGIN_FRACTION * model.c_thresh
