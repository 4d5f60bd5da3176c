"""Synthetic survey missions: a ground-truth boustrophedon flown at constant speed, with DVL,
heading, altitude, rendered seabed images and a ground-truth pose topic, written as a ROS 2
MCAP, a ROS 1 bag or a ROS 2 bag (DESIGN.md §2, issue 3).

Frames: world ENU (x east, y north, yaw counter-clockwise from east), body FLU (x forward,
y left), per ROS REP 103/105. Units SI (m, s, rad) except where a field says degrees.

The mission is planned once from the seed (`plan_mission`, pure numpy) and then streamed to
any writer in log-time order, rendering each image only when it is written, so the same seed
yields identical samples in all formats and memory stays at one seabed raster + one image.

Topics (ROS 2 type names):
  /dvl/data                    marine_acoustic_msgs/msg/Dvl        bottom-track velocity, body frame
  /imu/data                    sensor_msgs/msg/Imu                 ENU yaw quaternion (+ yaw rate)
  /camera/image_raw/compressed sensor_msgs/msg/CompressedImage     JPEG mono8, one per node
  /ground_truth/pose           geometry_msgs/msg/PoseStamped       true pose at each image stamp
Header stamps equal the log time of every message.
"""
from __future__ import annotations

import heapq
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Literal, Sequence

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from crlb.survey import boustrophedon, boustrophedon_waypoints, sample_path

from .errors import OutputError, UsageError
from .logs.types import MARINE_DVL_MSG
from .outputs import _check_target, atomic_path
from .seabed import Seabed, metres_per_pixel, render_view

Format = Literal["mcap", "ros1", "ros2"]
FORMATS: tuple[str, ...] = ("mcap", "ros1", "ros2")

DVL_TYPE = "marine_acoustic_msgs/msg/Dvl"
IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"

TOPICS: dict[str, tuple[str, str]] = {   # kind -> (topic, ROS 2 type)
    "dvl": ("/dvl/data", DVL_TYPE),
    "imu": ("/imu/data", IMU_TYPE),
    "image": ("/camera/image_raw/compressed", IMAGE_TYPE),
    "truth": ("/ground_truth/pose", POSE_TYPE),
}
FRAME_IDS = {"dvl": "dvl_link", "imu": "imu_link", "image": "camera_link", "truth": "map"}

#: Absolute time of the mission's first sensor sample: 2026-01-01T00:00:00Z, fixed so that
#: the same seed gives byte-identical logs.
EPOCH_NS = 1_767_225_600 * 1_000_000_000
#: Sensors run this long before the first image and after the last one (s), so every node
#: has DVL and heading samples on both sides.
LEAD_S = 1.0
#: Seabed raster cap for simulate (cells, ~2.5 bytes each while building); beyond it the raster
#: gets coarser (softer images) rather than memory growing.
MAX_SEABED_CELLS = 80_000_000
JANUS_DEG = 30.0   # DVL beam angle from vertical


