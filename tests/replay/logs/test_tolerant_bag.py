"""A bag with one damaged type definition: rosbags' AnyReader refuses all of it; survey-replay
leaves out the damaged topic with a warning naming it and reads the rest (replay.logs.tolerant_bag).
The damage is made by hand in files written by rosbags: a definition that no longer parses
(ROS 1 connection records) and one that parses but no longer matches its digest (a ROS 2
`.db3`'s message_definitions row)."""
from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader, AnyReaderError

from replay.logs.logfile import open_log

from log_fixtures import T0, basic_log, header, write_log

SIDE = "/sonar/temperature"


def _log() -> list:
    temps = [(T0 + k * 500_000_000, {"header": header(T0 + k * 500_000_000), "temperature": 9.5,
                                      "variance": 0.01}) for k in range(8)]
    return [*basic_log(), (SIDE, "sensor_msgs/msg/Temperature", temps)]


def _damaged_ros1(path: Path) -> Path:
    write_log(path, "ros1", _log())
    data = path.read_bytes()
    assert data.count(b"float64 temperature") == 2          # the connection record, twice
    path.write_bytes(data.replace(b"float64 temperature", b"flo@t64 temperature"))
    return path


def _damaged_ros2(path: Path) -> Path:
    write_log(path, "ros2", _log())
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        n = con.execute("UPDATE message_definitions SET encoded_message_definition = "
                        "replace(encoded_message_definition, 'float64 variance', 'float32 variance') "
                        "WHERE topic_type = 'sensor_msgs/msg/Temperature'").rowcount
    assert n == 1
    return path


@pytest.mark.e2e
@pytest.mark.parametrize("fmt, damage, why", [("ros1", _damaged_ros1, "Error"),
                                              ("ros2", _damaged_ros2, "digest")])
def test_damaged_definition_loses_its_topic_not_the_bag(tmp_path, fmt, damage, why):
    clean = write_log(tmp_path / ("clean.bag" if fmt == "ros1" else "clean"), fmt, _log())
    bad = damage(tmp_path / ("bad.bag" if fmt == "ros1" else "bad"))
    with pytest.raises(AnyReaderError):                      # what this reader works around
        AnyReader([bad]).open()
    with open_log(clean) as log:
        want = log.read()
        want_topics = {t.name for t in log.info().topics}
    with open_log(bad) as log:
        info = log.info()
        got = log.read()
    assert want_topics - {t.name for t in info.topics} == {SIDE}
    note = [w for w in got.warnings if SIDE in w]
    assert len(note) == 1 and "type definition of sensor_msgs/msg/Temperature is damaged" in note[0]
    assert why in note[0] and str(bad) in note[0]
    # Everything else is read as from the clean bag.
    np.testing.assert_array_equal(got.dvl.velocity, want.dvl.velocity)
    np.testing.assert_array_equal(got.heading.yaw, want.heading.yaw)
    np.testing.assert_array_equal(got.image_t, want.image_t)
