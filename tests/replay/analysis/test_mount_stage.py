"""The camera mount measured by the links (the `camera mount` stage, crlb.mount) on simulated
missions whose camera is mounted at a known yaw and whose log has no /tf_static: the report
gives the simulated mount within its sigma, and the run warns when the mount assumed (the
default 0, or a wrong --camera-yaw) is more than 3 sigma from it, and not when it is right."""
from __future__ import annotations

import pytest

from replay import AnalysisConfig, OutputConfig, analyse
from replay.analysis.config import CameraConfig
from replay.sim.mission import MissionConfig
from replay.sim.writers import write_mission

pytestmark = pytest.mark.e2e

MOUNT_DEG = 12.0


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("mount") / "mounted.mcap"
    write_mission(MissionConfig(nodes=120, line_length=5.0, h=0.5, image_size=(320, 240), camera_yaw_deg=MOUNT_DEG,
                                seed=6), path)
    return path


def measured(log, tmp_path, yaw: float | None) -> tuple[dict, list[str]]:
    out = analyse(AnalysisConfig(log=log, camera=CameraConfig(mount_yaw_deg=yaw), mosaic_resolution_m=None),
                  OutputConfig(out_dir=tmp_path, record=False, png=False, quiet=True))
    rep = out.report
    assert rep["stages"]["camera mount"] == {"status": "ok"}
    return rep["camera"], [w for w in rep["warnings"] if w.startswith("camera mount")]


@pytest.mark.parametrize("assumed", [None, 4.0])
def test_a_wrong_mount_is_measured_and_warned_about(log, tmp_path, assumed: float | None) -> None:
    camera, warnings = measured(log, tmp_path, assumed)
    m = camera["mount_yaw_measured"]
    assert camera["mount_yaw_deg"] == (assumed or 0.0)
    assert abs(m["deg"] - MOUNT_DEG) < 3 * m["sigma_deg"] and m["sigma_deg"] < 0.5
    assert m["offset_from_assumed_deg"] == pytest.approx(m["deg"] - (assumed or 0.0), abs=1e-9)
    assert m["disagrees"] and len(warnings) == 1
    assert f"--camera-yaw {m['deg']:.1f}" in warnings[0]


def test_the_right_mount_is_not_warned_about(log, tmp_path) -> None:
    camera, warnings = measured(log, tmp_path, MOUNT_DEG)
    m = camera["mount_yaw_measured"]
    assert abs(m["deg"] - MOUNT_DEG) < 3 * m["sigma_deg"]
    assert not m["disagrees"] and warnings == []
