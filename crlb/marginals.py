"""Per-node covariance blocks of S = J^-1 (the CRLB), exactly, without a dense inverse.

J is the Fisher information of n nodes [x, y, theta] (units 1/m^2, 1/(m rad),
1/rad^2; state order of `crlb.fisher`). Its blocks S_ii (m^2, m rad, rad^2) are the
per-node CRLB. Method:

1. Split. When J has no entry coupling a position (x, y) to a heading (theta) --
   the paper's world-frame camera azimuth -- the 2n x 2n position part and the
   n x n heading part are inverted separately (S_xy is exactly the inverse of
   J_xy). A body-frame bearing couples them; then the full 3n x 3n matrix is one
   part. J is read once as 3 x 3 node blocks; a part keeps its k x k sub-blocks
   (k = 2, 1 or 3 dofs per node).
2. Check. Nodes are grouped by connected components of each part's node graph.
   A component whose information about a common translation of all its nodes
   (along x, y or theta) is zero to rounding has no absolute reference (no
   anchor, no compass): its nodes are reported with `UnboundedNodesError`.
3. Equilibrate: A = D^-1/2 J D^-1/2 with D = diag(J). The gamma^5 camera law
   makes short links ~1e5 times more informative than odometry; scaling makes
   every diagonal 1 (dimensionless) before factorising, and S = D^-1/2 A^-1 D^-1/2.
4. Order (`crlb.ordering`, on the node graph, so a node's dofs stay together).
   Nested dissection (METIS): a vertex separator of the graph is numbered last,
   the two halves recursively before it. Eliminating a half never creates fill in
   the other, so the factor's fill is confined to the separators, whose size grows
   as sqrt(N) for a survey seen from above whatever its shape: about N^1.5 flops,
   N log N memory. The elimination tree of the reordered graph is cut into
   supernodes: the separators (chains of the tree) and whole small subtrees at
   the leaves (grouped so that BLAS calls stay large). For short, thin graphs
   the band ordering (breadth-first levels, a chain of level blocks, N b^2 flops
   for a cross-section of b dofs) is cheaper, with no METIS call; the cheaper of
   the two by a flop and call-count model is used (`ordering="auto"`).
5. Factorise (`crlb.selinv`): multifrontal supernodal Cholesky A = L L^T of the
   equilibrated part, one dense front per supernode: potrf of the pivot block,
   its triangular inverse W = L_PP^-1 (trtri), L_UP = F_UP W^T (trmm), the update
   matrix F_UU - L_UP L_UP^T (syrk), extend-added into the parent's front.
6. Select. Takahashi's recurrence from the root of the tree down: with
   X = L_UP L_PP^-1 for supernode pivots P and update rows U,
       S_UP = -S_UU X,    S_PP = (L_PP L_PP^T)^-1 + X^T S_UU X,
   where S_UU is read from the parent's front of S. Only entries of S on the
   factor's pattern are formed, and only the diagonal node blocks are returned:
   exact (rounding only), for about twice the factorisation's flops. A is
   dimensionless, so S_ii of J is D_i^-1/2 (A^-1)_ii D_i^-1/2 in m^2, m rad, rad^2.
7. Memory. The factor of the largest graphs (a day-long survey of a square area)
   may not fit `max_block_bytes`; then only the factor of the tree's top is kept,
   and each subtree below is factorised again when the inversion reaches it
   (its fronts depend only on its own entries of A): at most the factorisation's
   flops once more, bounded memory. Only if even the largest front would not fit
   is a sparse LU (SuperLU) used instead, with a warning giving the estimated
   time and memory before it starts.

A Cholesky breakdown (the equilibrated matrix is not numerically positive
definite, e.g. a bearing-only cluster with a free direction) raises
`SingularInformationError` naming the nodes of the failing supernode.
Parallelism: on large graphs independent subtrees of the tree (proportional
mapping, `crlb.selinv.parallel_plan`) are factorised and inverted in forked
processes (`crlb.subtree_processes`),
BLAS on one thread each (threadpoolctl); the result does not depend on the
number of processes. Where the factor does not fit `max_block_bytes` it runs in
one process: memory binds there. Large dense blocks are allocated without huge-page
compaction or per-block mmap (`crlb.allocation`).
"""
from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from . import ordering as ordering_
from .allocation import dense_work_allocation
from .metis_process import PendingOrder
from .node_blocks import NodePattern, diagonal_scale, mirror_blocks, node_blocks, permuted_pattern
from .selinv import (
    PIVOT_TOL,  # noqa: F401  (re-exported: it was defined here)
    FactorBreakdown,
    diagonal_inverse_entries,
    front_maps,
    single_threaded_blas,
)

