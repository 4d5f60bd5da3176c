"""crlb.calibration checked independently.

1. Measurements drawn from a known model (tests/support/model_noise.py) whose noise differs
   from the prior by known factors per group, with per-link priors: the calibration recovers
   every group's sigma within 10 % (and within 4 of its own stated standard deviations), in both
   camera frames, with 2 % of the links replaced by false registrations too.
2. A linear case solved by hand: headings only (world frame: they decouple from the
   positions), node 0 pinned, each other node seen by its compass and by m relative headings
   to node 0. Each heading is then the weighted mean of its 1 + m observations, so the
   redundancy of the compass is n (1 - w_c / W) and of the relative headings n m (1 - w_h / W),
   W = w_c + m w_h; the Helmert fixed point sigma_g^2 = sum v_g^2 / r_g is iterated here from
   those closed forms and compared with the calibration's.
3. The leverages against the diagonal of a dense hat matrix A (A^T A)^-1 A^T built from the
   whitened Jacobian of crlb.slam (they sum to 3n).
4. The truncated variance against scipy's truncated normal; the gated ratio recovers the
   scale of rows drawn from a known variance and cut at the gate.
5. The camera law fit recovers sigma0 and the exponent of an exact law.
"""
from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pytest
from scipy import stats

from crlb import PoseGraph, SensorModel, boustrophedon, planned_graph
from crlb.calibration import (
    GroupStatistics,
    calibrate,
    fit_camera_law,
    leverages,
    scaled_graph,
    truncated_variance,
)
from crlb.slam import GraphMeasurements, SlamProblem

from model_noise import draw

TRUE = {"odometry": 2.0, "compass": 0.5, "bearing": 9.0, "heading": 4.0}   # variance factors


def known_mission(frame: Literal["world", "body"], false_fraction: float = 0.0, n: int = 300):
    """(prior graph at dead reckoning, measurements, start) of a mission whose noise is TRUE
    times the prior; each link has its own prior sigma (a registration's), lognormal about
    the paper's law."""
    model = SensorModel(camera_frame=frame)
    truth = boustrophedon(0.3, 0.5, n, line_length=6.0)
    g = planned_graph(truth, model)
    rng = np.random.default_rng(11)
    prior_sigma = g.camera_sigma * np.exp(rng.normal(0.0, 0.5, g.camera_sigma.shape))
    prior = PoseGraph(truth, g.odometry_edges, g.odometry_cov, g.compass_sigma, g.camera_links, prior_sigma)
    d = draw(truth, scaled_graph(prior, TRUE), model.anchor_information, rng, frame)
    camera = d.camera.copy()
    false = rng.random(len(camera)) < false_fraction
    # false registrations: 1-3 deg off in both components, tens to hundreds of sigma (random
    # relative poses need the robust loss of the solve, which is not this module's)
    off = rng.uniform(1.0, 3.0, (int(false.sum()), 2)) * rng.choice([-1.0, 1.0], (int(false.sum()), 2))
    camera[false] += np.radians(off)
    z = GraphMeasurements(d.odometry, d.compass, camera, d.anchor)
    dr = PoseGraph(d.start, g.odometry_edges, g.odometry_cov, g.compass_sigma, g.camera_links, prior_sigma)
    # the false links that are plainly false: more than 5 true sigma off in a component
    true_sigma = prior_sigma[false] * np.sqrt([TRUE["bearing"], TRUE["heading"]])
    plain = np.flatnonzero(false)[np.any(np.radians(np.abs(off)) > 5 * true_sigma, axis=1)]
    return dr, z, d.start, model, plain


