"""What a mutant is: the kinds of damage, the record of each edit, the mutant itself, and the
error raised when a mutant cannot be made."""
from __future__ import annotations

import math
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMATS: tuple[str, ...] = ("mcap", "ros1", "ros2")
BYTE_KINDS: tuple[str, ...] = ("bitflip", "zero_run", "truncate", "splice", "duplicate_range")
METADATA_KINDS: tuple[str, ...] = tuple(f"yaml_{k}" for k in BYTE_KINDS) + ("yaml_numbers", "yaml_paths")
VALUE_KINDS: tuple[str, ...] = (
    "dvl_nonfinite", "dvl_huge", "dvl_flags", "altitude", "quat_zero", "quat_nonunit",
    "pose_hostile", "image_junk", "image_header", "stamp_zero", "stamp_future", "stamp_past",
    "logtime_far", "drop_stretch", "duplicate")

NS = 1_000_000_000
DAY_S = 86_400
YEAR_S = 31_557_600            # Julian year
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1

#: The directory that holds `devtools`: a mutant's command puts it on PYTHONPATH, so it runs from
#: anywhere (devtools is not installed with the package).
REPO_ROOT = Path(__file__).resolve().parents[2]


class MutantError(ValueError):
    """The mutant cannot be made from this source (unknown kind, no target topic, bad path)."""


@dataclass(frozen=True)
class ByteEdit:
    """One byte-level edit of `file` (a name inside a bag directory, else the log's name).

    op: flip (detail = bit), zero, truncate, splice (detail = source range and replaced
    length), duplicate, replace (yaml_numbers / yaml_paths: detail = old -> new text).
    `offset` and `length` are in the source file's bytes.
    """

    file: str
    op: str
    offset: int
    length: int
    detail: str = ""


@dataclass(frozen=True)
class ValueEdit:
    """One value-level edit. `index` is the message's position in its topic in the source
    (log-time order). op: set (`field` dotted path, `value` the new value), drop, duplicate
    (`value` extra copies, `field` the log-time offset of the copies in ns), log_time (`value`
    the new log time, ns), retype (`value` "new_topic new_type"; index -1: the whole topic)."""

    topic: str
    index: int
    op: str
    field: str = ""
    value: Any = None


@dataclass(frozen=True)
class Mutant:
    """A mutant written at `path`, made from `source` by (`kind`, `seed`)."""

    source: Path
    path: Path
    format: str
    level: str                      # "byte" or "value"
    kind: str
    seed: int
    note: str                       # the variant, in words
    edits: tuple = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["source"], d["path"] = str(self.source), str(self.path)
        d["edits"] = [{**asdict(e), "value": _jsonable(getattr(e, "value", None))}
                      if isinstance(e, ValueEdit) else asdict(e) for e in self.edits]
        return d

    def command(self) -> str:
        """The shell command that rewrites this mutant."""
        return (f"PYTHONPATH={_q(REPO_ROOT)} {sys.executable} -m devtools.fuzz.mutants "
                f"{_q(self.source)} {_q(self.path)} --kind {self.kind} --seed {self.seed}")


def _q(p: Any) -> str:
    return shlex.quote(str(p))


def _jsonable(v: Any) -> Any:
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, (bytes, bytearray, np.ndarray)):
        return f"<{len(v)} bytes>"
    if isinstance(v, np.generic):
        return v.item()
    return v
