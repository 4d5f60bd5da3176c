"""Progress bars on the terminal (rich, on stderr): the one set-up every command uses.

`ProgressBars` shows one bar per task: a description, the bar, done / total, a rate in the
task's unit, elapsed and remaining time. Quiet bars show nothing, so callers need no ifs.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

ProgressFn = Callable[..., None]


class ProgressBars:
    """Rich progress bars on stderr (nothing when `quiet`). Use as a context manager.

    transient: remove the bars when done (for a single short task).
    """

    def __init__(self, quiet: bool = False, transient: bool = False) -> None:
        self.bar: Any = None
        if quiet:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                            console=Console(stderr=True), transient=transient)

    def __enter__(self) -> ProgressBars:
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self.bar is not None:
            if exc_type is not None:          # an error: leave only its one-line message
                self.bar.live.transient = True
            self.bar.stop()

    def task(self, description: str, total: float | None = None, unit: str = "",
             rate_count: Callable[[], float] | None = None) -> ProgressFn:
        """A callback update(done, total=None) for one task. The rate column shows
        `rate_count()` (default: done) per second, in `unit`."""
        if self.bar is None:
            return lambda *a, **k: None
        tid = self.bar.add_task(description, total=total, rate="")
        t0 = time.perf_counter()
        bar = self.bar

        def update(done: float, total: float | None = None, *_: Any) -> None:
            dt = time.perf_counter() - t0
            count = rate_count() if rate_count is not None else done
            rate = f"{count / dt:,.1f} {unit}/s" if dt > 0 and count and unit else ""
            bar.update(tid, completed=done, rate=rate, **({"total": total} if total else {}))
        return update