@pytest.mark.parametrize(("frame", "false_fraction"), [("body", 0.0), ("world", 0.0), ("body", 0.02)])
def test_calibration_recovers_the_true_sigmas(frame: Literal["world", "body"], false_fraction: float) -> None:
    prior, z, start, model, plain_false = known_mission(frame, false_fraction)
    cal = calibrate(prior, lambda graph: z, model, start)
    assert cal.converged and set(cal.estimated) == set(TRUE)
    for group, f in TRUE.items():
        got = cal.factors[group]
        assert math.sqrt(got / f) == pytest.approx(1.0, abs=0.10), group
        assert abs(got - f) < 4 * cal.factor_std[group], group
        assert cal.factor_std[group] / got == pytest.approx(math.sqrt(2 / cal.redundancy[group]))
    if false_fraction:
        assert len(plain_false) > 30 and set(plain_false) <= set(cal.solution.outliers.tolist())
    # the calibrated graph is the prior with the calibrated noise
    np.testing.assert_allclose(cal.graph.camera_sigma[:, 1], prior.camera_sigma[:, 1] * cal.sigma_scale("heading"))
    np.testing.assert_allclose(cal.graph.odometry_cov, prior.odometry_cov * cal.factors["odometry"])


def heading_case(n: int = 60, m: int = 4):
    """Nodes 0..n on an arc; node 0 pinned (anchor 1e12, no compass); nodes 1..n each with a
    compass (1 deg) and m links to node 0 (relative heading 0.5 deg, bearing 0.2 deg)."""
    model = SensorModel(camera_frame="world", anchor_information=1e12)
    a = np.linspace(0.0, 1.5, n + 1)
    truth = np.column_stack([4 * np.cos(a), 4 * np.sin(a), a + 0.3])
    edges = np.column_stack([np.arange(n), np.arange(1, n + 1)])
    odo_cov = np.tile(np.eye(2) * 1e-4, (n, 1, 1))
    compass = np.r_[np.inf, np.full(n, math.radians(1.0))]
    links = np.repeat(np.column_stack([np.zeros(n, np.int64), np.arange(1, n + 1)]), m, axis=0)
    sigma = np.tile([math.radians(0.2), math.radians(0.5)], (len(links), 1))
    g = PoseGraph(truth, edges, odo_cov, compass, links, sigma)
    rng = np.random.default_rng(5)
    # true noise: compass 1.6 deg, relative headings 0.4 deg
    true = scaled_graph(g, {"compass": 1.6 ** 2, "heading": 0.8 ** 2})
    d = draw(truth, true, model.anchor_information, rng, "world")
    return PoseGraph(d.start, edges, odo_cov, compass, links, sigma), d, model


def test_variance_components_match_the_hand_derived_linear_case() -> None:
    n, m = 60, 4
    prior, d, model = heading_case(n, m)
    z = GraphMeasurements(d.odometry, d.compass, d.camera, d.anchor)
    cal = calibrate(prior, lambda graph: z, model, d.start, gate_sigma=math.inf, tolerance=1e-9,
                    noise_fraction=0.0, max_iterations=60)
    assert cal.converged
    # closed form: theta_0 = its anchor; per node i, compass c_i and m readings t_il = theta_i - theta_0
    theta0 = d.anchor[2]
    c = d.compass[1:]
    t = (d.camera[:, 1] + theta0).reshape(n, m)
    sc2, sh2 = math.radians(1.0) ** 2, math.radians(0.5) ** 2
    for _ in range(500):
        wc, wh = 1 / sc2, 1 / sh2
        W = wc + m * wh
        mu = (wc * c + wh * t.sum(axis=1)) / W
        r_c, r_h = n * (1 - wc / W), n * m * (1 - wh / W)
        sc2, sh2 = np.sum((mu - c) ** 2) / r_c, np.sum((mu[:, None] - t) ** 2) / r_h
    assert cal.factors["compass"] == pytest.approx(sc2 / math.radians(1.0) ** 2, rel=1e-5)
    assert cal.factors["heading"] == pytest.approx(sh2 / math.radians(0.5) ** 2, rel=1e-5)
    W = 1 / sc2 + m / sh2
    assert cal.redundancy["compass"] == pytest.approx(n * (1 - 1 / sc2 / W), rel=1e-6)
    assert cal.redundancy["heading"] == pytest.approx(n * m * (1 - 1 / sh2 / W), rel=1e-6)


