"""The command-line dispatcher: exit codes of docs/exit-codes.md through the real entry point."""
from __future__ import annotations

import subprocess
import sys

import pytest

from replay.cli import main, normalise_argv

pytestmark = pytest.mark.e2e


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "replay.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_log_path_alone_means_analyze():
    assert normalise_argv(["mission.mcap", "--no-rrd"]) == ["analyze", "mission.mcap", "--no-rrd"]
    assert normalise_argv(["info", "x.bag"]) == ["info", "x.bag"]
    assert normalise_argv(["--version"]) == ["--version"]


def test_version_and_help_exit_zero():
    r = run_cli("--version")
    assert r.returncode == 0 and "survey-replay" in r.stdout
    r = run_cli("--help")
    assert r.returncode == 0
    for command in ("analyze", "info", "design", "simulate"):
        assert command in r.stdout


def test_no_arguments_is_a_usage_error(capsys):
    assert main([]) == 2


@pytest.mark.parametrize("args", [["design", "--no-such-option"], ["info"]])
def test_usage_errors_exit_2_in_one_line(args):
    r = run_cli(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "error" in r.stderr


def test_closed_stdout_pipe_is_not_a_traceback():
    # `survey-replay --help | head -1`: the reader closes the pipe early.
    r = subprocess.run(f"{sys.executable} -m replay.cli info --help | head -c 10", shell=True,
                       capture_output=True, text=True, timeout=60)
    assert "Traceback" not in r.stderr
