"""crlb.sensors: the camera noise law and its near-coincident (lateral) floor.

The references are written here from the paper's law (sigma = sigma_c0 * gamma**5,
clamped at sigma_floor, gamma = r / C_thresh) and from the azimuth's Jacobian
(an azimuth between nodes r apart moves by 1/r per metre across the baseline), not
from crlb's own functions.
"""
from __future__ import annotations

import numpy as np
import pytest

from crlb import PoseGraph, SensorModel, fisher_information
from crlb.sensors import DEG


def paper_law(model: SensorModel, r: np.ndarray) -> np.ndarray:
    c = 2 * model.scene_depth * np.tan(model.fov / 2)
    return np.maximum(model.sigma_c0 * (r / c) ** model.gamma_exponent, model.sigma_floor)


def test_far_pairs_follow_the_paper_law():
    model = SensorModel()
    r = np.array([0.0573, 0.06, 0.1, 0.2, 0.5, 0.9, 1.09])
    assert np.all(r >= model.near_coincident_m)
    np.testing.assert_allclose(model.camera_sigma(r), paper_law(model, r), rtol=1e-12)


@pytest.mark.parametrize("floor", [1e-5, 3e-6])
def test_lateral_noise_floored_as_r_goes_to_zero(floor):
    """r * sigma(r) -> lateral_floor (not 0) as r -> 0, continuously at the crossover."""
    model = SensorModel(lateral_floor=floor)
    cross = floor / model.sigma_floor                    # where r * sigma_floor = lateral_floor
    r = np.array([4e-15, 1e-12, 1e-9, 1e-6, 1e-3, 0.5 * cross, 0.999 * cross])
    np.testing.assert_allclose(r * model.camera_sigma(r), floor, rtol=1e-12)
    above = np.array([1.001, 1.5, 3.0]) * cross
    np.testing.assert_allclose(model.camera_sigma(above), paper_law(model, above), rtol=1e-12)
    # the two pieces meet at the crossover
    assert model.camera_sigma(cross) == pytest.approx(model.sigma_floor, rel=1e-12)
    assert model.near_coincident_m == pytest.approx(cross, rel=1e-15)


def test_gamma_and_distance_forms_agree():
    model = SensorModel()
    r = np.array([1e-9, 1e-3, 0.05, 0.3, 1.0])
    np.testing.assert_allclose(model.camera_sigma_from_gamma(r / model.c_thresh), model.camera_sigma(r),
                               rtol=1e-12)
    assert np.isinf(model.camera_sigma_from_gamma(0.0))       # coincident images: no azimuth


@pytest.mark.parametrize("phi", [0.0, 0.7, 2.5])
def test_information_of_a_near_coincident_link_stays_finite(phi):
    """The azimuth's position information on node 1 is n n^T / (r sigma)^2 with n the unit
    normal to the baseline (hand-derived from d atan2 / d x_j = (-dy, dx) / r^2). With the
    floor it tends to n n^T / lateral_floor^2 as r -> 0 instead of growing as 1/r^2."""
    model = SensorModel()
    n = np.array([-np.sin(phi), np.cos(phi)])
    limit = np.outer(n, n) / model.lateral_floor ** 2
    blocks = []
    for r in [1e-3, 1e-6, 1e-9, 1e-12, 4e-15]:
        states = np.array([[0.0, 0.0, 0.0], [r * np.cos(phi), r * np.sin(phi), 0.0]])
        g = PoseGraph(states, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.full(2, DEG),
                      np.array([[0, 1]]), model.camera_sigma(r))
        J = fisher_information(g, model).toarray()
        assert np.all(np.isfinite(J))
        blocks.append(J[3:5, 3:5])
        np.testing.assert_allclose(J[3:5, 3:5], limit, rtol=1e-6, atol=1e-6 * np.abs(limit).max())
    # the relative-heading information (1 / sigma^2) goes to zero with the same sigma
    assert J[5, 5] == pytest.approx(1 / DEG ** 2 + (4e-15 / model.lateral_floor) ** 2, rel=1e-9)
    np.testing.assert_allclose(blocks[-1], blocks[-2], rtol=1e-6, atol=1e-6 * np.abs(limit).max())


def test_lateral_floor_must_be_positive():
    with pytest.raises(ValueError, match="lateral_floor"):
        SensorModel(lateral_floor=0.0)
