"""crlb.parallel: results in input order in every mode, at most `window` tasks outstanding,
and the rest of the work done here, with a warning, when a worker hangs, dies or cannot start.

The expected results are the task functions called directly, one after the other."""
from __future__ import annotations

import multiprocessing
import os
import threading
import types
import warnings

import pytest

import crlb.parallel as parallel
from crlb.parallel import Fallback, TaskMap, ordered_map

import parallel_tasks as tasks

# A spawned worker starts a fresh interpreter (about a second): those cases are end-to-end tests.
PROCESS_MODES = [pytest.param(m, marks=pytest.mark.e2e) if m == "spawn" else m
                 for m in ("fork", "spawn") if m in multiprocessing.get_all_start_methods()]
MODES = [*PROCESS_MODES, "thread", "inline"]
needs_fork = pytest.mark.skipif(not parallel.fork_available(), reason="fork workers need Linux")


def recorded(fallbacks: list) -> dict:
    return {"on_fallback": fallbacks.append}


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_gives_the_results_of_one_loop_in_order(mode):
    seeds = list(range(40))
    want = [tasks.walk(s) for s in seeds]
    fallbacks: list = []
    got = list(ordered_map(tasks.walk, seeds, mode, workers=2, window=3, **recorded(fallbacks)))
    assert got == want and not fallbacks
    ran = {pid for _, pid in ordered_map(tasks.where, range(8), mode, workers=2)}
    assert (os.getpid() in ran) == (mode in ("thread", "inline"))


@pytest.mark.parametrize(("mode", "window"), [("fork", 1), ("fork", 4), ("thread", 3), ("inline", 2)])
def test_no_more_than_window_tasks_are_outstanding(mode, window):
    if mode == "fork" and not parallel.fork_available():
        pytest.skip("fork workers need Linux")
    handed_back = 0
    behind = []                              # tasks drawn and not handed back, as each is drawn

    def draw():
        for x in range(30):
            behind.append(x - handed_back)
            yield x

    got = []
    for r in ordered_map(tasks.square, draw(), mode, workers=2, window=window):
        got.append(r)
        handed_back += 1
    assert got == [x * x for x in range(30)]
    assert max(behind) <= window
    if mode == "inline":
        assert max(behind) == 0


def test_the_window_fills_while_the_oldest_task_runs_and_workers_run_at_most_workers():
    release = threading.Event()
    lock = threading.Lock()
    running = [0, 0]                         # now, most ever

    def held(x):
        with lock:
            running[0] += 1
            running[1] = max(running[1], running[0])
        try:
            assert release.wait(10)
            return -x
        finally:
            with lock:
                running[0] -= 1

    with TaskMap(held, "thread", workers=2, window=5) as tm:
        assert [tm.submit(x) for x in range(5)] == [[]] * 5
        assert tm.outstanding == 5
        release.set()
        due = tm.submit(5)                   # the window is full: waits for the oldest
        assert due[0] == 0 and tm.outstanding <= 5
        assert due + list(tm.drain()) == [-x for x in range(6)]
    assert running[1] == 2


def test_a_slow_task_does_not_idle_the_other_workers():
    """Task 0 ends only once task 3 has run: with two workers that needs tasks 2 and 3 to start
    while task 0 is still running, behind the oldest."""
    third_ran = threading.Event()

    def task(x):
        if x == 0:
            assert third_ran.wait(10), "task 0 held the others back"
        if x == 3:
            third_ran.set()
        return x

    assert list(ordered_map(task, range(6), "thread", workers=2, window=6)) == list(range(6))


@pytest.mark.parametrize("mode", ["fork", "thread"])
def test_a_task_that_hangs_times_out_and_the_rest_is_done_here_with_a_warning(mode):
    if mode == "fork" and not parallel.fork_available():
        pytest.skip("fork workers need Linux")
    work = [(x, 3.0 if x == 3 else 0.0) for x in range(8)]      # task 3 hangs (for 3 s)
    here = []
    caller = threading.current_thread()

    def local(task):                         # threads run it too: they take as long as fn
        if threading.current_thread() is not caller:
            return tasks.sleepy(task)
        here.append(task[0])
        return task[0] ** 2

    before = set(multiprocessing.active_children())
    with pytest.warns(RuntimeWarning, match=r"hangs \(TimeoutError: no result in 1 s") as caught:
        tm = TaskMap(tasks.sleepy, mode, workers=2, window=2, timeout_s=1.0, start_s=30.0, local=local,
                     label="test")
        got = [r for t in work for r in tm.submit(t)] + list(tm.drain())
    assert got == [x * x for x in range(8)]
    assert len(caught) == 1 and str(caught[0].message).startswith("test: the worker")
    assert tm.fallback is not None and tm.fallback.kind == "timeout" and tm.fallback.done == 3
    assert here == [3, 4, 5, 6, 7]           # the hung task and every later one, in order
    for child in set(multiprocessing.active_children()) - before:
        child.join(5)
        assert not child.is_alive(), "the hung worker was not killed"


