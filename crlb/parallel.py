"""Parallel work on this machine: an ordered, bounded map over tasks, and the process pieces
that the project's parallel code shares.

The map (`TaskMap`, fed one task at a time; `ordered_map`, over an iterable) runs
fn(task) for every task in one of four modes: worker processes started by "fork" or
"spawn" (a concurrent.futures process pool), "thread" (a thread pool), or "inline" (the
calling thread). Its contract, the same in every mode:

- Order: results come back in input order, each one fn(task) of its own task, once.
- Bounded: at most `window` tasks are outstanding (submitted, result not yet handed back).
  A pool runs a task as soon as one of its `workers` is free, not when the task ahead of it
  is handed back, so a slow task idles no other worker while the window has room; the caller
  waits only when the window is full, and then for the oldest task. Memory holds at most
  `window` tasks and results, however long the input.
- Timeout: the caller waits at most `timeout_s` for the result it needs next; the first
  result from a process pool may take `start_s` longer, for the workers' start (a spawned
  child imports the main module and the task's modules, about a second each).
- Fallback: when the pool cannot start, breaks (a worker died: killed by the kernel, a
  crash; a task or its result could not be sent) or a task times out, `on_fallback` is called
  with a `Fallback` saying why (default: `warnings.warn`), the worker processes are killed
  (a thread cannot be: a hung one is left behind), and every
  task not yet handed back, and every later one, is done in the calling thread by `local`
  (default fn), in input order, whether or not a worker had finished it. A caller whose
  tasks build on each other (one worker, tasks in order) can thus resume from its last
  result. An exception raised by a task itself is raised to the caller, as it would be here.
- Same results in any mode, when fn and local compute the same function of the task and
  the tasks are independent, or there is one worker (a process pool runs one worker's tasks
  in submission order).

fn runs in worker processes, so it and the tasks must pickle (a module-level function);
`initializer(*initargs)` runs in each worker process first (worker state, such as a file
opened once). `local` runs in threads, inline and after a fallback: it may be a closure.

Start methods (`start_method`). "fork" starts a child in milliseconds and shares the parent's
memory copy-on-write, but the child has only the thread that forked: a lock that another
thread (a native pool's: OpenCV, OpenMP) held at the fork stays locked in the child for
ever. So fork is used only where the caller says nothing the child runs takes such a lock
(`fork_safe`), and only on Linux (macOS's system libraries are not fork-safe). "spawn" starts
a fresh interpreter, safe whatever threads run here, but the child imports the parent's main
module first: only where that has no side effects (`spawn_is_safe`). Neither inside a
daemonic process (a dask worker, a pool's worker), which may have no children.

Users: `crlb.design.process_map` (sweep cells), `replay.vision.matching` (pairs, in processes
or threads), `replay.vision.features.StreamingExtractor` (images on threads) and
`replay.mosaic.quality_process` (link scoring, one stateful worker). Process code whose work
is not a map of independent tasks (`crlb.subtree_processes`: a
two-way exchange with the parent over pipes; `crlb.metis_process`: one task begun now and
collected later, its input shared copy-on-write) uses `fork_available`, `start_forked` and
`stop_process`.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import pickle
import re
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import BrokenExecutor, Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from typing import Any, Generic, Literal, TypeVar

T = TypeVar("T")
R = TypeVar("R")
Mode = Literal["fork", "spawn", "thread", "inline"]

#: Extra seconds the first result of a process pool may take (its workers' start, imports included).
START_S = 60.0

# Errors of the pool rather than of the task: a worker died or a task or result could not be
# sent. A task that raises one of them itself is done again here, where it raises it again.
_POOL_ERRORS: tuple[type[BaseException], ...] = (BrokenExecutor, OSError, EOFError, pickle.PicklingError)
# ... and what starting a worker raises when there is none to be had (EAGAIN, ENOMEM, a thread
# limit: OSError, RuntimeError; a daemonic parent: AssertionError).
_START_ERRORS: tuple[type[BaseException], ...] = (*_POOL_ERRORS, RuntimeError, ValueError, AssertionError)

_MAIN_GUARD = re.compile(r"""^if\s+__name__\s*==\s*['"]__main__['"]\s*:""", re.M)


def processes_available() -> bool:
    """Whether this process may start worker processes: not a daemonic one (a dask worker,
    a multiprocessing pool's worker), which may have no children."""
    return not multiprocessing.current_process().daemon


def fork_available() -> bool:
    """Whether fork can start workers here: Linux, where fork is a start method and OpenBLAS
    and glibc's allocator are fork-safe, and `processes_available`."""
    return (sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and processes_available())


