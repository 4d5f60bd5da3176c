"""Exact two-nearest-neighbour search of binary (ORB) descriptors under the Hamming distance.

The Lowe ratio test needs, for every descriptor of image a, its nearest and second-nearest
descriptor of image b. This is a brute-force search over all |a| x |b| pairs, and it is the
largest cost of registering a survey's images (about half the CPU time of the analysis).

Two exact implementations give the same distances:

- faiss (`faiss.knn_hamming`, Meta's similarity-search library): 256-bit codes compared with
  hardware popcount in blocks, about 3x faster than OpenCV's on this machine;
- OpenCV (`cv2.batchDistance(..., NORM_HAMMING, K=2)`, the kernel of BFMatcher.knnMatch),
  used when faiss is not installed.

Ties: the distances of both neighbours are exact in both, so a ratio test `d0 < r * d1` gives
the same verdict; when d0 < d1 the nearest neighbour is unique, so its index agrees too. (When
d0 == d1 the indices may differ, but such a match never passes the ratio test.)

faiss parallelises a search with OpenMP; the matching stage already runs pairs on several
threads, so each calling thread asks for one OpenMP thread (an OpenMP setting is per thread).

`knn2_blocks` runs many small searches of one image pair (each pyramid level of a against
the nearby levels of b) into one pair of output arrays. It calls faiss's heap search
(`hammings_knn_hc`, what `faiss.knn_hamming` wraps) directly, with no per-block wrapper,
validation or array allocation: the guided search of a pair is about eight blocks of a few
dozen rows, where that per-call overhead was a fifth of the matching time.
"""
from __future__ import annotations

import threading
from types import ModuleType
from typing import Any

import cv2
import numpy as np

_faiss: ModuleType | None
try:
    import faiss
    _faiss = faiss
except ImportError:        # an optional accelerator: OpenCV gives the same neighbours
    _faiss = None

_thread = threading.local()

#: Distance written for rows of `knn2_blocks` that have no neighbour pair: above any real
#: Hamming distance (at most 8 x the descriptor width), so a ratio test d0 < r * d1 fails.
NO_NEIGHBOUR = np.iinfo(np.int32).max


def backend() -> str:
    """"faiss" or "opencv": the implementation `knn2` uses."""
    return "faiss" if _faiss is not None else "opencv"


def knn2(da: np.ndarray, db: np.ndarray, use_faiss: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and second-nearest neighbour in `db` of every row of `da`.

    da : (m, bytes) uint8 descriptors; db : (n, bytes) uint8, n >= 2, same width.
    use_faiss : force a backend (None: faiss when installed).
    Returns (dist (m, 2) int32 Hamming distances in bits, ascending; idx (m, 2) int64 rows of db).
    """
    da = np.ascontiguousarray(da, dtype=np.uint8)
    db = np.ascontiguousarray(db, dtype=np.uint8)
    if da.ndim != 2 or db.ndim != 2 or da.shape[1] != db.shape[1] or len(db) < 2:
        raise ValueError(f"knn2 needs (m, w) and (n >= 2, w) uint8 descriptors, got {da.shape} and {db.shape}")
    if len(da) == 0:
        return np.zeros((0, 2), np.int32), np.zeros((0, 2), np.int64)
    if (_faiss is not None) if use_faiss is None else use_faiss:
        if _faiss is None:
            raise RuntimeError("faiss is not installed (pip install faiss-cpu)")
        return _faiss_knn2(_faiss, da, db)
    dist, idx = cv2.batchDistance(da, db, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
    return dist.astype(np.int32, copy=False), idx.astype(np.int64, copy=False)


def _one_omp_thread(faiss: Any) -> None:
    """One OpenMP thread for faiss calls from this thread (see the module docstring)."""
    if not getattr(_thread, "one_omp_thread", False):
        faiss.omp_set_num_threads(1)
        _thread.one_omp_thread = True


def _faiss_knn2(faiss: Any, da: np.ndarray, db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    _one_omp_thread(faiss)
    dist, idx = faiss.knn_hamming(da, db, 2)
    return dist.astype(np.int32, copy=False), idx.astype(np.int64, copy=False)


def knn2_blocks(da: np.ndarray, db: np.ndarray, blocks: list[tuple[int, int, int, int]],
                use_faiss: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`knn2` of row blocks of `da`, each against its own row range of `db`.

    da : (m, bytes) uint8, db : (n, bytes) uint8, C-contiguous, same width.
    blocks : (a0, a1, b0, b1): rows da[a0:a1] search db[b0:b1]; the a ranges must not overlap.
    Returns dist (m, 2) int32 and idx (m, 2) int64 (rows of the whole db), as `knn2` gives for
    each block. Rows in no block, or whose range of db has fewer than two rows, get
    dist NO_NEIGHBOUR and idx -1.
    """
    if da.dtype != np.uint8 or db.dtype != np.uint8 or da.ndim != 2 or db.ndim != 2 \
            or da.shape[1] != db.shape[1] or not (da.flags.c_contiguous and db.flags.c_contiguous):
        raise ValueError(f"knn2_blocks needs C-contiguous (m, w) and (n, w) uint8 descriptors, got "
                         f"{da.dtype} {da.shape} and {db.dtype} {db.shape}")
    dist = np.full((len(da), 2), NO_NEIGHBOUR, np.int32)
    idx = np.full((len(da), 2), -1, np.int64)
    faiss = _faiss if (use_faiss is None or use_faiss) else None
    if use_faiss and faiss is None:
        raise RuntimeError("faiss is not installed (pip install faiss-cpu)")
    width = da.shape[1]
    if faiss is not None:
        _one_omp_thread(faiss)
        heap = faiss.int_maxheap_array_t()          # one heap header, pointed at each block's rows
        heap.k = 2
    for a0, a1, b0, b1 in blocks:
        if a1 <= a0 or b1 - b0 < 2:
            continue
        if faiss is None:
            d, i = cv2.batchDistance(da[a0:a1], db[b0:b1], cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
            dist[a0:a1], idx[a0:a1] = d, i
        else:
            # hammings_knn_hc heapifies the rows itself (knn_hamming's own heapify repeats it).
            heap.nh = a1 - a0
            heap.val, heap.ids = faiss.swig_ptr(dist[a0:a1]), faiss.swig_ptr(idx[a0:a1])
            faiss.hammings_knn_hc(heap, faiss.swig_ptr(da[a0:a1]), faiss.swig_ptr(db[b0:b1]), b1 - b0, width, 1)
        idx[a0:a1] += b0
    return dist, idx
