"""read_survey / inspect_log / detect_roles on logs written directly by mcap, mcap-ros2 and rosbags.

Expected values are the numbers written into the fixtures, transformed by hand (REP 103 / NED
formulas written out here), never the reader's own output.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from replay.commands.analyze import for_command_line
from replay.errors import ConfigError, MissingDataError, UsageError
from replay.logs import types as T
from replay.logs.logfile import inspect_log, read_survey
from replay.logs.roles import detect_roles
from replay.logs.samples import TopicInfo

from log_fixtures import CUSTOM_DVL, T0, basic_log, header, quat_z, write_log

FORMATS = {"mcap": "log.mcap", "mcap-ros1": "log1.mcap", "ros1": "log.bag",
           "ros2": "bag_sqlite", "ros2-mcap": "bag_mcap"}


def _write(tmp_path, fmt, log, **kw):
    return write_log(tmp_path / FORMATS[fmt], fmt, log, **kw)


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", list(FORMATS))
def test_all_formats_same_samples(tmp_path, fmt):
    p = _write(tmp_path, fmt, basic_log(n_img=3))
    seen = []
    s = read_survey(p, image_sink=lambda i, t, im: seen.append((i, t, im)))
    assert s.format == {"mcap": "mcap", "mcap-ros1": "mcap", "ros1": "ros1"}.get(fmt, "ros2")
    assert s.t0_ns == T0
    assert (s.roles.dvl, s.roles.heading, s.roles.images) == ("/dvl", "/imu",
                                                               "/camera/image/compressed")
    # DVL: 5 Hz for 3 s, velocity x = 0.5 + 0.01 i, body FLU as written
    i = np.arange(15)
    np.testing.assert_allclose(s.dvl.t, i * 0.2, atol=1e-9)
    np.testing.assert_allclose(s.dvl.velocity[:, 0], 0.5 + 0.01 * i)
    np.testing.assert_allclose(s.dvl.velocity[:, 1:], np.tile([0.1, -0.02], (15, 1)))
    assert s.dvl.valid.all()
    assert np.isnan(s.dvl.cov).all()  # velocity_covar = -1: unknown
    np.testing.assert_allclose(s.dvl.altitude, 2.0 + 0.01 * i)
    np.testing.assert_allclose(s.altitude.altitude, 2.0 + 0.01 * i)
    assert s.roles.altitude == "/dvl"
    # heading: Imu quaternion about z by yaw = 0.3 + 0.01 j (ENU already)
    j = np.arange(30)
    np.testing.assert_allclose(s.heading.t, 0.05 + 0.1 * j, atol=1e-9)
    np.testing.assert_allclose(s.heading.yaw, 0.3 + 0.01 * j, atol=1e-12)
    # images: times, indices in order, pixels of the PNG gradient + i
    np.testing.assert_allclose(s.image_t, [0.03, 1.03, 2.03], atol=1e-9)
    assert [k for k, _, _ in seen] == [0, 1, 2]
    g = np.tile(np.arange(32, dtype=np.uint8) * 8, (24, 1))
    for k, _t, im in seen:
        np.testing.assert_array_equal(im, g + k)
    assert s.image_ok.all() and s.image_shape == (24, 32) and s.images_decoded
    assert s.warnings == []


@pytest.mark.e2e
def test_formats_agree_exactly(tmp_path):
    logs = {f: read_survey(_write(tmp_path, f, basic_log(n_img=2))) for f in FORMATS}
    ref = logs["mcap"]
    for f, s in logs.items():
        np.testing.assert_array_equal(s.dvl.velocity, ref.dvl.velocity, err_msg=f)
        np.testing.assert_array_equal(s.heading.yaw, ref.heading.yaw, err_msg=f)
        np.testing.assert_array_equal(s.image_t, ref.image_t, err_msg=f)


def test_no_sink_no_decoding(tmp_path):
    log = basic_log(n_img=2)
    log[2][2][1][1]["data"] = b"not an image"
    s = read_survey(_write(tmp_path, "mcap", log))
    assert not s.images_decoded and s.image_ok.all() and s.image_shape is None


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_a50_validity_and_altitude(tmp_path, fmt):
    log = basic_log(n_img=2, dvl_type=T.A50)
    items = log[0][2]
    items[1][1]["velocity_valid"] = False          # lost lock
    items[2][1]["altitude"] = -1.0                 # A50: -1 = invalid altitude
    items[3][1]["velocity"] = {"x": math.nan, "y": 0.0, "z": 0.0}
    s = read_survey(_write(tmp_path, fmt, log))
    assert s.roles.dvl == "/dvl" and s.roles.altitude == "/dvl"
    assert list(s.dvl.valid[:5]) == [True, False, True, False, True]
    assert np.isnan(s.dvl.altitude[2]) and s.dvl.altitude[0] == pytest.approx(2.0)
    assert s.stats["dvl_nonfinite"] == 1 and s.stats["dvl_invalid"] == 2
    assert np.isnan(s.dvl.velocity[3]).all()
    assert any("NaN/inf" in w for w in s.warnings)
    assert len(s.altitude.t) == len(s.dvl.t) - 1


def test_marine_dvl_beams_and_covariance(tmp_path):
    log = basic_log(n_img=2, dvl_type=T.DVL)
    items = log[0][2]
    items[0][1]["velocity_covar"] = [1e-4, 0, 0, 0, 2e-4, 0, 0, 0, 3e-4]
    items[1][1]["num_good_beams"] = 2              # too few beams for a 3-D velocity
    items[2][1]["beam_velocities_valid"] = False   # WL ROS 2 driver: velocity-valid flag
    items[3][1]["velocity_mode"] = 2               # water track
    s = read_survey(_write(tmp_path, "mcap", log))
    assert list(s.dvl.valid[:5]) == [True, False, False, False, True]
    np.testing.assert_allclose(s.dvl.cov[0], np.diag([1e-4, 2e-4, 3e-4]))
    assert np.isnan(s.dvl.cov[1]).all()
    assert s.stats["dvl_water_track"] == 1


@pytest.mark.e2e
def test_custom_dvl_type_by_structure(tmp_path):
    """my_dvl_pkg/msg/Velocity exists only in the log: a header and a Vector3 `velocity`, so it
    is detected by structure (and read the same when --dvl names it)."""
    log = basic_log(n_img=2, dvl_type=CUSTOM_DVL)
    log[0][2][4][1]["valid"] = False
    for fmt in ("mcap", "ros1", "ros2"):
        p = _write(tmp_path, fmt, log)
        info = inspect_log(p)
        t = {x.name: x for x in info.topics}["/dvl"]
        assert t.msgtype == CUSTOM_DVL and "dvl" in t.named_fits and "dvl" in t.fits
        assert info.roles.dvl == "/dvl" and "header + Vector3 at velocity" in info.roles.notes[0]
        for s in (read_survey(p), read_survey(p, dvl="/dvl")):
            np.testing.assert_allclose(s.dvl.velocity[:3, 0], [0.5, 0.51, 0.52])
            assert s.dvl.valid[4] == False and s.dvl.valid[:4].all()  # noqa: E712
            assert s.roles.altitude == "/dvl"  # the custom type has an altitude field
            np.testing.assert_allclose(s.dvl.altitude[:2], [2.0, 2.01])


def test_ned_conversion(tmp_path):
    """NED world / FRD body: yaw_enu = pi/2 - yaw_ned; (x, y, z)_FRD -> (x, -y, -z)_FLU."""
    t = T0
    yaw_ned = 0.4
    cov6 = {0: 0.01, 7: 0.02, 14: 0.03, 1: 0.001, 6: 0.001}  # row-major 6x6, linear block
    COV6 = [cov6.get(a, 0.0) for a in range(36)]
    log = [
        ("/dvl", T.TWIST_COV, [(t + k * 200_000_000, {"header": header(t + k * 200_000_000),
                                                       "twist": {"twist": {"linear": {"x": 1.0, "y": 0.2, "z": 0.3}},
                                                                 "covariance": COV6}})
                                for k in range(5)]),
        ("/imu", T.IMU, [(t + k * 100_000_000, {"header": header(t + k * 100_000_000),
                                                 "orientation": quat_z(yaw_ned)}) for k in range(10)]),
        ("/cam", T.COMPRESSED, [(t, {"header": header(t), "format": "png", "data": b""})]),
        ("/ground_truth", T.POSE, [(t, {"header": header(t), "pose": {
            "position": {"x": 3.0, "y": -2.0, "z": 5.0}, "orientation": quat_z(yaw_ned)}})]),
    ]
    p = _write(tmp_path, "mcap", log)
    enu = read_survey(p)
    ned = read_survey(p, frame="ned")
    assert enu.frame == "enu" and ned.frame == "ned"
    np.testing.assert_allclose(enu.heading.yaw, yaw_ned)
    np.testing.assert_allclose(ned.heading.yaw, math.pi / 2 - yaw_ned)
    np.testing.assert_allclose(enu.dvl.velocity[0], [1.0, 0.2, 0.3])
    np.testing.assert_allclose(ned.dvl.velocity[0], [1.0, -0.2, -0.3])
    c = np.array([[0.01, 0.001, 0], [0.001, 0.02, 0], [0, 0, 0.03]])
    np.testing.assert_allclose(enu.dvl.cov[0], c)
    d = np.diag([1, -1, -1])
    np.testing.assert_allclose(ned.dvl.cov[0], d @ c @ d)
    assert ned.dvl.cov[0][0, 1] == pytest.approx(-0.001)
    # ground truth (found by name), NED (north, east) -> ENU (east, north)
    assert ned.roles.ground_truth == "/ground_truth"
    np.testing.assert_allclose(enu.ground_truth.xy[0], [3.0, -2.0])
    np.testing.assert_allclose(ned.ground_truth.xy[0], [-2.0, 3.0])
    np.testing.assert_allclose(ned.ground_truth.yaw[0], math.pi / 2 - yaw_ned)


@pytest.mark.parametrize("units", ["deg", "rad"])
def test_float64_compass(tmp_path, units):
    """Compass: 0 = north, clockwise. 90 (deg) = east -> ENU yaw 0; 0 -> pi/2; 180 -> -pi/2."""
    vals = [90.0, 0.0, 180.0, 45.0] if units == "deg" else [math.pi / 2, 0.0, math.pi, 0.25 * math.pi]
    log = basic_log(n_img=1, heading_type=T.FLOAT64)
    log[1] = ("/mavros/global_position/compass_hdg", T.FLOAT64,
              [(T0 + k * 100_000_000, {"data": v}) for k, v in enumerate(vals)])
    p = _write(tmp_path, "ros2", log)
    s = read_survey(p, heading_units=units)
    assert s.roles.heading == "/mavros/global_position/compass_hdg"
    np.testing.assert_allclose(s.heading.yaw, [0.0, math.pi / 2, -math.pi / 2, math.pi / 4],
                               atol=1e-12)
    # Float64 has no header: log times
    np.testing.assert_allclose(s.heading.t, [0.0, 0.1, 0.2, 0.3], atol=1e-9)


def test_float64_needs_a_heading_name(tmp_path):
    log = basic_log(n_img=1)
    log[1] = ("/depth", T.FLOAT64, [(T0, {"data": 3.0})])
    p = _write(tmp_path, "mcap", log)
    with pytest.raises(MissingDataError, match="heading"):
        read_survey(p)
    s = read_survey(p, heading="/depth")
    np.testing.assert_allclose(s.heading.yaw, math.pi / 2 - math.radians(3.0))


def test_odometry_serves_dvl_and_heading(tmp_path):
    t = T0
    odo = [(t + k * 100_000_000, {"header": header(t + k * 100_000_000),
                                  "child_frame_id": "base_link",
                                  "pose": {"pose": {"orientation": quat_z(-1.0)}},
                                  "twist": {"twist": {"linear": {"x": 0.7, "y": 0.0, "z": 0.0}}}})
           for k in range(5)]
    log = [("/odom", T.ODOM, odo),
           ("/img", T.IMAGE, [(t, {"header": header(t), "height": 2, "width": 2, "step": 2,
                                   "encoding": "mono8", "data": b"\x01\x02\x03\x04"})])]
    s = read_survey(_write(tmp_path, "ros1", log))
    assert s.roles.dvl == s.roles.heading == "/odom"
    assert {t.name: t.role for t in s.topics}["/odom"] == "dvl+heading"
    np.testing.assert_allclose(s.heading.yaw, -1.0)
    np.testing.assert_allclose(s.dvl.velocity[:, 0], 0.7)
    assert np.isnan(s.dvl.cov).all()  # all-zero covariance = not filled


def test_imu_without_orientation_skipped(tmp_path):
    log = basic_log(n_img=1)
    log[1][2][3][1]["orientation_covariance"] = [-1.0] + [0.0] * 8
    s = read_survey(_write(tmp_path, "mcap", log))
    assert len(s.heading.t) == 9 and s.stats["heading_missing"] == 1


def test_role_rule_and_notes():
    topics = [TopicInfo("/odom", T.ODOM, 500, 10.0), TopicInfo("/dvl/b", T.DVL, 100, 5.0),
              TopicInfo("/dvl/a", T.DVL, 100, 5.0), TopicInfo("/dvl/c", T.A50, 90, 5.0),
              TopicInfo("/imu", T.IMU, 10, 1.0), TopicInfo("/pose", T.POSE, 1000, 10.0),
              TopicInfo("/cam1", T.IMAGE, 50, 1.0), TopicInfo("/cam2", T.COMPRESSED, 60, 1.0),
              TopicInfo("/range", T.RANGE, 10, 1.0), TopicInfo("/gt/ground_truth", T.POSE, 5, 1.0)]
    r = detect_roles(topics)
    assert r.dvl == "/dvl/a"          # specific type first, then count (tie), then name
    assert r.heading == "/imu"        # Imu before PoseStamped despite fewer messages
    assert r.images == "/cam2"        # raw and compressed rank equal: most messages
    assert r.altitude == "/dvl/a"     # DVL altitude preferred over the Range
    assert r.ground_truth == "/gt/ground_truth"
    assert any(n.startswith("dvl: chose /dvl/a") for n in r.notes)
    assert any(n.startswith("altitude: from the DVL") for n in r.notes)
    r2 = detect_roles(topics, dvl="/odom", altitude="/range")
    assert r2.dvl == "/odom" and r2.altitude == "/range"
    # The reader names the role; the command line words it with the flag.
    with pytest.raises(ConfigError, match=r"dvl /nope: no such topic.*/imu \(sensor_msgs/msg/Imu\)") as e:
        detect_roles(topics, dvl="/nope")
    assert re.match(r"--dvl /nope: no such topic.*/imu \(sensor_msgs/msg/Imu\)", str(for_command_line(e.value)))
    with pytest.raises(UsageError, match="cannot serve as images"):
        detect_roles(topics, images="/imu")


def test_missing_roles_lists_topics(tmp_path):
    log = basic_log(n_img=1)[1:]  # no DVL
    with pytest.raises(MissingDataError) as e:
        read_survey(_write(tmp_path, "ros2", log))
    msg = str(e.value)
    assert "no dvl topic" in msg and "/imu (sensor_msgs/msg/Imu)" in msg and "\n" not in msg
    assert e.value.exit_code == 4


@pytest.mark.e2e
def test_header_stamps_vs_log_time(tmp_path):
    """Stamps in another clock (sim time near 0) fall back to log times with a warning."""
    log = basic_log(n_img=2)
    for k, (_, v) in enumerate(log[0][2]):
        v["header"] = header(1_000_000_000 + k * 200_000_000)  # 1 s after the epoch
    s = read_survey(_write(tmp_path, "mcap", log))
    np.testing.assert_allclose(s.dvl.t[:3], [0.0, 0.2, 0.4], atol=1e-9)
    assert any("/dvl: header stamps" in w for w in s.warnings)
    # stamps close to log time are used as they are (sensor time, not receive time)
    log = basic_log(n_img=2)
    for t, v in log[0][2]:
        v["header"] = header(t - 30_000_000)
    s = read_survey(_write(tmp_path, "ros1", log))
    np.testing.assert_allclose(s.dvl.t[:2], [-0.03, 0.17], atol=1e-9)


def test_range_altitude_and_progress(tmp_path):
    log = basic_log(n_img=2, dvl_type=T.TWIST_COV)
    log.append(("/altimeter", T.RANGE, [(T0 + k * 500_000_000, {
        "header": header(T0 + k * 500_000_000), "min_range": 0.1, "max_range": 30.0,
        "range": [1.5, 40.0, 1.7, math.inf][k]}) for k in range(4)]))
    calls = []
    s = read_survey(_write(tmp_path, "ros2-mcap", log), progress=lambda d, n: calls.append((d, n)))
    assert s.roles.altitude == "/altimeter"
    np.testing.assert_allclose(s.altitude.altitude, [1.5, 1.7])
    np.testing.assert_allclose(s.altitude.t, [0.0, 1.0], atol=1e-9)
    assert calls[-1] == (10 + 20 + 2 + 4, 10 + 20 + 2 + 4)


@pytest.mark.e2e
def test_truncated_mcap_keeps_what_was_read(tmp_path):
    p = _write(tmp_path, "mcap", basic_log(n_img=6), chunk_size=1024)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    info = inspect_log(cut)
    assert any("truncated" in w for w in info.warnings)
    full = read_survey(p)
    got = []
    s = read_survey(cut, image_sink=lambda i, t, im: got.append(i))
    assert 0 < len(s.dvl.t) < len(full.dvl.t)
    n = len(s.dvl.t)
    np.testing.assert_array_equal(s.dvl.velocity, full.dvl.velocity[:n])
    assert any("truncated" in w for w in s.warnings)
    assert got == list(range(len(s.image_t)))


@pytest.mark.e2e
@pytest.mark.parametrize("which", ["all", "dvl only"])
def test_bag_without_stored_definitions(tmp_path, which):
    """Older ROS 2 bags store no definitions: types come from rosbags' typestore + marine types."""
    import sqlite3

    p = _write(tmp_path, "ros2", basic_log(n_img=2))
    db = next(p.glob("*.db3"))
    con = sqlite3.connect(db)
    if which == "all":
        con.execute("DELETE FROM message_definitions")
    else:
        con.execute("DELETE FROM message_definitions WHERE topic_type = ?", (T.DVL,))
    con.commit()
    con.close()
    s = read_survey(p)
    np.testing.assert_allclose(s.dvl.velocity[:2, 0], [0.5, 0.51])
    assert s.roles.dvl == "/dvl" and len(s.heading.t) == 20