def spawn_is_safe() -> bool:
    """Whether a spawned child can import this process's main module without side effects:
    run as a module (`python -m`: the child imports it under another name), no main file
    (an interactive session, an embedded interpreter), or a main script with an
    `if __name__ == "__main__":` guard (the console script `survey-replay` has one). A user's
    script that runs an analysis at module level would run it again in every child."""
    main = sys.modules.get("__main__")
    if main is None or getattr(main, "__spec__", None) is not None:
        return True
    path = getattr(main, "__file__", None)
    if path is None:
        return True
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return _MAIN_GUARD.search(f.read()) is not None
    except OSError:
        return False


def start_method(fork_safe: bool) -> Literal["fork", "spawn"] | None:
    """How to start worker processes here (module docstring): "fork" if the caller says it is
    safe (`fork_safe`: nothing the children run takes a lock another thread of this process may
    hold) and `fork_available`; else "spawn" if `spawn_is_safe`; None if neither (work here)."""
    if fork_safe and fork_available():
        return "fork"
    if processes_available() and spawn_is_safe():
        return "spawn"
    return None


def start_forked(process: BaseProcess) -> str:
    """Start a fork-context process; "" if it started, else why not (no process to be had:
    EAGAIN, ENOMEM, a daemonic parent)."""
    try:
        with _forking():
            process.start()
    except (OSError, AssertionError) as exc:
        return str(exc) or type(exc).__name__
    return ""


def stop_process(process: BaseProcess, wait_s: float = 5.0) -> None:
    """Wait up to wait_s seconds for a started process to end, then kill it."""
    with contextlib.suppress(OSError, ValueError, AssertionError):
        process.join(timeout=wait_s)
        if process.is_alive():
            process.kill()
            process.join()


