"""Give the heap's freed pages back to the system between stages.

A stage builds many small arrays and objects (a pair's keypoints, a front of the
factorisation) and frees them when it returns; glibc's allocator keeps the freed pages in
its arenas for reuse, so the process's resident size stays at the stage's peak, and the next
stage's own peak comes on top of it. `malloc_trim(0)` returns the free pages at the top of
each arena and the free whole pages inside them (glibc 2.8 and later), which lowers the
baseline each stage starts from. Elsewhere (macOS, musl) it does nothing.
"""
from __future__ import annotations

from crlb.allocation import return_free_pages


def release_freed_memory() -> bool:
    """Return the heap's free pages to the system; True where the C library can (glibc)."""
    return return_free_pages()
