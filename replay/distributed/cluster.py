"""The cluster a command runs on: a scheduler's address (`tcp://HOST:8786`, started with
`dask scheduler` and `dask worker ADDRESS`) or a LocalCluster of N processes on this machine,
one thread each (the analysis is CPU-bound numpy/OpenCV: a process per core). The command-line
options that choose it are `replay.commands.cluster_options`.

dask is an optional extra: `require_dask` turns its absence into a one-line usage error (exit 2)
naming the option and the install command, and nothing imports dask before it is needed.
"""
from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ..errors import UsageError

INSTALL_HINT = "pip install 'survey-replay[dask]'"
CONNECT_TIMEOUT_S = 10.0


def require_dask(option: str) -> None:
    """UsageError (exit 2) when dask.distributed cannot be imported; `option` names what needs
    it (the option or the command)."""
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
    except ImportError:
        raise UsageError(f"{option} needs dask.distributed, which is not installed: {INSTALL_HINT}") from None


@dataclass(frozen=True)
class ClusterSpec:
    """Where to run: a scheduler address, or a LocalCluster of `workers` processes (one
    thread each; `processes=False` keeps them as threads of this process, for tests)."""

    scheduler: str | None = None
    workers: int | None = None
    processes: bool = True


def dashboard_link(client: Any) -> str | None:
    """The dashboard's address, or None when the scheduler serves none (no bokeh)."""
    try:
        info = client.scheduler_info()
        if "dashboard" not in info.get("services", {}):
            return None
        return str(client.dashboard_link)
    except Exception:
        return None


def total_threads(client: Any) -> int:
    """Worker threads of the cluster (at least 1)."""
    try:
        return max(1, sum(int(n) for n in client.nthreads().values()))
    except Exception:
        return 1


@contextlib.contextmanager
def connect(spec: ClusterSpec) -> Iterator[Any]:
    """A distributed.Client on the spec's cluster (started here for --workers, closed after).
    UsageError (exit 2) when the scheduler cannot be reached."""
    require_dask("--scheduler" if spec.scheduler is not None else "--workers")
    from distributed import Client, LocalCluster

    if spec.scheduler is not None:
        try:
            client = Client(spec.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler {spec.scheduler}: cannot reach the dask scheduler ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:160]}); start one with `dask scheduler` and "
                             "`dask worker ADDRESS`, or check the address") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=spec.workers or 1, threads_per_worker=1, processes=spec.processes,
                      dashboard_address=":0", silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client
