"""Diagonal node blocks of A^-1 for a sparse SPD matrix A: supernodal multifrontal
Cholesky factorisation, then selected inversion from the root of the tree down.

A is given node by node (k dofs per node) in the order of a `crlb.ordering`
supernode tree. For a supernode s with pivot dofs P (its nodes) and update dofs
U (the nodes U(s) of the tree, fill included), the front is the dense matrix

    F_s = [A_PP  A_PU]   +  (extend-add of the children's update matrices)
          [A_UP   0  ]

and one dense Cholesky step of F_s gives the factor columns of s:

    L_PP L_PP^T = F_PP            (potrf)
    W    = L_PP^-1                (trtri, kept in place of L_PP)
    L_UP = F_UP W^T               (trmm)
    C_s  = F_UU - L_UP L_UP^T     (syrk)   the update matrix, added into the parent.

Selected inversion (Takahashi; Erisman & Tinney; Campbell & Davis' inverse
multifrontal form). With S = A^-1 and X = L_UP L_PP^-1 = A_UP A_PP^-1 (the block
rows of A below P vanish outside U):

    X = L_UP W (trmm),   S_UP = -S_UU X (symm),   S_PP = W^T W - X^T S_UP (syrk, gemm)

(W^T W = (L_PP L_PP^T)^-1; forming W once costs the same flops as trsm + potri
would, in kernels several times faster on the small blocks that dominate small
graphs; its accuracy is that of the triangular solves, cond(L_PP) eps.)

S_UU, the block of S on U(s), is a submatrix of the parent's front of S (U(s) is
inside the parent's nodes and update nodes), which is complete once the parent
is done: so the recurrence runs from the roots down, each supernode's front of
S kept until its last child has read it. No entry of S outside the factor's
pattern is ever formed; only the k x k diagonal blocks of S_PP are returned.
This is exact (rounding only): the same arithmetic as a dense inverse, restricted
to the entries it needs.

Every dense block is kept valid in its lower triangle only: the symmetric
BLAS/LAPACK routines (potrf, syrk, symm, potri) read only that, and the index
maps between fronts are increasing, so lower triangles map onto lower triangles.
"""
from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np
import scipy.linalg.blas as blas
import scipy.linalg.lapack as lapack

from .breakdown import FactorBreakdown
from .ordering import SupernodeTree
from .parallel import fork_available
from .subtree_processes import run_forked

# Smallest Cholesky pivot (relative to the equilibrated diagonal, which is 1) accepted as
# positive definite. Measured: plan G 2e-5, plan I 8e-4, a cond-2e13 graph 8e-11; an
# unobserved direction breaks down outright or leaves a pivot at rounding level (~1e-16).
PIVOT_TOL = 1e-13


@dataclass
class BlockMatrix:
    """Symmetric matrix of n nodes x k dofs as node blocks (CSR over nodes, both
    triangles): blocks indptr[i]:indptr[i+1] of node row i have node columns
    `indices` (sorted) and values `values` (nb, k, k), values[b] = A[row i, column j]."""

    indptr: np.ndarray
    indices: np.ndarray
    values: np.ndarray

    @property
    def n(self) -> int:
        return len(self.indptr) - 1

    @property
    def k(self) -> int:
        return self.values.shape[1]


@dataclass
class FrontMaps:
    """Index maps of a tree, shared by every matrix factorised on it (node units).

    entry_start : (ns + 1,) offsets into the entry arrays, per supernode; entry_split[s]
        is where that supernode's entries in the update rows begin (the earlier ones
        land in the pivot block).
    entry_block : block index (in the permuted BlockMatrix) of each original block that
        lands in a front: its row node is in the supernode, its column node at or after
        the supernode's first node. The block is written transposed, as the lower block
        (column node, row node) of the front.
    entry_row : front position of the block's column node, relative to the piece it
        lands in (pivot block or update rows).
    entry_col : pivot position of the block's row node.
    runs : per supernode with a parent, its update rows' positions in the parent's
        front as runs of consecutive positions, rows [src, dst, length, piece] with
        piece 0 = the parent's pivots, 1 = its update rows (dst relative to the piece).
    split : per supernode, how many of its update rows are among the parent's pivots.
    child_map : per supernode, the positions of U(s) in its parent's front.
    has_children : per supernode.
    """

    entry_start: np.ndarray
    entry_split: np.ndarray
    entry_block: np.ndarray
    entry_row: np.ndarray
    entry_col: np.ndarray
    runs: list
    split: np.ndarray
    child_map: list
    has_children: np.ndarray
    dof_cache: dict = field(default_factory=dict)


