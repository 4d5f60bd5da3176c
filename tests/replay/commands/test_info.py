"""`survey-replay info` as a subprocess: output, --json, and every bad input (exit code, one line,
no traceback)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from replay.logs import types as T

from log_fixtures import T0, basic_log, header, write_log

pytestmark = pytest.mark.e2e


def _info(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "replay.cli", "info", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def _one_line_error(r, code: int, *needles: str) -> None:
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("survey-replay: error:"), r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("info")
    log = basic_log(n_img=5)
    log.append(("/odom", T.ODOM, [(T0 + k * 500_000_000, {"header": header(T0 + k * 500_000_000)})
                                  for k in range(3)]))
    return {"mcap": write_log(d / "m.mcap", "mcap", log, chunk_size=1024),
            "ros1": write_log(d / "m.bag", "ros1", log),
            "ros2": write_log(d / "bag2", "ros2", log), "dir": d}


def test_table(logs):
    r = _info(logs["mcap"])
    assert r.returncode == 0, r.stderr
    out = r.stdout
    for s in ("format:   mcap", "/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
              "dvl+altitude", "heading", "images", "duration: 4.950 s", "2023-11-14T22:13:20"):
        assert s in out, s
    # two DVL candidates (Dvl and Odometry): the choice is explained
    assert "note: dvl: chose /dvl" in out


@pytest.mark.parametrize("kind", ["mcap", "ros1", "ros2"])
def test_json(logs, kind):
    r = _info(logs[kind], "--json")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert j["schema"] == "survey-replay/info/1"
    assert j["format"] == {"mcap": "mcap", "ros1": "ros1", "ros2": "ros2"}[kind]
    assert j["roles"] == {"dvl": "/dvl", "heading": "/imu", "images": "/camera/image/compressed",
                          "altitude": "/dvl", "ground_truth": None, "navsat": None, "depth": None, "camera_info": None,
                          "tf_static": None}
    assert j["missing_roles"] == [] and j["missing_hints"] == {}
    topics = {t["name"]: t for t in j["topics"]}
    # counts as written: 5 s of DVL at 5 Hz, heading at 10 Hz, 5 images, 3 odometry
    assert [topics[n]["count"] for n in ("/dvl", "/imu", "/camera/image/compressed", "/odom")] \
        == [25, 50, 5, 3]
    assert j["duration_s"] == pytest.approx(4.95)  # first DVL at 0 s, last heading at 4.95 s
    assert topics["/imu"]["rate_hz"] == pytest.approx(49 / 4.95)
    assert topics["/odom"]["role"] is None
    assert j["start_ns"] == T0 and j["message_count"] == 83
    if kind == "ros2":
        assert j["storage"] == "sqlite3"


def test_bad_inputs(logs, tmp_path):
    d = tmp_path
    _one_line_error(_info(d / "missing.mcap"), 3, "missing.mcap", "no such file")
    (d / "notabag").mkdir()
    _one_line_error(_info(d / "notabag"), 3, "notabag", "not a ROS 2 bag")
    (d / "empty.mcap").write_bytes(b"")
    _one_line_error(_info(d / "empty.mcap"), 3, "empty.mcap", "empty")
    (d / "random.mcap").write_bytes(np.random.default_rng(0).bytes(4096))
    _one_line_error(_info(d / "random.mcap"), 3, "random.mcap", "not an MCAP")
    (d / "notes.txt").write_text("hello\n")
    _one_line_error(_info(d / "notes.txt"), 3, "notes.txt", "unsupported")
    (d / "random.bag").write_bytes(np.random.default_rng(1).bytes(4096))
    _one_line_error(_info(d / "random.bag"), 3, "random.bag", "not a ROS 1 bag")
    # a ROS 1 bag cut before its first message (inside the first chunk's header, after the
    # 4 KiB bag header): nothing to read -> exit 3 with advice
    data = logs["ros1"].read_bytes()
    (d / "cut.bag").write_bytes(data[:13 + 4096 + 20])
    _one_line_error(_info(d / "cut.bag"), 3, "cut.bag", "reindex")


def test_truncated_bag_warns(logs, tmp_path):
    """A ROS 1 bag cut in half has lost its index: its records are scanned up to the cut."""
    data = logs["ros1"].read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    r = _info(cut, "--json")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert any("index is missing or damaged" in w and "rosbag reindex" in w for w in j["warnings"])
    assert 0 < j["message_count"] < 83 and j["format"] == "ros1"



@pytest.mark.parametrize("drop,missing", [("/dvl", ["dvl"]), ("/camera/image/compressed", ["images"]),
                                          ("both", ["dvl", "images"])])
def test_missing_roles_exit_0(tmp_path, drop, missing):
    """`info` describes every readable log and exits 0; it says which roles an analysis would
    lack, and what to do (like `mcap info`, only the analysis exits 4)."""
    gone = {"/dvl", "/camera/image/compressed"} if drop == "both" else {drop}
    p = write_log(tmp_path / "part.mcap", "mcap", [t for t in basic_log(n_img=2) if t[0] not in gone])
    r = _info(p)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "/imu" in r.stdout
    for m in missing:
        assert f"missing: no {m} topic detected" in r.stdout
    if "images" in missing:
        assert "--node-period S" in r.stdout
    j = json.loads(_info(p, "--json").stdout)
    assert j["missing_roles"] == missing and set(j["missing_hints"]) == set(missing)


def test_truncated_mcap_warns(logs, tmp_path):
    data = logs["mcap"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.4)])
    r = _info(cut, "--json")
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)
    assert any("truncated" in w for w in j["warnings"])
    assert 0 < j["message_count"] < 83