EPS = np.finfo(float).eps
MIN_BLOCK_DOFS = 48                 # smallest supernode (dofs) the orderings aim for: below, call overhead dominates
MAX_BLOCK_BYTES = 6 * 2 ** 30       # memory for stored dense factor blocks, bytes (more: subtrees recomputed)
RELEASE_FROM_NNZ = 2_000_000        # from this many entries of J, free heap pages go back to the system after
CHECK_BLOCKS = 1 << 18              # node blocks compared with their mirrors at a time (18 MB each)


class UnboundedNodesError(ValueError):
    """Some nodes are not tied to the anchor: their covariance is unbounded."""

    def __init__(self, nodes: np.ndarray):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        shown = ", ".join(map(str, self.nodes[:20])) + (" ..." if len(self.nodes) > 20 else "")
        super().__init__(f"{len(self.nodes)} node(s) have no constraint tying them to node 0 "
                         f"(unbounded uncertainty): {shown}")

    def __reduce__(self):          # picklable (sent back by a forked process, dask workers)
        return type(self), (self.nodes,)


class SingularInformationError(ValueError):
    """The Fisher information is not (numerically) positive definite.

    Raised when the Cholesky factorisation of the equilibrated information breaks
    down although every node is connected to an absolute reference: some
    direction (for example the range along a lone bearing link) is not observed.
    `nodes` are the nodes of the supernode where it broke down.
    """

    def __init__(self, nodes: np.ndarray, pivot: float):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        self.pivot = float(pivot)
        shown = ", ".join(map(str, self.nodes[:20])) + (" ..." if len(self.nodes) > 20 else "")
        why = ("Cholesky breakdown" if not self.pivot > 0
               else f"Cholesky pivot {self.pivot:.3g} after equilibration")
        super().__init__(
            f"the Fisher information is not positive definite ({why}): some direction of the "
            f"pose graph is unobserved near node(s) {shown}; add measurements there or drop "
            f"those nodes")

    def __reduce__(self):          # picklable (sent back by a forked process, dask workers)
        return type(self), (self.nodes, self.pivot)


def dense_node_covariances(J: sp.spmatrix) -> np.ndarray:
    """Reference: (n, 3, 3) diagonal blocks of a dense inverse. Small graphs only."""
    S = np.linalg.inv(J.toarray())
    n = S.shape[0] // 3
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    return S[idx[:, :, None], idx[:, None, :]]


