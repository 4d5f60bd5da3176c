"""Message-type registry: which ROS types can serve which topic role, by name or by structure.

Type names are normalised to the ROS 2 form `pkg/msg/Name` (ROS 1 `pkg/Name` is accepted).
Field structure comes from the message definitions stored in the log, parsed by rosbags'
msg parser (`get_types_from_msg`); no hand-written parsing.

Role rule (documented in `survey-replay info` notes): a topic fits a role by its type (the tables
below, most specific first). When several topics fit, the one with the most specific type wins,
then the one with the most messages, then the first name in alphabetical order.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype

# ---- the types we know, in order of preference per role (most specific first) ----
DVL = "marine_acoustic_msgs/msg/Dvl"
A50 = "waterlinked_a50_ros_driver/msg/DVL"
TWIST_COV = "geometry_msgs/msg/TwistWithCovarianceStamped"
TWIST = "geometry_msgs/msg/TwistStamped"
ODOM = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
QUAT = "geometry_msgs/msg/QuaternionStamped"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
FLOAT64 = "std_msgs/msg/Float64"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
RANGE = "sensor_msgs/msg/Range"

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "dvl": (DVL, A50, TWIST_COV, TWIST, ODOM),
    "heading": (IMU, QUAT, POSE, ODOM, POSE_COV, FLOAT64),
    "images": (COMPRESSED, IMAGE),
    "altitude": (RANGE,),
    "ground_truth": (POSE, ODOM, POSE_COV),
}
ROLES = ("dvl", "heading", "images", "altitude", "ground_truth")

# A std_msgs/Float64 is anything (depth, temperature...): it is a heading candidate by type only
# when its topic name says so; otherwise it must be named with --heading.
HEADING_NAME_HINTS = ("heading", "hdg", "compass", "yaw")
GROUND_TRUTH_HINTS = ("ground_truth", "groundtruth", "ground-truth")

# ---- definitions of the marine types, for logs that do not store them (old ROS 2 bags) ----
# marine_acoustic_msgs/msg/Dvl verbatim (ROS 2; also what `simulate` stores in its logs), and
# waterlinked_a50_ros_driver/DVL (ROS 1) with its comments removed.
MARINE_DVL_MSG = r"""# Message for single ground-track ping from a DVL.
#
# This message is modeled after WHOI's Dvl.msg from the ds_sensor_msgs
# repository, which was released under a BSD license.
# Modifications were made by UW-APL.

# ENUM: Velocity mode
uint8 DVL_MODE_BOTTOM=1
uint8 DVL_MODE_WATER=2

# ENUM: DVL Type; used in sound velocity corrections

# Standard (Janus) array with one piston transducer for each beam.
# If you have 4-5 individual disks on your DVL, use this one.
# Examples include Sonardyne Syrinx, Nortek DVLs, and RDI Workhorse
uint8 DVL_TYPE_PISTON=0

# Phased-array DVL.  If you have one giant disk with complicated stuff
# on it, probably this one.
# Examples include newer RDI DVLs such as pathfinder, pioneer, and tasman.
uint8 DVL_TYPE_PHASED_ARRAY=1

# The standard ROS header.
# Timestamp is neither transmit nor receive time -- it is the time that
# the velocity should be considered valid at.
# Frame convention:
# * z-axis in direction DVL is pointing
# * x-axis aligned with vehicle forward
std_msgs/Header header

# Velocity mode (see above)
uint8 velocity_mode

# Type of DVL array employed (see above).  Necessary when
# deciding how to apply sound velocity corrections
uint8 dvl_type

# Velocities [m/s]
geometry_msgs/Vector3 velocity

# row-major, xyz axes.  Set to "-1" if not known.
float64[9] velocity_covar

# Average altitude of all good beam returns.
# For 30-deg sensor, altitude = (sqrt(3) / 2) * sum(range) / num_good_beams
float64 altitude
# Calculated from xy velocities: course_gnd = atan2(velocity.y, velocity.x)
float64 course_gnd
# Calculated from xy velocities: speed_gnd = sqrt(velocity.x^2 + velocity.y^2)
float64 speed_gnd

uint8 num_good_beams

# Speed of sound (m/s) used by the DVL
float32 sound_speed

# Beam data
# Some DVLs/DVL configurations only report the derived velocities.
bool beam_ranges_valid
bool beam_velocities_valid

# Geometry of each of the 4 beams
geometry_msgs/Vector3[4] beam_unit_vec

# beam_unit_vec[i] * range[i] is the point where the beam hits the seafloor.
# For a 30-deg sensor, multiply by sqrt(3)/2 to get altitude.
float64[4] range
float32[4] range_covar

# Beam quality flag.
# The meaning of this flag is DVL-specific (at least for now).
float32[4] beam_quality

