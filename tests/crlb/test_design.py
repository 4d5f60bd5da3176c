"""crlb.design and the paper reproduction (Table I, Fig. 5; docs/model.md).

What must hold: Table I areas, H better than G on both axes, the jump once h
exceeds C_thresh, every max std within a factor 5 of the paper's. Absolute
uncertainties are explained by the odometry scale floor, checked here against
an independent derivation (scale-only information of the odometry).
"""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from crlb import SensorModel, fisher_information, planned_graph
from crlb.design import SweepResult, best_plan, evaluate_plan, pareto_front, sweep
from crlb.marginals import dense_node_covariances
from crlb.metrics import xy_std
from crlb.survey import boustrophedon

SARATOGA = SensorModel(scene_depth=1.5)            # every other field: the paper's stated noise
TABLE_I = {"G": (0.2, 0.5, 0.0141, 89.4), "H": (0.45, 0.3, 0.0103, 132.6), "I": (0.5, 0.6, 0.0448, 293.5)}
FIG5_DEPTH = 1.0        # the paper does not state Fig. 5's depth: 1 m (normalised units = metres)
FIG5_LINE = 3.0         # Fig. 5 trackline length (scene depths): plan C's area 10.4 needs L = 3


@pytest.fixture(scope="module")
def table_i():
    return {name: evaluate_plan(d, h, 1060, SARATOGA, line_length=30.0)
            for name, (d, h, _, _) in TABLE_I.items()}


def test_table_i_areas(table_i):
    for name, (_, _, _, area) in TABLE_I.items():
        assert table_i[name].area_m2 == pytest.approx(area, rel=0.01), name


def test_h_beats_g(table_i):
    assert table_i["H"].max_std_m < table_i["G"].max_std_m
    assert table_i["H"].area_m2 > table_i["G"].area_m2


def test_within_factor_five_of_paper(table_i):
    for name, (_, _, paper, _) in TABLE_I.items():
        ratio = table_i[name].max_std_m / paper
        assert 0.2 < ratio < 5.0, (name, ratio)
    c = _fig5_plan(0.7, 0.5)
    assert 0.2 < (c.max_std_m / FIG5_DEPTH) / 0.017 < 5.0
    assert c.area_m2 / FIG5_DEPTH ** 2 == pytest.approx(10.4, rel=0.01)


def _scale_floor(d, h, nodes, model, line_length):
    """Independent lower bound: a camera that fixes the shape perfectly leaves only the
    scale s, known from odometry alone: var(s) = 1 / sum_i D_i^T Sigma_i^-1 D_i over legs
    D_i; a node at R from node 0 then has std R * sqrt(var(s))."""
    s = boustrophedon(d, h, nodes, line_length=line_length)
    legs = np.diff(s[:, :2], axis=0)
    ell = np.linalg.norm(legs, axis=1)
    var_leg = model.sigma_v ** 2 * (ell / model.speed) * model.dvl_period
    var_s = 1.0 / np.sum(ell ** 2 / var_leg)
    R = np.linalg.norm(s[:, :2] - s[0, :2], axis=1).max()
    return R * np.sqrt(var_s), R


def test_table_i_sits_on_the_odometry_scale_floor(table_i):
    model = SARATOGA
    for name, (d, h, _, _) in TABLE_I.items():
        floor, R = _scale_floor(d, h, 1060, model, 30.0)
        got = table_i[name].max_std_m
        assert got >= floor * (1 - 1e-6), name           # a true lower bound
        assert got == pytest.approx(floor, rel=0.01), name  # and the camera nearly reaches it
        # Closed form: R sigma_v sqrt(tau / (v d (n - 1))); equals R sigma_v / (v sqrt(n - 1))
        # only when d = v tau (plan G).
        closed = R * model.sigma_v * np.sqrt(model.dvl_period / (model.speed * d * 1059))
        assert closed == pytest.approx(floor, rel=0.01), name


def _fig5_plan(d, h):
    z = FIG5_DEPTH
    return evaluate_plan(d * z, h * z, 40, SensorModel(scene_depth=z), line_length=FIG5_LINE * z)


def test_fig5_jump_once_h_exceeds_c_thresh():
    ct = SensorModel(scene_depth=FIG5_DEPTH).c_thresh / FIG5_DEPTH      # 0.728 scene depths
    below = _fig5_plan(0.7, 0.6 * ct)
    above = _fig5_plan(0.7, 1.05 * ct)
    assert above.max_std_m >= 2.0 * below.max_std_m


