"""Design sweeps on a dask cluster: the same arrays as the local sweep, cell for cell, and the
command line's --workers / --scheduler (with the one-line error when dask is missing)."""
from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest

from crlb import SensorModel
from crlb.design import sweep
from replay import cli
from replay.distributed.sweep import DaskMap

pytestmark = pytest.mark.e2e

GRID = {"d_values": [0.3, 0.5, 0.8, 1.2], "h_values": [0.3, 0.6, 1.0], "nodes": 40}


def test_sweep_equals_the_local_sweep_exactly(client):
    model = SensorModel(scene_depth=1.0)
    local = sweep(**GRID, model=model, line_length=3.0)
    done = []
    dist = sweep(**GRID, model=model, line_length=3.0, map_fn=DaskMap(client, chunksize=5),
                 progress=lambda k, total: done.append((k, total)))
    for name in ("max_std_m", "max_det_std_m", "mean_std_m", "area_m2", "camera_links"):
        assert np.array_equal(getattr(local, name), getattr(dist, name), equal_nan=True), name
    assert (local.status == dist.status).all()
    assert done[-1] == (12, 12) and [k for k, _ in done] == list(range(1, 13))


def _slow_identity(x: int) -> int:
    time.sleep(0.02 * (6 - x))      # later cells finish first
    return x


def test_results_come_back_in_input_order(client):
    assert list(DaskMap(client, chunksize=1)(_slow_identity, range(6))) == list(range(6))


def test_memory_fit_caps_the_tasks_in_flight(client):
    m = DaskMap(client)
    limits = [w["memory_limit"] for w in client.scheduler_info()["workers"].values()]
    one_cell = 0.8 * min(limits) * 0.9          # one cell fits 80 % of a worker, two do not
    assert m.fit_memory(one_cell) == 2          # one per worker
    assert m.fit_memory(10 * max(limits)) == 1  # never below one


def test_design_cli_on_a_scheduler_matches_local(client, tmp_path):
    args = ["design", "--nodes", "30", "--line-length", "3", "--d", "0.3:0.9:0.3", "--h", "0.4:1.2:0.4",
            "--quiet"]
    assert cli.main([*args, "--json", str(tmp_path / "local.json")]) == 0
    assert cli.main([*args, "--scheduler", client.scheduler.address, "--json", str(tmp_path / "dask.json")]) == 0
    local, dist = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "dask"))
    # The options they ran with differ in the scheduler and the JSON's path alone.
    options = [doc["provenance"]["configuration"] for doc in (local, dist)]
    assert [(o.pop("scheduler"), o.pop("json")) for o in options] == [
        (None, str(tmp_path / "local.json")), (client.scheduler.address, str(tmp_path / "dask.json"))]
    assert local == dist


def test_without_dask_the_option_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)      # import distributed -> ImportError
    assert cli.main(["design", "--nodes", "30", "--d", "0.5", "--h", "0.5", "--workers", "2", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["survey-replay: error: --workers needs dask.distributed, which is not installed: "
                   "pip install 'survey-replay[dask]'"]


def test_unreachable_scheduler_is_a_usage_error(monkeypatch, capsys):
    from replay.distributed import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    assert cli.main(["design", "--nodes", "30", "--d", "0.5", "--h", "0.5", "--quiet",
                     "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:1: cannot reach the dask scheduler" in err and "dask scheduler" in err


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
