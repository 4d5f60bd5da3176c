"""The ORB features of a mission's images, compact and mostly on disk.

A day-long mission has 100,000 images of about 45 kB of features each (1,000 keypoints:
positions float32, responses float32, descriptors 32 bytes, pyramid levels int8). Holding them
all until matching ends would take 4.5 GB. The store keeps per image only a few numbers in
memory (keypoint count, density, sizes, ok: about 40 bytes) and appends the arrays to one
anonymous temporary file (deleted by the system when the store is closed or the process ends),
reading an image's features back on demand. The images that matching is working on are cached
(least recently used out): candidate pairs come sorted by their first image, and a pair's second
image lies at most about two tracklines later, so a cache of a few hundred images serves them.
Reads go through the page cache with pread, not a memory map, so the process's resident memory
does not grow with the file.

The store is a Sequence[ImageFeatures]: `store[i]`, `len(store)`, iteration; `ok`, `counts`,
`density` give the per-image numbers without reading the file. Thread-safe for readers.
"""
from __future__ import annotations

import os
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, overload

import numpy as np

from .image_features import ImageFeatures

#: Images whose features stay in memory after use (about 45 kB each at 1,000 keypoints).
DEFAULT_CACHE_IMAGES = 512
_DESC = 32


def _record_bytes(k: int) -> int:
    """Bytes of one image's arrays: keypoints 8k, responses 4k, descriptors 32k, octaves k,
    padded to 8 so every record (and every float32 array in it) stays aligned."""
    raw = 8 * k + 4 * k + _DESC * k + k
    return raw + (-raw) % 8


class FeatureSequence(Sequence[ImageFeatures]):
    """A Sequence of per-image features: indexing by int (negative from the end) or slice.
    Subclasses give `__len__` and `feature(k)` for 0 <= k < len."""

    def feature(self, k: int) -> ImageFeatures:
        raise NotImplementedError

    @overload
    def __getitem__(self, index: int) -> ImageFeatures: ...

    @overload
    def __getitem__(self, index: slice) -> list[ImageFeatures]: ...

    def __getitem__(self, index: int | slice) -> ImageFeatures | list[ImageFeatures]:
        n = len(self)
        if isinstance(index, slice):
            return [self.feature(k) for k in range(*index.indices(n))]
        k = int(index) + (n if int(index) < 0 else 0)
        if not 0 <= k < n:
            raise IndexError(f"image {index} of {n}")
        return self.feature(k)


