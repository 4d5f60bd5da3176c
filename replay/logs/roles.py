"""Topic roles (dvl, heading, images, altitude, ground_truth, navsat): chosen by message type
and structure, or taken from a TopicSelection.

DVL rule (several topics fit), in order:

1. `nav_msgs/Odometry` only when no other candidate exists: a fused estimate (EKF / UKF)
   already contains the DVL, and often GPS or USBL, so its bound means nothing unless it is
   raw odometry. Choosing it is always warned about.
2. A name (topic or type) holding `filtered`, `ekf`, `ukf`, `fused` or `global` ranks below
   every other name: the output of a filter, warned about when chosen.
3. The type: a native DVL type (`marine_acoustic_msgs/Dvl`, `dvl_msgs/DVL`, Water Linked A50),
   then a type recognised by structure whose type or topic name holds `dvl`, then
   `TwistWithCovarianceStamped`, `TwistStamped` (a driver's republish of the velocity), then
   a structure match without `dvl` in its names.
4. Within a type group, a name holding `dvl` first, then the most messages, then the name.

Other roles: the most specific type wins (`RANK_GROUPS`; for navsat a declared origin, a
geographic_msgs GeoPoseStamped / GeoPointStamped / GeoPoint, before sensor_msgs/NavSatFix
fixes), then the topic with the most messages, then the first name alphabetically. Altitude
comes from the DVL message when its type carries one, otherwise from a sensor_msgs/Range. Every choice is explained in
`Roles.notes` (`survey-replay info` prints them).
"""
from __future__ import annotations

from ..errors import ConfigError, MissingDataError
from . import types as T
from .camera_meta import camera_namespace, info_namespace
from .dvl_layout import layout_at
from .samples import Roles, TopicInfo
from .selection import ROLE_FIELDS, TopicSelection

# Types of equal rank within a role (a raw and a compressed image are equally good).
RANK_GROUPS: dict[str, tuple[tuple[str, ...], ...]] = {
    "heading": ((T.IMU,), (T.QUAT, T.POSE), (T.ODOM,), (T.POSE_COV,), (T.FLOAT64,)),
    "images": ((T.COMPRESSED, T.IMAGE),),
    "altitude": ((T.RANGE,),),
    "ground_truth": ((T.POSE,), (T.ODOM,), (T.POSE_COV,)),
    # A declared origin of the local frame wins over fixes; a pose over a bare point.
    "navsat": ((T.GEOPOSE_STAMPED, T.GEOPOINT_STAMPED), (T.GEOPOINT,), (T.NAVSAT,)),
    "depth": ((T.FLOAT64,),),
}
#: Words in a topic or type name that mark the output of a state estimator.
FUSED_WORDS = ("filtered", "ekf", "ukf", "fused", "global")
#: What a topic named for a role must be (for the error message).
ROLE_NEEDS = {"dvl": "a DVL type, or a header and a geometry_msgs/Vector3 'velocity' (or name the "
                     "vector with --dvl TOPIC:FIELD.PATH)",
              "heading": "Imu, QuaternionStamped, PoseStamped, Odometry or Float64",
              "images": "sensor_msgs/Image or CompressedImage",
              "altitude": "sensor_msgs/Range or a DVL with an altitude field",
              "ground_truth": "PoseStamped, PoseWithCovarianceStamped or Odometry",
              "navsat": "sensor_msgs/NavSatFix, or geographic_msgs GeoPoint, GeoPointStamped or GeoPoseStamped",
              "depth": "std_msgs/Float64 (metres, positive down)"}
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
    fits = t.fits or T.fits(t.name, t.msgtype, t.typesdict)
    named = t.named_fits or T.fits_when_named(t.name, t.msgtype, t.typesdict)
    return fits, named


# ---------------------------------------------------------------- the DVL rule
def fused_word(t: TopicInfo) -> str | None:
    """The estimator word (FUSED_WORDS) in the topic or type name, if any."""
    low = (t.name + " " + t.msgtype).lower()
    return next((w for w in FUSED_WORDS if w in low), None)


def _says_dvl(t: TopicInfo) -> bool:
    return "dvl" in t.name.lower() or "dvl" in t.msgtype.lower()


def _dvl_group(t: TopicInfo) -> tuple[int, str]:
    """(type group of the DVL rule, what the topic is) for the rank and the note."""
    if t.msgtype in T.DVL_TYPES:
        return 0, "a DVL message type"
    if t.msgtype == T.TWIST_COV:
        return 2, "a velocity with covariance"
    if t.msgtype == T.TWIST:
        return 3, "a velocity without covariance"
    if t.msgtype == T.ODOM:
        return 5, "a fused estimate, used only without a raw DVL"
    layout = T.dvl_layout(t.msgtype, t.typesdict)
    at = layout.velocity_path if layout else "velocity"
    if _says_dvl(t):
        return 1, f"a DVL by structure (header + Vector3 at {at}, 'dvl' in its name)"
    return 4, f"header + Vector3 at {at}, no 'dvl' in its name"