@pytest.mark.parametrize("frame", ["world", "body"])
def test_leverages_are_the_dense_hat_matrix_diagonal(frame: Literal["world", "body"]) -> None:
    model = SensorModel(camera_frame=frame)
    truth = boustrophedon(0.3, 0.5, 40, line_length=3.0)
    g = planned_graph(truth, model)
    rng = np.random.default_rng(2)
    g = g.with_camera_links(g.camera_links, g.camera_sigma * rng.uniform(0.5, 2.0, g.camera_sigma.shape))
    g.compass_sigma[7] = np.inf
    used = rng.random(len(g.camera_links)) < 0.8
    z = GraphMeasurements(np.zeros((len(g.odometry_edges), 2)), np.zeros(g.n_nodes),
                          np.zeros((len(g.camera_links), 2)), np.zeros(3))
    A = SlamProblem(g, z, model, used).jacobian(truth.ravel()).toarray()     # whitened rows
    h = np.einsum("ra,ab,rb->r", A, np.linalg.inv(A.T @ A), A)
    lev = leverages(g, model, truth, used)
    ne, nc, k = len(g.odometry_edges), int(np.isfinite(g.compass_sigma).sum()), int(used.sum())
    np.testing.assert_allclose(lev["odometry"], h[:2 * ne].reshape(-1, 2).sum(axis=1), atol=1e-9)
    np.testing.assert_allclose(lev["compass"], h[2 * ne:2 * ne + nc], atol=1e-9)
    cam = h[2 * ne + nc:2 * ne + nc + 2 * k].reshape(-1, 2)
    np.testing.assert_allclose(lev["bearing"], cam[:, 0], atol=1e-9)
    np.testing.assert_allclose(lev["heading"], cam[:, 1], atol=1e-9)
    np.testing.assert_allclose(lev["anchor"], h[-3:], atol=1e-9)
    assert sum(v.sum() for v in lev.values()) == pytest.approx(3 * g.n_nodes, rel=1e-9)


def test_truncated_variance_and_the_gated_ratio() -> None:
    t = np.array([0.05, 0.5, 1.0, 2.0, 3.0, 6.0, np.inf])
    want = [stats.truncnorm(-x, x).var() if np.isfinite(x) else 1.0 for x in t]
    np.testing.assert_allclose(truncated_variance(t), want, rtol=1e-6)
    rng = np.random.default_rng(3)
    share = rng.uniform(0.3, 1.0, 400_000)          # redundancy numbers 1 - h
    for lam, gate in ((9.0, 3.0), (0.25, 3.0), (1.0, 2.0)):
        u = rng.standard_normal(len(share)) * np.sqrt(lam * share)
        kept = np.abs(u) < gate
        s = GroupStatistics(float(u[kept] @ u[kept]), 0.0 + float(np.sum(share[kept])), int(kept.sum()),
                            share[kept], gate)
        assert s.ratio == pytest.approx(lam, rel=0.02)


def test_camera_law_fit_recovers_an_exact_law() -> None:
    gamma = np.linspace(0.05, 0.95, 200)
    sigma = math.radians(0.3) * gamma ** 1.7
    law = fit_camera_law(gamma, np.column_stack([sigma, sigma]))
    assert law is not None and law.links == 200
    assert law.sigma0 == pytest.approx(math.radians(0.3), rel=1e-9)
    assert law.exponent == pytest.approx(1.7, rel=1e-9)
    assert law.log_scatter == pytest.approx(0.0, abs=1e-9)
    assert fit_camera_law(gamma[:5], sigma[:5]) is None          # too few links
    assert fit_camera_law(np.full(50, 0.5), np.full(50, 1e-3)) is None      # no spread in gamma
