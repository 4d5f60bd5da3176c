"""crlb.allocation: large blocks come from the heap inside the context, from mmap
outside it, and numpy's huge-page hint is restored."""
from __future__ import annotations

import numpy as np
import pytest

from crlb import allocation

glibc = pytest.mark.skipif(allocation._glibc() is None, reason="glibc only")


def in_heap(a: np.ndarray) -> bool:
    """Whether a's buffer lies in the process's [heap] mapping (/proc/self/maps)."""
    address = a.ctypes.data
    with open("/proc/self/maps") as maps:
        for line in maps:
            if line.rstrip().endswith("[heap]"):
                lo, hi = (int(x, 16) for x in line.split()[0].split("-"))
                if lo <= address < hi:
                    return True
    return False


@glibc
def test_large_blocks_reuse_the_heap_only_inside():
    size = 64 * 2 ** 20 // 8                       # 64 MB: above glibc's largest mmap threshold
    outside = np.ones(size)
    assert not in_heap(outside)
    del outside
    with allocation.dense_work_allocation():
        inside = np.ones(size)
        assert in_heap(inside)
        del inside
    after = np.ones(size)
    assert not in_heap(after)                      # glibc's mmap is back


@pytest.mark.skipif(allocation._hugepage_switch() is None, reason="numpy without the hint switch")
@pytest.mark.parametrize("before", [True, False])
def test_numpy_hugepage_hint_off_inside_and_restored(before):
    switch = allocation._hugepage_switch()
    original = switch(before)
    try:
        with allocation.dense_work_allocation(release=False):
            assert switch(False) is False          # it was off inside
        assert switch(before) is before            # and is back to `before` after
    finally:
        switch(original)


def test_context_is_harmless_where_it_cannot_act(monkeypatch):
    monkeypatch.setattr(allocation, "_glibc", lambda: None)
    monkeypatch.setattr(allocation, "_hugepage_switch", lambda: None)
    with allocation.dense_work_allocation():
        assert np.ones(10).sum() == 10
