"""Fill-reducing orderings of a pose graph's nodes and their supernode (assembly) tree.

A symmetric positive definite matrix A whose unknowns come in nodes of k dofs
(x, y for the positions, theta for the headings, all three in the body frame) is
factorised node by node: the ordering and the tree below work on the node graph
(an edge where two nodes share a nonzero block of A), so a node's k dofs always
move together and always land in one supernode.

A supernode is a range [a, b) of consecutive nodes in the new order, eliminated
together as one dense block. Its update rows U(s) are the later nodes that its
columns of the Cholesky factor L touch (the fill included). The tree must have the
property that makes multifrontal elimination exact: every edge of the graph joins
a supernode to itself, an ancestor or a descendant. Then

    U(s) = (N(s) | U(c1) | U(c2) | ...) minus the nodes up to b - 1,

with N(s) the graph neighbours of s's nodes and c_i its children, and U(s) is a
subset of the nodes of parent(s) and U(parent(s)). Any such tree gives the exact
factor; a finer one gives less fill (fewer flops), a coarser one fewer, larger
BLAS calls.

Two orderings:

- `level_tree`: breadth-first levels from a pseudo-peripheral node (the band
  ordering): an edge only joins the same or adjacent levels, so consecutive levels
  form a chain of supernodes. The cost follows the survey's cross-section b: about
  N b^2 flops. Cheapest to compute; best on short, thin graphs.
- `dissection_tree`: METIS nested dissection (multilevel vertex separators, via
  pymetis) of the node graph; the elimination tree of the reordered graph, in
  postorder; small subtrees at the leaves grouped into one supernode each, chains
  of single-child nodes (the separators) made supernodes, and small children
  merged into their parents. For a nearly planar graph (a survey seen from above)
  the separators are O(sqrt N) nodes, the cost about N^1.5 flops and N log N
  memory, whatever the survey's shape.

The elimination tree is computed from a spanning forest: the parent of node j is
the first later node reached from j through nodes before j, so it depends only on
which nodes are connected through earlier ones. A minimum spanning forest under
the edge weight max(i, j) keeps exactly that connectivity (every threshold's
components are preserved), so a union-find over its n - 1 edges gives the same
tree as over all of the graph's edges (scipy.sparse.csgraph does the spanning
forest in compiled code).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

# Relaxed amalgamation (as CHOLMOD's defaults, counted in dofs): a child is merged
# into its parent when the merged supernode stays within AMALGAMATE_DOFS[i] dofs and
# the explicit zeros it adds stay below AMALGAMATE_ZEROS[i] of its entries.
AMALGAMATE_DOFS = (8, 32, 96)
AMALGAMATE_ZEROS = (0.8, 0.1, 0.05)


@dataclass
class SupernodeTree:
    """A node ordering with its supernode partition and tree.

    order : (n,) original node of each new position (new -> old).
    starts : (ns + 1,) supernode s holds new positions starts[s] .. starts[s+1] - 1.
    parent : (ns,) parent supernode (larger index) or -1 for a root.
    rows : U(s) per supernode: sorted new positions (all >= starts[s+1]) of the
        nodes below its diagonal block in the factor.
    method : "levels" or "dissection".
    """

    order: np.ndarray
    starts: np.ndarray
    parent: np.ndarray
    rows: list
    method: str

    @property
    def n_supernodes(self) -> int:
        return len(self.starts) - 1

    def sizes(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(pivot dofs p, update dofs u) of every supernode for k dofs per node."""
        p = np.diff(self.starts) * k
        u = np.fromiter((len(r) for r in self.rows), dtype=np.int64, count=len(self.rows)) * k
        return p, u

    def flops(self, k: int) -> tuple[float, float]:
        """(Cholesky, selected inversion) floating-point operations for k dofs per node.

        Cholesky per supernode: potrf p^3/3, trsm p^2 u, syrk u^2 p. Inversion: trsm
        p^2 u, symm 2 u^2 p, gemm 2 p^2 u, potri 2 p^3 / 3.
        """
        p, u = (x.astype(float) for x in self.sizes(k))
        fact = float(np.sum(p ** 3 / 3 + p * p * u + u * u * p))
        inv = float(np.sum(2 * p ** 3 / 3 + 3 * p * p * u + 2 * u * u * p))
        return fact, inv

    def factor_bytes(self, k: int) -> np.ndarray:
        """Bytes of the stored factor blocks (L11 full square and L21) per supernode."""
        p, u = self.sizes(k)
        return 8 * (p * p + p * u)


