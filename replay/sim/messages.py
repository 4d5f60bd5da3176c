"""ROS messages of a synthetic mission (rosbags message objects), in log-time order.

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
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .mission import MissionPlan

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
JANUS_DEG = 30.0   # DVL beam angle from vertical


@dataclass(order=True)
class Event:
    t_ns: int
    rank: int            # tie-break: a fixed topic order
    index: int
    kind: str = field(compare=False)


def iter_events(plan: MissionPlan) -> Iterator[Event]:
    """All messages of the mission in log-time order (kind, index into the plan's arrays)."""
    def stream(rank: int, kind: str, t: np.ndarray) -> Iterator[Event]:
        for i, v in enumerate(plan.to_ns(t).tolist()):
            yield Event(v, rank, i, kind)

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

    def build(self, ev: Event, jpeg: bytes | None = None) -> Any:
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