def front_maps(tree: SupernodeTree, indptr: np.ndarray, indices: np.ndarray) -> FrontMaps:
    """Vectorised symbolic maps of `tree` for a node pattern (CSR, new order, sorted)."""
    st = tree.starts
    ns = tree.n_supernodes
    n = int(st[-1])
    pn = np.diff(st)
    sn_of = np.repeat(np.arange(ns, dtype=np.int64), pn)
    ulen = np.fromiter((len(r) for r in tree.rows), dtype=np.int64, count=ns)
    ukey = np.concatenate([np.zeros(0, dtype=np.int64)] + [s * n + r for s, r in enumerate(tree.rows)])
    uoff = np.r_[0, np.cumsum(ulen)]

    def position(s: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Front position of node j in the front of supernode s (j in it, by construction)."""
        a, b = st[s], st[s + 1]
        inside = j < b
        pos = np.where(inside, j - a, 0)
        out = ~inside
        if np.any(out):
            q = np.searchsorted(ukey, s[out] * n + j[out]) - uoff[s[out]]
            pos[out] = (b - a)[out] + q
        return pos

    row = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    col = indices.astype(np.int64, copy=False)
    s_of = sn_of[row]
    blk = np.flatnonzero(col >= st[s_of])
    s_k = s_of[blk]
    pos = position(s_k, col[blk])
    in_u = pos >= pn[s_k]
    o = np.lexsort((in_u, s_k))                 # per supernode: pivot-block entries first
    blk, s_k, pos, in_u = blk[o], s_k[o], pos[o], in_u[o]
    entry_row = pos - np.where(in_u, pn[s_k], 0)
    entry_col = row[blk] - st[s_k]
    entry_start = np.r_[0, np.cumsum(np.bincount(s_k, minlength=ns))].astype(np.int64)
    entry_split = entry_start[:-1] + np.bincount(s_k, weights=~in_u, minlength=ns).astype(np.int64)

    child_map: list = [np.zeros(0, dtype=np.int64)] * ns
    runs: list = [np.zeros((0, 4), dtype=np.int64)] * ns
    split = np.zeros(ns, dtype=np.int64)
    par = tree.parent
    has_children = np.zeros(ns, dtype=bool)
    with_parent = np.flatnonzero((par >= 0) & (ulen > 0))
    has_children[par[par >= 0]] = True
    if len(with_parent):
        s_rep = np.repeat(with_parent, ulen[with_parent])
        js = np.concatenate([tree.rows[s] for s in with_parent])
        allpos = position(par[s_rep], js)
        p_par = pn[par[s_rep]]
        piece = (allpos >= p_par).astype(np.int64)
        rel = allpos - piece * p_par
        src = np.arange(len(js)) - np.repeat(uoff[with_parent], ulen[with_parent])
        # a run breaks where the child changes, the piece changes or the position jumps
        brk = np.r_[True, (s_rep[1:] != s_rep[:-1]) | (piece[1:] != piece[:-1]) | (rel[1:] != rel[:-1] + 1)]
        rs = np.flatnonzero(brk)
        rlen = np.diff(np.r_[rs, len(js)])
        table = np.stack([src[rs], rel[rs], rlen, piece[rs]], axis=1)
        run_owner = s_rep[rs]
        cut_runs = np.flatnonzero(np.diff(run_owner)) + 1
        cut_pos = np.cumsum(ulen[with_parent])[:-1]
        na = np.bincount(s_rep, weights=1 - piece, minlength=ns).astype(np.int64)
        split = na
        for s, m, r in zip(with_parent.tolist(), np.split(allpos, cut_pos), np.split(table, cut_runs)):
            child_map[s] = m
            runs[s] = r
    return FrontMaps(entry_start, entry_split, blk, entry_row, entry_col, runs, split, child_map,
                     has_children)


def _dofs(pos: np.ndarray, k: int) -> np.ndarray:
    """Dof positions of node positions (node-major)."""
    if k == 1:
        return pos
    return (pos[:, None] * k + np.arange(k)).ravel()


class _DofMaps:
    """The node-level FrontMaps expanded to dofs for k dofs per node (built once per k).

    flat : per original entry value (entry, a, b), its flat index in the Fortran-ordered
        piece it lands in (F11 for the first entries of a supernode, F21 after entry_split).
    runs : per supernode, its update runs in dofs as Python lists (or None: use the
        fancy-indexed path).
    """

    def __init__(self, maps: FrontMaps, tree: SupernodeTree, k: int):
        st = tree.starts
        ns = tree.n_supernodes
        pn = np.diff(st)
        ulen = np.fromiter((len(r) for r in tree.rows), dtype=np.int64, count=ns)
        nent = len(maps.entry_block)
        s_of = np.repeat(np.arange(ns), np.diff(maps.entry_start))
        in_u = np.arange(nent) >= maps.entry_split[s_of]
        nrows = np.where(in_u, ulen[s_of], pn[s_of]) * k              # rows of the target piece
        del s_of, in_u
        # int32 where every index fits (then the one (e, k, k) array is built in int32: it is
        # the largest array of the set-up, and its first touch costs more than its arithmetic)
        bound = int(np.max((maps.entry_col.astype(np.int64) * k + k) * nrows)) if nent else 0
        it = np.dtype(np.int32 if bound < 2 ** 31 else np.int64)
        ar = np.arange(k, dtype=it)
        row = maps.entry_row.astype(it)[:, None, None] * ar.dtype.type(k) + ar[None, None, :]   # (e, a, b): k*pos + b
        col = maps.entry_col.astype(it)[:, None, None] * ar.dtype.type(k) + ar[None, :, None]   #        k*piv + a
        col *= nrows.astype(it)[:, None, None]
        self.flat = (col + row).ravel()
        del row, col
        self.runs = []
        for s in range(ns):
            r = maps.runs[s]
            u = int(ulen[s]) * k
            self.runs.append((r * [k, k, k, 1]).tolist() if _use_runs(r, u) else None)


# A map with R runs moves its u x u block in R (R + 1) / 2 slice operations (~2 us of
# Python each) instead of one fancy-indexed operation (~15 ns per entry): slices win
# while R is below about RUN_FRACTION * u (u in dofs).
RUN_FRACTION = 0.06


def _use_runs(runs: np.ndarray, u: int) -> bool:
    return len(runs) <= RUN_FRACTION * u + 1


def _extend_add(pieces: tuple, C: np.ndarray, runs: list | None, maps: FrontMaps, child: int, k: int,
                p_par: int) -> None:
    """Add the child's update matrix C (lower triangle valid) into the parent's front
    pieces (F11, F21, F22); only the lower triangle of the target is written."""
    F11, F21, F22 = pieces
    if runs is not None:
        for i, (si, di, li, pi) in enumerate(runs):
            for sj, dj, lj, pj in runs[:i + 1]:
                T = F22 if pj else (F21 if pi else F11)
                T[di:di + li, dj:dj + lj] += C[si:si + li, sj:sj + lj]
        return
    m = _dofs(maps.child_map[child], k)
    na = int(maps.split[child]) * k
    mp, mu = m[:na], m[na:] - p_par
    if na:
        _scatter_add(F11, mp, mp, C[:na, :na])
    if len(mu):
        _scatter_add(F22, mu, mu, C[na:, na:])
        if na:
            _scatter_add(F21, mu, mp, C[na:, :na])


def _flat_positions(T: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Flat (Fortran) positions in T of the block T[rows][:, cols], in the block's own
    Fortran order (column by column)."""
    if not T.flags.f_contiguous:            # a copy would lose the writes
        raise ValueError("front pieces must be Fortran-contiguous")
    return ((cols * T.shape[0])[:, None] + rows).ravel()


def _scatter_add(T: np.ndarray, rows: np.ndarray, cols: np.ndarray, B: np.ndarray) -> None:
    """T[rows, cols] += B (all targets distinct). numpy's ufunc.at fast path on flat
    positions moves about 3x more entries per second than a fancy-indexed += (np.ix_),
    which gathers, adds and scatters in three passes (measured, numpy 2.4)."""
    np.add.at(T.reshape(-1, order="F"), _flat_positions(T, rows, cols), B.ravel(order="F"))


def _take_block(T: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """T[rows][:, cols] as a transposed view of one flat take (rows x cols)."""
    return T.reshape(-1, order="F").take(_flat_positions(T, rows, cols)).reshape(len(cols), len(rows)).T


def _gather(pieces: tuple, runs: list | None, maps: FrontMaps, child: int, k: int, u: int,
            p_par: int) -> np.ndarray:
    """S_UU of the child (u x u, Fortran, lower triangle valid) from the parent's
    front pieces of S (S_PP, S_UP, S_UU)."""
    S11, S21, S22 = pieces
    G = np.empty((u, u), order="F")
    if runs is not None:
        for i, (si, di, li, pi) in enumerate(runs):
            for sj, dj, lj, pj in runs[:i + 1]:
                T = S22 if pj else (S21 if pi else S11)
                G[si:si + li, sj:sj + lj] = T[di:di + li, dj:dj + lj]
        return G
    m = _dofs(maps.child_map[child], k)
    na = int(maps.split[child]) * k
    mp, mu = m[:na], m[na:] - p_par
    if na:
        G[:na, :na] = _take_block(S11, mp, mp)
    if len(mu):
        G[na:, na:] = _take_block(S22, mu, mu)
        if na:
            G[na:, :na] = _take_block(S21, mu, mp)
    return G


def entry_values(A: BlockMatrix, maps: FrontMaps) -> np.ndarray:
    """The blocks of A that land in fronts, in the maps' entry order, flattened."""
    return A.values[maps.entry_block].ravel()


def diagonal_inverse_blocks(A: BlockMatrix, tree: SupernodeTree, maps: FrontMaps, workers: int = 1,
                            budget: float = float("inf"), stats: dict | None = None) -> np.ndarray:
    """(n, k, k) diagonal node blocks of A^-1, nodes in the tree's order.

    A must be in the tree's order. Raises FactorBreakdown if A is not numerically
    positive definite (a pivot below PIVOT_TOL relative to a unit diagonal: A is
    expected equilibrated). `workers`: processes for independent subtrees (see
    `parallel_plan` and `crlb.subtree_processes`; the result does not depend on it,
    bit for bit). `budget`: bytes
    for the stored factor (see `recompute_plan`); `stats`: if a dict, "recomputed"
    is set when subtrees were factorised twice and "workers" to the processes used.
    Call it with BLAS limited to one thread (`single_threaded_blas`): the processes
    here are the parallelism.
    """
    return diagonal_inverse_entries(entry_values(A, maps), A.k, tree, maps, workers, budget, stats)


def diagonal_inverse_entries(values: np.ndarray, k: int, tree: SupernodeTree, maps: FrontMaps,
                             workers: int = 1, budget: float = float("inf"),
                             stats: dict | None = None,
                             on_select: Callable[[int, np.ndarray, np.ndarray | None], None] | None = None
                             ) -> np.ndarray:
    """As `diagonal_inverse_blocks`, from the front entries' values alone
    (`entry_values`: the blocks that land in fronts, in the maps' order, flattened).

    on_select(s, S_PP, S_UP), if given, is called as each supernode s is inverted, with its
    block of S on its pivots (p x p, lower triangle valid) and on its update rows by its
    pivots (u x p, or None without update rows), dofs node-major, rows of S_UP in the order
    of tree.rows[s]; both are read-only to it. Every node pair of the matrix's pattern meets
    there (`crlb.linked_covariances`). It runs in this process (workers is then 1)."""
    engine = _Engine(tree, maps, k, 1 if on_select is not None else workers)
    engine.on_select = on_select
    cov = engine.run(values, budget)
    if stats is not None:
        stats["recomputed"] = stats.get("recomputed", False) or engine.recomputed
        stats["workers"] = max(stats.get("workers", 1), engine.used_workers)
    return cov


def cholesky_factor(values: np.ndarray, k: int, tree: SupernodeTree, maps: FrontMaps,
                    keep: Callable[[int, np.ndarray, np.ndarray | None], Any]) -> list:
    """The supernodal Cholesky factor A = L L^T alone, from the front entries' values
    (`entry_values`), supernode by supernode: keep(s, W, L_UP) is called as soon as s is
    factorised, with W = L_PP^-1 (p x p, lower, its upper triangle zero) and L_UP (u x p, None
    if s has no update rows), rows in the order of `tree.rows[s]`, dofs node-major; both are
    keep's to overwrite. Returns the list of what keep returned. A caller that repacks each
    supernode's factor thus does it while the next fronts can reuse the memory it frees,
    instead of holding two copies of the whole factor at the end. Raises FactorBreakdown as
    `diagonal_inverse_blocks`. One process; call it with BLAS limited as there."""
    engine = _Engine(tree, maps, k)
    pending: list = [[] for _ in range(tree.n_supernodes)]
    return [keep(s, *engine.factor(s, values, pending)) for s in range(tree.n_supernodes)]


# Python bookkeeping of one supernode (extend-add set-up, a dozen BLAS/LAPACK calls), in
# flops at the engine's rate: about 30 us at about 30 GFlop/s.
CALL_FLOPS = 1e6
# Below this many flops one process does it all: a fork and its pipes cost more than the
# second core gives (design-sweep cells, plan G).
PARALLEL_FROM_FLOPS = 2e9


def parallel_plan(tree: SupernodeTree, k: int, workers: int) -> tuple[list, np.ndarray]:
    """Disjoint subtrees to factorise (and invert) concurrently, and the tree's top.

    Returns (groups, top): groups[w] lists the subtree roots worker w runs (each
    subtree is contiguous in postorder, from its first supernode to its root); top
    marks the supernodes outside every subtree, run by the main process after
    (factor) or before (inversion) the subtrees. Proportional mapping as in Geist &
    Ng: the costliest subtree (flops of both phases plus CALL_FLOPS per supernode)
    gives its root to the top, up to 256 times; the split kept is the one whose
    longest-processing-time assignment of the subtrees to `workers` bins, plus the
    top's own cost, is the cheapest.
    """
    import heapq

    ns = tree.n_supernodes
    none: tuple[list, np.ndarray] = ([], np.ones(ns, dtype=bool))
    if workers < 2 or ns < 2:
        return none
    p, u = (x.astype(float) for x in tree.sizes(k))
    cost = p ** 3 + 4 * p * p * u + 3 * u * u * p + CALL_FLOPS
    if cost.sum() < PARALLEL_FROM_FLOPS:
        return none
    par = tree.parent
    sub, children, first = subtree_sums(par, cost)
    heap = [(-sub[r], int(r)) for r in np.flatnonzero(par < 0)]
    heapq.heapify(heap)
    top_cost = 0.0
    best: tuple[float, list] = (float("inf"), [])
    for _ in range(256):
        span, bins = _lpt([(-c, r) for c, r in heap], workers)
        if top_cost + span < best[0]:
            best = (top_cost + span, bins)
        if not heap:
            break
        _, r = heapq.heappop(heap)
        top_cost += cost[r]
        for ch in children[r]:
            heapq.heappush(heap, (-sub[ch], ch))
    groups = [sorted(b) for b in best[1] if b]
    if len(groups) < 2:
        return none
    in_group = np.zeros(ns, dtype=bool)
    for g in groups:
        for r in g:
            in_group[first[r]:r + 1] = True
    return groups, ~in_group


def _lpt(items: list, workers: int) -> tuple[float, list]:
    """Longest processing time first: (makespan, roots per bin) of (cost, root) items."""
    import heapq

    bins = [(0.0, w) for w in range(workers)]
    members: list = [[] for _ in range(workers)]
    for c, r in sorted(items, reverse=True):
        load, w = heapq.heappop(bins)
        members[w].append(r)
        heapq.heappush(bins, (load + c, w))
    return max(b[0] for b in bins), members


def subtree_sums(parent: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, list, np.ndarray]:
    """(sum of `weights` over each supernode's subtree, children of each supernode, first
    supernode of each subtree) for a tree in postorder (parents after their children; a
    subtree is the contiguous range first[r] .. r)."""
    ns = len(parent)
    sub = np.asarray(weights, dtype=float).copy()
    count = np.ones(ns, dtype=np.int64)
    children: list = [[] for _ in range(ns)]
    for s in range(ns):                  # postorder: children first
        q = parent[s]
        if q >= 0:
            sub[q] += sub[s]
            count[q] += count[s]
            children[q].append(s)
    return sub, children, np.arange(ns) - count + 1


def recompute_plan(tree: SupernodeTree, k: int, budget: float) -> tuple[np.ndarray, np.ndarray]:
    """Which subtrees to factorise twice so that the stored factor fits `budget` bytes.

    Returns (redo_root, first): redo_root[s] is the root of the dropped subtree
    holding s (-1 where the factor is kept); first[r] is the first supernode of the
    subtree of r (subtrees are contiguous in postorder). Greedy: starting from the
    whole tree, the largest dropped subtree gives up its root to the kept top until
    kept + largest dropped subtree fit.
    """
    import heapq

    ns = tree.n_supernodes
    fb = tree.factor_bytes(k).astype(float)
    par = tree.parent
    sub, children, first = subtree_sums(par, fb)     # factor bytes of each subtree
    redo_root = np.full(ns, -1, dtype=np.int64)
    if not np.isfinite(budget) or fb.sum() <= budget:
        return redo_root, first
    heap = [(-sub[r], r) for r in np.flatnonzero(par < 0)]
    heapq.heapify(heap)
    kept = 0.0
    while heap and kept + (-heap[0][0]) > budget:
        _, r = heapq.heappop(heap)
        kept += fb[r]
        for c in children[r]:
            heapq.heappush(heap, (-sub[c], c))
    for _, r in heap:
        redo_root[first[r]:r + 1] = r
    return redo_root, first


class _Engine:
    """Factorisation and selected inversion of one matrix on one tree (see the module
    docstring). The triangular inverse W = L_PP^-1 is formed once (trtri) and kept in
    place of L_PP: the factor's L_UP = F_UP W^T and the inversion's X = L_UP W are then
    triangular multiplies (trmm), and (L_PP L_PP^T)^-1 = W^T W is one syrk -- the same
    flops as trsm + potri, in kernels that are several times faster on small blocks."""

    def __init__(self, tree: SupernodeTree, maps: FrontMaps, k: int, workers: int = 1):
        self.tree, self.maps, self.k, self.workers = tree, maps, k, workers
        if k not in maps.dof_cache:
            maps.dof_cache[k] = _DofMaps(maps, tree, k)
        self.dm = maps.dof_cache[k]
        self.st = tree.starts.tolist()
        self.par = tree.parent.tolist()
        self.ulen = [len(r) * k for r in tree.rows]
        self.diag_idx: dict = {}
        self.on_select: Callable[[int, np.ndarray, np.ndarray | None], None] | None = None

    def run(self, values: np.ndarray, budget: float = float("inf")) -> np.ndarray:
        """Factorise, then invert from the root down. If the factor does not fit
        `budget` bytes, the factors of the subtrees chosen by `recompute_plan` are
        dropped after the factorisation and recomputed when the inversion reaches
        their root (a subtree's fronts depend only on its own entries).

        With workers > 1 the subtrees of `parallel_plan` are factorised and inverted
        in forked processes (`crlb.subtree_processes`): only a subtree root's update
        matrix and its block of S cross a pipe. A parent adds its children's updates
        in the children's order whoever computed them, so the arithmetic, and the
        result, are those of one process."""
        ns = self.tree.n_supernodes
        self.values = values
        self.redo_root, self.first = recompute_plan(self.tree, self.k, budget)
        self.recomputed = bool(np.any(self.redo_root >= 0))
        self.factors: list = [None] * ns
        self.pending: list = [[] for _ in range(ns)]
        self.fronts: dict = {}
        self.given: dict = {}
        self.waiting = np.bincount(self.tree.parent[self.tree.parent >= 0], minlength=ns).tolist()
        self.cov = np.empty((self.st[-1], self.k, self.k))
        # Memory first: where the factor does not fit its budget (the largest surveys), two
        # processes would each hold a chain of the largest fronts and their own freed heap
        # (1,000,000 nodes: 18.8 GB in use against 11.8 GB in one process), so one process.
        groups, top = ([], None) if self.recomputed else parallel_plan(self.tree, self.k, self.workers)
        if len(groups) > 1 and fork_available():
            self.used_workers = len(groups)
            run_forked(self, groups, np.flatnonzero(np.asarray(top)).tolist())
        else:
            self.used_workers = 1
            self.factor_all(range(ns))
            self.select_all(range(ns - 1, -1, -1))
        cov = self.cov
        del self.values, self.factors, self.pending, self.fronts, self.given, self.cov
        if self.k > 1:
            lower = np.tril_indices(self.k, -1)
            cov[:, lower[1], lower[0]] = cov[:, lower[0], lower[1]]    # mirror the valid lower entries
        return cov

    def subtree_supernodes(self, roots: list) -> list:
        """The supernodes of the subtrees of `roots`, in postorder."""
        return [t for r in roots for t in range(int(self.first[r]), r + 1)]

    def node_ranges(self, roots: list) -> list:
        """(first node, end node) of each root's subtree, in the tree's order."""
        return [(self.st[int(self.first[r])], self.st[r + 1]) for r in roots]

    def factor_all(self, supernodes) -> None:
        """Factorise `supernodes` (in postorder); factors of dropped subtrees are not kept."""
        for s in supernodes:
            f = self.factor(s, self.values, self.pending)
            self.factors[s] = f if self.redo_root[s] < 0 else None

    def select_all(self, supernodes) -> None:
        """Invert `supernodes` (parents first), factorising dropped subtrees again."""
        for s in supernodes:
            if self.redo_root[s] == s:           # first visit of a dropped subtree: factorise it again
                self.refactor([s])
            W, L21 = self.factors[s]
            self.factors[s] = None
            self.select(s, W, L21)

    def refactor(self, roots: list) -> None:
        """Factorise the subtrees of `roots` again, after their parents were (a dropped
        subtree, or a lost worker's): their roots' updates are not needed again."""
        pending: list = [[] for _ in range(self.tree.n_supernodes)]
        for r in roots:
            for t in range(int(self.first[r]), r + 1):
                self.factors[t] = self.factor(t, self.values, pending, keep_update=t != r)

    def root_update(self, r: int) -> np.ndarray | None:
        """Take the update matrix subtree root r left for its parent (None if it has none)."""
        q = self.par[r]
        if q < 0:
            return None
        for i, item in enumerate(self.pending[q]):
            if item[0] == r:
                return self.pending[q].pop(i)[1]
        return None

    def root_front(self, r: int) -> np.ndarray | None:
        """S_UU of subtree root r, from its parent's front of S (None if U(r) is empty)."""
        q = self.par[r]
        if q < 0 or not self.ulen[r]:
            return None
        G = _gather(self.fronts[q], self.dm.runs[r], self.maps, r, self.k, self.ulen[r],
                    (self.st[q + 1] - self.st[q]) * self.k)
        self._read_parent(q)
        return G

    def _read_parent(self, q: int) -> None:
        """One child of q has read q's front of S; drop it after the last."""
        self.waiting[q] -= 1
        if self.waiting[q] == 0:
            self.fronts.pop(q, None)

    def factor(self, s: int, values: np.ndarray, pending: list, keep_update: bool = True) -> tuple:
        """Assemble and factorise the front of s; its update matrix goes to its parent."""
        k, maps, dm = self.k, self.maps, self.dm
        a, b = self.st[s], self.st[s + 1]
        p = (b - a) * k
        u = self.ulen[s]
        F11 = np.zeros((p, p), order="F")
        F21 = np.zeros((u, p), order="F")
        F22 = np.zeros((u, u), order="F") if u else None
        kk = k * k
        e0, e1, e2 = maps.entry_start[s] * kk, maps.entry_split[s] * kk, maps.entry_start[s + 1] * kk
        F11.reshape(-1, order="F")[dm.flat[e0:e1]] = values[e0:e1]
        if e2 > e1:
            F21.reshape(-1, order="F")[dm.flat[e1:e2]] = values[e1:e2]
        for child, C in sorted(pending[s], key=itemgetter(0)):    # children's order, whichever process
            _extend_add((F11, F21, F22), C, dm.runs[child], maps, child, k, p)
        pending[s] = None
        L11, info = lapack.dpotrf(F11, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise FactorBreakdown(s, np.arange(a, b), -1.0 if info > 0 else np.nan)
        piv = float(L11.diagonal().min()) ** 2
        if piv < PIVOT_TOL:
            raise FactorBreakdown(s, np.arange(a, b), piv)
        W, info = lapack.dtrtri(L11, lower=1, overwrite_c=1)                 # L11^-1
        if info != 0:
            raise FactorBreakdown(s, np.arange(a, b), np.nan)
        if u:
            L21 = blas.dtrmm(1.0, W, F21, side=1, lower=1, trans_a=1, overwrite_b=1)   # F21 L11^-T
            if keep_update:
                C = blas.dsyrk(-1.0, L21, beta=1.0, c=F22, trans=0, lower=1, overwrite_c=1)
                pending[self.par[s]].append((s, C))
            return W, L21
        return W, None

    def select(self, s: int, W: np.ndarray, L21: np.ndarray | None) -> None:
        """S_PP (and S_UP, S_UU for its children) of s from its parent's front of S."""
        k, maps = self.k, self.maps
        a, b = self.st[s], self.st[s + 1]
        p = (b - a) * k
        q = self.par[s]
        u = self.ulen[s]
        G = Y = None
        SPP = blas.dsyrk(1.0, W, trans=1, lower=1)                             # W^T W = A_PP^-1
        if u:
            X = blas.dtrmm(1.0, W, L21, side=1, lower=1, overwrite_b=1)        # L21 L11^-1
            del W, L21
            G = self.given.pop(s, None)                                        # from another process
            if G is None:
                G = _gather(self.fronts[q], self.dm.runs[s], maps, s, k, u, (self.st[q + 1] - self.st[q]) * k)
                self._read_parent(q)
            Y = blas.dsymm(-1.0, G, X, side=0, lower=1)                        # S_UP = -S_UU X
            SPP = blas.dgemm(-1.0, X, Y, trans_a=1, beta=1.0, c=SPP, overwrite_c=1)  # + X^T S_UU X
            del X
        if self.on_select is not None:
            self.on_select(s, SPP, Y)
        if maps.has_children[s]:
            self.fronts[s] = (SPP, Y, G)
        idx = self.diag_idx.get(p)
        if idx is None:
            t = np.arange(b - a)[:, None, None] * k
            ar = np.arange(k)
            idx = ((t + ar[None, None, :]) * p + t + ar[None, :, None]).ravel()   # (node, i, j) -> [ki+i, kj+j]
            self.diag_idx[p] = idx
        self.cov[a:b] = SPP.reshape(-1, order="F")[idx].reshape(b - a, k, k)


def single_threaded_blas():
    """Context in which BLAS and LAPACK run on one thread (threadpoolctl; a no-op
    without it). The engine's subtree processes are its parallelism: threaded
    OpenBLAS on top of them oversubscribes the cores, and on its own it is slower
    (measured on the 100,000-node L = 30 m survey, 2 cores: 16.4 s with the large
    fronts threaded against 13.8 s on one thread; its idle workers spin)."""
    controller = _controller()
    return contextlib.nullcontext() if controller is None else controller.limit(limits=1, user_api="blas")


_CONTROLLER: list = []


def _controller():
    """threadpoolctl.ThreadpoolController, created once (it scans the loaded libraries)."""
    if not _CONTROLLER:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _CONTROLLER.append(None)
        else:
            _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0]