def node_covariances(J: sp.spmatrix, *, max_block_bytes: int = MAX_BLOCK_BYTES,
                     headings: bool = True, ordering: str = "auto", workers: int | None = None,
                     stats: dict | None = None) -> np.ndarray:
    """(n, 3, 3) diagonal blocks of J^-1: per-node covariance of [x, y, theta].

    Units m^2, m*rad, rad^2 (the state order of `crlb.fisher`). Exact up to
    rounding; see the module docstring for the method.

    headings=False skips the heading part when it decouples from the positions
    (world-frame camera model): the theta row and column are then NaN. The xy
    metrics need only the position block, and this saves time (design sweeps).
    When the parts are coupled everything is computed anyway.

    max_block_bytes : memory for the stored dense factor blocks (bytes); above it
        subtrees are factorised again during the inversion (see the module docstring).
    ordering : "auto" (the cheaper of the two by a cost model), "dissection"
        (METIS nested dissection) or "levels" (band).
    workers : processes for independent subtrees of large graphs (default: the CPUs
        this process may use); the result is the same, bit for bit, for any value.
    stats : if a dict, filled with what was done (ordering, supernodes, largest
        front in dofs, GFlop, stored factor GB, recomputed subtrees, processes used)
        for benchmarks.

    Raises
    ------
    UnboundedNodesError : nodes of a component with no absolute reference.
    SingularInformationError : J not positive definite (after equilibration).
    ValueError : J not square 3n x 3n, not finite, or not symmetric; bad `ordering`.
    """
    _check_options(ordering, workers)
    # The check allocates too: inside the context, where numpy's large arrays do not ask for
    # huge pages (their compaction stalled the check for 1-2 s on the 100,000-node surveys).
    with dense_work_allocation(release=(J.nnz if sp.issparse(J) else np.size(J)) > RELEASE_FROM_NNZ):
        J = _checked_csc(J)
        # handed over in a list, so that no frame but the callee's holds the blocks (it drops
        # them once split into parts: 290 MB of the 100,000-node L = 100 m survey's peak)
        handed = list(node_blocks(J))
        del J
        return _block_covariances(handed, True, max_block_bytes, headings, ordering,
                                  usable_cpus() if workers is None else workers, stats)


def node_block_covariances(pattern: NodePattern, values: np.ndarray, *, max_block_bytes: int = MAX_BLOCK_BYTES,
                           headings: bool = True, ordering: str = "auto", workers: int | None = None,
                           stats: dict | None = None, check_symmetry: bool = True) -> np.ndarray:
    """`node_covariances` of J given as 3 x 3 node blocks (`crlb.fisher.fisher_blocks`):
    `pattern` (CSR over the n nodes, both triangles, sorted) and values (nb, 3, 3),
    block b = J[pattern.row[b], pattern.indices[b]]. Same options, result and errors;
    `values` is not modified.

    It skips J's sparse form: the design sweep's cells spend 2 ms of their 20 there.
    Raises ValueError if the blocks are not finite or J not symmetric (a block
    without its mirror, or one that differs from its mirror's transpose).

    check_symmetry=False skips the symmetry checks (the pattern sorted, every block's
    mirror present and equal to its transpose) for blocks that are symmetric by
    construction, as `fisher_blocks` makes them; like scipy's check_finite, blocks that
    are not give wrong results, not an error. Non-finite values are refused either way.
    On 1,060-node design cells they take 0.7-4.1 ms of 9-26 ms (plan G: 1.7 of 15.1 ms).
    """
    return _listed_covariances([pattern, np.asarray(values, dtype=float)], False, max_block_bytes, headings,
                               ordering, workers, stats, check_symmetry)


def handed_block_covariances(blocks: list, *, max_block_bytes: int = MAX_BLOCK_BYTES, headings: bool = True,
                             ordering: str = "auto", workers: int | None = None,
                             stats: dict | None = None, check_symmetry: bool = True) -> np.ndarray:
    """`node_block_covariances` of blocks handed over as a list [pattern, values], which it
    empties: the values are then the callee's, changed in place and released as soon as they
    are split into the position and heading parts, instead of being held through the
    factorisation (`crlb.evaluate`: 174 MB less at the peak of a 100,000-node survey with
    1.2 million links, 837 -> 662 MB). Same options, result and errors; a list whose values
    are refused is emptied all the same."""
    if not isinstance(blocks, list) or len(blocks) != 2:
        raise ValueError("blocks must be a list [pattern, values]")
    try:
        blocks[1] = np.asarray(blocks[1], dtype=float)
        return _listed_covariances(blocks, True, max_block_bytes, headings, ordering, workers, stats,
                                   check_symmetry)
    finally:
        blocks.clear()


