"""Which functions run the two stages that have more than one implementation: reading the log
(with the images' features) and matching the images. Locally they are
`replay.analysis.stages.read_log` / `match_images`; on a dask cluster those of
`replay.distributed.mission.ClusterStages`, with the same arguments and results, so every
other stage runs unchanged on what they return."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from ..logs.logfile import LogFile
from ..navigation import FlownTrajectory
from ..vision import MeasuredLinks
from . import stages
from .config import AnalysisConfig
from .observers import Observer
from .results import Camera, LogData, NodeTexture


class ReadLog(Protocol):
    """The read stage: stream the open log once into its sensor series and the images'
    features, telling the observer of each image (`image_read`, `image_features`) and of
    progress (`stage_progress(Stage.READ, ...)`)."""

    def __call__(self, log: LogFile, config: AnalysisConfig, observer: Observer, /) -> LogData: ...


class MatchImages(Protocol):
    """The matching stage: the measured camera links among the nodes' images, telling the
    observer of each batch of links (`links_matched`) and of progress
    (`stage_progress(Stage.MATCH, ...)`)."""

    def __call__(self, texture: NodeTexture, trajectory: FlownTrajectory, cam: Camera,
                 config: AnalysisConfig, observer: Observer, /) -> MeasuredLinks: ...


@dataclass(frozen=True)
class StageImplementations:
    """The implementations `run_analysis` uses for the read and matching stages (default: the
    single-process ones)."""

    read_log: ReadLog = stages.read_log
    match_images: MatchImages = stages.match_images


LOCAL = StageImplementations()
