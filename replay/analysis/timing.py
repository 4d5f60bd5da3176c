"""Wall-clock seconds per stage: an observer of the analysis, and a timer for the sinks."""
from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from .observers import Observer
from .stage_names import Stage


class StageTimer(Observer):
    """Seconds per stage (and per `timed` block), in the order they ran."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._start: dict[str, float] = {}

    def stage_started(self, stage: Stage, total: float | None = None) -> None:
        self._start[stage] = time.perf_counter()

    def stage_finished(self, stage: Stage, result: object) -> None:
        self._add(stage, time.perf_counter() - self._start.pop(stage))

    @contextmanager
    def timed(self, name: str) -> Iterator[None]:
        """Time a block (a sink's work: writing files, closing the recording)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._add(name, time.perf_counter() - t0)

    def _add(self, name: str, seconds: float) -> None:
        self.timings[name] = self.timings.get(name, 0.0) + seconds
