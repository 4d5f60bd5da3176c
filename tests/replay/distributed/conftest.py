"""A LocalCluster shared by the distributed tests: two single-threaded workers as threads of the
test process (starts in well under a second; the killed-worker test makes its own processes)."""
from __future__ import annotations

import logging

import pytest

pytest.importorskip("distributed")


@pytest.fixture(scope="package")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as c:
        yield c