@contextlib.contextmanager
def _forking() -> Iterator[None]:
    """Python 3.12+ warns on forking a process with threads; the callers that fork have said
    the child takes no lock another thread could hold."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*fork\(\).*")
        yield


@dataclass(frozen=True)
class Fallback:
    """Why a TaskMap went on in this process: kind "start" (the pool could not start), "broken"
    (a worker died, or a task or its result could not be sent) or "timeout" (no result within
    the timeout: a worker hangs); detail, the error in one line; done, the tasks whose results
    had been handed back (every later one is done in this process)."""

    kind: Literal["start", "broken", "timeout"]
    detail: str
    done: int

    def __str__(self) -> str:
        what = {"start": "could not start", "broken": "stopped", "timeout": "hangs"}[self.kind]
        return f"{what} ({self.detail})"


class TaskMap(Generic[T, R]):
    """An ordered, bounded map fed one task at a time (module docstring): `submit(task)` returns
    the results now due, in order; `drain()` yields the rest; `close()` (or leaving a `with`
    block) ends the workers, killing them if tasks are outstanding.

    mode : "fork", "spawn", "thread" or "inline". workers : processes or threads.
    window : most tasks outstanding at once (default 2 * workers). timeout_s : longest wait for
    the next result, seconds (None: no limit); start_s : extra for a process pool's first.
    local : the function this process runs (threads, inline, after a fallback); default fn.
    initializer, initargs : run in each worker process before its first task.
    on_fallback : told why the map went on in this process; default: a RuntimeWarning
    "<label>: the worker processes ...". `fallback` holds it afterwards (None if none).
    """

    def __init__(self, fn: Callable[[T], R], mode: Mode = "inline", workers: int = 1, window: int | None = None,
                 timeout_s: float | None = None, *, local: Callable[[T], R] | None = None,
                 initializer: Callable[..., object] | None = None, initargs: tuple = (),
                 on_fallback: Callable[[Fallback], None] | None = None, label: str = "parallel",
                 start_s: float = START_S) -> None:
        if mode not in ("fork", "spawn", "thread", "inline"):
            raise ValueError(f"mode must be fork, spawn, thread or inline, got {mode!r}")
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers!r}")
        self.window = 2 * workers if window is None else int(window)
        if self.window < 1:
            raise ValueError(f"window must be at least 1, got {window!r}")
        self.mode, self.workers, self.timeout_s, self.start_s = mode, workers, timeout_s, start_s
        self.fn, self.local = fn, fn if local is None else local
        self.on_fallback, self.label = on_fallback, label
        self.fallback: Fallback | None = None
        self._outstanding: deque[tuple[T, Future | None]] = deque()   # future None: to be done here
        self._done = 0
        self._from_pool = 0
        self._submitted = 0
        self._pool: Executor | None = None
        try:
            if mode == "thread":
                self._pool = ThreadPoolExecutor(workers, thread_name_prefix=label)
            elif mode != "inline":
                self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(mode),
                                                 initializer=initializer, initargs=initargs)
        except _START_ERRORS as exc:
            self._fall_back("start", exc)

    @property
    def outstanding(self) -> int:
        """Tasks submitted whose results have not been handed back."""
        return len(self._outstanding)

    def submit(self, task: T) -> list[R]:
        """Queue `task`; returns the results now due, in order: those of the oldest tasks that
        are done (waiting for the oldest first if the window is full)."""
        due: list[R] = []
        while len(self._outstanding) >= self.window:
            due.append(self._take_oldest())
        if self._pool is None:
            self._outstanding.append((task, None))
        else:
            try:
                with _forking() if self.mode == "fork" and not self._submitted else contextlib.nullcontext():
                    future = self._pool.submit(self.local if self.mode == "thread" else self.fn, task)
            except _START_ERRORS as exc:
                self._fall_back("start" if not self._submitted else "broken", exc)
                self._outstanding.append((task, None))
            else:
                self._submitted += 1
                self._outstanding.append((task, future))
        while self._outstanding and _is_done(self._outstanding[0][1]):
            due.append(self._take_oldest())
        return due

    def drain(self) -> Iterator[R]:
        """The results of every outstanding task, in order (the map takes more tasks after)."""
        while self._outstanding:
            yield self._take_oldest()

    def close(self) -> None:
        """End the workers (idempotent): a clean shut-down when no task is outstanding, else
        killed (processes) or left to end (threads cannot be stopped) without waiting."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if self._outstanding:
            _kill(pool)
        else:
            pool.shutdown(wait=True)

    def __enter__(self) -> TaskMap[T, R]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _take_oldest(self) -> R:
        task, future = self._outstanding[0]
        if future is not None and self._pool is not None:
            limit = self.timeout_s
            if limit is not None and self.mode in ("fork", "spawn") and not self._from_pool:
                limit += self.start_s
            try:
                result = future.result(timeout=limit)
            except TimeoutError as exc:
                if future.done():                # the task's own TimeoutError (an OSError)
                    self._fall_back("broken", exc)
                else:
                    self._fall_back("timeout", TimeoutError(f"no result in {limit:g} s: a worker hangs"))
            except _POOL_ERRORS as exc:
                self._fall_back("broken", exc)
            else:
                self._outstanding.popleft()
                self._done += 1
                self._from_pool += 1
                return result
        self._outstanding.popleft()
        result = self.local(task)
        self._done += 1
        return result

    def _fall_back(self, kind: Literal["start", "broken", "timeout"], exc: BaseException) -> None:
        self.fallback = Fallback(kind, f"{type(exc).__name__}: {exc}".replace("\n", " "), self._done)
        pool, self._pool = self._pool, None
        if pool is not None:
            _kill(pool)
        if self.on_fallback is not None:
            self.on_fallback(self.fallback)
        else:
            warnings.warn(f"{self.label}: the worker {'threads' if self.mode == 'thread' else 'processes'} "
                          f"{self.fallback}; the remaining tasks run in this process", RuntimeWarning, stacklevel=4)


def _is_done(future: Future | None) -> bool:
    return future is None or future.done()


def _kill(pool: Executor, wait_s: float = 5.0) -> None:
    """Shut a pool down without waiting for its running tasks: its processes are killed first
    (a hanging worker would never end them); once they have ended, the pool's own thread,
    which reaps them, is awaited. The processes are read from the pool's `_processes`,
    defensively: the executor has no public handle on them before Python 3.14. A thread
    cannot be killed: a thread pool is left to end its running tasks."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            process.kill()
    running = [p.sentinel for p in processes]
    deadline = time.monotonic() + wait_s
    with contextlib.suppress(OSError, ValueError, AttributeError):
        while running and time.monotonic() < deadline:
            for ended in multiprocessing.connection.wait(running, timeout=max(0.0, deadline - time.monotonic())):
                running.remove(ended)
    pool.shutdown(wait=bool(processes) and not running, cancel_futures=True)


def ordered_map(fn: Callable[[T], R], tasks: Iterable[T], mode: Mode = "inline", workers: int = 1,
                window: int | None = None, timeout_s: float | None = None, **options: Any) -> Iterator[R]:
    """fn(task) for each of `tasks`, in order, by a TaskMap (same arguments; `options` are its
    keyword-only ones). Tasks are drawn from `tasks` only as the window has room; closing the
    iterator early ends the workers."""
    with TaskMap(fn, mode, workers, window, timeout_s, **options) as tm:
        for task in tasks:
            yield from tm.submit(task)
        yield from tm.drain()
