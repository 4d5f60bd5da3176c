"""A design sweep on a dask.distributed cluster: a `map_fn` for `crlb.design.sweep`.

`crlb.design.evaluate_plan` is pure, so the cells of a (d, h) grid can go anywhere. They go in
chunks (one task per chunk: a cell of 1,060 nodes costs about 30 ms, a task's overhead is about
1 ms), with a bounded window of chunks in flight so that a 20,000-cell grid does not queue
20,000 results on the driver; results come back in input order, so the sweep's arrays are the
same, value for value, as those of the local sweep.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from .cluster import total_threads

#: Chunks in flight per worker thread (keeps every thread busy while results stream back).
WINDOW_PER_THREAD = 3


def evaluate_chunk(func: Callable[[Any], Any], cells: list) -> list:
    """func over a chunk of cells, on a worker."""
    return [func(c) for c in cells]


def worker_memory_limits(client: Any) -> list[float]:
    """Each worker's memory limit, bytes (inf where unlimited)."""
    try:
        workers = client.scheduler_info()["workers"].values()
        return [float(w.get("memory_limit") or math.inf) for w in workers]
    except Exception:
        return [math.inf]


class DaskMap:
    """`map_fn` for `crlb.design.sweep` over a distributed.Client.

    chunksize: cells per task (None: about 8 tasks per worker thread, at most 16 cells each).
    `fit_memory(bytes_per_cell)` (called by `sweep` with the densest cell's estimate) caps the
    tasks in flight to what the workers' memory limits hold, as `crlb.design.ProcessMap` does.
    """

    def __init__(self, client: Any, chunksize: int | None = None) -> None:
        self.client = client
        self.jobs = total_threads(client)
        self.parallel = self.jobs
        self.chunksize = chunksize

    def fit_memory(self, bytes_per_cell: float) -> int:
        """Run at most as many cells at once as the workers' memory holds (80 % of each limit)."""
        fit = sum(int(0.8 * m // max(bytes_per_cell, 1.0)) if math.isfinite(m) else self.jobs
                  for m in worker_memory_limits(self.client))
        self.parallel = max(1, min(self.jobs, fit))
        return self.parallel

    def __call__(self, func: Callable[[Any], Any], cells: Iterable) -> Iterator:
        cells = list(cells)
        size = self.chunksize or max(1, min(16, math.ceil(len(cells) / (8 * self.jobs))))
        chunks = [cells[i:i + size] for i in range(0, len(cells), size)]
        window: deque = deque()
        nxt = 0
        limit = max(1, WINDOW_PER_THREAD * self.parallel)
        try:
            while nxt < len(chunks) or window:
                while nxt < len(chunks) and len(window) < limit:
                    window.append(self.client.submit(evaluate_chunk, func, chunks[nxt], pure=False))
                    nxt += 1
                yield from window.popleft().result()
        finally:
            for fut in window:          # an interrupted sweep leaves nothing running
                fut.cancel()