def dvl_rank(t: TopicInfo) -> tuple:
    """Sort key of a DVL candidate (module docstring): smaller is better."""
    group, _ = _dvl_group(t)
    return (t.msgtype == T.ODOM, fused_word(t) is not None, group, not _says_dvl(t), -t.count, t.name)


def _dvl_reason(t: TopicInfo) -> str:
    reason = _dvl_group(t)[1]
    word = fused_word(t)
    return reason + (f"; '{word}' in its name: a filter output" if word else "")


def _namespace(name: str) -> str:
    return name.rsplit("/", 1)[0]


def _choose_dvl(cands: list[TopicInfo], roles: Roles) -> None:
    cands.sort(key=dvl_rank)
    best = cands[0]
    roles.dvl = best.name
    others = []
    for t in cands[1:]:
        same = (best.msgtype in T.DVL_TYPES and t.msgtype in (T.TWIST_COV, T.TWIST)
                and _namespace(t.name) == _namespace(best.name))
        others.append(f"{t.name} ({t.msgtype}: {_dvl_reason(t)}"
                      + ("; same namespace: likely the DVL's republish" if same else "") + ")")
    why = f" over {', '.join(others)}" if others else ", the only candidate"
    roles.notes.append(f"dvl: chose {best.name} ({best.msgtype}, {best.count} msgs: {_dvl_reason(best)})"
                       f"{why}; name another with --dvl TOPIC or --dvl TOPIC:FIELD.PATH")


def _warn_fused_dvl(t: TopicInfo, roles: Roles) -> None:
    if t.msgtype == T.ODOM:
        roles.warnings.append(
            f"dvl: {t.name} is nav_msgs/Odometry, a fused estimate: a filter output already contains "
            "the DVL (and often GPS or USBL), so the bound is meaningless unless it is raw "
            "odometry; name the raw DVL topic with --dvl")
    elif fused_word(t):
        roles.warnings.append(
            f"dvl: {t.name} ({t.msgtype}) is named like a filter output ('{fused_word(t)}'): if it is "
            "a fused estimate the bound is meaningless; name the raw DVL topic with --dvl")


# ---------------------------------------------------------------- all roles
def detect_roles(topics: list[TopicInfo], dvl: str | None = None, heading: str | None = None,
                 images: str | None = None, altitude: str | None = None,
                 ground_truth: str | None = None, dvl_field: str | None = None,
                 navsat: str | None = None, depth: str | None = None) -> Roles:
    """Choose a topic for each role by message type and structure, or take the topics named.

    A named topic that the log lacks, or whose type cannot serve the role, is a ConfigError on
    that role (exit 2) listing the log's topics; a `dvl_field` that is not an x/y/z message of
    the DVL topic's type is a ConfigError on `dvl_field`, listing the paths that are. Roles
    without a candidate stay None (the caller decides whether that is fatal). `notes` explain
    every choice; `warnings` flag a fused estimate used as the DVL.
    """
    by_name = {t.name: t for t in topics}
    roles = Roles()
    named = {"dvl": dvl, "heading": heading, "images": images, "altitude": altitude,
             "ground_truth": ground_truth, "navsat": navsat, "depth": depth}
    for role, name in named.items():
        if name is None:
            continue
        t = by_name.get(name)
        if t is None:
            raise ConfigError(role, f"{name}: no such topic in the log; topics: {listing(topics)}")
        if role == "dvl" and dvl_field is not None:
            try:
                roles.dvl_layout = layout_at(t.msgtype, t.typesdict, dvl_field)
            except ValueError as exc:
                raise ConfigError("dvl_field", f"{name}:{dvl_field}: {exc}") from None
        elif role not in _fits(t)[0] + _fits(t)[1]:
            raise ConfigError(role, f"{name}: type {t.msgtype} cannot serve as {role} "
                                    f"(needs {ROLE_NEEDS[role]})")
        setattr(roles, role, name)
        how = f", velocity at {roles.dvl_layout.describe()}" if role == "dvl" and roles.dvl_layout else ""
        roles.notes.append(f"{role}: {name} (named on the command line{how})")

    for role in ("dvl", "heading", "images", "ground_truth", "navsat", "depth"):
        if getattr(roles, role) is not None:
            continue
        cands = [t for t in topics if role in _fits(t)[0]]
        if not cands:
            continue
        if role == "dvl":
            _choose_dvl(cands, roles)
            continue
        cands.sort(key=lambda t: (_rank(role, t.msgtype), -t.count, t.name))
        best = cands[0]
        setattr(roles, role, best.name)
        if len(cands) > 1:
            roles.notes.append(
                f"{role}: chose {best.name} ({best.msgtype}, {best.count} msgs) among "
                f"{', '.join(t.name for t in cands)}: most specific type, then most messages, "
                "then name; name another with " + ROLE_FLAGS[role])
        else:
            roles.notes.append(f"{role}: chose {best.name} ({best.msgtype}, {best.count} msgs), the "
                               "only candidate")
    dvl_topic = by_name[roles.dvl] if roles.dvl is not None else None
    if dvl_topic is not None:
        if roles.dvl_layout is None and dvl_topic.msgtype not in (T.DVL, T.TWIST_COV, T.TWIST, T.ODOM):
            roles.dvl_layout = T.dvl_layout(dvl_topic.msgtype, dvl_topic.typesdict)
        _warn_fused_dvl(dvl_topic, roles)

    if roles.altitude is None:
        carries = dvl_topic is not None and (dvl_topic.msgtype == T.DVL if roles.dvl_layout is None
                                             else roles.dvl_layout.altitude is not None)
        if carries and dvl_topic is not None:
            roles.altitude = dvl_topic.name
            ranges = [t.name for t in topics if "altitude" in _fits(t)[0]]
            roles.notes.append(f"altitude: from the DVL ({dvl_topic.name})"
                               + (f" rather than {', '.join(ranges)}; name one with --altitude" if ranges else ""))
        else:
            cands = sorted((t for t in topics if "altitude" in _fits(t)[0]),
                           key=lambda t: (-t.count, t.name))
            if cands:
                roles.altitude = cands[0].name
                if len(cands) > 1:
                    roles.notes.append(f"altitude: chose {cands[0].name} among "
                                       f"{', '.join(t.name for t in cands)} (most messages, "
                                       "then name); name another with --altitude")
    _camera_topics(topics, roles)
    return roles


