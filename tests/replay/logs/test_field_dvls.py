"""DVLs and clocks of real vehicles' logs, written as fixtures from the drivers' message
definitions (tests/support/log_fixtures.py): the Water Linked ROS 2 driver (dvl_msgs/DVL, its
clock days behind, beside its Twist republish), an IMU with zero stamps, a team DVL whose
velocity is nested (msgs/DVLData) beside an EKF's /odometry/filtered, and a vendor type read
through a field path. Expected values are the numbers written into the fixtures."""
from __future__ import annotations

import math

import numpy as np
import pytest

from replay.errors import ConfigError, MissingDataError
from replay.logs import types as T
from replay.logs.logfile import inspect_log, read_survey
from replay.logs.roles import detect_roles
from replay.logs.samples import TopicInfo

from log_fixtures import (
    T0,
    TEAM_DVL,
    VENDOR_DVL,
    header,
    image_messages,
    imu_messages,
    quat_z,
    water_linked_log,
    write_log,
)

FORMATS = {"mcap": "log.mcap", "ros2": "bag_sqlite", "ros2-mcap": "bag_mcap"}


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", list(FORMATS))
def test_water_linked_dvl_is_read_natively(tmp_path, fmt):
    p = write_log(tmp_path / FORMATS[fmt], fmt, water_linked_log())
    s = read_survey(p)
    r = s.roles
    assert r.dvl == "/dvl/data" and r.altitude == "/dvl/data" and r.heading == "/modem/imu"
    note = next(n for n in r.notes if n.startswith("dvl: chose /dvl/data"))
    assert "/dvl/velocity" in note and "republish" in note
    # Stamps 6 days behind the log: log (receive) times with a warning; zero IMU stamps too.
    dt = 1 / 5.5
    np.testing.assert_allclose(s.dvl.t, [int(k * dt * 1e9) / 1e9 for k in range(33)], atol=1e-9)
    assert any(w.startswith("/dvl/data: header stamps 5.18e+05 s away from log time") for w in s.warnings)
    assert any(w.startswith("/modem/imu: header stamps are zero") for w in s.warnings)
    np.testing.assert_allclose(s.heading.t, 0.02 + 0.1 * np.arange(60), atol=1e-9)
    # validity: velocity_valid, and three locked beams when beams are reported
    expected = np.ones(33, bool)
    expected[[3, 4]] = False
    np.testing.assert_array_equal(s.dvl.valid, expected)
    # covariance when filled (9 values, positive diagonal), NaN otherwise
    np.testing.assert_allclose(s.dvl.cov[6], [[1e-4, 1e-5, 0], [1e-5, 2e-4, 0], [0, 0, 3e-4]])
    np.testing.assert_allclose(s.dvl.cov[8], [[4e-4, -1e-4, 0], [-1e-4, 4e-4, 0], [0, 0, 4e-4]])
    assert np.isnan(s.dvl.cov[[0, 7]]).all()
    # altitude from the DVL (the republish has none); -1 means invalid
    assert np.isnan(s.dvl.altitude[9]) and np.allclose(np.delete(s.dvl.altitude, 9), 2.3)
    np.testing.assert_allclose(s.altitude.altitude, 2.3)
    # yaw sigma from the Imu covariance's yaw element (2 deg)
    np.testing.assert_allclose(s.heading.sigma, math.radians(2.0))


@pytest.mark.e2e
def test_water_linked_definitions_come_with_the_reader(tmp_path):
    """A ROS 2 bag that stores no definitions (before Iron): dvl_msgs/DVL is known built in."""
    import sqlite3

    p = write_log(tmp_path / "bag", "ros2", water_linked_log())
    con = sqlite3.connect(next(p.glob("*.db3")))
    con.execute("DELETE FROM message_definitions")
    con.commit()
    con.close()
    s = read_survey(p)
    assert s.roles.dvl == "/dvl/data" and s.dvl.valid.sum() == 31
    np.testing.assert_allclose(s.dvl.velocity[:, 0], 0.4)