class FeatureStore(FeatureSequence):
    """Features of images 0..n-1 (see the module docstring). `put` each index once, in any
    order, from one thread; read from any number of threads. Close it (or use it as a context
    manager) to drop the file; indices never put read as empty features (ok False)."""

    def __init__(self, spill_dir: str | os.PathLike | None = None,
                 cache_images: int = DEFAULT_CACHE_IMAGES) -> None:
        # anonymous: the system deletes it when it is closed or the process ends
        file = tempfile.TemporaryFile(dir=None if spill_dir is None else Path(spill_dir))  # noqa: SIM115
        cap = 1024
        self._attach(file, file.fileno(), 0, cache_images, np.full(cap, -1, np.int64), np.zeros(cap, np.int32),
                     np.zeros((cap, 4), np.int32), np.zeros(cap, np.float32), np.zeros(cap, bool),
                     np.zeros(cap, bool))
        self._n = 0                 # capacity 1024, nothing put yet

    def _attach(self, file: IO[bytes] | None, fd: int, end: int, cache_images: int, offset: np.ndarray,
                count: np.ndarray, size: np.ndarray, density: np.ndarray, ok: np.ndarray, extras: np.ndarray) -> None:
        """The state of a store over spill file `fd` (owned by `file`, None: opened by fd alone)."""
        self._file, self._fd, self._end = file, fd, end
        self._offset, self._count, self._size = offset, count, size     # size: working w, h, original w, h
        self._density, self._ok, self._extras = density, ok, extras     # extras: octaves / responses present
        self._n = len(offset)
        self._cache: OrderedDict[int, ImageFeatures] = OrderedDict()
        self._cache_images = max(1, int(cache_images))
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ writing
    def _grow(self, n: int) -> None:
        cap = len(self._offset)
        if n <= cap:
            return
        new = max(n, 2 * cap)
        for name, fill in (("_offset", -1), ("_count", 0), ("_density", 0), ("_ok", False), ("_extras", False)):
            old = getattr(self, name)
            arr = np.full(new, fill, old.dtype)
            arr[:cap] = old
            setattr(self, name, arr)
        size = np.zeros((new, 4), np.int32)
        size[:cap] = self._size
        self._size = size

    def put(self, index: int, f: ImageFeatures) -> None:
        """Store the features of image `index`."""
        i = int(index)
        if i < 0:
            raise ValueError(f"image index must be >= 0, got {index}")
        self._grow(i + 1)
        k = f.n
        rec = bytearray(_record_bytes(k))
        o = 0
        for arr, nbytes in ((np.asarray(f.keypoints, np.float32).reshape(k, 2), 8 * k),
                            (np.zeros(k, np.float32) if f.responses is None else
                             np.asarray(f.responses, np.float32).reshape(k), 4 * k),
                            (np.asarray(f.descriptors, np.uint8).reshape(k, _DESC), _DESC * k),
                            (np.zeros(k, np.int8) if f.octaves is None else
                             np.asarray(f.octaves, np.int8).reshape(k), k)):
            rec[o:o + nbytes] = np.ascontiguousarray(arr).tobytes()
            o += nbytes
        with self._lock:
            os.pwrite(self._fd, rec, self._end)
            self._offset[i] = self._end
            self._end += len(rec)
            self._count[i] = k
            self._density[i] = f.density
            self._ok[i] = f.ok
            self._size[i] = (*f.size, *f.original_size)
            self._extras[i] = f.octaves is not None and f.responses is not None
            self._n = max(self._n, i + 1)
            self._cache.pop(i, None)

    def reserve(self, n: int) -> None:
        """Make the store n images long (images never put read as empty)."""
        self._grow(n)
        self._n = max(self._n, int(n))

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return self._n

    def feature(self, i: int) -> ImageFeatures:
        with self._lock:
            hit = self._cache.get(i)
            if hit is not None:
                self._cache.move_to_end(i)
                return hit
            offset, k = int(self._offset[i]), int(self._count[i])
        if offset < 0:
            return ImageFeatures.empty()
        f = self._read(i, offset, k)
        with self._lock:
            self._cache[i] = f
            while len(self._cache) > self._cache_images:
                self._cache.popitem(last=False)
        return f

    def _read(self, i: int, offset: int, k: int) -> ImageFeatures:
        buf = os.pread(self._fd, _record_bytes(k), offset)
        kp = np.frombuffer(buf, np.float32, 2 * k, 0).reshape(k, 2)
        resp = np.frombuffer(buf, np.float32, k, 8 * k)
        desc = np.frombuffer(buf, np.uint8, _DESC * k, 12 * k).reshape(k, _DESC)
        octv = np.frombuffer(buf, np.int8, k, (12 + _DESC) * k)
        w, h, ow, oh = (int(v) for v in self._size[i])
        extras = bool(self._extras[i])
        return ImageFeatures(kp, desc, (w, h), (ow, oh), float(self._density[i]), bool(self._ok[i]),
                             octv if extras else None, resp if extras else None)

    def __iter__(self) -> Iterator[ImageFeatures]:
        for i in range(self._n):
            yield self[i]

    @property
    def ok(self) -> np.ndarray:
        """(n,) bool: the image was read."""
        return self._ok[:self._n].copy()

    @property
    def counts(self) -> np.ndarray:
        """(n,) keypoints per image."""
        return self._count[:self._n].astype(np.int64)

    @property
    def density(self) -> np.ndarray:
        """(n,) density scores."""
        return self._density[:self._n].astype(float)

    @property
    def nbytes_on_disk(self) -> int:
        return self._end

    # ------------------------------------------------------------------ other processes
    def snapshot(self) -> StoreSnapshot | None:
        """What another process on this machine needs to read the features put so far (see
        StoreSnapshot), or None where the anonymous file has no path (systems without /proc)."""
        path = f"/proc/{os.getpid()}/fd/{self._fd}"
        if not os.path.exists(path):
            return None
        n = self._n
        return StoreSnapshot(path, self._offset[:n].copy(), self._count[:n].copy(), self._size[:n].copy(),
                             self._density[:n].copy(), self._ok[:n].copy(), self._extras[:n].copy())

    @classmethod
    def reader(cls, snap: StoreSnapshot, cache_images: int = DEFAULT_CACHE_IMAGES) -> FeatureStore:
        """A read-only store over another process's spill file (`snapshot`)."""
        store = cls.__new__(cls)
        store._attach(None, os.open(snap.path, os.O_RDONLY), -1, cache_images, snap.offset, snap.count,
                      snap.size, snap.density, snap.ok, snap.extras)
        return store

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        with self._lock:
            self._cache.clear()
        if self._file is None:
            os.close(self._fd)
        else:
            self._file.close()

    def __enter__(self) -> FeatureStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class StoreSnapshot:
    """A FeatureStore as another process sees it (`FeatureStore.reader`): the path of its
    anonymous spill file through /proc (the file lives as long as the writing process keeps it
    open) and the per-image records: offset (n,) int64 bytes into the file (-1: never put),
    count (n,) keypoints, size (n, 4) working and original (w, h) px, density (n,), ok (n,)
    and extras (n,) (octaves and responses stored)."""

    path: str
    offset: np.ndarray
    count: np.ndarray
    size: np.ndarray
    density: np.ndarray
    ok: np.ndarray
    extras: np.ndarray


