"""crlb.mount: the camera mount offset from measured bearings against dead-reckoned positions,
checked on bearings drawn here from a known mount (Monte Carlo against the stated sigma), with
false registrations, and against hand-computed cumulative odometry covariances."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb import SensorModel, boustrophedon, planned_graph
from crlb.mount import cumulative_odometry_cov, mount_offset


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.fixture(scope="module")
def survey():
    truth = boustrophedon(0.3, 0.5, 120, line_length=4.0)
    graph = planned_graph(truth, SensorModel())
    return truth, graph


def draw(truth, graph, offset: float, rng, dr_noise: bool):
    """Bearings measured with a mount `offset` rad off the assumed one: the true body bearing
    minus the offset, plus the link's noise; dead-reckoned positions with the odometry's noise
    (a random walk along the chain) when dr_noise."""
    c = graph.camera_links
    d = truth[c[:, 1], :2] - truth[c[:, 0], :2]
    true_bearing = np.arctan2(d[:, 1], d[:, 0]) - truth[c[:, 0], 2]
    sig = graph.bearing_sigma
    bearing = wrap(true_bearing - offset + sig * rng.standard_normal(len(c)))
    pos = truth[:, :2].copy()
    if dr_noise:
        L = np.linalg.cholesky(graph.odometry_cov)
        steps = np.einsum("kab,kb->ka", L, rng.standard_normal((len(L), 2)))
        pos[1:] += np.cumsum(steps, axis=0)
    return bearing, pos


@pytest.mark.parametrize("dr_noise", [False, True])
def test_the_offset_and_its_sigma_match_monte_carlo(survey, dr_noise: bool) -> None:
    truth, graph = survey
    # without dead-reckoning noise the legs' covariances are zero
    C = graph.odometry_cov if dr_noise else np.zeros_like(graph.odometry_cov)
    rng = np.random.default_rng(3 + dr_noise)
    offset = math.radians(7.0)
    est, sig = [], []
    for _ in range(150):
        bearing, pos = draw(truth, graph, offset, rng, dr_noise)
        e = mount_offset(bearing, graph.camera_links, pos, truth[:, 2], graph.bearing_sigma, C)
        assert e is not None and e.links_given == len(graph.camera_links)
        est.append(e.offset_rad)
        sig.append(e.sigma_rad)
    values = np.array(est)
    # unbiased, and the stated sigma is the scatter over draws (the sampling error of 150
    # draws is about 6 % on a standard deviation)
    assert abs(values.mean() - offset) < 4 * values.std() / math.sqrt(len(values))
    assert 0.8 < values.std() / np.median(sig) < 1.2


def test_false_links_are_left_out_and_the_common_heading_error_counted(survey) -> None:
    truth, graph = survey
    C = graph.odometry_cov
    rng = np.random.default_rng(8)
    offset = math.radians(-30.0)
    bearing, pos = draw(truth, graph, offset, rng, True)
    clean = mount_offset(bearing, graph.camera_links, pos, truth[:, 2], graph.bearing_sigma, C)
    false = rng.choice(len(bearing), len(bearing) // 20, replace=False)
    bearing[false] = rng.uniform(-np.pi, np.pi, len(false))
    e = mount_offset(bearing, graph.camera_links, pos, truth[:, 2], graph.bearing_sigma, C, sigma_common_rad=0.002)
    assert clean is not None and e is not None
    assert e.links <= e.links_given - len(false) + 2
    assert abs(e.offset_rad - clean.offset_rad) < 0.5 * clean.sigma_rad
    assert e.sigma_rad == pytest.approx(math.sqrt(clean.sigma_rad ** 2 + 0.002 ** 2), rel=0.2)
    assert e.disagrees() and abs(e.offset_rad - offset) < 3 * e.sigma_rad
    # too few links: no estimate
    assert mount_offset(bearing[:2], graph.camera_links[:2], pos, truth[:, 2], graph.bearing_sigma[:2], C) is None


def test_cumulative_odometry_cov_by_hand() -> None:
    cov = np.array([np.diag([1.0, 2.0]), [[3.0, 1.0], [1.0, 4.0]], np.diag([0.5, 0.5])])
    C = cumulative_odometry_cov(np.array([[0, 1], [1, 2], [2, 3]]), cov, 4)
    np.testing.assert_allclose(C[0], 0)
    np.testing.assert_allclose(C[3] - C[1], [[3.5, 1.0], [1.0, 4.5]])
    with pytest.raises(ValueError, match="chain"):
        cumulative_odometry_cov(np.array([[0, 2], [1, 2], [2, 3]]), cov, 4)
