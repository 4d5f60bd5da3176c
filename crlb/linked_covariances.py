"""Covariance blocks S_ii and S_ij of S = J^-1 for the node pairs (i, j) that J links, exactly,
without a dense inverse: what a measurement between two nodes needs of the CRLB (its
predicted variance, its leverage; `crlb.calibration`).

J is given as 3 x 3 node blocks (`crlb.fisher.fisher_blocks`; units of J, state order
[x, y, theta] per node). Method: the selected inversion of `crlb.selinv` on the nested-
dissection supernode tree of `crlb.cholesky.CholeskyAnalysis`, of the equilibrated matrix
A = D J D (D = diag(J)^-1/2, unit diagonal), so S = D A^-1 D. Takahashi's recurrence forms S
on the factor's pattern, and the factor's pattern holds J's: a pair of nodes (a, b) that J
links, a before b in the tree's order, has b among the pivots of a's supernode s or among its
update rows U(s) (the factor column of a has a nonzero in b's rows). So the block S_ba is in
the pivot block S_PP of s or in S_UP, which the engine hands to `on_select` as it inverts s;
the blocks asked for are copied out there, and nothing else of S is kept. Exact up to
rounding, for the selected inversion's flops (about twice the factorisation's), in this
process.

A pair that J does not link raises ValueError (its block of S is not formed).
"""
from __future__ import annotations

import numpy as np

from .cholesky import CholeskyAnalysis
from .marginals import SingularInformationError
from .node_blocks import NodePattern
from .selinv import FactorBreakdown, diagonal_inverse_entries, single_threaded_blas


class NotInPatternError(ValueError):
    """A node pair asked for is not linked by J: its covariance block is not formed."""


def linked_covariances(pattern: NodePattern, values: np.ndarray, pairs: np.ndarray,
                       analysis: CholeskyAnalysis | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(S_ii (n, 3, 3), S_ij (p, 3, 3)) of S = J^-1 for J's node blocks (`pattern`, values
    (nb, 3, 3)) and the node pairs (p, 2) (i, j), i != j, that J links; block [a, b] of S_ij is
    Cov(X_i[a], X_j[b]) (m^2, m rad, rad^2). `analysis`: a symbolic analysis of the pattern (or
    of one holding it) to reuse.

    Raises ValueError for a pair J does not link or for non-finite values, and
    SingularInformationError (crlb.marginals) if J is not numerically positive definite."""
    values = np.asarray(values, dtype=float)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = pattern.n
    if values.shape != (len(pattern.indices), 3, 3) or not np.all(np.isfinite(values)):
        raise ValueError(f"values must be finite ({len(pattern.indices)}, 3, 3) blocks")
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= n or np.any(pairs[:, 0] == pairs[:, 1])):
        raise ValueError("pairs must join two different nodes of the pattern")
    ar = np.arange(3)
    diag = np.where(pattern.diag[:, None] >= 0, values[pattern.diag][:, ar, ar], 0.0)
    if not np.all(diag > 0):
        raise SingularInformationError(np.flatnonzero(np.any(diag <= 0, axis=1)), float(np.min(diag)))
    if analysis is None or analysis.slots(pattern) is None:
        analysis = CholeskyAnalysis(pattern, 3)
    slots = analysis.slots(pattern)
    full = np.zeros((len(analysis.pattern.indices), 3, 3))
    full[slots] = values
    scale = 1.0 / np.sqrt(diag)                                # D per node and dof
    apat, tree = analysis.pattern, analysis.tree
    eb = analysis.entry_block
    V = full[eb]
    V *= scale[apat.row[eb]][:, :, None]
    V *= scale[apat.indices[eb]][:, None, :]
    picker = _PairPicker(tree, pairs)
    with single_threaded_blas():
        try:
            cov_new = diagonal_inverse_entries(V.reshape(-1), 3, tree, analysis.maps, workers=1,
                                               on_select=picker)
        except FactorBreakdown as exc:
            raise SingularInformationError(np.sort(tree.order[exc.nodes]), exc.pivot) from None
    del V
    cov = np.empty_like(cov_new)
    cov[tree.order] = cov_new
    cov *= scale[:, :, None] * scale[:, None, :]
    return cov, picker.blocks(scale)


class _PairPicker:
    """The `on_select` callback that copies the asked blocks S[hi, lo] (tree positions, lo
    before hi) out of each supernode's S_PP or S_UP (module docstring)."""

    def __init__(self, tree, pairs: np.ndarray):
        n = len(tree.order)
        pos = np.empty(n, dtype=np.int64)
        pos[tree.order] = np.arange(n)                    # tree position of each node
        a, b = pos[pairs[:, 0]], pos[pairs[:, 1]]
        self.lo, self.hi = np.minimum(a, b), np.maximum(a, b)
        self.flip = a > b                                 # S_ij = S[hi, lo]^T when i is the later node
        self.pairs = pairs
        starts = np.asarray(tree.starts, dtype=np.int64)
        sn = np.searchsorted(starts, self.lo, side="right") - 1       # supernode of lo
        self.order = np.argsort(sn, kind="stable")
        bounds = np.searchsorted(sn[self.order], np.arange(len(starts)))
        self.slices = bounds
        self.starts, self.rows = starts, tree.rows
        self.out = np.full((len(pairs), 3, 3), np.nan)

    def __call__(self, s: int, SPP: np.ndarray, SUP: np.ndarray | None) -> None:
        take = self.order[self.slices[s]:self.slices[s + 1]]
        if not len(take):
            return
        c = np.arange(3)
        lo = (self.lo[take] - self.starts[s]) * 3
        hi = self.hi[take]
        inside = hi < self.starts[s + 1]
        cols = lo[:, None, None] + c[None, None, :]
        if inside.any():
            r = (hi[inside] - self.starts[s]) * 3
            self.out[take[inside]] = SPP[r[:, None, None] + c[None, :, None], cols[inside]]
        if (~inside).any():
            u = self.rows[s]
            q = np.searchsorted(u, hi[~inside])
            if SUP is None or np.any(q >= len(u)) or not np.array_equal(u[np.minimum(q, len(u) - 1)], hi[~inside]):
                bad = self.pairs[take[~inside]][0]
                raise NotInPatternError(f"nodes {int(bad[0])} and {int(bad[1])} are not linked by J: "
                                        "their covariance block is not formed")
            self.out[take[~inside]] = SUP[(3 * q)[:, None, None] + c[None, :, None], cols[~inside]]

    def blocks(self, scale: np.ndarray) -> np.ndarray:
        """S_ij (p, 3, 3) of the pairs as asked, in J's units (un-equilibrated)."""
        if np.isnan(self.out).any():
            bad = self.pairs[np.flatnonzero(np.isnan(self.out).any(axis=(1, 2)))[0]]
            raise NotInPatternError(f"nodes {int(bad[0])} and {int(bad[1])}: no covariance block was formed")
        out = np.where(self.flip[:, None, None], self.out, np.swapaxes(self.out, 1, 2))
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        return out * scale[i][:, :, None] * scale[j][:, None, :]