def _camera_topics(topics: list[TopicInfo], roles: Roles) -> None:
    """The CameraInfo in the image topic's namespace, and the static transforms topic."""
    if roles.images is not None:
        ns = camera_namespace(roles.images)
        infos = [t for t in topics if t.msgtype == T.CAMERA_INFO and t.count > 0
                 and info_namespace(t.name) == ns]
        if infos:
            roles.camera_info = max(infos, key=lambda t: (t.count, t.name)).name
            roles.notes.append(f"camera_info: {roles.camera_info} (same namespace {ns} as the images)")
    tfs = [t for t in topics if t.msgtype == T.TF_MESSAGE and t.name.endswith("tf_static") and t.count > 0]
    if tfs:
        roles.tf_static = min(tfs, key=lambda t: (len(t.name), t.name)).name


def roles_for(topics: list[TopicInfo], selection: TopicSelection) -> Roles:
    """`detect_roles` with the topics named in `selection`."""
    return detect_roles(topics, **selection.named(), dvl_field=selection.dvl_field)


def set_topic_roles(topics: list[TopicInfo], roles: Roles) -> None:
    """Fill `TopicInfo.role` ('dvl+altitude', ...) from the chosen roles."""
    for t in topics:
        rs = [r for r in (*ROLE_FIELDS, "camera_info", "tf_static") if getattr(roles, r) == t.name]
        t.role = "+".join(rs) or None


def missing_roles(roles: Roles, images: bool = True) -> list[str]:
    """The roles an analysis needs (dvl, heading, and images unless `images` is False) that
    have no topic."""
    need = ("dvl", "heading", "images") if images else ("dvl", "heading")
    return [r for r in need if getattr(roles, r) is None]


#: What to do about a missing role, for messages.
MISSING_HINT = {"dvl": "--dvl TOPIC (or --dvl TOPIC:FIELD.PATH for a vector inside any type)",
                "heading": "--heading TOPIC", "images": "--images TOPIC, or analyse the navigation "
                "alone with --node-period S (a node every S seconds)"}


def require_roles(roles: Roles, topics: list[TopicInfo], images: bool = True,
                  damage: list[str] | None = None) -> None:
    """MissingDataError (exit 4) listing the log's topics when a needed role has none, or when
    the image topic holds no message; the first of `damage` (the reader's warnings) is named
    too: a damaged log loses topics."""
    missing = missing_roles(roles, images)
    why = f" (the log is damaged: {damage[0]})" if damage else ""
    if missing:
        raise MissingDataError(
            f"log has no {' / '.join(missing)} topic{why}; topics: {listing(topics)}; "
            "name them with " + "; ".join(MISSING_HINT[m] for m in missing) + " if present")
    count = {t.name: t.count for t in topics}
    if images and roles.images is not None and count.get(roles.images) == 0:
        # A camera driver that was started but never published: as good as no camera.
        raise MissingDataError(
            f"image topic {roles.images} holds no image (0 messages){why}; topics: {listing(topics)}; "
            "name another with " + MISSING_HINT["images"])