def test_sweep_matches_dense_reference_and_reports_progress():
    model = SensorModel(scene_depth=1.0)
    d, h = [0.3, 0.5], [0.4, 0.6, 0.9]
    calls = []
    res = sweep(d, h, 40, model, line_length=3.0, progress=lambda k, n: calls.append((k, n)))
    assert calls == [(k, 6) for k in range(1, 7)]
    assert res.max_std_m.shape == (3, 2)
    for i, hv in enumerate(h):
        for j, dv in enumerate(d):
            g = planned_graph(boustrophedon(dv, hv, 40, line_length=3.0), model)
            std, det = xy_std(dense_node_covariances(fisher_information(g, model)))
            assert res.max_std_m[i, j] == pytest.approx(std.max(), rel=1e-6)
            assert res.max_det_std_m[i, j] == pytest.approx(det.max(), rel=1e-4)
    with ThreadPoolExecutor(2) as pool:
        res2 = sweep(d, h, 40, model, line_length=3.0, map_fn=pool.map)
    np.testing.assert_allclose(res2.max_std_m, res.max_std_m)


def _synthetic(std, area):
    std, area = np.asarray(std, float), np.asarray(area, float)
    nh, nd = std.shape
    z = np.zeros(std.shape)
    return SweepResult(np.arange(1, nd + 1) * 0.1, np.arange(1, nh + 1) * 0.1, 10, 5.0, None,
                       SensorModel(), std, z, z, area, z.astype(int), np.full(std.shape, "ok", object))


def test_best_plan_and_pareto_against_brute_force():
    rng = np.random.default_rng(7)
    std = rng.uniform(0.01, 0.1, (6, 7))
    area = rng.uniform(10, 100, (6, 7))
    std[2, 3] = np.nan
    res = _synthetic(std, area)
    budget = 0.05
    ok = np.isfinite(std) & (std <= budget)
    b = best_plan(res, budget)
    assert b is not None and b.area_m2 == area[ok].max() and b.max_std_m <= budget
    assert best_plan(res, 0.001) is None
    front = {(p.area_m2, p.max_std_m) for p in pareto_front(res)}
    pts = [(a, s) for a, s in zip(area.ravel(), std.ravel()) if np.isfinite(s)]
    brute = {(a, s) for a, s in pts
             if not any(a2 >= a and s2 <= s and (a2 > a or s2 < s) for a2, s2 in pts)}
    assert front == brute
    areas = [p.area_m2 for p in pareto_front(res)]
    assert areas == sorted(areas)


def test_infeasible_width_cells_are_reported():
    res = sweep([0.1, 0.5], [0.5], 20, SensorModel(), width=5.0)
    assert res.status[0, 0] == "infeasible" and np.isnan(res.max_std_m[0, 0])
    assert res.status[0, 1] == "ok"


@pytest.mark.e2e
def test_process_map_matches_serial_and_restores_env():
    import os

    from crlb.design import process_map

    before = os.environ.get("OPENBLAS_NUM_THREADS")
    model = SensorModel(scene_depth=1.0)
    with process_map(2) as pmap:
        par = sweep([0.3, 0.5], [0.4], 30, model, line_length=3.0, map_fn=pmap)
    ser = sweep([0.3, 0.5], [0.4], 30, model, line_length=3.0)
    np.testing.assert_array_equal(par.max_std_m, ser.max_std_m)
    assert os.environ.get("OPENBLAS_NUM_THREADS") == before


def test_process_map_without_processes_runs_the_cells_here(monkeypatch):
    """A daemonic process (a dask worker) may have no children: the cells run here, with a
    warning, and give the serial sweep's numbers."""
    import multiprocessing
    import types

    from crlb.design import process_map

    monkeypatch.setattr(multiprocessing, "current_process", lambda: types.SimpleNamespace(daemon=True))
    model = SensorModel(scene_depth=1.0)
    with pytest.warns(RuntimeWarning, match="cells run in this process"), process_map(2) as pmap:
        par = sweep([0.3, 0.5], [0.4], 30, model, line_length=3.0, map_fn=pmap)
    assert pmap.mode == "inline"
    np.testing.assert_array_equal(par.max_std_m, sweep([0.3, 0.5], [0.4], 30, model, line_length=3.0).max_std_m)


def test_best_plan_margin_skips_isolated_cells():
    std = np.full((5, 5), 0.2)
    std[0:3, 0:3] = 0.01          # a 3 x 3 block within the budget
    std[4, 4] = 0.01              # an isolated cell with the largest area
    area = np.add.outer(np.arange(5.0), np.arange(5.0))
    res = _synthetic(std, area)
    best = best_plan(res, 0.05)
    assert best is not None and best.area_m2 == 8.0
    robust = best_plan(res, 0.05, margin=1)
    assert robust is not None
    # The block's centre: the largest area whose eight neighbours are in the budget too.
    assert (robust.d, robust.h) == (0.2, 0.2)
