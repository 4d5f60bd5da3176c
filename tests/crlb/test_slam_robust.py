"""The robust SLAM solve (crlb.slam with crlb.robust) checked independently.

1. Missions drawn from the model (tests/support/model_noise.py) with 2 % of the camera links
   replaced by false registrations (random relative poses: azimuth and relative heading
   uniform on the circle): every false link is flagged, the good links flagged are no more
   than the gate's false alarms allow, and the estimate is the maximum-likelihood estimate
   without the false links (solved here with every good link and no gate), while least
   squares over every link is dragged far off.
2. The robust heading reference names false relative headings.
3. crlb.robust: the chi-square gate's threshold by hand, the robust scale of Gaussian
   samples, and the Cauchy rows against scipy's own Cauchy loss.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from crlb import SensorModel, boustrophedon, planned_graph
from crlb.robust import CauchyRows, chi2_gate, link_chi2, robust_scale
from crlb.slam import GraphMeasurements, expected_false_alarms, robust_heading_reference, solve

from model_noise import draw

MODEL = SensorModel()


def mission(n: int = 200) -> np.ndarray:
    # 200 nodes, 6 m tracklines 0.5 m apart at 1.5 m altitude (C_thresh 1.09 m): cross-track links.
    return boustrophedon(0.3, 0.5, n, line_length=6.0)


def with_false_links(frame: str, seed: int, fraction: float = 0.02):
    model = MODEL.with_(camera_frame=frame)
    truth = mission()
    graph = planned_graph(truth, model)
    rng = np.random.default_rng(seed)
    d = draw(truth, graph, model.anchor_information, rng, frame)
    k = len(graph.camera_links)
    false = np.sort(rng.choice(k, int(round(fraction * k)), replace=False))
    camera = d.camera.copy()
    camera[false] = rng.uniform(-np.pi, np.pi, (len(false), 2))
    return model, truth, graph, d, false, GraphMeasurements(d.odometry, d.compass, camera, d.anchor)


def xy_std(graph, model) -> np.ndarray:
    from crlb import evaluate

    return np.sqrt(np.diagonal(evaluate(graph, model).cov[:, :2, :2], axis1=1, axis2=2))


@pytest.mark.parametrize("frame,seed", [("world", 1), ("world", 2), ("body", 1), ("body", 3)])
def test_every_false_link_is_flagged_and_the_estimate_is_that_without_them(frame: str, seed: int) -> None:
    model, truth, graph, d, false, z = with_false_links(frame, seed)
    sol = solve(graph, z, model, start=d.start)
    assert sol.robust and sol.success
    flagged = set(sol.outliers.tolist())
    assert set(false.tolist()) <= flagged
    good_flagged = len(flagged) - len(false)
    assert good_flagged <= stats.poisson.ppf(0.999, expected_false_alarms(len(graph.camera_links)))
    # The estimate against the ML estimate of every good link (no gate, plain least squares).
    good = np.setdiff1d(np.arange(len(graph.camera_links)), false)
    g_good = graph.with_camera_links(graph.camera_links[good], graph.camera_sigma[good])
    z_good = GraphMeasurements(z.odometry_m, z.compass_rad, z.camera_rad[good], z.anchor)
    oracle = solve(g_good, z_good, model, start=d.start, gate_sigma=math.inf)
    std = xy_std(g_good, model)
    assert np.max(np.abs(sol.states[:, :2] - oracle.states[:, :2]) / std) < 0.5
    # Least squares over every link (no gate) is dragged tens of sigma off the truth.
    raw = solve(graph, z, model, start=d.start, gate_sigma=math.inf)
    assert np.max(np.abs(raw.states[:, :2] - truth[:, :2]) / std) > 10 * np.max(
        np.abs(sol.states[:, :2] - truth[:, :2]) / std)
    # The residuals scatter as the model says: the robust scale is 1 (its floor).
    np.testing.assert_allclose(sol.residual_scale, 1.0, atol=0.05)
    assert sol.link_chi2[false].min() > sol.chi2_gate


def test_the_robust_heading_reference_names_false_relative_headings() -> None:
    model, truth, graph, d, false, z = with_false_links("world", 5)
    ref, suspect = robust_heading_reference(graph, d.compass, z.camera_rad[:, 1])
    assert suspect[false].all()
    assert suspect.sum() - len(false) <= stats.poisson.ppf(0.999, len(graph.camera_links) * 0.0027)
    # Between linked nodes the reference heading is good to the links' sigma, not the compass's.
    err = np.angle(np.exp(1j * (ref - truth[:, 2])))
    assert np.std(err) < math.radians(0.05) < MODEL.sigma_h


def test_chi2_gate_by_hand() -> None:
    # P(max(|a|, |b|) > 3) for independent N(0, 1): 1 - (1 - 2 (1 - Phi(3)))^2
    p = 1 - (1 - 2 * stats.norm.sf(3.0)) ** 2
    assert chi2_gate(3.0) == pytest.approx(-2 * math.log(p), rel=1e-12)
    assert chi2_gate(3.0) == pytest.approx(stats.chi2.isf(p, 2), rel=1e-9)
    assert chi2_gate(math.inf) == math.inf
    np.testing.assert_allclose(link_chi2(np.array([[3.0, 4.0], [1.0, 0.0]]), np.array([1.0, 2.0])), [9 + 4, 1])


def test_robust_scale_of_gaussian_residuals_with_outliers() -> None:
    rng = np.random.default_rng(3)
    r = rng.normal(0, 2.5, 20_000)
    r[:400] = rng.uniform(-1e4, 1e4, 400)                       # 2 % far outliers
    # They move the median of |r| to the 0.5 / 0.98 quantile of the good ones' |r|: +2.5 %.
    bias = stats.norm.ppf(0.5 + 0.25 / 0.98) / stats.norm.ppf(0.75)
    assert robust_scale(r) == pytest.approx(2.5 * bias, rel=0.02)
    assert robust_scale(rng.normal(0, 0.7, 1000)) == 1.0         # never below the floor
    assert robust_scale(np.full(5, 100.0)) == 1.0                 # too few to say


def test_cauchy_rows_are_scipys_cauchy_loss_on_those_rows() -> None:
    """On a problem whose rows all have the same scale c, CauchyRows over every row gives the
    minimiser of scipy's built-in loss='cauchy' with f_scale=c; over no row, least squares."""
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 60)
    y = 1.5 + 2.0 * t + rng.normal(0, 0.1, len(t))
    y[::10] += 5.0                                               # outliers

    def f(p: np.ndarray) -> np.ndarray:
        return (p[0] + p[1] * t - y) / 0.1

    c = 3.0
    builtin = optimize.least_squares(f, [0.0, 0.0], loss="cauchy", f_scale=c, xtol=1e-14, ftol=1e-14)
    ours = optimize.least_squares(f, [0.0, 0.0], loss=CauchyRows(len(t), slice(0, len(t)), c), xtol=1e-14,
                                  ftol=1e-14)
    np.testing.assert_allclose(ours.x, builtin.x, rtol=1e-9)
    plain = optimize.least_squares(f, [0.0, 0.0], loss=CauchyRows(len(t), slice(0, 0), c), xtol=1e-14, ftol=1e-14)
    np.testing.assert_allclose(plain.x, np.polyfit(t, y, 1)[::-1], rtol=1e-6)
    # rho' and rho'' against central differences of rho
    loss = CauchyRows(4, slice(1, 3), np.array([2.0, 0.5]))
    zz = np.array([0.3, 1.7, 4.0, 2.0])
    h = 1e-6
    d1 = (loss(zz + h)[0] - loss(zz - h)[0]) / (2 * h)
    d2 = (loss(zz + h)[1] - loss(zz - h)[1]) / (2 * h)
    np.testing.assert_allclose(loss(zz)[1], d1, rtol=1e-7)
    np.testing.assert_allclose(loss(zz)[2], d2, atol=1e-7)
