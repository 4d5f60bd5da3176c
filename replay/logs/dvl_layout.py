"""Where a DVL-like message keeps its velocity, validity, covariance, beams and altitude:
found from the message's structure (its parsed definition), or from a field path the user
gives (`--dvl TOPIC:FIELD.PATH`).

Structure rule (automatic detection): a `std_msgs/Header header` plus a
`geometry_msgs/Vector3` under a field named `velocity`, either directly (`velocity`, as in
`dvl_msgs/msg/DVL`) or one level down (`velocity.mean`, as in a message whose `velocity` is a
small message holding the mean and its covariance). One level down, the nested message must
hold exactly one Vector3, or one named `mean`, `linear` or `value`.

Around the vector (`DvlLayout`):

* covariance: a float array or sequence of 9 values (row-major 3x3, m^2/s^2) beside the
  vector, named `covariance`, `velocity_covariance`, `velocity_covar` or `covar`;
* validity: a bool beside the vector or at the top level, named `velocity_valid`, `valid`,
  `bottom_lock`, `bottom_locked` or `locked`;
* beams: a top-level array or sequence of messages with a bool `valid` or `locked` (per-beam
  lock): the number of locked beams is counted, and a velocity needs three;
* altitude: a top-level float `altitude` (m).

Field paths are dot-separated field names (`velocity.mean`, `twist.twist.linear`); the field
must be a message with numeric `x`, `y`, `z` (a geometry_msgs/Vector3, or any such type).
Values are read by attribute, so every decoder's message objects work.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

VECTOR3 = "geometry_msgs/msg/Vector3"
HEADER = "std_msgs/msg/Header"
NESTED_VECTOR_NAMES = ("mean", "linear", "value")
COVARIANCE_NAMES = ("covariance", "velocity_covariance", "velocity_covar", "covar")
VALID_NAMES = ("velocity_valid", "valid", "bottom_lock", "bottom_locked", "locked")
BEAM_FLAG_NAMES = ("valid", "locked")
ALTITUDE_NAMES = ("altitude",)
#: A field path: identifiers joined by dots.
FIELD_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_FLOATS = {"float32", "float64"}
_NUMBERS = _FLOATS | {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"}
NAN3 = np.full((3, 3), np.nan)

Path = tuple[str, ...]


@dataclass(frozen=True)
class DvlLayout:
    """Field paths (tuples of field names from the top-level message) of a DVL message's parts.
    `beams` is (path of the beam array, name of each beam's lock flag). None: absent."""

    velocity: Path
    covariance: Path | None = None
    valid: Path | None = None
    beams: tuple[Path, str] | None = None
    altitude: Path | None = None

    @property
    def velocity_path(self) -> str:
        return ".".join(self.velocity)

    def describe(self) -> str:
        """'velocity.mean (covariance velocity.covariance, beams[].locked)' for messages."""
        parts = []
        if self.covariance:
            parts.append("covariance " + ".".join(self.covariance))
        if self.valid:
            parts.append("validity " + ".".join(self.valid))
        if self.beams:
            parts.append(f"per-beam lock {'.'.join(self.beams[0])}[].{self.beams[1]}")
        if self.altitude:
            parts.append("altitude " + ".".join(self.altitude))
        return self.velocity_path + (f" ({', '.join(parts)})" if parts else "")


# ---------------------------------------------------------------- the parsed definitions
def _fields(typesdict: dict[str, Any], msgtype: str) -> list[tuple[str, Any]]:
    entry = typesdict.get(msgtype)
    return list(entry[1]) if entry else []


def _kind(desc: Any) -> str:
    return getattr(desc[0], "name", "")


def _message_type(desc: Any) -> str | None:
    """The nested message type of a field descriptor (rosbags form, already `pkg/msg/Name`),
    None for other kinds."""
    return desc[1] if _kind(desc) == "NAME" else None


def _base_type(desc: Any) -> str | None:
    return desc[1][0] if _kind(desc) == "BASE" else None


def _element(desc: Any) -> Any | None:
    """The element descriptor of an array / sequence field, None for other kinds."""
    return desc[1][0] if _kind(desc) in ("ARRAY", "SEQUENCE") else None


def _is_xyz(typesdict: dict[str, Any], msgtype: str | None) -> bool:
    """A message with numeric x, y, z fields (geometry_msgs/Vector3, Point, ...)."""
    if msgtype is None:
        return False
    if msgtype == VECTOR3:
        return True
    f = dict(_fields(typesdict, msgtype))
    return all(n in f and _base_type(f[n]) in _NUMBERS for n in ("x", "y", "z"))


def _type_at(typesdict: dict[str, Any], msgtype: str, path: Path) -> tuple[str | None, str]:
    """(message type at `path` or None, problem text when the path does not resolve)."""
    cur = msgtype
    for k, name in enumerate(path):
        f = dict(_fields(typesdict, cur))
        if name not in f:
            where = ".".join(path[:k]) or "the message"
            return None, f"{where} ({cur}) has no field {name!r}"
        nxt = _message_type(f[name])
        if nxt is None:
            if k == len(path) - 1:
                return None, f"{'.'.join(path)} is not a message with x, y, z ({f[name][1]})"
            return None, f"{'.'.join(path[:k + 1])} is not a message"
        cur = nxt
    return cur, ""


def vector_paths(typesdict: dict[str, Any], msgtype: str, depth: int = 4) -> list[str]:
    """Every field path (not through arrays) to a message with numeric x, y, z, for hints."""
    out: list[str] = []

    def walk(t: str, prefix: Path) -> None:
        if len(prefix) >= depth:
            return
        for name, desc in _fields(typesdict, t):
            sub = _message_type(desc)
            if sub is None:
                continue
            if _is_xyz(typesdict, sub):
                out.append(".".join((*prefix, name)))
            elif sub != HEADER:
                walk(sub, (*prefix, name))

    walk(msgtype, ())
    return out


def _named(fields: list[tuple[str, Any]], names: tuple[str, ...], ok) -> str | None:
    """The first of `names` (in that order of preference) among `fields` whose descriptor
    satisfies `ok`."""
    have = dict(fields)
    for n in names:
        if n in have and ok(have[n]):
            return n
    return None


def _complete(typesdict: dict[str, Any], msgtype: str, velocity: Path) -> DvlLayout:
    """The layout around a vector at `velocity`: covariance and validity beside it (validity
    also at the top level), beams and altitude at the top level."""
    top = _fields(typesdict, msgtype)
    parent_type = msgtype if len(velocity) == 1 else _type_at(typesdict, msgtype, velocity[:-1])[0]
    parent = _fields(typesdict, parent_type) if parent_type else []
    prefix = velocity[:-1]

    def float_array(d: Any) -> bool:
        e = _element(d)
        return e is not None and _base_type(e) in _FLOATS and (_kind(d) == "SEQUENCE" or d[1][1] == 9)

    is_bool = lambda d: _base_type(d) == "bool"
    cov = _named(parent, COVARIANCE_NAMES, float_array)
    valid_path: Path | None = None
    v = _named(parent, VALID_NAMES, is_bool)
    if v is not None:
        valid_path = (*prefix, v)
    elif prefix:
        v = _named(top, VALID_NAMES, is_bool)
        valid_path = (v,) if v else None
    beams = None
    for name, desc in top:
        e = _element(desc)
        beam_type = _message_type(e) if e is not None else None
        if beam_type is None:
            continue
        flag = _named(_fields(typesdict, beam_type), BEAM_FLAG_NAMES, is_bool)
        if flag is not None:
            beams = ((name,), flag)
            break
    alt = _named(top, ALTITUDE_NAMES, lambda d: _base_type(d) in _NUMBERS)
    return DvlLayout(velocity=velocity, covariance=(*prefix, cov) if cov else None, valid=valid_path,
                     beams=beams, altitude=(alt,) if alt else None)


def find_layout(msgtype: str, typesdict: dict[str, Any]) -> DvlLayout | None:
    """The layout of a DVL recognised by structure (module docstring), None if the type is not
    one: no std_msgs Header `header`, or no Vector3 at `velocity` / one level below it."""
    fields = dict(_fields(typesdict, msgtype))
    if "header" not in fields or _message_type(fields["header"]) != HEADER or "velocity" not in fields:
        return None
    vel_type = _message_type(fields["velocity"])
    if vel_type is None:
        return None
    if vel_type == VECTOR3:
        return _complete(typesdict, msgtype, ("velocity",))
    inner = [n for n, d in _fields(typesdict, vel_type) if _message_type(d) == VECTOR3]
    if len(inner) != 1:
        inner = [n for n in NESTED_VECTOR_NAMES if n in inner][:1]
    if not inner:
        return None
    return _complete(typesdict, msgtype, ("velocity", inner[0]))


def layout_at(msgtype: str, typesdict: dict[str, Any], path: str) -> DvlLayout:
    """The layout of the vector at a user's field path; ValueError saying why it cannot be
    used (bad syntax, a missing field, not an x/y/z message) and listing the paths that can."""
    if not FIELD_PATH.match(path):
        raise ValueError(f"field path {path!r} is not dot-separated field names (e.g. velocity.mean)")
    parts = tuple(path.split("."))
    sub, problem = _type_at(typesdict, msgtype, parts)
    if sub is None or not _is_xyz(typesdict, sub):
        problem = problem or f"{path} ({sub}) is not a message with x, y, z"
        hints = vector_paths(typesdict, msgtype)
        raise ValueError(f"{problem}; x/y/z fields of {msgtype}: {', '.join(hints) or 'none'}")
    return _complete(typesdict, msgtype, parts)


# ---------------------------------------------------------------- values of one message
def _get(msg: Any, path: Path) -> Any:
    for name in path:
        msg = getattr(msg, name)
    return msg


def covariance3(values: Any) -> np.ndarray:
    """A row-major 3x3 covariance from 9 values, or NaN (unknown) when it is not 9 finite
    values with a positive diagonal: drivers write zeros or -1 for 'not known'."""
    try:
        flat = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return NAN3
    if flat.size != 9 or not np.all(np.isfinite(flat)):
        return NAN3
    c = flat.reshape(3, 3)
    return c.copy() if np.all(np.diag(c) > 0) else NAN3


def layout_values(msg: Any, layout: DvlLayout) -> tuple[np.ndarray, np.ndarray, bool | None, float, int]:
    """(velocity (3,), covariance (3, 3) or NaN, validity flag or None, altitude or NaN,
    locked beams or -1) of one message. -1 beams: no beam array, or an empty one (drivers that
    do not fill it)."""
    v = _get(msg, layout.velocity)
    vel = np.array([float(v.x), float(v.y), float(v.z)])
    cov = covariance3(_get(msg, layout.covariance)) if layout.covariance else NAN3
    lock = bool(_get(msg, layout.valid)) if layout.valid else None
    alt = float(_get(msg, layout.altitude)) if layout.altitude else math.nan
    beams = -1
    if layout.beams is not None:
        items = list(_get(msg, layout.beams[0]))
        if items:
            beams = sum(bool(getattr(b, layout.beams[1])) for b in items)
    return vel, cov, lock, alt, beams
