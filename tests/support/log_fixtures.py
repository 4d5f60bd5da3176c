"""Helpers (no tests): write small logs directly with the libraries, in all formats.

A log is a list of (topic, msgtype, [(log_time_ns, fields dict), ...]). Messages are built as
rosbags dataclasses from (partial) dicts, missing fields filled with zeros, then written with:
  * "mcap"     : mcap_ros2.writer.Writer (dict messages, ROS 2 CDR)
  * "mcap-ros1": mcap.writer.Writer, ROS 1 serialisation by rosbags (mcap_ros1's writer needs
                 genpy classes), schema encoding ros1msg; read back by mcap_ros1's decoder
  * "ros1"     : rosbags.rosbag1.Writer
  * "ros2" / "ros2-mcap": rosbags.rosbag2.Writer (sqlite3 / mcap storage)
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import get_types_from_msg
from scipy.spatial.transform import Rotation

from replay.logs import types as T

T0 = 1_700_000_000_000_000_000  # ns, 2023-11-14

_DTYPES = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8,
           "uint16": np.uint16, "int16": np.int16, "uint32": np.uint32, "int32": np.int32,
           "uint64": np.uint64, "int64": np.int64, "bool": np.bool_, "byte": np.uint8,
           "char": np.uint8}

CUSTOM_DVL = "my_dvl_pkg/msg/Velocity"
CUSTOM_DVL_MSG = """\
std_msgs/Header header
geometry_msgs/Vector3 velocity
bool valid
float64 altitude
"""


# A team-written DVL message whose velocity is nested one level down (`velocity.mean`), as seen
# in a real pool-test MCAP (package `msgs`): msgs/DVLData and the types it nests, fields only.
TEAM_DVL = "msgs/msg/DVLData"
TEAM_DVL_MSGS = {
    "msgs/msg/DVLTarget": "uint8 type\nfloat32 range_mean\n",
    "msgs/msg/DVLVelocity": "uint8 reference\ngeometry_msgs/Vector3 mean\nfloat32[] covariance\n",
    "msgs/msg/DVLBeam": "uint8 id\nDVLVelocity velocity\nfloat32 range_mean\nbool locked\n",
    TEAM_DVL: "std_msgs/Header header\nuint8 type\nDVLTarget target\nDVLVelocity velocity\nDVLBeam[] beams\n",
}
# A vendor ensemble that keeps its bottom-track velocity under its own names (no `velocity`
# field at the top): found only with --dvl TOPIC:bottom_track.velocity.
VENDOR_DVL = "vendor_msgs/msg/Ensemble"
VENDOR_DVL_MSGS = {
    "vendor_msgs/msg/BottomTrack": "geometry_msgs/Vector3 velocity\nbool valid\nfloat64[9] velocity_covariance\n",
    VENDOR_DVL: "std_msgs/Header header\nuint32 ensemble\nBottomTrack bottom_track\nfloat64 altitude\n",
}


# geographic_msgs (a declared origin of the local frame), fields only: not in rosbags' stores.
GEO_MSGS = {
    "geographic_msgs/msg/GeoPoint": "float64 latitude\nfloat64 longitude\nfloat64 altitude\n",
    "geographic_msgs/msg/GeoPointStamped": "std_msgs/Header header\ngeographic_msgs/GeoPoint position\n",
    "geographic_msgs/msg/GeoPose": "geographic_msgs/GeoPoint position\ngeometry_msgs/Quaternion orientation\n",
    "geographic_msgs/msg/GeoPoseStamped": "std_msgs/Header header\ngeographic_msgs/GeoPose pose\n",
}


def store(ros_version: int = 2, custom: bool = True):
    s = T.typestore(ros_version)
    if custom:
        s.register(get_types_from_msg(CUSTOM_DVL_MSG, CUSTOM_DVL))
        for defs in (TEAM_DVL_MSGS, VENDOR_DVL_MSGS, GEO_MSGS):
            for name, text in defs.items():
                s.register(get_types_from_msg(text, name))
    return s


def _default(desc):
    kind = desc[0].name
    if kind == "BASE":
        t = desc[1][0]
        return "" if t == "string" else (False if t == "bool" else 0)
    return None


def build(st, msgtype: str, values: dict | None):
    """rosbags message object of `msgtype` from a partial dict."""
    values = values or {}
    cls = st.types[msgtype]
    kwargs = {}
    for name, desc in st.fielddefs[msgtype][1]:
        kind = desc[0].name
        v = values.get(name)
        if kind == "NAME":
            kwargs[name] = v if (v is not None and not isinstance(v, dict)) else \
                build(st, desc[1], v)
        elif kind == "BASE":
            kwargs[name] = _default(desc) if v is None else v
        else:  # ARRAY / SEQUENCE
            inner, n = desc[1]
            if inner[0].name == "NAME":
                items = v if v is not None else [{}] * (n if kind == "ARRAY" else 0)
                kwargs[name] = [build(st, inner[1], x) for x in items]
            else:
                dt = _DTYPES.get(inner[1][0])
                if dt is None:  # string arrays
                    kwargs[name] = list(v or [""] * (n if kind == "ARRAY" else 0))
                else:
                    if v is None:
                        v = np.zeros(n if kind == "ARRAY" else 0, dt)
                    elif isinstance(v, (bytes, bytearray)):
                        v = np.frombuffer(bytes(v), np.uint8)
                    kwargs[name] = np.asarray(v, dtype=dt)
    return cls(**kwargs)


def header(t_ns: int, frame_id: str = "base_link") -> dict:
    return {"stamp": {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000},
            "frame_id": frame_id}


def to_dict(obj):
    """rosbags object -> plain dict for mcap_ros2's writer (lists, bytes for uint8 arrays)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.name.startswith("__")}
    if isinstance(obj, np.ndarray):
        return obj.tobytes() if obj.dtype == np.uint8 else obj.tolist()
    if isinstance(obj, list):
        return [to_dict(x) for x in obj]
    return obj


