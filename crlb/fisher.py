"""Sparse Fisher information of a PoseGraph (paper §II.B, eqs. 5-7).

J = L_o + L_h + L_c + anchor. Every measurement is linearised at the true
states: its information is G^T W G with Jacobian G and weight W = Sigma^-1.
All factors of one kind are assembled at once (no Python loop over links).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .graph import PoseGraph
from .sensors import SensorModel


def _scatter_pairwise(i: np.ndarray, j: np.ndarray, G: np.ndarray, W: np.ndarray,
                      n: int) -> sp.coo_matrix:
    """Assemble sum_k G_k^T W_k G_k for factors on node pairs (i_k, j_k).

    G : (k, m, 6) Jacobians with respect to [X_i, X_j]; W : (k, m, m) weights.
    Only entries that are structurally nonzero for this factor kind (a column of G
    that is nonzero somewhere) are scattered, with 32-bit indices where they fit:
    odometry touches 16 of the 36, a world-frame camera link 20. That halves the
    memory of assembling J for day-long surveys.
    """
    used = np.flatnonzero(np.any(G != 0, axis=(0, 1)))            # state columns this kind touches
    Gu = np.ascontiguousarray(G[:, :, used])
    H = np.swapaxes(Gu, 1, 2) @ (W @ Gu)      # (k, u, u) = G^T W G; batched matmul: ~15x faster than einsum
    itype = np.int32 if 3 * n < 2 ** 31 else np.int64
    offs: np.ndarray = np.array([0, 1, 2, 0, 1, 2], dtype=itype)[used]
    node = np.where(used < 3, 0, 1)
    idx: np.ndarray = 3 * np.stack([i, j], axis=1).astype(itype)[:, node] + offs   # (k, u)
    u = len(used)
    rows = np.broadcast_to(idx[:, :, None], (len(idx), u, u))
    cols = np.broadcast_to(idx[:, None, :], (len(idx), u, u))
    return sp.coo_matrix((H.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * n, 3 * n))


def camera_jacobians(states: np.ndarray, links: np.ndarray, frame: str = "world") -> np.ndarray:
    """(k, 2, 6) Jacobians of [azimuth, relative heading] w.r.t. [X_i, X_j].

    azimuth = atan2(y_j - y_i, x_j - x_i) (world) or that minus theta_i (body);
    relative heading = theta_j - theta_i.
    """
    i, j = links[:, 0], links[:, 1]
    dx = states[j, 0] - states[i, 0]
    dy = states[j, 1] - states[i, 1]
    r2 = dx * dx + dy * dy
    if np.any(r2 <= 0):
        raise ValueError("a camera link joins two nodes at the same position: its azimuth is undefined")
    G = np.zeros((len(links), 2, 6))
    G[:, 0, 0] = dy / r2
    G[:, 0, 1] = -dx / r2
    G[:, 0, 3] = -dy / r2
    G[:, 0, 4] = dx / r2
    if frame == "body":
        G[:, 0, 2] = -1.0
    G[:, 1, 2] = -1.0
    G[:, 1, 5] = 1.0
    return G


#: Camera links assembled at a time. A link's triplets take about 1 kB until they are summed
#: into J (data, indices, their products and the conversion's copies): in one go, the 1.2M
#: predicted links of a day-long survey held 1 GB for a 150 MB J. By chunks the transient is
#: bounded by one chunk, and J is the sum of the chunks' canonical parts.
LINKS_PER_CHUNK = 200_000


def fisher_information(graph: PoseGraph, model: SensorModel) -> sp.csc_matrix:
    """Fisher information J (3n x 3n, CSC) of `graph` under `model`.

    State order [x_0, y_0, theta_0, x_1, ...] (metres, radians). Node 0 gets
    `model.anchor_information` on x, y and theta (the gauge, paper §II.C).
    """
    c = graph.camera_links
    if len(c) <= LINKS_PER_CHUNK:
        return _assembled(graph, model, np.arange(len(c)), True)
    J = _assembled(graph, model, np.arange(LINKS_PER_CHUNK), True)
    for a in range(LINKS_PER_CHUNK, len(c), LINKS_PER_CHUNK):
        part = _assembled(graph, model, np.arange(a, min(a + LINKS_PER_CHUNK, len(c))), False)
        J = (J + part).tocsc()
        del part
    J.sum_duplicates()
    J.eliminate_zeros()
    return J


def _assembled(graph: PoseGraph, model: SensorModel, links: np.ndarray, rest: bool) -> sp.csc_matrix:
    """The information of the camera links `links` (rows of graph.camera_links), plus the
    odometry, compass and anchor when `rest`; canonical CSC."""
    n = graph.n_nodes
    parts = []
    # Odometry z = x_j - x_i: G = [-I 0 | I 0] on xy.
    e = graph.odometry_edges if rest else np.zeros((0, 2), np.int64)
    if len(e):
        G = np.zeros((len(e), 2, 6))
        G[:, 0, 0] = G[:, 1, 1] = -1.0
        G[:, 0, 3] = G[:, 1, 4] = 1.0
        parts.append(_scatter_pairwise(e[:, 0], e[:, 1], G, np.linalg.inv(graph.odometry_cov), n))
    # Camera links.
    c = graph.camera_links[links]
    if len(c):
        G = camera_jacobians(graph.states, c, model.camera_frame)
        w = (1.0 / graph.camera_sigma[links] ** 2)[:, None, None]
        # The two components have independent noise (diagonal W), so each row is its own
        # factor: the azimuth touches xy (and theta_i in the body frame), the relative
        # heading only the thetas. 20 entries per link instead of 36 in the world frame.
        parts.append(_scatter_pairwise(c[:, 0], c[:, 1], G[:, :1], w, n))
        parts.append(_scatter_pairwise(c[:, 0], c[:, 1], G[:, 1:], w, n))
    if rest:                                         # compass and anchor: diagonal
        diag = np.zeros(3 * n)
        diag[2::3] = 1.0 / graph.compass_sigma ** 2      # inf sigma -> 0 information
        diag[0:3] += model.anchor_information
        parts.append(sp.diags(diag, format="coo"))
    # One conversion of all triplets (it sums duplicates): adding the parts one by one
    # would hold several converted copies at once.
    itype = np.int32 if 3 * n < 2 ** 31 else np.int64
    J = sp.coo_matrix((np.concatenate([p.data for p in parts]),
                       (np.concatenate([p.row.astype(itype, copy=False) for p in parts]),
                        np.concatenate([p.col.astype(itype, copy=False) for p in parts]))),
                      shape=(3 * n, 3 * n))
    del parts
    J = J.tocsc()
    J.sum_duplicates()          # canonical: sorted indices, no duplicates
    J.eliminate_zeros()         # structural zeros of a factor kind (e.g. odometry x-y)
    return J