class FeatureView(FeatureSequence):
    """The features of a subset of a store's images, in a given order (e.g. the nodes of a
    trajectory: view[node] = store[image_index[node]]), with the per-image numbers.
    `image_index` (not `index`, which a Sequence has as a method): -1 where a node has no image."""

    def __init__(self, store: Sequence[ImageFeatures], index: np.ndarray) -> None:
        self.store = store
        self.image_index = np.asarray(index, dtype=np.int64).reshape(-1)

    def __len__(self) -> int:
        return len(self.image_index)

    def feature(self, i: int) -> ImageFeatures:
        j = int(self.image_index[i])
        return ImageFeatures.empty() if j < 0 else self.store[j]

    def _numbers(self, name: str, default: Callable[[], np.ndarray]) -> np.ndarray:
        src = getattr(self.store, name, None)
        if src is None:
            return default()         # only then read every image: a store has the numbers
        values = np.asarray(src)
        out = np.zeros(len(self.image_index), values.dtype)
        ok = self.image_index >= 0
        out[ok] = values[self.image_index[ok]]
        return out

    @property
    def ok(self) -> np.ndarray:
        return self._numbers("ok", lambda: np.array([f.ok for f in self], dtype=bool))

    @property
    def counts(self) -> np.ndarray:
        return self._numbers("counts", lambda: np.array([f.n for f in self], dtype=np.int64))

    @property
    def density(self) -> np.ndarray:
        return self._numbers("density", lambda: np.array([f.density for f in self], dtype=float))


def feature_numbers(features: Sequence[ImageFeatures]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ok, counts, density) per image of any feature sequence, without reading a store's file."""
    ok, counts, density = (getattr(features, name, None) for name in ("ok", "counts", "density"))
    if ok is None or counts is None or density is None:
        items = [ImageFeatures.empty() if f is None else f for f in features]
        return (np.array([f.ok for f in items], dtype=bool), np.array([f.n for f in items], dtype=np.int64),
                np.array([f.density for f in items], dtype=float))
    return np.asarray(ok, bool), np.asarray(counts, np.int64), np.asarray(density, float)
