"""Sparse Fisher information of a PoseGraph (paper §II.B, eqs. 5-7).

J = L_o + L_h + L_c + anchor. Every measurement is linearised at the true
states: its information is G^T W G with Jacobian G and weight W = Sigma^-1. A camera
link's two rows (azimuth, relative heading) are independent, each with its own sigma
(`PoseGraph.camera_sigma`, (k, 2)).
All factors of one kind are assembled at once (no Python loop over links).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .allocation import dense_work_allocation
from .graph import PoseGraph
from .node_blocks import NodePattern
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
#: Camera links summed into node blocks at a time (`fisher_blocks`): about 1 kB of vectors per
#: link until they are added in. 1.98M links (a 100,000-node square survey): 5.2 s and +673 MB
#: peak, against 8.7 s and +724 MB for fisher_information and the reading of its blocks.
BLOCK_LINKS_PER_CHUNK = 65_536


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


def _pairwise_factors(graph: PoseGraph, model: SensorModel, links: np.ndarray, rest: bool) -> list:
    """(i, j, G, W, pair, relative) of each kind of pairwise factor: the odometry (when
    `rest`), then the camera links `links` (rows of graph.camera_links) as two kinds, azimuth
    and relative heading. G (k, m, 6) is the Jacobian w.r.t. [X_i, X_j], W (k, m, m) or (m, m)
    its weight, pair each factor's row in [odometry edges; camera links], and relative whether
    G = [A, -A] (a function of X_j - X_i alone: all but the body-frame azimuth)."""
    kinds = []
    # Odometry z = x_j - x_i: G = [-I 0 | I 0] on xy.
    e = graph.odometry_edges if rest else np.zeros((0, 2), np.int64)
    if len(e):
        G = np.zeros((len(e), 2, 6))
        G[:, 0, 0] = G[:, 1, 1] = -1.0
        G[:, 0, 3] = G[:, 1, 4] = 1.0
        kinds.append((e[:, 0], e[:, 1], G, np.linalg.inv(graph.odometry_cov), np.arange(len(e)), True))
    c = graph.camera_links[links]
    if len(c):
        G = camera_jacobians(graph.states, c, model.camera_frame)
        w = (1.0 / graph.camera_sigma[links] ** 2)[:, :, None, None]     # (k, 2, 1, 1): per component
        # The two components have independent noise (diagonal W), each with its own sigma, so
        # each row is its own factor: the azimuth touches xy (and theta_i in the body frame),
        # the relative heading only the thetas. 20 entries per link instead of 36 in the world frame.
        pair = len(graph.odometry_edges) + np.asarray(links, dtype=np.int64)
        kinds.append((c[:, 0], c[:, 1], G[:, :1], w[:, 0], pair, model.camera_frame != "body"))
        kinds.append((c[:, 0], c[:, 1], G[:, 1:], w[:, 1], pair, True))
    return kinds


def _diagonal_information(graph: PoseGraph, model: SensorModel) -> np.ndarray:
    """(3n,) compass information on each theta and the anchor's on node 0 (the gauge)."""
    diag = np.zeros(3 * graph.n_nodes)
    diag[2::3] = 1.0 / graph.compass_sigma ** 2      # inf sigma -> 0 information
    diag[0:3] += model.anchor_information
    return diag


def _assembled(graph: PoseGraph, model: SensorModel, links: np.ndarray, rest: bool) -> sp.csc_matrix:
    """The information of the camera links `links` (rows of graph.camera_links), plus the
    odometry, compass and anchor when `rest`; canonical CSC."""
    n = graph.n_nodes
    parts = [_scatter_pairwise(i, j, G, W, n) for i, j, G, W, _, _ in _pairwise_factors(graph, model, links, rest)]
    if rest:                                         # compass and anchor: diagonal
        parts.append(sp.diags(_diagonal_information(graph, model), format="coo"))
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


def fisher_blocks(graph: PoseGraph, model: SensorModel) -> tuple[NodePattern, np.ndarray]:
    """The J of `fisher_information` as 3 x 3 node blocks: the block pattern (CSR over
    nodes, both triangles, sorted, every node's diagonal block present) and (nb, 3, 3)
    values, block b = J[node row, node column] (units of J).

    What `crlb.node_block_covariances` reads. A factor on nodes (i, j) with Jacobian
    G (m x 6 over [X_i, X_j]) and weight W adds H_ab = sum_rs G_ra W_rs G_sb to
    entry (a mod 3, b mod 3) of block (i or j, i or j). Each H_ab is one vector
    product over all factors of a kind, for the entries G does not leave zero; per
    chunk of links the diagonal blocks are summed with one bincount and the pairs'
    upper blocks added in place at the slot of their pair (numbered once, by one sort
    of all pairs). A relative factor (G = [A, -A]: odometry, relative heading, the
    world-frame azimuth) has H_ii = H_jj = -H_ij, so only A^T W A is formed for it. No
    scalar triplets, no sparse conversion and no reading of J back into blocks. Plan G's
    design cell (1,060 nodes, 17,901 links): 6.0 + 2.2 ms that way against 4.1 ms this way
    on one machine; 7.8 ms, then 5.6 ms with the relative factors taken apart, on another.
    Equal to `node_blocks` of `fisher_information` up to the order of the sums
    (rounding); the lower blocks are the upper ones transposed, exactly.
    """
    with dense_work_allocation(release=False):       # large arrays without huge-page compaction stalls
        return _blocks(graph, model)