def _listed_covariances(blocks: list, owned: bool, max_block_bytes: int, headings: bool, ordering: str,
                        workers: int | None, stats: dict | None, check_symmetry: bool) -> np.ndarray:
    """The method on blocks [pattern, values], checked (the shape here, the rest beside the
    ordering: `_block_covariances`); `owned`: the values may be changed in place, and the
    list is emptied as they are read."""
    _check_options(ordering, workers)
    _check_shape(*blocks)
    with dense_work_allocation(release=blocks[1].size > RELEASE_FROM_NNZ):   # the check allocates too
        return _block_covariances(blocks, owned, max_block_bytes, headings, ordering,
                                  usable_cpus() if workers is None else workers, stats,
                                  check="all" if check_symmetry else "finite")


def _check_options(ordering: str, workers: int | None) -> None:
    if ordering not in ("auto", "dissection", "levels"):
        raise ValueError(f"ordering must be 'auto', 'dissection' or 'levels', got {ordering!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")


def _check_shape(pat: NodePattern, values: np.ndarray) -> None:
    """(nb, 3, 3) values for the pattern's nb blocks."""
    nb = len(pat.indices)
    if values.shape != (nb, 3, 3):
        raise ValueError(f"values must be ({nb}, 3, 3) for this pattern, got {values.shape}")


def _check_blocks(pat: NodePattern, values: np.ndarray, symmetry: bool = True) -> None:
    """Node blocks (of the checked shape) of a finite symmetric J: every block has its
    mirror, and is its mirror's transpose up to rounding (1e-10 of sqrt(J_aa J_bb), the
    bound on |J_ab|). symmetry=False: only that they are finite."""
    nb = len(pat.indices)
    if not np.all(np.isfinite(values)):
        raise ValueError("J holds non-finite entries")
    if not symmetry:
        return
    if np.any((np.diff(pat.indices) <= 0) & (pat.row[1:] == pat.row[:-1])):
        raise ValueError("the block pattern must be sorted by row, then column, without repeats")
    mirror = mirror_blocks(pat.indptr, pat.indices, pat.n)
    if mirror is None:
        raise ValueError("J is not symmetric: a block has no mirror block")
    # Rounding of the sums, on the scale of the blocks: sqrt(J_aa J_bb) bounds |J_ab| for a
    # positive semidefinite J; per block, the largest diagonal entry of its row and column node.
    has = pat.diag >= 0
    d = np.zeros((pat.n, 3))
    d[has] = np.abs(values[pat.diag[has]][:, [0, 1, 2], [0, 1, 2]])
    root = np.sqrt(d.max(axis=1))
    for a in range(0, nb, CHECK_BLOCKS):                  # bounded temporaries on day-long surveys
        b = min(a + CHECK_BLOCKS, nb)
        mirrored = np.swapaxes(values[mirror[a:b]], 1, 2)
        if np.array_equal(values[a:b], mirrored):         # exactly (as `crlb.fisher.fisher_blocks` makes them)
            continue
        tol = 1e-10 * root[pat.row[a:b]] * root[pat.indices[a:b]] + np.finfo(float).tiny
        if np.any(np.abs(values[a:b] - mirrored) > tol[:, None, None]):
            raise ValueError("J is not symmetric")


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    import os

    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _block_covariances(handed: list, owned: bool, max_block_bytes: int, headings: bool, ordering: str,
                       workers: int, stats: dict | None, check: str | None = None) -> np.ndarray:
    """The method on J's node blocks, handed as [pattern, values] of the checked shape
    (`owned`: the values may be changed in place; `check`: "all" or "finite", what
    `_check_blocks` checks of them; None: nothing)."""
    pat, values = handed
    handed.clear()
    n = pat.n
    coupled = _coupled(values)
    k_main = 3 if coupled else 2
    # The ordering first: METIS, where it runs, overlaps the checks and the split below (on
    # the 100,000-node L = 100 m survey's blocks: 0.6 s of checks, 0.65 s of split and
    # unbounded-node test, beside 1.5 s of METIS). Blocks that fail a check stop it unused.
    choice = _TreeChoice(pat.graph, k_main, ordering) if n else None
    try:
        if check is not None:
            _check_blocks(pat, values, symmetry=check == "all")
        if coupled:
            # positions and headings coupled (body frame)
            parts: list[tuple[tuple[int, ...], np.ndarray]] = [((0, 1, 2), values if owned else values.copy())]
        else:
            parts = [((0, 1), _sub_blocks(values, (0, 1)))]
            if headings:
                parts.append(((2,), _sub_blocks(values, (2,))))
        del values
        bad = np.unique(np.concatenate([_unbounded_nodes(pat, vals) for _, vals in parts]))
        if len(bad):
            raise UnboundedNodesError(bad)
        out = np.zeros((n, 3, 3)) if len(parts) > 1 or coupled else np.full((n, 3, 3), np.nan)
        if choice is None:
            return out
        tree = choice.tree()
    finally:
        if choice is not None:
            choice.close()
    pattern_new, block_of = permuted_pattern(pat, tree.order)
    maps = front_maps(tree, pattern_new[0], pattern_new[1])
    entry_block = block_of[maps.entry_block]          # original block of every front entry
    del block_of, pattern_new
    need = _memory_plan(tree, k_main)
    if stats is not None:
        p, u = tree.sizes(k_main)
        stats.update(ordering=tree.method, supernodes=tree.n_supernodes, largest_front=int(np.max(p + u)),
                     gflops=sum(sum(tree.flops(len(c))) for c, _ in parts) / 1e9,
                     factor_gb=min(need["factor"], max_block_bytes) / 1e9, recomputed=False)
    while parts:
        comps, vals = parts.pop(0)                    # drop each part once it is solved
        k = len(comps)
        scale = diagonal_scale(pat, vals)
        if need["minimum"] > max_block_bytes:
            _equilibrate(pat, vals, scale)
            cov = _fallback(pat, vals, tree, need, max_block_bytes)
        else:
            # equilibrated values of the front entries only (about half the blocks)
            r, c = pat.row[entry_block], pat.indices[entry_block]
            V = vals[entry_block]
            del vals
            V *= scale[r][:, :, None]
            V *= scale[c][:, None, :]
            del r, c
            with single_threaded_blas():
                try:
                    cov_new = diagonal_inverse_entries(V.reshape(-1), k, tree, maps, workers,
                                                       budget=max_block_bytes, stats=stats)
                except FactorBreakdown as exc:
                    raise SingularInformationError(np.sort(tree.order[exc.nodes]), exc.pivot) from None
            del V
            cov = np.empty_like(cov_new)
            cov[tree.order] = cov_new
            del cov_new
        cov *= scale[:, :, None] * scale[:, None, :]
        idx = np.asarray(comps)
        out[:, idx[:, None], idx[None, :]] = cov
        del cov
    return out


