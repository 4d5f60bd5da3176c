"""Per-node covariance blocks of S = J^-1 (the CRLB), exactly, without a dense inverse.

Method (docs/model.md, "Numerics"):

1. Split. When J has no entry coupling a position (x, y) to a heading (theta) --
   the paper's world-frame camera azimuth -- the 2n x 2n position block and the
   n x n heading block are inverted separately (S_xy is exactly the inverse of
   J_xy). A body-frame bearing couples them; then the full 3n x 3n matrix is used.
2. Check. Nodes are grouped by connected components of the information graph.
   A component whose information about a common translation of all its nodes
   (along x, y or theta) is zero to rounding has no absolute reference (no
   anchor, no compass): its nodes are reported with `UnboundedNodesError`.
3. Equilibrate: A = D^-1/2 J D^-1/2 with D = diag(J). The gamma^5 camera law
   makes short links ~1e5 times more informative than odometry; scaling brings
   every diagonal to 1 before factorising.
4. Order. Breadth-first levels of the node graph from a pseudo-peripheral node
   (scipy.sparse.csgraph): an edge only joins nodes of the same or adjacent
   levels, so consecutive levels make A block tridiagonal, with dense blocks
   about one graph bandwidth wide (the cross-section of the survey). A node's
   dofs always stay in one block. Works for any graph (loops, crossings,
   several components).
5. Factorise and select. Block Cholesky forward (potrf; the Schur update of the
   next block through trsm + syrk with the factor, which keeps it backward
   stable), storing only Dinv_k, the inverse of the k-th Schur complement
   (potri). Then the Takahashi recurrence backward:
       S_kk = Dinv_k + W_k^T S_{k+1,k+1} W_k,   W_k = B_k Dinv_k,
   with B_k the sparse coupling A_{k+1,k}. This yields the diagonal blocks of
   A^-1 exactly (no approximation; rounding only) in O(N b^2) time and O(N b)
   memory for bandwidth b. BLAS runs single-threaded inside (threadpoolctl):
   on a shared 2-core machine threaded OpenBLAS on these block sizes was
   several times slower.
6. Fall back. If the band is so wide that the dense blocks would not fit
   `max_block_bytes`, a sparse LU (SuperLU, COLAMD ordering) solves for the unit
   block columns in batches: exact, memory bounded, slower.

A Cholesky breakdown (the equilibrated matrix is not numerically positive
definite, e.g. a bearing-only cluster with a free direction) raises
`SingularInformationError` naming the nodes of the failing block.
"""
from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.linalg.blas as blas
import scipy.linalg.lapack as lapack
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

EPS = np.finfo(float).eps
# Smallest Cholesky pivot (relative to the equilibrated diagonal, which is 1) accepted as
# positive definite. Measured: plan G 2e-5, plan I 8e-4, a cond-2e13 graph 8e-11; an
# unobserved direction breaks down outright or leaves a pivot at rounding level (~1e-16).
PIVOT_TOL = 1e-13
MIN_BLOCK_DOFS = 48                 # below this, per-block Python/LAPACK call overhead dominates
MAX_BLOCK_BYTES = 3 * 2 ** 30       # storage of the dense blocks before falling back to sparse LU
THREADED_BLOCK = 10 ** 9            # blocks smaller than this run BLAS single-threaded (all)


class UnboundedNodesError(ValueError):
    """Some nodes are not tied to the anchor: their covariance is unbounded."""

    def __init__(self, nodes: np.ndarray):
        self.nodes = np.asarray(nodes, dtype=np.int64)
        shown = ", ".join(map(str, self.nodes[:20])) + (" ..." if len(self.nodes) > 20 else "")
        super().__init__(f"{len(self.nodes)} node(s) have no constraint tying them to node 0 "
                         f"(unbounded uncertainty): {shown}")


