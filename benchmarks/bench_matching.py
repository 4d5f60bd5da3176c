"""Matching stage benchmark: the candidate pairs of a log matched in this process (one
thread, the baseline) and in worker processes (`replay.vision.process_matching`), in the same
run, on the same features.

    .venv/bin/python benchmarks/bench_matching.py LOG [--processes 2] [--repeat 1]

The log is read once through the analysis's own stages (read, dead reckoning, camera,
texture; not timed). Then `stages.match_images` runs with workers=1 (this thread) and with
workers=--processes (worker processes once the mission has process_matching.MIN_PAIRS
candidates; the benchmark lowers it to 0 so that small logs exercise the pool too). Printed:
wall and CPU seconds of each (CPU of this process and its children), the speed-up, pairs/s,
the peak of the summed PSS (proportional set size: shared library pages counted once) of this
process and its worker processes, sampled from /proc every 0.2 s (the workers' memory counts
against the laptop too), and a check that both found the
same links with the same numbers. The load average is
printed too: the machine may be shared.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _process_memory import TreePssPeak

from replay.analysis import stages as S
from replay.analysis.config import AnalysisConfig
from replay.analysis.observers import Observer
from replay.logs.logfile import open_log
from replay.vision import process_matching
from replay.vision.store import FeatureStore


def cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--repeat", type=int, default=1, help="runs of each, best wall time kept [1]")
    args = p.parse_args(argv)

    config = AnalysisConfig(log=args.log)
    observer = Observer()
    t0 = time.perf_counter()
    with open_log(args.log) as log:
        data = S.read_log(log, config, observer)
    trajectory = S.dead_reckoning(data, config)
    cam = S.camera(data, trajectory, config)
    texture = S.node_texture(data, trajectory, config)
    print(f"read {len(data.survey.image_t)} images, {trajectory.graph.n_nodes} nodes in "
          f"{time.perf_counter() - t0:.1f} s (not timed)")
    process_matching.MIN_PAIRS = 0

    results: dict[str, tuple[float, float, float, Any]] = {}     # wall s, CPU s, peak MB, links
    for name, workers in (("one thread", 1), (f"{args.processes} processes", args.processes)):
        best: tuple[float, float, float, Any] | None = None
        for _ in range(args.repeat):
            c0, w0 = cpu_s(), time.perf_counter()
            with TreePssPeak() as rss:
                links = S.match_images(texture, trajectory, cam, dataclasses.replace(config, workers=workers),
                                       observer)
            wall, cpu = time.perf_counter() - w0, cpu_s() - c0
            if best is None or wall < best[0]:
                best = (wall, cpu, rss.peak_mb, links)
        assert best is not None, "--repeat must be at least 1"
        results[name] = best
    (w1, c1, _, one), (wp, cp, _, many) = results.values()
    n = one.n_candidates
    print(f"load average {os.getloadavg()[0]:.2f}; {n} candidate pairs, {one.n_links} links")
    print(f"{'':>14} {'wall s':>8} {'CPU s':>8} {'pairs/s':>9} {'peak PSS MB (with workers)':>27}")
    for name, (wall, cpu, peak, _) in results.items():
        print(f"{name:>14} {wall:8.1f} {cpu:8.1f} {n / wall:9.0f} {peak:27.0f}")
    print(f"speed-up (wall, one thread / processes): {w1 / wp:.2f}x; CPU ratio {cp / c1:.2f}")
    same = all(np.array_equal(getattr(one, f), getattr(many, f)) for f in
               ("links", "inliers", "matches", "overlap", "sigma", "candidate_inliers"))
    print(f"same links and numbers: {same}; warnings: {list(many.warnings) or 'none'}")
    if isinstance(data.features, FeatureStore):
        data.features.close()
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