def write_log(path: Path, fmt: str, log: list, custom: bool = True,
              chunk_size: int = 4096) -> Path:
    """Write `log` as `fmt` at `path` (file or bag directory); return the path."""
    path = Path(path)
    ros1 = fmt in ("ros1", "mcap-ros1")
    st = store(1 if ros1 else 2, custom)
    msgs = []  # (t, topic, msgtype, obj)
    for topic, msgtype, items in log:
        for t, values in items:
            msgs.append((t, topic, msgtype, build(st, msgtype, values)))
    msgs.sort(key=lambda m: m[0])
    if fmt == "mcap":
        from mcap_ros2.writer import Writer as Ros2McapWriter
        with open(path, "wb") as f:
            w = Ros2McapWriter(f, chunk_size=chunk_size)
            schemas = {}
            for _, msgtype, _ in log:
                if msgtype not in schemas:
                    schemas[msgtype] = w.register_msgdef(msgtype, st.generate_msgdef(
                        msgtype, ros_version=2)[0])
            for t, topic, msgtype, obj in msgs:
                w.write_message(topic, schemas[msgtype], to_dict(obj), log_time=t, publish_time=t)
            w.finish()
    elif fmt == "mcap-ros1":
        from mcap.writer import Writer as McapWriter
        with open(path, "wb") as f:
            raw = McapWriter(f, chunk_size=chunk_size)
            raw.start(profile="ros1", library="test")
            chans = {}
            for topic, msgtype, _ in log:
                text = st.generate_msgdef(msgtype, ros_version=1)[0]
                sid = raw.register_schema(name=msgtype.replace("/msg/", "/"), encoding="ros1msg",
                                          data=text.encode())
                chans[topic] = raw.register_channel(topic=topic, message_encoding="ros1",
                                                    schema_id=sid)
            for t, topic, msgtype, obj in msgs:
                raw.add_message(chans[topic], log_time=t, publish_time=t,
                                data=bytes(st.serialize_ros1(obj, msgtype)))
            raw.finish()
    elif fmt == "ros1":
        from rosbags.rosbag1 import Writer as Bag1Writer
        with Bag1Writer(path) as bag1:
            conns = {topic: bag1.add_connection(topic, msgtype, typestore=st)
                     for topic, msgtype, _ in log}
            for t, topic, msgtype, obj in msgs:
                bag1.write(conns[topic], t, st.serialize_ros1(obj, msgtype))
    elif fmt in ("ros2", "ros2-mcap"):
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Bag2Writer
        plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
        with Bag2Writer(path, version=9, storage_plugin=plugin) as bag2:
            conns = {topic: bag2.add_connection(topic, msgtype, typestore=st)
                     for topic, msgtype, _ in log}
            for t, topic, msgtype, obj in msgs:
                bag2.write(conns[topic], t, st.serialize_cdr(obj, msgtype))
    else:
        raise ValueError(fmt)
    return path


