"""Pose graph of a survey: node states and the measurements that tie them."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .sensors import SensorModel


@dataclass
class PoseGraph:
    """Planar pose graph (paper §II; docs/model.md).

    Attributes
    ----------
    states : (n, 3) node states [x, y, theta] in a local ENU frame: metres, metres,
        radians (theta = yaw, counter-clockwise from east).
    odometry_edges : (m, 2) int node pairs (i, j) measured by integrated DVL
        odometry z = x_j - x_i (world-frame xy). Usually consecutive nodes.
    odometry_cov : (m, 2, 2) odometry covariances, m^2.
    compass_sigma : (n,) compass noise per node, rad; np.inf where a node has no
        heading measurement.
    camera_links : (k, 2) int node pairs (i, j) with a camera measurement
        [azimuth, relative heading].
    camera_sigma : (k, 2) camera noise of each link, rad: [bearing (azimuth) sigma, relative-
        heading sigma]. Given as (k,) or a scalar, the one sigma serves both components (the
        paper's law); it is always stored as (k, 2).
    """

    states: np.ndarray
    odometry_edges: np.ndarray
    odometry_cov: np.ndarray
    compass_sigma: np.ndarray
    camera_links: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    camera_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=float).reshape(-1, 3)
        n = len(self.states)
        self.odometry_edges = np.asarray(self.odometry_edges, dtype=np.int64).reshape(-1, 2)
        self.odometry_cov = np.asarray(self.odometry_cov, dtype=float).reshape(-1, 2, 2)
        self.compass_sigma = np.broadcast_to(np.asarray(self.compass_sigma, dtype=float), (n,)).copy()
        self.camera_links = np.asarray(self.camera_links, dtype=np.int64).reshape(-1, 2)
        self.camera_sigma = camera_sigma_pairs(self.camera_sigma, len(self.camera_links))
        if len(self.odometry_edges) != len(self.odometry_cov):
            raise ValueError("odometry_edges and odometry_cov differ in length")
        for name, idx in (("odometry_edges", self.odometry_edges), ("camera_links", self.camera_links)):
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise ValueError(f"{name} refers to a node outside 0..{n - 1}")
            if idx.size and np.any(idx[:, 0] == idx[:, 1]):
                raise ValueError(f"{name} holds a self-loop")

    @property
    def n_nodes(self) -> int:
        return len(self.states)

    @property
    def positions(self) -> np.ndarray:
        """(n, 2) node positions, metres."""
        return self.states[:, :2]

    @property
    def bearing_sigma(self) -> np.ndarray:
        """(k,) bearing (azimuth) noise of each camera link, rad."""
        return self.camera_sigma[:, 0]

    @property
    def heading_sigma(self) -> np.ndarray:
        """(k,) relative-heading noise of each camera link, rad."""
        return self.camera_sigma[:, 1]

    def with_camera_links(self, links: np.ndarray, sigma: np.ndarray) -> PoseGraph:
        """A copy of this graph with its camera links replaced; sigma (k, 2), (k,) or a scalar
        (rad, see `camera_sigma`)."""
        return PoseGraph(self.states, self.odometry_edges, self.odometry_cov,
                         self.compass_sigma, links, sigma)

    def with_predicted_links(self, model: SensorModel,
                             camera_mask: np.ndarray | None = None) -> PoseGraph:
        """A copy whose camera links are every pair the model predicts (`predicted_camera_links`)."""
        return self.with_camera_links(*predicted_camera_links(self.states, model, camera_mask))

    def subgraph(self, keep: np.ndarray) -> PoseGraph:
        """Keep the camera measurements of nodes where `keep` is True only.

        Nodes stay (the vehicle still flies through them); links touching a
        dropped node are removed. Use `crlb.survey` helpers to drop nodes.
        """
        keep = np.asarray(keep, dtype=bool)
        ok = keep[self.camera_links[:, 0]] & keep[self.camera_links[:, 1]]
        return self.with_camera_links(self.camera_links[ok], self.camera_sigma[ok])


def camera_sigma_pairs(sigma: np.ndarray | float, k: int) -> np.ndarray:
    """(k, 2) [bearing, relative heading] camera sigmas (rad) of `sigma` given as (k, 2), as (k,)
    or a scalar (one sigma for both components, the paper's law); ValueError for other shapes."""
    s = np.asarray(sigma, dtype=float)
    if s.ndim == 2:
        if s.shape != (k, 2) and not (s.shape[0] in (1, k) and s.shape[1] == 2):
            raise ValueError(f"camera_sigma has shape {s.shape}, the graph's {k} links need ({k}, 2) or ({k},)")
        return np.broadcast_to(s, (k, 2)).copy()
    if s.ndim > 2 or (s.ndim == 1 and s.shape[0] not in (1, k)):
        raise ValueError(f"camera_sigma has shape {s.shape}, the graph's {k} links need ({k}, 2) or ({k},)")
    return np.repeat(np.broadcast_to(s, (k,))[:, None], 2, axis=1)


#: Camera links between nodes closer than this (metres) are left out of a graph: the
#: azimuth between two coincident positions is undefined. Applies to predicted links and
#: to measured ones (a stationary vehicle registers two images at one dead-reckoned spot).
COINCIDENT_M = 1e-9


def separated(positions: np.ndarray, links: np.ndarray) -> np.ndarray:
    """(k,) bool: links (k, 2) whose two nodes are at least COINCIDENT_M apart (the ones
    that can carry an azimuth). positions: (n, 2+) metres."""
    p = np.asarray(positions, dtype=float)[:, :2]
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.linalg.norm(p[links[:, 1]] - p[links[:, 0]], axis=1) >= COINCIDENT_M


def predicted_links(positions: np.ndarray, c_thresh: float) -> np.ndarray:
    """(k, 2) all node pairs i < j closer than c_thresh metres (KD-tree), rows sorted, without
    coincident pairs (COINCIDENT_M)."""
    return _close_pairs(np.asarray(positions, dtype=float)[:, :2], c_thresh)[0]


def _close_pairs(pos: np.ndarray, c_thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """`predicted_links` of (n, 2) positions and the pairs' distances, metres."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(pos).query_pairs(r=c_thresh, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    i = pairs[:, 0].astype(np.int64)                     # i < j in each pair (query_pairs)
    j = pairs[:, 1].astype(np.int64)
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    d = np.sqrt(dx * dx + dy * dy)                        # as np.linalg.norm, on 1-D columns (faster)
    keep = np.flatnonzero((d < c_thresh) & (d >= COINCIDENT_M))   # strict threshold
    o = keep[np.argsort(i[keep] * len(pos) + j[keep])]   # unique keys: one order
    return np.stack([i[o], j[o]], axis=1), d[o]


def predicted_camera_links(states: np.ndarray, model: SensorModel,
                           camera_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The paper's predicted camera links of a trajectory: every pair of imaging nodes closer
    than C_thresh, with noise sigma(r / C_thresh) (rad). `camera_mask` (n,) bool marks the
    nodes that take an image (default: all). Returns (links (k, 2), sigma (k,))."""
    s = np.asarray(states, dtype=float).reshape(-1, 3)
    cam = np.arange(len(s)) if camera_mask is None else np.flatnonzero(camera_mask)
    if len(cam) < 2:
        return np.zeros((0, 2), dtype=np.int64), model.camera_sigma(np.zeros(0))
    pairs, r = _close_pairs(s[cam, :2], model.c_thresh)
    return cam[pairs], model.camera_sigma(r)


def planned_graph(states: np.ndarray, model: SensorModel,
                  camera_mask: np.ndarray | None = None) -> PoseGraph:
    """Pose graph of a planned trajectory under the paper's model.

    Odometry joins consecutive nodes with dt = leg length / model.speed;
    compass on every node; camera links on every pair closer than C_thresh,
    with noise sigma(r / C_thresh). `camera_mask` (n,) bool, if given, marks the
    nodes that take an image (others are flown through: odometry only).
    """
    states = np.asarray(states, dtype=float).reshape(-1, 3)
    n = len(states)
    legs = np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    odo_cov = model.odometry_cov(legs / model.speed)
    links, sigma = predicted_camera_links(states, model, camera_mask)
    return PoseGraph(states, edges, odo_cov, np.full(n, model.sigma_h), links, sigma)
