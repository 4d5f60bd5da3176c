"""Benchmark: a 40 x 40 (d, h) design sweep at 1060 nodes (target: < 15 s with --jobs 2).

    .venv/bin/python benchmarks/bench_design.py [--grid 40] [--jobs 2] [--sample 24] [--full]

1. Times a sample of cells spread over the grid, split into plan + graph,
   Fisher information, and marginals, and compares the marginals with a dense
   numpy.linalg.inv of the same J (the baseline, same run).
2. Runs the whole sweep (crlb.design.sweep) if the sample projects it under
   10 minutes, or with --full, and prints the wall time and peak memory.
The grid is the Saratoga design space of the demo: d 0.1..1.0 m, h 0.1..1.5 m,
30 m tracklines, 1.5 m stand-off, FOV 40 deg.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crlb import SensorModel, fisher_blocks, fisher_information, node_block_covariances, planned_graph
from crlb.design import sweep
from crlb.metrics import xy_std
from crlb.survey import boustrophedon


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", type=int, default=40, help="cells per axis (default 40)")
    ap.add_argument("--nodes", type=int, default=1060)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes for the full sweep")
    ap.add_argument("--sample", type=int, default=24, help="cells timed in detail (default 24)")
    ap.add_argument("--full", action="store_true", help="run the full sweep whatever the projection")
    args = ap.parse_args()

    model = SensorModel(scene_depth=1.5)
    d = np.linspace(0.1, 1.0, args.grid)
    h = np.linspace(0.1, 1.5, args.grid)
    cells = [(dv, hv) for hv in h for dv in d]
    rng = np.random.default_rng(0)
    sample = [cells[k] for k in rng.choice(len(cells), size=min(args.sample, len(cells)), replace=False)]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; grid {args.grid} x {args.grid}, "
          f"{args.nodes} nodes")

    t_graph = t_fisher = t_marg = t_dense = 0.0
    links = []
    for dv, hv in sample:
        t0 = time.perf_counter()
        g = planned_graph(boustrophedon(dv, hv, args.nodes, line_length=30.0), model)
        t1 = time.perf_counter()
        blocks = fisher_blocks(g, model)                   # as the sweep does (crlb.evaluate)
        t2 = time.perf_counter()
        cov = node_block_covariances(*blocks, headings=False)
        t3 = time.perf_counter()
        J = fisher_information(g, model).toarray()         # the same J, dense (not timed)
        t3b = time.perf_counter()
        Sd = np.linalg.inv(J)
        t4 = time.perf_counter() - (t3b - t3)
        xy_std(cov)
        t_graph += t1 - t0
        t_fisher += t2 - t1
        t_marg += t3 - t2
        t_dense += t4 - t3
        links.append(len(g.camera_links))
        del Sd
    m = len(sample)
    per_cell = (t_graph + t_fisher + t_marg) / m
    print(f"sample of {m} cells ({min(links)}..{max(links)} camera links):")
    print(f"  plan + graph  {1e3 * t_graph / m:8.1f} ms/cell")
    print(f"  fisher blocks {1e3 * t_fisher / m:8.1f} ms/cell")
    print(f"  marginals     {1e3 * t_marg / m:8.1f} ms/cell   (dense inv baseline {1e3 * t_dense / m:.1f} ms/cell, "
          f"ratio {t_dense / t_marg:.1f}x)")
    projected = per_cell * len(cells) / max(args.jobs, 1)
    print(f"  projected full sweep: {projected:.1f} s (target < 15 s with --jobs 2)")

    if projected > 600 and not args.full:
        print("full sweep skipped (projection over 10 minutes; --full to run it anyway)")
        return 0
    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    c0 = cpu()
    t0 = time.perf_counter()
    if args.jobs > 1:
        from crlb.design import process_map

        with process_map(args.jobs, chunksize=8) as pmap:
            res = sweep(d, h, args.nodes, model, line_length=30.0, map_fn=pmap)
    else:
        res = sweep(d, h, args.nodes, model, line_length=30.0)
    wall = time.perf_counter() - t0
    cpu_s = cpu() - c0      # children are counted once the pool has shut down
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"full sweep: {len(cells)} plans in {wall:.1f} s ({1e3 * wall / len(cells):.1f} ms/plan, "
          f"jobs={args.jobs}); peak RSS of this process {peak_mb:.0f} MB; "
          f"max std {np.nanmin(res.max_std_m):.4f}..{np.nanmax(res.max_std_m):.4f} m")
    print(f"  CPU time {cpu_s:.1f} s: on {args.jobs} idle core(s) the sweep would take about "
          f"{cpu_s / args.jobs:.1f} s (load average now {os.getloadavg()[0]:.2f}); target < 15 s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