#: marine_acoustic_msgs/msg/Dvl.msg, verbatim (not in rosbags' typestores; stored in every log).
# The ROS 2 standard DVL definition, verbatim (stored in every log the simulator writes).
DVL_MSG = MARINE_DVL_MSG


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class MissionConfig:
    """Parameters of a synthetic mission (SI units unless the name says deg).

    nodes: image count; d: along-path image spacing (m, turn legs included); h: trackline
    spacing (m); line_length: trackline length L (m); speed: ground speed (m/s);
    scene_depth: altitude (m); fov_deg: horizontal FOV across the image width (deg);
    image_size: (width, height) px; featureless: ENU rectangles (x0, y0, x1, y1) m;
    current: water current (east, north) m/s; heading_wander_deg: amplitude of the slow
    yaw wander around the crab-corrected course; sigma_v: DVL noise per axis (m/s);
    sigma_h_deg: heading noise (deg); dvl_rate / heading_rate (Hz); altitude_sigma (m);
    jpeg_quality 1..100; seed: one seed for path noise, seabed and image noise.
    """

    nodes: int = 200
    d: float = 0.3
    h: float = 0.8
    line_length: float = 10.0
    speed: float = 0.2
    scene_depth: float = 1.5
    fov_deg: float = 40.0
    image_size: tuple[int, int] = (640, 480)
    featureless: tuple[tuple[float, float, float, float], ...] = ()
    current: tuple[float, float] = (0.02, 0.01)
    heading_wander_deg: float = 2.0
    sigma_v: float = 0.012
    sigma_h_deg: float = 1.0
    dvl_rate: float = 5.0
    heading_rate: float = 10.0
    altitude_sigma: float = 0.005
    jpeg_quality: int = 80
    seed: int = 0

    def validate(self) -> None:
        """Raise UsageError naming the command-line option of the first bad value."""
        def bad(option: str, value: object, need: str) -> UsageError:
            return UsageError(f"{option} {value!r}: {need}")

        if int(self.nodes) != self.nodes or self.nodes < 2:
            raise bad("--nodes", self.nodes, "need an integer of at least 2")
        for option, value in (("--d", self.d), ("--h", self.h), ("--line-length", self.line_length),
                              ("--speed", self.speed), ("--scene-depth", self.scene_depth),
                              ("--dvl-rate", self.dvl_rate), ("--heading-rate", self.heading_rate)):
            if not (math.isfinite(value) and value > 0):
                raise bad(option, value, "need a positive number")
        for option, value in (("--sigma-v", self.sigma_v), ("--sigma-h", self.sigma_h_deg),
                              ("--heading-wander", self.heading_wander_deg),
                              ("--altitude-sigma", self.altitude_sigma)):
            if not (math.isfinite(value) and value >= 0):
                raise bad(option, value, "need a number >= 0")
        if not 0 < self.fov_deg < 180:
            raise bad("--fov", self.fov_deg, "need degrees in (0, 180)")
        w, h = self.image_size
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise bad("--image-size", f"{w}x{h}", "need WxH with each side in 16..8192 px")
        if not 1 <= self.jpeg_quality <= 100:
            raise bad("--jpeg-quality", self.jpeg_quality, "need an integer in 1..100")
        if self.seed < 0:
            raise bad("--seed", self.seed, "need an integer >= 0")
        for r in self.featureless:
            if not (len(r) == 4 and all(map(math.isfinite, r)) and r[2] > r[0] and r[3] > r[1]):
                raise bad("--featureless", ",".join(map(str, r)), "need X0,Y0,X1,Y1 with X0 < X1 and Y0 < Y1 (m)")
        cx, cy = self.current
        if not (math.isfinite(cx) and math.isfinite(cy)) or math.hypot(cx, cy) >= 0.5 * self.speed:
            raise bad("--current", f"{cx},{cy}", f"need a current below half the speed ({0.5 * self.speed:g} m/s)")
        if self.speed / self.dvl_rate > self.d:
            raise bad("--dvl-rate", self.dvl_rate, "need at least one DVL sample per image interval (rate >= speed / d)")

    @property
    def fov(self) -> float:
        """Field of view, rad."""
        return math.radians(self.fov_deg)

    @property
    def c_thresh(self) -> float:
        """Footprint width C_thresh = 2 z tan(fov/2), m."""
        return 2.0 * self.scene_depth * math.tan(self.fov / 2.0)


# ---------------------------------------------------------------------------- planning
@dataclass
class MissionPlan:
    """Every sample of a mission except the image pixels. Times t are seconds from the first
    image (negative before it); `t_ns` are absolute log times (ns)."""

    config: MissionConfig
    nodes: np.ndarray          # (n, 3) planned node states [x, y, theta] (crlb.survey.boustrophedon)
    img_t: np.ndarray          # (n,) s
    img_pose: np.ndarray       # (n, 3) true [x, y, yaw] at the image times
    dvl_t: np.ndarray          # (k,) s
    dvl_velocity: np.ndarray   # (k, 3) measured body-frame (FLU) ground velocity, m/s
    dvl_true: np.ndarray       # (k, 3) true body-frame velocity, m/s
    dvl_altitude: np.ndarray   # (k,) measured altitude, m
    imu_t: np.ndarray          # (j,) s
    imu_yaw: np.ndarray        # (j,) measured ENU yaw, rad in (-pi, pi]
    imu_yaw_true: np.ndarray   # (j,) true yaw, rad (unwrapped)
    imu_yaw_rate: np.ndarray   # (j,) measured yaw rate, rad/s
    t_first: float = 0.0       # s, time of the first sensor sample (log start)

    def to_ns(self, t: np.ndarray) -> np.ndarray:
        """Absolute log time (int64 ns) of mission times t (s)."""
        return EPOCH_NS + np.rint((np.asarray(t, float) - self.t_first) * 1e9).astype(np.int64)

    @property
    def duration(self) -> float:
        return float(max(self.dvl_t[-1], self.imu_t[-1]) - self.t_first)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