@pytest.mark.parametrize("mode", PROCESS_MODES)
def test_a_killed_worker_leaves_the_rest_to_this_process(mode):
    if mode == "fork" and not parallel.fork_available():
        pytest.skip("fork workers need Linux")
    fallbacks: list[Fallback] = []
    work = [(x, 5) for x in range(12)]
    got = list(ordered_map(tasks.dies_at, work, mode, workers=2, window=3,
                           local=lambda t: t[0] ** 2, **recorded(fallbacks)))
    assert got == [x * x for x in range(12)]
    assert len(fallbacks) == 1 and fallbacks[0].kind == "broken" and fallbacks[0].done <= 5
    assert "BrokenProcessPool" in fallbacks[0].detail and str(fallbacks[0]).startswith("stopped (")


def test_a_pool_that_cannot_start_leaves_everything_to_this_process(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("no processes here")

    monkeypatch.setattr(parallel, "ProcessPoolExecutor", refuse)
    fallbacks: list[Fallback] = []
    got = list(ordered_map(tasks.square, range(5), "spawn", workers=2, **recorded(fallbacks)))
    assert got == [x * x for x in range(5)]
    assert fallbacks == [Fallback("start", "OSError: no processes here", 0)]


@needs_fork
def test_the_callback_replaces_the_warning():
    fallbacks: list[Fallback] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = list(ordered_map(tasks.sleepy, [(0, 0.0), (1, 30.0), (2, 0.0)], "fork", workers=1,
                               timeout_s=0.5, local=lambda t: -t[0], **recorded(fallbacks)))
    assert got == [0, -1, -2] and [f.kind for f in fallbacks] == ["timeout"]


@pytest.mark.parametrize("mode", ["fork", "thread", "inline"])
def test_a_task_that_raises_raises_here(mode):
    if mode == "fork" and not parallel.fork_available():
        pytest.skip("fork workers need Linux")
    tm = TaskMap(tasks.fails_at, mode, workers=2)
    with pytest.raises(ValueError, match="task 3 fails"), tm:
        for x in range(6):
            tm.submit((x, 3))
        list(tm.drain())
    assert tm.fallback is None


@needs_fork
def test_workers_run_the_initializer_and_this_process_runs_local():
    got = list(ordered_map(tasks.plus_offset, range(6), "fork", workers=2, initializer=tasks.set_offset,
                           initargs=(100,), local=lambda x: x + 100))
    assert got == [x + 100 for x in range(6)]
    assert tasks.plus_offset(0) == 0                  # the initializer ran only in the workers


def test_fork_only_when_the_caller_says_so_and_no_process_in_a_daemon(monkeypatch):
    if parallel.fork_available():
        assert parallel.start_method(fork_safe=True) == "fork"
    if parallel.spawn_is_safe():
        assert parallel.start_method(fork_safe=False) == "spawn"
    monkeypatch.setattr(parallel.multiprocessing, "current_process", lambda: types.SimpleNamespace(daemon=True))
    assert parallel.start_method(fork_safe=True) is None and parallel.start_method(fork_safe=False) is None


def test_no_spawn_from_an_unguarded_main_script(tmp_path, monkeypatch):
    import sys

    script = tmp_path / "script.py"
    script.write_text("from replay.analysis import run_analysis\nrun_analysis(config)\n")
    main = types.ModuleType("__main__")
    main.__file__ = str(script)
    main.__spec__ = None
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert parallel.start_method(fork_safe=False) is None
    script.write_text("def main():\n    pass\n\n\nif __name__ == '__main__':\n    main()\n")
    assert parallel.start_method(fork_safe=False) == "spawn"


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="mode"):
        TaskMap(tasks.square, "processes")          # type: ignore[arg-type]
    with pytest.raises(ValueError, match="workers"):
        TaskMap(tasks.square, "thread", workers=0)
    with pytest.raises(ValueError, match="window"):
        TaskMap(tasks.square, "thread", window=0)
