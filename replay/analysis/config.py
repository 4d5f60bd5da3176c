"""Configuration of one analysis (`survey-replay LOG`): small frozen dataclasses, each
validated once, here, with the field's name (ConfigError). Only `replay.commands` knows
which command-line flag sets which field.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlparse

from ..errors import ConfigError
from ..logs.selection import TopicSelection

DEFAULT_FOV_DEG = 40.0
DEFAULT_WORKERS = 2
#: Photomosaic resolution, metres per pixel (a 1.1 m footprint is ~73 px across).
DEFAULT_MOSAIC_RESOLUTION_M = 0.015
#: A navigation-only analysis makes at most this many nodes (a typo in the period should
#: not build a graph of millions of nodes).
MAX_NAVIGATION_NODES = 200_000


def _plain(doc: dict[str, Any]) -> dict[str, Any]:
    """A dataclass's `asdict` as plain JSON values: paths as strings, nested blocks as dicts."""
    return {k: _plain(v) if isinstance(v, dict) else str(v) if isinstance(v, Path) else v
            for k, v in doc.items()}


def _known(cls: type, doc: Mapping[str, Any], where: str) -> dict[str, Any]:
    """`doc` as keyword arguments of the dataclass `cls`; ConfigError naming a key it lacks."""
    names = {f.name for f in fields(cls)}
    unknown = [k for k in doc if k not in names]
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}", "is not a configuration field of this version")
    return dict(doc)


