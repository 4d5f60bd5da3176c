"""The feature store: features read back equal to what was put, bounded memory, concurrent
readers, and the per-image numbers without reading the file."""
from __future__ import annotations

import threading
import tracemalloc

import numpy as np

from replay.vision import ImageFeatures
from replay.vision.store import FeatureStore, FeatureView, feature_numbers


def random_features(rng: np.random.Generator, k: int, ok: bool = True) -> ImageFeatures:
    octv = np.sort(rng.integers(0, 8, k)).astype(np.int8)
    return ImageFeatures(rng.uniform(0, 640, (k, 2)).astype(np.float32), rng.integers(0, 256, (k, 32), dtype=np.uint8),
                         (640, 480), (1280, 960), float(rng.uniform()), ok, octv,
                         rng.uniform(0, 1e-3, k).astype(np.float32))


def same_or_none(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return a is None and b is None or a is not None and b is not None and np.array_equal(a, b)


def same(a: ImageFeatures, b: ImageFeatures) -> bool:
    return (np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.descriptors, b.descriptors)
            and same_or_none(a.octaves, b.octaves) and same_or_none(a.responses, b.responses)
            and a.size == b.size and a.original_size == b.original_size and a.ok == b.ok
            and np.float32(a.density) == np.float32(b.density))


def test_round_trip_in_any_order_with_gaps() -> None:
    rng = np.random.default_rng(0)
    feats = {i: random_features(rng, int(rng.integers(0, 900)), ok=bool(i % 7)) for i in (5, 0, 3, 9, 1, 2)}
    feats[4] = ImageFeatures.empty()
    with FeatureStore(cache_images=2) as store:
        for i, f in feats.items():
            store.put(i, f)
        store.reserve(12)
        assert len(store) == 12
        for _ in range(2):            # second pass reads through the (small) cache and the file
            for i in range(12):
                f = store[i]
                if i in feats:
                    assert same(f, feats[i]), i
                else:                 # never put: empty, not readable
                    assert f.n == 0 and not f.ok
        ok, counts, density = feature_numbers(store)
        assert ok.tolist() == [i in feats and feats[i].ok for i in range(12)]
        assert counts.tolist() == [feats[i].n if i in feats else 0 for i in range(12)]
        np.testing.assert_allclose(density, [feats[i].density if i in feats else 0 for i in range(12)], rtol=1e-6)
        assert len(store[2:5]) == 3 and same(store[-3], store[9])


def test_view_maps_nodes_to_images() -> None:
    rng = np.random.default_rng(1)
    with FeatureStore() as store:
        items = [random_features(rng, 50 + i) for i in range(6)]
        for i, f in enumerate(items):
            store.put(i, f)
        view = FeatureView(store, np.array([4, 0, -1, 2]))
        assert len(view) == 4 and same(view[0], items[4]) and same(view[3], items[2])
        assert view[2].n == 0 and not view.ok[2]
        assert view.counts.tolist() == [54, 50, 0, 52]


def test_memory_does_not_grow_with_the_images() -> None:
    """3,000 images of 1,000 keypoints (135 MB of features): the process holds a cache's worth."""
    rng = np.random.default_rng(2)
    proto = random_features(rng, 1000)
    tracemalloc.start()
    with FeatureStore(cache_images=64) as store:
        for i in range(3000):
            store.put(i, proto)
        for i in range(3000):
            assert store[i].n == 1000
        _, peak = tracemalloc.get_traced_memory()
        assert store.nbytes_on_disk >= 3000 * 45_000
    tracemalloc.stop()
    assert peak < 20e6, peak          # 64 cached images (2.9 MB) + the arrays in flight


def test_concurrent_readers_see_the_same_features() -> None:
    rng = np.random.default_rng(3)
    items = [random_features(rng, int(rng.integers(100, 600))) for _ in range(200)]
    errors: list[int] = []
    with FeatureStore(cache_images=16) as store:
        for i, f in enumerate(items):
            store.put(i, f)

        def read(seed: int) -> None:
            order = np.random.default_rng(seed).permutation(200)
            errors.extend(int(i) for i in order if not same(store[int(i)], items[int(i)]))

        threads = [threading.Thread(target=read, args=(s,)) for s in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    assert errors == []
