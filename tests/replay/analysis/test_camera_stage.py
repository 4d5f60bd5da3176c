"""The camera stage: field of view, mount yaw, scene depth and noise, each with its source,
from fixture logs (a CameraInfo of a 90 deg lens, a camera mounted at 90 deg on /tf_static, the
Water Linked DVL's 2.3 m altitude, the IMU's yaw covariance) and from the configuration, against
hand-derived values."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from replay.analysis import AnalysisConfig, CameraConfig, ModelConfig
from replay.analysis import stages as S
from replay.analysis.results import LogData
from replay.errors import ConfigError
from replay.logs.logfile import open_log

from log_fixtures import camera_log, water_linked_log, write_log


def _camera(path, config: AnalysisConfig, decode: bool = False):
    with open_log(path) as log:
        info = log.info(config.topics)
        survey = log.read(config.topics, image_sink=(lambda *a: None) if decode else None)
    data = LogData(info, survey, ())
    trajectory = S.dead_reckoning(data, config)
    return S.camera(data, trajectory, config), trajectory


@pytest.fixture(scope="module")
def wl_log(tmp_path_factory):
    return write_log(tmp_path_factory.mktemp("wl") / "wl.mcap", "mcap", water_linked_log())


@pytest.fixture(scope="module")
def cam_log(tmp_path_factory):
    return write_log(tmp_path_factory.mktemp("cam") / "cam.mcap", "mcap", camera_log())


def test_water_linked_altitude_sets_the_scene_depth(wl_log):
    """The DVL says 2.3 m: C_thresh = 2 * 2.3 * tan(20 deg) = 1.67430 m (not the 1.5 m default's
    1.09 m); sigma_h from the IMU's yaw covariance (2 deg)."""
    cam, traj = _camera(wl_log, AnalysisConfig(log=wl_log))
    assert cam.scene_depth_m == pytest.approx(2.3) and "median altitude" in cam.scene_depth_source
    assert cam.c_thresh_m == pytest.approx(2 * 2.3 * math.tan(math.radians(20)), rel=1e-12)
    assert cam.fov_deg == 40.0 and cam.fov_source.startswith("default 40 deg (the log has no sensor_msgs/CameraInfo")
    assert cam.mount_yaw_deg == 0.0 and "no /tf_static" in cam.mount_yaw_source
    np.testing.assert_allclose(traj.graph.compass_sigma, math.radians(2.0))
    assert cam.model.sigma_h == pytest.approx(math.radians(2.0))
    src = cam.model_sources
    assert src["sigma_h"].startswith("yaw covariance of /modem/imu at 5 of 5 nodes (median 2 deg")
    # pings 6 and 8 carry a covariance (31 of 33 valid): the model's sigma_v on the others
    assert src["sigma_v"].startswith("velocity covariance of /dvl/data on 2 of 31 valid pings")
    assert src["sigma_c0"].startswith("default 1 deg") and src["gamma_exponent"].startswith("default 5")


def test_options_replace_what_the_log_says(wl_log):
    cfg = AnalysisConfig(log=wl_log, camera=CameraConfig(fov_deg=60.0, scene_depth_m=1.0, mount_yaw_deg=-270.0),
                         model=ModelConfig(sigma_v_mps=0.02, sigma_h_deg=0.5, camera_sigma0_deg=2.0,
                                           gamma_exponent=3.0))
    cam, traj = _camera(wl_log, cfg)
    assert (cam.fov_deg, cam.fov_source) == (60.0, "option --fov")
    assert cam.scene_depth_source == "option --scene-depth"
    assert cam.c_thresh_m == pytest.approx(2 * math.tan(math.radians(30)), rel=1e-12)
    assert (cam.mount_yaw_deg, cam.mount_yaw_source) == (90.0, "option --camera-yaw")   # -270 wraps to 90
    np.testing.assert_allclose(traj.graph.compass_sigma, math.radians(0.5))
    m = cam.model
    assert (m.sigma_v, m.sigma_c0, m.gamma_exponent) == (0.02, pytest.approx(math.radians(2.0)), 3.0)
    assert m.sigma_h == pytest.approx(math.radians(0.5))
    assert all(v.startswith("option --") for v in cam.model_sources.values())
    assert traj.stats["dvl_message_cov_used"] == 0           # --sigma-v replaces the messages' covariance