def _coupled(values: np.ndarray) -> bool:
    """Whether the xy and theta dofs of the (nb, 3, 3) blocks couple (body frame)."""
    flat = values.reshape(len(values), 9)
    return any(flat[:, e].any() for e in (2, 5, 6, 7))    # column by column: 3x faster than the strided block


def _sub_blocks(values: np.ndarray, comps: tuple[int, ...]) -> np.ndarray:
    """The (nb, k, k) blocks of the dofs `comps`, contiguous (copied entry by entry: faster
    than a strided copy of the (nb, k, k) view)."""
    k = len(comps)
    flat = values.reshape(len(values), 9)
    out = np.empty((len(values), k * k))
    for d, (a, b) in enumerate((a, b) for a in comps for b in comps):
        out[:, d] = flat[:, 3 * a + b]
    return out.reshape(-1, k, k)


def memory_estimate(J: sp.spmatrix, *, headings: bool = True, ordering: str = "auto",
                    max_block_bytes: int = MAX_BLOCK_BYTES) -> int:
    """Estimated peak memory of `node_covariances(J, ...)`, bytes: J, its node blocks,
    the stored factor (at most max_block_bytes), the largest fronts and the output.
    Runs the ordering (one METIS call at most), not the factorisation."""
    J = _checked_csc(J)
    n = J.shape[0] // 3
    pat, values = node_blocks(J)
    coupled = _coupled(values)
    k = 3 if coupled else 2
    if n == 0:
        return int(J.data.nbytes)
    tree = _choose_tree(pat.graph, k, ordering)
    need = _memory_plan(tree, k)
    j_bytes = J.data.nbytes + J.indices.nbytes + J.indptr.nbytes
    block_bytes = values.nbytes * (1 + k * k / 9) + 3 * pat.indices.nbytes
    engine = min(need["factor"], max_block_bytes) + need["minimum"]
    return int(j_bytes + block_bytes + engine + 2 * n * 9 * 8)


