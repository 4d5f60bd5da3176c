"""A worker killed in the middle of a batch: the scheduler runs its mission again on a worker
that lives, the campaign completes, and the lost attempt leaves no temporary file behind.
Worker processes (the only test here that needs them: a thread cannot be killed)."""
from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time

import pytest

from replay import cli

from mission_logs import small_mission

pytestmark = pytest.mark.e2e


def test_killed_worker_mission_is_retried(tmp_path):
    from distributed import Client, LocalCluster

    logs = [small_mission(tmp_path / f"dive{k}.mcap", seed=k, nodes=30) for k in range(3)]
    out = tmp_path / "campaign"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        result: list[int] = []
        run = threading.Thread(target=lambda: result.append(cli.main(
            ["batch", *map(str, logs), "--out", str(out), "--scheduler", cluster.scheduler_address, "--quiet",
             "--no-png", "--rrd-images", "none"])))
        run.start()
        victim, mission = None, None
        deadline = time.monotonic() + 120
        while victim is None and time.monotonic() < deadline and run.is_alive():
            for worker, keys in client.processing().items():
                missions = [k for k in keys if str(k).startswith("mission-")]
                if missions:
                    victim, mission = worker, missions[0]
                    break
            time.sleep(0.02)
        assert victim is not None, "no mission was seen running"
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)             # mid-mission: a mission of 30 images runs for seconds
        run.join(timeout=240)
        assert not run.is_alive()
    assert result == [0]
    doc = json.loads((out / "campaign.json").read_text())
    assert [(m["mission"], m["status"]) for m in doc["missions"]] == [(f"dive{k}", "ok") for k in range(3)]
    name = str(mission).split("-", 2)[2]
    assert name in {"dive0", "dive1", "dive2"}
    for k in range(3):
        files = sorted(p.name for p in (out / f"dive{k}").iterdir())
        assert files == sorted(f"dive{k}.{s}" for s in ("report.json", "nodes.csv", "waypoints.csv", "rrd",
                                                         "mosaic.png", "mosaic.pgw")), files