class SingularInformationError(ValueError):
    """The Fisher information is not (numerically) positive definite.

    Raised when the Cholesky factorisation of the equilibrated information breaks
    down although every node is connected to an absolute reference: some
    direction (for example the range along a lone bearing link) is not observed.
    `nodes` are the nodes of the block where it broke down.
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


def dense_node_covariances(J: sp.spmatrix) -> np.ndarray:
    """Reference: (n, 3, 3) diagonal blocks of a dense inverse. Small graphs only."""
    S = np.linalg.inv(J.toarray())
    n = S.shape[0] // 3
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    return S[idx[:, :, None], idx[:, None, :]]


def node_covariances(J: sp.spmatrix, *, max_block_bytes: int = MAX_BLOCK_BYTES,
                     headings: bool = True) -> np.ndarray:
    """(n, 3, 3) diagonal blocks of J^-1: per-node covariance of [x, y, theta].

    Units m^2, m*rad, rad^2 (the state order of `crlb.fisher`). Exact up to
    rounding; see the module docstring for the method.

    headings=False skips the heading part when it decouples from the positions
    (world-frame camera model): the theta row and column are then NaN. The xy
    metrics need only the position block, and this saves about 40% of the time
    (design sweeps). When the parts are coupled everything is computed anyway.

    Raises
    ------
    UnboundedNodesError : nodes of a component with no absolute reference.
    SingularInformationError : J not positive definite (after equilibration).
    ValueError : J not square 3n x 3n, not finite, or not symmetric.
    """
    J = _checked_csc(J)
    n = J.shape[0] // 3
    col_kind = np.repeat(np.arange(3 * n, dtype=np.int32) % 3 == 2, np.diff(J.indptr))
    coupled = bool(np.any((J.indices % 3 == 2) != col_kind))
    del col_kind
    if coupled:
        # positions and headings coupled (body frame)
        parts: list[tuple[tuple[int, ...], sp.csc_matrix]] = [((0, 1, 2), J)]
    else:
        # Exact split (world-frame azimuth): one symmetric permutation puts all xy dofs
        # (node-major) before all theta dofs; each part is then a slice of columns.
        dof = np.arange(3 * n).reshape(n, 3)
        Jk = _sym_permute(J, np.r_[dof[:, :2].ravel(), dof[:, 2]])
        parts = [((0, 1), _column_slice(Jk, 0, 2 * n)), ((2,), _column_slice(Jk, 2 * n, 3 * n))]
        if not headings:
            parts = parts[:1]
        del Jk
    # One canonical node graph per part, shared by the unbounded check and the ordering
    # (csgraph would otherwise re-sort the duplicate entries on every call).
    graphs = [_node_graph(A, len(c)) for c, A in parts]
    bad = np.unique(np.concatenate([_unbounded_nodes(A, len(c), g)
                                    for (c, A), g in zip(parts, graphs)]))
    if len(bad):
        raise UnboundedNodesError(bad)
    out = np.zeros((n, 3, 3)) if len(parts) > 1 or coupled else np.full((n, 3, 3), np.nan)
    while parts:
        comps, A = parts.pop(0)                   # drop each part once it is solved
        blocks = _part_covariances(A, len(comps), max_block_bytes, graphs.pop(0))
        del A
        idx = np.asarray(comps)
        out[:, idx[:, None], idx[None, :]] = blocks
    return out


def _column_slice(A: sp.csc_matrix, c0: int, c1: int) -> sp.csc_matrix:
    """Square diagonal block A[c0:c1, c0:c1] of a CSC matrix whose columns c0:c1 hold
    rows c0:c1 only (true after the xy / theta split). No copy of the entries."""
    p0, p1 = A.indptr[c0], A.indptr[c1]
    return sp.csc_matrix((A.data[p0:p1], A.indices[p0:p1] - c0, A.indptr[c0:c1 + 1] - p0),
                         shape=(c1 - c0, c1 - c0))


def _checked_csc(J: sp.spmatrix) -> sp.csc_matrix:
    """J as canonical CSC (float, no explicit zeros) after checking shape, finiteness
    and symmetry. Symmetry is checked with two random probes, J x == J^T x, which
    costs two sparse products and no copy."""
    if not sp.issparse(J):
        J = sp.csc_matrix(np.asarray(J, dtype=float))
    if J.ndim != 2 or J.shape[0] != J.shape[1] or J.shape[0] % 3:
        raise ValueError(f"J must be square with 3n rows, got shape {J.shape}")
    J = sp.csc_matrix(J, dtype=float)
    if not J.has_canonical_format or np.any(J.data == 0):
        J = J.copy()
        J.sum_duplicates()
        J.eliminate_zeros()
    if not np.all(np.isfinite(J.data)):
        raise ValueError("J holds non-finite entries")
    x = np.random.default_rng(0).standard_normal((J.shape[0], 2))
    absJ = sp.csc_matrix((np.abs(J.data), J.indices, J.indptr), shape=J.shape)
    tol = 1e-10 * (absJ @ np.abs(x)) + np.finfo(float).tiny
    if np.any(np.abs(J @ x - J.T @ x) > tol):
        raise ValueError("J is not symmetric")
    return J


def _node_graph(A: sp.csc_matrix, k: int) -> sp.csr_matrix:
    """Node adjacency of a part: canonical float64 CSR (the form csgraph works on, so
    its routines do not convert or re-sort it on every call); self loops left in."""
    n = A.shape[0] // k
    g = sp.csr_matrix((np.ones(len(A.indices)), A.indices // k, np.ascontiguousarray(A.indptr[::k])),
                      shape=(n, n))
    g.sum_duplicates()
    return g


def _unbounded_nodes(A: sp.csc_matrix, k: int, graph: sp.csr_matrix) -> np.ndarray:
    """Nodes of components with zero information about a common translation.

    For a component C and a dof kind a (x, y or theta), t^T J t with t = 1 on the
    a-dofs of C sums all information that does not cancel under a common shift:
    relative measurements contribute exactly zero (up to rounding), an anchor or a
    compass contributes its full weight. A node with no information at all on some
    dof is unbounded too.
    """
    m = A.shape[0]
    n = m // k
    ncomp, label = csgraph.connected_components(graph, directed=False)
    T = np.zeros((m, k))
    T[np.arange(m), np.arange(m) % k] = 1.0        # T[:, a] = indicator of dof kind a
    absA = sp.csc_matrix((np.abs(A.data), A.indices, A.indptr), shape=A.shape)
    # Entries never join components, so summing (A T)[p, a] over the a-dofs p of a
    # component gives t^T A t for that component.
    key = label[np.arange(m) // k] * k + np.arange(m) % k
    pick = (A @ T)[np.arange(m), np.arange(m) % k]
    q = np.bincount(key, weights=pick, minlength=ncomp * k)
    scale = np.bincount(key, weights=(absA @ T)[np.arange(m), np.arange(m) % k],
                        minlength=ncomp * k)
    bad_comp = np.any((q <= 256 * EPS * scale).reshape(ncomp, k), axis=1)
    bad = bad_comp[label]
    bad |= np.any(A.diagonal().reshape(n, k) <= 0, axis=1)
    return np.flatnonzero(bad)


def _part_covariances(A: sp.csc_matrix, k: int, max_block_bytes: int,
                      graph: sp.csr_matrix | None = None) -> np.ndarray:
    """(n, k, k) diagonal node blocks of the inverse of the part A (m x m, m = n k).
    `graph`: its node graph (`_node_graph(A, k)`), if already built."""
    m = A.shape[0]
    n = m // k
    d = A.diagonal()
    if np.any(d <= 0):
        raise SingularInformationError(np.unique(np.flatnonzero(d <= 0) // k), float(d.min()))
    s = 1.0 / np.sqrt(d)
    cols = np.repeat(np.arange(m, dtype=np.int64), np.diff(A.indptr))
    A = sp.csc_matrix((A.data * s[A.indices] * s[cols], A.indices, A.indptr), shape=A.shape)
    del cols                                    # A is now equilibrated: unit diagonal

    if graph is None:
        graph = _node_graph(A, k)                # equilibration keeps the sparsity
    order, starts = _level_blocks(graph, max(1, -(-MIN_BLOCK_DOFS // k)))
    sizes = np.diff(starts) * k
    sz = sizes.astype(float)
    need = 8 * float(np.sum(sz ** 2) + np.sum(sz[1:] * sz[:-1]))   # dense D_i and couplings B_i
    if need > max_block_bytes:
        warnings.warn(f"node_covariances: the graph's band is wide (largest block {int(sizes.max())} "
                      f"dofs, {need / 2 ** 30:.1f} GiB of dense blocks > {max_block_bytes / 2 ** 30:.1f} "
                      f"GiB): using sparse LU column solves, exact but much slower", RuntimeWarning,
                      stacklevel=3)
        cov = _lu_covariances(A, k)
    else:
        pos = np.empty(n, dtype=np.int64)
        pos[order] = np.arange(n)
        dof_order = (order[:, None] * k + np.arange(k)).ravel()
        Ap = _sym_permute(A, dof_order)         # symmetric permutation, still CSC
        del A
        D, B = _assemble(Ap, starts * k)
        del Ap
        with _blas_threads(int(sizes.max())):
            cov_perm = _block_tridiagonal(D, B, starts * k, k, order)
        cov = cov_perm[pos]
    node_s = s.reshape(n, k)
    return cov * node_s[:, :, None] * node_s[:, None, :]


def _level_blocks(graph: sp.csr_matrix, min_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Node order and block starts making the matrix block tridiagonal.

    Breadth-first levels from a pseudo-peripheral node of every connected component
    (a first sweep from an arbitrary node finds the farthest one, George & Liu): an
    edge only joins nodes of the same or of adjacent levels, so consecutive levels
    form a block-tridiagonal partition whose blocks are one level (about one graph
    bandwidth) wide. Consecutive small levels are merged up to `min_nodes` so the
    per-block call overhead stays small; merging keeps the structure. Components
    follow one another (they do not couple at all).
    """
    n = graph.shape[0]
    ncomp, label = csgraph.connected_components(graph, directed=False)
    src = np.unique(label, return_index=True)[1]
    dist = csgraph.dijkstra(graph, unweighted=True, indices=src, min_only=True)
    o = np.lexsort((dist, label))
    src = o[np.r_[np.flatnonzero(np.diff(label[o])), n - 1]]      # farthest node per component
    level = csgraph.dijkstra(graph, unweighted=True, indices=src, min_only=True).astype(np.int64)
    order = np.lexsort((level, label))
    key = label[order] * (n + 1) + level[order]
    grp_start = np.r_[0, np.flatnonzero(np.diff(key)) + 1]      # start of each level
    blk = np.unique(grp_start // min_nodes, return_inverse=True)[1]
    bstart = grp_start[np.r_[0, np.flatnonzero(np.diff(blk)) + 1]]
    starts = np.r_[bstart, n].astype(np.int64)
    if len(starts) > 2 and starts[-1] - starts[-2] < min_nodes // 2:
        starts = np.delete(starts, -2)              # merge a tiny last block
    return order, starts


_CONTROLLER: list = []      # threadpoolctl.ThreadpoolController, created once (it scans libraries)


class _blas_threads:
    """Run BLAS/LAPACK single-threaded for blocks below THREADED_BLOCK (threadpoolctl,
    if installed; otherwise the library default).

    OpenBLAS's threaded potri/trtri on blocks of a few hundred rows was 3-200 times
    slower than one thread on this shared 2-core machine (measured), so by default
    every block runs single-threaded; lower THREADED_BLOCK on a dedicated machine.
    """

    def __init__(self, block: int):
        self.limit = 1 if block < THREADED_BLOCK else None
        self.ctx: Any = None

    def __enter__(self) -> None:
        if self.limit is not None:
            if not _CONTROLLER:
                try:
                    from threadpoolctl import ThreadpoolController
                except ImportError:
                    return None
                _CONTROLLER.append(ThreadpoolController())
            self.ctx = _CONTROLLER[0].limit(limits=self.limit, user_api="blas")
            self.ctx.__enter__()
        return None

    def __exit__(self, *exc: object) -> None:
        if self.ctx is not None:
            self.ctx.__exit__(*exc)


def _sym_permute(A: sp.csc_matrix, p: np.ndarray) -> sp.csc_matrix:
    """P A P^T for new index j = old index p[j], CSC, rows left unsorted (nothing here
    needs them sorted; scipy's fancy indexing would sort them, which dominated small
    graphs)."""
    m = A.shape[0]
    pinv = np.empty(m, dtype=np.int64)
    pinv[p] = np.arange(m)
    counts = np.diff(A.indptr)[p]
    indptr = np.concatenate([[0], np.cumsum(counts)])
    src = np.arange(indptr[-1]) + np.repeat(A.indptr[:-1][p] - indptr[:-1], counts)
    out = sp.csc_matrix((A.data[src], pinv[A.indices[src]].astype(A.indices.dtype), indptr),
                        shape=A.shape)
    out.has_sorted_indices = False
    return out


def _block_tridiagonal(D: list, B: list, st: np.ndarray, k: int, order: np.ndarray) -> np.ndarray:
    """Node diagonal blocks (permuted node order) of the inverse of the block-tridiagonal
    matrix with diagonal blocks D (dense, consumed) and couplings B, block dof starts st.

    Forward:  L_i L_i^T = D_i - X_{i-1}^T X_{i-1},  X_i = L_i^-1 B_i^T,  Dinv_i = (L_i L_i^T)^-1.
    Backward (Takahashi):  S_i = Dinv_i + W_i^T S_{i+1} W_i,  W_i = B_i Dinv_i,
    where W^T S W = (R^T W)^T (R^T W) with S_{i+1} = R R^T (trmm + syrk: 2.3 b^3 flops
    instead of 4 b^3 for two products). Dinv_i is stored in place of D_i and is then
    overwritten by S_i: one dense b_i x b_i array per block is all the storage.
    """
    nb = len(D)
    sizes = np.diff(st)

    def fail(i: int, pivot: float) -> None:
        raise SingularInformationError(np.sort(order[st[i] // k: st[i + 1] // k]), pivot)

    for i in range(nb):
        Di = D[i]
        L, info = lapack.dpotrf(Di, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            fail(i, -1.0 if info > 0 else np.nan)
        piv = float(np.min(np.diagonal(L))) ** 2
        if piv < PIVOT_TOL:
            fail(i, piv)
        if i < nb - 1:
            # Schur update of the next block, D_{i+1} -= X^T X with X = L_i^-1 B_i^T
            # (trsm + syrk on the lower triangle). Going through the explicit inverse
            # instead (B Dinv B^T) is cheaper but loses up to cond(D_i) in accuracy
            # (measured: 1e-8 instead of 1e-10 on small blocks).
            X = blas.dtrsm(1.0, L, np.array(B[i].T, order="F"), lower=1, overwrite_b=1)
            _store(D[i + 1], blas.dsyrk(-1.0, X, beta=1.0, c=D[i + 1], trans=1, lower=1,
                                        overwrite_c=1))
            del X
        inv, info = lapack.dpotri(L, lower=1, overwrite_c=1)
        if info != 0:
            fail(i, np.nan)
        _store(Di, inv)                                # lower triangle of Dinv_i (only it is read)
    n_nodes = int(st[-1]) // k
    cov = np.empty((n_nodes, k, k))
    for i in range(nb - 1, -1, -1):
        Si = D[i]
        if i < nb - 1:
            # Every dense block is kept valid in its lower triangle only: symmetric BLAS
            # (dsymm, dsyrk, dpotrf) read just that, so nothing is ever mirrored.
            W = blas.dsymm(1.0, Si, B[i], side=1, lower=1)     # B_i Dinv_i, (b_{i+1}, b_i)
            S1 = D[i + 1]
            R, info = lapack.dpotrf(S1, lower=1, clean=1, overwrite_a=0)
            if info == 0:
                Zt = blas.dtrmm(1.0, R, W.T, side=1, lower=1, overwrite_b=1)   # W^T R
                del R
                low = blas.dsyrk(1.0, Zt, beta=1.0, c=Si, trans=0, lower=1, overwrite_c=1)
                _store(Si, low)
            else:                                      # S_{i+1} numerically semidefinite
                Si += W.T @ blas.dsymm(1.0, S1, W, side=0, lower=1)
            D[i + 1] = None                            # S_{i+1} no longer needed
        nn = sizes[i] // k
        j0 = st[i] // k
        t = np.arange(nn)
        cov[j0:j0 + nn] = Si.reshape(k, nn, k, nn, order="F")[:, t, :, t]
    # Node blocks were read from both triangles: mirror the lower (dof a >= b) entries.
    lower = np.tril_indices(k, -1)
    cov[:, lower[1], lower[0]] = cov[:, lower[0], lower[1]]
    return cov


def _store(dst: np.ndarray, src: np.ndarray) -> None:
    """Make sure a LAPACK result lands in `dst` (f2py may have returned a copy)."""
    if not np.shares_memory(dst, src):
        dst[...] = src


def _assemble(Ap: sp.csc_matrix, st: np.ndarray) -> tuple[list, list]:
    """Dense diagonal blocks D_i (Fortran order) and dense couplings B_i = A[i+1, i]
    of the permuted, equilibrated matrix. Columns of block i are contiguous in CSC,
    so each block is read from one slice."""
    nb = len(st) - 1
    D, B = [], []
    for i in range(nb):
        c0, c1 = int(st[i]), int(st[i + 1])
        p0, p1 = Ap.indptr[c0], Ap.indptr[c1]
        rows = Ap.indices[p0:p1]
        vals = Ap.data[p0:p1]
        cols = np.repeat(np.arange(c1 - c0), np.diff(Ap.indptr[c0:c1 + 1]))
        Di = np.zeros((c1 - c0, c1 - c0), order="F")
        inb = (rows >= c0) & (rows < c1)
        Di[rows[inb] - c0, cols[inb]] = vals[inb]
        D.append(Di)
        if i < nb - 1:
            c2 = int(st[i + 2])
            nxt = (rows >= c1) & (rows < c2)
            if np.any(rows >= c2):
                raise AssertionError("block partition is not tridiagonal")   # a bug
            # Dense coupling (C order): the products with it are BLAS-3, and a dense
            # scatter needs no sort (the entries are canonical: no duplicates).
            Bi = np.zeros((c2 - c1, c1 - c0))
            Bi[rows[nxt] - c1, cols[nxt]] = vals[nxt]
            B.append(Bi)
    return D, B


def _lu_covariances(A: sp.csc_matrix, k: int, batch: int = 512) -> np.ndarray:
    """Fallback for wide bands: SuperLU solves for unit block columns in batches."""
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
