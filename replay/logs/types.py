"""Message-type registry: which ROS types can serve which topic role, by name or by structure.

Type names are normalised to the ROS 2 form `pkg/msg/Name` (ROS 1 `pkg/Name` is accepted).
Field structure comes from the message definitions stored in the log, parsed by rosbags'
msg parser (`get_types_from_msg`); no hand-written parsing. A type not in the tables below
fits the DVL role by structure (`replay.logs.dvl_layout`).

Which topic wins a role when several fit is `replay.logs.roles`' job.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype

from .dvl_layout import DvlLayout, find_layout

# ---- the types we know, in order of preference per role (most specific first) ----
DVL = "marine_acoustic_msgs/msg/Dvl"
A50 = "waterlinked_a50_ros_driver/msg/DVL"
WL_DVL = "dvl_msgs/msg/DVL"               # Water Linked DVL (A50 / A125), ROS 2 driver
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
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
# Geodetic positions: a GNSS fix, or a declared origin (datum) of the local frame.
NAVSAT = "sensor_msgs/msg/NavSatFix"
GEOPOINT = "geographic_msgs/msg/GeoPoint"
GEOPOINT_STAMPED = "geographic_msgs/msg/GeoPointStamped"
GEOPOSE_STAMPED = "geographic_msgs/msg/GeoPoseStamped"
#: The types of a declared origin, as opposed to a fix (`replay.geo.anchor`).
ORIGIN_TYPES = (GEOPOSE_STAMPED, GEOPOINT_STAMPED, GEOPOINT)
#: The DVL message types read natively (their validity, covariance and altitude conventions).
DVL_TYPES = (DVL, WL_DVL, A50)

ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "dvl": (DVL, WL_DVL, A50, TWIST_COV, TWIST, ODOM),
    "heading": (IMU, QUAT, POSE, ODOM, POSE_COV, FLOAT64),
    "images": (COMPRESSED, IMAGE),
    "altitude": (RANGE,),
    "ground_truth": (POSE, ODOM, POSE_COV),
    "navsat": (NAVSAT, *ORIGIN_TYPES),
    "depth": (FLOAT64,),
}
ROLES = ("dvl", "heading", "images", "altitude", "ground_truth", "navsat", "depth")

# A std_msgs/Float64 is anything (depth, temperature...): it is a heading candidate by type only
# when its topic name says so; otherwise it must be named with --heading.
HEADING_NAME_HINTS = ("heading", "hdg", "compass", "yaw")
GROUND_TRUTH_HINTS = ("ground_truth", "groundtruth", "ground-truth")
# Likewise a vehicle depth (metres, positive down) is a std_msgs/Float64 whose name says depth.
DEPTH_NAME_HINTS = ("depth",)

# ---- definitions of the marine types, for logs that do not store them (old ROS 2 bags) ----
# marine_acoustic_msgs/msg/Dvl verbatim (ROS 2; also what `simulate` stores in its logs),
# waterlinked_a50_ros_driver/DVL (ROS 1) with its comments removed, and the Water Linked ROS 2
# driver's dvl_msgs/msg/DVL (fields as found in a field log: `covariance` is an unbounded
# float64 sequence, 9 values row-major when filled).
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
WL_DVL_MSG = """\
std_msgs/Header header
float64 time
geometry_msgs/Vector3 velocity
float64 fom
float64[] covariance
float64 altitude
DVLBeam[] beams
bool velocity_valid
int64 status
string form
"""
WL_BEAM_MSG = A50_BEAM_MSG     # the ROS 2 driver kept the ROS 1 beam definition
WL_BEAM = "dvl_msgs/msg/DVLBeam"


def marine_types() -> dict[str, Any]:
    """rosbags Typesdict of the marine DVL types (marine_acoustic_msgs Dvl, Water Linked A50
    ROS 1 and dvl_msgs ROS 2)."""
    typs: dict[str, Any] = {}
    typs.update(get_types_from_msg(MARINE_DVL_MSG, DVL))
    typs.update(get_types_from_msg(A50_BEAM_MSG, A50_BEAM))
    typs.update(get_types_from_msg(A50_DVL_MSG, A50))
    typs.update(get_types_from_msg(WL_BEAM_MSG, WL_BEAM))
    typs.update(get_types_from_msg(WL_DVL_MSG, WL_DVL))
    return typs


def typestore(ros_version: int = 2):
    """A rosbags typestore (ROS 2 Humble or ROS 1 Noetic) plus the marine DVL types (and
    tf2_msgs/TFMessage where the store lacks it).

    Used for types a log does not define, and by tests and `simulate` to write logs.
    """
    store = get_typestore(Stores.ROS2_HUMBLE if ros_version == 2 else Stores.ROS1_NOETIC)
    store.register(marine_types())
    if TF_MESSAGE not in store.types:    # rosbags' Noetic store lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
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


def dvl_layout(msgtype: str, typesdict: dict[str, Any] | None) -> DvlLayout | None:
    """Where a DVL message keeps its parts (`replay.logs.dvl_layout`): by structure, from the
    log's definitions, or from the built-in marine definitions for the native DVL types."""
    msgtype = normalize(msgtype)
    found = find_layout(msgtype, typesdict) if typesdict else None
    if found is None and msgtype in (WL_DVL, A50):
        found = find_layout(msgtype, marine_types())
    return found


def has_dvl_structure(msgtype: str, typesdict: dict[str, Any] | None) -> bool:
    """True when a type not in the tables is a DVL by structure (header + Vector3 velocity)."""
    return normalize(msgtype) not in ROLE_TYPES["dvl"] and dvl_layout(msgtype, typesdict) is not None


def is_ground_truth_name(topic: str) -> bool:
    low = topic.lower()
    return any(h in low for h in GROUND_TRUTH_HINTS)


def fits(topic: str, msgtype: str, typesdict: dict[str, Any] | None = None) -> tuple[str, ...]:
    """Roles a topic can take by automatic detection (type + the name hints above)."""
    msgtype = normalize(msgtype)
    gt = is_ground_truth_name(topic)
    out = []
    for role in ROLES:
        if msgtype not in ROLE_TYPES[role] and not (role == "dvl" and has_dvl_structure(msgtype, typesdict)):
            continue
        if role == "ground_truth" and not gt:
            continue
        if role in ("dvl", "heading") and gt:
            continue  # a ground-truth pose must not steer the dead reckoning
        if role == "heading" and msgtype == FLOAT64 and not any(
                h in topic.lower() for h in HEADING_NAME_HINTS):
            continue
        if role == "depth" and not any(h in topic.lower() for h in DEPTH_NAME_HINTS):
            continue
        out.append(role)
    return tuple(out)


def fits_when_named(topic: str, msgtype: str, typesdict: dict[str, Any] | None = None) -> tuple[str, ...]:
    """Roles a topic can take when the user names it (type or structure)."""
    msgtype = normalize(msgtype)
    out = [r for r in ROLES if msgtype in ROLE_TYPES[r]]
    if "dvl" not in out and has_dvl_structure(msgtype, typesdict):
        out.insert(0, "dvl")
    if "altitude" not in out and "dvl" in out:
        layout = dvl_layout(msgtype, typesdict)
        if msgtype == DVL or (layout is not None and layout.altitude is not None):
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
