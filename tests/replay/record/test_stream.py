"""The recording stream's import of the Rerun SDK: its allocator gives freed memory back, a
setting the user made in the environment wins, and the environment is left as it was.
Measured in fresh interpreters (mimalloc reads its options when the SDK's library loads), on
the resident anonymous memory that logging a large survey's links and ellipses leaves behind
once flushed to the file."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from replay.record.stream import RERUN_ALLOCATOR_ENV

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")

# Logs what the recorder logs for a survey of N nodes (static link segments re-sent as the set
# grows, one static set of ellipse strips), flushes it to a file and prints the anonymous RSS
# it left behind (MB), with the allocator settings the SDK ran with.
CHILD = """
import ctypes, json, os, sys
import numpy as np
from replay.record.stream import RERUN_ALLOCATOR_ENV, import_rerun

def anon_mb():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("RssAnon:")) / 1024

n, path = int(sys.argv[1]), sys.argv[2]
rr = import_rerun()
rng = np.random.default_rng(0)
pos = rng.random((n, 2)) * 100
links = rng.integers(0, n, (6 * n, 2))
strips = [pos[i] + rng.random((33, 2)) for i in range(n)]
rec = rr.RecordingStream("test")
rec.set_sinks(rr.FileSink(path))
rec.log("warm", rr.Points2D([[0.0, 0.0]]), static=True)
rec.flush(timeout_sec=30)
ctypes.CDLL("libc.so.6").malloc_trim(0)
before = anon_mb()
count = 32
while count < len(links):
    seg = np.stack([pos[links[:count, 0]], pos[links[:count, 1]]], axis=1)
    rec.log("links", rr.LineStrips2D(seg, radii=0.004), static=True)
    count = int(count * 1.25) + 1
rec.log("ellipses", rr.LineStrips2D(strips, radii=0.006), static=True)
rec.flush(timeout_sec=30)
ctypes.CDLL("libc.so.6").malloc_trim(0)
print(json.dumps({"retained_mb": anon_mb() - before,
                  "env": {k: os.environ.get(k) for k in RERUN_ALLOCATOR_ENV}}))
"""


def retained(tmp_path: Path, env: dict[str, str]) -> dict:
    """The child's figures, and the mimalloc options its SDK started with (MIMALLOC_VERBOSE
    prints them as the library loads); skips where the SDK does not allocate with mimalloc."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MIMALLOC_")}
    root = Path(__file__).resolve().parents[3]
    p = subprocess.run([sys.executable, "-c", CHILD, "60000", str(tmp_path / "r.rrd")],
                       env={**clean, **env, "MIMALLOC_VERBOSE": "1", "PYTHONPATH": str(root)},
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    options = dict(re.findall(r"option '(\w+)': (-?\d+)", p.stderr))
    if "purge_delay" not in options:
        pytest.skip("this rerun-sdk's library does not allocate with mimalloc")
    return {**json.loads(p.stdout.strip().splitlines()[-1]), "options": options}


@pytest.mark.e2e
def test_the_sdk_gives_freed_memory_back_and_a_users_setting_is_kept(tmp_path: Path) -> None:
    ours = retained(tmp_path, {})
    assert ours["env"] == dict.fromkeys(RERUN_ALLOCATOR_ENV)   # set for the import only
    assert (ours["options"]["purge_delay"], ours["options"]["allow_thp"]) == ("0", "0")
    user = {"MIMALLOC_PURGE_DELAY": "1000", "MIMALLOC_ALLOW_THP": "1"}   # mimalloc's own defaults
    theirs = retained(tmp_path, user)
    assert theirs["env"] == user                               # not overridden
    assert (theirs["options"]["purge_delay"], theirs["options"]["allow_thp"]) == ("1000", "1")
    # With mimalloc's defaults the SDK (rerun-sdk 0.46) keeps what it freed resident: 106-128 MB
    # here, against 29 MB with the settings. A later SDK that frees better need not fail this.
    if theirs["retained_mb"] > 50:
        assert ours["retained_mb"] < 0.5 * theirs["retained_mb"]
