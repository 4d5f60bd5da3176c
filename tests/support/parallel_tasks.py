"""Task functions for tests of crlb.parallel: module-level, so that worker processes (forked or
spawned; tests/support is on their path) can import them by name."""
from __future__ import annotations

import os
import signal
import time

import numpy as np

_offset = [0]


def walk(seed: int) -> bytes:
    """The bytes of a seeded random walk: a result equal bit for bit wherever it is computed."""
    return np.random.default_rng(seed).standard_normal(200).cumsum().tobytes()


def square(x: int) -> int:
    return x * x


def where(x: int) -> tuple[int, int]:
    """(x, the id of the process that ran it)."""
    return x, os.getpid()


def sleepy(task: tuple[int, float]) -> int:
    """x * x after sleeping s seconds, for task (x, s)."""
    x, s = task
    time.sleep(s)
    return x * x


def dies_at(task: tuple[int, int]) -> int:
    """x * x, but task (x, x) kills the process that runs it (as the kernel's OOM killer would)."""
    x, fatal = task
    if x == fatal:
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def fails_at(task: tuple[int, int]) -> int:
    x, bad = task
    if x == bad:
        raise ValueError(f"task {x} fails")
    return x * x


def set_offset(k: int) -> None:
    """Initializer: the state later tasks of this worker read."""
    _offset[0] = k


def plus_offset(x: int) -> int:
    return x + _offset[0]
