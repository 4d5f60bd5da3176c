"""crlb.marginals.node_covariances against independent references.

- Well-conditioned graphs (d = 0.5, h = 0.6 plans, random geometric graphs, body
  frame, partial camera coverage): equal to numpy's dense inverse to 1e-8 relative,
  with the block recursion forced through many small blocks and through the
  sparse-LU fallback.
- Ill-conditioned plan G (d = 0.2, h = 0.5, 1060 nodes): against a reference
  refined in 80-bit extended precision (see the test for the accuracy reached).
- Disconnected / unobservable graphs: the right nodes are named.
"""
from __future__ import annotations

import pickle
from typing import Any, Literal

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

import crlb.marginals as marginals
from crlb import (
    PoseGraph,
    SensorModel,
    SingularInformationError,
    UnboundedNodesError,
    fisher_information,
    node_covariances,
    planned_graph,
)
from crlb.sensors import DEG


def boustrophedon_states(d: float, h: float, nodes: int, line_length: float) -> np.ndarray:
    """Local generator: nodes every d along the path (turn legs included), lines L long, h apart."""
    L = float(line_length)
    s = np.arange(nodes) * d
    seg = np.floor(s / (L + h)).astype(np.int64)
    u = s - seg * (L + h)
    on, fwd = u < L, seg % 2 == 0
    x = np.where(on, np.where(fwd, u, L - u), np.where(fwd, L, 0.0))
    y = seg * h + np.where(on, 0.0, u - L)
    th = np.where(on, np.where(fwd, 0.0, np.pi), np.pi / 2)
    return np.column_stack([x, y, th])


def dense_blocks(J: sp.spmatrix) -> np.ndarray:
    S = np.linalg.inv(J.toarray())
    n = S.shape[0] // 3
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    return S[idx[:, :, None], idx[:, None, :]]


def rel_err(C: np.ndarray, R: np.ndarray) -> float:
    """Largest per-node error relative to that node's largest covariance entry."""
    return float(np.max(np.abs(C - R).max(axis=(1, 2)) / np.abs(R).max(axis=(1, 2))))


def random_geometric_graph(seed: int, n: int = 150, frame: Literal["world", "body"] = "world"
                           ) -> tuple[PoseGraph, SensorModel]:
    """A random walk that wanders and crosses itself: not a boustrophedon."""
    rng = np.random.default_rng(seed)
    model = SensorModel(camera_frame=frame, scene_depth=1.0)
    heading = np.cumsum(rng.normal(0.0, 0.5, n))
    pos = np.cumsum(0.25 * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)
    states = np.column_stack([pos, heading])
    g = planned_graph(states, model)
    # random subsets of the links, with random noise in a moderate range
    keep = rng.random(len(g.camera_links)) < 0.7
    sig = rng.uniform(0.3, 2.0, keep.sum()) * DEG
    return g.with_camera_links(g.camera_links[keep], sig), model


@pytest.fixture
def small_blocks(monkeypatch):
    """Force the block recursion through many small blocks (one BFS level each)."""
    monkeypatch.setattr(marginals, "MIN_BLOCK_DOFS", 1)


WELL_CONDITIONED = [
    ("plan d=0.5 h=0.6 world", lambda: (boustrophedon_states(0.5, 0.6, 300, 10.0), SensorModel())),
    ("plan d=0.5 h=0.6 body", lambda: (boustrophedon_states(0.5, 0.6, 300, 10.0),
                                       SensorModel(camera_frame="body"))),
    ("plan d=0.45 h=0.3 body", lambda: (boustrophedon_states(0.45, 0.3, 250, 8.0),
                                        SensorModel(camera_frame="body"))),
]


@pytest.mark.parametrize("name,make", WELL_CONDITIONED, ids=[w[0] for w in WELL_CONDITIONED])
@pytest.mark.parametrize("blocks", ["default", "small"])
def test_equals_dense_inverse_on_plans(name, make, blocks, monkeypatch):
    states, model = make()
    J = fisher_information(planned_graph(states, model), model)
    if blocks == "small":
        monkeypatch.setattr(marginals, "MIN_BLOCK_DOFS", 1)
    assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-8


@pytest.mark.parametrize("frame", ["world", "body"])
def test_sparse_lu_fallback_equals_dense_inverse(frame):
    model = SensorModel(camera_frame=frame)
    J = fisher_information(planned_graph(boustrophedon_states(0.5, 0.6, 120, 6.0), model), model)
    # max_block_bytes=0: the dense blocks "do not fit", the SuperLU path runs
    with pytest.warns(RuntimeWarning, match="sparse LU"):
        C = node_covariances(J, max_block_bytes=0)
    assert rel_err(C, dense_blocks(J)) < 1e-8


