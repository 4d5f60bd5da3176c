"""Decoded ROS message -> sample values (SI units, ENU world / FLU body).

Works on the objects of every decoder used here (mcap-ros2 dynamic classes, genpy classes from
mcap-ros1, rosbags dataclasses): fields are read by attribute only.

Frames (REP 103/105): world ENU, yaw counter-clockwise from east; body x forward, y left, z up.
With `frame="ned"` the message is taken as NED world / FRD body: yaw_enu = pi/2 - yaw_ned,
body velocity (x, y, z)_FRD -> (x, -y, -z)_FLU, world position (n, e) -> (x=e, y=n).
A compass heading (std_msgs/Float64: 0 = north, clockwise) is the same in both frames:
yaw_enu = pi/2 - heading.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from . import types as T
from .dvl_layout import DvlLayout, covariance3, layout_values

NAN3 = np.full((3, 3), np.nan)
FRD_TO_FLU = np.array([1.0, -1.0, -1.0])


def stamp_ns(msg: Any) -> int | None:
    """Header stamp in ns (ROS 2 sec/nanosec, ROS 1 secs/nsecs), None when absent or zero."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    st = header.stamp
    sec = getattr(st, "sec", None)
    if sec is None:
        sec, nsec = getattr(st, "secs", 0), getattr(st, "nsecs", 0)
    else:
        nsec = st.nanosec
    ns = int(sec) * 1_000_000_000 + int(nsec)
    return ns or None


#: A quaternion whose norm is further than this from 1 is not an orientation (a corrupted or
#: uninitialised message): its yaw is NaN. Drivers' rounding stays far inside it.
QUATERNION_NORM_TOLERANCE = 0.1


def quat_yaw(q: Any) -> float:
    """Yaw (rad) of a quaternion about its world z axis; NaN for a zero, non-finite or far from
    unit (QUATERNION_NORM_TOLERANCE) quaternion."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or abs(math.sqrt(n) - 1.0) > QUATERNION_NORM_TOLERANCE:
        return math.nan
    # atan2(2(wz + xy), 1 - 2(y^2 + z^2)) written so that it holds for unnormalised quaternions
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def world_yaw(yaw: float, frame: str) -> float:
    """World yaw in the log's frame -> ENU yaw (rad)."""
    return math.pi / 2 - yaw if frame == "ned" else yaw


# ---------------------------------------------------------------- DVL
def _vec(v: Any) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _cov6_linear(cov: Any) -> np.ndarray:
    c = np.asarray(cov, dtype=float).reshape(6, 6)[:3, :3]
    # Drivers that do not fill the covariance leave zeros: unknown, not "perfect".
    return NAN3 if not np.any(c) else c.copy()


def dvl_values(msg: Any, msgtype: str, layout: DvlLayout | None = None) -> tuple:
    """Return (velocity (3,) body, cov (3,3) or NaN, lock flag or None, altitude or NaN,
    good / locked beams or -1, mode_water).

    Types with their own conventions are read here: marine_acoustic_msgs Dvl (`velocity_covar`
    -1 when unknown, `beam_velocities_valid`, `num_good_beams`, water-track mode), the Twist
    types and Odometry (6x6 twist covariance, zeros when not filled). Every other DVL (the
    Water Linked types, a type recognised by structure, a `--dvl TOPIC:FIELD.PATH`) is read
    through its `layout` (`replay.logs.dvl_layout`). `lock` is the driver's validity flag (None
    when the type has none). Finiteness is checked by the caller. Units m/s, m^2/s^2, m.
    """
    alt = math.nan
    lock = None
    ngb = -1
    water = False
    cov = NAN3
    if layout is not None:
        v, cov, lock, alt, ngb = layout_values(msg, layout)
    elif msgtype == T.DVL:
        v = _vec(msg.velocity)
        cov = covariance3(msg.velocity_covar)   # -1 = unknown (the message's convention)
        alt = float(msg.altitude)
        lock = bool(msg.beam_velocities_valid)
        ngb = int(msg.num_good_beams)
        water = int(msg.velocity_mode) == 2
    elif msgtype == T.TWIST_COV:
        v = _vec(msg.twist.twist.linear)
        cov = _cov6_linear(msg.twist.covariance)
    elif msgtype == T.TWIST:
        v = _vec(msg.twist.linear)
    elif msgtype == T.ODOM:
        v = _vec(msg.twist.twist.linear)  # twist is in child_frame_id (body)
        cov = _cov6_linear(msg.twist.covariance)
    else:
        raise ValueError(f"{msgtype}: no layout for a DVL type read by structure")
    if not (math.isfinite(alt) and alt > 0):  # Water Linked sends -1 when invalid
        alt = math.nan
    return v, cov, lock, alt, ngb, water