def _line_count(cfg: MissionConfig) -> int:
    # As crlb.survey.boustrophedon, plus one so the sensors' tail after the last image stays on a
    # turn-consistent path.
    return int(math.floor((cfg.nodes - 1) * cfg.d / (cfg.line_length + cfg.h))) + 2


def plan_mission(cfg: MissionConfig) -> MissionPlan:
    """Plan the ground truth and draw every sensor sample (deterministic in cfg.seed).

    The vehicle moves along the boustrophedon polyline at constant ground speed (so the images
    sit exactly on crlb.survey.boustrophedon's nodes). Its yaw is the course that holds that
    ground track against the current (crab angle), turned smoothly through the corners
    (Gaussian-smoothed course, sigma 0.5 s), plus a slow wander. The DVL measures the true
    ground velocity rotated into the body frame plus white noise.
    """
    cfg.validate()
    rng = np.random.default_rng(cfg.seed)
    dt_img = cfg.d / cfg.speed
    nodes = boustrophedon(cfg.d, cfg.h, cfg.nodes, line_length=cfg.line_length)
    wp = boustrophedon_waypoints(cfg.h, cfg.line_length, _line_count(cfg))
    t_end = (cfg.nodes - 1) * dt_img

    def ground_state(t: np.ndarray) -> np.ndarray:
        """[x, y, course] on the path at times t (s); arc length s = speed * t."""
        t = np.asarray(t, float)
        if t.size == 0:
            return np.zeros((0, 3))
        # sample_path needs evenly spaced arc lengths: sample each time separately in one call
        # by building the states on the exact arc lengths.
        s = cfg.speed * t
        order = np.argsort(s)
        out = np.empty((len(s), 3))
        out[order] = _states_at(wp, s[order])
        return out

    # Fine yaw model on a 50 Hz grid covering all sensors.
    fine_dt = 0.02
    t_fine = np.arange(-LEAD_S - 1.0, t_end + LEAD_S + 1.0 + fine_dt, fine_dt)
    course = ground_state(t_fine)[:, 2]
    vg = cfg.speed * np.column_stack([np.cos(course), np.sin(course)])
    sig = 0.5 / fine_dt
    vg_s = gaussian_filter1d(vg, sig, axis=0, mode="nearest")
    vw = vg_s - np.asarray(cfg.current, float)   # water-relative velocity the vehicle must hold
    yaw_fine = np.unwrap(np.arctan2(vw[:, 1], vw[:, 0]))
    n_wander = 3
    periods = rng.uniform(15.0, 90.0, n_wander)
    phases = rng.uniform(0.0, 2 * np.pi, n_wander)
    amps = rng.dirichlet(np.ones(n_wander)) * math.radians(cfg.heading_wander_deg)
    for a, p, ph in zip(amps, periods, phases):
        yaw_fine = yaw_fine + a * np.sin(2 * np.pi * t_fine / p + ph)

    def yaw_at(t: np.ndarray) -> np.ndarray:
        return np.interp(t, t_fine, yaw_fine)

    def yaw_rate_at(t: np.ndarray) -> np.ndarray:
        return np.interp(t, t_fine, np.gradient(yaw_fine, fine_dt))

    # Images: exactly at the planned nodes.
    img_t = np.arange(cfg.nodes) * dt_img
    img_pose = np.column_stack([nodes[:, :2], yaw_at(img_t)])

    # DVL (phase offset so stamps do not tie with images) and heading.
    dvl_t = np.arange(-LEAD_S + 0.013, t_end + LEAD_S, 1.0 / cfg.dvl_rate)
    st = ground_state(dvl_t)
    vgx, vgy = cfg.speed * np.cos(st[:, 2]), cfg.speed * np.sin(st[:, 2])
    yaw_d = yaw_at(dvl_t)
    c, s = np.cos(yaw_d), np.sin(yaw_d)
    dvl_true = np.column_stack([c * vgx + s * vgy, -s * vgx + c * vgy, np.zeros_like(vgx)])
    dvl_velocity = dvl_true + rng.normal(0.0, cfg.sigma_v, dvl_true.shape)
    dvl_altitude = cfg.scene_depth + rng.normal(0.0, cfg.altitude_sigma, len(dvl_t))

    imu_t = np.arange(-LEAD_S + 0.037, t_end + LEAD_S, 1.0 / cfg.heading_rate)
    imu_yaw_true = yaw_at(imu_t)
    imu_yaw = _wrap(imu_yaw_true + rng.normal(0.0, math.radians(cfg.sigma_h_deg), len(imu_t)))
    imu_yaw_rate = yaw_rate_at(imu_t) + rng.normal(0.0, 0.002, len(imu_t))

    t_first = float(min(dvl_t[0], imu_t[0], img_t[0]))
    return MissionPlan(cfg, nodes, img_t, img_pose, dvl_t, dvl_velocity, dvl_true, dvl_altitude,
                       imu_t, imu_yaw, imu_yaw_true, imu_yaw_rate, t_first)


