"""Survey log readers (MCAP, ROS 1 bag, ROS 2 bag) producing typed sensor samples.

Public API (in `replay.logs.reader`, re-exported lazily here so that importing the sample
types does not load OpenCV and the log libraries): `inspect_log`, `detect_roles`, `read_survey`.
"""
from __future__ import annotations

__all__ = ["inspect_log", "detect_roles", "read_survey"]


def __getattr__(name: str):
    if name in __all__:
        from . import reader
        return getattr(reader, name)
    raise AttributeError(name)
