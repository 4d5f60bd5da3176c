"""Matching a mission's candidate pairs in worker processes on this machine: the workers' side.

Registering a pair is mostly Python and small numpy calls between the native kernels (kNN,
RANSAC), so it holds the GIL: a second thread makes matching slower, not faster. Processes do
not share a GIL. Each worker process opens the mission's feature store read-only through its
snapshot (`FeatureStore.snapshot`: the spill file by its /proc path, so no features are copied
or sent) and registers chunks of pairs with the function it is given at its start:
`matching.match_candidates`, the function one thread runs (given, not imported, because
`matching` imports this module). Every pair depends on its two images alone, and
`crlb.parallel.ordered_map` hands the chunks back in candidate order, so the links are those of
one thread, bit for bit.

Worker processes are started with "spawn" (`crlb.parallel.start_method(fork_safe=False)`):
forking a process whose OpenCV and OpenMP pools have threads can deadlock the child, and a
spawned child imports the main module, so a script without an `if __name__ == "__main__":`
guard is matched in this process. Starting them costs about a second each, so a mission is
matched in processes only from MIN_PAIRS candidate pairs up. A pool that cannot start, breaks
(a child killed by the kernel, a pickling failure) or hangs (a chunk not back within
CHUNK_TIMEOUT_S: its workers are killed) leaves the remaining pairs to the calling process,
with a line in the links' warnings.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .store import FeatureStore, FeatureView, StoreSnapshot

MIN_PAIRS = 20_000       # below this, starting the processes costs more than they save
CHUNK_PAIRS = 256        # pairs per task: one round trip amortised over about 2 s of work
# A chunk takes about 2 s. One that has not come back in this long has a worker that hangs
# without dying (a stopped process, a native pool deadlocked in it).
CHUNK_TIMEOUT_S = 300.0

_worker: dict[str, Any] = {}


def snapshot_of(features: object) -> tuple[StoreSnapshot, np.ndarray] | None:
    """(the store's snapshot, node -> image index) when `features` is a FeatureView over a
    FeatureStore that other processes can open; None otherwise."""
    if not isinstance(features, FeatureView) or not isinstance(features.store, FeatureStore):
        return None
    snap = features.store.snapshot()
    return None if snap is None else (snap, features.image_index)


def start_worker(snap: StoreSnapshot, index: np.ndarray, match: Callable[..., Any], *args: Any) -> None:
    """Initializer of a worker process: one native thread, the store opened through its
    snapshot, and the matching function with the arguments every chunk shares."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)               # one process per core: no native pools on top
    _worker.update(view=FeatureView(FeatureStore.reader(snap), index), match=match, args=args)


def match_chunk(task: tuple[np.ndarray, np.ndarray]) -> Any:
    """A worker's task: match(features_of, pairs, pair_margin, *args) for task (pairs,
    pair_margin), features_of reading the worker's store."""
    pairs, pair_margin = task
    return _worker["match"](_worker["view"].__getitem__, pairs, pair_margin, *_worker["args"])