# ------------------------------------------------------------------ reading J
def _checked_csc(J: sp.spmatrix) -> sp.csc_matrix:
    """J as canonical CSC (float, no explicit zeros) after checking shape, finiteness
    and symmetry. Symmetry is checked with two random probes, J x == J^T x, which
    costs two sparse products and no copy of J."""
    if not sp.issparse(J):
        J = sp.csc_matrix(np.asarray(J, dtype=float))
    if J.ndim != 2 or J.shape[0] != J.shape[1] or J.shape[0] % 3:
        raise ValueError(f"J must be square with 3n rows, got shape {J.shape}")
    J = sp.csc_matrix(J, dtype=float)
    if not J.has_canonical_format or not np.all(J.data):
        J = J.copy()
        J.sum_duplicates()
        J.eliminate_zeros()
    if not np.all(np.isfinite(J.data)):
        raise ValueError("J holds non-finite entries")
    x = np.random.default_rng(0).standard_normal((J.shape[0], 2))
    absJ = sp.csc_matrix((np.abs(J.data), J.indices, J.indptr), shape=J.shape)
    tol = 1e-10 * (absJ @ np.abs(x)) + np.finfo(float).tiny
    del absJ
    if np.any(np.abs(J @ x - J.T @ x) > tol):
        raise ValueError("J is not symmetric")
    return J


def _unbounded_nodes(pat: NodePattern, vals: np.ndarray) -> np.ndarray:
    """Nodes of components with zero information about a common translation.

    For a component C and a dof kind a (x, y or theta), t^T J t with t = 1 on the
    a-dofs of C sums all information that does not cancel under a common shift:
    relative measurements contribute exactly zero up to rounding, an anchor or a
    compass its full weight. The sum is checked against its rounding level twice:
    over the whole component, and row by row (a row's sum is the absolute
    information on that node; its rounding level is that of the row alone, so one
    very informative link elsewhere in the component cannot hide an anchor). A node
    with no information at all on some dof is unbounded too.
    """
    n = pat.n
    k = vals.shape[1]
    row = pat.row
    live = np.abs(vals.reshape(len(vals), -1)) @ np.ones(k * k) > 0     # any entry not zero (a gemv: 5x faster)
    off = row != pat.indices
    if np.all(live[off]):
        ncomp, label = pat.components()
    else:                                # this part lacks some links (e.g. headings without images)
        keep = off & live
        g = sp.csr_matrix((np.ones(int(keep.sum())), (row[keep], pat.indices[keep])), shape=(n, n))
        ncomp, label = csgraph.connected_components(g, directed=False)
    ar = np.arange(k)
    diag_kk = vals[:, ar, ar]                                           # (nb, k): A[(i,a), (j,a)]
    nterms = np.diff(pat.indptr).astype(float)
    row_tol = EPS * np.maximum(256.0, 8.0 * nterms)
    bad_comp = np.zeros(ncomp, dtype=bool)
    for a in range(k):
        rowsum = np.bincount(row, weights=diag_kk[:, a], minlength=n)
        rowabs = np.bincount(row, weights=np.abs(diag_kk[:, a]), minlength=n)
        q = np.bincount(label, weights=rowsum, minlength=ncomp)
        scale = np.bincount(label, weights=rowabs, minlength=ncomp)
        per_row = np.bincount(label, weights=rowsum > row_tol * rowabs, minlength=ncomp) > 0
        bad_comp |= ~((q > 256 * EPS * scale) | per_row)
    bad = bad_comp[label]
    has = pat.diag >= 0
    d = np.zeros((n, k))
    d[has] = diag_kk[pat.diag[has]]
    bad |= np.any(d <= 0, axis=1)
    return np.flatnonzero(bad)