def test_marine_definitions_match_reference():
    """The embedded marine DVL definitions equal the reference .msg files (field names/types)."""

    from rosbags.typesys import get_types_from_msg

    from repo import ROOT

    ref = ROOT / "tests/support/ros_msgs"
    mine = T.marine_types()
    for fname, name in [("marine_acoustic_msgs__msg__Dvl.msg", T.DVL),
                        ("waterlinked_a50_ros_driver__msg__DVL.msg", T.A50),
                        ("waterlinked_a50_ros_driver__msg__DVLBeam.msg", T.A50_BEAM),
                        ("dvl_msgs__msg__DVL.msg", T.WL_DVL), ("dvl_msgs__msg__DVLBeam.msg", T.WL_BEAM)]:
        theirs = get_types_from_msg((ref / fname).read_text(), name)[name]
        assert mine[name][1] == theirs[1], name
        assert sorted(c[0] for c in mine[name][0]) == sorted(c[0] for c in theirs[0])


def test_dvl_beam_flag_never_set_falls_back_to_beam_count(tmp_path):
    log = basic_log(n_img=2, dvl_type=T.DVL)
    for k, (_t, v) in enumerate(log[0][2]):
        v["beam_velocities_valid"] = False
        v["num_good_beams"] = 2 if k == 3 else 4
    s = read_survey(_write(tmp_path, "mcap", log))
    assert s.dvl.valid.sum() == len(s.dvl.t) - 1 and not s.dvl.valid[3]
    assert any("beam_velocities_valid is never set" in w for w in s.warnings)