def _positive(name: str, value: float | None, unit: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(name, f"must be positive, got {value} {unit}".rstrip())


@dataclass(frozen=True)
class CameraConfig:
    """The camera, where the log does not say or is overruled.

    fov_deg: horizontal field of view across the image width, degrees (None: from the
    sensor_msgs/CameraInfo of the image topic, else DEFAULT_FOV_DEG). scene_depth_m: altitude
    / stand-off, metres (None: the median altitude of the nodes, else a default).
    mount_yaw_deg: rotation of image +u from body forward, degrees counter-clockwise about
    body +z (None: from /tf_static, else 0: +u forward, +v starboard; docs/camera.md).
    """

    fov_deg: float | None = None
    scene_depth_m: float | None = None
    mount_yaw_deg: float | None = None

    def __post_init__(self) -> None:
        if self.fov_deg is not None and not (math.isfinite(self.fov_deg) and 0 < self.fov_deg < 180):
            raise ConfigError("fov_deg", f"must be between 0 and 180 degrees, got {self.fov_deg}")
        _positive("scene_depth_m", self.scene_depth_m, "m")
        if self.mount_yaw_deg is not None and not math.isfinite(self.mount_yaw_deg):
            raise ConfigError("mount_yaw_deg", f"must be a finite angle in degrees, got {self.mount_yaw_deg}")


@dataclass(frozen=True)
class ModelConfig:
    """Sensor-model values set by the user (None: from the log where its messages say, else
    the model's default; crlb.sensors.SensorModel, docs/model.md).

    sigma_v_mps: DVL velocity noise per axis, m/s (replaces the messages' covariance).
    sigma_h_deg: compass noise, degrees (replaces the heading messages' yaw covariance).
    camera_sigma0_deg: camera noise at full footprint separation (gamma = 1), degrees.
    gamma_exponent: exponent k of the camera noise law sigma_0 gamma^k.
    """

    sigma_v_mps: float | None = None
    sigma_h_deg: float | None = None
    camera_sigma0_deg: float | None = None
    gamma_exponent: float | None = None

    def __post_init__(self) -> None:
        _positive("sigma_v_mps", self.sigma_v_mps, "m/s")
        _positive("sigma_h_deg", self.sigma_h_deg, "deg")
        _positive("camera_sigma0_deg", self.camera_sigma0_deg, "deg")
        k = self.gamma_exponent
        if k is not None and not (math.isfinite(k) and k >= 0):
            raise ConfigError("gamma_exponent", f"must be zero or positive, got {k}")


@dataclass(frozen=True)
class AnalysisConfig:
    """Everything that decides the numbers of one analysis.

    log: the survey log (.mcap, ROS 1 .bag, ROS 2 bag directory). topics: roles and
    conventions. camera, model: what the log does not say or the user overrules.
    featureless_threshold: absolute feature-density threshold (None: relative
    to the mission). suggest_max_std_m: also sweep (d, h) at the mission's scene depth and
    node count for the plan covering most area within this max std (m). workers: threads
    for feature extraction and processes for matching (`replay.vision.process_matching`:
    registration is bound by the GIL, so pairs go to processes, not threads). node_period_s:
    analyse the navigation alone, with a node every this many seconds and no images (None: a
    node per image).
    mosaic_resolution_m: metres per pixel of the seabed photomosaic (None: no mosaic).
    camera_frame: the model's camera azimuth, "body" (the default: the bearing in the first
    image's body frame, what a registration measures, whose bound the estimate meets) or
    "world" (the paper's: the ENU direction between the two images); docs/model.md.
    noise: "calibrated" (the default: each link's own registration noise, then the noise of
    every group measured from the mission, `crlb.calibration`) or "paper" (the paper's law
    and the configured or logged noise as they are); docs/model.md.
    """

    log: Path
    topics: TopicSelection = field(default_factory=TopicSelection)
    camera: CameraConfig = field(default_factory=CameraConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    featureless_threshold: float | None = None
    suggest_max_std_m: float | None = None
    workers: int = DEFAULT_WORKERS
    mosaic_resolution_m: float | None = DEFAULT_MOSAIC_RESOLUTION_M
    node_period_s: float | None = None
    camera_frame: Literal["world", "body"] = "body"
    noise: Literal["calibrated", "paper"] = "calibrated"
    # Geo-referencing (docs/geo.md): origin (lat, lon) degrees WGS 84 of node 0 (None: from the
    # log's navsat topic, else none); origin_required: geographic outputs were asked for, so a
    # log without a usable fix is an error rather than a warning.
    origin: tuple[float, float] | None = None
    origin_required: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "log", Path(self.log))
        _check_origin(self.origin)
        m = self.mosaic_resolution_m
        if m is not None and not (math.isfinite(m) and 0.001 <= m <= 1.0):
            raise ConfigError("mosaic_resolution_m", f"must be between 0.001 and 1 m per pixel, got {m}")
        if self.camera_frame not in ("world", "body"):
            raise ConfigError("camera_frame", f"{self.camera_frame!r}: use 'world' or 'body'")
        if self.noise not in ("calibrated", "paper"):
            raise ConfigError("noise", f"{self.noise!r}: use 'calibrated' or 'paper'")
        t = self.featureless_threshold
        if t is not None and not (math.isfinite(t) and t >= 0):
            raise ConfigError("featureless_threshold", f"must be zero or positive, got {t}")
        _positive("suggest_max_std_m", self.suggest_max_std_m, "m")
        if int(self.workers) != self.workers or self.workers < 1:
            raise ConfigError("workers", f"must be at least 1, got {self.workers}")
        _positive("node_period_s", self.node_period_s, "s")

    @property
    def navigation_only(self) -> bool:
        """No images: nodes every `node_period_s` seconds."""
        return self.node_period_s is not None

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain JSON values (the log's path as a string; topics, camera and
        model as nested dicts), as the report's `provenance.configuration.analysis` holds it."""
        return _plain(asdict(self))

    @staticmethod
    def from_dict(doc: Mapping[str, Any]) -> AnalysisConfig:
        """The configuration of `to_dict`'s dict (e.g. read back from a report): the same
        configuration, validated again. A missing field takes its default."""
        d = _known(AnalysisConfig, doc, "")
        return AnalysisConfig(**{**d, "log": Path(d["log"]),
                                 "topics": TopicSelection(**_known(TopicSelection, d.get("topics", {}), "topics.")),
                                 "camera": CameraConfig(**_known(CameraConfig, d.get("camera", {}), "camera.")),
                                 "model": ModelConfig(**_known(ModelConfig, d.get("model", {}), "model."))})


def _check_origin(origin: tuple[float, float] | None) -> None:
    """ConfigError on `origin` unless it is None or a valid (lat, lon) in degrees."""
    if origin is None:
        return
    from ..geo import OriginError, check_lat_lon

    try:
        lat, lon = (float(v) for v in origin)
        check_lat_lon(lat, lon)
    except (OriginError, TypeError, ValueError) as exc:
        raise ConfigError("origin", f"{origin!r}: {exc}") from None


#: Vehicle and GIS exports (`--export`), and the altitude references of the waypoints.
EXPORT_FORMATS = ("qgc", "wpl", "moos", "geojson", "kml")
EXPORT_ALTITUDES = ("terrain", "depth")


@dataclass(frozen=True)
class OutputConfig:
    """Where a run's results go.

    out_dir: directory of the output files (None: beside the log). rrd: recording path (None:
    `<out_dir>/<log>.rrd`). record: save a recording at all. spawn: stream to a new Rerun
    viewer. connect: stream to a running viewer at this URL (rerun+http://HOST:PORT/proxy).
    png: write the summary picture. quiet: no progress bars or terminal summary.
    rrd_images: which images the recording keeps: None all, 0 none, N the first N then every
    k-th and the featureless ones (replay.record.budget).
    """

    out_dir: Path | None = None
    rrd: Path | None = None
    record: bool = True
    spawn: bool = False
    connect: str | None = None
    png: bool = True
    quiet: bool = False
    rrd_images: int | None = 2000
    # exports: the re-plan for vehicles and GIS (EXPORT_FORMATS); export_altitude: "terrain"
    # (altitude above the seabed, MAVLink frame 10) or "depth" (frame 3, negative altitude).
    exports: tuple[str, ...] = ()
    export_altitude: str = "terrain"

    def __post_init__(self) -> None:
        if isinstance(self.exports, str):
            raise ConfigError("exports", f"{self.exports!r}: give a sequence of formats, e.g. ('qgc', 'kml')")
        object.__setattr__(self, "exports", tuple(self.exports))        # a list read back from JSON
        bad = [e for e in self.exports if e not in EXPORT_FORMATS]
        if bad:
            raise ConfigError("exports", f"{','.join(bad)}: not an export format; use {','.join(EXPORT_FORMATS)}")
        if self.export_altitude not in EXPORT_ALTITUDES:
            raise ConfigError("export_altitude", f"{self.export_altitude!r}: use {' or '.join(EXPORT_ALTITUDES)}")
        if self.rrd_images is not None and (int(self.rrd_images) != self.rrd_images or self.rrd_images < 0):
            raise ConfigError("rrd_images", f"{self.rrd_images!r}: use all, none or a count >= 0")
        if self.rrd is not None and not self.record:
            raise ConfigError("rrd", f"{self.rrd} is given but record is off; give one of the two")
        if self.connect is not None:
            u = urlparse(self.connect.replace("rerun+", "", 1))
            if u.scheme not in ("http", "https") or not u.hostname:
                raise ConfigError("connect", f"{self.connect!r}: expected a Rerun URL like "
                                             "rerun+http://127.0.0.1:9876/proxy")

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain JSON values (paths as strings, None where unset)."""
        return _plain(asdict(self))

    @staticmethod
    def from_dict(doc: Mapping[str, Any]) -> OutputConfig:
        """The configuration of `to_dict`'s dict, validated again."""
        d = _known(OutputConfig, doc, "")
        path = lambda v: None if v is None else Path(v)
        return OutputConfig(**{**d, "out_dir": path(d.get("out_dir")), "rrd": path(d.get("rrd"))})
