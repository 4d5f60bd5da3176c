"""Survey log readers (MCAP, ROS 1 bag, ROS 2 bag) producing typed sensor samples.

Open a log once and use it::

    with open_log(path) as log:
        info = log.info()                       # LogInfo: format, topics, roles
        survey = log.read(TopicSelection(...), image_sink=...)   # SurveyLog

`inspect_log` and `read_survey` do one of the two on a path. They are imported lazily here,
so that importing the sample types does not load OpenCV and the log libraries.
"""
from __future__ import annotations

from typing import Any

__all__ = ["open_log", "inspect_log", "read_survey", "detect_roles", "LogFile", "TopicSelection"]


def __getattr__(name: str) -> Any:
    if name in ("open_log", "inspect_log", "read_survey", "LogFile"):
        from . import logfile as _logfile
        return getattr(_logfile, name)
    if name == "detect_roles":
        from .roles import detect_roles
        return detect_roles
    if name == "TopicSelection":
        from .selection import TopicSelection
        return TopicSelection
    raise AttributeError(name)
