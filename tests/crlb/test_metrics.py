"""crlb.metrics: xy standard deviations and the coverage area, on hand-derived cases
and against an independent raster estimate."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crlb import (
    FOOTPRINT_AREA_DEFINITION,
    SensorModel,
    evaluate,
    fisher_information,
    footprint_union_area,
    planned_graph,
    xy_std,
)
from crlb.marginals import dense_node_covariances
from crlb.metrics import METRIC_DEFINITION


def rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_xy_std_hand_cases():
    cov = np.zeros((3, 3, 3))
    cov[0, :2, :2] = np.diag([4.0, 1.0])                 # axis-aligned: semi-major 2
    cov[1, :2, :2] = rot(0.7) @ np.diag([9.0, 1.0]) @ rot(0.7).T
    cov[2, :2, :2] = 0.25 * np.eye(2)
    cov[:, 2, 2] = 1e-4                                  # heading does not enter
    std, det_std = xy_std(cov)
    np.testing.assert_allclose(std, [2.0, 3.0, 0.5], rtol=1e-12)
    np.testing.assert_allclose(det_std, [4.0 ** 0.25, 9.0 ** 0.25, 0.5], rtol=1e-12)
    # 2x2 input works as well
    np.testing.assert_allclose(xy_std(cov[:, :2, :2])[0], std, rtol=1e-15)


def lens(r: float, d: float) -> float:
    """Overlap area of two discs of radius r at distance d (textbook formula)."""
    if d >= 2 * r:
        return 0.0
    return 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(4 * r * r - d * d)


def test_area_hand_cases():
    D = 1.0919
    r = D / 2
    circle = np.pi * r * r
    assert footprint_union_area([[3.0, -2.0]], D) == pytest.approx(circle, rel=1e-13)
    assert footprint_union_area([[0, 0], [10, 0]], D) == pytest.approx(2 * circle, rel=1e-13)
    assert footprint_union_area([[0, 0], [D, 0]], D) == pytest.approx(2 * circle, rel=1e-13)  # tangent
    for d in (0.01, 0.3, 0.8, 1.09):
        assert footprint_union_area([[0, 0], [d, 0]], D) == pytest.approx(2 * circle - lens(r, d),
                                                                          rel=1e-12)
    # coincident images count once; a third disc far away adds a full circle
    assert footprint_union_area([[0, 0], [0, 0], [0, 0], [5, 5]], D) == pytest.approx(2 * circle)
    # three collinear discs spaced s: inclusion-exclusion; the outer pair's lens lies
    # inside the middle disc, so the pair and triple terms cancel: 3C - 2 lens(s)
    for s in (0.2, 0.5, 0.7):
        assert footprint_union_area([[0, 0], [s, 0], [2 * s, 0]], D) == pytest.approx(
            3 * circle - 2 * lens(r, s), rel=1e-12)
    assert footprint_union_area(np.zeros((0, 2)), D) == 0.0


def test_area_dense_line_tends_to_stadium():
    # Discs every 1 cm along a 10 m line: the union is a stadium L*D + pi r^2 minus
    # 2 x 1000 scallops; between two discs s apart the boundary dips below the
    # stadium's edge by r - sqrt(r^2 - x^2) ~ x^2 / (2 r): each scallop is s^3 / (24 r).
    D = 1.0
    x = np.arange(0.0, 10.0 + 1e-9, 0.01)
    area = footprint_union_area(np.column_stack([x, np.zeros_like(x)]), D)
    stadium = 10.0 * D + np.pi * 0.25
    assert area == pytest.approx(stadium - 2 * 1000 * 0.01 ** 3 / (24 * 0.5), rel=1e-7)
    assert area < stadium


@pytest.mark.e2e
def test_area_matches_raster_estimate():
    # Independent check: count grid cells whose centre is within r of a node.
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform(0, 3, (40, 2)), [[10.0, 10.0]], rng.normal(6, 0.2, (15, 2))])
    D = 0.8
    h = 0.004
    xs = np.arange(-1, 12, h) + h / 2
    tree = cKDTree(pts)
    inside = 0
    for x0 in np.array_split(xs, 8):                   # rows in chunks to bound memory
        X, Y = np.meshgrid(x0, xs, indexing="ij")
        dist = tree.query(np.column_stack([X.ravel(), Y.ravel()]), distance_upper_bound=D)[0]
        inside += int(np.count_nonzero(dist < D / 2))
    assert footprint_union_area(pts, D) == pytest.approx(inside * h * h, rel=2e-3)


def test_area_is_translation_and_order_invariant():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 4, (200, 2))
    a = footprint_union_area(pts, 1.0)
    assert footprint_union_area(pts[::-1] + [1e4, -3e3], 1.0) == pytest.approx(a, rel=1e-9)
    # (n, 3) states are accepted, theta ignored
    assert footprint_union_area(np.column_stack([pts, rng.uniform(size=200)]), 1.0) == a


def test_area_rejects_bad_input():
    with pytest.raises(ValueError):
        footprint_union_area([[0.0, np.nan]], 1.0)
    with pytest.raises(ValueError):
        footprint_union_area([[0.0, 0.0]], -1.0)
    with pytest.raises(ValueError):
        footprint_union_area([1.0, 2.0], 1.0)


def test_evaluate_one_call():
    model = SensorModel()
    s = np.arange(30) * 0.3
    states = np.column_stack([s, np.zeros(30), np.zeros(30)])
    g = planned_graph(states, model)
    ev = evaluate(g, model)
    ref = dense_node_covariances(fisher_information(g, model))
    std_ref = np.sqrt(np.linalg.eigvalsh(ref[:, :2, :2])[:, -1])
    np.testing.assert_allclose(ev.std_m, std_ref, rtol=1e-8)
    assert ev.max_std_m == pytest.approx(std_ref.max(), rel=1e-8)
    assert ev.max_det_std_m == pytest.approx(
        (np.linalg.det(ref[:, :2, :2]) ** 0.25).max(), rel=1e-6)
    # straight line of discs: stadium-like, between L*D and L*D + pi r^2
    D = model.c_thresh
    L = s[-1]
    assert L * D < ev.area_m2 < L * D + np.pi * D * D / 4
    assert ev.area_definition == FOOTPRINT_AREA_DEFINITION
    assert "union" in FOOTPRINT_AREA_DEFINITION and "C_thresh" in FOOTPRINT_AREA_DEFINITION
    assert "largest eigenvalue" in METRIC_DEFINITION
    # only the nodes that took an image count for the area
    mask = np.zeros(30, dtype=bool)
    mask[0] = True
    ev1 = evaluate(g, model, camera_mask=mask)
    assert ev1.area_m2 == pytest.approx(np.pi * D * D / 4)
