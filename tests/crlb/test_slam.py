"""crlb.slam checked independently.

1. Efficiency on a seeded batch of M = 24 missions whose measurements are drawn from the
   model here (tests/support/model_noise.py), both camera frames. The chi-square intervals:
   if the estimator is efficient, the error e of one mission is N(0, S) with S = J^-1 (the
   CRLB, here a dense inverse), so
   - at one node, e_i^T S_i^-1 e_i ~ chi2(2), independent across missions: the batch mean of
     M values is chi2(2M) / M, inside [chi2_{0.005}(2M), chi2_{0.995}(2M)] / M = [1.10, 3.21]
     with probability 0.99 for M = 24 (per-node values of one mission are correlated, so only
     one node per mission counts);
   - over all n nodes with the full 2n x 2n covariance, e^T S_xy^-1 e ~ chi2(2n): the batch
     mean is chi2(2nM) / M, inside [chi2_{0.005}(2nM), chi2_{0.995}(2nM)] / M (about +-6 %
     of 2n here).
   And the ML estimate's RMS error is below the dead reckoning's.
2. The Jacobian against central finite differences of the residuals (both frames, full
   odometry covariances, a node without compass).
3. A two-node case solved by hand.
4. The outlier gate on an injected false link: flagged, and the solution is the ML estimate
   of the remaining links.
5. The heading reference against the normal equations written here; the registration's
   world azimuth against crlb.geometry.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from crlb import PoseGraph, SensorModel, boustrophedon, fisher_information, planned_graph
from crlb.geometry import world_to_body
from crlb.slam import (
    DAMPING_START,
    GraphMeasurements,
    SlamProblem,
    camera_measurements_from_registration,
    expected_false_alarms,
    heading_reference,
    solve,
)

from model_noise import draw, wrap

M_MISSIONS = 24
MODEL = SensorModel()


def mission_plan() -> np.ndarray:
    # 40 nodes, 3 m tracklines 0.5 m apart at 1.5 m altitude (C_thresh 1.09 m): cross-track links.
    return boustrophedon(0.3, 0.5, 40, line_length=3.0)


def measurements(d) -> GraphMeasurements:
    return GraphMeasurements(d.odometry, d.compass, d.camera, d.anchor)


def dense_crlb(graph: PoseGraph, model: SensorModel) -> np.ndarray:
    """The 2n x 2n xy block of J^-1 (test reference: dense inverse)."""
    S = np.linalg.inv(fisher_information(graph, model).toarray())
    xy = np.flatnonzero(np.arange(S.shape[0]) % 3 != 2)
    return S[np.ix_(xy, xy)]


@pytest.mark.e2e
@pytest.mark.parametrize("frame", ["world", "body"])
def test_batch_mean_nees_within_chi_square_interval(frame: str) -> None:
    model = MODEL.with_(camera_frame=frame)
    truth = mission_plan()
    graph = planned_graph(truth, model)
    n = graph.n_nodes
    S = dense_crlb(graph, model)
    Sinv = np.linalg.inv(S)
    last = slice(2 * (n - 1), 2 * n)
    S_last_inv = np.linalg.inv(S[last, last])
    rng = np.random.default_rng(20260101)
    joint, at_last, sq_slam, sq_dr = [], [], 0.0, 0.0
    for _ in range(M_MISSIONS):
        d = draw(truth, graph, model.anchor_information, rng, frame)
        sol = solve(graph, measurements(d), model, start=d.start, gate_sigma=math.inf)
        assert sol.success and sol.status > 0
        e = (sol.states[:, :2] - truth[:, :2]).ravel()
        joint.append(e @ Sinv @ e)
        at_last.append(e[last] @ S_last_inv @ e[last])
        sq_slam += float(e @ e)
        sq_dr += float(np.sum((d.start[:, :2] - truth[:, :2]) ** 2))
    M = M_MISSIONS
    lo, hi = stats.chi2.ppf([0.005, 0.995], 2 * M) / M
    assert (lo, hi) == pytest.approx((1.10, 3.21), abs=0.01)
    assert lo <= np.mean(at_last) <= hi, np.mean(at_last)
    lo_j, hi_j = stats.chi2.ppf([0.005, 0.995], 2 * n * M) / M
    assert lo_j <= np.mean(joint) <= hi_j, (np.mean(joint), lo_j, hi_j)
    assert math.sqrt(sq_slam) < 0.5 * math.sqrt(sq_dr)


@pytest.mark.e2e
def test_gate_on_model_noise_flags_about_the_expected_false_alarms() -> None:
    truth = mission_plan()
    graph = planned_graph(truth, MODEL)
    rng = np.random.default_rng(7)
    flagged = 0
    for _ in range(M_MISSIONS):
        d = draw(truth, graph, MODEL.anchor_information, rng)
        flagged += len(solve(graph, measurements(d), MODEL, start=d.start).outliers)
    # Residuals at the solution have variance <= 1, so the count is at most Poisson with the
    # expected false alarms of independent N(0, 1) rows.
    expected = M_MISSIONS * expected_false_alarms(len(graph.camera_links))
    assert expected == pytest.approx(M_MISSIONS * len(graph.camera_links) * (1 - (1 - 0.0026998) ** 2), rel=1e-3)
    assert flagged <= stats.poisson.ppf(0.999, expected)


def random_graph(rng: np.random.Generator, n: int = 8) -> tuple[PoseGraph, np.ndarray]:
    states = np.column_stack([rng.uniform(0, 1.5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    edges = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    A = rng.normal(size=(n - 1, 2, 2)) * 0.03
    cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(2)           # full SPD covariances
    compass = rng.uniform(0.01, 0.03, n)
    compass[3] = np.inf                                          # a node without compass
    links = np.array([(0, 2), (1, 4), (2, 5), (3, 7), (0, 6), (5, 6)])
    sigma = rng.uniform(1e-3, 1e-2, (len(links), 2))             # [bearing, heading] per link
    return PoseGraph(states, edges, cov, compass, links, sigma), states


@pytest.mark.parametrize("chunk", [65_536, 4])
@pytest.mark.parametrize("frame", ["world", "body"])
def test_jacobian_matches_central_differences(frame: str, chunk: int, monkeypatch) -> None:
    """Also with the links' blocks formed a few at a time (`JACOBIAN_CHUNK_LINKS`)."""
    import crlb.slam as slam

    monkeypatch.setattr(slam, "JACOBIAN_CHUNK_LINKS", chunk)
    rng = np.random.default_rng(3)
    graph, states = random_graph(rng)
    model = MODEL.with_(camera_frame=frame)
    x = (states + rng.normal(scale=0.05, size=states.shape)).ravel()
    d = draw(states, graph, model.anchor_information, rng, frame)
    p = SlamProblem(graph, measurements(d), model)
    Js = p.jacobian(x)
    C = Js.copy()
    C.has_canonical_format = False
    C.sum_duplicates()                       # scipy's own canonical form: nothing to sum or sort
    assert C.nnz == Js.nnz and np.array_equal(C.indices, Js.indices)
    J = Js.toarray()
    assert J.shape == (p.m, x.size)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = h
        fd[:, k] = (p.residuals(x + dx) - p.residuals(x - dx)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6 * np.abs(J).max())