def _equilibrate(pat: NodePattern, vals: np.ndarray, s: np.ndarray) -> None:
    """Scale all blocks in place by s (rows) and s (columns)."""
    vals *= s[pat.row][:, :, None]
    vals *= s[pat.indices][:, None, :]


# ------------------------------------------------------------------ ordering
# Cost model of the engine on this kind of machine (measured, see benchmarks/
# bench_marginals.py): dense flop rate of the fronts, fixed cost per supernode
# (its Python bookkeeping and LAPACK calls), and the METIS + symbolic analysis
# cost per graph edge. Used only to choose between the two orderings.
FLOP_RATE = 2.5e10
SUPERNODE_SECONDS = 1.5e-4
DISSECTION_SECONDS_PER_EDGE = 6e-7
BAND_ALWAYS_SECONDS = 0.25


def _level_estimate(levels: tuple[np.ndarray, np.ndarray], k: int, min_nodes: int) -> float:
    """Estimated seconds of the band ordering, from the breadth-first level sizes only
    (each level block's update rows bounded by the next block)."""
    label, level = levels
    n = len(label)
    key = label * (n + 1) + level
    sizes = np.bincount(np.unique(key, return_inverse=True)[1]).astype(float)
    # merge small levels the way level_tree does (roughly: blocks of >= min_nodes)
    merged = []
    acc = 0.0
    for s in sizes.tolist():
        acc += s
        if acc >= min_nodes:
            merged.append(acc)
            acc = 0.0
    if acc:
        merged.append(acc)
    p = np.asarray(merged) * k
    u = np.r_[p[1:], 0.0]
    flops = np.sum(p ** 3 + 4 * p * p * u + 3 * u * u * p)
    return float(flops / FLOP_RATE + len(p) * SUPERNODE_SECONDS)


def _tree_estimate(tree: ordering_.SupernodeTree, k: int) -> float:
    fact, inv = tree.flops(k)
    return float((fact + inv) / FLOP_RATE + tree.n_supernodes * SUPERNODE_SECONDS)


def _choose_tree(graph: sp.csr_matrix, k: int, ordering: str) -> ordering_.SupernodeTree:
    choice = _TreeChoice(graph, k, ordering)
    try:
        return choice.tree()
    finally:
        choice.close()


