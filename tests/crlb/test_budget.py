"""Endurance budgets of the design sweep (crlb.design.Budget): the node count each spacing
gets from the path a mission time or energy allows, and the plans' areas, checked against
closed forms written out here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb import SensorModel
from crlb.design import Budget, sweep

MODEL = SensorModel(scene_depth=1.5)
L = 30.0


def test_halving_d_doubles_the_node_count_over_the_same_path() -> None:
    b = Budget.for_duration(1059.0, 0.2)                         # 211.8 m of path
    assert b.path_m == pytest.approx(211.8)
    for d in (0.6, 0.3, 0.2, 0.1):
        n, n_half = b.nodes(d), b.nodes(d / 2)
        # n - 1 intervals of d span the path: halving d doubles the intervals, same path
        assert n_half - 1 == 2 * (n - 1)
        assert (n_half - 1) * (d / 2) == pytest.approx((n - 1) * d)
    assert b.nodes(0.2) == 1060                                 # plan G's 1060 images: 1059 x 0.2 m
    # Any spacing: the longest whole number of spacings within the path, images at both ends.
    rng = np.random.default_rng(0)
    for d in rng.uniform(0.05, 3.0, 200):
        n = b.nodes(d)
        assert (n - 1) * d <= b.path_m + 1e-9 and n * d > b.path_m


def test_energy_is_a_duration_and_storage_caps_the_images() -> None:
    e = Budget.for_energy(energy_wh=50.0, power_w=170.0, speed_mps=0.2)
    assert e.duration_s == pytest.approx(3600 * 50 / 170)
    t = Budget.for_duration(3600 * 50 / 170, 0.2)
    assert [e.nodes(d) for d in (0.1, 0.25, 0.7)] == [t.nodes(d) for d in (0.1, 0.25, 0.7)]
    capped = Budget.for_duration(1059.0, 0.2, max_images=500)
    assert capped.nodes(0.2) == 500 and capped.limited_by(0.2) == "images"
    assert capped.nodes(0.5) == 424 and capped.limited_by(0.5) == "path"   # floor(211.8 / 0.5) + 1
    with pytest.raises(ValueError):
        Budget.for_energy(10.0, 0.0, 0.2)


def test_area_depends_only_on_h_and_the_path() -> None:
    # Path P = 211.8 m; every d below divides it, so (n - 1) d = P and k = (P + h) / (L + h):
    # area = L h (k - 1) = L h (P - L) / (L + h), whatever d.
    P = 211.8
    b = Budget.for_duration(P / 0.2, 0.2)
    d = np.array([0.2, 0.3, 0.6])                               # 1059, 706 and 353 spacings
    assert np.allclose(np.round(P / d), P / d)
    h = np.array([0.3, 0.5, 0.9])
    res = sweep(d, h, None, MODEL, line_length=L, budget=b)
    assert res.nodes is None and res.budget is b
    np.testing.assert_array_equal(res.node_counts[0], [round(P / v) + 1 for v in d])
    for i, hv in enumerate(h):
        k = (P + hv) / (L + hv)
        closed = L * hv * (k - 1)
        assert closed == pytest.approx(L * hv * (P - L) / (L + hv))
        np.testing.assert_allclose(res.area_m2[i], closed, rtol=1e-12)


def test_budget_at_plan_g_spacing_is_the_fixed_node_plan() -> None:
    b = Budget.for_duration(1059 * 0.2 / 0.2, 0.2)             # 1060 images at d = 0.2 m
    fixed = sweep([0.2], [0.5], 1060, MODEL, line_length=L)
    budgeted = sweep([0.2, 0.4], [0.5], None, MODEL, line_length=L, budget=b)
    assert budgeted.node_counts[0].tolist() == [1060, 530]
    assert budgeted.max_std_m[0, 0] == pytest.approx(fixed.max_std_m[0, 0], rel=1e-12)
    assert budgeted.area_m2[0, 0] == pytest.approx(fixed.area_m2[0, 0], rel=1e-12)
    p = budgeted.plan(0, 1)
    assert p.nodes == 530 and p.d == 0.4


def test_a_budget_too_short_for_two_images_is_infeasible() -> None:
    b = Budget.for_duration(2.0, 0.2)                           # 0.4 m of path
    res = sweep([0.3, 0.5], [0.5], None, MODEL, line_length=L, budget=b)
    assert res.node_counts[0].tolist() == [2, 1]
    assert res.status[0, 1] == "infeasible" and math.isnan(res.max_std_m[0, 1])
    with pytest.raises(ValueError, match="exactly one of nodes and budget"):
        sweep([0.3], [0.5], 100, MODEL, line_length=L, budget=b)