# ---------------------------------------------------------------- heading
def heading_yaw(msg: Any, msgtype: str, frame: str, heading_units: str) -> float:
    """ENU yaw (rad) of a heading message; NaN when the message carries none."""
    if msgtype == T.FLOAT64:
        h = float(msg.data)
        if heading_units == "deg":
            h = math.radians(h)
        return math.pi / 2 - h  # compass: 0 = north, clockwise
    if msgtype == T.IMU:
        if float(msg.orientation_covariance[0]) == -1.0:  # REP 145: no orientation
            return math.nan
        q = msg.orientation
    elif msgtype == T.QUAT:
        q = msg.quaternion
    elif msgtype == T.POSE:
        q = msg.pose.orientation
    elif msgtype in (T.ODOM, T.POSE_COV):
        q = msg.pose.pose.orientation
    else:
        raise ValueError(f"{msgtype} is not a heading type")
    return world_yaw(quat_yaw(q), frame)


def heading_sigma(msg: Any, msgtype: str) -> float:
    """Yaw standard deviation (rad) from the message's covariance, NaN where it gives none.

    Imu: `orientation_covariance` row-major about x, y, z, so the yaw variance is element 8
    (element 0 = -1 means no orientation, REP 145). PoseWithCovarianceStamped and Odometry:
    the 6x6 `pose.covariance` over (x, y, z, rot x, rot y, rot z), yaw variance element 35.
    A variance that is zero (not filled), negative, non-finite or above pi^2 (a placeholder
    for 'unknown') gives NaN. The variance is the same in NED and ENU (the yaw only flips sign).
    """
    if msgtype == T.IMU:
        cov, k = msg.orientation_covariance, 8
    elif msgtype in (T.ODOM, T.POSE_COV):
        cov, k = msg.pose.covariance, 35
    else:
        return math.nan
    try:
        var = float(cov[k])
    except (IndexError, TypeError, ValueError):
        return math.nan
    return math.sqrt(var) if math.isfinite(var) and 0 < var <= math.pi ** 2 else math.nan


#: Heading types whose messages can carry a yaw covariance.
HEADING_COVARIANCE_TYPES = (T.IMU, T.ODOM, T.POSE_COV)


def pose_values(msg: Any, msgtype: str, frame: str) -> tuple[float, float, float]:
    """(x, y, yaw) ENU of a PoseStamped / Odometry / PoseWithCovarianceStamped."""
    pose = msg.pose if msgtype == T.POSE else msg.pose.pose
    x, y = float(pose.position.x), float(pose.position.y)
    if frame == "ned":
        x, y = y, x
    return x, y, world_yaw(quat_yaw(pose.orientation), frame)


def fix_values(msg: Any, msgtype: str) -> tuple[float, float, float, int]:
    """(latitude deg, longitude deg, height m, status) of a NavSatFix (status.status: -1 no
    fix) or of a geographic_msgs GeoPoint / GeoPointStamped / GeoPoseStamped (status 0: a
    declared position). Values that cannot be read are NaN."""
    if msgtype == T.NAVSAT:
        point, status = msg, int(getattr(getattr(msg, "status", None), "status", 0))
    elif msgtype == T.GEOPOSE_STAMPED:
        point, status = msg.pose.position, 0
    elif msgtype == T.GEOPOINT_STAMPED:
        point, status = msg.position, 0
    else:
        point, status = msg, 0
    try:
        return float(point.latitude), float(point.longitude), float(point.altitude), status
    except (AttributeError, TypeError, ValueError):
        return math.nan, math.nan, math.nan, status


def range_value(msg: Any) -> float:
    """Range (m) of a sensor_msgs/Range, NaN outside [min_range, max_range] or non-finite."""
    r = float(msg.range)
    lo, hi = float(msg.min_range), float(msg.max_range)
    if not math.isfinite(r) or r <= 0 or (hi > lo and not lo <= r <= hi):
        return math.nan
    return r


# ---------------------------------------------------------------- images
_BAYER = {
    # ROS names the top-left 2x2 block; OpenCV's *RGGB* names are the same pattern.
    "bayer_rggb": cv2.COLOR_BayerRGGB2GRAY,
    "bayer_bggr": cv2.COLOR_BayerBGGR2GRAY,
    "bayer_gbrg": cv2.COLOR_BayerGBRG2GRAY,
    "bayer_grbg": cv2.COLOR_BayerGRBG2GRAY,
}
_COLOR = {"rgb8": (3, cv2.COLOR_RGB2GRAY), "bgr8": (3, cv2.COLOR_BGR2GRAY),
          "rgba8": (4, cv2.COLOR_RGBA2GRAY), "bgra8": (4, cv2.COLOR_BGRA2GRAY),
          "8uc3": (3, cv2.COLOR_BGR2GRAY), "8uc4": (4, cv2.COLOR_BGRA2GRAY)}
_REDUCED = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
            4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


MAX_ASPECT_RATIO = 8.0     # wider than any machine-vision sensor (line-scan cameras are not survey cameras)


