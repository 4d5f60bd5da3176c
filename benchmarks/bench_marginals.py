"""Benchmark: all-node CRLB marginals (crlb.node_covariances).

1. Saratoga plan G (d = 0.2 m, h = 0.5 m, 1060 nodes, 30 m tracklines, 1.5 m scene
   depth, FOV 40 deg, SensorModel defaults): node_covariances(J) against
   numpy.linalg.inv(J.toarray()) of the same J, in the same process. Target >= 50x.
2. A day-long survey at 1 Hz: 100,000 nodes at d = 0.2 m (0.2 m/s), h = 0.5 m,
   30 m tracklines (the paper's Saratoga trackline; 656 tracklines, a 30 m x 327 m
   survey, ~2 million camera links). J is built and saved by one subprocess; a second
   subprocess loads it and runs node_covariances alone, reporting wall and CPU time
   and its peak resident memory (resource.getrusage ru_maxrss). Targets < 30 s, < 4 GB.

Run: .venv/bin/python benchmarks/bench_marginals.py [--nodes 100000] [--line-length 30]
The machine may be shared: the load average is printed with every figure, and CPU
seconds are given beside wall seconds (CPU time does not grow with other users' load).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crlb import SensorModel, boustrophedon, fisher_information, node_covariances, planned_graph


def load() -> str:
    return "load avg {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def best_of(fn, repeats: int) -> tuple[float, float, object]:
    """(best wall s, CPU s of that run, result)."""
    best = (np.inf, np.inf, None)
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        if dt < best[0]:
            best = (dt, dc, out)
    return best


def plan_g() -> None:
    model = SensorModel()
    states = boustrophedon(0.2, 0.5, 1060, line_length=30.0)
    g = planned_graph(states, model)
    t = time.perf_counter()
    J = fisher_information(g, model)
    t_fisher = time.perf_counter() - t
    node_covariances(J)                                   # warm-up (imports, BLAS init)
    t_fast, c_fast, C = best_of(lambda: node_covariances(J), 15)
    t_inv, c_inv, S = best_of(lambda: np.linalg.inv(J.toarray()), 3)
    n = g.n_nodes
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    R = S[idx[:, :, None], idx[:, None, :]]
    rel = np.max(np.abs(C - R).max(axis=(1, 2)) / np.abs(R).max(axis=(1, 2)))
    std = np.sqrt(np.linalg.eigvalsh(C[:, :2, :2])[:, -1])
    print("== Saratoga plan G: 1060 nodes, d=0.2 m, h=0.5 m, L=30 m, z=1.5 m, FOV 40 deg")
    print(f"   camera links {len(g.camera_links)}, J {J.shape[0]}x{J.shape[1]} nnz {J.nnz}, "
          f"fisher_information {t_fisher * 1e3:.1f} ms")
    print(f"   node_covariances  {t_fast * 1e3:8.1f} ms wall  ({c_fast * 1e3:.1f} ms CPU), best of 15")
    print(f"   numpy.linalg.inv  {t_inv * 1e3:8.1f} ms wall  ({c_inv * 1e3:.1f} ms CPU), best of 3")
    print(f"   speed-up x{t_inv / t_fast:.0f} wall (x{c_inv / c_fast:.0f} CPU)   target >= 50x")
    print(f"   max per-node relative difference to the dense inverse {rel:.1e}; max std {std.max():.4f} m")
    print(f"   {load()}")


def _build(nodes: int, line_length: float, path: str) -> None:
    import scipy.sparse as sp

    model = SensorModel()
    t = time.perf_counter()
    g = planned_graph(boustrophedon(0.2, 0.5, nodes, line_length=line_length), model)
    t_graph = time.perf_counter() - t
    t = time.perf_counter()
    J = fisher_information(g, model)
    t_fisher = time.perf_counter() - t
    sp.save_npz(path, J, compressed=False)
    print(json.dumps({"links": int(len(g.camera_links)), "t_graph": t_graph, "t_fisher": t_fisher,
                      "nnz": int(J.nnz),
                      "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}))


def _solve(path: str) -> None:
    import scipy.sparse as sp

    J = sp.load_npz(path)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    t, c = time.perf_counter(), time.process_time()
    C = node_covariances(J)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    std = np.sqrt(np.linalg.eigvalsh(C[:, :2, :2])[:, -1])
    print(json.dumps({"wall": dt, "cpu": dc, "rss0_gb": rss0,
                      "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20,
                      "max_std": float(std.max()), "finite": bool(np.all(np.isfinite(C)))}))


def large(nodes: int, line_length: float) -> None:
    lines = ((nodes - 1) * 0.2 + 0.5) / (line_length + 0.5)
    print(f"== {nodes} nodes (1 Hz at 0.2 m/s), d=0.2 m, h=0.5 m, L={line_length:g} m: "
          f"{lines:.0f} tracklines, {line_length:g} m x {0.5 * (lines - 1):.0f} m")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "J.npz")
        me = [sys.executable, __file__]
        out = subprocess.run(me + ["--_build", path, "--nodes", str(nodes),
                                   "--line-length", str(line_length)],
                             check=True, capture_output=True, text=True).stdout
        b = json.loads(out.strip().splitlines()[-1])
        print(f"   graph {b['t_graph']:.1f} s, fisher_information {b['t_fisher']:.1f} s "
              f"({b['links']} links, nnz {b['nnz']}; that process peaked at {b['rss_gb']:.2f} GB)")
        print(f"   {load()}")
        out = subprocess.run(me + ["--_solve", path], check=True, capture_output=True,
                             text=True).stdout
        s = json.loads(out.strip().splitlines()[-1])
    print(f"   node_covariances {s['wall']:.1f} s wall ({s['cpu']:.1f} s CPU)   target < 30 s")
    print(f"   peak RSS of the solving process {s['rss_gb']:.2f} GB "
          f"(J loaded: {s['rss0_gb']:.2f} GB)   target < 4 GB")
    print(f"   max std {s['max_std']:.4f} m, all finite: {s['finite']}")
    print(f"   {load()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=100_000)
    ap.add_argument("--line-length", type=float, default=30.0)
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--_build", help=argparse.SUPPRESS)
    ap.add_argument("--_solve", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a._build:
        return _build(a.nodes, a.line_length, a._build)
    if a._solve:
        return _solve(a._solve)
    print(f"{os.cpu_count()} CPUs, {load()}")
    plan_g()
    if not a.skip_large:
        large(a.nodes, a.line_length)


if __name__ == "__main__":
    main()
