"""The cluster options of `survey-replay LOG`, `batch` and `design`: --scheduler ADDRESS and
--workers N, and the `ClusterSpec` (`replay.distributed.cluster`) they ask for."""
from __future__ import annotations

import argparse

from ..distributed.cluster import INSTALL_HINT, ClusterSpec, require_dask
from .argtypes import integer_at_least


def add_cluster_options(group: argparse._ArgumentGroup, *, workers: bool = True) -> None:
    """--scheduler ADDRESS and (with `workers`) --workers N, mutually exclusive."""
    g = group.add_mutually_exclusive_group() if workers else group
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the dask.distributed cluster of this scheduler (e.g. tcp://10.0.0.5:8786; "
                        f"needs {INSTALL_HINT})")
    if workers:
        g.add_argument("--workers", type=integer_at_least(1, "worker count"), metavar="N",
                       help=f"run on a local dask cluster of N worker processes (needs {INSTALL_HINT})")


def cluster_spec(args: argparse.Namespace, workers_option: bool = True) -> ClusterSpec | None:
    """The cluster of --scheduler / --workers, or None when neither is given (dask checked).
    workers_option False: the command's --workers is something else (analyze's threads)."""
    scheduler = getattr(args, "scheduler", None)
    workers = getattr(args, "workers", None) if workers_option else None
    if scheduler is None and workers is None:
        return None
    require_dask("--scheduler" if scheduler is not None else "--workers")
    return ClusterSpec(scheduler=scheduler, workers=workers)
