"""Which runs ask for a cluster: analyze's --workers is its thread count, never a cluster."""
from __future__ import annotations

from replay.cli import build_parser
from replay.commands.cluster_options import cluster_spec
from replay.distributed.cluster import ClusterSpec


def test_analyze_workers_is_not_a_cluster():
    args = build_parser().parse_args(["analyze", "m.mcap", "--workers", "3"])
    assert cluster_spec(args, workers_option=False) is None
    args = build_parser().parse_args(["analyze", "m.mcap", "--scheduler", "tcp://h:8786"])
    assert cluster_spec(args, workers_option=False) == ClusterSpec(scheduler="tcp://h:8786")


def test_batch_and_design_workers_are_a_local_cluster():
    for argv in (["batch", "a.mcap", "--out", "o", "--workers", "2"], ["design", "--workers", "2"]):
        assert cluster_spec(build_parser().parse_args(argv)) == ClusterSpec(workers=2)
    assert cluster_spec(build_parser().parse_args(["design"])) is None
