"""Benchmark of `survey-replay LOG` end to end on a simulated 1,000-image mission (640 x 480).

Targets (issue 5): under 60 s wall, peak RSS under 1.5 GB, recording under 200 MB.

    .venv/bin/python benchmarks/bench_analyze.py [--nodes 1000] [--keep DIR]

The mission is simulated first (not timed). The analysis runs as the real command in a
child process, whose own peak RSS comes from os.wait4. As a baseline, the same process
then reads the log with the images decoded but nothing else done (read_survey with a no-op
image sink), and the ratio analysis / baseline is printed. The machine may be shared: the
load average is printed with the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", type=int, default=1000)
    ap.add_argument("--keep", type=Path, help="keep the simulated log and outputs in this directory")
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_analyze."))
    work.mkdir(parents=True, exist_ok=True)
    exe = [sys.executable, "-m", "replay.cli"]
    log = work / f"mission{args.nodes}.mcap"
    try:
        if not log.exists():
            t = time.perf_counter()
            subprocess.run([*exe, "simulate", str(log), "--nodes", str(args.nodes), "--line-length", "20",
                            "--image-size", "640x480", "--featureless", "5,2,12,4", "--seed", "7",
                            "--quiet"], cwd=ROOT, check=True)
            print(f"simulated {log.name}: {log.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s")
        out = work / "out"
        load0 = os.getloadavg()
        t = time.perf_counter()
        proc = subprocess.Popen([*exe, str(log), "--out", str(out), "--quiet"], cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            print(f"analysis failed with exit code {proc.returncode}")
            return 1
        rss_mb = usage.ru_maxrss / 1024.0      # Linux: kilobytes
        report = json.loads((out / f"{log.stem}.report.json").read_text())
        rrd_mb = (out / f"{log.stem}.rrd").stat().st_size / 1e6

        # Baseline in this process: the same log read with images decoded, nothing else.
        from replay.logs.logfile import read_survey

        t = time.perf_counter()
        n_img = [0]

        def sink(i, t_s, img):
            n_img[0] += 1
        read_survey(str(log), image_sink=sink)
        base = time.perf_counter() - t
        load1 = os.getloadavg()

        print(f"nodes {report['flown']['nodes']}, measured links {report['flown']['links_measured']}, "
              f"predicted {report['flown']['links_predicted']}")
        print("stage timings (s):")
        for k, v in report["timings_s"].items():
            print(f"  {k:24s} {v:8.2f}")
        print(f"end to end (wall, incl. interpreter start): {wall:.1f} s  [target < 60 s] "
              f"{'OK' if wall < 60 else 'OVER'}")
        print(f"peak RSS of the analysis process:           {rss_mb:.0f} MB [target < 1536 MB] "
              f"{'OK' if rss_mb < 1536 else 'OVER'}")
        print(f"recording size:                             {rrd_mb:.1f} MB [target < 200 MB] "
              f"{'OK' if rrd_mb < 200 else 'OVER'}")
        print(f"baseline (read log + decode {n_img[0]} images, nothing else): {base:.1f} s; "
              f"analysis / baseline = {wall / base:.2f}x; images/s end to end {n_img[0] / wall:.1f}")
        print(f"load average before / after: {load0[0]:.1f} / {load1[0]:.1f} on {os.cpu_count()} cores")
        return 0
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