def _states_at(wp: np.ndarray, s_sorted: np.ndarray) -> np.ndarray:
    """States at sorted arc lengths along the polyline (extended beyond both ends), via
    crlb.survey.sample_path on each run of equal spacing (one call per sensor stream)."""
    if len(s_sorted) == 1:
        return sample_path(wp, 1.0, 1, offset=float(s_sorted[0]))
    ds = np.diff(s_sorted)
    if np.allclose(ds, ds[0], rtol=1e-9, atol=1e-12) and ds[0] > 0:
        return sample_path(wp, float(ds[0]), len(s_sorted), offset=float(s_sorted[0]))
    return np.vstack([sample_path(wp, 1.0, 1, offset=float(v)) for v in s_sorted])


def make_seabed(plan: MissionPlan) -> Seabed:
    """The mission's seabed: covers every image footprint with a margin; same seed as the plan."""
    cfg = plan.config
    w, h = cfg.image_size
    c = cfg.c_thresh
    pad = 0.5 * math.hypot(c, c * h / w) + 0.3
    x0, y0 = plan.img_pose[:, :2].min(axis=0) - pad
    x1, y1 = plan.img_pose[:, :2].max(axis=0) + pad
    mpp = metres_per_pixel(cfg.scene_depth, cfg.fov, w)
    res = max(0.004, mpp, math.sqrt((x1 - x0) * (y1 - y0) / MAX_SEABED_CELLS))
    # Round so the raster is independent of float noise in the bounds.
    res = float(f"{res:.6g}")
    return Seabed(seed=cfg.seed, bounds=(float(x0), float(y0), float(x1), float(y1)),
                  featureless=cfg.featureless, resolution_m=res)


def render_image(plan: MissionPlan, seabed: Seabed, i: int) -> np.ndarray:
    """Image i (uint8 grey), with sensor noise seeded by (seed, i): identical in every format."""
    cfg = plan.config
    x, y, yaw = plan.img_pose[i]
    rng = np.random.default_rng([cfg.seed, 7, i])
    return render_view(seabed, x, y, yaw, cfg.scene_depth, cfg.fov, cfg.image_size[0], cfg.image_size[1],
                       noise_sigma=1.5, rng=rng)


