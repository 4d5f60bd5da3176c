"""Drawing geometry shared by the recording and the summary picture, against hand derivations."""
from __future__ import annotations

import numpy as np
import pytest

from replay.output.drawing import density_colors, ellipse_strips


def test_ellipse_points_lie_on_the_scaled_one_sigma_contour() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 2, 2))
    cov = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(2)
    c = rng.normal(size=(5, 2))
    strips = ellipse_strips(c, cov, scale=3.0, samples=40)
    assert strips.shape == (5, 40, 2)
    for k in range(5):
        d = strips[k] - c[k]
        q = np.einsum("si,ij,sj->s", d, np.linalg.inv(cov[k]), d)   # Mahalanobis^2
        np.testing.assert_allclose(q, 9.0, rtol=1e-9)
        np.testing.assert_allclose(strips[k, 0], strips[k, -1])          # closed
    # extent along x of an axis-aligned ellipse is scale * sigma_x
    s = ellipse_strips(np.zeros((1, 2)), np.diag([0.04, 0.01])[None], 2.0, samples=101)
    assert s[0, :, 0].max() == pytest.approx(0.4) and s[0, :, 1].max() == pytest.approx(0.2, rel=1e-3)


def test_density_colors_and_featureless_red() -> None:
    rgba = density_colors(np.array([0.0, 0.5, 1.0, np.nan]), np.array([False, False, False, True]))
    assert rgba.shape == (4, 4) and rgba.dtype == np.uint8
    assert tuple(rgba[3]) == (230, 40, 40, 255)
    assert not np.array_equal(rgba[0], rgba[2])
