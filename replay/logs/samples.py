"""Typed sensor streams read from a survey log: the contract between readers,
navigation, vision and the main job.

Times are seconds since the log start (float64); `t0_ns` keeps the absolute
start. Frames are converted to ROS REP 103/105 at read time: world ENU,
yaw counter-clockwise from east, body x forward / y left (FLU). A NED log is
converted when the reader is told `frame="ned"`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .camera_meta import Intrinsics, StaticTransform
from .dvl_layout import DvlLayout


def log_time_ns(t0_ns: int, t_s: np.ndarray | float) -> np.ndarray:
    """Absolute log time (int64 ns since the Unix epoch) of times t_s in seconds since t0_ns."""
    return (t0_ns + np.round(np.asarray(t_s, dtype=float) * 1e9)).astype(np.int64)


@dataclass
class DvlSeries:
    """DVL bottom-track velocities in the body frame (FLU), m/s.

    t: (k,) s; velocity: (k, 3) m/s; cov: (k, 3, 3) m^2/s^2, NaN where the driver
    gave none; valid: (k,) bool (bottom lock and finite values); altitude: (k,) m,
    NaN where unknown.
    """

    t: np.ndarray
    velocity: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    altitude: np.ndarray


@dataclass
class HeadingSeries:
    """Vehicle yaw in ENU (rad, CCW from east), unwrapped or not. t: (k,) s.

    sigma: (k,) yaw standard deviation of each sample, rad, from the message's covariance
    (Imu orientation_covariance, PoseWithCovariance), NaN where the message gives none;
    None when the type carries no covariance at all.
    """

    t: np.ndarray
    yaw: np.ndarray
    sigma: np.ndarray | None = None


@dataclass
class AltitudeSeries:
    """Altitude above the seabed (m) from a Range topic or the DVL. t: (k,) s."""

    t: np.ndarray
    altitude: np.ndarray


@dataclass
class PoseSeries:
    """A ground-truth or reference pose topic: ENU x, y (m) and yaw (rad)."""

    t: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray


@dataclass(frozen=True)
class DepthSeries:
    """The vehicle's depth below the surface (m, positive down) from the depth role's topic;
    t (k,) s. Non-finite samples are dropped."""

    topic: str
    t: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class FixSeries:
    """Geodetic positions of the navsat role's topic: t (k,) s, lat / lon (k,) degrees WGS 84
    (NaN where the message had none), height (k,) m above the ellipsoid, status (k,) int (the
    NavSatFix status, -1 = no fix; 0 for a declared origin), and kind: "navsat" (fixes of the
    vehicle) or "origin_topic" (a declared origin of the local frame, geographic_msgs)."""

    topic: str
    kind: str
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    height: np.ndarray
    status: np.ndarray


@dataclass
class TopicInfo:
    """One topic of a log: name, ROS type (pkg/msg/Name), message count, rate (Hz)."""

    name: str
    msgtype: str
    count: int
    rate_hz: float | None
    role: str | None = None
    # Roles the type fits by automatic detection, and when named on the command line (by
    # structure, e.g. a custom DVL type with header + geometry_msgs/Vector3 velocity).
    fits: tuple[str, ...] = ()
    named_fits: tuple[str, ...] = ()
    # The parsed definitions of the type and its nested types (rosbags form), when known.
    typesdict: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)


@dataclass
class Roles:
    """Topic chosen for each role (None when absent), and why (for the report).

    dvl_layout: where the DVL topic's messages keep velocity, validity, covariance, beams and
    altitude, for types read by structure or through a field path (None: a type read by its
    own conventions, `replay.logs.convert.dvl_values`). camera_info / tf_static: the
    sensor_msgs/CameraInfo beside the image topic (same namespace) and the static transforms
    topic, when the log has them. notes: why each topic was chosen; warnings: choices the
    analysis should not trust silently (a fused estimate as DVL).
    """

    dvl: str | None = None
    heading: str | None = None
    images: str | None = None
    altitude: str | None = None
    ground_truth: str | None = None
    notes: list[str] = field(default_factory=list)
    navsat: str | None = None
    depth: str | None = None
    dvl_layout: DvlLayout | None = None
    camera_info: str | None = None
    tf_static: str | None = None
    warnings: list[str] = field(default_factory=list)


@dataclass
class SurveyLog:
    """Everything the analysis needs from a log, except the image pixels.

    Images are handed to an `image_sink(index, t, image)` callback while the
    log streams (grayscale uint8 (H, W), or None if undecodable), so no
    image is kept in memory. `image_t` holds the stamp of every image message.
    """

    path: str
    format: str                     # "mcap", "ros1", "ros2"
    t0_ns: int
    duration_s: float
    roles: Roles
    frame: str                      # "enu" or "ned" (as given; data here is ENU)
    dvl: DvlSeries
    heading: HeadingSeries
    image_t: np.ndarray
    image_ok: np.ndarray            # (n_images,) bool: decoded
    altitude: AltitudeSeries | None = None
    ground_truth: PoseSeries | None = None
    topics: list[TopicInfo] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # (H, W) of the images passed to image_sink (after `image_reduce`), None if none decoded
    image_shape: tuple[int, int] | None = None
    image_reduce: int = 1           # images were shrunk by this factor at decode time
    images_decoded: bool = False    # False: no image_sink, image_ok is True for every image
    stats: dict[str, int] = field(default_factory=dict)  # counters behind the warnings
    # What the log says about the camera: the first message of each CameraInfo topic, every
    # static transform, the frame_id of the first image.
    camera_infos: tuple[Intrinsics, ...] = ()
    static_transforms: tuple[StaticTransform, ...] = ()
    image_frame_id: str | None = None
    navsat: FixSeries | None = None    # the navsat role's fixes, when the log has the role
    depth: DepthSeries | None = None   # the depth role's samples, when the log has the role

    def to_ns(self, t_s: np.ndarray) -> np.ndarray:
        """(k,) int64 absolute log times (ns since the Unix epoch) of times t_s (s since t0_ns)."""
        return log_time_ns(self.t0_ns, t_s)


@dataclass
class LogInfo:
    """Summary of a log (`survey-replay info`), read from its index/summary where possible."""

    format: str                     # "mcap", "ros1", "ros2"
    path: str
    t0_ns: int                      # first message (log time), ns since the Unix epoch
    duration_s: float
    size_bytes: int
    topics: list[TopicInfo]
    roles: Roles
    end_ns: int = 0
    message_count: int = 0
    storage: str | None = None      # ROS 2 bags: "sqlite3" or "mcap"
    warnings: list[str] = field(default_factory=list)
