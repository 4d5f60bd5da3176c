"""crlb.fisher checked independently (paper §II.B-C; docs/model.md).

1. The three-node example of §II.C: structure of L_c and L_o + L_h, singular
   without the anchor.
2. J == H^T R^-1 H with H from central finite differences of measurement
   functions written here from the paper (not from crlb), random graphs, both
   camera frames.
3. Monte Carlo: the maximum-likelihood estimate's empirical covariance over
   seeded trials matches J^-1 (the CRLB is tight at low noise).
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import least_squares

from crlb import PoseGraph, SensorModel, boustrophedon, fisher_information, planned_graph
from crlb.sensors import DEG


# ---------------------------------------------------------------- measurement model
def measurements(X: np.ndarray, g: PoseGraph, frame: str) -> np.ndarray:
    """Stacked measurement functions h(X): odometry, compass, camera (paper §II)."""
    X = X.reshape(-1, 3)
    e, c = g.odometry_edges, g.camera_links
    odo = (X[e[:, 1], :2] - X[e[:, 0], :2]).ravel()
    has_compass = np.isfinite(g.compass_sigma)
    compass = X[has_compass, 2]
    az = np.arctan2(X[c[:, 1], 1] - X[c[:, 0], 1], X[c[:, 1], 0] - X[c[:, 0], 0])
    if frame == "body":
        az = az - X[c[:, 0], 2]
    rel = X[c[:, 1], 2] - X[c[:, 0], 2]
    cam = np.stack([az, rel], axis=1).ravel()
    return np.concatenate([odo, compass, cam])


def measurement_jacobian(X: np.ndarray, g: PoseGraph, frame: str) -> np.ndarray:
    """Analytic d h / d X of `measurements` (for the ML solver; checked by FD below)."""
    X = X.reshape(-1, 3)
    n = len(X)
    e, c = g.odometry_edges, g.camera_links
    has_compass = np.flatnonzero(np.isfinite(g.compass_sigma))
    H = np.zeros((2 * len(e) + len(has_compass) + 2 * len(c), 3 * n))
    r = np.arange(len(e))
    for a in range(2):
        H[2 * r + a, 3 * e[:, 0] + a] = -1.0
        H[2 * r + a, 3 * e[:, 1] + a] = 1.0
    o = 2 * len(e)
    H[o + np.arange(len(has_compass)), 3 * has_compass + 2] = 1.0
    o += len(has_compass)
    dx = X[c[:, 1], 0] - X[c[:, 0], 0]
    dy = X[c[:, 1], 1] - X[c[:, 0], 1]
    r2 = dx * dx + dy * dy
    ra = o + 2 * np.arange(len(c))
    H[ra, 3 * c[:, 0]] = dy / r2
    H[ra, 3 * c[:, 0] + 1] = -dx / r2
    H[ra, 3 * c[:, 1]] = -dy / r2
    H[ra, 3 * c[:, 1] + 1] = dx / r2
    if frame == "body":
        H[ra, 3 * c[:, 0] + 2] = -1.0
    H[ra + 1, 3 * c[:, 0] + 2] = -1.0
    H[ra + 1, 3 * c[:, 1] + 2] = 1.0
    return H


def noise_cov(g: PoseGraph) -> np.ndarray:
    """Block-diagonal R matching `measurements`' order."""
    blocks = [c for c in g.odometry_cov]
    blocks += [np.array([[s * s]]) for s in g.compass_sigma[np.isfinite(g.compass_sigma)]]
    blocks += [np.diag([sb * sb, sh * sh]) for sb, sh in g.camera_sigma]     # [bearing, heading] rows
    m = sum(b.shape[0] for b in blocks)
    R = np.zeros((m, m))
    o = 0
    for b in blocks:
        k = b.shape[0]
        R[o:o + k, o:o + k] = b
        o += k
    return R


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def fd_jacobian(f, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Central differences; differences are wrapped to (-pi, pi] so an azimuth on the
    atan2 branch cut (a link pointing exactly west) differentiates correctly. Position
    differences are ~1e-6 and unaffected by the wrap."""
    cols = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = step
        cols.append(_wrap(f(x + dx) - f(x - dx)) / (2 * step))
    return np.stack(cols, axis=1)


def reference_fisher(g: PoseGraph, model: SensorModel) -> np.ndarray:
    H = fd_jacobian(lambda x: measurements(x, g, model.camera_frame), g.states.ravel())
    J = H.T @ np.linalg.solve(noise_cov(g), H)
    J[:3, :3] += model.anchor_information * np.eye(3)        # prior on node 0
    return J


def random_graph(rng: np.random.Generator, n: int) -> PoseGraph:
    pos = np.cumsum(rng.normal(0.0, 0.3, (n, 2)), axis=0)
    theta = rng.uniform(-np.pi, np.pi, n)
    states = np.column_stack([pos, theta])
    edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    A = rng.normal(0.0, 0.02, (n - 1, 2, 2))
    odo_cov = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(2)    # anisotropic, correlated
    compass = rng.uniform(0.5, 2.0, n) * DEG
    compass[rng.random(n) < 0.2] = np.inf                      # some nodes without heading
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 2, n)])
    links = pairs[rng.random(len(pairs)) < 0.3]
    sigma = rng.uniform(0.5, 2.0, (len(links), 2)) * DEG      # a sigma per link and component
    return PoseGraph(states, edges, odo_cov, compass, links, sigma)


# ---------------------------------------------------------------- 1. three nodes (§II.C)
def three_node_graph() -> PoseGraph:
    states = np.array([[0.0, 0.0, 0.1], [0.3, 0.1, 0.2], [0.5, 0.5, -0.3]])
    odo_cov = np.array([[[1e-4, 2e-5], [2e-5, 3e-4]], [[2e-4, 0.0], [0.0, 1e-4]]])
    return PoseGraph(states, np.array([[0, 1], [1, 2]]), odo_cov, np.full(3, 1.0 * DEG),
                     np.array([[1, 2]]), np.array([0.5 * DEG]))


def test_three_node_camera_information_structure():
    model = SensorModel()
    g = three_node_graph()
    only_cam = PoseGraph(g.states, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.full(3, np.inf),
                         g.camera_links, g.camera_sigma)
    Lc = fisher_information(only_cam, model).toarray()
    Lc[:3, :3] -= model.anchor_information * np.eye(3)
    # Nonzero only on the node-2/node-3 blocks (0-based 1, 2), as [[D, -D], [-D, D]].
    assert np.all(Lc[:3, :] == 0) and np.all(Lc[:, :3] == 0)
    D = Lc[3:6, 3:6]
    np.testing.assert_allclose(Lc[3:6, 6:9], -D, rtol=1e-12)
    np.testing.assert_allclose(Lc[6:9, 6:9], D, rtol=1e-12)
    # D from the hand derivative of [atan2(dy, dx), theta_3 - theta_2].
    dx, dy = g.states[2, :2] - g.states[1, :2]
    r2 = dx * dx + dy * dy
    g_i = np.array([[dy / r2, -dx / r2, 0.0], [0.0, 0.0, -1.0]])
    w = 1.0 / g.camera_sigma[0] ** 2
    np.testing.assert_allclose(D, w * g_i.T @ g_i, rtol=1e-12)


def test_three_node_odometry_heading_structure():
    model = SensorModel()
    g = three_node_graph()
    no_cam = g.with_camera_links(np.zeros((0, 2)), np.zeros(0))
    L = fisher_information(no_cam, model).toarray()
    L[:3, :3] -= model.anchor_information * np.eye(3)
    W2, W3 = (np.linalg.inv(c) for c in g.odometry_cov)
    expect = np.zeros((9, 9))
    xy = [np.array([0, 1]), np.array([3, 4]), np.array([6, 7])]
    expect[np.ix_(xy[0], xy[0])] = W2
    expect[np.ix_(xy[0], xy[1])] = expect[np.ix_(xy[1], xy[0])] = -W2
    expect[np.ix_(xy[1], xy[1])] = W2 + W3
    expect[np.ix_(xy[1], xy[2])] = expect[np.ix_(xy[2], xy[1])] = -W3
    expect[np.ix_(xy[2], xy[2])] = W3
    expect[[2, 5, 8], [2, 5, 8]] = 1.0 / (1.0 * DEG) ** 2
    np.testing.assert_allclose(L, expect, rtol=1e-12, atol=1e-9)


def test_three_node_singular_without_anchor():
    model = SensorModel()
    J = fisher_information(three_node_graph(), model).toarray()
    assert np.linalg.matrix_rank(J) == 9
    J[:3, :3] -= model.anchor_information * np.eye(3)
    s = np.linalg.svd(J, compute_uv=False)
    # x and y translations are unobserved (relative measurements only); heading has the compass.
    assert np.sum(s < 1e-9 * s[0]) == 2
    for t in (np.tile([1.0, 0.0, 0.0], 3), np.tile([0.0, 1.0, 0.0], 3)):
        assert np.linalg.norm(J @ t) < 1e-9 * s[0]


# ---------------------------------------------------------------- 2. J == H^T R^-1 H
@pytest.mark.parametrize("frame", ["world", "body"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fisher_equals_finite_difference_information(frame, seed):
    rng = np.random.default_rng(seed)
    g = random_graph(rng, n=9)
    model = SensorModel(camera_frame=frame)
    # the test's analytic Jacobian (used by the Monte Carlo solver) agrees with FD too
    np.testing.assert_allclose(
        measurement_jacobian(g.states, g, frame),
        fd_jacobian(lambda x: measurements(x, g, frame), g.states.ravel()), atol=1e-5, rtol=1e-6)
    J = fisher_information(g, model).toarray()
    ref = reference_fisher(g, model)
    np.testing.assert_allclose(J, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


@pytest.mark.parametrize("frame", ["world", "body"])
def test_fisher_of_planned_graph_equals_finite_differences(frame):
    # The paper's model: gamma^5 camera noise with floor, odometry from leg durations.
    states = np.array([[0.2 * i, 0.0, 0.0] for i in range(6)] + [[1.0, 0.5, np.pi]] +
                      [[1.0 - 0.2 * i, 0.5, np.pi] for i in range(1, 5)])
    model = SensorModel(camera_frame=frame)
    g = planned_graph(states, model)
    assert len(g.camera_links) > 10
    ref = reference_fisher(g, model)
    J = fisher_information(g, model).toarray()
    np.testing.assert_allclose(J, ref, rtol=1e-6, atol=1e-7 * np.abs(ref).max())


# ---------------------------------------------------------------- 3. Monte Carlo
@pytest.mark.e2e
@pytest.mark.parametrize("frame", ["world", "body"])
def test_monte_carlo_ml_covariance_matches_crlb(frame):
    """ML estimates of a 20-node survey: empirical covariance vs J^-1 within 15%."""
    d, h, L = 0.2, 0.5, 1.3           # 20 nodes on 4 short tracklines, nodes spaced d
    s = np.arange(20) * d
    seg = (s // (L + h)).astype(int)
    u = s - seg * (L + h)
    on = u < L
    fwd = seg % 2 == 0
    x = np.where(on, np.where(fwd, u, L - u), np.where(fwd, L, 0.0))
    y = seg * h + np.where(on, 0.0, u - L)
    th = np.where(on, np.where(fwd, 0.0, np.pi), np.pi / 2)
    truth = np.column_stack([x, y, th])
    model = SensorModel(camera_frame=frame)
    g = planned_graph(truth, model)
    assert len(g.camera_links) > 40
    J = fisher_information(g, model).toarray()
    crlb = np.linalg.inv(J)

    z0 = measurements(truth, g, frame)
    # Noise colouring / whitening, block by block (sparse: tiny BLAS calls are slow here).
    odo_chol = np.linalg.cholesky(g.odometry_cov)                       # (m, 2, 2)
    ang_sd = np.concatenate([g.compass_sigma[np.isfinite(g.compass_sigma)],
                             np.column_stack([g.camera_sigma[:, 0], g.camera_sigma[:, 1]]).ravel()])
    chol = sp.block_diag(list(odo_chol) + [sp.diags(ang_sd)], format="csr")
    Winv = sp.block_diag(list(np.linalg.inv(odo_chol)) + [sp.diags(1.0 / ang_sd)], format="csr")
    np.testing.assert_allclose((chol @ chol.T).toarray(), noise_cov(g), atol=1e-18)
    n_odo = 2 * len(g.odometry_edges)
    is_angle = np.arange(len(z0)) >= n_odo
    anchor_sd = 1.0 / np.sqrt(model.anchor_information)
    prior_jac = np.eye(3, truth.size) / anchor_sd

    rng = np.random.default_rng(12345)
    trials = 300
    err = np.empty((trials, truth.size))
    for k in range(trials):
        z = z0 + chol @ rng.standard_normal(len(z0))
        prior = truth[0] + anchor_sd * rng.standard_normal(3)

        def residual(xv: np.ndarray, z: np.ndarray = z, prior: np.ndarray = prior) -> np.ndarray:
            dz = z - measurements(xv, g, frame)
            dz[is_angle] = _wrap(dz[is_angle])
            return np.concatenate([Winv @ dz, (xv[:3] - prior) / anchor_sd])

        def jac(xv: np.ndarray) -> np.ndarray:
            return np.vstack([-Winv @ measurement_jacobian(xv, g, frame), prior_jac])

        sol = least_squares(residual, truth.ravel(), jac=jac, method="lm", xtol=1e-12, ftol=1e-12)
        e = sol.x - truth.ravel()
        e[2::3] = _wrap(e[2::3])
        err[k] = e
    emp = np.cov(err, rowvar=False)
    n = len(truth)
    for i in range(n):
        xy = slice(3 * i, 3 * i + 2)
        std_emp = np.sqrt(np.linalg.eigvalsh(emp[xy, xy])[-1])
        std_crlb = np.sqrt(np.linalg.eigvalsh(crlb[xy, xy])[-1])
        assert std_emp == pytest.approx(std_crlb, rel=0.15), (i, "xy")
        assert np.sqrt(emp[3 * i + 2, 3 * i + 2]) == pytest.approx(
            np.sqrt(crlb[3 * i + 2, 3 * i + 2]), rel=0.15), (i, "theta")
    # Whole covariance: the whitened empirical covariance averages to the identity.
    Lc = np.linalg.cholesky(crlb)
    white = np.linalg.solve(Lc, np.linalg.solve(Lc, emp).T)
    assert np.trace(white) / truth.size == pytest.approx(1.0, rel=0.05)


def test_information_assembled_by_chunks_of_links_is_the_same(monkeypatch) -> None:
    """Long surveys assemble the camera links by chunks (bounded memory): the same pattern and
    values, to rounding, as one assembly, for both camera frames."""
    import crlb.fisher as F

    for frame in ("world", "body"):
        model = SensorModel(camera_frame=frame)
        g = planned_graph(boustrophedon(0.3, 0.5, 120, line_length=3.0), model)
        whole = fisher_information(g, model)
        monkeypatch.setattr(F, "LINKS_PER_CHUNK", 7)
        chunked = fisher_information(g, model)
        monkeypatch.setattr(F, "LINKS_PER_CHUNK", 10 ** 9)
        assert len(g.camera_links) > 5 * 7
        assert chunked.has_canonical_format and chunked.format == "csc"
        np.testing.assert_array_equal(chunked.indptr, whole.indptr)
        np.testing.assert_array_equal(chunked.indices, whole.indices)
        np.testing.assert_allclose(chunked.data, whole.data, rtol=1e-13, atol=0)


def _dense_of_blocks(pattern, values) -> np.ndarray:
    n = pattern.n
    J = np.zeros((3 * n, 3 * n))
    for b, (r, c) in enumerate(zip(pattern.row, pattern.indices)):
        J[3 * r:3 * r + 3, 3 * c:3 * c + 3] += values[b]
    return J


@pytest.mark.parametrize("frame", ["world", "body"])
def test_fisher_blocks_are_the_blocks_of_fisher_information(frame, monkeypatch) -> None:
    """The node blocks summed per pair equal scipy's assembly of the scalar triplets, and
    are exactly symmetric, also by chunks of links, with a node that has no compass and one
    with no links."""
    import crlb.fisher as F
    from crlb.fisher import fisher_blocks
    from crlb.node_blocks import mirror_blocks

    model = SensorModel(camera_frame=frame)
    g = planned_graph(boustrophedon(0.3, 0.5, 120, line_length=3.0), model)
    assert len(g.camera_links) > 5 * 7
    g.compass_sigma[7] = np.inf
    reference = fisher_information(g, model).toarray()
    for chunk in (10 ** 9, 7):
        monkeypatch.setattr(F, "BLOCK_LINKS_PER_CHUNK", chunk)
        pattern, values = fisher_blocks(g, model)
        assert pattern.n == 120 and np.all(pattern.diag >= 0)
        key = pattern.row * pattern.n + pattern.indices
        assert np.all(np.diff(key) > 0)                            # sorted, no repeats
        # exactly symmetric, as crlb.evaluate assumes when it skips the symmetry checks
        mirror = mirror_blocks(pattern.indptr, pattern.indices, pattern.n)
        assert mirror is not None
        np.testing.assert_array_equal(values, np.swapaxes(values[mirror], 1, 2))
        np.testing.assert_allclose(_dense_of_blocks(pattern, values), reference,
                                   rtol=0, atol=1e-13 * np.abs(reference).max())
    lone = PoseGraph(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1]]),
                     np.eye(2)[None] * 0.01, np.full(3, DEG))
    pattern, values = fisher_blocks(lone, model)
    np.testing.assert_allclose(_dense_of_blocks(pattern, values), fisher_information(lone, model).toarray(),
                               rtol=1e-15, atol=0)


def test_fisher_blocks_of_a_single_node() -> None:
    from crlb.fisher import fisher_blocks

    model = SensorModel()
    g = PoseGraph(np.zeros((1, 3)), np.zeros((0, 2), np.int64), np.zeros((0, 2, 2)), np.full(1, DEG))
    pattern, values = fisher_blocks(g, model)
    assert pattern.n == 1 and list(pattern.indices) == [0]
    np.testing.assert_array_equal(values[0], fisher_information(g, model).toarray())
