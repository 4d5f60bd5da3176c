"""SLAM solve benchmark: crlb.slam on the flown-graph shape of the day-long mission's
simulated survey (d = 0.3 m, h = 0.5 m, 30 m tracklines, 1.5 m altitude, 40 deg FOV), at
1,000 and 10,000 nodes.

    .venv/bin/python benchmarks/bench_slam.py [--nodes 1000 10000] [--links predicted|measured]

The graphs are built with crlb (no vision stage): every pair closer than C_thresh is a link
(`--links predicted`), or a seeded half of them (`measured`: the sample mission registers
966 of 1,926 predicted pairs). Measurements are drawn from the model: DVL odometry with the
graph's covariances, a 1 deg compass, and each link as a registration would give it (a
body-frame bearing and a relative heading, with the link's sigma). The dead reckoning is the
summed odometry and the compass; the solve is what the analysis's SLAM stage runs
(`crlb.slam.solve_dead_reckoned`, 3-sigma gate on).

Figures printed per size: links, wall and CPU seconds of the solve, its iterations, function
evaluations, factorisations and outlier rounds, chi2 per degree of freedom, the RMS error
against the truth over the RMS CRLB std (about 1 if the estimate attains the bound), and as
a baseline in the same process the flown bound itself (crlb.evaluate: Fisher information and
exact marginals of the same graph), with the ratio solve / bound. The process's peak RSS and
the load average (the machine is shared) close the output.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from crlb import SensorModel, boustrophedon, evaluate, planned_graph
from crlb.geometry import wrap_angle
from crlb.graph import PoseGraph
from crlb.slam import solve_dead_reckoned

D, H, LINE = 0.3, 0.5, 30.0


def flown_like(n: int, model: SensorModel, links: str, rng: np.random.Generator):
    """(dead-reckoned graph, body bearings, relative headings, truth) of an n-node survey."""
    truth = boustrophedon(D, H, n, line_length=LINE)
    g = planned_graph(truth, model)
    c, sig = g.camera_links, g.camera_sigma
    if links == "measured":
        keep = rng.random(len(c)) < 0.5
        c, sig = c[keep], sig[keep]
    e = g.odometry_edges
    odo = truth[e[:, 1], :2] - truth[e[:, 0], :2] + np.einsum(
        "kab,kb->ka", np.linalg.cholesky(g.odometry_cov), rng.standard_normal((len(e), 2)))
    compass = wrap_angle(truth[:, 2] + model.sigma_h * rng.standard_normal(n))
    states = np.column_stack([np.vstack([np.zeros(2), np.cumsum(odo, axis=0)]), compass])
    d = truth[c[:, 1], :2] - truth[c[:, 0], :2]
    bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - truth[c[:, 0], 2] + sig[:, 0] * rng.standard_normal(len(c)))
    rel = wrap_angle(truth[c[:, 1], 2] - truth[c[:, 0], 2] + sig[:, 1] * rng.standard_normal(len(c)))
    graph = PoseGraph(states, e, g.odometry_cov, g.compass_sigma, c, sig)
    return graph, bearing, rel, truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--links", choices=("predicted", "measured"), default="predicted")
    ap.add_argument("--frame", choices=("world", "body"), default="world")
    args = ap.parse_args()
    model = SensorModel(camera_frame=args.frame)
    load0 = os.getloadavg()
    print(f"survey d {D} m, h {H} m, tracklines {LINE} m, C_thresh {model.c_thresh:.4f} m, "
          f"{args.links} links, {args.frame}-frame camera model")
    print(f"{'nodes':>7} {'links':>8} {'solve s':>8} {'cpu s':>7} {'iter':>5} {'nfev':>5} {'fact':>4} "
          f"{'rounds':>6} {'out':>5} {'chi2/dof':>8} {'rms/crlb':>8} {'bound s':>8} {'ratio':>6}")
    for n in args.nodes:
        rng = np.random.default_rng(n)
        graph, bearing, rel, truth = flown_like(n, model, args.links, rng)
        sol, _ = solve_dead_reckoned(graph, bearing, rel, model)
        t = time.perf_counter()
        ev = evaluate(graph, model, headings=False)
        bound_s = time.perf_counter() - t
        e = sol.states[:, :2] - truth[:, :2]
        rms = np.sqrt(np.mean(np.sum(e ** 2, axis=1)))
        rms_std = np.sqrt(np.mean(np.trace(ev.cov[:, :2, :2], axis1=1, axis2=2)))
        print(f"{n:>7} {len(graph.camera_links):>8} {sol.time_s:>8.2f} {sol.cpu_s:>7.2f} {sol.iterations:>5} "
              f"{sol.function_evaluations:>5} {sol.factorisations:>4} {sol.rounds:>6} {len(sol.outliers):>5} "
              f"{sol.chi2_per_dof:>8.3f} {rms / rms_std:>8.2f} {bound_s:>8.2f} {sol.time_s / bound_s:>6.1f}"
              f"{'' if sol.success else '  NOT CONVERGED: ' + sol.message}")
    load1 = os.getloadavg()
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; load average before / "
          f"after {load0[0]:.1f} / {load1[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
