"""Helpers (no tests): measurements of a pose graph drawn from the paper's noise model,
written here from docs/model.md, independently of crlb.slam.

Given true states (n, 3) [x, y, theta] (ENU m, rad) and a crlb.PoseGraph holding the
structure and noise (odometry edges and covariances, compass sigma, camera links and
sigma), `draw` returns one seeded realisation of every measurement, and the dead-reckoned
start a vehicle would have: the anchor plus the summed odometry, headings from the compass.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Draw:
    odometry: np.ndarray    # (m, 2) x_j - x_i + N(0, Sigma_ij), m
    compass: np.ndarray     # (n,) theta_i + N(0, sigma_h^2), rad (the truth where sigma_h is inf)
    camera: np.ndarray      # (k, 2) [azimuth, relative heading] + N(0, sigma^2 I), rad
    anchor: np.ndarray      # (3,) X_0 + N(0, I / anchor_information)
    start: np.ndarray       # (n, 3) dead reckoning: anchor xy + cumulative odometry, compass


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def draw(truth: np.ndarray, graph, anchor_information: float, rng: np.random.Generator,
         frame: str = "world") -> Draw:
    X = np.asarray(truth, dtype=float)
    e = graph.odometry_edges
    chol = np.linalg.cholesky(graph.odometry_cov)
    odo = X[e[:, 1], :2] - X[e[:, 0], :2] + np.einsum("kab,kb->ka", chol, rng.standard_normal((len(e), 2)))
    sh = graph.compass_sigma
    # no compass (infinite sigma): the value is unused; keep it finite
    compass = wrap(X[:, 2] + np.where(np.isfinite(sh), sh, 0.0) * rng.standard_normal(len(X)))
    c = graph.camera_links
    d = X[c[:, 1], :2] - X[c[:, 0], :2]
    az = np.arctan2(d[:, 1], d[:, 0])
    if frame == "body":
        az = az - X[c[:, 0], 2]
    rel = X[c[:, 1], 2] - X[c[:, 0], 2]
    cam = wrap(np.column_stack([az, rel]) + graph.camera_sigma * rng.standard_normal((len(c), 2)))
    anchor = X[0] + rng.standard_normal(3) / np.sqrt(anchor_information)
    # Dead reckoning along the odometry chain (consecutive edges 0-1, 1-2, ...).
    assert np.array_equal(e, np.column_stack([np.arange(len(X) - 1), np.arange(1, len(X))]))
    xy = anchor[:2] + np.vstack([np.zeros(2), np.cumsum(odo, axis=0)])
    start = np.column_stack([xy, compass])
    return Draw(odo, compass, cam, anchor, start)
