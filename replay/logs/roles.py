"""Topic roles (dvl, heading, images, altitude, ground_truth): chosen by message type, or
taken from a TopicSelection.

Role rule (several topics fit a role): the most specific type wins (`RANK_GROUPS`), then the
topic with the most messages, then the first name alphabetically. Altitude comes from the DVL
message when its type carries one, otherwise from a sensor_msgs/Range. Every choice among
several candidates is explained in `Roles.notes`.
"""
from __future__ import annotations

from ..errors import ConfigError, MissingDataError
from . import types as T
from .samples import Roles, TopicInfo
from .selection import ROLE_FIELDS, TopicSelection

# Types of equal rank within a role (a raw and a compressed image are equally good).
RANK_GROUPS: dict[str, tuple[tuple[str, ...], ...]] = {
    "dvl": ((T.DVL, T.A50), (T.TWIST_COV,), (T.TWIST,), (T.ODOM,)),
    "heading": ((T.IMU,), (T.QUAT, T.POSE), (T.ODOM,), (T.POSE_COV,), (T.FLOAT64,)),
    "images": ((T.COMPRESSED, T.IMAGE),),
    "altitude": ((T.RANGE,),),
    "ground_truth": ((T.POSE,), (T.ODOM,), (T.POSE_COV,)),
}
#: What a topic named for a role must be (for the error message).
ROLE_NEEDS = {"dvl": "a DVL type, or a header and a geometry_msgs/Vector3 'velocity'",
              "heading": "Imu, QuaternionStamped, PoseStamped, Odometry or Float64",
              "images": "sensor_msgs/Image or CompressedImage",
              "altitude": "sensor_msgs/Range or a DVL with an altitude field",
              "ground_truth": "PoseStamped, PoseWithCovarianceStamped or Odometry"}
#: The command-line flag that names a topic for each role (hints in messages for the user).
ROLE_FLAGS = {r: "--" + r.replace("_", "-") for r in ROLE_FIELDS}


def listing(topics: list[TopicInfo]) -> str:
    """'name (type), ...' of every topic, for messages."""
    return ", ".join(f"{t.name} ({t.msgtype})" for t in topics) or "none"


def _rank(role: str, msgtype: str) -> int:
    for i, group in enumerate(RANK_GROUPS[role]):
        if msgtype in group:
            return i
    return len(RANK_GROUPS[role])


def _fits(t: TopicInfo) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(automatic, when named) roles of a topic; from the type table if not filled in."""
    fits = t.fits or T.fits(t.name, t.msgtype)
    named = t.named_fits or T.fits_when_named(t.name, t.msgtype)
    return fits, named


def detect_roles(topics: list[TopicInfo], dvl: str | None = None, heading: str | None = None,
                 images: str | None = None, altitude: str | None = None,
                 ground_truth: str | None = None) -> Roles:
    """Choose a topic for each role by message type, or take the topics named.

    A named topic that the log lacks, or whose type cannot serve the role, is a ConfigError on
    that role (exit 2) listing the log's topics. Roles without a candidate stay None (the
    caller decides whether that is fatal). `notes` explain every choice made among several
    candidates.
    """
    by_name = {t.name: t for t in topics}
    roles = Roles()
    named = {"dvl": dvl, "heading": heading, "images": images, "altitude": altitude,
             "ground_truth": ground_truth}
    for role, name in named.items():
        if name is None:
            continue
        t = by_name.get(name)
        if t is None:
            raise ConfigError(role, f"{name}: no such topic in the log; topics: {listing(topics)}")
        if role not in _fits(t)[0] + _fits(t)[1]:
            raise ConfigError(role, f"{name}: type {t.msgtype} cannot serve as {role} "
                                    f"(needs {ROLE_NEEDS[role]})")
        setattr(roles, role, name)
        roles.notes.append(f"{role}: {name} (named on the command line)")

    for role in ("dvl", "heading", "images", "ground_truth"):
        if getattr(roles, role) is not None:
            continue
        cands = [t for t in topics if role in _fits(t)[0]]
        if not cands:
            continue
        cands.sort(key=lambda t: (_rank(role, t.msgtype), -t.count, t.name))
        best = cands[0]
        setattr(roles, role, best.name)
        if len(cands) > 1:
            roles.notes.append(
                f"{role}: chose {best.name} ({best.msgtype}, {best.count} msgs) among "
                f"{', '.join(t.name for t in cands)}: most specific type, then most messages, "
                "then name; name another with " + ROLE_FLAGS[role])

    if roles.altitude is None:
        d = by_name.get(roles.dvl) if roles.dvl else None
        if d is not None and "altitude" in _fits(d)[1]:
            roles.altitude = d.name
            ranges = [t.name for t in topics if "altitude" in _fits(t)[0]]
            if ranges:
                roles.notes.append(f"altitude: from the DVL ({d.name}) rather than "
                                   f"{', '.join(ranges)}; name one with --altitude")
        else:
            cands = sorted((t for t in topics if "altitude" in _fits(t)[0]),
                           key=lambda t: (-t.count, t.name))
            if cands:
                roles.altitude = cands[0].name
                if len(cands) > 1:
                    roles.notes.append(f"altitude: chose {cands[0].name} among "
                                       f"{', '.join(t.name for t in cands)} (most messages, "
                                       "then name); name another with --altitude")
    return roles


def roles_for(topics: list[TopicInfo], selection: TopicSelection) -> Roles:
    """`detect_roles` with the topics named in `selection`."""
    return detect_roles(topics, **selection.named())


def set_topic_roles(topics: list[TopicInfo], roles: Roles) -> None:
    """Fill `TopicInfo.role` ('dvl+altitude', ...) from the chosen roles."""
    for t in topics:
        rs = [r for r in ROLE_FIELDS if getattr(roles, r) == t.name]
        t.role = "+".join(rs) or None


def missing_roles(roles: Roles) -> list[str]:
    """The roles an analysis needs (dvl, heading, images) that have no topic."""
    return [r for r in ("dvl", "heading", "images") if getattr(roles, r) is None]


def require_roles(roles: Roles, topics: list[TopicInfo]) -> None:
    """MissingDataError (exit 4) listing the log's topics when a needed role has none."""
    missing = missing_roles(roles)
    if missing:
        raise MissingDataError(
            f"log has no {' / '.join(missing)} topic; topics: {listing(topics)}; "
            "name them with " + ", ".join(ROLE_FLAGS[m] for m in missing) + " if present")