def encode_jpeg(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 grey image
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


# ---------------------------------------------------------------------------- messages
def dvl_msg_text() -> str:
    """marine_acoustic_msgs/msg/Dvl definition (verbatim copy of the upstream Dvl.msg)."""
    return DVL_MSG


def make_typestore(ros_version: int) -> Any:
    """rosbags typestore (ROS 2 Humble or ROS 1 Noetic) with the DVL type registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE if ros_version == 2 else Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(dvl_msg_text(), DVL_TYPE))
    return ts


@dataclass(order=True)
class _Event:
    t_ns: int
    rank: int            # tie-break: a fixed topic order
    index: int
    kind: str = field(compare=False)


def iter_events(plan: MissionPlan) -> Iterator[_Event]:
    """All messages of the mission in log-time order (kind, index into the plan's arrays)."""
    def stream(rank: int, kind: str, t: np.ndarray) -> Iterator[_Event]:
        for i, v in enumerate(plan.to_ns(t).tolist()):
            yield _Event(v, rank, i, kind)

    return heapq.merge(*(stream(rank, kind, t) for rank, (kind, t) in enumerate(
        (("dvl", plan.dvl_t), ("imu", plan.imu_t), ("truth", plan.img_t), ("image", plan.img_t)))))


class MessageFactory:
    """Builds rosbags message objects for one typestore (ROS 1 headers carry `seq`)."""

    def __init__(self, typestore: Any, plan: MissionPlan) -> None:
        self.ts = typestore
        self.plan = plan
        T = typestore.types
        self.Header = T["std_msgs/msg/Header"]
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Vector3 = T["geometry_msgs/msg/Vector3"]
        self.Quaternion = T["geometry_msgs/msg/Quaternion"]
        self.Point = T["geometry_msgs/msg/Point"]
        self.Pose = T["geometry_msgs/msg/Pose"]
        self.with_seq = "seq" in self.Header.__dataclass_fields__
        self.seq = {k: 0 for k in TOPICS}
        a = math.radians(JANUS_DEG)
        az = np.radians([45.0, 135.0, 225.0, 315.0])
        self.beams = np.column_stack([np.sin(a) * np.cos(az), np.sin(a) * np.sin(az), np.full(4, np.cos(a))])

    def header(self, kind: str, t_ns: int) -> Any:
        stamp = self.Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.with_seq:
            h = self.Header(seq=self.seq[kind], stamp=stamp, frame_id=FRAME_IDS[kind])
        else:
            h = self.Header(stamp=stamp, frame_id=FRAME_IDS[kind])
        self.seq[kind] += 1
        return h

    def quat(self, yaw: float) -> Any:
        return self.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))

    def build(self, ev: _Event, jpeg: bytes | None = None) -> Any:
        p, cfg, i = self.plan, self.plan.config, ev.index
        T = self.ts.types
        hdr = self.header(ev.kind, ev.t_ns)
        if ev.kind == "dvl":
            v = p.dvl_velocity[i]
            alt = float(p.dvl_altitude[i])
            var = cfg.sigma_v ** 2
            rng_m = alt / self.beams[0, 2]
            return T[DVL_TYPE](
                header=hdr, velocity_mode=1, dvl_type=0,
                velocity=self.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                velocity_covar=np.diag([var, var, var]).ravel().astype(np.float64),
                altitude=alt, course_gnd=float(math.atan2(v[1], v[0])),
                speed_gnd=float(math.hypot(v[0], v[1])), num_good_beams=4, sound_speed=np.float32(1500.0),
                beam_ranges_valid=True, beam_velocities_valid=True,
                beam_unit_vec=[self.Vector3(x=float(b[0]), y=float(b[1]), z=float(b[2])) for b in self.beams],
                range=np.full(4, rng_m, np.float64), range_covar=np.full(4, 0.01 ** 2, np.float32),
                beam_quality=np.ones(4, np.float32), beam_velocity=(self.beams @ v).astype(np.float32),
                beam_velocity_covar=np.full(4, var, np.float32))
        if ev.kind == "imu":
            var_h = math.radians(cfg.sigma_h_deg) ** 2
            no_data = np.zeros(9, np.float64)
            no_data[0] = -1.0   # REP 145: -1 in element 0 = this field is not provided
            return T[IMU_TYPE](
                header=hdr, orientation=self.quat(float(p.imu_yaw[i])),
                orientation_covariance=np.diag([var_h, var_h, var_h]).ravel().astype(np.float64),
                angular_velocity=self.Vector3(x=0.0, y=0.0, z=float(p.imu_yaw_rate[i])),
                angular_velocity_covariance=np.diag([0.002 ** 2] * 3).ravel().astype(np.float64),
                linear_acceleration=self.Vector3(x=0.0, y=0.0, z=0.0),
                linear_acceleration_covariance=no_data)
        if ev.kind == "truth":
            x, y, yaw = p.img_pose[i]
            return T[POSE_TYPE](header=hdr, pose=self.Pose(
                position=self.Point(x=float(x), y=float(y), z=-float(cfg.scene_depth)),
                orientation=self.quat(float(yaw))))
        if ev.kind == "image":
            assert jpeg is not None
            return T[IMAGE_TYPE](header=hdr, format="jpeg", data=np.frombuffer(jpeg, np.uint8).copy())
        raise ValueError(ev.kind)  # pragma: no cover


