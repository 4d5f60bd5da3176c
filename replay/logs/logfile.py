"""Open a survey log once and use it: `with open_log(path) as log: log.info(); log.read(...)`.

Formats: MCAP files (ROS 2 CDR or ROS 1 messages), ROS 1 `.bag` files, ROS 2 bag directories
(sqlite3 or mcap storage; a bare `.db3` too). The format is told by the magic bytes, not the
name; anything unreadable is an InputError (exit 3) naming the file.
"""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import types as T
from .reader import stream_images, stream_survey
from .roles import detect_roles, require_roles, roles_for, set_topic_roles
from .samples import LogInfo, SurveyLog, TopicInfo
from .selection import TopicSelection
from .source import LogSource

ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


def open_source(path: str | os.PathLike) -> LogSource:
    """Open a log with the right backend; InputError (exit 3) naming the file otherwise."""
    from .mcap import MAGIC as MCAP_MAGIC
    from .mcap import McapSource
    from .rosbag import RosbagSource

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            try:
                return RosbagSource(str(p))
            except InputError as exc:
                mcaps = sorted(p.glob("*.mcap"))
                if len(mcaps) != 1:
                    raise
                # rosbags needs an intact MCAP; the mcap reader recovers a truncated one
                src = McapSource(str(mcaps[0]))
                src.format, src.path = "ros2", str(p)
                src.warnings.insert(0, f"{p}: rosbags could not open the bag ({exc}); read its "
                                       f"MCAP storage file {mcaps[0].name} directly")
                return src
        raise InputError(f"{p}: directory is not a ROS 2 bag (no metadata.yaml); "
                         "give an .mcap or .bag file or a ROS 2 bag directory")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: permission denied")
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{p}: file is empty (0 bytes)")
    with open(p, "rb") as f:
        head = f.read(16)
    suffix = p.suffix.lower()
    if head.startswith(MCAP_MAGIC):
        return McapSource(str(p))
    if head.startswith(ROS1_MAGIC):
        return RosbagSource(str(p))
    if head.startswith(SQLITE_MAGIC) and suffix == ".db3":
        return RosbagSource(str(p))
    if suffix == ".mcap":
        raise InputError(f"{p}: not an MCAP file (bad magic bytes); the file is corrupt or "
                         "not an MCAP log")
    if suffix == ".bag":
        raise InputError(f"{p}: not a ROS 1 bag (bad magic bytes); the file is corrupt or "
                         "not a ROS 1 bag")
    raise InputError(f"{p}: unsupported log format '{suffix or '(no extension)'}'; "
                     "give an .mcap file, a ROS 1 .bag or a ROS 2 bag directory")


def _topic_infos(src: LogSource) -> list[TopicInfo]:
    dur = (src.end_ns - src.start_ns) / 1e9
    out = []
    for t in src.topics:
        rate = (t.count - 1) / dur if dur > 0 and t.count > 1 else None
        fits = T.fits(t.name, t.msgtype, t.typesdict) if t.decodable else ()
        named = T.fits_when_named(t.name, t.msgtype, t.typesdict) if t.decodable else ()
        out.append(TopicInfo(t.name, t.msgtype, t.count, rate, None, fits, named, t.typesdict))
    return out


