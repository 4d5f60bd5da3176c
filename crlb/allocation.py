"""Memory allocation for the dense work of a factorisation (Linux, glibc).

A supernodal factorisation and its selected inversion allocate and free thousands
of dense blocks of 0.1-200 MB. Two defaults of the stack make each such block cost
far more in the kernel than its arithmetic:

- numpy asks for transparent huge pages on every array of 4 MB or more
  (madvise(MADV_HUGEPAGE)). With the common kernel setting
  /sys/kernel/mm/transparent_hugepage/defrag = madvise, each fault on such an
  array may compact memory synchronously until a 2 MB page is free, which on a
  machine that has been up for a while takes milliseconds per page. Measured on
  the 100,000-node L = 30 m survey (2-core VM, 8 h up): 11.5 s of system time
  and 26 s wall, against 3.9 s and 19 s without the hint.
- glibc serves blocks above its mmap threshold (128 kB at first, 32 MB at most)
  with a fresh mmap and unmaps them on free, so every such block is faulted in,
  and zeroed by the kernel, page by page again. On the cross-hatched
  100,000-node survey the kernel's page clearing took 33 % of all samples (perf),
  more than the dgemm kernel. With mmap switched off (M_MMAP_MAX = 0) and freed
  memory kept in the heap (a high trim threshold), blocks reuse pages instead:
  47.7 s -> 37.6 s wall on that case, 2.7 M -> 1.0 M page faults, the same peak.

`dense_work_allocation` switches numpy's hint off and glibc's mmap off for the
duration, keeps freed memory in the heap, and afterwards switches mmap back on
(with the thresholds glibc's dynamic rule would reach) and, after a large job,
hands the heap's free pages back (malloc_trim),
so the process's resident size after the call is as before. A forked subtree
worker (`crlb.subtree_processes`) inherits the settings. Elsewhere (macOS, musl,
Windows) only numpy's hint is changed.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import functools
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
KEEP_FREED_BYTES = 2 ** 31 - 1              # trim threshold during the work (mallopt takes an int)
# Afterwards: mmap back on, with the thresholds glibc's own dynamic rule reaches once a large
# block has been freed (any mallopt call switches that rule off for good). glibc's initial
# 128 kB trim threshold would instead shrink the heap on nearly every free and fault the pages
# in again (measured: Fisher information of a 1060-node plan 11.8 ms instead of 8.9 ms).
AFTER_MMAP_THRESHOLD_BYTES = 32 * 2 ** 20   # DEFAULT_MMAP_THRESHOLD_MAX on 64-bit
AFTER_TRIM_THRESHOLD_BYTES = 2 * AFTER_MMAP_THRESHOLD_BYTES
DEFAULT_MMAP_MAX = 65536


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt, libc.malloc_trim        # noqa: B018  (musl has neither)
    except (OSError, AttributeError):
        return None
    return libc


def _hugepage_switch():
    """numpy's setter of its huge-page hint (returns the previous value), or None."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    return getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)


def return_free_pages() -> bool:
    """Hand the heap's free pages back to the system now (glibc malloc_trim: the free
    pages at the top of each arena and the free whole pages inside them); True where
    the C library can, False elsewhere. Called before forking, so that free pages are
    not shared with the child copy-on-write, and between the analysis's stages."""
    libc = _glibc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True


@contextmanager
def dense_work_allocation(release: bool = True) -> Iterator[None]:
    """Allocate large dense blocks without huge-page compaction or per-block mmap
    (see the module docstring). With `release`, the heap's free pages are returned
    on exit; small jobs skip it: the next call would fault the same pages in again
    (plan G, 1,060 nodes: 23 ms a call without, 49 ms with)."""
    switch = _hugepage_switch()
    previous = switch(False) if switch is not None else None
    libc = _glibc()
    if libc is not None:
        libc.mallopt(_M_MMAP_MAX, 0)
        libc.mallopt(_M_TRIM_THRESHOLD, KEEP_FREED_BYTES)
    try:
        yield
    finally:
        if switch is not None:
            switch(bool(previous))
        if libc is not None:
            libc.mallopt(_M_MMAP_MAX, DEFAULT_MMAP_MAX)
            libc.mallopt(_M_MMAP_THRESHOLD, AFTER_MMAP_THRESHOLD_BYTES)
            libc.mallopt(_M_TRIM_THRESHOLD, AFTER_TRIM_THRESHOLD_BYTES)
            if release:
                libc.malloc_trim(0)