def _blocks(graph: PoseGraph, model: SensorModel) -> tuple[NodePattern, np.ndarray]:
    n = graph.n_nodes
    diag = np.zeros((n, 9))
    diag[:, [0, 4, 8]] = _diagonal_information(graph, model).reshape(n, 3)
    # Every node pair a factor joins, once: the upper block (min, max) has key min n + max.
    ends = np.concatenate([graph.odometry_edges, graph.camera_links]).astype(np.int64)
    # np.minimum of the two columns: min(axis=1) over pairs takes 25x longer (2.2 ms for 40,000)
    pair = np.minimum(ends[:, 0], ends[:, 1]) * n + np.maximum(ends[:, 0], ends[:, 1])
    del ends
    o = np.argsort(pair)
    first = np.ones(len(pair), dtype=bool)
    first[1:] = pair[o][1:] != pair[o][:-1]
    key = pair[o][first]
    slot = np.empty(len(pair), dtype=np.int64)
    slot[o] = np.cumsum(first) - 1                            # each factor's pair, in key order
    del o, first, pair
    upper = np.zeros(9 * len(key))                            # the upper blocks' sums, flat
    nc = len(graph.camera_links)
    for start in range(0, max(nc, 1), BLOCK_LINKS_PER_CHUNK):
        links = np.arange(start, min(start + BLOCK_LINKS_PER_CHUNK, nc))
        d_at, d_val, o_at, o_val = [], [], [], []
        for i, j, G, W, factors, relative in _pairwise_factors(graph, model, links, start == 0):
            i = np.asarray(i, dtype=np.int64)
            j = np.asarray(j, dtype=np.int64)
            at9 = slot[factors] * 9
            if relative:
                # G = [A, -A] (odometry, world-frame azimuth, relative heading), so
                # H_ii = H_jj = A^T W A and H_ij = H_ji = -A^T W A (symmetric): a third of the
                # products of the general case, and no transposition.
                i9, j9 = i * 9, j * 9
                for a, b, h in _information_entries(np.ascontiguousarray(G[:, :, :3]), W):
                    minus_h = -h
                    for e in ((3 * a + b,) if a == b else (3 * a + b, 3 * b + a)):
                        d_at += [i9 + e, j9 + e]
                        d_val += [h, h]
                        o_at.append(at9 + e)
                        o_val.append(minus_h)
                continue
            up = i < j
            for a, b, h in _information_entries(G, W):
                da, db = a % 3, b % 3
                if b < 3 or a >= 3:                           # a diagonal block, of i or of j
                    node9 = (i if a < 3 else j) * 9
                    d_at.append(node9 + (3 * da + db))
                    d_val.append(h)
                    if da != db:
                        d_at.append(node9 + (3 * db + da))
                        d_val.append(h)
                else:                                         # block (i, j): the upper block or its transpose
                    o_at.append(at9 + np.where(up, 3 * da + db, 3 * db + da))
                    o_val.append(h)
        if d_at:
            diag += np.bincount(np.concatenate(d_at), weights=np.concatenate(d_val), minlength=9 * n).reshape(n, 9)
        if o_at:
            np.add.at(upper, np.concatenate(o_at), np.concatenate(o_val))
    del slot
    val = upper.reshape(-1, 9)
    r, c = key // n, key % n
    nodes = np.arange(n, dtype=np.int64)
    rows = np.concatenate([nodes, r, c])
    cols = np.concatenate([nodes, c, r])
    at = np.empty(len(rows), dtype=np.int64)            # where each block goes in the sorted pattern
    at[np.argsort(rows * n + cols)] = np.arange(len(rows))
    indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=n))]
    indices = np.empty_like(cols)
    indices[at] = cols
    del rows, cols, r, c
    values = np.empty((len(at), 9))                       # written in place: no concatenated copy
    p = len(key)
    values[at[:n]] = diag
    values[at[n:n + p]] = val
    lower = np.ascontiguousarray(val.reshape(-1, 3, 3).transpose(0, 2, 1))   # the lower blocks, transposed
    values[at[n + p:]] = lower.reshape(-1, 9)
    return NodePattern(indptr, indices, n), values.reshape(-1, 3, 3)


def _information_entries(G: np.ndarray, W: np.ndarray) -> list:
    """(a, b, H_ab) for a <= b of H = G^T W G per factor (G (k, m, w), W (k, m, m) or
    (m, m)), each H_ab a (k,) vector, for the entries that are not zero for every factor.
    Vector products: numpy's batched products of small matrices were 10x slower here."""
    k, m, width = G.shape
    W = np.broadcast_to(W, (k, m, m))
    live = np.asarray(G.any(axis=0))                          # (m, w): G_ra not always zero
    out = []
    for a in range(width):
        for b in range(a, width):
            h = None
            for r in range(m):
                for s in range(m):
                    if live[r, a] and live[s, b]:
                        t = G[:, r, a] * W[:, r, s] * G[:, s, b]
                        h = t if h is None else h + t
            if h is not None:
                out.append((a, b, h))
    return out
