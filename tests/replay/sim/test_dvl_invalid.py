"""Invalid DVL pings in a simulated mission (`MissionConfig.dvl_invalid_fraction`, `simulate
--dvl-invalid`): the share asked for, written as a driver writes a lost bottom lock (invalid
flag, two good beams, a garbage velocity), read back invalid, and every other sample that of
the same seed without them."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from replay.errors import ConfigError
from replay.logs.logfile import open_log
from replay.sim.mission import MissionConfig, plan_mission
from replay.sim.writers import write_mission

SMALL: dict[str, Any] = dict(nodes=12, line_length=2.0, d=0.3, h=0.5, image_size=(64, 48), seed=3)


def test_the_share_of_pings_is_invalid_and_the_rest_of_the_seed_unchanged() -> None:
    clean = plan_mission(MissionConfig(**SMALL))
    dirty = plan_mission(MissionConfig(**SMALL, dvl_invalid_fraction=0.15))
    assert clean.dvl_valid is None and dirty.dvl_valid is not None
    k = len(clean.dvl_t)
    bad = ~dirty.dvl_valid
    assert bad.sum() == round(0.15 * k)
    np.testing.assert_array_equal(dirty.dvl_t, clean.dvl_t)
    np.testing.assert_array_equal(dirty.dvl_velocity[~bad], clean.dvl_velocity[~bad])
    np.testing.assert_array_equal(dirty.imu_yaw, clean.imu_yaw)
    np.testing.assert_array_equal(dirty.img_pose, clean.img_pose)
    # garbage: nothing like the 0.2 m/s flown (uniform in +-5 m/s per axis, or -32.768)
    err = np.linalg.norm(dirty.dvl_velocity[bad] - clean.dvl_velocity[bad], axis=1)
    assert np.median(err) > 1.0


def test_invalid_pings_are_read_back_invalid(tmp_path) -> None:
    path = write_mission(MissionConfig(**SMALL, dvl_invalid_fraction=0.2), tmp_path / "m.mcap").path
    plan = plan_mission(MissionConfig(**SMALL, dvl_invalid_fraction=0.2))
    with open_log(path) as log:
        survey = log.read(images=False)
    np.testing.assert_array_equal(np.asarray(survey.dvl.valid, bool), plan.dvl_valid)


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan")])
def test_the_fraction_is_checked(value: float) -> None:
    with pytest.raises(ConfigError, match="dvl_invalid_fraction"):
        MissionConfig(**SMALL, dvl_invalid_fraction=value)
