"""Link scoring (`quality.LinkQualityMeter`) in a worker process, beside the compositing.

The mosaic stage does two things with each reduced image: composite it (the canvas) and score
the measured links it completes (the meter). Both are Python and small numpy and OpenCV calls,
so a second thread only fights the first for the GIL (measured: the same wall time, a third
more CPU). The meter, the larger half (about 1.1 of 1.9 ms per image on the 1,000-image
benchmark), therefore runs in a spawned worker process, and the stage takes about as long as
the slower of the two.

Protocol. Frames (node, reduced uint8 image or None, affine) go to the worker in batches of
BATCH, the tasks of a `crlb.parallel.TaskMap` with one worker and a window of two: the next
batch fills here while the worker scores one and has the other queued, so it never waits for
a round trip (a few milliseconds through the pool, against about 35 ms of scoring a batch).
The worker's meter (made by its
initializer) is fed every batch in order (one worker runs its tasks in order) and answers
each with the scores it computed, so the results here are always complete up to the last
answered batch; it is the meter the main process would run, on the same frames in the same
order, so the scores are the same, bit for bit.

Failure. If the worker cannot start, dies, hangs (no answer within ANSWER_TIMEOUT_S) or a
batch cannot be sent, the map goes on in this process and nothing is lost: its local function
feeds a local meter the frames of every node that still has a link to score (kept here,
`_Holding`, as the worker holds them: a few kB each while a link waits for its other image),
then the unanswered batches and every later one. Links scored twice that way get the same
score. The reason goes to `warnings`.
"""
from __future__ import annotations

import numpy as np

from crlb.parallel import Fallback, TaskMap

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
Batch = tuple[int, list[Frame]]                                  # (sequence number, frames)
Scored = tuple[int, list[tuple[int, float, float, int, int]]]    # (sequence number, link scores)

_meter: list[LinkQualityMeter] = []


def _start_meter(links: np.ndarray, resolution_m: float, params: QualityParams) -> None:
    """Initializer of the worker: its meter."""
    _meter[:] = [LinkQualityMeter(links, resolution_m, params)]


def _score(meter: LinkQualityMeter, seq: int, frames: list[Frame]) -> Scored:
    return seq, [(i, s.ncc, s.null_sigma, s.pixels, s.reason) for frame in frames for i, s in meter.add(*frame)]


def _score_batch(batch: Batch) -> Scored:
    """The worker's task: its meter fed one batch; the scores it made."""
    return _score(_meter[0], *batch)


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
        self._sent: dict[int, list[Frame]] = {}   # batches sent, not yet in _holding, by number
        self._held_to = 0                         # batches before this number are in _holding
        self._sends = 0
        self._local: LinkQualityMeter | None = None
        self._map: TaskMap[Batch, Scored] = TaskMap(
            _score_batch, "spawn", workers=1, window=2, timeout_s=ANSWER_TIMEOUT_S, local=self._score_here,
            initializer=_start_meter, initargs=(self.links, self.resolution_m, params), on_fallback=self._failed,
            label="mosaic link scoring")

    @property
    def peak_held(self) -> int:
        """Images held here for a possible take-over (the worker holds as many)."""
        return len(self._holding.frames) if self._local is None else self._local.peak_held

    def add(self, node: int, image: np.ndarray | None, affine: np.ndarray | None) -> None:
        """One frame (see LinkQualityMeter.add)."""
        self._batch.append((int(node), image, affine))
        if len(self._batch) >= BATCH:
            self._send()

    def _send(self) -> None:
        seq, self._sends = self._sends, self._sends + 1
        batch, self._batch = self._batch, []
        if self._local is None:
            self._sent[seq] = batch
        for scored in self._map.submit((seq, batch)):
            self._take(scored)

    def _take(self, scored: Scored) -> None:
        seq, scores = scored
        for i, ncc, sig, px, reason in scores:
            self.scores.record(int(i), LinkScore(float(ncc), float(sig), int(px), int(reason)))
        if self._local is None:
            self._hold_to(seq + 1)

    def _hold_to(self, end: int) -> None:
        """Keep the frames still needed of the batches numbered below `end`."""
        for seq in range(self._held_to, end):
            for frame in self._sent.pop(seq):
                self._holding.add(frame)
        self._held_to = max(self._held_to, end)

    def _failed(self, fallback: Fallback) -> None:
        self.warnings.append(f"mosaic: the link-scoring process {fallback}; the links were scored in the "
                             "main process")

    def _score_here(self, batch: Batch) -> Scored:
        """The map's local function: the first batch it is given is the oldest the worker did
        not answer, so a local meter is first fed the frames held after every earlier one."""
        seq, frames = batch
        if self._local is None:
            self._hold_to(seq)
            self._local = LinkQualityMeter(self.links, self.resolution_m, self.params)
            frames = [*self._holding.frames.values(), *frames]
            self._sent.clear()
        return _score(self._local, seq, frames)

    def result(self) -> LinkQuality:
        """The scores of every link, once the worker has answered the last frames."""
        if self._batch:
            self._send()
        for scored in self._map.drain():
            self._take(scored)
        self._map.close()
        return self.scores.result()

    def stop(self) -> None:
        """End the worker without waiting for scores (idempotent)."""
        self._map.close()
