"""ROS messages of a synthetic mission (rosbags message objects), in log-time order.

Topics (ROS 2 type names):
  /dvl/data                    marine_acoustic_msgs/msg/Dvl        bottom-track velocity, body frame
  /imu/data                    sensor_msgs/msg/Imu                 ENU yaw quaternion (+ yaw rate)
  /camera/image_raw/compressed sensor_msgs/msg/CompressedImage     JPEG mono8, one per node
  /ground_truth/pose           geometry_msgs/msg/PoseStamped       true pose at each image stamp
and when asked (MissionConfig.camera_info / tf_static):
  /camera/camera_info          sensor_msgs/msg/CameraInfo          pinhole K of the FOV, one per image
  /tf_static                   tf2_msgs/msg/TFMessage              base_link -> camera_link (the mount
                                                                   yaw) -> camera_optical_frame
Header stamps equal the log time of every message. With /tf_static the images are stamped in
the optical frame `camera_optical_frame` (REP 103: z out of the lens, x along image +u).
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .mission import MissionConfig, MissionPlan

DVL_TYPE = "marine_acoustic_msgs/msg/Dvl"
IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
NAVSAT_TYPE = "sensor_msgs/msg/NavSatFix"
DEPTH_TYPE = "std_msgs/msg/Float64"

TOPICS: dict[str, tuple[str, str]] = {   # kind -> (topic, ROS 2 type)
    "dvl": ("/dvl/data", DVL_TYPE),
    "imu": ("/imu/data", IMU_TYPE),
    "image": ("/camera/image_raw/compressed", IMAGE_TYPE),
    "truth": ("/ground_truth/pose", POSE_TYPE),
}
OPTIONAL_TOPICS: dict[str, tuple[str, str]] = {
    "camera_info": ("/camera/camera_info", CAMERA_INFO_TYPE),
    "tf_static": ("/tf_static", TF_TYPE),
    "navsat": ("/gps/fix", NAVSAT_TYPE),
    "depth": ("/depth", DEPTH_TYPE),
}
FRAME_IDS = {"dvl": "dvl_link", "imu": "imu_link", "image": "camera_link", "truth": "map",
             "camera_info": "camera_link", "tf_static": "base_link", "navsat": "gps_link", "depth": "base_link"}
OPTICAL_FRAME = "camera_optical_frame"
#: Where the camera sits on the vehicle (base_link -> camera_link translation, m).
CAMERA_LEVER_M = (0.25, 0.0, -0.15)
JANUS_DEG = 30.0   # DVL beam angle from vertical


def topics_for(plan: MissionPlan) -> dict[str, tuple[str, str]]:
    """The topics a mission writes: TOPICS, plus CameraInfo and /tf_static when asked."""
    cfg = plan.config
    out = dict(TOPICS)
    if cfg.camera_info:
        out["camera_info"] = OPTIONAL_TOPICS["camera_info"]
    if cfg.tf_static:
        out["tf_static"] = OPTIONAL_TOPICS["tf_static"]
    if cfg.origin is not None:
        out["navsat"] = OPTIONAL_TOPICS["navsat"]
    if cfg.vehicle_depth is not None:
        out["depth"] = OPTIONAL_TOPICS["depth"]
    return out


def pinhole_k(cfg: MissionConfig) -> tuple[float, float, float, float]:
    """(f_x, f_y, c_x, c_y) px of the simulated camera: the FOV across the width,
    f = W / (2 tan(FOV / 2)), square pixels, principal point at the image centre."""
    w, h = cfg.image_size
    f = w / (2.0 * math.tan(cfg.fov / 2.0))
    return f, f, (w - 1) / 2.0, (h - 1) / 2.0


@dataclass(order=True)
class Event:
    t_ns: int
    rank: int            # tie-break: a fixed topic order
    index: int
    kind: str = field(compare=False)


def iter_events(plan: MissionPlan) -> Iterator[Event]:
    """All messages of the mission in log-time order (kind, index into the plan's arrays)."""
    dropped = np.zeros(len(plan.img_t), dtype=bool)
    for first, last in plan.config.drop_images:
        dropped[int(first):int(last) + 1] = True

    def stream(rank: int, kind: str, t: np.ndarray) -> Iterator[Event]:
        for i, v in enumerate(plan.to_ns(t).tolist()):
            if kind in ("image", "camera_info") and dropped[i]:
                continue            # a lost image: the other sensors go on
            yield Event(v, rank, i, kind)

    streams = [("dvl", plan.dvl_t), ("imu", plan.imu_t), ("truth", plan.img_t), ("image", plan.img_t)]
    if plan.config.camera_info:
        streams.append(("camera_info", plan.img_t))
    if plan.config.tf_static:
        streams.append(("tf_static", np.array([plan.t_first])))
    if plan.config.origin is not None:
        streams.append(("navsat", plan.fix_t))
    if plan.config.vehicle_depth is not None:
        streams.append(("depth", plan.dvl_t))
    return heapq.merge(*(stream(rank, kind, t) for rank, (kind, t) in enumerate(streams)))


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
        self.seq = {k: 0 for k in (*TOPICS, *OPTIONAL_TOPICS)}
        self.frames = dict(FRAME_IDS)
        if plan.config.tf_static:
            self.frames["image"] = self.frames["camera_info"] = OPTICAL_FRAME
        a = math.radians(JANUS_DEG)
        az = np.radians([45.0, 135.0, 225.0, 315.0])
        self.beams = np.column_stack([np.sin(a) * np.cos(az), np.sin(a) * np.sin(az), np.full(4, np.cos(a))])

    def header(self, kind: str, t_ns: int) -> Any:
        stamp = self.Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.with_seq:
            h = self.Header(seq=self.seq[kind], stamp=stamp, frame_id=self.frames[kind])
        else:
            h = self.Header(stamp=stamp, frame_id=self.frames[kind])
        self.seq[kind] += 1
        return h

    def quat(self, yaw: float) -> Any:
        return self.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))

    def build(self, ev: Event, jpeg: bytes | None = None) -> Any:
        p, cfg, i = self.plan, self.plan.config, ev.index
        T = self.ts.types
        hdr = self.header(ev.kind, ev.t_ns)
        if ev.kind == "dvl":
            v = p.dvl_velocity[i]
            alt = float(p.dvl_altitude[i])
            var = cfg.sigma_v ** 2
            rng_m = alt / self.beams[0, 2]
            ok = p.dvl_valid is None or bool(p.dvl_valid[i])
            return T[DVL_TYPE](
                header=hdr, velocity_mode=1, dvl_type=0,
                velocity=self.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                velocity_covar=np.diag([var, var, var]).ravel().astype(np.float64),
                altitude=alt, course_gnd=float(math.atan2(v[1], v[0])),
                speed_gnd=float(math.hypot(v[0], v[1])), num_good_beams=4 if ok else 2,
                sound_speed=np.float32(1500.0), beam_ranges_valid=True, beam_velocities_valid=ok,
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
        if ev.kind == "camera_info":
            return self.camera_info(hdr)
        if ev.kind == "tf_static":
            return self.tf_static(ev.t_ns)
        if ev.kind == "navsat":
            return self.navsat(hdr, i)
        if ev.kind == "depth":
            assert cfg.vehicle_depth is not None       # depth events only with a vehicle depth
            return T["std_msgs/msg/Float64"](data=float(cfg.vehicle_depth))
        raise ValueError(ev.kind)  # pragma: no cover

    def camera_info(self, hdr: Any) -> Any:
        """sensor_msgs/CameraInfo of the simulated pinhole camera (no distortion)."""
        cfg = self.plan.config
        w, h = cfg.image_size
        fx, fy, cx, cy = pinhole_k(cfg)
        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], np.float64)
        r = np.eye(3).ravel()
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], np.float64)
        roi = self.ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                 do_rectify=False)
        names = ("D", "K", "R", "P") if self.with_seq else ("d", "k", "r", "p")   # ROS 1 / ROS 2 names
        arrays = dict(zip(names, (np.zeros(5, np.float64), k, r, p)))
        return self.ts.types[CAMERA_INFO_TYPE](header=hdr, height=h, width=w, distortion_model="plumb_bob",
                                               binning_x=0, binning_y=0, roi=roi, **arrays)

    def tf_static(self, t_ns: int) -> Any:
        """The camera mount as two static transforms: base_link -> camera_link (the lever arm and
        the mount yaw about z) -> camera_optical_frame (rotated pi about x: x along image +u,
        y along +v, z down out of the lens, REP 103)."""
        T = self.ts.types
        tr = lambda x, y, z: self.Vector3(x=float(x), y=float(y), z=float(z))

        def stamped(parent: str, child: str, xyz: tuple, q: Any) -> Any:
            return T["geometry_msgs/msg/TransformStamped"](
                header=self.header_for(parent, t_ns), child_frame_id=child,
                transform=T["geometry_msgs/msg/Transform"](translation=tr(*xyz), rotation=q))

        flip = self.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)
        return T[TF_TYPE](transforms=[
            stamped("base_link", "camera_link", CAMERA_LEVER_M, self.quat(self.plan.config.camera_yaw)),
            stamped("camera_link", OPTICAL_FRAME, (0.0, 0.0, 0.0), flip)])

    def navsat(self, hdr: Any, i: int) -> Any:
        """sensor_msgs/NavSatFix i: the vehicle's position (WGS 84, pymap3d from the world's
        origin) with a fix, or NaN with status -1 (no fix) as drivers report under water."""
        from ..geo import GeoOrigin, enu_to_geodetic

        T = self.ts.types
        origin = self.plan.config.origin
        assert origin is not None                       # navsat events only with an origin
        x, y = self.plan.fix_xy[i]
        fixed = bool(np.isfinite(x))
        lat = lon = alt = math.nan
        if fixed:
            la, lo, _ = enu_to_geodetic(GeoOrigin(*origin), x, y, 0.0)
            lat, lon, alt = float(la), float(lo), 0.0
        status = T["sensor_msgs/msg/NavSatStatus"](status=0 if fixed else -1, service=1)
        cov = np.diag([2.5 ** 2, 2.5 ** 2, 5.0 ** 2]).ravel() if fixed else np.zeros(9)
        return T[NAVSAT_TYPE](header=hdr, status=status, latitude=lat, longitude=lon, altitude=alt,
                              position_covariance=cov.astype(np.float64),
                              position_covariance_type=2 if fixed else 0)

    def header_for(self, frame_id: str, t_ns: int) -> Any:
        stamp = self.Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
        if self.with_seq:
            return self.Header(seq=0, stamp=stamp, frame_id=frame_id)
        return self.Header(stamp=stamp, frame_id=frame_id)
