"""Per-node covariance blocks of S = J^-1 (the CRLB), without a dense inverse.

PLACEHOLDER IMPLEMENTATION (to be replaced by sparse selected inversion): solves
J X = E block-column by block-column with a sparse LU. Exact but O(n^2).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class UnboundedNodesError(ValueError):
    """Some nodes are not tied to the anchor: their covariance is unbounded."""

    def __init__(self, nodes: np.ndarray):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        shown = ", ".join(map(str, self.nodes[:20])) + (" ..." if len(self.nodes) > 20 else "")
        super().__init__(f"{len(self.nodes)} node(s) have no constraint tying them to node 0 "
                         f"(unbounded uncertainty): {shown}")


def dense_node_covariances(J: sp.spmatrix) -> np.ndarray:
    """Reference: (n, 3, 3) diagonal blocks of a dense inverse. Small graphs only."""
    S = np.linalg.inv(J.toarray())
    n = S.shape[0] // 3
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    return S[idx[:, :, None], idx[:, None, :]]


def node_covariances(J: sp.spmatrix) -> np.ndarray:
    """(n, 3, 3) diagonal blocks of J^-1 (m^2, m*rad, rad^2)."""
    J = sp.csc_matrix(J)
    n = J.shape[0] // 3
    lu = spla.splu(J)
    out = np.empty((n, 3, 3))
    for i in range(n):
        e = np.zeros((3 * n, 3))
        e[3 * i:3 * i + 3] = np.eye(3)
        out[i] = lu.solve(e)[3 * i:3 * i + 3]
    return out
