"""A symmetric matrix of n nodes x 3 dofs read as node blocks: the block pattern (CSR over
nodes, both triangles, sorted), its node graph, and (nb, 3, 3) block values.

Shared by the exact marginals (`crlb.marginals`) and the SLAM solve's factor
(`crlb.cholesky`), which both order and factorise node by node, so that a node's dofs
stay together.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph


class NodePattern:
    """Node-block pattern of J (CSR over nodes, sorted, structurally symmetric).

    row / indices : block row and column node of every block; diag : the block
    index of each node's diagonal block (-1 if none); graph : the node adjacency
    without self loops (float64 CSR, the form csgraph and the orderings use);
    components() : its connected components, computed once.
    """

    def __init__(self, indptr: np.ndarray, indices: np.ndarray, n: int):
        self.n = n
        self.indptr = indptr.astype(np.int64, copy=False)
        self.indices = indices.astype(np.int64, copy=False)
        self.row = np.repeat(np.arange(n, dtype=np.int64), np.diff(self.indptr))
        on_diag = np.flatnonzero(self.row == self.indices)
        self.diag = np.full(n, -1, dtype=np.int64)
        self.diag[self.row[on_diag]] = on_diag
        off = self.row != self.indices
        gptr = np.r_[0, np.cumsum(np.bincount(self.row[off], minlength=n))]
        self.graph = sp.csr_matrix((np.ones(int(off.sum())), self.indices[off], gptr), shape=(n, n))
        self._components: tuple[int, np.ndarray] | None = None

    def components(self) -> tuple[int, np.ndarray]:
        if self._components is None:
            self._components = csgraph.connected_components(self.graph, directed=False)
        return self._components


def node_blocks(J: sp.csc_matrix) -> tuple[NodePattern, np.ndarray]:
    """J as 3 x 3 node blocks: the pattern and (nb, 3, 3) values.

    The CSC arrays of J read as CSR are J^T, equal to J (checked), and scipy's BSR
    conversion is compiled code. A block present on one side only (a numerically
    negligible asymmetry that passed the check) is mirrored, so that the pattern
    is structurally symmetric as the orderings and fronts require."""
    m = J.shape[0]
    n = m // 3
    if m == 0:
        return NodePattern(np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), 0), np.zeros((0, 3, 3))
    Jt = sp.csr_matrix((J.data, J.indices, J.indptr), shape=J.shape)
    B = Jt.tobsr(blocksize=(3, 3))
    B.sort_indices()
    if mirror_blocks(B.indptr, B.indices, n) is None:
        S = (B + B.T.tobsr(blocksize=(3, 3))) * 0.5     # structural symmetrisation (values averaged)
        S = S.tobsr(blocksize=(3, 3))
        S.sort_indices()
        B = S
    # block (i, j) of J^T is J_ji^T, which is J_ij for symmetric J
    return NodePattern(B.indptr, B.indices, n), B.data


def mirror_blocks(indptr: np.ndarray, indices: np.ndarray, n: int) -> np.ndarray | None:
    """For a block pattern (CSR over n nodes, sorted, no repeats): the index of each
    block's mirror (block (j, i) of block (i, j)), or None where some block has none.
    The transpose of a sorted pattern is sorted, so a structurally symmetric pattern
    is its own transpose, and the transposed block numbers are the mirrors."""
    ids = sp.csr_matrix((np.arange(1, len(indices) + 1, dtype=float), indices, indptr), shape=(n, n))
    T = ids.T.tocsr()
    if not (np.array_equal(T.indptr, ids.indptr) and np.array_equal(T.indices, ids.indices)):
        return None
    return T.data.astype(np.int64) - 1


def diagonal_scale(pat: NodePattern, vals: np.ndarray) -> np.ndarray:
    """s = diag^-1/2 as (n, k): A = D^-1/2 J D^-1/2 has a unit diagonal."""
    ar = np.arange(vals.shape[1])
    return 1.0 / np.sqrt(vals[pat.diag][:, ar, ar])     # every diagonal is positive (checked before)


def permuted_pattern(pat: NodePattern, order: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Block pattern in the new order (CSR, sorted) and, per new block, its old index."""
    n = pat.n
    nb = len(pat.indices)
    ids = sp.csr_matrix((np.arange(1, nb + 1, dtype=np.float64), pat.indices, pat.indptr), shape=(n, n))
    p = ids[order][:, order]
    p.sort_indices()
    return (p.indptr.astype(np.int64), p.indices.astype(np.int64)), p.data.astype(np.int64) - 1