def test_camera_info_of_a_90_degree_lens_and_a_mount_on_tf_static(cam_log):
    """CameraInfo f_x = 16 px at 32 px: FOV = 2 atan(32 / 32) = 90 deg, so at a 2 m scene depth
    C_thresh = 2 * 2 * tan(45 deg) = 4 m; /tf_static puts image +u at 90 deg from body forward."""
    cam, _ = _camera(cam_log, AnalysisConfig(log=cam_log, camera=CameraConfig(scene_depth_m=2.0)))
    assert cam.fov_deg == pytest.approx(90.0, abs=1e-9)
    assert cam.fov_source.startswith("CameraInfo /camera/camera_info (same namespace /camera as "
                                     "/camera/image/compressed): 2 atan(W / 2 f_x) with W = 32 px, f_x = 16 px")
    assert cam.c_thresh_m == pytest.approx(4.0, rel=1e-12)
    assert cam.mount_yaw_deg == pytest.approx(90.0, abs=1e-9) and cam.mount_yaw_rad == pytest.approx(math.pi / 2)
    assert cam.mount_yaw_source.startswith("/tf_static base_link -> cam_optical: image +u at 90 deg")
    assert cam.warnings == ()


def test_camera_info_that_does_not_fit_the_images(tmp_path):
    log = camera_log()
    for _t, v in log[3][2]:          # CameraInfo says 48x24, the images are 32x24
        v["width"] = 48
    p = write_log(tmp_path / "aspect.mcap", "mcap", log)
    cam, _ = _camera(p, AnalysisConfig(log=p, camera=CameraConfig(scene_depth_m=2.0)), decode=True)
    assert cam.fov_deg == pytest.approx(2 * math.degrees(math.atan(48 / 32)))
    assert any("CameraInfo is 48x24 px but the images are 32x24" in w for w in cam.warnings)
    log = camera_log()
    for _t, v in log[3][2]:
        v["k"] = [0.0] * 9          # an uncalibrated camera publishes zeros
    p = write_log(tmp_path / "uncal.mcap", "mcap", log)
    cam, _ = _camera(p, AnalysisConfig(log=p, camera=CameraConfig(scene_depth_m=2.0)))
    assert cam.fov_deg == 40.0 and "unusable" in cam.fov_source
    assert any("uncalibrated" in w and "--fov" in w for w in cam.warnings)


def test_a_mount_that_is_not_an_optical_frame(tmp_path):
    """A frame whose z axis is not the optical axis pointing down is not trusted for the yaw."""
    log = camera_log()
    x, y, z, w = (float(v) for v in Rotation.from_euler("y", math.pi / 2).as_quat())
    log[4][2][0][1]["transforms"][0]["transform"]["rotation"] = {"x": x, "y": y, "z": z, "w": w}
    p = write_log(tmp_path / "sideways.mcap", "mcap", log)
    cam, _ = _camera(p, AnalysisConfig(log=p, camera=CameraConfig(scene_depth_m=2.0)))
    assert cam.mount_yaw_deg == 0.0 and "not a downward optical frame" in cam.mount_yaw_source
    assert any("90 deg from straight down" in w and "--camera-yaw" in w for w in cam.warnings)


def test_configuration_is_validated_with_field_names():
    for make, field in ((lambda: CameraConfig(mount_yaw_deg=math.nan), "mount_yaw_deg"),
                        (lambda: ModelConfig(sigma_v_mps=0.0), "sigma_v_mps"),
                        (lambda: ModelConfig(sigma_h_deg=-1.0), "sigma_h_deg"),
                        (lambda: ModelConfig(camera_sigma0_deg=math.inf), "camera_sigma0_deg"),
                        (lambda: ModelConfig(gamma_exponent=-0.5), "gamma_exponent"),
                        (lambda: AnalysisConfig(log=Path("x"), node_period_s=0.0), "node_period_s")):
        with pytest.raises(ConfigError) as e:
            make()
        assert e.value.field == field
