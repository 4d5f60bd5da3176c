"""Is the bound met? Seeded simulated missions analysed with the default options, their SLAM
estimate against the flown bound and the simulator's ground truth.

    .venv/bin/python benchmarks/bench_consistency.py [--cases 200 1000 1000-320x240 10000]
        [--seeds N] [--keep DIR] [--workers 2]

Cases (`survey-replay simulate` settings; seeds 1..8, the 10,000-image case seeds 5 and 6):
  200           --nodes 200 --d 0.3 --h 0.5 --line-length 10 --featureless 3.5,0.8,6.5,2.2 (the sample's)
  1000          --nodes 1000 --d 0.3 --h 0.5 --line-length 30 --featureless 10,1,20,3
  1000-320x240  the same at 320x240 px
  10000         --nodes 10000 --d 0.3 --h 0.5 --line-length 30 --featureless 10,3,20,8
`--seeds N` runs the first N seeds of each case.

Each mission is simulated (not timed) and analysed in this process by `replay.analyse` with the
default analysis options (body-frame camera model, noise calibrated from the mission); only the
outputs are trimmed (no recording, picture or mosaic: they do not touch the estimate). No ground
truth enters any estimate: the analysis never reads it except to compare. Printed per mission,
then the medians over the seeds of each case:
- mean NEES of the SLAM estimate against the flown bound (2 if efficient), and against the
  paper-law bound beside it;
- the fraction of nodes inside their 95 % ellipse;
- links beyond the 3-sigma gate against the false alarms expected under the model;
- the SLAM and dead-reckoning RMS errors;
- the time of the calibration and the estimate (the stages `noise calibration` + `slam`) against a
  plain SLAM solve of the same flown graph with the paper's noise (`crlb.slam.solve_dead_reckoned`,
  the old SLAM stage), timed here.

Targets (medians): mean NEES in [1, 4], at least 90 % inside, links beyond the gate at most 3 times
the expected count, SLAM RMS at most the dead reckoning's; the time at most 1.5 times the plain solve
at 10,000 images.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CASES = {
    "200": (["--nodes", "200", "--d", "0.3", "--h", "0.5", "--line-length", "10",
             "--featureless", "3.5,0.8,6.5,2.2"], list(range(1, 9))),
    "1000": (["--nodes", "1000", "--d", "0.3", "--h", "0.5", "--line-length", "30",
              "--featureless", "10,1,20,3"], list(range(1, 9))),
    "1000-320x240": (["--nodes", "1000", "--d", "0.3", "--h", "0.5", "--line-length", "30",
                      "--featureless", "10,1,20,3", "--image-size", "320x240"], list(range(1, 9))),
    "10000": (["--nodes", "10000", "--d", "0.3", "--h", "0.5", "--line-length", "30",
               "--featureless", "10,3,20,8"], [5, 6]),
}
COLUMNS = ("case", "seed", "nees", "nees_paper", "inside", "beyond", "expected", "rms_slam", "rms_dr",
           "t_cal", "t_plain")


def analyse_mission(log: Path, out: Path, workers: int) -> dict:
    """The figures of one mission (see the module docstring)."""
    from crlb.consistency import consistency
    from crlb.graph import separated
    from crlb.slam import solve_dead_reckoned
    from replay import AnalysisConfig, OutputConfig, analyse

    outcome = analyse(AnalysisConfig(log=log, workers=workers, mosaic_resolution_m=None),
                      OutputConfig(out_dir=out, record=False, png=False, quiet=True))
    rep, a = outcome.report, outcome.analysis
    gt = rep["ground_truth"]
    if not gt.get("available"):
        raise SystemExit(f"{log}: no ground truth to compare with ({gt.get('reason')})")
    s, dr = gt["slam"], gt["dead_reckoning"]
    nees_paper = float("nan")
    if a.bounds.paper is not None and a.ground_truth is not None and a.slam is not None:
        c = consistency(a.slam.states, a.ground_truth.truth, a.bounds.paper.cov[:, :2, :2])
        nees_paper = c.mean_nees
    # the plain SLAM stage: the same flown graph with the paper's noise, solved from dead reckoning
    traj, links = a.trajectory, a.links
    ok = separated(traj.graph.positions, links.links)
    paper_graph = traj.graph.with_camera_links(links.links[ok], links.sigma[ok])
    model = a.noise.paper_model if a.noise is not None else a.camera.model
    t0 = time.perf_counter()
    solve_dead_reckoned(paper_graph, links.bearing_body[ok], links.rel_heading[ok], model)
    t_plain = time.perf_counter() - t0
    timings = rep["timings_s"]
    sl = rep["slam"]
    return {"nees": s["mean_nees"], "nees_paper": nees_paper, "inside": s["fraction_inside_95"],
            "beyond": sl["outliers"]["count"], "expected": sl["outliers"]["expected_false_alarms"],
            "rms_slam": s["rms_error_m"], "rms_dr": dr["rms_error_m"],
            "t_cal": timings.get("noise calibration", 0.0) + timings.get("slam", 0.0), "t_plain": t_plain,
            "noise": rep["noise"].get("status")}


def row(case: str, seed: int, r: dict) -> str:
    return (f"{case:>13} {seed:4d} {r['nees']:8.3g} {r['nees_paper']:10.3g} {100 * r['inside']:7.1f} "
            f"{r['beyond']:7d} {r['expected']:8.1f} {r['rms_slam']:9.4f} {r['rms_dr']:8.4f} "
            f"{r['t_cal']:7.2f} {r['t_plain']:8.2f}  {r.get('noise', '')}")


def verdict(case: str, rs: list[dict]) -> list[str]:
    """The medians of a case against the targets."""
    med = {k: float(np.median([r[k] for r in rs])) for k in COLUMNS[2:]}
    checks = [("median mean NEES in [1, 4]", 1 <= med["nees"] <= 4, f"{med['nees']:.3g}"),
              (">= 90 % inside the 95 % ellipse", med["inside"] >= 0.9, f"{100 * med['inside']:.1f} %"),
              ("beyond the gate <= 3x expected", med["beyond"] <= 3 * med["expected"],
               f"{med['beyond']:.0f} vs {med['expected']:.1f}"),
              ("SLAM RMS <= dead-reckoning RMS", med["rms_slam"] <= med["rms_dr"],
               f"{med['rms_slam']:.4f} vs {med['rms_dr']:.4f} m")]
    if case == "10000":
        checks.append(("calibration + solve <= 1.5x the plain SLAM", med["t_cal"] <= 1.5 * med["t_plain"],
                       f"{med['t_cal']:.1f} vs {med['t_plain']:.1f} s"))
    lines = [row(case, -1, {**med, "beyond": int(round(med["beyond"])), "noise": "median"})]
    lines += [f"    {'ok  ' if good else 'MISS'} {what}: {value}" for what, good, value in checks]
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=["200", "1000", "1000-320x240"])
    ap.add_argument("--seeds", type=int, default=None, help="the first N seeds of each case (default all)")
    ap.add_argument("--keep", type=Path, help="keep the logs and outputs here")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from replay.cli import main as cli

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_consistency_"))
    load0 = os.getloadavg()
    print(f"{'case':>13} {'seed':>4} {'NEES':>8} {'NEES paper':>10} {'inside%':>7} {'beyond':>7} {'expected':>8} "
          f"{'RMS SLAM':>9} {'RMS DR':>8} {'t cal':>7} {'t plain':>8}  noise")
    summary = []
    for case in args.cases:
        sim, seeds = CASES[case]
        results = []
        for seed in seeds[:args.seeds] if args.seeds else seeds:
            d = work / f"{case}-{seed}"
            d.mkdir(parents=True, exist_ok=True)
            log = d / "mission.mcap"
            if not log.exists():
                assert cli(["simulate", str(log), *sim, "--seed", str(seed), "--quiet"]) == 0
            r = analyse_mission(log, d, args.workers)
            results.append(r)
            print(row(case, seed, r), flush=True)
        summary += verdict(case, results)
    print("\nmedians over the seeds (seed -1):")
    print("\n".join(summary))
    print(f"load average before / after: {load0[0]:.1f} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"missions in {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
