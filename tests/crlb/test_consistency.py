"""crlb.consistency against hand-computed values and a Monte Carlo of its chi-square claims."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb.consistency import CHI2_2DOF_95, chi2_2dof_quantile, consistency, errors_at_node0, nees


def test_chi_square_2dof_quantile() -> None:
    # P(chi2_2 > q) = exp(-q / 2): the 95 % quantile is -2 ln 0.05.
    assert pytest.approx(5.991464547, rel=1e-9) == CHI2_2DOF_95
    assert chi2_2dof_quantile(0.5) == pytest.approx(2 * math.log(2))
    rng = np.random.default_rng(0)
    q = np.sum(rng.standard_normal((200_000, 2)) ** 2, axis=1)
    assert np.mean(q <= CHI2_2DOF_95) == pytest.approx(0.95, abs=0.002)


def test_errors_share_node_0_by_translation_only() -> None:
    truth = np.array([[10.0, 5.0], [11.0, 5.0], [11.0, 6.0]])          # another origin
    est = np.array([[0.0, 0.0], [1.1, 0.0], [1.0, 0.9]])
    e = errors_at_node0(est, truth)
    np.testing.assert_allclose(e, [[0.0, 0.0], [0.1, 0.0], [0.0, -0.1]], atol=1e-12)
    with pytest.raises(ValueError, match="node 0"):
        errors_at_node0(est, np.array([[np.nan, 0.0], [1, 0], [1, 1]]))


def test_nees_by_hand_and_statistics() -> None:
    # S = diag(4e-4, 1e-4) m^2: e = (0.02, 0.01) gives 1 + 1 = 2; e = (0, 0.03) gives 9.
    S = np.array([np.diag([4e-4, 1e-4])] * 4)
    est = np.array([[0, 0], [0.02, 0.01], [0.0, 0.03], [0.0, 0.0]])
    truth = np.zeros((4, 2))
    truth[3] = np.nan                                                  # no truth at node 3
    np.testing.assert_allclose(nees(est - 0, S)[:3], [0, 2, 9])
    c = consistency(est, truth, S)
    assert c.compared.tolist() == [False, True, True, False]          # node 0 is the anchor
    assert c.mean_nees == pytest.approx(5.5)
    assert c.fraction_inside_95 == pytest.approx(0.5)                 # 2 <= 5.99 < 9
    assert c.rms_error_m == pytest.approx(math.sqrt((0.02 ** 2 + 0.01 ** 2 + 0.03 ** 2) / 2))
    assert c.rms_std_m == pytest.approx(math.sqrt(5e-4))
    assert c.rms_ratio == pytest.approx(c.rms_error_m / c.rms_std_m)
    assert math.isnan(c.nees[0]) and math.isnan(c.nees[3]) and c.nodes == 2


def test_efficient_errors_have_mean_nees_2_and_95_percent_inside() -> None:
    # Errors drawn from correlated 2x2 covariances (independent nodes): the claims of the module.
    rng = np.random.default_rng(4)
    n = 20_000
    A = rng.normal(size=(n, 2, 2)) * 0.01
    S = A @ np.swapaxes(A, 1, 2) + 1e-6 * np.eye(2)
    e = np.einsum("kab,kb->ka", np.linalg.cholesky(S), rng.standard_normal((n, 2)))
    est = np.vstack([np.zeros(2), e])
    truth = np.zeros((n + 1, 2))
    c = consistency(est, truth, np.vstack([np.eye(2)[None] * 1e-6, S]))
    assert c.mean_nees == pytest.approx(2.0, abs=0.05)
    assert c.fraction_inside_95 == pytest.approx(0.95, abs=0.005)
    assert c.rms_ratio == pytest.approx(1.0, abs=0.02)
