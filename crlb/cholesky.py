"""Sparse Cholesky factor of a symmetric positive definite matrix of n nodes x k dofs, and its
triangular solves: the SLAM solve's change of variables (`crlb.slam`).

A (node blocks on a `NodePattern`, dofs node-major: dof k i + c of node i) is equilibrated,
A_s = D A D with D = diag(A)^-1/2 (unit diagonal, dimensionless), its nodes ordered by
nested dissection (METIS, `crlb.ordering.dissection_tree`; P the permutation), and the
reordered matrix factorised by the multifrontal supernodal Cholesky of `crlb.selinv`:

    P A_s P^T = L L^T,    so    A = R^T R  with  R = L^T P D^-1.

Per supernode s (pivot dofs P_s, update dofs U_s of the tree) the factorisation forms
W_s = L_PP^-1 and L_UP; kept is G_s = [W_s; -L_UP W_s], of the same size. The two triangular
solves are one pass over the factor each, one matrix-vector product per supernode:

    L z = b    (supernodes in postorder):          [z_P; c] = G_s b_P,  then  b_U += c;
    L^T x = z  (reverse postorder, roots first):   x_P = G_s^T [z_P; x_U]
                                                       = W_s^T (z_P - L_UP^T x_U).

Hence `r_inverse(w)` = R^-1 w = D P^T L^-T w and `r_inverse_t(b)` = R^-T b = L^-1 P D b,
and A^-1 = R^-1 R^-T.

The symbolic analysis (`CholeskyAnalysis`: the ordering, the supernode tree and its index
maps) depends only on the block pattern, and serves any matrix whose blocks lie inside it: a
front holds explicit zeros where a block is absent, which leaves the factor exact (the
SLAM solve's outlier rounds factorise subsets of the first round's links).

Measured on the position block of a simulated 100,000-node flown graph (bench_slam's shape,
half of the predicted links; 2 cores): 2.3 s to factorise against 16.3 s for SuperLU
in the same nested-dissection order, 387 MB of stored factor against SuperLU's L and U of
37M entries each, and the two solves together 0.12 s against 0.13 s.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg.blas as blas

from .node_blocks import NodePattern, permuted_pattern
from .ordering import SupernodeTree, dissection_tree, nested_dissection_order
from .selinv import FactorBreakdown, cholesky_factor, front_maps, single_threaded_blas

# Smallest supernode the tree aims for, in dofs (as `crlb.marginals`): below it the Python
# step per supernode dominates the factorisation and the solves. Measured at 100,000 nodes
# (k = 2): 48 dofs gives 7,424 supernodes, solves 0.12 s; 128 dofs 3,273 supernodes and
# 0.11 s but 27 % more fill, 400 dofs 0.14 s.
MIN_SUPERNODE_DOFS = 48


class NotPositiveDefiniteError(ArithmeticError):
    """The matrix is not numerically positive definite: the factorisation broke down at
    `nodes` (node indices of the pattern)."""

    def __init__(self, nodes: np.ndarray, pivot: float):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        self.pivot = float(pivot)
        shown = ", ".join(str(int(v)) for v in self.nodes[:10])
        more = " ..." if len(self.nodes) > 10 else ""
        super().__init__(f"not positive definite: the Cholesky factorisation broke down at nodes {shown}{more} "
                         f"(pivot {pivot:.3g})")


class CholeskyAnalysis:
    """Symbolic analysis of a node-block pattern: the nested-dissection order, the supernode
    tree and the front maps (node level), reusable by every matrix whose blocks lie in the
    pattern (`slots`), with any number of dofs per node.

    k : dofs per node the tree is made for (its supernode sizes are counted in dofs); a matrix
    with another k factorises on the same tree, exactly.
    order : a nested-dissection node order of the pattern's graph to reuse (for example of a
    graph with more edges: still fill-reducing), instead of a new METIS call.
    """

    def __init__(self, pattern: NodePattern, k: int, order: np.ndarray | None = None):
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        self.pattern, self.k = pattern, k
        self.order = nested_dissection_order(pattern.graph) if order is None else np.asarray(order, np.int64)
        self.tree: SupernodeTree = dissection_tree(pattern.graph, max(1, -(-MIN_SUPERNODE_DOFS // k)), k,
                                                   order=self.order)
        new, block_of = permuted_pattern(pattern, self.tree.order)
        self.maps = front_maps(self.tree, new[0], new[1])
        self.entry_block = block_of[self.maps.entry_block]     # pattern block of every front entry
        self._keys = pattern.row * pattern.n + pattern.indices  # sorted (CSR, sorted columns)

    def slots(self, pattern: NodePattern) -> np.ndarray | None:
        """Index in this analysis' pattern of every block of `pattern`, or None if `pattern`
        has a block outside it (or another node count)."""
        if pattern.n != self.pattern.n:
            return None
        keys = pattern.row * pattern.n + pattern.indices
        pos = np.searchsorted(self._keys, keys)
        if len(keys) and (pos[-1] >= len(self._keys) or not np.array_equal(self._keys[pos], keys)):
            return None                          # pos is increasing: only the last can be past the end
        return pos


class SparseCholesky:
    """A = R^T R of a symmetric positive definite matrix (see the module docstring).

    values : (nb, k, k) blocks of A on `analysis.pattern` (A's units; block b is
    A[row node, column node]), any k. Raises ValueError for values of another shape, and
    NotPositiveDefiniteError if a diagonal entry is not positive or the factorisation breaks
    down (a pivot below `crlb.selinv.PIVOT_TOL` of the unit equilibrated diagonal).
    """

    def __init__(self, analysis: CholeskyAnalysis, values: np.ndarray):
        pat, tree = analysis.pattern, analysis.tree
        values = np.asarray(values, dtype=float)
        k = values.shape[1] if values.ndim == 3 else 0
        if k < 1 or values.shape != (len(pat.indices), k, k):
            raise ValueError(f"values must be ({len(pat.indices)}, k, k) blocks, got {values.shape}")
        ar = np.arange(k)
        diag = np.where(pat.diag[:, None] >= 0, values[pat.diag][:, ar, ar], 0.0)
        if not np.all(diag > 0):
            bad = np.flatnonzero(np.any(~(diag > 0), axis=1))
            raise NotPositiveDefiniteError(bad, float(np.min(np.where(np.isfinite(diag), diag, np.nan))))
        scale = 1.0 / np.sqrt(diag)                     # D, per node and dof (diag checked positive)
        eb = analysis.entry_block
        V = values[eb]
        V *= scale[pat.row[eb]][:, :, None]
        V *= scale[pat.indices[eb]][:, None, :]
        self.n_dofs = pat.n * k
        # dof of position t in the tree's order: k order[node] + c
        self.dof_order = (tree.order[:, None] * k + ar).ravel()
        self.scale = scale.reshape(-1)                   # D, per dof in the pattern's order
        st = tree.starts * k

        def step(s: int, W: np.ndarray, L21: np.ndarray | None) -> tuple:
            # Per supernode, G = [W; -L_UP W] ((p + u) x p) and the dofs [P; U]: then each solve
            # is one matrix-vector product per supernode (the Python step per supernode, not the
            # flops, is the solves' cost below about 50,000 nodes). Made as each supernode is
            # factorised: repacked at the end instead, the new blocks could not reuse the freed
            # ones and the heap would grow by up to a second factor (6-20 % more peak
            # memory per refactorisation on bench_slam's 100,000-node graph).
            a, b = int(st[s]), int(st[s + 1])
            if L21 is None:
                return a, b, W, None
            X = blas.dtrmm(-1.0, W, L21, side=1, lower=1, overwrite_b=1)       # -L_UP W
            u = (tree.rows[s][:, None] * k + ar).ravel()
            return a, b, np.vstack([W, X]), np.r_[np.arange(a, b), u]

        with single_threaded_blas():
            try:
                self._steps = cholesky_factor(V.reshape(-1), k, tree, analysis.maps, keep=step)
            except FactorBreakdown as exc:
                raise NotPositiveDefiniteError(np.sort(tree.order[exc.nodes]), exc.pivot) from None
        del V

    def r_inverse(self, w: np.ndarray) -> np.ndarray:
        """R^-1 w = D P^T L^-T w (w in the tree's dof order; result in the pattern's)."""
        x = np.array(w, dtype=float, copy=True).reshape(self.n_dofs)
        for a, b, G, dofs in reversed(self._steps):
            x[a:b] = G.T @ (x[a:b] if dofs is None else x[dofs])      # W^T (x_P - L_UP^T x_U)
        out = np.empty_like(x)
        out[self.dof_order] = x
        out *= self.scale
        return out

    def r_inverse_t(self, b: np.ndarray) -> np.ndarray:
        """R^-T b = L^-1 P D b (b in the pattern's dof order; result in the tree's)."""
        z = (np.asarray(b, dtype=float).reshape(self.n_dofs) * self.scale)[self.dof_order]
        for a, e, G, dofs in self._steps:
            y = G @ z[a:e]                                            # [W b_P; -L_UP W b_P]
            p = e - a
            z[a:e] = y[:p]
            if dofs is not None:
                z[dofs[p:]] += y[p:]
        return z

    def solve(self, b: np.ndarray) -> np.ndarray:
        """A^-1 b = R^-1 R^-T b (b and the result in the pattern's dof order)."""
        return self.r_inverse(self.r_inverse_t(b))
