"""release_freed_memory hands freed heap pages back: measured on this process's RSS."""
from __future__ import annotations

import sys

import pytest

from replay.analysis.memory import release_freed_memory


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_freed_pages_below_a_live_block_go_back_to_the_system():
    # 200 MB in 2 KiB blocks (malloc'd, below the mmap threshold), then one block kept on top
    # of them: free() cannot shrink the heap past it, so the pages stay resident until trimmed.
    blocks = [bytearray(b"x" * 2048) for _ in range(100_000)]
    top = bytearray(b"y" * 2048)
    before_free = rss_mb()
    del blocks
    freed = rss_mb()
    assert release_freed_memory()
    trimmed = rss_mb()
    assert before_free - freed < 50                 # free() alone kept most of the pages
    assert freed - trimmed > 150                    # the trim gave them back
    assert top[0] == ord("y")
