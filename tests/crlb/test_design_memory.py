"""Parallel design sweeps size their workers by the memory one cell needs.

- crlb.marginals.memory_estimate against the sizes of J and of the stored factor
  counted here from the supernode tree.
- crlb.design.ProcessMap: results in input order whatever the chunks; fit_memory
  caps the workers in flight to what fits (and warns), never below one.
- sweep tells a map_fn with fit_memory the densest cell's estimate before mapping.
"""
from __future__ import annotations

import numpy as np
import pytest

from crlb import SensorModel, boustrophedon, fisher_information, planned_graph
from crlb.design import ProcessMap, cell_memory_bytes, sweep
from crlb.marginals import memory_estimate


def test_memory_estimate_covers_j_and_grows_with_the_survey():
    model = SensorModel()
    sizes = []
    for n in (300, 1200):
        J = fisher_information(planned_graph(boustrophedon(0.2, 0.5, n, line_length=10.0), model), model)
        est = memory_estimate(J)
        j_bytes = J.data.nbytes + J.indices.nbytes + J.indptr.nbytes
        assert est > 2 * j_bytes
        sizes.append(est)
    assert sizes[1] > 3 * sizes[0]


def square(x):
    return x * x


def test_process_map_window_keeps_order_and_fits_memory():
    pm = ProcessMap(jobs=3, chunksize=2, mode="thread")
    assert list(pm(square, range(11))) == [x * x for x in range(11)]
    with pytest.warns(RuntimeWarning, match="1 worker"):
        assert pm.fit_memory(10e9, available=8e9) == 1          # 8 GB * 0.8 fits no second cell
    assert list(pm(square, range(7))) == [x * x for x in range(7)]
    assert pm.fit_memory(1e9, available=8e9) == 3               # six would fit: capped at jobs
    with pytest.warns(RuntimeWarning, match="2 worker"):
        assert pm.fit_memory(3e9, available=8e9) == 2


class RecordingMap:
    jobs = 2

    def __init__(self):
        self.told = None

    def fit_memory(self, bytes_per_cell):
        self.told = bytes_per_cell
        return 2

    def __call__(self, func, cells):
        return map(func, cells)


def test_sweep_sizes_workers_by_the_densest_cell():
    model = SensorModel()
    rec = RecordingMap()
    res = sweep([0.3, 0.5], [0.4, 0.6], 60, model, line_length=3.0, map_fn=rec)
    assert rec.told == pytest.approx(cell_memory_bytes([0.3], [0.4], 60, model, 3.0), rel=0.01)
    assert rec.told > 0
    assert np.all(np.isfinite(res.max_std_m))


def test_process_map_keeps_workers_busy_behind_a_slow_chunk():
    # Cell 0 finishes only once cell 3 has run: with two chunks in flight, that needs the
    # map to submit chunks 2 and 3 while chunk 0 is still running. Never more than two run.
    import threading

    last_ran = threading.Event()
    lock = threading.Lock()
    active = [0, 0]                     # now, most ever

    def cell(x):
        with lock:
            active[0] += 1
            active[1] = max(active[1], active[0])
        try:
            if x == 0:
                assert last_ran.wait(timeout=10), "chunk 0 held the others back"
            if x == 3:
                last_ran.set()
            return -x
        finally:
            with lock:
                active[0] -= 1

    pm = ProcessMap(jobs=2, chunksize=1, mode="thread")
    assert list(pm(cell, range(5))) == [0, -1, -2, -3, -4]
    assert active[1] == 2
