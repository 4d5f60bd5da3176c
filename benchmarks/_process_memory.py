"""Memory of a process tree for the benchmarks: the peak of the summed PSS (proportional set
size) of this process and its descendants, sampled from /proc (Linux). Pages shared between
the processes (libraries, copy-on-write data of a fork) count once in the sum, so it is what
the processes cost the machine together."""
from __future__ import annotations

import os
import threading


def pss_mb(pid: int) -> float:
    """Proportional set size of a process, MB: its private pages plus its share of the pages it
    shares (the libraries every worker maps count once in the sum, not once per process)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("Pss:")) / 1024
    except (OSError, StopIteration):
        return 0.0


def tree_pss_mb(pid: int) -> float:
    """PSS of a process and all its descendants, MB (children from /proc/PID/task/*/children)."""
    total, stack = 0.0, [pid]
    while stack:
        q = stack.pop()
        total += pss_mb(q)
        try:
            for task in os.listdir(f"/proc/{q}/task"):
                with open(f"/proc/{q}/task/{task}/children") as f:
                    stack.extend(int(c) for c in f.read().split())
        except OSError:
            pass
    return total


class TreePssPeak:
    """Peak of the summed PSS of this process and its children, MB, sampled every `interval_s`.
    Reading smaps_rollup walks the page tables under the process's memory lock, so on processes
    of several GB a fast sampler slows them down (measured: bench_marginals 10-25 % slower at 0.2 s)."""

    def __init__(self, interval_s: float = 0.2):
        self.interval_s = interval_s

    def __enter__(self) -> TreePssPeak:
        self.peak_mb, self._stop = tree_pss_mb(os.getpid()), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.peak_mb = max(self.peak_mb, tree_pss_mb(os.getpid()))

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