class LogFile:
    """An open survey log: its summary (`info`) and one streaming read (`read`)."""

    def __init__(self, source: LogSource) -> None:
        self.source = source
        self.path = source.path
        self._topics = _topic_infos(source)

    def __enter__(self) -> LogFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.source.close()

    def topics(self) -> list[TopicInfo]:
        """Every topic (type, count, rate, the roles it can take), roles not yet assigned."""
        return [dataclasses.replace(t, role=None) for t in self._topics]

    def info(self, selection: TopicSelection | None = None) -> LogInfo:
        """Format, duration, topics (type, count, rate, role) from the summary/index; roles as
        detected (or as named in `selection`). MCAP files without a summary were scanned once
        when opened (records only, nothing decoded)."""
        src = self.source
        topics = self.topics()
        roles = detect_roles(topics) if selection is None else roles_for(topics, selection)
        set_topic_roles(topics, roles)
        return LogInfo(format=src.format, path=str(src.path), t0_ns=src.start_ns,
                       duration_s=max(0.0, (src.end_ns - src.start_ns) / 1e9),
                       size_bytes=src.size_bytes, topics=topics, roles=roles,
                       end_ns=src.end_ns, message_count=sum(t.count for t in topics),
                       storage=_storage(src), warnings=[*src.warnings, *roles.warnings])

    def read(self, selection: TopicSelection | None = None, *,
             image_sink: Callable[[int, float, np.ndarray | None], None] | None = None,
             progress: Callable[[int, int], None] | None = None,
             image_reduce: int = 1, images: bool = True, source: LogSource | None = None,
             image_pipe: Any = None) -> SurveyLog:
        """Read the log in one streaming pass (log-time order) into a SurveyLog.

        DVL velocities (body FLU, m/s), headings (ENU yaw, rad), altitude (m) and ground truth
        (ENU x, y m, yaw rad) are kept as arrays. Images are decoded only if `image_sink` is
        given, to grayscale uint8, shrunk `image_reduce` (1, 2, 4, 8) times at decode, handed to
        `image_sink(index, t_s, image_or_None)` in order and dropped. `progress(done, total)` is
        called every few hundred messages. `images=False` reads the navigation only (no image
        topic needed, none read: `SurveyLog.image_t` is empty). The first message of every
        sensor_msgs/CameraInfo topic and the static transforms are kept (`camera_infos`,
        `static_transforms`), with the first image's frame_id. A ConfigError names a role
        whose named topic is absent or of the wrong type; MissingDataError (exit 4) a needed
        role without a topic. `source` and `image_pipe` read through another source and decode
        the images elsewhere (`replay.logs.reader.stream_survey`; a cluster's workers).
        """
        if image_reduce not in (1, 2, 4, 8):
            raise ValueError(f"image_reduce {image_reduce!r}: use 1, 2, 4 or 8")
        selection = selection or TopicSelection()
        topics = self.topics()
        roles = roles_for(topics, selection)
        set_topic_roles(topics, roles)
        damage = [w for w in self.source.warnings if "damaged" in w or "truncated" in w]
        require_roles(roles, topics, images=images, damage=damage)
        if not images:
            roles.images = roles.camera_info = None
            set_topic_roles(topics, roles)
        return stream_survey(source or self.source, topics, roles, selection, image_sink, progress, image_reduce,
                             image_pipe=image_pipe)


    def read_images(self, selection: TopicSelection | None,
                    image_sink: Callable[[int, float, np.ndarray | None], None], image_reduce: int = 1) -> int:
        """Stream only the images again (e.g. for the mosaic), decoded shrunk `image_reduce`
        (1, 2, 4, 8) times, to `image_sink(index, t_s, image_or_None)`; indices as in the
        SurveyLog. Returns the number of image messages."""
        if image_reduce not in (1, 2, 4, 8):
            raise ValueError(f"image_reduce {image_reduce!r}: use 1, 2, 4 or 8")
        topics = self.topics()
        roles = roles_for(topics, selection or TopicSelection())
        require_roles(roles, topics)
        return stream_images(self.source, topics, roles, image_sink, image_reduce)


def open_log(path: str | os.PathLike) -> LogFile:
    """Open a survey log (MCAP, ROS 1 bag, ROS 2 bag); InputError (exit 3) if unreadable."""
    return LogFile(open_source(path))


def inspect_log(path: str | os.PathLike) -> LogInfo:
    """`open_log(path).info()`, closing the log."""
    with open_log(path) as log:
        return log.info()


def read_survey(path: str | os.PathLike, *, dvl: str | None = None, heading: str | None = None,
                images: str | None = None, altitude: str | None = None,
                ground_truth: str | None = None, frame: str = "enu", heading_units: str = "deg",
                dvl_field: str | None = None,
                image_sink: Callable[[int, float, np.ndarray | None], None] | None = None,
                progress: Callable[[int, int], None] | None = None,
                image_reduce: int = 1, read_images: bool = True) -> SurveyLog:
    """`open_log(path).read(...)` with the topics and conventions as keywords, closing the log."""
    selection = TopicSelection(dvl=dvl, dvl_field=dvl_field, heading=heading, images=images,
                               altitude=altitude, ground_truth=ground_truth, frame=frame,  # type: ignore[arg-type]
                               heading_units=heading_units)  # type: ignore[arg-type]
    with open_log(path) as log:
        return log.read(selection, image_sink=image_sink, progress=progress, image_reduce=image_reduce,
                        images=read_images)


def _storage(src: LogSource) -> str | None:
    if src.format != "ros2":
        return None
    p = Path(src.path)
    files = [p] if p.is_file() else list(p.iterdir())
    if any(f.suffix == ".mcap" for f in files):
        return "mcap"
    if any(f.suffix == ".db3" for f in files):
        return "sqlite3"
    return None