@pytest.mark.parametrize("sr", [None, 0.015])
def test_two_nodes_solved_by_hand(sr: float | None) -> None:
    # Node 0 held by a 1e12 anchor at the origin; node 1 measured by odometry z = (1, 0) with
    # sigma_o, a world azimuth phi with sigma_c, compass c and relative heading dtheta with
    # sigma_r (sigma_c too when the link has one sigma for both components).
    # Positions: with node 1 at r (cos a, sin a), the cost |p - z|^2 / so^2 + (a - phi)^2 / sc^2
    # has r = cos a and then sin^2 a / so^2 + (a - phi)^2 / sc^2, stationary where
    # (sc^2 / so^2) sin(2a) / 2 + a - phi = 0. Headings: theta_0 = 0 and theta_1 the weighted
    # mean of c_1 and theta_0 + dtheta.
    so, sc, sh, phi, dtheta, c1 = 0.05, 0.01, 0.02, 0.1, 0.25, 0.3
    link_sigma = np.array([sc]) if sr is None else np.array([[sc, sr]])
    sr = sc if sr is None else sr
    model = MODEL.with_(anchor_information=1e12)
    graph = PoseGraph(np.zeros((2, 3)) + [[0, 0, 0], [1, 0, 0]], np.array([[0, 1]]),
                      np.array([so ** 2 * np.eye(2)]), np.array([sh, sh]), np.array([[0, 1]]), link_sigma)
    z = GraphMeasurements(np.array([[1.0, 0.0]]), np.array([0.0, c1]), np.array([[phi, dtheta]]),
                          np.array([0.0, 0.0, 0.0]))
    sol = solve(graph, z, model, gate_sigma=math.inf)
    a = optimize.brentq(lambda a: (sc ** 2 / so ** 2) * math.sin(2 * a) / 2 + a - phi, 0.0, phi, xtol=1e-15)
    assert a == pytest.approx(0.1 - 0.02 * math.sin(0.192), abs=1e-5)   # the azimuth gives a little
    np.testing.assert_allclose(sol.states[0], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(sol.states[1, :2], math.cos(a) * np.array([math.cos(a), math.sin(a)]),
                               atol=1e-8)
    theta1 = (c1 / sh ** 2 + dtheta / sr ** 2) / (1 / sh ** 2 + 1 / sr ** 2)
    assert sol.states[1, 2] == pytest.approx(theta1, abs=1e-9)
    # The cost is the minimum of the hand-reduced cost plus the heading terms.
    cost = 0.5 * (math.sin(a) ** 2 / so ** 2 + (a - phi) ** 2 / sc ** 2
                  + (theta1 - c1) ** 2 / sh ** 2 + (theta1 - dtheta) ** 2 / sr ** 2)
    assert sol.cost == pytest.approx(cost, rel=1e-6)
    assert sol.dof == 2 + 2 + 2 + 3 - 6
    np.testing.assert_allclose(sol.camera_residual, [[(a - phi) / sc, (theta1 - dtheta) / sr]], rtol=1e-5)


def test_false_link_is_flagged_and_left_out() -> None:
    truth = mission_plan()
    graph = planned_graph(truth, MODEL)
    rng = np.random.default_rng(11)
    d = draw(truth, graph, MODEL.anchor_information, rng)
    # A false registration between nodes 1.2 m apart: azimuth 0.4 rad and relative heading
    # 0.1 rad off, claimed at 0.02 deg.
    i, j = 5, 25
    dxy = truth[j, :2] - truth[i, :2]
    false_meas = [math.atan2(dxy[1], dxy[0]) + 0.4, truth[j, 2] - truth[i, 2] + 0.1]
    links = np.vstack([graph.camera_links, [i, j]])
    bad = len(links) - 1
    g2 = graph.with_camera_links(links, np.vstack([graph.camera_sigma, [math.radians(0.02)] * 2]))
    z2 = GraphMeasurements(d.odometry, d.compass, np.vstack([d.camera, false_meas]), d.anchor)
    gated = solve(g2, z2, MODEL, start=d.start)
    assert bad in gated.outliers and len(gated.outliers) <= 3
    assert gated.link_residual[bad] > 100
    # The gated estimate is the ML estimate of the links it kept.
    keep = np.setdiff1d(np.arange(len(links)), gated.outliers)
    g3 = g2.with_camera_links(links[keep], g2.camera_sigma[keep])
    z3 = GraphMeasurements(d.odometry, d.compass, z2.camera_rad[keep], d.anchor)
    clean = solve(g3, z3, MODEL, start=d.start, gate_sigma=math.inf)
    std = np.sqrt(np.diag(dense_crlb(g3, MODEL))).reshape(-1, 2)
    assert np.max(np.abs(gated.states[:, :2] - clean.states[:, :2]) / std) < 1e-3
    # Without the gate the false link drags the estimate many sigma away.
    raw = solve(g2, z2, MODEL, start=d.start, gate_sigma=math.inf)
    assert np.max(np.abs(raw.states[:, :2] - truth[:, :2]) / std) > 10 * np.max(
        np.abs(clean.states[:, :2] - truth[:, :2]) / std)


def test_heading_reference_is_the_compass_and_link_least_squares() -> None:
    # Headings across the +-pi cut: the normal equations on unwrapped values, written here.
    true = np.array([np.pi - 0.02, -np.pi + 0.03, np.pi - 0.05, -np.pi + 0.01])
    c = wrap(true + [0.010, -0.020, 0.015, 0.0])
    sh = np.array([0.02, 0.02, 0.03, np.inf])                    # node 3: no compass
    links = np.array([[0, 1], [1, 2], [0, 2], [2, 3]])
    sig = np.array([0.002, 0.004, 0.003, 0.001])
    rel = wrap(true[links[:, 1]] - true[links[:, 0]] + [0.001, -0.002, 0.0, 0.0005])
    g = PoseGraph(np.zeros((4, 3)), np.zeros((0, 2)), np.zeros((0, 2, 2)), sh, links, sig)
    ref = heading_reference(g, c, rel)
    u = np.unwrap(true)                                          # continuous unknowns
    H = np.zeros((3 + 4, 4))
    b = np.zeros(7)
    for k in range(3):
        H[k, k] = 1 / sh[k]
        b[k] = (u[k] + wrap(c[k] - true[k])) / sh[k]
    for k, (i, j) in enumerate(links):
        H[3 + k, i], H[3 + k, j] = -1 / sig[k], 1 / sig[k]
        b[3 + k] = (u[j] - u[i] + wrap(rel[k] - wrap(true[j] - true[i]))) / sig[k]
    expected = np.linalg.lstsq(H, b, rcond=None)[0]
    np.testing.assert_allclose(wrap(ref - expected), 0, atol=1e-12)
    # A linked pair without any compass has no absolute heading: its lowest node keeps the
    # value given (its own gauge) and the other follows the link.
    g_free = PoseGraph(np.zeros((2, 3)), np.zeros((0, 2)), np.zeros((0, 2, 2)), np.full(2, np.inf),
                       np.array([[0, 1]]), np.array([0.01]))
    np.testing.assert_allclose(heading_reference(g_free, np.array([0.3, -2.0]), np.array([0.1])), [0.3, 0.4],
                               atol=1e-12)


def test_world_azimuth_of_a_registration() -> None:
    # Heading north, node j due east: j is to the right (starboard), bearing -pi/2 in FLU,
    # and the world azimuth is 0 (east).
    z = camera_measurements_from_registration(np.array([-np.pi / 2]), np.array([0.2]), np.array([np.pi / 2]))
    np.testing.assert_allclose(z, [[0.0, 0.2]], atol=1e-15)
    # Any states: bearing from the body-frame offset (crlb.geometry) plus the heading is atan2.
    rng = np.random.default_rng(5)
    xi, xj = rng.uniform(-2, 2, (50, 2)), rng.uniform(-2, 2, (50, 2))
    th = rng.uniform(-np.pi, np.pi, 50)
    body = world_to_body(xj - xi, th)
    az = camera_measurements_from_registration(np.arctan2(body[:, 1], body[:, 0]), np.zeros(50), th)[:, 0]
    np.testing.assert_allclose(wrap(az - np.arctan2(*(xj - xi).T[::-1])), 0, atol=1e-12)
    body_frame = camera_measurements_from_registration(np.array([0.3]), np.array([0.0]), np.array([1.0]), frame="body")
    assert body_frame[0, 0] == pytest.approx(0.3)


def test_bad_measurements_raise_and_an_unmeasured_heading_gets_its_own_gauge() -> None:
    rng = np.random.default_rng(1)
    graph, states = random_graph(rng)
    d = draw(states, graph, MODEL.anchor_information, rng)
    with pytest.raises(ValueError, match="camera_rad has shape"):
        solve(graph, GraphMeasurements(d.odometry, d.compass, d.camera[:-1], d.anchor), MODEL)
    # Node 3 has no compass; without links nothing measures its heading: it is held at its
    # start (a gauge of its own), and the rest is what odometry and compass alone give: the
    # chain's positions from the anchor (each edge measured once, so fitted exactly), each
    # heading its compass, node 0's the two priors' weighted mean.
    free = graph.with_camera_links(np.zeros((0, 2)), np.zeros(0))
    start = d.start.copy()
    start[3, 2] = 0.7
    sol = solve(free, GraphMeasurements(d.odometry, d.compass, np.zeros((0, 2)), d.anchor), MODEL, start=start)
    assert sol.gauges.tolist() == [3 * 3 + 2]
    xy = d.anchor[:2] + np.vstack([np.zeros(2), np.cumsum(d.odometry, axis=0)])
    np.testing.assert_allclose(sol.states[:, :2], xy, atol=1e-9)
    w0, wc = MODEL.anchor_information, 1 / graph.compass_sigma[0] ** 2
    heading = np.where(np.isfinite(graph.compass_sigma), d.compass, 0.7)
    heading[0] = (w0 * d.anchor[2] + wc * d.compass[0]) / (w0 + wc)
    np.testing.assert_allclose(wrap(sol.states[:, 2] - heading), 0, atol=1e-9)


def test_a_graph_with_a_detached_part_and_an_unobserved_direction_is_solved() -> None:
    """Nodes 0-3 (odometry, compass, links), 4-7 joined to them by one camera link only (its
    slide along that link is observed by nothing: the information is singular and the
    factorisation needs damping), 8-10 joined to nothing (their own gauge, held at node 8's
    start). Measurements without noise: the solution fits every one of them exactly, the
    anchored part is the truth, and the detached part is the truth moved to node 8's start."""
    rng = np.random.default_rng(4)
    n = 11
    truth = np.column_stack([rng.uniform(0, 2, (n, 2)), rng.uniform(-1, 1, n)])
    edges = np.array([(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (6, 7), (8, 9), (9, 10)])
    cov = np.tile(1e-4 * np.eye(2), (len(edges), 1, 1))
    links = np.array([(0, 2), (1, 3), (3, 4), (4, 6), (5, 7)])
    graph = PoseGraph(truth, edges, cov, np.full(n, 0.02), links, np.full(len(links), 1e-3))
    e, c = edges, links
    odometry = truth[e[:, 1], :2] - truth[e[:, 0], :2]
    dxy = truth[c[:, 1], :2] - truth[c[:, 0], :2]
    camera = np.column_stack([np.arctan2(dxy[:, 1], dxy[:, 0]), truth[c[:, 1], 2] - truth[c[:, 0], 2]])
    z = GraphMeasurements(odometry, truth[:, 2], camera, truth[0])
    start = truth + np.column_stack([rng.normal(0, 0.02, (n, 2)), rng.normal(0, 0.01, n)])
    sol = solve(graph, z, MODEL, start=start, gate_sigma=math.inf)
    assert sol.gauges.tolist() == [3 * 8, 3 * 8 + 1]
    assert sol.damping > 0
    assert sol.cost < 1e-12
    np.testing.assert_allclose(sol.states[:4], truth[:4], atol=1e-7)
    np.testing.assert_allclose(sol.states[8:, :2], truth[8:, :2] - truth[8, :2] + start[8, :2], atol=1e-7)


@pytest.mark.parametrize("coupled", [False, True])
def test_preconditioner_is_a_square_root_of_the_inverse_information(coupled: bool) -> None:
    """M^T A M = I (so M M^T = A^-1) with A = J0^T J0, and apply_t is M's transpose, for a
    whitened Jacobian of odometry-like rows between random nodes of a 50-node graph, weights
    over four orders of magnitude, a compass per node and an anchored first position. With
    rows that couple positions to headings (one factor over all dofs) and without (xy and
    theta factorised apart)."""
    import scipy.sparse as sp

    from crlb.slam import _Preconditioner

    rng = np.random.default_rng(7 + coupled)
    n = 50
    pairs = np.vstack([np.column_stack([np.arange(n - 1), np.arange(1, n)]), rng.integers(0, n, (120, 2))])
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    entries: list[tuple[int, int, float]] = []                    # (row, dof, value)

    def row(dofs: list[int], coef: list[float]) -> None:
        r, w = (entries[-1][0] + 1 if entries else 0), 10.0 ** rng.uniform(-2, 0)
        entries.extend((r, d, w * c) for d, c in zip(dofs, coef))

    for i, j in pairs:
        for a in (0, 1, 2):                                      # x, y and heading differences
            row([3 * i + a, 3 * j + a], [-1.0, 1.0])
        if coupled:                                              # an azimuth-like row in the body frame
            row([3 * i, 3 * i + 1, 3 * j, 3 * j + 1, 3 * i + 2], list(rng.standard_normal(5)))
    for dof in [0, 1, *range(2, 3 * n, 3)]:                     # anchor position, one compass per node
        row([dof], [1.0])
    r, c, v = (np.array(x) for x in zip(*entries))
    J0 = sp.csr_matrix((v, (r, c)), shape=(r.max() + 1, 3 * n))
    pre = _Preconditioner(lambda: J0)
    assert len(pre.blocks) == (1 if coupled else 2)
    eye = np.eye(3 * n)
    M = np.column_stack([pre.apply(eye[:, k]) for k in range(3 * n)])
    Mt = np.column_stack([pre.apply_t(eye[:, k]) for k in range(3 * n)])
    A = (J0.T @ J0).toarray()
    np.testing.assert_allclose(M.T @ A @ M, eye, atol=1e-9)
    np.testing.assert_allclose(Mt, M.T, rtol=1e-12, atol=1e-14 * np.abs(M).max())
    # A factorisation with links left out (an outlier round) reuses the first analysis.
    analyses: dict = {}
    _Preconditioner(lambda: J0, analyses)
    first = dict(analyses)
    keep = np.ones(J0.shape[0], dtype=bool)
    keep[rng.choice(J0.shape[0] - 3 * n, 30, replace=False)] = False
    J1 = J0[np.flatnonzero(keep)]
    pre1 = _Preconditioner(lambda: J1, analyses)
    assert all(analyses[name] is first[name] for name in first)
    M1 = np.column_stack([pre1.apply(eye[:, k]) for k in range(3 * n)])
    np.testing.assert_allclose(M1.T @ (J1.T @ J1).toarray() @ M1, eye, atol=1e-9)


def test_a_singular_information_is_damped_as_levenberg_marquardt_does() -> None:
    """Relative rows only (no anchor, no compass): every state is measured, so no diagonal is
    zero, but a common shift of all nodes is free, so A itself does not factorise (a damping
    is only tried then). The factor is that of A + lambda diag(A), lambda the first of
    DAMPING_START x 100^k that factorises (M^T (A + lambda diag A) M = I to the precision its
    condition number, about 1 / lambda, allows)."""
    import scipy.sparse as sp

    from crlb.slam import _Preconditioner

    n = 30
    rows, cols, vals = [], [], []
    for r, (i, a) in enumerate((i, a) for i in range(n - 1) for a in range(3)):
        rows += [r, r]
        cols += [3 * i + a, 3 * (i + 1) + a]
        vals += [-1.0, 1.0]
    J0 = sp.csr_matrix((vals, (rows, cols)), shape=(max(rows) + 1, 3 * n))
    pre = _Preconditioner(lambda: J0)
    lam = pre.damping
    assert lam > 0 and np.isclose(math.log(lam / DAMPING_START, 100), round(math.log(lam / DAMPING_START, 100)))
    A = (J0.T @ J0).toarray()
    damped = A + lam * np.diag(np.diag(A))
    eye = np.eye(3 * n)
    M = np.column_stack([pre.apply(eye[:, k]) for k in range(3 * n)])
    np.testing.assert_allclose(M.T @ damped @ M, eye, atol=1e5 * np.finfo(float).eps / lam)
