"""Benchmark: all-node CRLB marginals (crlb.node_covariances) against their targets.

1. Saratoga plan G (d = 0.2 m, h = 0.5 m, 1060 nodes, 30 m tracklines, 1.5 m scene
   depth, FOV 40 deg, SensorModel defaults): node_covariances(J) against
   numpy.linalg.inv(J.toarray()) of the same J, in the same process (wall and CPU
   time, best of several runs). Target >= 100x.
2. Day-long surveys at 1 Hz, 100,000 nodes at d = 0.2 m (0.2 m/s), h = 0.5 m, for
   trackline lengths L = 30, 50, 100 and 300 m, plus a cross-hatched survey (two
   50,000-node boustrophedons at right angles over the same 100 m x 50 m). For each
   case one subprocess builds J and saves it; a fresh subprocess per run loads it
   and runs node_covariances alone, reporting wall and CPU time (its subtree worker
   process included), the peak resident memory of the main process and of the worker
   (ru_maxrss; J itself included; pages they share count in both), and the peak of
   their summed PSS (shared pages once, sampled every 1 s): what they cost together.
   Each run is paired with one of node_block_covariances on J's node blocks (read
   before the clock starts): the form crlb.evaluate hands over from fisher_blocks,
   without the sparse J's checks and block conversion ("from blocks").
   Targets < 10 s, < 3 GB.
3. With --million: 1,000,000 nodes over a square (L = 300 m, about 300 m x 332 m).
   Goal < 3 min, < 16 GB; must fit in 24 GB.

Run:  .venv/bin/python benchmarks/bench_marginals.py [--repeat 2] [--million] [--only L30,cross]
          [--cache DIR]   (keep each case's J there: later runs skip building it)
The machine may be shared: the load average is printed with every figure, and CPU
seconds are given beside wall seconds (CPU time does not grow with other users'
load as wall time does).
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

CASES = {        # name: (nodes, line length m, cross-hatched)
    "L30": (100_000, 30.0, False),
    "L50": (100_000, 50.0, False),
    "L100": (100_000, 100.0, False),
    "L300": (100_000, 300.0, False),
    "cross": (100_000, 100.0, True),
    "million": (1_000_000, 300.0, False),
}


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


def plan_g(repeats: int) -> None:
    model = SensorModel()
    states = boustrophedon(0.2, 0.5, 1060, line_length=30.0)
    g = planned_graph(states, model)
    t = time.perf_counter()
    J = fisher_information(g, model)
    t_fisher = time.perf_counter() - t
    node_covariances(J)                                   # warm-up (imports, BLAS init)
    t_fast, c_fast, C = best_of(lambda: node_covariances(J), 15 * repeats)
    t_nd, c_nd, _ = best_of(lambda: node_covariances(J, ordering="dissection"), 5 * repeats)
    t_lv, c_lv, _ = best_of(lambda: node_covariances(J, ordering="levels"), 5 * repeats)
    t_inv, c_inv, S = best_of(lambda: np.linalg.inv(J.toarray()), 3 * repeats)
    n = g.n_nodes
    idx = np.arange(n)[:, None] * 3 + np.arange(3)
    R = S[idx[:, :, None], idx[:, None, :]]
    rel = np.max(np.abs(C - R).max(axis=(1, 2)) / np.abs(R).max(axis=(1, 2)))
    std = np.sqrt(np.linalg.eigvalsh(C[:, :2, :2])[:, -1])
    print("== Saratoga plan G: 1060 nodes, d=0.2 m, h=0.5 m, L=30 m, z=1.5 m, FOV 40 deg")
    print(f"   camera links {len(g.camera_links)}, J {J.shape[0]}x{J.shape[1]} nnz {J.nnz}, "
          f"fisher_information {t_fisher * 1e3:.1f} ms")
    print(f"   node_covariances  {t_fast * 1e3:8.1f} ms wall  ({c_fast * 1e3:.1f} ms CPU), best of {15 * repeats}")
    print(f"   numpy.linalg.inv  {t_inv * 1e3:8.1f} ms wall  ({c_inv * 1e3:.1f} ms CPU), best of {3 * repeats}")
    print(f"   speed-up x{t_inv / t_fast:.0f} wall (x{c_inv / c_fast:.0f} CPU)   target >= 100x")
    print(f"   by ordering: levels (band) {t_lv * 1e3:.1f} ms ({c_lv * 1e3:.1f} ms CPU), nested dissection "
          f"{t_nd * 1e3:.1f} ms ({c_nd * 1e3:.1f} ms CPU); auto picks the cheaper by its cost model")
    print(f"   max per-node relative difference to the dense inverse {rel:.1e}; max std {std.max():.4f} m")
    print(f"   {load()}")


def survey_states(nodes: int, line_length: float, cross: bool) -> np.ndarray:
    if not cross:
        return boustrophedon(0.2, 0.5, nodes, line_length=line_length)
    a = boustrophedon(0.2, 0.5, nodes // 2, line_length=line_length)
    width = float(a[:, 1].max())
    b = boustrophedon(0.2, 0.5, nodes - nodes // 2, line_length=width, heading=np.pi / 2, side="right")
    return np.vstack([a, b])


def _build(case: str, path: str) -> None:
    import scipy.sparse as sp

    nodes, L, cross = CASES[case]
    model = SensorModel()
    t = time.perf_counter()
    states = survey_states(nodes, L, cross)
    g = planned_graph(states, model)
    t_graph = time.perf_counter() - t
    t = time.perf_counter()
    J = fisher_information(g, model)
    t_fisher = time.perf_counter() - t
    sp.save_npz(path, J, compressed=False)
    ext = states[:, :2].max(axis=0) - states[:, :2].min(axis=0)
    print(json.dumps({"links": int(len(g.camera_links)), "t_graph": t_graph, "t_fisher": t_fisher,
                      "nnz": int(J.nnz), "extent": [float(ext[0]), float(ext[1])],
                      "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}))


def _solve(path: str, blocks: bool = False) -> None:
    """One timed run in this (fresh) process: node_covariances(J), or with `blocks`
    node_block_covariances of J's node blocks (read before the clock starts), the form
    crlb.evaluate hands over from crlb.fisher_blocks."""
    import scipy.sparse as sp
    from _process_memory import TreePssPeak

    J = sp.load_npz(path)
    if blocks:
        from crlb import node_block_covariances
        from crlb.node_blocks import node_blocks

        pattern, values = node_blocks(J.tocsc())
        del J
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    stats: dict = {}
    with TreePssPeak(interval_s=1.0) as pss:
        t, c = time.perf_counter(), time.process_time()
        C = node_block_covariances(pattern, values, stats=stats) if blocks else node_covariances(J, stats=stats)
        dt, dc = time.perf_counter() - t, time.process_time() - c
    std = np.sqrt(np.linalg.eigvalsh(C[:, :2, :2])[:, -1])
    worker = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(json.dumps({"wall": dt, "cpu": dc + worker.ru_utime + worker.ru_stime, "rss0_gb": rss0,
                      "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20,
                      "worker_rss_gb": worker.ru_maxrss / 2 ** 20, "pss_gb": pss.peak_mb / 1024,
                      "max_std": float(std.max()), "finite": bool(np.all(np.isfinite(C))),
                      "stats": stats, "load": os.getloadavg()[0]}))


def large(case: str, repeats: int, cache: str | None) -> dict:
    nodes, L, cross = CASES[case]
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(cache or tmp, f"J-{case}.npz")
        me = [sys.executable, __file__]
        if cache and os.path.exists(path) and os.path.exists(path + ".json"):
            out = Path(path + ".json").read_text()
        else:
            out = subprocess.run(me + ["--_build", path, "--case", case], check=True, capture_output=True,
                                 text=True).stdout
            if cache:
                Path(path + ".json").write_text(out)
        b = json.loads(out.strip().splitlines()[-1])
        what = "cross-hatched, two boustrophedons at right angles" if cross else "boustrophedon"
        print(f"== {case}: {nodes} nodes, d=0.2 m, h=0.5 m, L={L:g} m ({what}), "
              f"{b['extent'][0]:.0f} m x {b['extent'][1]:.0f} m")
        print(f"   graph {b['t_graph']:.1f} s, fisher_information {b['t_fisher']:.1f} s "
              f"({b['links']} links, nnz {b['nnz']}; that process peaked at {b['rss_gb']:.2f} GB)")
        runs, block_runs = [], []
        for _ in range(repeats):
            out = subprocess.run(me + ["--_solve", path], check=True, capture_output=True, text=True).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
            out = subprocess.run(me + ["--_solve", path, "--blocks"], check=True, capture_output=True,
                                 text=True).stdout
            block_runs.append(json.loads(out.strip().splitlines()[-1]))
    s = min(runs, key=lambda r: r["wall"])
    sb = min(block_runs, key=lambda r: r["wall"])
    st = s["stats"]
    print(f"   node_covariances {s['wall']:.1f} s wall ({s['cpu']:.1f} s CPU, worker included), best of "
          f"{repeats}; peak RSS {s['rss_gb']:.2f} GB (J loaded: {s['rss0_gb']:.2f} GB), subtree worker "
          f"{s['worker_rss_gb']:.2f} GB (pages shared with the main process counted in both); summed PSS "
          f"of both {s['pss_gb']:.2f} GB (shared pages once; sampled every 1 s)")
    print(f"   ordering {st['ordering']}, {st['supernodes']} supernodes, largest front {st['largest_front']} dofs, "
          f"{st['gflops']:.0f} GFlop, stored factor {st['factor_gb']:.2f} GB"
          f"{', recomputed subtrees' if st.get('recomputed') else ''}; max std {s['max_std']:.4f} m, "
          f"finite {s['finite']}")
    print(f"   node_block_covariances (J as node blocks, as crlb.evaluate gives them) {sb['wall']:.1f} s wall "
          f"({sb['cpu']:.1f} s CPU), best of {repeats}; peak RSS {sb['rss_gb']:.2f} GB, worker "
          f"{sb['worker_rss_gb']:.2f} GB")
    print(f"   {load()} (at the best run: {s['load']:.1f})")
    return {"case": case, "nodes": nodes, "L": L, "extent": b["extent"], "blocks_wall": sb["wall"], **s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="runs per case (best wall reported)")
    ap.add_argument("--million", action="store_true", help="also the 1,000,000-node square survey")
    ap.add_argument("--only", default="", help="comma-separated cases (L30,L50,L100,L300,cross,million)")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-plan-g", action="store_true")
    ap.add_argument("--cache", help="directory to keep each case's J in and reuse it from (built once)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--_build", help=argparse.SUPPRESS)
    ap.add_argument("--_solve", help=argparse.SUPPRESS)
    ap.add_argument("--blocks", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a._build:
        return _build(a.case, a._build)
    if a._solve:
        return _solve(a._solve, a.blocks)
    print(f"{os.cpu_count()} CPUs, {load()}")
    if not a.skip_plan_g:
        plan_g(max(1, a.repeat))
    if a.skip_large:
        return
    cases = [c for c in (a.only.split(",") if a.only else ["L30", "L50", "L100", "L300", "cross"]) if c]
    if a.million and "million" not in cases:
        cases.append("million")
    if a.cache:
        os.makedirs(a.cache, exist_ok=True)
    rows = [large(c, max(1, a.repeat if c != "million" else 1), a.cache) for c in cases]
    print("\n| case | nodes | L (m) | area (m) | wall (s) | from blocks (s) | CPU (s) | peak RSS main, worker (GB) "
          "| peak summed PSS (GB) | target | load |")
    print("| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
    for r in rows:
        target = "< 180 s, < 16 GB" if r["nodes"] >= 1_000_000 else "< 10 s, < 3 GB"
        print(f"| {r['case']} | {r['nodes']:,} | {r['L']:g} | {r['extent'][0]:.0f} x {r['extent'][1]:.0f} | "
              f"{r['wall']:.1f} | {r['blocks_wall']:.1f} | {r['cpu']:.1f} |"
              f" {r['rss_gb']:.2f}, {r['worker_rss_gb']:.2f} | {r['pss_gb']:.2f} | "
              f"{target} | {r['load']:.1f} |")


if __name__ == "__main__":
    main()
