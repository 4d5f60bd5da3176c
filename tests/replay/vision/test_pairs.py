"""Vision stage: candidate pairs (KD-tree) against brute force; drift margin."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crlb.sensors import SensorModel
from replay.vision import candidate_pairs, default_margin, drift_margin


def _brute(pos: np.ndarray, r: float) -> set[tuple[int, int]]:
    out = set()
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            if np.all(np.isfinite(pos[[i, j]])) and np.hypot(*(pos[j] - pos[i])) < r:
                out.add((i, j))
    return out


@pytest.mark.e2e
@pytest.mark.parametrize("seed", range(5))
def test_candidate_pairs_equal_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    pos = rng.uniform(0, 10, (n, 2))
    if seed == 3:
        pos[rng.integers(0, n, 10)] = np.nan        # nodes without a position take no part
    if seed == 4:
        pos = np.round(pos, 0)                      # many coincident points and exact ties
    r = float(rng.uniform(0.3, 2.0))
    got = candidate_pairs(pos, r)
    assert got.dtype == np.int64 and got.shape[1] == 2
    assert np.all(got[:, 0] < got[:, 1])
    assert list(map(tuple, got)) == sorted(_brute(pos, r))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=0, max_size=40),
       st.floats(0.01, 4.0))
def test_candidate_pairs_property(points: list[tuple[float, float]], r: float) -> None:
    pos = np.array(points, dtype=float).reshape(-1, 2)
    got = candidate_pairs(pos, r)
    assert set(map(tuple, got.tolist())) == _brute(pos, r)


def test_boustrophedon_pairs_cross_tracklines() -> None:
    # Two tracklines 0.5 m apart, nodes every 0.2 m: with radius 0.6 m each node pairs with
    # two neighbours along its line on each side and with the three closest of the other line.
    xs = np.arange(0, 2.01, 0.2)
    pos = np.concatenate([np.column_stack([xs, 0 * xs]), np.column_stack([xs[::-1], 0 * xs + 0.5])])
    pairs = candidate_pairs(pos, 0.6)
    n = len(xs)
    seq = pairs[pairs[:, 1] - pairs[:, 0] <= 2]
    cross = pairs[(pairs[:, 0] < n) & (pairs[:, 1] >= n)]
    assert len(cross) > 0 and len(seq) > 0
    # Node 5 (x = 1.0) sees x = 0.8, 1.0, 1.2 on the other line (distance <= sqrt(0.29) < 0.6).
    other = {j for i, j in cross if i == 5}
    assert sorted(float(pos[j, 0]) for j in other) == pytest.approx([0.8, 1.0, 1.2])


def test_bad_inputs() -> None:
    assert candidate_pairs(np.zeros((0, 2)), 1.0).shape == (0, 2)
    assert candidate_pairs(np.zeros((1, 2)), 1.0).shape == (0, 2)
    assert candidate_pairs(np.zeros((3, 2)), 0.0).shape == (0, 2)
    assert candidate_pairs(np.zeros((3, 3)), 1.0).tolist() == [[0, 1], [0, 2], [1, 2]]
    with pytest.raises(ValueError):
        candidate_pairs(np.zeros(4), 1.0)


def test_drift_margin() -> None:
    m = SensorModel()   # sigma_v 0.012 m/s, tau 1 s, C_thresh 1.0919 m
    # 3 sigma of 0.012 * sqrt(300 s * 1 s) = 0.2078 m -> 0.6235 m.
    assert drift_margin(m, 300.0) == pytest.approx(3 * 0.012 * np.sqrt(300.0))
    assert drift_margin(m, 0.0) == pytest.approx(0.1 * m.c_thresh)          # floor
    assert default_margin(m) == pytest.approx(0.25 * 1.0919, rel=1e-3)
