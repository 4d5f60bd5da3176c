"""Matching a mission's candidate pairs in worker processes on this machine.

Registering a pair is mostly Python and small numpy calls between the native kernels (kNN,
RANSAC), so it holds the GIL: a second thread made matching slower, not faster. Processes do
not share a GIL. Each worker process opens the mission's feature store read-only through its
snapshot (`FeatureStore.snapshot`: the spill file by its /proc path, so no features are copied
or sent) and registers chunks of pairs with `match_candidates`, the function one thread runs.
Every pair depends on its two images alone, and the chunks come back in candidate order, so
the links are those of one thread, bit for bit.

Worker processes are started with "spawn": forking a process whose OpenCV and OpenMP pools
have threads can deadlock the child. Starting them costs about a second each, so a mission is
matched in processes only from MIN_PAIRS candidate pairs up.

A spawned child imports the parent's main script before it runs anything. The command line
(`survey-replay`, `python -m replay.cli`) guards its entry point, but a user's script that runs
an analysis at module level would run it again in every child: `replay.processes.spawn_is_safe` keeps such
scripts (and interactive sessions without a main file are fine) in this thread. A pool that
cannot start, breaks (a child killed by the kernel, a pickling failure) or hangs (no chunk back
within CHUNK_TIMEOUT_S) raises ProcessMatchingError with the pairs already matched kept by the
caller.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import pickle
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from .store import FeatureStore, FeatureView, StoreSnapshot

MIN_PAIRS = 20_000       # below this, starting the processes costs more than they save
CHUNK_PAIRS = 256        # pairs per task: one round trip amortised over about 2 s of work
# A chunk takes about 2 s (the first one also waits for the workers to start). One that has
# not come back in this long has a worker that hangs without dying (a stopped process, a
# native pool deadlocked in it): the workers are killed and the caller matches the rest.
CHUNK_TIMEOUT_S = 300.0

_worker: dict[str, Any] = {}


class ProcessMatchingError(RuntimeError):
    """The worker processes could not start or stopped before their pairs were matched."""


def snapshot_of(features: object) -> tuple[StoreSnapshot, np.ndarray] | None:
    """(the store's snapshot, node -> image index) when `features` is a FeatureView over a
    FeatureStore that other processes can open; None otherwise."""
    if not isinstance(features, FeatureView) or not isinstance(features.store, FeatureStore):
        return None
    snap = features.store.snapshot()
    return None if snap is None else (snap, features.image_index)


def _start_worker(snap: StoreSnapshot, index: np.ndarray, states: np.ndarray | None, footprint_m: float,
                  params: Any, camera_yaw: float) -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)               # one process per core: no native pools on top
    _worker.update(view=FeatureView(FeatureStore.reader(snap), index), states=states, foot=footprint_m,
                   params=params, yaw=camera_yaw)


def _match_chunk(pairs: np.ndarray, pair_margin: np.ndarray) -> tuple[np.ndarray, list]:
    from .matching import match_candidates

    w = _worker
    return match_candidates(w["view"].__getitem__, pairs, pair_margin, w["states"], w["foot"], w["params"],
                            w["yaw"])


def match_in_processes(shared: tuple[StoreSnapshot, np.ndarray], candidates: np.ndarray, pair_margin: np.ndarray,
                       states: np.ndarray | None, footprint_m: float, params: Any, camera_yaw: float,
                       processes: int) -> Iterator[tuple[slice, tuple[np.ndarray, list]]]:
    """(rows, (inliers, [(row in chunk, PairMatch)])) for consecutive chunks of `candidates`, in
    order, matched by `processes` worker processes (see `match_candidates`)."""
    snap, index = shared
    n = len(candidates)
    chunks = [slice(k, min(k + CHUNK_PAIRS, n)) for k in range(0, n, CHUNK_PAIRS)]
    ctx = multiprocessing.get_context("spawn")
    try:
        pool = ProcessPoolExecutor(processes, mp_context=ctx, initializer=_start_worker,
                                   initargs=(snap, index, states, footprint_m, params, camera_yaw))
    except (OSError, ValueError) as exc:
        raise ProcessMatchingError(f"{type(exc).__name__}: {exc}") from exc
    try:
        window = 4 * processes
        submit: Callable[[slice], Any] = lambda c: pool.submit(_match_chunk, candidates[c], pair_margin[c])
        pending = deque(submit(c) for c in chunks[:window])
        for k, c in enumerate(chunks):
            try:
                res = pending.popleft().result(timeout=CHUNK_TIMEOUT_S)
            except TimeoutError:
                _kill_workers(pool)
                pool.shutdown(wait=False, cancel_futures=True)    # waiting would wait for ever
                raise ProcessMatchingError(f"no chunk of pairs came back in {CHUNK_TIMEOUT_S:g} s: "
                                           "a worker process hangs") from None
            if k + window < len(chunks):
                pending.append(submit(chunks[k + window]))
            yield c, res
    except (BrokenProcessPool, OSError, pickle.PicklingError, EOFError) as exc:
        raise ProcessMatchingError(f"{type(exc).__name__}: {exc}") from exc
    finally:
        pool.shutdown(cancel_futures=True)                        # a no-op after the one above


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """Kill the pool's processes: shutting a pool down waits for its running tasks, which a
    hanging worker never ends. The executor has no public handle on its processes (Python
    3.14 adds `terminate_workers`), hence the attribute, read defensively."""
    procs = getattr(pool, "_processes", None) or {}
    for proc in list(procs.values()):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            proc.kill()
