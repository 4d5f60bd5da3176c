"""Link scoring (`quality.LinkQualityMeter`) in a worker process, beside the compositing.

The mosaic stage does two things with each reduced image: composite it (the canvas) and score
the measured links it completes (the meter). Both are Python and small numpy and OpenCV calls,
so a second thread only fights the first for the GIL (measured: the same wall time, a third
more CPU). The meter, the larger half (about 1.1 of 1.9 ms per image on the 1,000-image
benchmark), therefore runs in a spawned worker process, and the stage takes about as long as
the slower of the two.

Protocol. Frames (node, reduced uint8 image or None, affine) go to the worker in batches of
BATCH, with at most one batch unanswered: the next batch fills here while the worker scores
the last one. For every batch the worker answers with the scores it computed, so the results
here are always complete up to the last answered batch; the worker runs the meter the main
process would run, on the same frames in the same order, so the scores are the same, bit for
bit.

Failure. If the worker cannot start, dies, hangs (no answer within ANSWER_TIMEOUT_S) or sends
something unreadable, the stage goes on in this process and loses nothing: a local meter is
fed the frames of every node that still has a link to score (kept here, `_Holding`, as the
worker holds them: a few kB each while a link waits for its other image) and then the
unanswered batch, and the rest of the stream.
Links scored twice that way get the same score. The reason goes to `warnings`.
"""
from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterable
from typing import Any

import numpy as np

from .quality import LinkQuality, LinkQualityMeter, LinkSchedule, LinkScore, QualityParams

#: Fewer links than this are scored in this process: starting the worker costs about a second.
MIN_LINKS = 20_000
#: Frames per message to the worker (a few kB each).
BATCH = 32
#: A batch takes the worker tens of milliseconds; one unanswered for this long means the worker
#: hangs without dying (a stopped process, a native library deadlocked in it), and the frames
#: are scored here instead, as after a crash.
ANSWER_TIMEOUT_S = 120.0

Frame = tuple[int, "np.ndarray | None", "np.ndarray | None"]


def _serve(conn: Any, links: np.ndarray, resolution_m: float, params: QualityParams) -> None:
    """The worker: a meter fed batch by batch; answers each batch with the scores it made."""
    meter = LinkQualityMeter(links, resolution_m, params)
    while (batch := conn.recv()) is not None:
        scored: list[tuple[int, float, float, int, int]] = []
        for frame in batch:
            scored.extend((i, s.ncc, s.null_sigma, s.pixels, s.reason) for i, s in meter.add(*frame))
        conn.send(scored)
    conn.close()


class _Holding:
    """The frames a meter still holds after a prefix of the stream: those of nodes with a link
    whose other node has not come yet (LinkQualityMeter's schedule, without scoring)."""

    def __init__(self, links: np.ndarray) -> None:
        self.schedule = LinkSchedule(links)
        self.frames: dict[int, Frame] = {}          # in arrival order

    def add(self, frame: Frame) -> None:
        node = int(frame[0])
        arrived = self.schedule.arrive(node)
        if arrived is None:
            return
        for other in arrived[1]:
            self.frames.pop(other, None)
        if frame[1] is not None and self.schedule.waiting(node):
            self.frames[node] = frame


class MeterProcess:
    """A LinkQualityMeter whose scoring runs in a spawned worker process (module docstring).
    Same interface: `add(node, image, affine)` per frame in stream order, then `result()`;
    `stop()` ends the worker early (after an error elsewhere). `warnings`: what went wrong
    with the worker, if anything (the result is complete all the same)."""

    def __init__(self, links: np.ndarray, resolution_m: float, params: QualityParams | None = None) -> None:
        params = QualityParams() if params is None else params
        self.links = np.asarray(links, np.int64).reshape(-1, 2)
        self.resolution_m = float(resolution_m)
        self.params = params
        self.scores = LinkQualityMeter(self.links, resolution_m, params)   # results; scores nothing itself
        self.warnings: list[str] = []
        self._holding = _Holding(self.links)
        self._batch: list[Frame] = []
        self._unanswered: list[Frame] | None = None
        self._local: LinkQualityMeter | None = None
        self._conn: Any = None
        self._proc: Any = None
        try:
            ctx = multiprocessing.get_context("spawn")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_serve, args=(child, self.links, self.resolution_m, params),
                                     name="link-quality", daemon=True)
            self._proc.start()
            child.close()
        except (OSError, RuntimeError, ValueError) as exc:
            self._fail("could not start", exc)

    @property
    def peak_held(self) -> int:
        """Images held here for a possible take-over (the worker holds as many)."""
        return len(self._holding.frames) if self._local is None else self._local.peak_held

    def add(self, node: int, image: np.ndarray | None, affine: np.ndarray | None) -> None:
        """One frame (see LinkQualityMeter.add)."""
        frame: Frame = (int(node), image, affine)
        if self._local is not None:
            self._score_here([frame])
            return
        self._batch.append(frame)
        if len(self._batch) >= BATCH:
            self._send()

    def _send(self) -> None:
        if self._unanswered is not None:
            self._receive()
        if self._local is not None:          # the worker failed while answering
            self._score_here(self._take_batch())
            return
        batch = self._take_batch()
        try:
            self._conn.send(batch)
        except (OSError, ValueError) as exc:
            self._unanswered = batch
            self._fail("stopped", exc)
            return
        self._unanswered = batch

    def _take_batch(self) -> list[Frame]:
        batch, self._batch = self._batch, []
        return batch

    def _receive(self) -> None:
        try:
            if not self._conn.poll(ANSWER_TIMEOUT_S):
                raise TimeoutError(f"no answer in {ANSWER_TIMEOUT_S:g} s")
            scored = self._conn.recv()
            for i, ncc, sig, px, reason in scored:
                self.scores.record(int(i), LinkScore(float(ncc), float(sig), int(px), int(reason)))
        except TimeoutError as exc:
            self._fail("hangs", exc)
            return
        except (EOFError, OSError, ValueError, TypeError) as exc:
            self._fail("stopped", exc)
            return
        for frame in self._unanswered or ():
            self._holding.add(frame)
        self._unanswered = None

    def _fail(self, what: str, exc: BaseException) -> None:
        """Go on here: replay the held frames and the unanswered batch into a local meter."""
        self.warnings.append(f"mosaic: the link-scoring process {what} ({type(exc).__name__}: {exc}); "
                             "the links were scored in the main process")
        self._close_worker()
        self._local = LinkQualityMeter(self.links, self.resolution_m, self.params)
        self._score_here([*self._holding.frames.values(), *(self._unanswered or ())])
        self._unanswered = None

    def _score_here(self, frames: Iterable[Frame]) -> None:
        assert self._local is not None
        for frame in frames:
            for i, s in self._local.add(*frame):
                self.scores.record(i, s)

    def _close_worker(self) -> None:
        if self._proc is not None:
            try:
                if self._proc.is_alive():
                    self._proc.kill()            # nothing in it to save; this also ends a stopped process
                self._proc.join(timeout=5)
            except (OSError, ValueError, AssertionError):
                pass
            self._proc = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def result(self) -> LinkQuality:
        """The scores of every link, once the worker has answered the last frames."""
        if self._local is None:
            if self._batch:
                self._send()
            if self._local is None and self._unanswered is not None:
                self._receive()
            if self._local is None:
                with contextlib.suppress(OSError, ValueError):     # it ends with the pipe then
                    self._conn.send(None)
        if self._local is not None and self._batch:
            self._score_here(self._take_batch())
        self._close_worker()
        return self.scores.result()

    def stop(self) -> None:
        """End the worker without waiting for scores (idempotent)."""
        self._close_worker()
