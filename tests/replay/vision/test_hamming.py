"""Two-nearest-neighbour Hamming search (replay.vision.hamming) against a numpy brute force
that counts differing bits with np.unpackbits, for both backends."""
from __future__ import annotations

import numpy as np
import pytest

from replay.vision import hamming
from replay.vision.matching import ratio_matches

BACKENDS = [False, pytest.param(True, marks=pytest.mark.skipif(hamming.backend() != "faiss",
                                                               reason="faiss not installed"))]


def reference(da: np.ndarray, db: np.ndarray) -> np.ndarray:
    """(m, n) Hamming distances, bit by bit."""
    bits_a, bits_b = np.unpackbits(da, axis=1).astype(np.int32), np.unpackbits(db, axis=1).astype(np.int32)
    return (bits_a[:, None, :] != bits_b[None, :, :]).sum(axis=2)


def descriptors(rng: np.random.Generator, m: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random ORB-like descriptors, with b holding noisy copies of some of a (true matches),
    exact duplicates (distance 0) and a repeated row (ties for the second neighbour)."""
    da = rng.integers(0, 256, (m, 32), dtype=np.uint8)
    db = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    k = min(m, n) // 2
    flips = rng.random((k, 256)) < 0.05
    db[:k] = np.packbits(np.unpackbits(da[:k], axis=1) ^ flips, axis=1)
    db[k] = da[k]
    db[k + 1] = db[k + 2]
    return da, db


@pytest.mark.parametrize("use_faiss", BACKENDS)
@pytest.mark.parametrize("m,n", [(2, 4), (37, 5), (300, 413)])
def test_distances_are_the_two_smallest_and_the_nearest_index_is_right(use_faiss, m, n):
    rng = np.random.default_rng(m * 1000 + n)
    da, db = descriptors(rng, m, n)
    dist, idx = hamming.knn2(da, db, use_faiss=use_faiss)
    D = reference(da, db)
    two = np.sort(D, axis=1)[:, :2]
    assert dist.shape == (m, 2) and idx.shape == (m, 2)
    np.testing.assert_array_equal(dist, two)
    np.testing.assert_array_equal(D[np.arange(m), idx[:, 0]], two[:, 0])     # indices carry those distances
    np.testing.assert_array_equal(D[np.arange(m), idx[:, 1]], two[:, 1])
    unique = two[:, 0] < two[:, 1]
    np.testing.assert_array_equal(idx[unique, 0], np.argmin(D, axis=1)[unique])


@pytest.mark.parametrize("use_faiss", BACKENDS)
def test_ratio_matches_are_lowes_test_on_the_reference(use_faiss, monkeypatch):
    rng = np.random.default_rng(3)
    da, db = descriptors(rng, 400, 500)
    monkeypatch.setattr("replay.vision.matching.knn2", lambda a, b: hamming.knn2(a, b, use_faiss=use_faiss))
    q, t = ratio_matches(da, db, 0.8)
    D = reference(da, db)
    two = np.sort(D, axis=1)[:, :2]
    want = np.flatnonzero(two[:, 0] < 0.8 * two[:, 1])
    np.testing.assert_array_equal(q, want)
    np.testing.assert_array_equal(t, np.argmin(D, axis=1)[want])
    assert len(q) >= 200          # the noisy copies (5 % of bits flipped) pass the test


def test_bad_shapes_are_refused():
    a = np.zeros((3, 32), np.uint8)
    with pytest.raises(ValueError):
        hamming.knn2(a, np.zeros((1, 32), np.uint8))
    with pytest.raises(ValueError):
        hamming.knn2(a, np.zeros((4, 16), np.uint8))
    dist, idx = hamming.knn2(np.zeros((0, 32), np.uint8), np.zeros((4, 32), np.uint8))
    assert dist.shape == (0, 2) and idx.shape == (0, 2)


@pytest.mark.parametrize("use_faiss", BACKENDS)
def test_blocks_are_each_a_search_of_its_own_range(use_faiss):
    """Every block's rows get the two nearest neighbours of their own range of b, by the
    bit-count reference, with indices into the whole of b; rows in no block, or whose range
    holds fewer than two rows, get no neighbour."""
    rng = np.random.default_rng(11)
    da, db = descriptors(rng, 120, 150)
    blocks = [(0, 30, 0, 60), (30, 31, 40, 150), (31, 70, 100, 101), (80, 120, 20, 150)]
    dist, idx = hamming.knn2_blocks(da, db, blocks, use_faiss=use_faiss)
    D = reference(da, db)
    for a0, a1, b0, b1 in blocks:
        if b1 - b0 < 2:
            assert np.all(dist[a0:a1] == hamming.NO_NEIGHBOUR) and np.all(idx[a0:a1] == -1)
            continue
        sub = D[a0:a1, b0:b1]
        two = np.sort(sub, axis=1)[:, :2]
        np.testing.assert_array_equal(dist[a0:a1], two)
        rows = np.arange(a1 - a0)
        np.testing.assert_array_equal(sub[rows, idx[a0:a1, 0] - b0], two[:, 0])
        np.testing.assert_array_equal(sub[rows, idx[a0:a1, 1] - b0], two[:, 1])
    assert np.all(dist[70:80] == hamming.NO_NEIGHBOUR) and np.all(idx[70:80] == -1)
    assert not np.any(dist[70:80, 0] < 0.8 * dist[70:80, 1])        # no neighbour never passes a ratio test


def test_blocks_refuse_descriptors_they_cannot_search():
    a = np.zeros((3, 32), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        hamming.knn2_blocks(a, np.zeros((4, 16), np.uint8), [(0, 3, 0, 4)])
    with pytest.raises(ValueError, match="contiguous"):
        hamming.knn2_blocks(np.zeros((3, 64), np.uint8)[:, ::2], np.zeros((4, 32), np.uint8), [(0, 3, 0, 4)])
