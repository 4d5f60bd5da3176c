"""A METIS nested-dissection order computed in a forked process, while the caller goes on.

pymetis holds the GIL for the whole call (a Python thread beside it ran at 23 % of
its speed, measured), so only a process can overlap it with the rest of the
analysis's set-up: on the 100,000-node surveys METIS takes about 1.1 s, and the
checks, the split into parts and the band estimate that can run beside it about
0.7 s. The child is forked (it shares the node graph copy-on-write; METIS takes no
lock another thread could hold), sends the order's bytes and exits. If it cannot
start or fails, the order is computed here when it is asked for: METIS is
deterministic, so the order, and every result, is the same either way.

Why not `crlb.parallel`'s map (one task, begun now, collected later): its pool pickles
the task's arguments to the worker, and pickling the graph costs this process 70-90 ms
of CPU, in the pool's threads, during the 0.7 s it should overlap (2.4 million entries,
measured), where a fork shares it for nothing. It uses the module's fork pieces.
"""
from __future__ import annotations

import multiprocessing
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

import numpy as np
import scipy.sparse as sp

from .ordering import nested_dissection_order
from .parallel import fork_available, start_forked, stop_process

# Below this many graph entries METIS is quicker than a fork (and design-sweep plans,
# about 40,000 entries, take the band ordering anyway).
FORK_FROM_NNZ = 500_000


def _child(graph: sp.csr_matrix, conn: Connection) -> None:
    try:
        conn.send_bytes(np.ascontiguousarray(nested_dissection_order(graph), dtype=np.int64).tobytes())
    finally:
        conn.close()


class PendingOrder:
    """`nested_dissection_order(graph)`, begun now; `result()` waits for it."""

    def __init__(self, graph: sp.csr_matrix):
        self.graph = graph
        self._order: np.ndarray | None = None
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None
        if graph.nnz < FORK_FROM_NNZ or not fork_available():
            return
        context = multiprocessing.get_context("fork")
        receive, send = context.Pipe(duplex=False)
        process = context.Process(target=_child, args=(graph, send), daemon=True, name="crlb-metis")
        failure = start_forked(process)
        send.close()
        if failure:                          # no process to be had: METIS runs here when asked
            receive.close()
            return
        self._process, self._conn = process, receive

    @property
    def in_child(self) -> bool:
        """Whether a child process is computing the order."""
        return self._process is not None

    def result(self) -> np.ndarray:
        """The order (new -> old), from the child or, if it failed, computed here."""
        if self._order is None:
            if self._conn is not None:
                try:
                    order = np.frombuffer(self._conn.recv_bytes(), dtype=np.int64)
                    if len(order) == self.graph.shape[0]:
                        self._order = order.copy()
                except (EOFError, OSError):
                    pass
                self.close()
            if self._order is None:
                self._order = nested_dissection_order(self.graph)
        return self._order

    def close(self) -> None:
        """Stop waiting: close the pipe and end the child (an error elsewhere, or done)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._process is not None:
            stop_process(self._process, wait_s=0.1)
            self._process = None
