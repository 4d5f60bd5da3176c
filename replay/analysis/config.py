"""Configuration of one analysis (`survey-replay LOG`): small frozen dataclasses, each
validated once, here, with the field's name (ConfigError). Only `replay.commands` knows
which command-line flag sets which field.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal
from urllib.parse import urlparse

from ..errors import ConfigError
from ..logs.selection import TopicSelection

DEFAULT_FOV_DEG = 40.0
DEFAULT_WORKERS = 2


def _positive(name: str, value: float | None, unit: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(name, f"must be positive, got {value} {unit}".rstrip())


@dataclass(frozen=True)
class CameraConfig:
    """The camera: horizontal field of view across the image width (degrees) and the scene
    depth (altitude / stand-off, metres; None: the median altitude of the nodes, else a
    default)."""

    fov_deg: float = DEFAULT_FOV_DEG
    scene_depth_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fov_deg) and 0 < self.fov_deg < 180):
            raise ConfigError("fov_deg", f"must be between 0 and 180 degrees, got {self.fov_deg}")
        _positive("scene_depth_m", self.scene_depth_m, "m")


@dataclass(frozen=True)
class AnalysisConfig:
    """Everything that decides the numbers of one analysis.

    log: the survey log (.mcap, ROS 1 .bag, ROS 2 bag directory). topics: roles and
    conventions. featureless_threshold: absolute feature-density threshold (None: relative
    to the mission). suggest_max_std_m: also sweep (d, h) at the mission's scene depth and
    node count for the plan covering most area within this max std (m). workers: threads
    for feature extraction and matching. camera_frame: the model's camera azimuth, "world"
    (the paper's: the ENU direction between the two images) or "body" (the bearing in the
    first image's body frame, what a registration measures); docs/model.md.
    """

    log: Path
    topics: TopicSelection = field(default_factory=TopicSelection)
    camera: CameraConfig = field(default_factory=CameraConfig)
    featureless_threshold: float | None = None
    suggest_max_std_m: float | None = None
    workers: int = DEFAULT_WORKERS
    camera_frame: Literal["world", "body"] = "world"

    def __post_init__(self) -> None:
        object.__setattr__(self, "log", Path(self.log))
        if self.camera_frame not in ("world", "body"):
            raise ConfigError("camera_frame", f"{self.camera_frame!r}: use 'world' or 'body'")
        t = self.featureless_threshold
        if t is not None and not (math.isfinite(t) and t >= 0):
            raise ConfigError("featureless_threshold", f"must be zero or positive, got {t}")
        _positive("suggest_max_std_m", self.suggest_max_std_m, "m")
        if int(self.workers) != self.workers or self.workers < 1:
            raise ConfigError("workers", f"must be at least 1, got {self.workers}")


@dataclass(frozen=True)
class OutputConfig:
    """Where a run's results go.

    out_dir: directory of the output files (None: beside the log). rrd: recording path (None:
    `<out_dir>/<log>.rrd`). record: save a recording at all. spawn: stream to a new Rerun
    viewer. connect: stream to a running viewer at this URL (rerun+http://HOST:PORT/proxy).
    png: write the summary picture. quiet: no progress bars or terminal summary.
    """

    out_dir: Path | None = None
    rrd: Path | None = None
    record: bool = True
    spawn: bool = False
    connect: str | None = None
    png: bool = True
    quiet: bool = False

    def __post_init__(self) -> None:
        if self.rrd is not None and not self.record:
            raise ConfigError("rrd", f"{self.rrd} is given but record is off; give one of the two")
        if self.connect is not None:
            u = urlparse(self.connect.replace("rerun+", "", 1))
            if u.scheme not in ("http", "https") or not u.hostname:
                raise ConfigError("connect", f"{self.connect!r}: expected a Rerun URL like "
                                             "rerun+http://127.0.0.1:9876/proxy")
