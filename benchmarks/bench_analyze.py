"""Benchmark of `survey-replay LOG` end to end against the per-image floor.

    .venv/bin/python benchmarks/bench_analyze.py [--nodes 10000] [--log PATH] [--keep DIR]
        [--rrd-images N|all|none] [--workers 2]

The mission is simulated first and not timed (`simulate --nodes N --d 0.3 --h 0.5
--line-length 30 --featureless 10,3,20,8 --seed 5`, 640 x 480 JPEG; give an existing log with
--log). The analysis runs as the real command in a child process with the default options;
its wall time, CPU time (user + system) and peak RSS (os.wait4) are measured, and its stage
timings come from the report.

The floor is measured in this process on the same log: the JPEG payloads are pulled from the
MCAP (not timed), then every image is decoded (cv2.imdecode, grey) and run through CLAHE + ORB
(the analysis's settings) by bare OpenCV calls on `--workers` threads, nothing else. The ratio
analysis / floor is printed for wall and CPU time (the goal is at most 2x). The machine may be
shared: the load average is printed with the figures, and the CPU ratio is the steadier one.

Targets: 10,000 images under 150 s and 600 MB peak RSS; 100,000 images under 30 min, 1.5 GB
and a recording under 500 MB.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: nodes -> (wall s, peak RSS MB, recording MB) targets; MB are 10^6 bytes, so
#: "1.5 GB" is 1,500 MB (1,431 MiB), the stricter reading.
TARGETS = {10_000: (150.0, 600.0, None), 100_000: (1800.0, 1500.0, 500.0)}
SIMULATE = ["--d", "0.3", "--h", "0.5", "--line-length", "30", "--featureless", "10,3,20,8", "--seed", "5"]


def jpeg_payloads(log: Path) -> list[bytes]:
    """The CompressedImage payloads of the log's image topic, in log order (MCAP only)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [c.topic for c in reader.get_summary().channels.values()
                  if c.topic.endswith("/compressed")]
        return [bytes(m.data) for _, _, _, m in reader.iter_decoded_messages(topics=topics)]


def floor_run(payloads: list[bytes], workers: int) -> tuple[float, float]:
    """(wall s, CPU s) of decode + CLAHE + ORB of every payload on `workers` threads."""
    import threading

    import cv2
    import numpy as np

    from replay.vision import FeatureExtractor

    fx = FeatureExtractor()            # only for its settings: the calls below are bare OpenCV
    local = threading.local()

    def one(buf: bytes) -> int:
        if not hasattr(local, "orb"):
            local.orb = cv2.ORB_create(nfeatures=fx.n_features, edgeThreshold=fx.edge_threshold,
                                       patchSize=fx.edge_threshold, fastThreshold=fx.fast_threshold)
            local.clahe = cv2.createCLAHE(clipLimit=fx.clahe_clip, tileGridSize=fx.clahe_tiles)
        g = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_GRAYSCALE)
        kps, _ = local.orb.detectAndCompute(local.clahe.apply(g), None)
        return len(kps)

    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    with ThreadPoolExecutor(workers) as pool:
        for _ in pool.map(one, payloads, chunksize=16):
            pass
    wall = time.perf_counter() - t
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    return wall, (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", type=int, default=10_000)
    ap.add_argument("--log", type=Path, help="an existing MCAP to analyse instead of simulating one")
    ap.add_argument("--keep", type=Path, help="keep the simulated log and outputs in this directory")
    ap.add_argument("--rrd-images", default=None, help="passed to the analysis (default: its own)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_analyze."))
    work.mkdir(parents=True, exist_ok=True)
    exe = [sys.executable, "-m", "replay.cli"]
    log = args.log or work / f"mission{args.nodes}.mcap"
    try:
        if not log.exists():
            t = time.perf_counter()
            subprocess.run([*exe, "simulate", str(log), "--nodes", str(args.nodes), *SIMULATE, "--quiet"],
                           cwd=ROOT, check=True)
            print(f"simulated {log.name}: {log.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s")
        out = work / "out"
        extra = [] if args.rrd_images is None else ["--rrd-images", args.rrd_images]
        load0 = os.getloadavg()
        t = time.perf_counter()
        proc = subprocess.Popen([*exe, str(log), "--out", str(out), "--quiet", "--workers", str(args.workers),
                                 *extra], cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        if os.waitstatus_to_exitcode(status) != 0:
            print(f"analysis failed with exit code {os.waitstatus_to_exitcode(status)}")
            return 1
        cpu = usage.ru_utime + usage.ru_stime
        rss_mb = usage.ru_maxrss * 1024 / 1e6  # Linux: KiB
        report = json.loads((out / f"{log.stem}.report.json").read_text())
        rrd = out / f"{log.stem}.rrd"
        rrd_mb = rrd.stat().st_size / 1e6 if rrd.exists() else 0.0

        payloads = jpeg_payloads(log)
        floor_wall, floor_cpu = floor_run(payloads, args.workers)
        load1 = os.getloadavg()
        n = len(payloads)

        fl = report["flown"]
        print(f"images {n}, nodes {fl['nodes']}, measured links {fl['links_measured']}, "
              f"predicted {fl['links_predicted']}")
        print("stage timings (s):")
        for k, v in report["timings_s"].items():
            print(f"  {k:24s} {v:8.2f}")
        # The targets of the mission's size (an existing --log may not have --nodes images).
        wall_t, rss_t, rrd_t = TARGETS.get(n, (None, None, None))

        def verdict(x: float, target: float | None) -> str:
            return "" if target is None else f" [target < {target:g}] {'OK' if x < target else 'OVER'}"
        print(f"end to end wall (incl. interpreter start): {wall:8.1f} s  = {1e3 * wall / n:.1f} ms/image"
              f"{verdict(wall, wall_t)}")
        print(f"end to end CPU (user + system):            {cpu:8.1f} s  = {1e3 * cpu / n:.1f} ms/image")
        print(f"peak RSS of the analysis process:          {rss_mb:8.0f} MB ({usage.ru_maxrss / 1024:.0f} MiB)"
              f"{verdict(rss_mb, rss_t)}")
        print(f"recording:                                 {rrd_mb:8.1f} MB{verdict(rrd_mb, rrd_t)}")
        print(f"floor (decode + CLAHE + ORB, {args.workers} threads):     {floor_wall:8.1f} s wall, "
              f"{floor_cpu:.1f} s CPU = {1e3 * floor_cpu / n:.1f} ms/image CPU")
        print(f"analysis / floor: wall {wall / floor_wall:.2f}x, CPU {cpu / floor_cpu:.2f}x  [goal <= 2x]")
        print(f"load average before / after: {load0[0]:.1f} / {load1[0]:.1f} on {os.cpu_count()} cores")
        return 0
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
