"""Camera intrinsics (sensor_msgs/CameraInfo) and mount (/tf_static): the field of view across
the image width and the mount yaw, against hand derivations (pinhole geometry, distortion
polynomials solved with numpy, rotation matrices written out), and read from fixture logs in
every format."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from replay.logs import types as T
from replay.logs.camera_meta import (
    Intrinsics,
    StaticTransform,
    camera_info_for,
    camera_namespace,
    mount_from_transforms,
)
from replay.logs.logfile import inspect_log, read_survey

from log_fixtures import OPTICAL, camera_log, write_log


def _info(fx: float, w: int = 640, h: int = 480, cx: float | None = None, model: str = "plumb_bob",
          d: tuple[float, ...] = (0.0,) * 5, topic: str = "/camera/camera_info", frame: str = "cam",
          roi_width: int = 0) -> Intrinsics:
    cx = (w - 1) / 2 if cx is None else cx
    return Intrinsics(topic, frame, w, h, (fx, 0.0, cx, 0.0, fx, (h - 1) / 2, 0.0, 0.0, 1.0), model, d, roi_width)


def test_fov_of_a_90_degree_pinhole_lens():
    # f_x = W / 2: the edges are at x = +-1 in normalised coordinates: FOV = 2 atan(1) = 90 deg
    assert math.degrees(_info(320.0).fov_rad()) == pytest.approx(90.0, abs=1e-12)
    # The principal point does not change the footprint width z W / f_x (edges at -c_x / f_x
    # and (W - c_x) / f_x), so neither the equivalent FOV.
    assert math.degrees(_info(320.0, cx=250.0).fov_rad()) == pytest.approx(90.0, abs=1e-12)
    # A region of interest 320 px wide of a 640 px sensor: 2 atan(320 / 640) = 53.13 deg
    assert math.degrees(_info(320.0, roi_width=320).fov_rad()) == pytest.approx(
        2 * math.degrees(math.atan(0.5)), abs=1e-12)
    # The simulator's 40 deg camera: f = W / (2 tan 20 deg)
    assert math.degrees(_info(640 / (2 * math.tan(math.radians(20)))).fov_rad()) == pytest.approx(40.0, abs=1e-9)


def test_fov_with_radial_distortion():
    """plumb_bob with k1 only: a distorted edge at x_d = (W / 2) / f_x comes from the undistorted
    x solving x (1 + k1 x^2) = x_d; equidistant (fisheye): theta_d = theta (1 + k1 theta^2),
    x = tan(theta). Roots by numpy, not OpenCV."""
    fx, w = 320.0, 640
    xd = (w / 2) / fx
    k1 = -0.1
    roots = np.roots([k1, 0.0, 1.0, -xd])
    x = min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    got = _info(fx, d=(k1, 0.0, 0.0, 0.0, 0.0)).fov_rad()
    assert got == pytest.approx(2 * math.atan(x), abs=1e-9)
    assert math.degrees(got) > 90.0          # barrel distortion: the edges see wider than K says
    k1f = 0.05
    roots = np.roots([k1f, 0.0, 1.0, -xd])
    theta = min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    got = _info(fx, model="equidistant", d=(k1f, 0.0, 0.0, 0.0)).fov_rad()
    assert got == pytest.approx(2 * math.atan(math.tan(theta)), abs=1e-9)


def test_unusable_camera_info():
    assert _info(320.0).problem() is None
    bad = Intrinsics("/c", "cam", 640, 480, (0.0,) * 9, "", ())
    assert "uncalibrated" in bad.problem()


def test_camera_info_matched_by_namespace_then_frame():
    a, b = _info(320.0, topic="/camera/camera_info"), _info(300.0, topic="/other/camera_info", frame="optical")
    assert camera_namespace("/camera/image_raw/compressed") == "/camera"
    assert camera_namespace("/camera/color/image_raw") == "/camera/color"
    info, how = camera_info_for("/camera/image_raw/compressed", "optical", [b, a])
    assert info is a and "same namespace /camera" in how
    info, how = camera_info_for("/down/image", "optical", [b, a])
    assert info is b and "same frame_id 'optical'" in how
    info, how = camera_info_for("/down/image", "nope", [b, a])
    assert info is None and "/other/camera_info" in how


def _q(r: Rotation) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in r.as_quat())


@pytest.mark.parametrize("psi_deg", [0.0, 90.0, -30.0, 180.0])
def test_mount_yaw_through_a_chain(psi_deg):
    """base_link -> camera_link (yaw psi) -> camera_optical_frame (pi about x). Image +u (optical
    x) in the body frame is R_z(psi) R_x(pi) e_x = (cos psi, sin psi, 0): the mount yaw is psi."""
    psi = math.radians(psi_deg)
    tfs = [StaticTransform("base_link", "camera_link", (0.3, 0.0, -0.2), _q(Rotation.from_euler("z", psi))),
           StaticTransform("camera_link", "camera_optical_frame", (0.0, 0.0, 0.0), _q(OPTICAL))]
    m, why = mount_from_transforms(tfs, "camera_optical_frame")
    assert why == "" and m.body_frame == "base_link"
    assert m.chain == ("base_link", "camera_link", "camera_optical_frame")
    c, s = math.cos(psi), math.sin(psi)
    np.testing.assert_allclose(m.rotation, [[c, s, 0], [s, -c, 0], [0, 0, -1]], atol=1e-12)
    assert math.remainder(math.degrees(m.yaw_rad) - psi_deg, 360) == pytest.approx(0.0, abs=1e-9)
    assert m.tilt_deg == pytest.approx(0.0, abs=1e-6)
    # base_link under odom / map (a whole tree in /tf_static): the body frame is still base_link
    m2, _ = mount_from_transforms([StaticTransform("odom", "base_link", (1, 2, 3), _q(Rotation.from_euler("z", 1.0))),
                                   *tfs], "camera_optical_frame")
    assert m2.body_frame == "base_link" and m2.yaw_rad == pytest.approx(m.yaw_rad, abs=1e-12)


def test_mount_of_a_tilted_and_a_sideways_camera():
    # pitched forward 20 deg about body y, then pointing down: +u stays in the x-z plane
    r = Rotation.from_euler("y", math.radians(20)) * OPTICAL
    m, _ = mount_from_transforms([StaticTransform("base_link", "cam", (0, 0, 0), _q(r))], "cam")
    assert m.yaw_rad == pytest.approx(0.0, abs=1e-12) and m.tilt_deg == pytest.approx(20.0, abs=1e-9)
    # a camera_link-style frame (x out of the lens) pointed down: its z axis is horizontal
    r = Rotation.from_euler("y", math.pi / 2)
    m, _ = mount_from_transforms([StaticTransform("base_link", "cam", (0, 0, 0), _q(r))], "cam")
    assert m.tilt_deg == pytest.approx(90.0, abs=1e-9)
    # no base_link: the root of the camera's tree is the body frame
    m, _ = mount_from_transforms([StaticTransform("vehicle", "cam", (0, 0, 0), _q(OPTICAL))], "cam")
    assert m.body_frame == "vehicle"
    # missing frame and loops are reported, not raised
    assert mount_from_transforms([], "cam")[0] is None
    loop = [StaticTransform("a", "b", (0, 0, 0), _q(OPTICAL)), StaticTransform("b", "a", (0, 0, 0), _q(OPTICAL))]
    m, why = mount_from_transforms(loop, "a")
    assert m is None and "loop" in why


def _ros1(log: list) -> list:
    """ROS 1 CameraInfo spells its arrays D, K, R, P."""
    out = []
    for topic, msgtype, items in log:
        if msgtype == T.CAMERA_INFO:
            items = [(t, {(k.upper() if k in "dkrp" else k): v for k, v in d.items()}) for t, d in items]
        out.append((topic, msgtype, items))
    return out


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_camera_info_and_tf_static_read_from_logs(tmp_path, fmt):
    log = camera_log()
    p = write_log(tmp_path / {"mcap": "c.mcap", "ros1": "c.bag", "ros2": "bag"}[fmt], fmt,
                  _ros1(log) if fmt == "ros1" else log)
    info = inspect_log(p)
    assert info.roles.camera_info == "/camera/camera_info" and info.roles.tf_static == "/tf_static"
    roles = {t.name: t.role for t in info.topics}
    assert roles["/camera/camera_info"] == "camera_info" and roles["/tf_static"] == "tf_static"
    s = read_survey(p)
    assert s.image_frame_id == "cam_optical"
    (ci,) = s.camera_infos
    assert (ci.topic, ci.frame_id, ci.width, ci.height) == ("/camera/camera_info", "cam_optical", 32, 24)
    assert math.degrees(ci.fov_rad()) == pytest.approx(90.0, abs=1e-9)
    m, _ = mount_from_transforms(s.static_transforms, s.image_frame_id)
    assert math.degrees(m.yaw_rad) == pytest.approx(90.0, abs=1e-9)