def team_dvl_log(with_dvl: bool = True) -> list:
    """A pool test: msgs/DVLData on /dvl (velocity nested in velocity.mean with its covariance,
    four beams with `locked`) at 5 Hz, next to an EKF's nav_msgs/Odometry /odometry/filtered at
    30 Hz (more messages), and an IMU."""
    dvl, odo = [], []
    for k in range(25):
        t = T0 + k * 200_000_000
        locked = [True, True, True, k != 7]
        if k == 8:
            locked = [True, False, False, True]
        cov = [2.5e-5, 0, 0, 0, 2.5e-5, 0, 0, 0, 1e-4] if k % 2 == 0 else []
        dvl.append((t, {"header": header(t, "dvl"), "type": 1, "target": {"type": 1, "range_mean": 1.2},
                        "velocity": {"reference": 0, "mean": {"x": 0.3, "y": -0.02, "z": 0.01},
                                     "covariance": cov},
                        "beams": [{"id": b, "locked": lk, "range_mean": 1.4} for b, lk in enumerate(locked)]}))
    for k in range(150):
        t = T0 + k * 33_333_333
        odo.append((t, {"header": header(t, "odom"), "child_frame_id": "base_link",
                        "pose": {"pose": {"orientation": quat_z(0.1)}},
                        "twist": {"twist": {"linear": {"x": 0.31, "y": 0.0, "z": 0.0}}}}))
    log = [("/odometry/filtered", T.ODOM, odo), ("/imu", T.IMU, imu_messages(50, 0.1)),
           ("/camera/image/compressed", T.COMPRESSED, image_messages(5, 1.0))]
    return ([("/dvl", TEAM_DVL, dvl)] if with_dvl else []) + log


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_nested_velocity_dvl_wins_over_the_ekf(tmp_path, fmt):
    p = write_log(tmp_path / {"mcap": "m.mcap", "ros1": "m.bag", "ros2": "bag"}[fmt], fmt, team_dvl_log())
    info = inspect_log(p)
    assert info.roles.dvl == "/dvl" and info.roles.heading == "/imu"
    note = next(n for n in info.roles.notes if n.startswith("dvl: chose /dvl"))
    assert "velocity.mean" in note and "/odometry/filtered (nav_msgs/msg/Odometry" in note
    assert not info.roles.warnings
    s = read_survey(p)
    np.testing.assert_allclose(s.dvl.velocity, np.tile([0.3, -0.02, 0.01], (25, 1)), rtol=1e-6)
    # three locked beams needed (k = 8 has two); beam 3 unlocked alone (k = 7) is fine
    assert list(np.flatnonzero(~s.dvl.valid)) == [8]
    np.testing.assert_allclose(s.dvl.cov[0], np.diag([2.5e-5, 2.5e-5, 1e-4]), rtol=1e-6)
    assert np.isnan(s.dvl.cov[1]).all()
    assert s.roles.altitude is None          # DVLData has no top-level altitude
    # The same vector named explicitly: identical values.
    s2 = read_survey(p, dvl="/dvl", dvl_field="velocity.mean")
    np.testing.assert_array_equal(s2.dvl.velocity, s.dvl.velocity)
    np.testing.assert_array_equal(s2.dvl.valid, s.dvl.valid)


def test_fused_odometry_only_without_a_raw_dvl_and_then_warned(tmp_path):
    p = write_log(tmp_path / "ekf_only.mcap", "mcap", team_dvl_log(with_dvl=False))
    info = inspect_log(p)
    assert info.roles.dvl == "/odometry/filtered"
    (w,) = [w for w in info.warnings if w.startswith("dvl:")]
    assert "fused estimate" in w and "meaningless unless it is raw odometry" in w and "--dvl" in w
    s = read_survey(p)
    assert any("fused estimate" in w for w in s.warnings)
    np.testing.assert_allclose(s.dvl.velocity[:, 0], 0.31)


