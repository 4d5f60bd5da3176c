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
"""
from __future__ import annotations

import threading
from typing import Any

import cv2
import numpy as np

try:
    import faiss as _faiss
except ImportError:        # an optional accelerator: OpenCV gives the same neighbours
    _faiss = None

_thread = threading.local()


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


def _faiss_knn2(faiss: Any, da: np.ndarray, db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not getattr(_thread, "one_omp_thread", False):
        faiss.omp_set_num_threads(1)
        _thread.one_omp_thread = True
    dist, idx = faiss.knn_hamming(da, db, 2)
    return dist.astype(np.int32, copy=False), idx.astype(np.int64, copy=False)