@pytest.mark.parametrize("frame", ["world", "body"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_equals_dense_inverse_on_random_graphs(frame, seed, small_blocks):
    g, model = random_geometric_graph(seed, frame=frame)
    J = fisher_information(g, model)
    assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-8


def test_cross_hatched_survey(small_blocks):
    # A lawn-mower survey followed by a perpendicular one over the same ground: every
    # region is revisited, the graph is a 2-D mesh (no thin strip), levels are wide.
    model = SensorModel()
    a = boustrophedon_states(0.4, 0.6, 120, 6.0)
    b = boustrophedon_states(0.4, 0.6, 120, 6.0)[:, [1, 0, 2]]       # mirrored: lines along y
    b[:, 2] = np.pi / 2 - b[:, 2]
    states = np.vstack([a, b + [0.1, 0.1, 0.0]])
    J = fisher_information(planned_graph(states, model), model)
    assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-8


def test_partial_camera_coverage_many_components(small_blocks):
    # Every third node takes no image: in the world frame the heading part then has
    # isolated nodes (compass only) and the xy part is held together by odometry.
    model = SensorModel()
    states = boustrophedon_states(0.5, 0.6, 200, 10.0)
    mask = np.arange(200) % 3 != 0
    J = fisher_information(planned_graph(states, model, camera_mask=mask), model)
    assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-8


def test_tiny_graphs():
    model = SensorModel()
    for n in (1, 2, 3):
        J = fisher_information(planned_graph(boustrophedon_states(0.5, 0.6, n, 10.0), model), model)
        assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-12


@pytest.mark.e2e
def test_ill_conditioned_plan_g_against_extended_precision_reference():
    """Plan G (Saratoga, 1060 nodes): compare the xy blocks with a refined reference.

    Reference: S_xy = (J_xy)^-1 columns for 16 nodes by dense LU, refined with
    residuals E - J X accumulated in 80-bit extended precision (np.longdouble,
    eps 1.1e-19). Measured here: cond(J_xy) ~ 5e9; after refinement the
    corrections stall near 2e-12 relative, the accuracy of this reference.
    Rounding J's entries by one float64 ulp (relative 2.2e-16, random) already
    moves node_covariances by ~6e-10 relative: that is the accuracy the
    conditioning allows in float64. We require 2e-8 (measured ~5e-9; numpy's own
    dense LU solve is off by ~1e-9 before refinement).
    """
    model = SensorModel()
    g = planned_graph(boustrophedon_states(0.2, 0.5, 1060, 30.0), model)
    J = fisher_information(g, model)
    n = g.n_nodes
    C = node_covariances(J)[:, :2, :2]

    xy = np.flatnonzero(np.arange(3 * n) % 3 < 2)
    Jxy = sp.csr_matrix(J[xy][:, xy])
    lu = sla.lu_factor(Jxy.toarray())
    nodes = np.linspace(0, n - 1, 16).astype(int)
    cols = (nodes[:, None] * 2 + np.arange(2)).ravel()
    E = np.zeros((2 * n, len(cols)))
    E[cols, np.arange(len(cols))] = 1.0
    X = sla.lu_solve(lu, E)
    vals = Jxy.data.astype(np.longdouble)
    corrections = []
    for _ in range(3):
        JX = np.add.reduceat(vals[:, None] * X[Jxy.indices].astype(np.longdouble),
                             Jxy.indptr[:-1], axis=0)
        dX = sla.lu_solve(lu, (E - JX).astype(float))
        corrections.append(np.abs(dX).max() / np.abs(X).max())
        X = (X.astype(np.longdouble) + dX).astype(float)
    assert corrections[-1] < 1e-10                 # the reference has converged
    Xb = X[cols]                                   # rows and columns of the sampled nodes
    ref = np.stack([Xb[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(len(nodes))])
    assert rel_err(C[nodes], ref) < 2e-8

    # Sensitivity to float64 rounding of J itself (symmetric random ulp perturbation).
    assert rel_err(node_covariances(ulp_perturbed(J))[:, :2, :2], C) < 1e-8


def refined_blocks(J: sp.spmatrix, sweeps: int = 3) -> tuple[np.ndarray, float]:
    """Node blocks of J^-1 by dense LU refined with extended-precision residuals.

    Returns the blocks and the relative size of the last correction (how far the
    refinement got)."""
    Jr = sp.csr_matrix(J)
    m = J.shape[0]
    lu = sla.lu_factor(Jr.toarray())
    E = np.eye(m)
    X = sla.lu_solve(lu, E)
    vals = Jr.data.astype(np.longdouble)
    corr = np.inf
    for _ in range(sweeps):
        R = np.empty((m, m))
        for c0 in range(0, m, 64):          # residual E - J X in extended precision, by chunks
            Xc = X[:, c0:c0 + 64].astype(np.longdouble)
            JX = np.add.reduceat(vals[:, None] * Xc[Jr.indices], Jr.indptr[:-1], axis=0)
            R[:, c0:c0 + 64] = (E[:, c0:c0 + 64] - JX).astype(float)
        dX = sla.lu_solve(lu, R)
        corr = float(np.abs(dX).max() / np.abs(X).max())
        X = (X.astype(np.longdouble) + dX).astype(float)
    idx = np.arange(m // 3)[:, None] * 3 + np.arange(3)
    return X[idx[:, :, None], idx[:, None, :]], corr


def ulp_perturbed(J: sp.spmatrix, seed: int = 0) -> sp.csc_matrix:
    """J with every entry changed by a random relative 2.2e-16 (symmetrically)."""
    U = sp.triu(J).tocoo()
    U.data *= 1 + 2.2e-16 * np.random.default_rng(seed).uniform(-1, 1, U.nnz)
    return (U + sp.triu(U, 1).T).tocsc()


@pytest.mark.e2e
def test_extremely_ill_conditioned_within_rounding_sensitivity():
    """A floor 100x lower than the default and d = 0.05 m: cond(J) ~ 2e13.

    Here float64 cannot do much better than 1e-4: one-ulp rounding of J's entries
    moves the node blocks by ~2e-4 (relative, measured), numpy's dense inverse is off
    by ~8e-5 from the refined reference (whose own last correction is ~2e-7).
    node_covariances must stay within that envelope (measured ~7e-5)."""
    model = SensorModel(sigma_floor=1e-4 * DEG)
    states = boustrophedon_states(0.05, 0.3, 150, 2.0)
    J = fisher_information(planned_graph(states, model), model)
    ref, corr = refined_blocks(J, sweeps=2)
    assert corr < 1e-6
    C = node_covariances(J)
    sensitivity = rel_err(node_covariances(ulp_perturbed(J)), C)
    dense_err = rel_err(dense_blocks(J), ref)
    assert rel_err(C, ref) < 3 * max(sensitivity, dense_err)
    assert rel_err(C, ref) < 1e-3


def test_partial_coverage_matches_refined_reference(small_blocks):
    # cond(J) ~ 6e7: both the dense inverse and node_covariances reach ~1e-10.
    model = SensorModel()
    states = boustrophedon_states(0.5, 0.6, 200, 10.0)
    mask = np.arange(200) % 3 != 0
    J = fisher_information(planned_graph(states, model, camera_mask=mask), model)
    ref, corr = refined_blocks(J)
    assert corr < 1e-12
    assert rel_err(node_covariances(J), ref) < 1e-9


# ---------------------------------------------------------------- unbounded / singular
def chain(n: int, offset=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    states = np.column_stack([np.arange(n) * 0.3 + offset[0], np.full(n, offset[1]), np.zeros(n)])
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    return states, edges, np.tile(1e-4 * np.eye(2), (n - 1, 1, 1))


@pytest.mark.parametrize("frame", ["world", "body"])
def test_disconnected_chain_is_named(frame):
    model = SensorModel(camera_frame=frame)
    s1, e1, c1 = chain(10)
    s2, e2, c2 = chain(6, offset=(0.0, 5.0))            # a second survey, never linked
    states = np.vstack([s1, s2])
    edges = np.vstack([e1, e2 + 10])
    g = PoseGraph(states, edges, np.vstack([c1, c2]), np.full(16, DEG),
                  np.array([[0, 2], [3, 5], [11, 13]]), np.full(3, DEG))
    with pytest.raises(UnboundedNodesError) as exc:
        node_covariances(fisher_information(g, model))
    np.testing.assert_array_equal(exc.value.nodes, np.arange(10, 16))
    assert "10, 11, 12, 13, 14, 15" in str(exc.value)


def test_isolated_node_and_headingless_nodes_are_named():
    model = SensorModel()
    s, e, c = chain(8)
    sigma_h = np.full(8, DEG)
    sigma_h[[5, 6]] = np.inf            # no compass on 5 and 6, no camera link there
    # node 7: odometry edge removed, nothing else -> its position is free
    g = PoseGraph(s, e[:-1], c[:-1], sigma_h, np.array([[0, 2], [1, 3]]), np.full(2, DEG))
    with pytest.raises(UnboundedNodesError) as exc:
        node_covariances(fisher_information(g, model))
    np.testing.assert_array_equal(exc.value.nodes, [5, 6, 7])


def test_heading_tied_through_camera_is_bounded():
    # Node 5 has no compass but a relative-heading link to node 4: bounded.
    model = SensorModel()
    s, e, c = chain(8)
    sigma_h = np.full(8, DEG)
    sigma_h[5] = np.inf
    g = PoseGraph(s, e, c, sigma_h, np.array([[4, 5], [0, 2]]), np.full(2, DEG))
    J = fisher_information(g, model)
    assert rel_err(node_covariances(J), dense_blocks(J)) < 1e-8


def test_unobserved_direction_raises_singular():
    # Node 8 is tied to the graph by one bearing only (no odometry): its range along
    # that bearing is unobserved although it is "connected".
    model = SensorModel()
    s, e, c = chain(8)
    states = np.vstack([s, [[0.9, 0.4, 0.0]]])
    g = PoseGraph(states, e, c, np.full(9, DEG), np.array([[0, 2], [3, 8]]), np.full(2, DEG))
    with pytest.raises(SingularInformationError) as exc:
        node_covariances(fisher_information(g, model))
    assert 8 in exc.value.nodes
    assert "not positive definite" in str(exc.value)


def test_errors_survive_pickling():
    # A dask or process-pool worker sends its exception back pickled; with a custom
    # __init__ and no __reduce__ that failed (ValueError / TypeError on unpickling).
    for exc in (UnboundedNodesError(np.array([10, 11])), SingularInformationError(np.array([8]), 1e-15)):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc)
        np.testing.assert_array_equal(back.nodes, exc.nodes)
    assert pickle.loads(pickle.dumps(SingularInformationError(np.array([8]), 1e-15))).pivot == 1e-15


def test_bad_matrices_rejected():
    model = SensorModel()
    s, e, c = chain(5)
    J = fisher_information(PoseGraph(s, e, c, np.full(5, DEG)), model)
    with pytest.raises(ValueError, match="3n"):
        node_covariances(J[:-1, :-1])
    A = J.tolil()
    A[3, 6] += 1.0
    with pytest.raises(ValueError, match="not symmetric"):
        node_covariances(A.tocsc())
    A = J.tolil()
    A[4, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        node_covariances(A.tocsc())


@pytest.mark.parametrize("frame", ["world", "body"])
def test_positions_only_matches_dense_and_marks_headings(frame):
    """headings=False: the xy blocks still equal the dense inverse; theta is NaN only
    where it decouples (world frame), and computed where it cannot be split (body)."""
    from crlb import SensorModel, fisher_information, planned_graph
    from crlb.marginals import dense_node_covariances
    from crlb.survey import boustrophedon

    model = SensorModel(camera_frame=frame)
    g = planned_graph(boustrophedon(0.5, 0.6, 120, line_length=6.0), model)
    J = fisher_information(g, model)
    ref = dense_node_covariances(J)
    got = node_covariances(J, headings=False)
    np.testing.assert_allclose(got[:, :2, :2], ref[:, :2, :2], rtol=1e-8, atol=1e-8 * np.abs(ref).max())
    if frame == "world":
        assert np.all(np.isnan(got[:, 2, :])) and np.all(np.isnan(got[:, :, 2]))
    else:
        np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


# ---------------------------------------------------------------- nested dissection engine
# (added with the supernodal engine: every shape against the dense inverse, with each
# ordering, the tree's invariants, and random small pose graphs)
ORDERINGS = ["auto", "dissection", "levels"]


def with_anchor(J: sp.spmatrix, node: int, info: float = 1e6) -> sp.csc_matrix:
    """J plus prior information on node `node` (x, y, theta): the gauge of a second survey."""
    d = np.zeros(J.shape[0])
    d[3 * node:3 * node + 3] = info
    return (J + sp.diags(d)).tocsc()


def shape_cases():
    model = SensorModel()
    cases = {}
    cases["square"] = (boustrophedon_states(0.4, 0.5, 400, 9.0), model)          # 9 m x 9 m
    cases["long line"] = (boustrophedon_states(0.25, 0.6, 300, 80.0), model)     # one 75 m line
    a = boustrophedon_states(0.4, 0.6, 150, 6.0)
    b = boustrophedon_states(0.4, 0.6, 150, 6.0)[:, [1, 0, 2]]
    b[:, 2] = np.pi / 2 - b[:, 2]
    cases["cross-hatched"] = (np.vstack([a, b + [0.1, 0.1, 0.0]]), model)
    return cases


@pytest.mark.parametrize("ordering", ORDERINGS)
@pytest.mark.parametrize("name", ["square", "long line", "cross-hatched"])
def test_shapes_equal_dense_inverse_with_each_ordering(name, ordering):
    states, model = shape_cases()[name]
    J = fisher_information(planned_graph(states, model), model)
    assert rel_err(node_covariances(J, ordering=ordering), dense_blocks(J)) < 1e-8


@pytest.mark.parametrize("ordering", ["dissection", "levels"])
@pytest.mark.parametrize("frame", ["world", "body"])
def test_random_geometric_graphs_with_each_ordering(frame, ordering, small_blocks):
    for seed in (3, 4):
        g, model = random_geometric_graph(seed, n=120, frame=frame)
        J = fisher_information(g, model)
        assert rel_err(node_covariances(J, ordering=ordering), dense_blocks(J)) < 1e-8


@pytest.mark.parametrize("ordering", ORDERINGS)
def test_several_anchored_components(ordering):
    """Two surveys never linked, each with its own prior: both bounded, J block diagonal."""
    model = SensorModel()
    s1 = boustrophedon_states(0.5, 0.6, 120, 6.0)
    s2 = boustrophedon_states(0.5, 0.6, 90, 4.0) + [20.0, 0.0, 0.0]
    g1, g2 = planned_graph(s1, model), planned_graph(s2, model)
    J = sp.block_diag([fisher_information(g1, model), fisher_information(g2, model)]).tocsc()
    assert rel_err(node_covariances(J, ordering=ordering), dense_blocks(J)) < 1e-8


@pytest.mark.parametrize("ordering", ORDERINGS)
@pytest.mark.parametrize("frame", ["world", "body"])
def test_node_joined_only_by_camera_links(frame, ordering):
    """A node with no odometry, tied by bearings from several directions (and a compass)."""
    model = SensorModel(camera_frame=frame)
    states = boustrophedon_states(0.5, 0.6, 80, 4.0)
    g = planned_graph(states, model)
    lone = np.array([[2.05, 0.33, 0.3]])
    links = np.array([[i, 80] for i in range(80) if np.hypot(*(states[i, :2] - lone[0, :2])) < 0.9])
    assert len(links) >= 4
    allstates = np.vstack([states, lone])
    r = np.linalg.norm(allstates[links[:, 0], :2] - lone[0, :2], axis=1)
    g2 = PoseGraph(allstates, g.odometry_edges, g.odometry_cov, np.full(81, model.sigma_h),
                   np.vstack([g.camera_links, links]), np.r_[g.bearing_sigma, model.camera_sigma(r)])
    J = fisher_information(g2, model)
    assert rel_err(node_covariances(J, ordering=ordering), dense_blocks(J)) < 1e-8


def test_orderings_agree_on_plan_g():
    model = SensorModel()
    J = fisher_information(planned_graph(boustrophedon_states(0.2, 0.5, 1060, 30.0), model), model)
    a = node_covariances(J, ordering="dissection")
    b = node_covariances(J, ordering="levels")
    assert rel_err(a, b) < 2e-8          # both within the conditioning's envelope (see plan G test)


@pytest.mark.e2e
def test_cross_hatched_near_coincident_nodes_are_bounded():
    """Two boustrophedons at right angles over the same 8 m x 3.5 m (600 nodes,
    planned_graph of the stacked states) put nodes ~1e-16 m apart. The graph leaves those
    pairs unlinked (their azimuth is floating-point noise, graph.COINCIDENT_M) and, with the
    lateral floor of the camera noise, is an ordinary bounded graph, not one whose 600 nodes
    all raise UnboundedNodesError."""
    from scipy.spatial import cKDTree

    from crlb.graph import COINCIDENT_M
    from crlb.survey import boustrophedon

    model = SensorModel()
    a = boustrophedon(0.2, 0.5, 300, line_length=8.0)
    b = boustrophedon(0.2, 0.5, 300, line_length=3.5, heading=np.pi / 2, side="right")
    g = planned_graph(np.vstack([a, b]), model)
    close = cKDTree(g.states[:, :2]).query_pairs(r=1e-9, output_type="ndarray")
    assert len(close) > 10                             # the near-coincident nodes are there
    r = np.linalg.norm(g.states[g.camera_links[:, 1], :2] - g.states[g.camera_links[:, 0], :2], axis=1)
    assert np.all(r >= COINCIDENT_M) and len(r) > 10_000
    J = fisher_information(g, model)
    C = node_covariances(J)
    assert np.all(np.isfinite(C))
    nodes = np.r_[np.unique(close.ravel())[:12], np.linspace(0, 599, 8).astype(int)]
    ref, corr = refinednode_blocks(J, nodes)
    assert corr < 1e-10
    assert rel_err(C[nodes], ref) < 2e-8               # cond(J) ~ 2e9, as plan G


def refinednode_blocks(J: sp.spmatrix, nodes: np.ndarray, sweeps: int = 3) -> tuple[np.ndarray, float]:
    """(len(nodes), 3, 3) blocks of J^-1 for some nodes: dense LU solves for their unit
    columns, refined with residuals accumulated in extended precision (as in the plan G
    test). Returns the blocks and the last relative correction."""
    from threadpoolctl import threadpool_limits

    Jr = sp.csr_matrix(J)
    m = J.shape[0]
    with threadpool_limits(1):             # threaded LU of this size was 5x slower on a busy machine
        lu = sla.lu_factor(Jr.toarray())
    cols = (np.asarray(nodes)[:, None] * 3 + np.arange(3)).ravel()
    E = np.zeros((m, len(cols)))
    E[cols, np.arange(len(cols))] = 1.0
    X = sla.lu_solve(lu, E)
    vals = Jr.data.astype(np.longdouble)
    corr = np.inf
    for _ in range(sweeps):
        JX = np.add.reduceat(vals[:, None] * X[Jr.indices].astype(np.longdouble), Jr.indptr[:-1], axis=0)
        dX = sla.lu_solve(lu, (E - JX).astype(float))
        corr = float(np.abs(dX).max() / np.abs(X).max())
        X = (X.astype(np.longdouble) + dX).astype(float)
    Xb = X[cols]
    return np.stack([Xb[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(len(nodes))]), corr


@pytest.mark.parametrize("fraction", [0.0, 1e9])
def test_extend_add_by_slices_and_by_fancy_index_agree(fraction, monkeypatch):
    """The update maps are moved either as runs of slices or entry by entry."""
    import crlb.selinv as selinv

    monkeypatch.setattr(selinv, "RUN_FRACTION", fraction)
    states, model = shape_cases()["cross-hatched"]
    J = fisher_information(planned_graph(states, model), model)
    assert rel_err(node_covariances(J, ordering="dissection"), dense_blocks(J)) < 1e-8


# ---------------------------------------------------------------- the tree's invariants
def tree_invariants(tree, graph):
    """The ordering is a permutation, supernodes tile it (so each node's dofs, which move
    with the node, lie in one supernode), parents come later, and every edge joins a
    supernode to itself, an ancestor or a descendant; U(s) lies in its parent's front."""
    from crlb.ordering import update_rows

    n = graph.shape[0]
    order, st, par = tree.order, tree.starts, tree.parent
    assert np.array_equal(np.sort(order), np.arange(n))
    assert st[0] == 0 and st[-1] == n and np.all(np.diff(st) > 0)
    ns = len(st) - 1
    assert np.all((par > np.arange(ns)) | (par == -1))
    sn_of_pos = np.repeat(np.arange(ns), np.diff(st))
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    ancestors: list[set[int]] = [set() for _ in range(ns)]
    for s in range(ns - 1, -1, -1):
        if par[s] >= 0:
            ancestors[s] = {par[s]} | ancestors[par[s]]
    coo = sp.triu(graph, 1).tocoo()
    for i, j in zip(coo.row, coo.col):
        a, b = sn_of_pos[pos[i]], sn_of_pos[pos[j]]
        assert a == b or a in ancestors[b] or b in ancestors[a]
    for s in range(ns):
        u = tree.rows[s]
        assert np.all(np.diff(u) > 0) and (len(u) == 0 or u[0] >= st[s + 1])
        if par[s] >= 0:
            q = par[s]
            front = set(range(st[q], st[q + 1])) | set(tree.rows[q].tolist())
            assert set(u.tolist()) <= front
        else:
            assert len(u) == 0
    # the stored update rows are the symbolic factorisation's (recomputed independently of order)
    pg = graph[order][:, order]
    again = update_rows(sp.csr_matrix(pg), st, par)
    assert all(np.array_equal(x, y) for x, y in zip(again, tree.rows))


@pytest.mark.parametrize("name", ["square", "long line", "cross-hatched"])
@pytest.mark.parametrize("method", ["dissection", "levels"])
def test_tree_invariants(name, method):
    from crlb.node_blocks import node_blocks
    from crlb.ordering import dissection_tree, level_tree

    states, model = shape_cases()[name]
    J = fisher_information(planned_graph(states, model), model)
    pat, _ = node_blocks(J.tocsc())
    tree = dissection_tree(pat.graph, 24, 2) if method == "dissection" else level_tree(pat.graph, 24)
    tree_invariants(tree, pat.graph)
    if method == "dissection":
        assert tree.n_supernodes > 3            # a real tree, not one block


# ---------------------------------------------------------------- property test
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@st.composite
def small_pose_graphs(draw):
    n = draw(st.integers(2, 28))
    frame = draw(st.sampled_from(["world", "body"]))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    model = SensorModel(camera_frame=frame, scene_depth=1.0)
    # a random walk (loops, crossings) with random odometry gaps bridged by bearings
    heading = np.cumsum(rng.normal(0.0, 0.8, n))
    pos = np.cumsum(rng.uniform(0.1, 0.4) * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)
    states = np.column_stack([pos, heading])
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    legs = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    cov = model.odometry_cov(legs / model.speed)
    keep = rng.random(n - 1) > draw(st.sampled_from([0.0, 0.2]))
    g = planned_graph(states, model)
    take = rng.random(len(g.camera_links)) < rng.uniform(0.3, 1.0)
    sig = rng.uniform(0.2, 3.0, take.sum()) * DEG
    compass = np.where(rng.random(n) < 0.8, DEG, np.inf)
    compass[0] = DEG
    graph = PoseGraph(states, edges[keep], cov[keep], compass, g.camera_links[take], sig)
    return graph, model, draw(st.sampled_from(ORDERINGS)), draw(st.sampled_from([1, 6, 48]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_pose_graphs())
def test_random_small_pose_graphs_equal_dense_inverse(case):
    g, model, ordering, min_dofs = case
    J = fisher_information(g, model)
    saved = marginals.MIN_BLOCK_DOFS
    marginals.MIN_BLOCK_DOFS = min_dofs
    try:
        try:
            C = node_covariances(J, ordering=ordering)
        except (UnboundedNodesError, SingularInformationError):
            # then J must really be singular (to rounding): its smallest eigenvalue,
            # after equilibration, is at rounding level
            diag = J.diagonal()
            if np.any(diag <= 0):
                return                                 # a dof with no information at all
            d = 1 / np.sqrt(diag)
            w = np.linalg.eigvalsh(d[:, None] * J.toarray() * d[None, :])
            assert w[0] < 1e-9 * w[-1]
            return
    finally:
        marginals.MIN_BLOCK_DOFS = saved
    A = J.toarray()
    assert np.linalg.cond(A) < 1e12                   # otherwise the dense reference is meaningless
    assert rel_err(C, dense_blocks(J)) < 1e-7


@pytest.mark.parametrize("frame", ["world", "body"])
def test_factor_over_budget_recomputes_subtrees_exactly(frame):
    """A budget below the stored factor (but above one front): subtrees are factorised
    again during the inversion; the result is the same."""
    from crlb.marginals import _choose_tree, _memory_plan
    from crlb.node_blocks import node_blocks

    model = SensorModel(camera_frame=frame)
    states, _ = shape_cases()["square"]
    J = fisher_information(planned_graph(states, model), model)
    k = 3 if frame == "body" else 2
    tree = _choose_tree(node_blocks(J.tocsc())[0].graph, k, "dissection")
    need = _memory_plan(tree, k)
    budget = max(need["minimum"] * 1.01, 0.3 * need["factor"])
    assert budget < need["factor"]
    stats: dict = {}
    C = node_covariances(J, ordering="dissection", max_block_bytes=int(budget), stats=stats)
    assert stats["recomputed"]
    assert rel_err(C, dense_blocks(J)) < 1e-8
    assert rel_err(C, node_covariances(J, ordering="dissection")) < 1e-12


@pytest.mark.parametrize("k", [1, 2, 3])
def test_engine_on_random_spd_block_chain_with_any_partition(k):
    """crlb.selinv alone: a random SPD block-tridiagonal matrix (nonsymmetric k x k
    off-diagonal blocks) with several valid supernode partitions of its chain."""
    from crlb.ordering import SupernodeTree, update_rows
    from crlb.selinv import BlockMatrix, diagonal_inverse_blocks, front_maps

    rng = np.random.default_rng(k)
    n = 9
    A = np.zeros((n * k, n * k))
    for i in range(n):
        for j in (i - 1, i, i + 1):
            if 0 <= j < n:
                A[i * k:i * k + k, j * k:j * k + k] += rng.standard_normal((k, k))
    A = A + A.T + 12 * np.eye(n * k)
    row_start, cols, blocks = [0], [], []
    for i in range(n):
        for j in range(max(0, i - 1), min(n, i + 2)):
            cols.append(j)
            blocks.append(A[i * k:i * k + k, j * k:j * k + k])
        row_start.append(len(cols))
    ip, ix, vals = np.array(row_start), np.array(cols), np.array(blocks)
    S = np.linalg.inv(A)
    ref = np.stack([S[k * i:k * i + k, k * i:k * i + k] for i in range(n)])
    g = sp.csr_matrix((np.ones(len(ix)), ix, ip), shape=(n, n))
    for starts in ([0, 9], [0, 4, 9], [0, 2, 5, 9], list(range(10))):
        st_ = np.array(starts)
        par = np.r_[np.arange(1, len(st_) - 1), -1]
        tree = SupernodeTree(np.arange(n), st_, par, update_rows(g, st_, par), "test")
        C = diagonal_inverse_blocks(BlockMatrix(ip, ix, vals), tree, front_maps(tree, ip, ix))
        np.testing.assert_allclose(C, ref, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("frame", ["world", "body"])
def test_node_block_covariances_equal_the_dense_inverse(frame):
    """J given as node blocks (crlb.fisher_blocks): the dense inverse of the same J,
    with and without headings, and the caller's values are left as they were."""
    from crlb import fisher_blocks, node_block_covariances
    from crlb.marginals import dense_node_covariances

    model = SensorModel(camera_frame=frame)
    g = planned_graph(boustrophedon_states(0.4, 0.5, 150, 5.0), model)
    pattern, values = fisher_blocks(g, model)
    kept = values.copy()
    reference = dense_node_covariances(fisher_information(g, model))
    for ordering in ("levels", "dissection"):
        C = node_block_covariances(pattern, values, ordering=ordering)
        assert rel_err(C, reference) < 1e-8
    xy = node_block_covariances(pattern, values, headings=False)
    assert rel_err(xy[:, :2, :2], reference[:, :2, :2]) < 1e-8
    np.testing.assert_array_equal(values, kept)


@pytest.mark.parametrize("frame", ["world", "body"])
def test_handed_blocks_equal_the_dense_inverse_and_are_released(frame):
    """Blocks handed over as a list: the dense inverse of the same J, with and without
    headings; the list is emptied and nothing keeps the values (crlb.evaluate's memory), also
    when they are refused."""
    import weakref

    from crlb import fisher_blocks, handed_block_covariances
    from crlb.marginals import dense_node_covariances

    model = SensorModel(camera_frame=frame)
    g = planned_graph(boustrophedon_states(0.4, 0.5, 150, 5.0), model)
    reference = dense_node_covariances(fisher_information(g, model))
    for ordering, headings in (("levels", True), ("dissection", True), ("auto", False)):
        blocks = list(fisher_blocks(g, model))
        values = weakref.ref(blocks[1])
        C = handed_block_covariances(blocks, ordering=ordering, headings=headings)
        k = 3 if headings else 2
        assert rel_err(C[:, :k, :k], reference[:, :k, :k]) < 1e-8
        assert blocks == [] and values() is None
    pattern, bad = fisher_blocks(g, model)
    bad[0, 0, 0] = np.nan
    blocks = [pattern, bad]
    del bad
    values = weakref.ref(blocks[1])
    with pytest.raises(ValueError, match="non-finite"):
        handed_block_covariances(blocks)
    assert blocks == [] and values() is None
    with pytest.raises(ValueError, match="a list"):
        not_a_list: Any = tuple(fisher_blocks(g, model))       # wrong on purpose: checked at run time
        handed_block_covariances(not_a_list)


def test_node_blocks_of_a_bad_matrix_are_rejected():
    from crlb import fisher_blocks, node_block_covariances
    from crlb.node_blocks import NodePattern

    model = SensorModel()
    s, e, c = chain(5)
    pattern, values = fisher_blocks(PoseGraph(s, e, c, np.full(5, DEG)), model)
    off = np.flatnonzero(pattern.row != pattern.indices)[0]
    bad = values.copy()
    bad[off, 0, 1] += 1e-3 * np.abs(values).max()
    with pytest.raises(ValueError, match="not symmetric"):
        node_block_covariances(pattern, bad)
    bad = values.copy()
    bad[0, 1, 1] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        node_block_covariances(pattern, bad)
    with pytest.raises(ValueError, match=r"\(13, 3, 3\)"):
        node_block_covariances(pattern, values[:-1])
    keep = np.ones(len(values), bool)
    keep[off] = False                                   # a block without its mirror
    indptr = np.r_[0, np.cumsum(np.bincount(pattern.row[keep], minlength=5))]
    with pytest.raises(ValueError, match="no mirror"):
        node_block_covariances(NodePattern(indptr, pattern.indices[keep], 5), values[keep])
    swapped = pattern.indices.copy()
    swapped[[0, 1]] = swapped[[1, 0]]                   # row 0's columns out of order
    with pytest.raises(ValueError, match="sorted"):
        node_block_covariances(NodePattern(pattern.indptr, swapped, 5), values)


@pytest.mark.parametrize("frame", ["world", "body"])
def test_unchecked_symmetry_gives_the_same_result_and_still_refuses_non_finite(frame):
    """check_symmetry=False (what crlb.evaluate uses on fisher_blocks): the dense inverse, and
    the checked call's result bit for bit; a non-finite value is still refused."""
    from crlb import fisher_blocks, handed_block_covariances, node_block_covariances
    from crlb.marginals import dense_node_covariances

    model = SensorModel(camera_frame=frame)
    g = planned_graph(boustrophedon_states(0.4, 0.5, 150, 5.0), model)
    reference = dense_node_covariances(fisher_information(g, model))
    pattern, values = fisher_blocks(g, model)
    for ordering in ("levels", "dissection"):
        C = node_block_covariances(pattern, values, ordering=ordering, check_symmetry=False)
        assert rel_err(C, reference) < 1e-8
        np.testing.assert_array_equal(C, node_block_covariances(pattern, values, ordering=ordering))
        H = handed_block_covariances([pattern, values.copy()], ordering=ordering, check_symmetry=False)
        np.testing.assert_array_equal(H, C)
    bad = values.copy()
    bad[3, 1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        node_block_covariances(pattern, bad, check_symmetry=False)
    with pytest.raises(ValueError, match="non-finite"):
        handed_block_covariances([pattern, bad], check_symmetry=False)


@pytest.mark.e2e
def test_bad_blocks_stop_the_ordering_begun_beside_their_check(monkeypatch):
    """The checks of handed blocks run while METIS orders the graph in a forked child: a
    block that fails them raises as before, and leaves no child behind."""
    import multiprocessing

    from crlb import fisher_blocks, node_block_covariances
    from crlb.metis_process import FORK_FROM_NNZ

    model = SensorModel()
    g = planned_graph(boustrophedon_states(0.2, 0.5, 14_000, 30.0), model)
    pattern, values = fisher_blocks(g, model)
    assert pattern.graph.nnz >= FORK_FROM_NNZ                 # METIS runs in a child for this graph
    started = []
    real = marginals._TreeChoice.__init__

    def spy(self, *args, **kwargs):
        real(self, *args, **kwargs)
        started.append(self.metis is not None and self.metis._process is not None)

    monkeypatch.setattr(marginals._TreeChoice, "__init__", spy)
    off = np.flatnonzero(pattern.row != pattern.indices)[len(pattern.indices) // 3]
    values[off, 0, 1] += 1e-3 * np.abs(values).max()
    with pytest.raises(ValueError, match="not symmetric"):
        node_block_covariances(pattern, values, ordering="dissection")
    assert started == [True]
    assert not [p for p in multiprocessing.active_children() if p.name == "crlb-metis"]
