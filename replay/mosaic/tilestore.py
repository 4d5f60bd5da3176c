"""Memory-bounded storage of mosaic tiles: a few live in memory, the rest wait on disk.

Each tile is a (2, T, T) uint8 array: plane 0 the grey level, plane 1 the blend weight
(alpha, 0 = never seen, 255 = fully covered). Tiles are created on first use (all zero). When
more than `max_live` are in memory, the least recently used one is written to a private
temporary directory (raw .npy) and dropped, so memory is bounded by max_live tiles whatever
the survey's area; it is read back when touched again. The directory is removed by `close()`
(or when the store is garbage collected).
"""
from __future__ import annotations

import shutil
import tempfile
import weakref
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path

import numpy as np

TileKey = tuple[int, int]


class TileStore:
    """tile_px : tile side T, pixels. max_live : tiles kept in memory (>= 1).
    spill_dir : parent of the temporary directory (None: the system's temporary directory)."""

    def __init__(self, tile_px: int, max_live: int = 8, spill_dir: str | Path | None = None) -> None:
        if max_live < 1:
            raise ValueError(f"max_live must be at least 1, got {max_live!r}")
        self.tile_px = int(tile_px)
        self.max_live = int(max_live)
        self._spill_parent = spill_dir
        self._dir: Path | None = None
        self._finalizer: weakref.finalize | None = None
        self._live: OrderedDict[TileKey, np.ndarray] = OrderedDict()
        self._on_disk: set[TileKey] = set()
        self.spills = 0         # tiles written to disk
        self.loads = 0          # tiles read back

    # -- access ---------------------------------------------------------------------
    def __contains__(self, key: TileKey) -> bool:
        return key in self._live or key in self._on_disk

    def __len__(self) -> int:
        return len(self._live) + len(self._on_disk)

    def keys(self) -> list[TileKey]:
        """Every tile that exists, sorted by (row, column)."""
        return sorted(set(self._live) | self._on_disk, key=lambda k: (k[1], k[0]))

    def get(self, key: TileKey) -> np.ndarray:
        """The tile for writing (created if new), made most recently used."""
        tile = self._live.get(key)
        if tile is not None:
            self._live.move_to_end(key)
            return tile
        if key in self._on_disk:
            tile = np.load(self._path(key))
            self._on_disk.discard(key)
            self.loads += 1
        else:
            tile = np.zeros((2, self.tile_px, self.tile_px), np.uint8)
        self._live[key] = tile
        self._evict()
        return tile

    def read(self, key: TileKey) -> np.ndarray:
        """The tile for reading (zeros if it does not exist), without changing what is live:
        a spilled tile is read into a fresh array (not kept), so iterating a large mosaic
        holds one extra tile at a time. (Not memory-mapped: the file is rewritten when the
        tile is spilled again, which would pull the pages from under a live map.)"""
        tile = self._live.get(key)
        if tile is not None:
            return tile
        if key in self._on_disk:
            return np.load(self._path(key))
        return np.zeros((2, self.tile_px, self.tile_px), np.uint8)

    def items(self) -> Iterator[tuple[TileKey, np.ndarray]]:
        """(key, tile) for every tile, read-only, sorted by (row, column)."""
        for key in self.keys():
            yield key, self.read(key)

    @property
    def live_count(self) -> int:
        return len(self._live)

    # -- spilling -------------------------------------------------------------------
    def _path(self, key: TileKey) -> Path:
        assert self._dir is not None
        return self._dir / f"tile_{key[0]}_{key[1]}.npy"

    def _evict(self) -> None:
        while len(self._live) > self.max_live:
            key, tile = self._live.popitem(last=False)
            if self._dir is None:
                self._dir = Path(tempfile.mkdtemp(prefix="survey-replay-mosaic-", dir=self._spill_parent))
                self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._dir), True)
            np.save(self._path(key), tile, allow_pickle=False)
            self._on_disk.add(key)
            self.spills += 1

    def close(self) -> None:
        """Drop every tile and remove the temporary directory."""
        self._live.clear()
        self._on_disk.clear()
        if self._finalizer is not None:
            self._finalizer()
            self._finalizer = None
        self._dir = None