# ---------------------------------------------------------------------------- writers
class _McapSink:
    """ROS 2 MCAP: CDR messages, ros2msg schemas generated by rosbags (all nested types)."""

    ros_version = 2

    def __init__(self, path: Path, ts: Any) -> None:
        from mcap.writer import Writer

        self.ts = ts
        self.f = open(path, "wb")
        self.w = Writer(self.f)
        self.w.start(profile="ros2", library="survey-replay simulate")
        self.channels: dict[str, int] = {}
        for kind, (topic, msgtype) in TOPICS.items():
            text, _ = ts.generate_msgdef(msgtype, ros_version=2)
            sid = self.w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
            self.channels[kind] = self.w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        self.seq: dict[str, int] = {k: 0 for k in TOPICS}

    def write(self, kind: str, t_ns: int, msg: Any) -> None:
        data = self.ts.serialize_cdr(msg, TOPICS[kind][1])
        self.w.add_message(self.channels[kind], log_time=t_ns, data=bytes(data), publish_time=t_ns,
                           sequence=self.seq[kind])
        self.seq[kind] += 1

    def close(self) -> None:
        self.w.finish()
        self.f.close()


class _Ros2Sink:
    ros_version = 2

    def __init__(self, path: Path, ts: Any) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.ts = ts
        # Metadata version 8: the oldest that rosbags writes (older ROS 2 tools are stricter).
        self.w = Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3)
        self.w.open()
        self.conns = {kind: self.w.add_connection(topic, msgtype, typestore=ts)
                      for kind, (topic, msgtype) in TOPICS.items()}

    def write(self, kind: str, t_ns: int, msg: Any) -> None:
        self.w.write(self.conns[kind], t_ns, self.ts.serialize_cdr(msg, TOPICS[kind][1]))

    def close(self) -> None:
        self.w.close()


class _Ros1Sink:
    ros_version = 1

    def __init__(self, path: Path, ts: Any) -> None:
        from rosbags.rosbag1 import Writer

        self.ts = ts
        self.w = Writer(path)
        self.w.open()
        self.conns = {kind: self.w.add_connection(topic, msgtype, typestore=ts, callerid="/survey_replay_simulate")
                      for kind, (topic, msgtype) in TOPICS.items()}

    def write(self, kind: str, t_ns: int, msg: Any) -> None:
        self.w.write(self.conns[kind], t_ns, self.ts.serialize_ros1(msg, TOPICS[kind][1]))

    def close(self) -> None:
        self.w.close()


_SINKS = {"mcap": _McapSink, "ros1": _Ros1Sink, "ros2": _Ros2Sink}


def infer_format(out: Path, fmt: str | None) -> str:
    """The output format: explicit, else from OUT (.mcap, .bag, otherwise a ROS 2 bag directory)."""
    suffix = out.suffix.lower()
    if fmt is None:
        return "mcap" if suffix == ".mcap" else "ros1" if suffix == ".bag" else "ros2"
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}: need one of {', '.join(FORMATS)}")
    if fmt == "ros1" and suffix != ".bag":
        raise UsageError(f"--format ros1 writes a ROS 1 bag: name OUT with a .bag suffix (got {out})")
    if fmt == "ros2" and suffix in (".bag", ".mcap"):
        raise UsageError(f"--format ros2 writes a bag directory: OUT {out} should not end in {suffix}")
    if fmt == "mcap" and suffix == ".bag":
        raise UsageError(f"--format mcap: OUT {out} ends in .bag; name it .mcap")
    return fmt