class ImageError(ValueError):
    """An image message that cannot be turned into pixels (reason in the message)."""


def _as_u8(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1)
    return np.frombuffer(data if isinstance(data, (bytes, bytearray, memoryview)) else bytes(data),
                         dtype=np.uint8)


def _reduce(img: np.ndarray, reduce: int) -> np.ndarray:
    if reduce <= 1:
        return img
    h, w = img.shape[:2]
    return cv2.resize(img, (max(1, w // reduce), max(1, h // reduce)), interpolation=cv2.INTER_AREA)


def raw_payload(msg: Any) -> tuple:
    """Fields of a sensor_msgs/Image needed to decode it (taken in the reading thread)."""
    return ("raw", str(msg.encoding), int(msg.height), int(msg.width), int(msg.step),
            bool(msg.is_bigendian), _as_u8(msg.data))


def compressed_payload(msg: Any) -> tuple:
    return ("compressed", str(msg.format), _as_u8(msg.data))


class Mono16Scaler:
    """16-bit -> 8-bit with one fixed shift per topic, set from the first image's bit depth.

    A per-image stretch would amplify sensor noise in featureless patches and make feature
    density incomparable between nodes, so the scale is fixed once (12-bit data in a 16-bit
    container then uses its full range too).
    """

    def __init__(self) -> None:
        self.shift: int | None = None

    def __call__(self, a: np.ndarray) -> np.ndarray:
        if self.shift is None:
            bits = max(8, int(a.max()).bit_length()) if a.size else 16
            self.shift = bits - 8
        return (a >> self.shift).clip(0, 255).astype(np.uint8)


def decode_image(payload: tuple, reduce: int = 1, scaler: Callable | None = None) -> np.ndarray:
    """Grayscale uint8 (H, W) from an image payload; ImageError with the reason when impossible.

    `reduce` (1, 2, 4, 8) shrinks the image by that factor at decode time (JPEG DCT scaling via
    OpenCV's IMREAD_REDUCED_*, area averaging otherwise). An image more than MAX_ASPECT_RATIO
    times wider than high (or higher than wide) is refused: no survey camera has that shape, and
    a corrupted JPEG header that claims it (8 x 60000 px) would make a footprint kilometres long.
    """
    img = _decode_pixels(payload, reduce, scaler)
    h, w = img.shape[:2]
    if max(h, w) > MAX_ASPECT_RATIO * max(min(h, w), 1):
        raise ImageError(f"decoded size {w}x{h} px is not a camera image (aspect ratio beyond "
                         f"{MAX_ASPECT_RATIO:g}:1; a corrupted header?)")
    return img


def _decode_pixels(payload: tuple, reduce: int, scaler: Callable | None) -> np.ndarray:
    if payload[0] == "compressed":
        _, fmt, data = payload
        if data.size == 0:
            raise ImageError("empty CompressedImage")
        img = cv2.imdecode(data, _REDUCED.get(reduce, cv2.IMREAD_GRAYSCALE))
        if img is None:
            raise ImageError(f"OpenCV cannot decode the '{fmt}' CompressedImage")
        if img.dtype != np.uint8:
            img = np.right_shift(img, 8).astype(np.uint8)
        if reduce not in _REDUCED:
            img = _reduce(img, reduce)
        return img
    _, enc, h, w, step, big, data = payload
    e = enc.lower()
    if e in ("mono8", "8uc1") or e.startswith("bayer_") and e.endswith("8"):
        bpp, ch = 1, 1
    elif e in ("mono16", "16uc1") or e.startswith("bayer_") and e.endswith("16"):
        bpp, ch = 2, 1
    elif e in _COLOR:
        bpp, ch = 1, _COLOR[e][0]
    else:
        raise ImageError(f"unsupported image encoding '{enc}'")
    row = w * bpp * ch
    if h <= 0 or w <= 0 or step < row or data.size < step * (h - 1) + row:
        raise ImageError(f"Image data of {data.size} bytes does not hold {h}x{w} '{enc}' "
                         f"with step {step}")
    if data.size < step * h:  # last row without its padding
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = data[: step * h].reshape(h, step)[:, :row]  # honour step / row padding
    if bpp == 2:
        a = rows.reshape(h, w * ch, 2)
        a16 = (a[..., 0].astype(np.uint16) << 8 | a[..., 1]) if big else \
            (a[..., 1].astype(np.uint16) << 8 | a[..., 0])
        img = (scaler or Mono16Scaler())(a16)
    else:
        img = np.ascontiguousarray(rows).reshape(h, w, ch) if ch > 1 else np.ascontiguousarray(rows)
    if e.startswith("bayer_"):
        code = _BAYER.get(e[:10])
        if code is None:
            raise ImageError(f"unsupported Bayer pattern '{enc}'")
        img = cv2.cvtColor(img, code)
    elif ch > 1:
        img = cv2.cvtColor(img, _COLOR[e][1])
    return _reduce(img, reduce)
