"""The error of a Cholesky factorisation that meets a non-positive pivot.

Its own module because both the factorisation (`crlb.selinv`) and the processes that run parts
of it (`crlb.subtree_processes`, which the factorisation starts) raise it.
"""
from __future__ import annotations

import numpy as np


class FactorBreakdown(ArithmeticError):
    """The Cholesky factorisation broke down in supernode `supernode` (nodes `nodes`,
    positions in the tree's order); `pivot` is the offending pivot (NaN or <= 0 if
    potrf failed outright)."""

    def __init__(self, supernode: int, nodes: np.ndarray, pivot: float):
        self.supernode = int(supernode)
        self.nodes = np.asarray(nodes, dtype=np.int64)
        self.pivot = float(pivot)
        super().__init__(f"Cholesky breakdown in supernode {supernode} (pivot {pivot:.3g})")
