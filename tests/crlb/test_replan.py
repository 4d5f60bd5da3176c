"""Re-plan: pattern estimation, node removal with merged odometry, budget re-use, and
the monotonicity of the CRLB under removal of camera information."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crlb import PoseGraph, SensorModel, planned_graph
from crlb.fisher import fisher_information
from crlb.marginals import dense_node_covariances
from crlb.pattern import estimate_pattern
from crlb.replan import odometry_rate, replan


def lawnmower(d: float, h: float, length: float, lines: int, *, angle: float = 0.0,
              jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """Boustrophedon node states (hand-built, independent of the code under test)."""
    pts = []
    for k in range(lines):
        xs = np.arange(0.0, length + 1e-9, d)
        yaw = 0.0
        if k % 2:
            xs, yaw = xs[::-1], np.pi
        pts += [(x, k * h, yaw) for x in xs]
    s = np.array(pts)
    s[:, :2] += np.random.default_rng(seed).normal(0.0, jitter, (len(s), 2))
    c, sn = np.cos(angle), np.sin(angle)
    xy = s[:, :2] @ np.array([[c, sn], [-sn, c]])
    return np.column_stack([xy, s[:, 2] + angle])


MODEL = SensorModel()


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.0])
def test_pattern_recovers_d_h_length_and_axis(angle: float) -> None:
    s = lawnmower(0.3, 0.6, 10.0, 5, angle=angle, jitter=0.01, seed=1)
    p = estimate_pattern(s[:, :2])
    assert p.kind == "boustrophedon"
    assert len(p.lines) == 5
    assert p.spacing_h_m == pytest.approx(0.6, abs=0.02)
    assert p.spacing_d_m == pytest.approx(0.3, abs=0.02)
    assert p.line_length_m == pytest.approx(9.9, abs=0.1)
    assert abs(abs(np.dot(p.axis, [np.cos(angle), np.sin(angle)])) - 1) < 1e-3


def test_pattern_wider_than_long_survey() -> None:
    # 20 lines 0.8 m apart (16 m wide) of 5 m: PCA of positions would pick the cross axis.
    p = estimate_pattern(lawnmower(0.25, 0.8, 5.0, 20)[:, :2])
    assert p.kind == "boustrophedon"
    assert abs(p.axis[0]) == pytest.approx(1.0, abs=1e-6)
    assert p.spacing_h_m == pytest.approx(0.8, abs=1e-6)


def test_non_boustrophedon_extends_along_last_leg() -> None:
    t = np.linspace(0, 1.5 * np.pi, 80)
    s = np.column_stack([5 * np.cos(t), 5 * np.sin(t), t + np.pi / 2])   # an arc
    g = planned_graph(s, MODEL)
    mask = np.zeros(len(s), bool)
    mask[20:30] = True
    r = replan(g, mask, MODEL)
    assert r.pattern.kind == "last-leg"
    assert any("not a boustrophedon" in w for w in r.warnings)
    assert r.added_nodes == 10 and r.graph.n_nodes == len(s)
    ext = r.graph.positions[r.source < 0]
    tangent = np.array([np.cos(t[-1] + np.pi / 2), np.sin(t[-1] + np.pi / 2)])
    # extension leaves the arc's end roughly tangentially (last-leg chord direction)
    v = ext[-1] - s[-1, :2]
    assert np.dot(v / np.linalg.norm(v), tangent) > 0.9


def test_replan_removes_region_and_reuses_budget() -> None:
    s = lawnmower(0.3, 0.6, 10.0, 4)
    g = planned_graph(s, MODEL)
    box = (3.0, 0.3, 5.0, 1.5)
    mask = (s[:, 0] > box[0]) & (s[:, 0] < box[2]) & (s[:, 1] > box[1]) & (s[:, 1] < box[3])
    x0, y0, x1, y1 = box
    r = replan(g, mask, MODEL, regions=[np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])])
    assert r.removed_nodes == mask.sum() == 12
    assert r.added_nodes == 12 and r.graph.n_nodes == g.n_nodes
    np.testing.assert_array_equal(np.sort(r.removed), np.flatnonzero(mask))
    kept_pos = r.graph.positions[r.source >= 0]
    assert not np.any((kept_pos[:, 0] > 3) & (kept_pos[:, 0] < 5) & (kept_pos[:, 1] > 0.3)
                      & (kept_pos[:, 1] < 1.5))
    # No predicted link touches the removed stretch; extension follows the pattern:
    # the 4th line (y = 1.8, heading west) ends at x = 0, then turn north by h, line 5 east.
    ext = r.graph.positions[r.source < 0]
    assert np.all(ext[:, 1] >= 1.8 - 1e-9) and np.all(ext[:, 1] <= 2.4 + 1e-9)
    np.testing.assert_allclose(np.diff(np.concatenate([[0.0], np.cumsum(
        np.linalg.norm(np.diff(np.vstack([s[-1, :2], ext]), axis=0), axis=1))])), 0.3, atol=0.09)
    on_line5 = ext[np.isclose(ext[:, 1], 2.4)]
    assert len(on_line5) >= 8 and np.all(np.diff(on_line5[:, 0]) > 0)
    # Merged odometry: across the removed stretch the covariance is the sum of the legs'.
    kept = np.flatnonzero(~mask)
    gap = int(np.flatnonzero(np.diff(kept) > 1)[0])
    a, b = kept[gap], kept[gap + 1]
    expected = g.odometry_cov[a:b].sum(axis=0)
    np.testing.assert_allclose(r.graph.odometry_cov[gap], expected, rtol=1e-12)
    # Waypoints: camera goes off at the region and on after it; extension waypoints last.
    assert (~r.waypoint_camera).sum() == 2
    assert r.waypoint_segment[-1] == "extension"
    # Area gained: the extension reaches y = 2.4, beyond the flown 1.8.
    assert r.graph.positions[:, 1].max() > s[:, 1].max() + 0.5


def test_replan_no_featureless_is_identity() -> None:
    s = lawnmower(0.3, 0.6, 6.0, 3)
    g = planned_graph(s, MODEL)
    r = replan(g, np.zeros(len(s), bool), MODEL)
    assert r.removed_nodes == r.added_nodes == 0
    np.testing.assert_allclose(r.graph.states, g.states)
    np.testing.assert_array_equal(r.graph.camera_links, g.camera_links)
    np.testing.assert_allclose(r.graph.odometry_cov, g.odometry_cov)


def test_odometry_rate_matches_model() -> None:
    s = lawnmower(0.3, 0.6, 6.0, 3)
    g = planned_graph(s, MODEL)
    # planned legs: var = sigma_v^2 * tau * leg / speed  ->  rate = sigma_v^2 tau / speed
    assert odometry_rate(g) == pytest.approx(MODEL.sigma_v ** 2 * MODEL.dvl_period / MODEL.speed)


def test_with_predicted_links_counts_pairs_by_brute_force() -> None:
    s = lawnmower(0.3, 0.6, 4.0, 3)
    g = planned_graph(s, MODEL, camera_mask=np.zeros(len(s), bool)).with_predicted_links(MODEL)
    d = np.linalg.norm(s[:, None, :2] - s[None, :, :2], axis=2)
    iu = np.triu_indices(len(s), 1)
    assert len(g.camera_links) == int(np.sum(d[iu] < MODEL.c_thresh))


# ------------------------------------------------------------------ monotonicity property

def _dense_cov(graph: PoseGraph, model: SensorModel) -> np.ndarray:
    return dense_node_covariances(fisher_information(graph, model))


_BASE = planned_graph(lawnmower(0.35, 0.5, 3.5, 3), SensorModel(sigma_floor=0.05 * np.pi / 180))
_BASE_COV = _dense_cov(_BASE, SensorModel(sigma_floor=0.05 * np.pi / 180))


@pytest.mark.e2e
@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.data())
def test_removing_camera_information_never_lowers_a_bound(data: st.DataObject) -> None:
    model = SensorModel(sigma_floor=0.05 * np.pi / 180)
    g = _BASE
    k = len(g.camera_links)
    drop_links = np.array(data.draw(st.lists(st.booleans(), min_size=k, max_size=k)), bool)
    drop_nodes = np.array(data.draw(st.lists(st.booleans(), min_size=g.n_nodes,
                                             max_size=g.n_nodes)), bool)
    drop_nodes[0] = False
    g1 = g.with_camera_links(g.camera_links[~drop_links], g.camera_sigma[~drop_links])
    g1 = g1.subgraph(~drop_nodes)        # nodes' camera measurements gone, odometry kept
    c0, c1 = _BASE_COV, _dense_cov(g1, model)
    # S1 - S0 is PSD on every node's xy block (Loewner order), so no std goes down.
    for i in range(g.n_nodes):
        diff = c1[i, :2, :2] - c0[i, :2, :2]
        scale = np.abs(c0[i, :2, :2]).max()
        assert np.linalg.eigvalsh(0.5 * (diff + diff.T)).min() >= -1e-7 * scale


def test_removed_tail_is_flown_through_before_the_extension() -> None:
    s = lawnmower(0.3, 0.6, 6.0, 3)
    g = planned_graph(s, MODEL)
    n = len(s)
    mask = np.zeros(n, bool)
    mask[-5:] = True
    r = replan(g, mask, MODEL)
    assert r.removed_nodes == r.added_nodes == 5
    k = n - 5                       # kept nodes 0..k-1; first extension edge is (k-1, k)
    first_ext = r.graph.positions[k]
    leg = np.linalg.norm(first_ext - s[-1, :2])
    expected = g.odometry_cov[k - 1:].sum(axis=0) + odometry_rate(g) * leg * np.eye(2)
    np.testing.assert_allclose(r.graph.odometry_cov[k - 1], expected, rtol=1e-12)
    np.testing.assert_array_equal(r.graph.odometry_edges[k - 1], [k - 1, k])
    # waypoints: camera off from the first removed node, on again at the first extension node
    seg = np.array(r.waypoint_segment)
    flown_cam = r.waypoint_camera[seg == "flown"]
    assert not flown_cam[-1] and not flown_cam[-2]
    first_ext = np.flatnonzero(seg == "extension")[0]
    assert r.waypoint_camera[first_ext]
    np.testing.assert_allclose(r.waypoints[first_ext], r.graph.positions[k])


def test_cross_track_links_by_path_distance() -> None:
    from crlb.replan import cross_track

    s = lawnmower(0.3, 0.6, 3.0, 2)         # 11 nodes per line, 3 m lines
    links = np.array([[0, 1], [0, 3], [0, 21], [10, 11], [5, 16]])
    # path distances: 0.3, 0.9, 6.0+0.6 (line + turn), 0.6 (the turn), 3.3
    np.testing.assert_array_equal(cross_track(s, links, 2.0), [False, False, True, False, True])


def test_a_track_with_no_direction_is_not_extended() -> None:
    """A vehicle that never moved (every node at one place): nothing to continue along, so the
    saved nodes are not spent, with a warning, instead of an error."""
    s = np.zeros((10, 3))
    g = PoseGraph(s, np.column_stack([np.arange(9), np.arange(1, 10)]), np.tile(np.eye(2) * 1e-4, (9, 1, 1)),
                  np.full(10, np.radians(1.0)))
    mask = np.zeros(10, bool)
    mask[3:6] = True
    r = replan(g, mask, MODEL)
    assert r.removed_nodes == 3 and r.added_nodes == 0 and r.graph.n_nodes == 7
    assert any("not spent" in w for w in r.warnings)
    assert np.all(np.isfinite(r.graph.odometry_cov))
