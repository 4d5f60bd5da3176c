"""crlb.cholesky: the supernodal Cholesky factor and its triangular solves, against dense
linear algebra (numpy) on block matrices of random pose-graph-like patterns."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from crlb.cholesky import CholeskyAnalysis, NotPositiveDefiniteError, SparseCholesky
from crlb.node_blocks import NodePattern, node_blocks


def grid_information(nx: int, ny: int, rng: np.random.Generator, extra: int = 0,
                     weights_decades: float = 4.0) -> sp.csc_matrix:
    """A = J^T J (3 dofs per node) of difference rows along a nx x ny grid graph (a survey's
    tracklines and their neighbours), `extra` random long links, weights spread over
    `weights_decades` decades, and one absolute row per dof of node 0 (the anchor)."""
    n = nx * ny
    idx = np.arange(n).reshape(ny, nx)
    pairs = [np.column_stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()]),
             np.column_stack([idx[:-1].ravel(), idx[1:].ravel()]), rng.integers(0, n, (extra, 2))]
    p = np.vstack(pairs)
    p = p[p[:, 0] != p[:, 1]]
    rows, cols, vals = [], [], []
    r = 0
    for i, j in p:
        for a in range(3):
            w = 10.0 ** rng.uniform(-weights_decades / 2, weights_decades / 2)
            rows += [r, r]
            cols += [3 * i + a, 3 * j + a]
            vals += [-w, w]
            r += 1
        # a row coupling a position to a heading, as a body-frame bearing does
        rows += [r] * 3
        cols += [3 * i, 3 * j + 1, 3 * i + 2]
        vals += list(rng.standard_normal(3))
        r += 1
    for a in range(3):
        rows.append(r)
        cols.append(a)
        vals.append(1.0)
        r += 1
    J = sp.csr_matrix((vals, (rows, cols)), shape=(r, 3 * n))
    return (J.T @ J).tocsc()


def part(values: np.ndarray, comps: tuple[int, ...]) -> np.ndarray:
    c = np.asarray(comps)
    return np.ascontiguousarray(values[:, c[:, None], c[None, :]])


def dense(pattern: NodePattern, values: np.ndarray) -> np.ndarray:
    k = values.shape[1]
    A = np.zeros((pattern.n * k, pattern.n * k))
    for b, (i, j) in enumerate(zip(pattern.row, pattern.indices)):
        A[i * k:(i + 1) * k, j * k:(j + 1) * k] = values[b]
    return A


@pytest.mark.e2e
@pytest.mark.parametrize("comps, tree_k", [((0, 1, 2), 3), ((0, 1), 2), ((2,), 1), ((2,), 2), ((0, 1), 3)])
def test_factor_is_a_square_root_and_solves_match_dense(comps: tuple[int, ...], tree_k: int) -> None:
    """R^-1 applied to the identity gives M with M^T A M = I; r_inverse_t is its transpose;
    solve equals numpy's dense solve. A 30 x 20 grid (600 nodes) splits into many supernodes;
    a tree made for another number of dofs per node serves as well."""
    rng = np.random.default_rng(len(comps))
    pattern, values = node_blocks(grid_information(30, 20, rng, extra=40))
    vals = part(values, comps)
    analysis = CholeskyAnalysis(pattern, tree_k)
    assert analysis.tree.n_supernodes > 10
    f = SparseCholesky(analysis, vals)
    A = dense(pattern, vals)
    m = A.shape[0]
    eye = np.eye(m)
    M = np.column_stack([f.r_inverse(eye[:, i]) for i in range(m)])
    Mt = np.column_stack([f.r_inverse_t(eye[:, i]) for i in range(m)])
    np.testing.assert_allclose(M.T @ A @ M, eye, atol=1e-8)
    np.testing.assert_allclose(Mt, M.T, rtol=0, atol=1e-13 * np.abs(M).max())
    b = rng.standard_normal(m)
    x = f.solve(b)
    ref = np.linalg.solve(A, b)
    assert np.linalg.norm(x - ref) <= 1e-8 * np.linalg.norm(ref)


def test_analysis_keeps_each_nodes_dofs_together_and_orders_by_permutation() -> None:
    rng = np.random.default_rng(3)
    pattern, _ = node_blocks(grid_information(25, 12, rng))
    a = CholeskyAnalysis(pattern, 2)
    order = a.tree.order
    assert np.array_equal(np.sort(order), np.arange(pattern.n))
    f = SparseCholesky(a, np.tile(np.eye(2), (len(pattern.indices), 1, 1)) *
                       (pattern.row == pattern.indices)[:, None, None])
    # dofs 2 order[t] + c at tree positions 2 t + c: a node's two dofs are adjacent, x then y
    assert np.array_equal(f.dof_order[0::2], 2 * order) and np.array_equal(f.dof_order[1::2], 2 * order + 1)
    # a supernode is a range of whole nodes
    assert np.all(np.diff(a.tree.starts) > 0) and a.tree.starts[-1] == pattern.n


def test_a_subset_pattern_reuses_the_analysis_with_the_same_factor() -> None:
    """A matrix with some links left out (the SLAM solve's outlier rounds) lies in the first
    pattern: factorised on the first analysis, with zeros for the missing blocks, it solves
    as a fresh analysis of its own pattern does, and as numpy does."""
    rng = np.random.default_rng(11)
    full = grid_information(20, 15, rng, extra=30)
    pattern, values = node_blocks(full)
    first = CholeskyAnalysis(pattern, 2)
    rng2 = np.random.default_rng(12)
    fewer = grid_information(20, 15, rng2, extra=0)       # the grid alone: a subset of the blocks
    p2, v2 = node_blocks(fewer)
    slots = first.slots(p2)
    assert slots is not None and len(slots) < len(pattern.indices)
    on_first = np.zeros((len(pattern.indices), 2, 2))
    on_first[slots] = part(v2, (0, 1))
    reused = SparseCholesky(first, on_first)
    fresh = SparseCholesky(CholeskyAnalysis(p2, 2, first.order), part(v2, (0, 1)))
    b = rng.standard_normal(2 * pattern.n)
    ref = np.linalg.solve(dense(p2, part(v2, (0, 1))), b)
    for f in (reused, fresh):
        assert np.linalg.norm(f.solve(b) - ref) <= 1e-9 * np.linalg.norm(ref)
    # the other way round a block is missing: no reuse
    assert CholeskyAnalysis(p2, 2).slots(pattern) is None


@pytest.mark.e2e
def test_not_positive_definite_names_the_nodes() -> None:
    """A dof with no information (node 5's x) is refused before factorising; an indefinite
    matrix (a rank-one change on the x dofs of nodes 3 and 4) breaks the factorisation down
    in a supernode holding one of them."""
    rng = np.random.default_rng(5)
    pattern, values = node_blocks(grid_information(12, 10, rng))
    vals = part(values, (0, 1))
    bad = vals.copy()
    d = pattern.diag[5]
    bad[d] = [[0.0, 0.0], [0.0, bad[d, 1, 1]]]
    row5 = np.flatnonzero((pattern.row == 5) | (pattern.indices == 5))
    bad[row5, :, 0] *= pattern.row[row5, None] != pattern.indices[row5, None]
    with pytest.raises(NotPositiveDefiniteError, match="nodes 5"):
        SparseCholesky(CholeskyAnalysis(pattern, 2), bad)
    sing = dense(pattern, vals)
    v = np.zeros(sing.shape[0])
    v[[6, 8]] = [1.0, -1.0]                                 # x of node 3 and node 4
    sing = sing - (v @ sing @ v) / (v @ v) ** 2 * np.outer(v, v)
    sing_blocks = np.array([sing[2 * i:2 * i + 2, 2 * j:2 * j + 2] for i, j in zip(pattern.row, pattern.indices)])
    assert np.linalg.eigvalsh(sing).min() < 1e-10 * np.linalg.eigvalsh(sing).max()
    with pytest.raises(NotPositiveDefiniteError) as err:
        SparseCholesky(CholeskyAnalysis(pattern, 2), sing_blocks)
    assert set(err.value.nodes.tolist()) & {3, 4}


def test_bad_values_and_foreign_patterns_are_refused() -> None:
    rng = np.random.default_rng(8)
    pattern, values = node_blocks(grid_information(6, 5, rng))
    a = CholeskyAnalysis(pattern, 2)
    with pytest.raises(ValueError, match="values must be"):
        SparseCholesky(a, part(values, (0, 1, 2))[:-1])
    with pytest.raises(ValueError, match="values must be"):
        SparseCholesky(a, values[:, :2, :])
    other, _ = node_blocks(grid_information(6, 6, rng))
    assert a.slots(other) is None                         # another node count
    assert np.array_equal(a.slots(pattern), np.arange(len(pattern.indices)))


def test_cholesky_factor_hands_over_each_supernode_in_order_with_the_same_blocks() -> None:
    """`keep` is called once per supernode, in the factorisation's order, with the same blocks
    whatever it does with them (it may overwrite them: SparseCholesky repacks them in place)."""
    from crlb.selinv import cholesky_factor

    rng = np.random.default_rng(5)
    pattern, values = node_blocks(grid_information(20, 12, rng, extra=10))
    a = CholeskyAnalysis(pattern, 2)
    V = part(values, (0, 1))[a.entry_block]
    V /= np.abs(V).max()
    V += 4.0 * np.eye(2) * (pattern.row == pattern.indices)[a.entry_block][:, None, None]   # diagonally dominant
    plain = cholesky_factor(V.reshape(-1).copy(), 2, a.tree, a.maps, keep=lambda s, W, L: (W, L))
    seen = []
    kept = cholesky_factor(V.reshape(-1).copy(), 2, a.tree, a.maps,
                           keep=lambda s, W, L: seen.append(s) or (W.copy(), None if L is None else -L))
    assert seen == list(range(a.tree.n_supernodes))
    for (W0, L0), (W1, L1) in zip(plain, kept):
        np.testing.assert_array_equal(W0, W1)
        assert (L0 is None) == (L1 is None) and (L0 is None or np.array_equal(L0, -L1))
