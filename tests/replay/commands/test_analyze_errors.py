"""Bad inputs through the real command (docs/exit-codes.md): one-line message,
the right code, no traceback, nothing written over an input."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from replay.logs import types as T

from log_fixtures import basic_log, navigation_log, write_log
from repo import ROOT, SAMPLE

pytestmark = pytest.mark.e2e


def run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "replay.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def assert_clean_error(p: subprocess.CompletedProcess, code: int, *needles: str) -> None:
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr          # one line
    for n in needles:
        assert n in p.stderr, (n, p.stderr)


def test_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    assert_clean_error(run(missing, "--out", tmp_path), 3, "nope.mcap")
    assert not any(tmp_path.iterdir())


def test_corrupt_file(tmp_path: Path) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(os.urandom(4096))
    assert_clean_error(run(bad, "--out", tmp_path / "out"), 3, "junk.mcap")
    assert not (tmp_path / "out" / "junk.report.json").exists()


def test_no_dvl_topic(tmp_path: Path) -> None:
    log = [t for t in basic_log(n_img=6) if t[0] != "/dvl"]
    path = write_log(tmp_path / "nodvl.mcap", "mcap", log)
    p = run(path, "--out", tmp_path / "out")
    assert_clean_error(p, 4)
    assert "dvl" in p.stderr.lower()


@pytest.mark.parametrize("fmt,name", [("ros1", "empty.bag"), ("mcap-ros1", "empty.mcap")])
def test_an_image_topic_without_images_exits_4_with_the_node_period_hint(tmp_path: Path, fmt: str,
                                                                          name: str) -> None:
    """A camera driver that was started but never published: the topic is in the log (these
    writers declare it), with no message. As a log without a camera topic: exit 4, and the
    message says how to analyse the navigation alone."""
    log = navigation_log(duration_s=5.0) + [("/camera/image_raw", T.IMAGE, [])]
    path = write_log(tmp_path / name, fmt, log)
    p = run(path, "--out", tmp_path / "out")
    assert_clean_error(p, 4, "/camera/image_raw", "holds no image", "--node-period S", "--images TOPIC")
    assert not (tmp_path / "out" / f"{path.stem}.report.json").exists()


def test_unwritable_out(tmp_path: Path) -> None:
    log = tmp_path / "mission.mcap"
    shutil.copy(SAMPLE, log)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    # A directory below a regular file cannot be created, even by root.
    assert_clean_error(run(log, "--out", blocker / "sub"), 5, "--out")
    if os.geteuid() != 0:       # permission bits do not stop root
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            assert_clean_error(run(log, "--out", ro), 5)
        finally:
            ro.chmod(0o755)


def test_output_over_input_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "mission.mcap"
    shutil.copy(SAMPLE, log)
    before = log.read_bytes()
    p = run(log, "--rrd", log, "--out", tmp_path, "--no-png")
    assert_clean_error(p, 5, "input")
    assert log.read_bytes() == before


def test_unknown_option() -> None:
    assert_clean_error(run(SAMPLE, "--no-such-option"), 2, "--no-such-option")


@pytest.mark.parametrize("args", [("--fov", "-5"), ("--fov", "200"), ("--scene-depth", "0"),
                                  ("--frame", "xyz"), ("--suggest-max-std", "abc")])
def test_bad_values(args: tuple[str, str]) -> None:
    assert_clean_error(run(SAMPLE, *args), 2, args[0])


def test_truncated_log_is_analysed_up_to_the_damage(tmp_path: Path) -> None:
    import json

    log = tmp_path / "cut.mcap"
    log.write_bytes(SAMPLE.read_bytes()[:2_400_000])      # about 60 % of the sample
    p = run(log, "--out", tmp_path, "--no-rrd", "--no-png", "--quiet")
    assert p.returncode == 0, p.stderr
    rep = json.loads((tmp_path / "cut.report.json").read_text())
    assert any("truncated" in w for w in rep["warnings"])
    assert 50 < rep["flown"]["nodes"] < 200


def test_out_inside_a_ros2_bag_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_log(bag, "ros2", basic_log(n_img=6))
    before = sorted(p.name for p in bag.iterdir())
    assert_clean_error(run(bag, "--out", bag), 5, "input")
    assert sorted(p.name for p in bag.iterdir()) == before


def _main_exit(capsys, *argv: object) -> tuple[int, str]:
    """Run the command line in-process: (exit code, stderr)."""
    from replay.cli import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:                   # argparse's own exit
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("args", [
    ("--sigma-v", "-1"), ("--sigma-v", "abc"), ("--sigma-h", "0"), ("--camera-sigma0", "inf"),
    ("--gamma-exponent", "-2"), ("--camera-yaw", "nan"), ("--camera-yaw", "north"), ("--node-period", "0"),
    ("--node-period", "-5"), ("--dvl", "/dvl/data:"), ("--dvl", ":velocity"), ("--dvl", "/dvl/data:velocity..x"),
])
def test_bad_values_of_the_new_options(capsys, args: tuple[str, str]) -> None:
    code, err = _main_exit(capsys, SAMPLE, *args, "--no-rrd", "--no-png", "--quiet")
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and args[0] in lines[0] and "Traceback" not in err


def test_dvl_field_path_that_the_type_lacks(tmp_path: Path) -> None:
    p = run(SAMPLE, "--dvl", "/dvl/data:velocity.mean", "--out", tmp_path, "--no-rrd", "--no-png", "--quiet")
    assert_clean_error(p, 2, "--dvl /dvl/data:velocity.mean", "has no field 'mean'",
                       "x/y/z fields of marine_acoustic_msgs/msg/Dvl: velocity")
    assert not any(tmp_path.iterdir())
    p = run(SAMPLE, "--dvl", "/nope:velocity", "--out", tmp_path, "--no-rrd", "--no-png", "--quiet")
    assert_clean_error(p, 2, "--dvl /nope: no such topic")