def update_rows(pgraph: sp.csr_matrix, starts: np.ndarray, parent: np.ndarray) -> list:
    """U(s) for every supernode (see the module docstring), bottom-up.

    pgraph : node graph in the new order (symmetric CSR; each row's indices in any order).
    """
    ns = len(starts) - 1
    ip, ix = pgraph.indptr, pgraph.indices
    rows: list = [None] * ns
    pending: list = [[] for _ in range(ns)]
    empty = np.zeros(0, dtype=np.int64)
    for s in range(ns):
        a, b = int(starts[s]), int(starts[s + 1])
        nb = ix[ip[a]:ip[b]]
        parts = [nb[nb >= b]]
        for r in pending[s]:
            parts.append(r[r >= b])
        pending[s] = None
        cat = np.concatenate(parts) if len(parts) > 1 else parts[0]
        u = np.unique(cat).astype(np.int64, copy=False) if len(cat) else empty
        rows[s] = u
        ps = parent[s]
        if ps >= 0:
            pending[ps].append(u)
        elif len(u):
            raise AssertionError("a root supernode has update rows")          # a bug
    return rows


def bfs_levels(graph: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(component label, BFS level from a pseudo-peripheral node of its component)."""
    n = graph.shape[0]
    ncomp, label = csgraph.connected_components(graph, directed=False)
    src = np.unique(label, return_index=True)[1]
    dist = csgraph.dijkstra(graph, unweighted=True, indices=src, min_only=True)
    o = np.lexsort((dist, label))
    src = o[np.r_[np.flatnonzero(np.diff(label[o])), n - 1]]      # farthest node per component
    level = csgraph.dijkstra(graph, unweighted=True, indices=src, min_only=True).astype(np.int64)
    return label, level


def level_tree(graph: sp.csr_matrix, min_nodes: int,
               levels: tuple[np.ndarray, np.ndarray] | None = None) -> SupernodeTree:
    """Band ordering: breadth-first levels, consecutive small levels merged up to
    `min_nodes` nodes; the supernodes form a chain (each the parent of the one
    before). Components follow one another (they do not couple at all).
    `levels`: `bfs_levels(graph)` if already computed."""
    n = graph.shape[0]
    label, level = bfs_levels(graph) if levels is None else levels
    order = np.lexsort((level, label))
    key = label[order] * (n + 1) + level[order]
    grp_start = np.r_[0, np.flatnonzero(np.diff(key)) + 1]      # start of each level
    blk = np.unique(grp_start // max(1, min_nodes), return_inverse=True)[1]
    bstart = grp_start[np.r_[0, np.flatnonzero(np.diff(blk)) + 1]]
    starts = np.r_[bstart, n].astype(np.int64)
    if len(starts) > 2 and starts[-1] - starts[-2] < min_nodes // 2:
        starts = np.delete(starts, -2)              # merge a tiny last block
    ns = len(starts) - 1
    parent = np.r_[np.arange(1, ns), -1].astype(np.int64)
    rows = update_rows(_rows_in_order(graph, order), starts, parent)
    return SupernodeTree(order.astype(np.int64), starts, parent, rows, "levels")


def nested_dissection_order(graph: sp.csr_matrix) -> np.ndarray:
    """METIS nested-dissection order (new -> old) of a node graph: a symmetric (n, n) pattern
    with no diagonal entries."""
    import pymetis

    n = graph.shape[0]
    if n < 3:
        return np.arange(n, dtype=np.int64)
    adj = pymetis.CSRAdjacency(graph.indptr.astype(np.int64), graph.indices.astype(np.int64))
    perm, _ = pymetis.nested_dissection(adj)
    return np.asarray(perm, dtype=np.int64)


def elimination_tree(pgraph: sp.csr_matrix, rank: np.ndarray | None = None) -> np.ndarray:
    """Elimination tree parent[j] (-1 for roots) of a symmetric pattern in its order, or,
    given `rank` (new position of every node), of `pgraph` renumbered by it (no permuted
    copy is made)."""
    n = pgraph.shape[0]
    coo = pgraph.tocoo()
    r, c = (coo.row, coo.col) if rank is None else (rank[coo.row], rank[coo.col])
    up = r < c
    if not np.any(up):
        return np.full(n, -1, dtype=np.int64)
    r, c = r[up], c[up]
    w = sp.csr_matrix((c.astype(float) + 1.0, (r, c)), shape=(n, n))
    del coo, r, c, up
    forest = csgraph.minimum_spanning_tree(w).tocoo()
    lo = np.minimum(forest.row, forest.col)
    hi = np.maximum(forest.row, forest.col)
    o = np.argsort(hi, kind="stable")
    parent = [-1] * n
    anc = list(range(n))                 # union-find with path halving, roots are the latest node
    for u, i in zip(lo[o].tolist(), hi[o].tolist()):
        r = u
        while anc[r] != r:
            anc[r] = anc[anc[r]]
            r = anc[r]
        if r != i:
            parent[r] = i
            anc[r] = i
    return np.asarray(parent, dtype=np.int64)


def _rows_in_order(graph: sp.csr_matrix, order: np.ndarray) -> sp.csr_matrix:
    """The graph renumbered by `order` (new -> old) with its column indices left unsorted:
    what `update_rows` reads (it sorts each supernode's rows itself), without the column
    permutation and sort of a full renumbering (0.5 s on the 100,000-node surveys)."""
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    rows = graph[order]
    return sp.csr_matrix((rows.data, rank[rows.indices], rows.indptr), shape=graph.shape)


def _postorder(parent: np.ndarray) -> np.ndarray:
    """A postorder of the forest (children before parents, every subtree contiguous):
    the reverse of a depth-first preorder from a virtual root."""
    n = len(parent)
    p = np.where(parent < 0, n, parent)
    t = sp.csr_matrix((np.ones(n), (p, np.arange(n))), shape=(n + 1, n + 1))
    pre = csgraph.depth_first_order(t, n, directed=True, return_predecessors=False)
    return pre[1:][::-1].astype(np.int64)


def _relabel_tree(parent: np.ndarray, post: np.ndarray) -> np.ndarray:
    """parent array after reordering the nodes by `post` (new -> old)."""
    inv = np.empty(len(post), dtype=np.int64)
    inv[post] = np.arange(len(post))
    old = parent[post]
    return np.where(old < 0, -1, inv[np.maximum(old, 0)])


def _partition(parent: np.ndarray, leaf_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Fundamental partition of a postordered elimination tree: every maximal subtree
    of at most `leaf_nodes` nodes is one supernode (contiguous in postorder), and the
    other nodes form chains (j, j + 1 = parent(j) while j is its only child)."""
    n = len(parent)
    par = parent.tolist()
    size = [1] * n
    nchild = [0] * n
    for v in range(n):
        q = par[v]
        if q >= 0:
            size[q] += size[v]
            nchild[q] += 1
    starts = []
    v = 0
    while v < n:
        starts.append(v)
        if size[v] <= leaf_nodes:
            r = v                       # climb to the root of the small subtree holding v
            while par[r] >= 0 and size[par[r]] <= leaf_nodes:
                r = par[r]
            end = r
        else:
            end = v
            while end + 1 < n and par[end] == end + 1 and nchild[end + 1] == 1 and size[end] > leaf_nodes:
                end += 1
        v = end + 1
    starts.append(n)
    st = np.asarray(starts, dtype=np.int64)
    sn_of = np.repeat(np.arange(len(st) - 1), np.diff(st))
    last_par = parent[st[1:] - 1]
    sparent = np.where(last_par < 0, -1, sn_of[np.maximum(last_par, 0)])
    return st, sparent


def _amalgamate(starts: np.ndarray, sparent: np.ndarray, rows: list,
                k: int) -> tuple[np.ndarray, np.ndarray, list]:
    """Merge a child into its parent where it is the parent's last child (so the merged
    range stays contiguous) and the merge is cheap in explicit zeros (AMALGAMATE_*).
    Returns the new starts and parents, and the old supernode each new one grew from
    (the top of its merged chain: its update rows are the merged supernode's, since a
    child's update rows lie in its parent's pivots and update rows)."""
    ns = len(starts) - 1
    a = starts[:-1].tolist()
    b = starts[1:].tolist()
    par = sparent.tolist()
    ucount = [len(r) for r in rows]
    zeros = [0.0] * ns                  # explicit zeros in each (merged) supernode, node units
    alive = [True] * ns
    # Visit parents in increasing order; a child merged into s hands s its range.
    # Children end right before their parent only for the last child in postorder.
    last_child = [-1] * ns
    for s in range(ns):
        q = par[s]
        if q >= 0 and b[s] == a[q]:
            last_child[q] = s
    for q in range(ns):
        c = last_child[q]
        while c >= 0:
            if not alive[c]:             # already merged into its own parent: try its last child
                c = last_child[c]
                continue
            pc, pq = b[c] - a[c], b[q] - a[q]
            tot = pc + pq
            # entries of the merged columns of c: pc * (pq + u_q) + pc^2/2 against its own
            # pc * u_c + pc^2/2; the columns of q are unchanged.
            extra = pc * (pq + ucount[q]) - pc * ucount[c]
            z = zeros[c] + zeros[q] + max(extra, 0)
            entries = tot * (tot + 1) / 2 + tot * ucount[q]
            frac = z / entries
            dofs = tot * k
            ok = any(dofs <= nd and frac < zf for nd, zf in zip(AMALGAMATE_DOFS, AMALGAMATE_ZEROS))
            if not ok:
                break
            a[q] = a[c]
            zeros[q] = z
            alive[c] = False
            c = last_child[c]
    keep = [s for s in range(ns) if alive[s]]
    new_id = {s: i for i, s in enumerate(keep)}

    def root_alive(s: int) -> int:
        while s >= 0 and not alive[s]:
            s = par[s]
        return s

    st = np.asarray([a[s] for s in keep] + [b[keep[-1]]], dtype=np.int64)
    sp_new = []
    for s in keep:
        q = root_alive(par[s])
        sp_new.append(new_id[q] if q >= 0 else -1)
    return st, np.asarray(sp_new, dtype=np.int64), keep


def dissection_tree(graph: sp.csr_matrix, min_nodes: int, k: int,
                    order: np.ndarray | None = None,
                    levels: tuple[np.ndarray, np.ndarray] | None = None) -> SupernodeTree:
    """METIS nested dissection with the supernode tree of its elimination tree.

    min_nodes: subtrees at the leaves of at most this many nodes become one supernode.
    k: dofs per node (used by the amalgamation thresholds, counted in dofs).
    order: a nested-dissection order of `graph` already computed (`nested_dissection_order`,
    e.g. of a graph with more edges), instead of a new METIS call.
    levels: `bfs_levels(graph)`, if already computed.
    """
    order = nested_dissection_order(graph) if order is None else np.asarray(order, dtype=np.int64)
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    parent = elimination_tree(graph, rank)
    post = _postorder(parent)
    if not np.array_equal(post, np.arange(len(post))):
        parent = _relabel_tree(parent, post)
        order = order[post]
    starts, sparent = _partition(parent, max(1, min_nodes))
    rows = update_rows(_rows_in_order(graph, order), starts, sparent)
    starts, sparent, kept = _amalgamate(starts, sparent, rows, k)
    within = _along_separators(graph, order, starts, levels)
    order = order[within]
    # the kept supernodes' update rows, in the positions after `within` (sorted again:
    # `within` reorders inside each supernode only)
    moved = np.empty(len(within), dtype=np.int64)
    moved[within] = np.arange(len(within))
    rows = [np.sort(moved[rows[s]]) for s in kept]
    return SupernodeTree(order, starts, sparent, rows, "dissection")


def _along_separators(graph: sp.csr_matrix, order: np.ndarray, starts: np.ndarray,
                      levels: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A reordering of the nodes inside each supernode (positions new -> newer) that
    sorts a separator along its length.

    Any order inside a supernode gives the same factor (it is one dense block), but
    the update rows a child passes to its parent are then long runs of consecutive
    positions (a stretch of each ancestor separator), which the numeric phase moves
    as a few slices instead of entry by entry. Coordinates without positions: hop
    distances d1, d2 from two far-apart nodes of each component; each supernode is
    sorted by whichever of d1, d2, d1 + d2, d1 - d2 spreads most over it.
    """
    n = graph.shape[0]
    label, d1 = bfs_levels(graph) if levels is None else levels
    far = np.lexsort((d1, label))
    far = far[np.r_[np.flatnonzero(np.diff(label[far])), n - 1]]
    d2 = csgraph.dijkstra(graph, unweighted=True, indices=far, min_only=True).astype(np.int64)
    c = np.stack([d1, d2, d1 + d2, d1 - d2], axis=1)[order]
    ns = len(starts) - 1
    sizes = np.diff(starts)
    first = starts[:-1]
    spread = np.maximum.reduceat(c, first, axis=0) - np.minimum.reduceat(c, first, axis=0)
    pick = np.argmax(spread, axis=1)                      # per supernode
    sn_of = np.repeat(np.arange(ns), sizes)
    other = np.array([1, 0, 3, 2])
    primary = c[np.arange(n), pick[sn_of]]
    secondary = c[np.arange(n), other[pick[sn_of]]]
    return np.lexsort((secondary, primary, sn_of))