def vendor_log() -> list:
    ens = []
    for k in range(15):
        t = T0 + k * 200_000_000
        ens.append((t, {"header": header(t), "ensemble": k, "altitude": 3.1,
                        "bottom_track": {"velocity": {"x": 0.25, "y": 0.0, "z": 0.0}, "valid": k != 2,
                                         "velocity_covariance": [1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4]}}))
    return [("/rdi/ensemble", VENDOR_DVL, ens), ("/imu", T.IMU, imu_messages(30, 0.1)),
            ("/camera/image/compressed", T.COMPRESSED, image_messages(3, 1.0))]


def test_field_path_reads_any_type(tmp_path):
    p = write_log(tmp_path / "vendor.mcap", "mcap", vendor_log())
    with pytest.raises(MissingDataError, match=r"--dvl TOPIC:FIELD\.PATH"):
        read_survey(p)
    s = read_survey(p, dvl="/rdi/ensemble", dvl_field="bottom_track.velocity")
    np.testing.assert_allclose(s.dvl.velocity[:, 0], 0.25)
    assert list(np.flatnonzero(~s.dvl.valid)) == [2]                  # bottom_track.valid beside it
    np.testing.assert_allclose(s.dvl.cov[0], 1e-4 * np.eye(3))        # its covariance beside it
    assert s.roles.altitude == "/rdi/ensemble"
    np.testing.assert_allclose(s.altitude.altitude, 3.1)
    note = next(n for n in s.roles.notes if n.startswith("dvl:"))
    assert "bottom_track.velocity" in note and "named on the command line" in note
    with pytest.raises(ConfigError) as e:
        read_survey(p, dvl="/rdi/ensemble", dvl_field="bottom_track.speed")
    assert e.value.field == "dvl_field"
    assert "has no field 'speed'" in e.value.problem and "bottom_track.velocity" in e.value.problem


def _t(name: str, msgtype: str, count: int) -> TopicInfo:
    return TopicInfo(name, msgtype, count, None)


def test_dvl_rank_rules():
    """Odometry last; filter names below other names; native DVL types, then dvl-named structure
    types, then Twists; a name with dvl first within a group; then count, then name."""
    pick = lambda *ts: detect_roles(list(ts)).dvl
    odom, ekf_twist = _t("/odom", T.ODOM, 900), _t("/ekf/twist", T.TWIST_COV, 900)
    assert pick(odom, ekf_twist) == "/ekf/twist"                       # any raw candidate before Odometry
    r = detect_roles([odom, ekf_twist])
    assert any("named like a filter output ('ekf')" in w for w in r.warnings)
    assert any("'ekf' in its name: a filter output" in n for n in r.notes)
    assert pick(_t("/odometry/filtered", T.ODOM, 900), odom) == "/odom"
    assert pick(_t("/nav/fused_velocity", T.TWIST_COV, 900), _t("/vel", T.TWIST, 10)) == "/vel"
    assert pick(_t("/a/twist", T.TWIST_COV, 900), _t("/dvl/data", T.WL_DVL, 10)) == "/dvl/data"
    assert pick(_t("/a/twist", T.TWIST_COV, 900), _t("/b/dvl_twist", T.TWIST_COV, 10)) == "/b/dvl_twist"
    assert pick(_t("/a/twist", T.TWIST_COV, 900), _t("/b/twist", T.TWIST_COV, 901)) == "/b/twist"
    assert pick(_t("/v1", T.TWIST, 5), _t("/v2", T.TWIST_COV, 5)) == "/v2"
    only = detect_roles([_t("/dvl/data", T.WL_DVL, 10)])
    assert only.notes[0].startswith("dvl: chose /dvl/data (dvl_msgs/msg/DVL, 10 msgs: a DVL message type), "
                                    "the only candidate")
    assert only.altitude == "/dvl/data" and only.dvl_layout is not None
    assert only.dvl_layout.beams == (("beams",), "valid")