def quat_z(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": float(np.sin(yaw / 2)), "w": float(np.cos(yaw / 2))}


def basic_log(n_img: int = 4, dvl_type: str = T.DVL, heading_type: str = T.IMU,
              image_format: str = "png", dt_img: float = 1.0) -> list:
    """A small mission: DVL 5 Hz, heading 10 Hz, images 1 Hz (PNG of a gradient)."""
    import cv2
    dur = n_img * dt_img
    dvl: list[tuple[int, dict[str, Any]]] = []
    head: list[tuple[int, dict[str, Any]]] = []
    img: list[tuple[int, dict[str, Any]]] = []
    for i in range(int(dur * 5)):
        t = T0 + int(i * 0.2e9)
        v = {"x": 0.5 + 0.01 * i, "y": 0.1, "z": -0.02}
        if dvl_type == T.DVL:
            dvl.append((t, {"header": header(t), "velocity": v, "velocity_covar": [-1.0] * 9,
                            "altitude": 2.0 + 0.01 * i, "num_good_beams": 4,
                            "beam_velocities_valid": True, "velocity_mode": 1}))
        elif dvl_type == T.A50:
            dvl.append((t, {"header": header(t), "velocity": v, "altitude": 2.0 + 0.01 * i,
                            "velocity_valid": True, "fom": 0.002}))
        elif dvl_type == T.TWIST_COV:
            dvl.append((t, {"header": header(t), "twist": {"twist": {"linear": v},
                                                           "covariance": [0.0] * 36}}))
        elif dvl_type == CUSTOM_DVL:
            dvl.append((t, {"header": header(t), "velocity": v, "valid": True,
                            "altitude": 2.0 + 0.01 * i}))
        elif dvl_type == T.WL_DVL:
            dvl.append((t, {"header": header(t), "velocity": v, "altitude": 2.0 + 0.01 * i,
                            "velocity_valid": True, "fom": 0.002, "covariance": [],
                            "beams": [{"id": b, "valid": True} for b in range(4)]}))
        elif dvl_type == TEAM_DVL:
            dvl.append((t, {"header": header(t), "velocity": {"mean": v, "covariance": []},
                            "beams": [{"id": b, "locked": True} for b in range(4)]}))
    for i in range(int(dur * 10)):
        t = T0 + int(i * 0.1e9) + 50_000_000
        yaw = 0.3 + 0.01 * i
        if heading_type == T.IMU:
            head.append((t, {"header": header(t), "orientation": quat_z(yaw),
                             "orientation_covariance": [0.01] + [0.0] * 8}))
        elif heading_type == T.FLOAT64:
            head.append((t, {"data": float(np.degrees(yaw))}))
    g = np.tile(np.arange(32, dtype=np.uint8) * 8, (24, 1))
    for i in range(n_img):
        t = T0 + int(i * dt_img * 1e9) + 30_000_000
        ok, buf = cv2.imencode("." + image_format, (g + i).astype(np.uint8))
        img.append((t, {"header": header(t, "camera"), "format": image_format,
                        "data": buf.tobytes()}))
    log = [("/dvl", dvl_type, dvl), ("/imu" if heading_type == T.IMU else "/compass_hdg",
                                     heading_type, head),
           ("/camera/image/compressed", T.COMPRESSED, img)]
    return log


DAY_NS = 86_400 * 1_000_000_000


def imu_messages(n: int, dt_s: float, zero_stamps: bool = False, yaw_sigma_deg: float | None = None) -> list:
    """sensor_msgs/Imu at 1 / dt_s Hz (20 ms after the log start), yaw 0.2 + 0.001 k; stamps all
    zero if asked (an IMU on an acoustic modem); yaw variance in element 8 when given."""
    out = []
    var = math.radians(yaw_sigma_deg) ** 2 if yaw_sigma_deg else 0.0
    for k in range(n):
        t = T0 + int(k * dt_s * 1e9) + 20_000_000
        out.append((t, {"header": header(0 if zero_stamps else t),
                        "orientation": quat_z(0.2 + 0.001 * k),
                        "orientation_covariance": [var * 0.5, 0, 0, 0, var * 0.5, 0, 0, 0, var]}))
    return out


def image_messages(n: int, dt_s: float) -> list:
    """Empty CompressedImage messages (not decoded by these tests), frame camera_optical_frame."""
    return [(T0 + int(k * dt_s * 1e9) + 30_000_000, {"header": header(T0 + int(k * dt_s * 1e9) + 30_000_000,
                                                                      "camera_optical_frame"),
                                                      "format": "jpeg", "data": b""}) for k in range(n)]


def water_linked_log() -> list:
    """The Water Linked A50 on a ROS 2 vehicle: dvl_msgs/DVL at 5.5 Hz whose header stamps run 6
    days behind the log (its clock was never set), 2.3 m altitude; the same driver's
    TwistWithCovarianceStamped republish on /dvl/velocity; an IMU on an acoustic modem at 10 Hz
    whose stamps are all zero (yaw sigma 2 deg in its covariance)."""
    dvl, twist = [], []
    dt = 1 / 5.5
    for k in range(33):                                  # 6 s
        t = T0 + int(k * dt * 1e9)
        v = {"x": 0.4, "y": 0.05 * (k % 3), "z": 0.0}
        beams = [{"id": b, "valid": True, "distance": 2.66} for b in range(4)]
        cov: list[float] = []
        valid = True
        if k == 3:
            valid = False                                # lost lock
        if k == 4:
            beams[0]["valid"] = beams[1]["valid"] = False  # two beams: no 3-D velocity
        if k == 5:
            beams = []                                   # no beam report: not counted
        if k == 6:
            cov = [1e-4, 1e-5, 0, 1e-5, 2e-4, 0, 0, 0, 3e-4]   # a negative-free full covariance
        if k == 7:
            cov = [0.0] * 9                              # zeros: not filled
        if k == 8:
            cov = [4e-4, -1e-4, 0, -1e-4, 4e-4, 0, 0, 0, 4e-4]  # negative off-diagonal is fine
        dvl.append((t, {"header": header(t - 6 * DAY_NS, "dvl_link"), "time": 0.0, "velocity": v,
                        "fom": 0.002, "covariance": cov, "altitude": 2.3 if k != 9 else -1.0,
                        "beams": beams, "velocity_valid": valid, "status": 0, "form": "json_v3"}))
        twist.append((t + 1_000_000, {"header": header(t + 1_000_000, "dvl_link"),
                                      "twist": {"twist": {"linear": v}, "covariance": [0.0] * 36}}))
    return [("/dvl/data", T.WL_DVL, dvl), ("/dvl/velocity", T.TWIST_COV, twist),
            ("/modem/imu", T.IMU, imu_messages(60, 0.1, zero_stamps=True, yaw_sigma_deg=2.0)),
            ("/camera/image/compressed", T.COMPRESSED, image_messages(5, 1.0))]


#: camera_link -> optical frame of a downward camera: x along image +u, y along +v, z down.
OPTICAL = Rotation.from_euler("x", math.pi)


def camera_log(fx: float = 16.0, psi_deg: float = 90.0) -> list:
    """basic_log (32x24 images in frame 'cam_optical') plus a CameraInfo of f_x = 16 px (a 90 deg
    lens at 32 px) and the mount on /tf_static."""
    log = basic_log(n_img=3)
    for _t, v in log[2][2]:
        v["header"]["frame_id"] = "cam_optical"
    info = [(T0 + k * 1_000_000_000, {"header": header(T0 + k * 1_000_000_000, "cam_optical"), "height": 24,
                                      "width": 32, "distortion_model": "plumb_bob", "d": [0.0] * 5,
                                      "k": [fx, 0, 15.5, 0, fx, 11.5, 0, 0, 1], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                      "p": [fx, 0, 15.5, 0, 0, fx, 11.5, 0, 0, 0, 1, 0]}) for k in range(3)]
    mount = Rotation.from_euler("z", math.radians(psi_deg)) * OPTICAL

    def tf(parent: str, child: str, r: Rotation) -> dict:
        x, y, z, w = (float(v) for v in r.as_quat())
        return {"header": header(T0, parent), "child_frame_id": child,
                "transform": {"translation": {"x": 0.1, "y": 0.0, "z": -0.1},
                              "rotation": {"x": x, "y": y, "z": z, "w": w}}}

    tfs = [(T0, {"transforms": [tf("base_link", "cam_optical", mount)]})]
    return log + [("/camera/camera_info", T.CAMERA_INFO, info), ("/tf_static", T.TF_MESSAGE, tfs)]


def navigation_log(duration_s: float = 60.0, speed: float = 0.5, yaw: float = 0.3) -> list:
    """A DVL + IMU log without a camera: a straight line at `speed` m/s (body x) and constant
    ENU `yaw`. marine_acoustic_msgs/Dvl at 5 Hz from 0.5 s after the log start (covariance
    unknown: -1), 2.0 m altitude; Imu at 10 Hz from 20 ms (no yaw covariance)."""
    dvl = []
    for k in range(int(round(duration_s * 5))):
        t = T0 + 500_000_000 + k * 200_000_000
        dvl.append((t, {"header": header(t, "dvl_link"), "velocity": {"x": speed, "y": 0.0, "z": 0.0},
                        "velocity_covar": [-1.0] * 9, "altitude": 2.0, "num_good_beams": 4,
                        "beam_velocities_valid": True, "velocity_mode": 1}))
    imu = []
    for k in range(int(round((duration_s + 1) * 10))):
        t = T0 + 20_000_000 + k * 100_000_000
        imu.append((t, {"header": header(t, "imu_link"), "orientation": quat_z(yaw)}))
    return [("/dvl/data", T.DVL, dvl), ("/imu/data", T.IMU, imu)]
