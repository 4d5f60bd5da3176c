"""What an analysis tells the outside world while it runs: the observer protocol.

Stages compute; observers (the Rerun recorder, the progress bars, the stage timer) watch.
Every method of `Observer` does nothing, so an observer overrides only what it needs.
Stages never depend on what an observer does with an event.

Events, in order: `stage_started` / `stage_finished` around each stage (with its result),
`stage_progress` inside long stages, `image_read` for each image as the log streams,
`image_features` when its features are in, and `links_matched` for each batch of measured
camera links.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, TypeAlias

import numpy as np

from .stage_names import Stage

if TYPE_CHECKING:
    from ..vision import ImageFeatures

ObservedImage: TypeAlias = np.ndarray | bytes | None
"""An image as `Observer.image_read` receives it: the decoded grey uint8 array (a local read),
the JPEG bytes of the recording's downscaled copy, made on a worker (a read on a dask cluster,
`replay.distributed.mission`, for the images the recording keeps), or None (undecodable; on a
cluster, also every image the recording does not keep)."""


class Observer:
    """Receives a run's events; every method does nothing by default."""

    def stage_started(self, stage: Stage, total: float | None = None) -> None:
        """A stage begins; `total` is its amount of work when known (messages, pairs...)."""

    def stage_progress(self, stage: Stage, done: float, total: float | None = None) -> None:
        """`done` of `total` units of the stage's work are done."""

    def stage_finished(self, stage: Stage, result: object) -> None:
        """A stage returned `result` (a frozen object of `replay.analysis.results` or of the
        stage's package)."""

    def image_read(self, index: int, t_ns: int, image: ObservedImage) -> None:
        """Image `index` of the log, stamped t_ns (ns since the epoch): an array, JPEG bytes or
        None (`ObservedImage` says when each arrives)."""

    def image_features(self, index: int, t_ns: int, features: ImageFeatures) -> None:
        """The ORB features of image `index` (soon after its `image_read`, in image order)."""

    def links_matched(self, links: np.ndarray) -> None:
        """(k, 2) node pairs just registered as measured camera links."""


class Observers(Observer):
    """Several observers as one: each event goes to all of them, in order."""

    def __init__(self, observers: Iterable[Observer]) -> None:
        self.observers = tuple(observers)

    def stage_started(self, stage: Stage, total: float | None = None) -> None:
        for o in self.observers:
            o.stage_started(stage, total)

    def stage_progress(self, stage: Stage, done: float, total: float | None = None) -> None:
        for o in self.observers:
            o.stage_progress(stage, done, total)

    def stage_finished(self, stage: Stage, result: object) -> None:
        for o in self.observers:
            o.stage_finished(stage, result)

    def image_read(self, index: int, t_ns: int, image: ObservedImage) -> None:
        for o in self.observers:
            o.image_read(index, t_ns, image)

    def image_features(self, index: int, t_ns: int, features: ImageFeatures) -> None:
        for o in self.observers:
            o.image_features(index, t_ns, features)

    def links_matched(self, links: np.ndarray) -> None:
        for o in self.observers:
            o.links_matched(links)
