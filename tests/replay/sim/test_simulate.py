"""`survey-replay simulate`: the same mission in MCAP / ROS 1 bag / ROS 2 bag, read back with the
libraries themselves (mcap + mcap_ros2 decoder, rosbags AnyReader), checked against hand-derived
geometry and sensor physics; the committed sample is reproducible; bad options exit 2."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from replay.cli import main as cli_main
from replay.logs.types import MARINE_DVL_MSG as DVL_MSG
from replay.sim.seabed import metres_per_pixel

from repo import ROOT, SAMPLE

pytestmark = pytest.mark.e2e

RERUN = Path(sys.executable).parent / "rerun"

# A small, fast mission: L = 3 m, h = 0.5 m, d = 0.25 m, 40 images of 192x144 px.
D, H, L, SPEED, N, Z, FOV = 0.25, 0.5, 3.0, 0.25, 40, 1.0, 40.0
W, HPX = 192, 144
RECT = (1.0, 0.3, 2.2, 0.8)   # covers part of the second trackline (y = 0.5)
ARGS = ["--nodes", str(N), "--d", str(D), "--h", str(H), "--line-length", str(L), "--speed", str(SPEED),
        "--scene-depth", str(Z), "--fov", str(FOV), "--image-size", f"{W}x{HPX}", "--jpeg-quality", "85",
        "--featureless", ",".join(map(str, RECT)), "--seed", "5", "--quiet"]
TOPIC_DVL, TOPIC_IMU = "/dvl/data", "/imu/data"
TOPIC_IMG, TOPIC_GT = "/camera/image_raw/compressed", "/ground_truth/pose"


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _extract(messages) -> dict:
    """Per topic: log times, header stamps and the values compared across formats."""
    out: dict = {t: {"log": [], "stamp": [], "val": []} for t in (TOPIC_DVL, TOPIC_IMU, TOPIC_IMG, TOPIC_GT)}
    for topic, log_time, msg in messages:
        rec = out[topic]
        rec["log"].append(log_time)
        rec["stamp"].append(_stamp(msg))
        if topic == TOPIC_DVL:
            rec["val"].append((msg.velocity.x, msg.velocity.y, msg.velocity.z, msg.altitude,
                               msg.velocity_covar[0], msg.num_good_beams, bool(msg.beam_velocities_valid)))
        elif topic == TOPIC_IMU:
            rec["val"].append((_yaw(msg.orientation), msg.orientation_covariance[0],
                               msg.orientation_covariance[8], msg.angular_velocity.z))
        elif topic == TOPIC_IMG:
            rec["val"].append((msg.format, bytes(msg.data)))
        else:
            p = msg.pose.position
            rec["val"].append((p.x, p.y, p.z, _yaw(msg.pose.orientation)))
    return out


def _read_mcap(path: Path) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return _extract((ch.topic, m.log_time, dec) for _, ch, m, dec in reader.iter_decoded_messages())


def _read_rosbags(path: Path) -> dict:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return _extract((c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages())


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sim")
    paths = {"mcap": d / "m.mcap", "ros1": d / "m.bag", "ros2": d / "m_ros2"}
    for fmt, p in paths.items():
        assert cli_main(["simulate", str(p), "--format", fmt, *ARGS]) == 0
    return paths


@pytest.fixture(scope="module")
def decoded(logs) -> dict[str, dict]:
    return {"mcap": _read_mcap(logs["mcap"]), "ros1": _read_rosbags(logs["ros1"]),
            "ros2": _read_rosbags(logs["ros2"]), "mcap_rosbags": _read_rosbags(logs["mcap"])}


def test_counts_rates_and_stamps(decoded) -> None:
    m = decoded["mcap"]
    duration = (N - 1) * D / SPEED + 2.0      # sensors run 1 s before and after the images
    assert len(m[TOPIC_IMG]["log"]) == N and len(m[TOPIC_GT]["log"]) == N
    assert abs(len(m[TOPIC_DVL]["log"]) - 5 * duration) <= 1
    assert abs(len(m[TOPIC_IMU]["log"]) - 10 * duration) <= 1
    for topic, period in ((TOPIC_DVL, 0.2), (TOPIC_IMU, 0.1), (TOPIC_IMG, D / SPEED), (TOPIC_GT, D / SPEED)):
        log = np.array(m[topic]["log"])
        assert np.array_equal(log, np.array(m[topic]["stamp"])), topic      # header stamp == log time
        assert np.allclose(np.diff(log) * 1e-9, period, atol=1e-6), topic
    assert m[TOPIC_GT]["log"] == m[TOPIC_IMG]["log"]
    # The images are bracketed by DVL and heading samples.
    for topic in (TOPIC_DVL, TOPIC_IMU):
        assert m[topic]["log"][0] < m[TOPIC_IMG]["log"][0] and m[topic]["log"][-1] > m[TOPIC_IMG]["log"][-1]


@pytest.mark.parametrize("other", ["ros1", "ros2", "mcap_rosbags"])
def test_same_mission_in_every_format(decoded, other: str) -> None:
    a, b = decoded["mcap"], decoded[other]
    for topic in a:
        assert a[topic]["log"] == b[topic]["log"], topic
        assert a[topic]["stamp"] == b[topic]["stamp"], topic
        assert a[topic]["val"] == b[topic]["val"], topic          # bit-identical values and JPEG bytes


def test_ground_truth_is_the_boustrophedon(decoded) -> None:
    """Hand-derived lawn-mower: nodes every d along the path, turn legs included."""
    gt = np.array([v[:2] for v in decoded["mcap"][TOPIC_GT]["val"]])
    expected = []
    for i in range(N):
        s = i * D
        k, r = int(s // (L + H)), s % (L + H)        # line index, arc length within line + turn
        y0 = k * H
        if r <= L:
            x = r if k % 2 == 0 else L - r
            expected.append((x, y0))
        else:
            expected.append((L if k % 2 == 0 else 0.0, y0 + (r - L)))
    assert np.allclose(gt, np.array(expected), atol=1e-9)
    assert np.allclose([v[2] for v in decoded["mcap"][TOPIC_GT]["val"]], -Z)
    from crlb.survey import boustrophedon

    assert np.allclose(gt, boustrophedon(D, H, N, line_length=L)[:, :2], atol=1e-9)


def test_dvl_and_heading_are_consistent_with_the_ground_truth(decoded) -> None:
    """Integrate the measured body-frame DVL velocity rotated by the measured heading between
    consecutive images on straight tracklines: the error matches the stated 1.2 cm/s noise."""
    m = decoded["mcap"]
    t_dvl = np.array(m[TOPIC_DVL]["log"]) * 1e-9
    v = np.array([r[:2] for r in m[TOPIC_DVL]["val"]])
    t_imu = np.array(m[TOPIC_IMU]["log"]) * 1e-9
    yaw = np.unwrap([r[0] for r in m[TOPIC_IMU]["val"]])
    t_img = np.array(m[TOPIC_GT]["log"]) * 1e-9
    gt = np.array([r[:2] for r in m[TOPIC_GT]["val"]])
    gt_yaw = np.array([r[3] for r in m[TOPIC_GT]["val"]])

    # Heading: IMU vs true yaw at the image times: 1 deg noise, no bias.
    res = np.angle(np.exp(1j * (np.interp(t_img, t_imu, yaw) - gt_yaw)))
    assert abs(np.degrees(res.mean())) < 0.6
    assert 0.4 < np.degrees(res.std()) < 1.4
    # Each DVL sample stands for 0.2 s (samples are 13 ms off the image stamps).
    c, s = np.cos(np.interp(t_dvl, t_imu, yaw)), np.sin(np.interp(t_dvl, t_imu, yaw))
    vw = np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])
    errs = []
    for i in range(N - 1):
        seg = gt[i + 1] - gt[i]
        on_line = abs(seg[1]) < 1e-9 and min(gt[i, 0], gt[i + 1, 0]) > 0 and max(gt[i, 0], gt[i + 1, 0]) < L
        if not on_line:
            continue
        sel = (t_dvl > t_img[i]) & (t_dvl <= t_img[i + 1])
        errs.append(vw[sel].sum(axis=0) * 0.2 - seg)
    errs = np.array(errs)
    assert len(errs) > 20
    expected = 0.012 * math.sqrt(D / SPEED * 0.2)      # sigma_v * sqrt(dt * tau) per axis
    rms = np.sqrt((errs ** 2).mean())
    assert 0.5 * expected < rms < 1.6 * expected, (rms, expected)
    # The current makes the vehicle crab: the body-frame lateral velocity is not zero on average.
    assert np.abs(v[:, 1]).mean() > 0.005


def test_images_follow_the_camera_convention(decoded) -> None:
    """Consecutive images shift by the true body-frame displacement: -bx/mpp in u, +by/mpp in v."""
    m = decoded["mcap"]
    imgs = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED) for _, b in m[TOPIC_IMG]["val"]]
    assert imgs[0].shape == (HPX, W) and imgs[0].dtype == np.uint8
    gt = np.array([r[:2] for r in m[TOPIC_GT]["val"]])
    yaw = np.array([r[3] for r in m[TOPIC_GT]["val"]])
    mpp = metres_per_pixel(Z, math.radians(FOV), W)
    win = cv2.createHanningWindow((W, HPX), cv2.CV_32F)
    # Pairs on a trackline, out of the turns (no rotation between the images), off the sand patch.
    textured = [i for i in range(N - 1) if gt[i, 1] == gt[i + 1, 1]
                and abs(np.angle(np.exp(1j * (yaw[i + 1] - yaw[i])))) < math.radians(1.0) and not
                (RECT[0] - 0.5 < gt[i, 0] < RECT[2] + 0.5 and RECT[1] < gt[i, 1] < RECT[3])]
    checked = 0
    for i in textured[::2]:
        j = i + 1
        dx, dy = gt[j] - gt[i]
        c, s = math.cos(yaw[i]), math.sin(yaw[i])
        bx, by = c * dx + s * dy, -s * dx + c * dy
        (du, dv), resp = cv2.phaseCorrelate(imgs[i].astype(np.float32), imgs[j].astype(np.float32), win)
        assert resp > 0.1, (i, resp)
        assert du == pytest.approx(-bx / mpp, abs=1.5) and dv == pytest.approx(by / mpp, abs=1.5)
        checked += 1
    assert checked >= 8
    # Featureless rectangle: the nodes well inside it have almost no ORB keypoints.
    orb = cv2.ORB_create(500, edgeThreshold=15, patchSize=15)
    inside = [i for i in range(N) if RECT[0] + 0.35 < gt[i, 0] < RECT[2] - 0.35 and abs(gt[i, 1] - 0.5) < 1e-9]
    outside = [i for i in range(N) if gt[i, 1] < 1e-9]
    assert inside and outside
    n_in = max(len(orb.detect(imgs[i], None)) for i in inside)
    n_out = min(len(orb.detect(imgs[i], None)) for i in outside)
    assert n_in <= 5 and n_out > 60, (n_in, n_out)


def test_dvl_definition_stored_in_the_log(logs) -> None:
    from mcap.reader import make_reader

    assert (ROOT / "tests/support/ros_msgs/marine_acoustic_msgs__msg__Dvl.msg").read_text() == DVL_MSG
    with open(logs["mcap"], "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    text = schemas["marine_acoustic_msgs/msg/Dvl"].data.decode()
    assert schemas["marine_acoustic_msgs/msg/Dvl"].encoding == "ros2msg"
    assert "uint8 DVL_MODE_BOTTOM=1" in text and "MSG: geometry_msgs/Vector3" in text
    from rosbags.typesys import Stores, get_typestore

    assert "marine_acoustic_msgs/msg/Dvl" not in get_typestore(Stores.ROS2_HUMBLE).types
    assert (logs["ros2"] / "metadata.yaml").exists()
    assert not [p for p in logs["mcap"].parent.iterdir() if p.name.startswith(".")]   # no temp leftovers


@pytest.mark.skipif(not RERUN.exists(), reason="rerun CLI not installed in the venv")
def test_rerun_accepts_the_mcap(logs) -> None:
    for path in (logs["mcap"], SAMPLE):
        proc = subprocess.run([str(RERUN), "mcap", "check", str(path)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert "ok" in proc.stdout and "/camera/image_raw/compressed" in proc.stdout


def test_sample_is_reproducible_by_its_readme_command(tmp_path) -> None:
    readme = (ROOT / "sample_data" / "README.md").read_text()
    block = readme.split("```")[1]
    argv = block.replace("\\\n", " ").split()
    assert argv[:3] == ["survey-replay", "simulate", "sample_data/mission.mcap"]
    out = tmp_path / "mission.mcap"
    assert cli_main(["simulate", str(out), *argv[3:], "--quiet"]) == 0
    assert out.read_bytes() == SAMPLE.read_bytes()
    assert SAMPLE.stat().st_size < 5_000_000
    m = _read_mcap(SAMPLE)
    assert 150 <= len(m[TOPIC_IMG]["log"]) <= 300


def test_refuses_to_overwrite_without_force(logs, tmp_path) -> None:
    out = tmp_path / "a.mcap"
    out.write_bytes(b"keep me")
    small = ["--nodes", "3", "--image-size", "32x24", "--line-length", "1", "--quiet"]
    assert cli_main(["simulate", str(out), *small]) == 5
    assert out.read_bytes() == b"keep me"
    assert cli_main(["simulate", str(out), *small, "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    # A ROS 2 bag directory is replaced whole with --force; a plain directory never is.
    bag = tmp_path / "bag"
    assert cli_main(["simulate", str(bag), *small]) == 0
    assert cli_main(["simulate", str(bag), *small]) == 5
    assert cli_main(["simulate", str(bag), *small, "--force", "--seed", "2"]) == 0
    assert sorted(p.name for p in bag.iterdir()) == ["bag.db3", "metadata.yaml"]
    plain = tmp_path / "plain"
    plain.mkdir()
    assert cli_main(["simulate", str(plain), *small, "--force"]) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "bag", "plain"]


@pytest.mark.parametrize("extra,option", [
    (["--nodes", "1"], "--nodes"),
    (["--d", "-0.3"], "--d"),
    (["--fov", "190"], "--fov"),
    (["--image-size", "640"], "--image-size"),
    (["--featureless", "3,1,2,4"], "--featureless"),
    (["--current", "0.5,0"], "--current"),
    (["--format", "ros1"], "--format"),
    (["--jpeg-quality", "0"], "--jpeg-quality"),
])
def test_bad_options_exit_2(tmp_path, extra: list[str], option: str) -> None:
    out = tmp_path / "x.mcap"
    proc = subprocess.run([sys.executable, "-m", "replay.cli", "simulate", str(out), *extra],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert option in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("fmt,name", [("mcap", "a.mcap"), ("ros1", "a.bag"), ("ros2", "a")])
def test_failure_midway_leaves_nothing(tmp_path, monkeypatch, fmt: str, name: str) -> None:
    """Atomic output: an error while writing leaves neither OUT nor temporary files."""
    import replay.sim.mission as mission
    import replay.sim.writers as sim

    calls = {"n": 0}
    real = sim.encode_jpeg

    def failing(img, quality):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(img, quality)

    monkeypatch.setattr(sim, "encode_jpeg", failing)
    cfg = mission.MissionConfig(nodes=6, image_size=(32, 24), line_length=1.0)
    with pytest.raises(KeyboardInterrupt):
        sim.write_mission(cfg, tmp_path / name, fmt=fmt)
    assert list(tmp_path.iterdir()) == []


def test_negative_coordinates_parse(tmp_path) -> None:
    from replay.cli import build_parser
    from replay.commands.simulate import config_from_args

    args = build_parser().parse_args(["simulate", str(tmp_path / "x.mcap"), "--featureless", "-3,-1.5,2,4",
                                      "--current", "-0.02,0.01", "--featureless=1,1,2,2"])
    cfg = config_from_args(args)
    assert cfg.featureless == ((-3.0, -1.5, 2.0, 4.0), (1.0, 1.0, 2.0, 2.0))
    assert cfg.current == (-0.02, 0.01)


def test_mounted_camera_images_camera_info_and_tf_static(tmp_path) -> None:
    """--camera-yaw 90: image +u is body port, +v body forward, so moving forward by bx moves the
    content by -bx / mpp in v and a move to port by by moves it -by / mpp in u (docs/camera.md
    with the mount: the camera's displacement in (u, -v) axes is R(-psi) (bx, by) = (by, -bx)).
    --camera-info writes the pinhole K of the FOV; --tf-static the mount, read back by the
    libraries themselves."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from scipy.spatial.transform import Rotation

    out = tmp_path / "mounted.mcap"
    argv = ["--nodes", "16", "--d", str(D), "--line-length", str(L), "--speed", str(SPEED), "--scene-depth", str(Z),
            "--image-size", f"{W}x{HPX}", "--jpeg-quality", "90", "--seed", "2", "--camera-yaw", "90",
            "--camera-info", "--tf-static", "--quiet"]
    assert cli_main(["simulate", str(out), *argv]) == 0
    msgs: dict[str, list] = {}
    with open(out, "rb") as f:
        for _, ch, _, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            msgs.setdefault(ch.topic, []).append(dec)
    info = msgs["/camera/camera_info"]
    assert len(info) == 16 and info[0].header.frame_id == "camera_optical_frame"
    f_px = W / (2 * math.tan(math.radians(FOV / 2)))
    np.testing.assert_allclose(info[0].k, [f_px, 0, (W - 1) / 2, 0, f_px, (HPX - 1) / 2, 0, 0, 1])
    assert (info[0].width, info[0].height, info[0].distortion_model) == (W, HPX, "plumb_bob")
    (tf,) = msgs["/tf_static"]
    chain = {(t.header.frame_id, t.child_frame_id): t.transform.rotation for t in tf.transforms}
    assert set(chain) == {("base_link", "camera_link"), ("camera_link", "camera_optical_frame")}
    q = [Rotation.from_quat([r.x, r.y, r.z, r.w]) for r in chain.values()]
    u_axis = (q[0] * q[1]).apply([1.0, 0.0, 0.0])            # image +u in base_link
    np.testing.assert_allclose(u_axis, [0.0, 1.0, 0.0], atol=1e-12)
    assert msgs["/camera/image_raw/compressed"][0].header.frame_id == "camera_optical_frame"
    imgs = [cv2.imdecode(np.frombuffer(bytes(m.data), np.uint8), cv2.IMREAD_UNCHANGED)
            for m in msgs["/camera/image_raw/compressed"]]
    gt = [(m.pose.position.x, m.pose.position.y, _yaw(m.pose.orientation)) for m in msgs["/ground_truth/pose"]]
    mpp = metres_per_pixel(Z, math.radians(FOV), W)
    win = cv2.createHanningWindow((W, HPX), cv2.CV_32F)
    checked = 0
    for i in range(10):          # the first trackline: 3 m along +x at 0.25 m per image
        (x0, y0, yaw0), (x1, y1, _) = gt[i], gt[i + 1]
        if abs(y1 - y0) > 1e-9:
            continue
        c, s = math.cos(yaw0), math.sin(yaw0)
        bx, by = c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0)
        (du, dv), resp = cv2.phaseCorrelate(imgs[i].astype(np.float32), imgs[i + 1].astype(np.float32), win)
        assert resp > 0.1
        assert du == pytest.approx(-by / mpp, abs=1.5) and dv == pytest.approx(-bx / mpp, abs=1.5)
        checked += 1
    assert checked >= 6


def test_camera_yaw_must_be_finite(tmp_path) -> None:
    proc = subprocess.run([sys.executable, "-m", "replay.cli", "simulate", str(tmp_path / "x.mcap"), "--camera-yaw",
                           "nan"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2 and "--camera-yaw" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
