"""Ground truth at node stamps: exact stamps, interpolation across the yaw cut, gaps."""
from __future__ import annotations

import math

import numpy as np

from replay.logs.samples import PoseSeries
from replay.navigation.ground_truth import truth_at_nodes


def test_truth_at_nodes() -> None:
    t = np.array([0.0, 1.0, 2.0, 6.0, 7.0])
    xy = np.array([[0, 0], [1, 0], [1, 2], [5, 2], [5, 3]], dtype=float)
    yaw = np.array([3.1, -3.1, -3.0, 0.0, 0.5])          # crosses +-pi between 0 and 1 s
    series = PoseSeries(t[::-1].copy(), xy[::-1].copy(), yaw[::-1].copy())   # unsorted input
    q = np.array([1.0, 0.5, 1.5, 4.0, 6.0 + 1e-7, 8.0, -1.0])
    out = truth_at_nodes(series, q, max_gap_s=2.0)
    np.testing.assert_allclose(out[0], [1, 0, -3.1], atol=1e-12)   # exact stamp
    # halfway across the cut: the short way round, 3.1 + (2 pi - 6.2) / 2 = pi (wrapped)
    np.testing.assert_allclose(out[1, :2], [0.5, 0])
    assert abs(abs(out[1, 2]) - math.pi) < 1e-9
    np.testing.assert_allclose(out[2], [1, 1, -3.05], atol=1e-12)
    assert np.all(np.isnan(out[3]))                                # inside a 4 s gap
    np.testing.assert_allclose(out[4], [5, 2, 0.0], atol=1e-12)    # same instant within 1 us
    assert np.all(np.isnan(out[5])) and np.all(np.isnan(out[6]))   # outside the series
