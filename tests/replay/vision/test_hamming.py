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
