"""Tile storage: bounded live tiles, spilled tiles come back unchanged, the spill is removed."""
from __future__ import annotations

import numpy as np

from replay.mosaic.tilestore import TileStore


def test_spill_and_reload(tmp_path) -> None:
    store = TileStore(32, max_live=2, spill_dir=tmp_path)
    rng = np.random.default_rng(0)
    want = {}
    for key in [(0, 0), (1, 0), (-1, 2), (0, 0), (5, -3), (1, 0)]:
        tile = store.get(key)
        tile[...] = rng.integers(0, 256, tile.shape, dtype=np.uint8)
        want[key] = tile.copy()
        assert store.live_count <= 2
    assert store.spills > 0 and store.loads > 0
    assert set(store.keys()) == set(want)
    for key, tile in store.items():
        np.testing.assert_array_equal(tile, want[key])
    assert store.live_count <= 2            # reading does not make tiles live
    np.testing.assert_array_equal(store.read((9, 9)), 0)
    spill = [p for p in tmp_path.iterdir()]
    assert len(spill) == 1 and any(spill[0].iterdir())
    store.close()
    assert not any(tmp_path.iterdir())


def test_no_spill_directory_when_everything_fits(tmp_path) -> None:
    store = TileStore(16, max_live=4, spill_dir=tmp_path)
    store.get((0, 0))[0] = 7
    assert not any(tmp_path.iterdir())
    assert store.read((0, 0))[0].max() == 7
    store.close()


def test_removed_when_garbage_collected(tmp_path) -> None:
    store = TileStore(16, max_live=1, spill_dir=tmp_path)
    store.get((0, 0))
    store.get((0, 1))
    assert any(tmp_path.iterdir())
    del store
    import gc
    gc.collect()
    assert not any(tmp_path.iterdir())