@dataclass
class SimulateSummary:
    path: Path
    format: str
    counts: dict[str, int]
    duration_s: float
    bytes: int
    seabed_resolution_m: float


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _prepare_target(out: Path, fmt: str, force: bool) -> None:
    _check_target(out)
    if out.exists() or out.is_symlink():
        if not force:
            raise OutputError(f"{out} exists; choose another OUT or pass --force to replace it")
        if out.is_dir() and not (out / "metadata.yaml").exists():
            raise OutputError(f"{out} is a directory that is not a ROS 2 bag; refusing to replace it even with --force")
        if out.is_dir() and fmt != "ros2":
            raise OutputError(f"{out} is a bag directory; --force replaces it only with --format ros2")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"cannot write {out}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {out}: directory {parent} is not writable")


def write_mission(cfg: MissionConfig, out: str | os.PathLike, fmt: str | None = None, force: bool = False,
                  progress: bool = False,
                  on_progress: Callable[[int, int], None] | None = None) -> SimulateSummary:
    """Plan, render and write a mission to `out` atomically (temp file / directory, then rename).

    Raises UsageError (bad config or format/name mismatch) and OutputError (exists without
    `force`, unwritable). `progress` shows a rich progress bar on stderr.
    """
    out = Path(out)
    fmt = infer_format(out, fmt)
    cfg.validate()
    _prepare_target(out, fmt, force)
    plan = plan_mission(cfg)
    seabed = make_seabed(plan)
    ts = make_typestore(1 if fmt == "ros1" else 2)
    counts = {k: 0 for k in TOPICS}

    def write_to(path: Path) -> None:
        sink = _SINKS[fmt](path, ts)
        factory = MessageFactory(ts, plan)
        total = len(plan.dvl_t) + len(plan.imu_t) + 2 * len(plan.img_t)
        bar, task = None, None
        if progress:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            bar = Progress(TextColumn(f"simulate {out.name}"), BarColumn(), MofNCompleteColumn(),
                           TimeRemainingColumn(), console=Console(stderr=True), transient=True)
            bar.start()
            task = bar.add_task("messages", total=total)
        try:
            for n, ev in enumerate(iter_events(plan)):
                jpeg = None
                if ev.kind == "image":
                    jpeg = encode_jpeg(render_image(plan, seabed, ev.index), cfg.jpeg_quality)
                sink.write(ev.kind, ev.t_ns, factory.build(ev, jpeg))
                counts[ev.kind] += 1
                if bar is not None and (n % 50 == 0 or ev.kind == "image"):
                    bar.update(task, completed=n + 1)
                if on_progress is not None:
                    on_progress(n + 1, total)
        finally:
            if bar is not None:
                bar.stop()
            sink.close()

    try:
        if fmt == "mcap":
            with atomic_path(out) as tmp:
                write_to(tmp)
                _chmod_default(tmp)
        else:
            _write_via_temp_dir(out, write_to)
    except OSError as exc:
        raise OutputError(f"cannot write {out}: {exc.strerror or exc}") from None
    return SimulateSummary(out, fmt, counts, plan.duration, _size(out), seabed.resolution_m)


def _chmod_default(path: Path) -> None:
    """mkstemp files are 0600; give the log the permissions of a normally created file."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def _write_via_temp_dir(out: Path, write_to: Callable[[Path], None]) -> None:
    """Bags: write `<tmpdir>/<name>` beside `out` (the writers want a fresh path and the ROS 2
    bag names its files after its directory), then rename it onto `out`."""
    parent = out.parent if str(out.parent) else Path(".")
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=parent))
    try:
        staged = tmpdir / out.name
        write_to(staged)
        if out.is_dir() and not out.is_symlink():
            old = tmpdir / (out.name + ".old")
            os.rename(out, old)      # keep the old bag until the new one is in place
            os.rename(staged, out)
        else:
            os.replace(staged, out)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