class _TreeChoice:
    """The supernode tree for `ordering`, begun early: where the dissection may be needed,
    METIS starts in a forked process (`crlb.metis_process`) and the caller goes on with
    its checks until it asks for `tree()`. "auto" takes the band where its estimate wins
    outright, else the cheaper of the two by the cost model."""

    def __init__(self, graph: sp.csr_matrix, k: int, ordering: str):
        self.graph, self.k, self.ordering = graph, k, ordering
        self.min_nodes = max(1, -(-MIN_BLOCK_DOFS // k))
        self.levels: tuple[np.ndarray, np.ndarray] | None = None
        self.metis: PendingOrder | None = None
        self.t_levels = float("inf")
        if ordering == "levels":
            return
        # METIS first (in another process where the graph is large; for a small graph it runs
        # here when the tree is asked for), then the breadth-first levels beside it: the band
        # estimate needs them, and the dissection tree reuses them. METIS is stopped if the
        # band wins outright.
        self.metis = PendingOrder(graph)
        self.levels = ordering_.bfs_levels(graph)
        if ordering == "auto":
            self.t_levels = _level_estimate(self.levels, k, self.min_nodes)
            t_metis = DISSECTION_SECONDS_PER_EDGE * graph.nnz
            # Below BAND_ALWAYS_SECONDS the band wins outright: building the dissection tree
            # alone (METIS, the symbolic analysis, a Python step per supernode) costs about as
            # much as the band's whole run on design-sweep plans (1060 nodes: 27 ms against 14).
            if not self.t_levels > max(t_metis, BAND_ALWAYS_SECONDS):
                self.metis.close()
                self.metis = None

    def tree(self) -> ordering_.SupernodeTree:
        if self.metis is None:
            return ordering_.level_tree(self.graph, self.min_nodes, self.levels)
        nd = ordering_.dissection_tree(self.graph, self.min_nodes, self.k, order=self.metis.result(),
                                       levels=self.levels)
        if self.ordering == "dissection" or _tree_estimate(nd, self.k) <= self.t_levels:
            return nd
        return ordering_.level_tree(self.graph, self.min_nodes, self.levels)

    def close(self) -> None:
        if self.metis is not None:
            self.metis.close()


# ------------------------------------------------------------------ memory
def _memory_plan(tree: ordering_.SupernodeTree, k: int) -> dict:
    """Bytes of the stored factor and of the smallest working set (the largest front
    with its update matrix, plus the fronts of S on the path above it)."""
    p, u = tree.sizes(k)
    f = (p + u).astype(float)
    factor = float(np.sum(8.0 * (p * p + p * u)))
    return {"factor": factor, "minimum": float(8.0 * 3 * np.max(f * f)) if len(f) else 0.0}


def _fallback(pat: NodePattern, vals: np.ndarray, tree: ordering_.SupernodeTree, need: dict,
              budget: float) -> np.ndarray:
    """Sparse LU (SuperLU) column solves, with a warning giving its estimated cost."""
    n, k = pat.n, vals.shape[1]
    # SuperLU with COLAMD fills at least as much as the nested-dissection factor; each of
    # the n k unit solves reads the whole factor: ~4 nnz(L) flops at ~1 GFlop/s.
    nnz_l = need["factor"] / 8
    est_s = 4.0 * nnz_l * n * k / 1e9
    warnings.warn(
        f"node_covariances: the dense fronts need {need['minimum'] / 2 ** 30:.2f} GiB, more than "
        f"max_block_bytes = {budget / 2 ** 30:.2f} GiB: using sparse LU column solves instead, "
        f"exact but much slower (estimated {est_s:.3g} s and at least {need['factor'] / 2 ** 30:.2f} GiB "
        f"for the LU factors)", RuntimeWarning, stacklevel=3)
    r = (pat.row[:, None, None] * k + np.arange(k)[None, :, None]).repeat(k, axis=2)
    c = (pat.indices[:, None, None] * k + np.arange(k)[None, None, :]).repeat(k, axis=1)
    A = sp.csc_matrix((vals.ravel(), (r.ravel(), c.ravel())), shape=(n * k, n * k))
    return _lu_covariances(A, k)


def _lu_covariances(A: sp.csc_matrix, k: int, batch: int = 512) -> np.ndarray:
    """Sparse LU (SuperLU, COLAMD ordering) solves for unit block columns in batches."""
    m = A.shape[0]
    try:
        lu = spla.splu(sp.csc_matrix(A), permc_spec="COLAMD")
    except RuntimeError as exc:            # "Factor is exactly singular"
        raise SingularInformationError(np.arange(m // k), 0.0) from exc
    n = m // k
    cov = np.empty((n, k, k))
    nodes_per_batch = max(1, batch // k)
    for j0 in range(0, n, nodes_per_batch):
        j1 = min(n, j0 + nodes_per_batch)
        cols = np.arange(j0 * k, j1 * k)
        E = np.zeros((m, len(cols)))
        E[cols, np.arange(len(cols))] = 1.0
        X = lu.solve(E)[cols]                          # (len, len): rows/cols of these nodes
        t = np.arange(j1 - j0)
        cov[j0:j1] = X.reshape(j1 - j0, k, j1 - j0, k)[t, :, t, :]
    if not np.all(np.isfinite(cov)) or np.any(np.diagonal(cov, axis1=1, axis2=2) <= 0):
        raise SingularInformationError(np.arange(n), 0.0)
    return cov