def test_one_bad_message_is_skipped(tmp_path):
    """A message whose bytes do not decode is skipped and counted; the rest is read."""
    from mcap.writer import Writer

    from log_fixtures import build, store

    st = store(2)
    p = tmp_path / "bad_msg.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        chans = {}
        for topic, msgtype, items in basic_log(n_img=2):
            sid = w.register_schema(name=msgtype, encoding="ros2msg",
                                    data=st.generate_msgdef(msgtype, ros_version=2)[0].encode())
            chans[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            for k, (t, v) in enumerate(items):
                data = bytes(st.serialize_cdr(build(st, msgtype, v), msgtype))
                if topic == "/imu" and k == 5:
                    data = data[:10]  # cut inside the message
                w.add_message(chans[topic], log_time=t, publish_time=t, data=data)
        w.finish()
    s = read_survey(p)
    assert len(s.heading.t) == 19 and len(s.dvl.t) == 10
    assert any("1 messages could not be decoded" in w for w in s.warnings)


def test_quaternion_yaw_with_roll_and_pitch():
    """Yaw of the ZYX (yaw-pitch-roll, REP 103) decomposition, checked against scipy. Slightly
    unnormalised quaternions (float32 drivers) give the same yaw; ones far from unit length
    (a corrupted sample) give NaN, like tf2's "denormalized quaternion" refusal."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from replay.logs import convert as C

    rng = np.random.default_rng(7)
    for _ in range(200):
        yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-1.2, 1.2), rng.uniform(-1, 1)
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        s = rng.uniform(1 - 0.9 * C.QUATERNION_NORM_TOLERANCE, 1 + 0.9 * C.QUATERNION_NORM_TOLERANCE)
        q = SimpleNamespace(x=x * s, y=y * s, z=z * s, w=w * s)
        assert math.isclose(math.remainder(C.quat_yaw(q) - yaw, 2 * math.pi), 0, abs_tol=1e-9)
        for far in (0.5, 2.0):
            assert math.isnan(C.quat_yaw(SimpleNamespace(x=x * far, y=y * far, z=z * far, w=w * far)))
    assert math.isnan(C.quat_yaw(SimpleNamespace(x=0.0, y=0.0, z=0.0, w=0.0)))


def test_a_damaged_schema_record_skips_only_its_topic(tmp_path):
    """An MCAP whose ground-truth channel has a schema record that cannot be parsed: the other
    topics are read, and a warning names the damaged topic (mcap_ros2's parser raised through
    the reader before)."""
    from mcap.writer import Writer

    from log_fixtures import build, store

    st = store(2, True)
    log = basic_log(n_img=3) + [("/ground_truth/pose", T.POSE, [
        (T0 + k * 1_000_000_000, {"header": header(T0 + k * 1_000_000_000),
                                  "pose": {"orientation": quat_z(0.0)}}) for k in range(3)])]
    path = tmp_path / "damaged.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        chans = {}
        for topic, msgtype, _ in log:
            text = st.generate_msgdef(msgtype, ros_version=2)[0]
            if topic == "/ground_truth/pose":
                text = "geometry_msgs/Pose[-3 pose\nint32 = = x\n"      # not a message definition
            sid = w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
            chans[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        msgs = sorted((t, topic, msgtype, values) for topic, msgtype, items in log for t, values in items)
        for t, topic, msgtype, values in msgs:
            w.add_message(chans[topic], log_time=t, publish_time=t,
                          data=bytes(st.serialize_cdr(build(st, msgtype, values), msgtype)))
        w.finish()
    s = read_survey(path, ground_truth="/ground_truth/pose")
    assert len(s.image_t) == 3 and len(s.dvl.t) > 0 and len(s.heading.t) > 0
    assert any("/ground_truth/pose" in w and "schema" in w for w in s.warnings), s.warnings
    assert s.ground_truth is not None and len(s.ground_truth.t) == 0


@pytest.mark.parametrize("rosbags_fails", ["schema", "message"])
def test_mcap_ros2_decodes_what_rosbags_cannot(tmp_path, monkeypatch, rosbags_fails):
    """ROS 2 MCAP messages are decoded by rosbags' deserialisers; when rosbags cannot parse a
    schema, or cannot decode a message, mcap_ros2's decoder gives the same samples."""
    import replay.logs.mcap as M

    p = _write(tmp_path, "mcap", basic_log(n_img=3))
    want = read_survey(p)
    if rosbags_fails == "schema":
        monkeypatch.setattr(M, "get_types_from_msg", lambda *a: (_ for _ in ()).throw(ValueError("no")))
    else:
        real = M._RosbagsCdr.decoder

        def broken(self, schema, fallback):
            self.store.deserialize_cdr = lambda data, name: (_ for _ in ()).throw(ValueError("no"))
            return real(self, schema, fallback)
        monkeypatch.setattr(M._RosbagsCdr, "decoder", broken)
    got = read_survey(p)
    assert not got.warnings
    for name in ("t", "valid", "velocity"):
        np.testing.assert_array_equal(getattr(got.dvl, name), getattr(want.dvl, name))
    np.testing.assert_array_equal(got.heading.t, want.heading.t)
    np.testing.assert_array_equal(got.heading.yaw, want.heading.yaw)
    np.testing.assert_array_equal(got.image_t, want.image_t)