# Raw velocities for each beam [m/s].
# Will be beam 1,2,3,4 velocity in beam coordinates
float32[4] beam_velocity
# Covariance, as always, should be -1 if unknown
float32[4] beam_velocity_covar
"""
A50_DVL_MSG = """\
std_msgs/Header header
float64 time
geometry_msgs/Vector3 velocity
float64 fom
float64 altitude
waterlinked_a50_ros_driver/DVLBeam[] beams
bool velocity_valid
int64 status
string form
"""
A50_BEAM_MSG = """\
int64 id
float64 velocity
float64 distance
float64 rssi
float64 nsd
bool valid
"""
A50_BEAM = "waterlinked_a50_ros_driver/msg/DVLBeam"


def marine_types() -> dict[str, Any]:
    """rosbags Typesdict of the marine DVL types (marine_acoustic_msgs Dvl, Water Linked A50)."""
    typs: dict[str, Any] = {}
    typs.update(get_types_from_msg(MARINE_DVL_MSG, DVL))
    typs.update(get_types_from_msg(A50_BEAM_MSG, A50_BEAM))
    typs.update(get_types_from_msg(A50_DVL_MSG, A50))
    return typs


def typestore(ros_version: int = 2):
    """A rosbags typestore (ROS 2 Humble or ROS 1 Noetic) plus the marine DVL types.

    Used for types a log does not define, and by tests and `simulate` to write logs.
    """
    store = get_typestore(Stores.ROS2_HUMBLE if ros_version == 2 else Stores.ROS1_NOETIC)
    store.register(marine_types())
    return store


def normalize(msgtype: str) -> str:
    """`pkg/Name` or `pkg/msg/Name` -> `pkg/msg/Name`."""
    try:
        return normalize_msgtype(msgtype)
    except Exception:  # odd names are kept as they are
        return msgtype


def parse_definition(msgtype: str, text: str) -> dict[str, Any]:
    """Typesdict (type -> (constants, fields)) of a stored definition (ROS 1 or ROS 2 .msg text,
    nested types after `====` / `MSG:` separators). Empty when it cannot be parsed."""
    try:
        return dict(get_types_from_msg(text, normalize(msgtype)))
    except Exception:
        return {}


def _field(typesdict: dict[str, Any], msgtype: str, name: str):
    entry = typesdict.get(msgtype)
    if not entry:
        return None
    for fname, desc in entry[1]:
        if fname == name:
            return desc
    return None


def _is_name(desc, *targets: str) -> bool:
    # rosbags field descriptor: (Nodetype.NAME, 'pkg/msg/Type') for nested messages
    return bool(desc) and getattr(desc[0], "name", "") == "NAME" and normalize(desc[1]) in targets


def has_dvl_structure(msgtype: str, typesdict: dict[str, Any]) -> bool:
    """True when the type has a std_msgs Header `header` and a geometry_msgs/Vector3 `velocity`."""
    return (_is_name(_field(typesdict, msgtype, "header"), "std_msgs/msg/Header")
            and _is_name(_field(typesdict, msgtype, "velocity"), "geometry_msgs/msg/Vector3"))


def field_names(msgtype: str, typesdict: dict[str, Any]) -> tuple[str, ...]:
    entry = typesdict.get(msgtype)
    return tuple(f for f, _ in entry[1]) if entry else ()


def is_ground_truth_name(topic: str) -> bool:
    low = topic.lower()
    return any(h in low for h in GROUND_TRUTH_HINTS)


def fits(topic: str, msgtype: str, typesdict: dict[str, Any] | None = None) -> tuple[str, ...]:
    """Roles a topic can take by automatic detection (type + the name hints above)."""
    msgtype = normalize(msgtype)
    gt = is_ground_truth_name(topic)
    out = []
    for role in ROLES:
        if msgtype not in ROLE_TYPES[role]:
            continue
        if role == "ground_truth" and not gt:
            continue
        if role in ("dvl", "heading") and gt:
            continue  # a ground-truth pose must not steer the dead reckoning
        if role == "heading" and msgtype == FLOAT64 and not any(
                h in topic.lower() for h in HEADING_NAME_HINTS):
            continue
        out.append(role)
    return tuple(out)


def fits_when_named(topic: str, msgtype: str, typesdict: dict[str, Any] | None = None) -> tuple[str, ...]:
    """Roles a topic can take when the user names it (type or structure)."""
    msgtype = normalize(msgtype)
    out = [r for r in ROLES if msgtype in ROLE_TYPES[r]]
    if "dvl" not in out and typesdict and has_dvl_structure(msgtype, typesdict):
        out.insert(0, "dvl")
    if "altitude" not in out and (msgtype in (DVL, A50) or (
            typesdict and "altitude" in field_names(msgtype, typesdict) and "dvl" in out)):
        out.append("altitude")
    return tuple(out)


def dependencies(typesdict: dict[str, Any], names: Iterable[str]) -> dict[str, Any]:
    """The entries of `typesdict` for `names` and every type they nest (for registering)."""
    out: dict[str, Any] = {}
    todo = [normalize(n) for n in names]
    while todo:
        name = todo.pop()
        if name in out or name not in typesdict:
            continue
        out[name] = typesdict[name]
        for _, desc in typesdict[name][1]:
            stack = [desc]
            while stack:
                d = stack.pop()
                kind = getattr(d[0], "name", "")
                if kind == "NAME":
                    todo.append(normalize(d[1]))
                elif kind in ("ARRAY", "SEQUENCE"):
                    stack.append(d[1][0])
    return out
