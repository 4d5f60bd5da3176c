"""Benchmark of survey-replay on dask.distributed: one big mission and a batch of
missions, on LocalClusters of 1 and 2 worker processes (one thread each), against the
single-process run in the same process.

    .venv/bin/python benchmarks/bench_dask.py [--images 4000] [--small 1000] [--missions 8]
        [--mission-images 300] [--keep DIR]

Goals: with 2 workers at least 1.5x the 1-worker speed for the mission and 1.7x for
the batch; the driver's peak memory flat with the number of images (no features on the driver).

Figures: wall seconds of each run, with the 1-minute load average when it ended (the machine
is shared: other developers' jobs take cores), the speed-up 1 -> 2 workers, the overhead of a
1-worker cluster over the single-process run with one thread (the same compute), and the
driver's peak RSS above its level before the run (sampled every 20 ms; workers are other
processes), for a mission of --small and of --images images. Missions are simulated first
(640 x 480, not timed) and cached in --keep.
"""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class PeakRss:
    """Peak resident memory of this process above its level at start, MB (sampled)."""

    def __enter__(self) -> PeakRss:
        import psutil

        self.proc = psutil.Process()
        self.base = self.peak = self.proc.memory_info().rss
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._sample, daemon=True)
        self.thread.start()
        return self

    def _sample(self) -> None:
        while not self.stop.wait(0.02):
            self.peak = max(self.peak, self.proc.memory_info().rss)

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()

    @property
    def mb(self) -> float:
        return (self.peak - self.base) / 1e6


def load() -> str:
    return f"load {os.getloadavg()[0]:.2f}"


def simulate(path: Path, images: int, seed: int) -> Path:
    from replay.sim.mission import MissionConfig
    from replay.sim.writers import write_mission

    if not path.exists():
        t = time.perf_counter()
        write_mission(MissionConfig(nodes=images, line_length=20.0, image_size=(640, 480), seed=seed,
                                    featureless=((5.0, 2.0, 12.0, 4.0),)), path)
        print(f"  simulated {path.name}: {path.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t:.0f} s",
              flush=True)
    return path


def cluster(n: int):
    from distributed import Client, LocalCluster

    c = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                     silence_logs=logging.ERROR)
    return c, Client(c)


def warm(client) -> None:
    """Import the analysis on every worker before timing (a cold worker spends ~2 s on imports)."""
    client.run(lambda: __import__("replay.distributed.slices") and __import__("replay.api"))


def _cpu_s() -> float:
    import psutil

    t = psutil.Process().cpu_times()
    return t.user + t.system


def cpu_seconds(client=None) -> float:
    """CPU seconds used so far by this process and (with a client) by every worker process."""
    own = _cpu_s()
    if client is None:
        return own
    return own + sum(client.run(_cpu_s).values())


def analyse(log: Path, out: Path, threads: int, client=None) -> tuple[float, dict, float]:
    import replay
    from replay import AnalysisConfig, OutputConfig
    from replay.distributed.mission import ClusterStages

    config = AnalysisConfig(log=log, workers=threads)
    outputs = OutputConfig(out_dir=out, quiet=True)
    stages = ClusterStages(client).stages() if client is not None else None
    cpu0 = cpu_seconds(client)
    with PeakRss() as mem:
        t = time.perf_counter()
        outcome = replay.analyse(config, outputs, stages=stages)
        wall = time.perf_counter() - t
    timings = dict(outcome.report["timings_s"], cpu_s=cpu_seconds(client) - cpu0)
    return wall, timings, mem.mb


def stage_line(timings: dict) -> str:
    keys = ("read log + features", "vision links", "mosaic", "write rrd")
    return f"CPU {timings['cpu_s']:.1f} s; " + ", ".join(f"{k} {timings.get(k, 0):.1f} s" for k in keys)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=4000)
    ap.add_argument("--small", type=int, default=1000, help="a smaller mission, for the driver's memory")
    ap.add_argument("--missions", type=int, default=8)
    ap.add_argument("--mission-images", type=int, default=300)
    ap.add_argument("--keep", type=Path)
    args = ap.parse_args()
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_dask."))
    work.mkdir(parents=True, exist_ok=True)
    print(f"cpus {os.cpu_count()}, {load()}; work dir {work}", flush=True)
    big = simulate(work / f"mission{args.images}.mcap", args.images, 7)
    small = simulate(work / f"mission{args.small}.mcap", args.small, 7)
    dives = [simulate(work / f"dive{k}.mcap", args.mission_images, 100 + k) for k in range(args.missions)]
    out = work / "out"

    # ---------------------------------------------------------------- one mission
    print(f"\n== one mission of {args.images} images", flush=True)
    mission: dict[str, float] = {}
    for n in (1, 2):
        c, client = cluster(n)
        try:
            warm(client)
            if n == 1:
                wall, tm, mb = analyse(small, out / "small", 1, client)
                print(f"  driver peak RSS, {args.small} images on 1 worker: +{mb:.0f} MB ({wall:.1f} s)", flush=True)
            wall, tm, mb = analyse(big, out / f"w{n}", 1, client)
            mission[f"w{n}"] = wall
            print(f"  {n} worker(s): {wall:.1f} s ({stage_line(tm)}); driver peak RSS +{mb:.0f} MB; {load()}",
                  flush=True)
        finally:
            client.close()
            c.close()
    for threads in (1, 2):
        wall, tm, mb = analyse(big, out / f"local{threads}", threads)
        mission[f"local{threads}"] = wall
        print(f"  single process, {threads} thread(s): {wall:.1f} s ({stage_line(tm)}); peak RSS +{mb:.0f} MB; "
              f"{load()}", flush=True)
    print(f"  speed-up 1 -> 2 workers: {mission['w1'] / mission['w2']:.2f}x (goal 1.5x); "
          f"2 workers vs single process (2 threads): {mission['local2'] / mission['w2']:.2f}x; "
          f"overhead of 1 worker over 1 thread: {100 * (mission['w1'] / mission['local1'] - 1):+.0f} %", flush=True)

    # ---------------------------------------------------------------- a batch
    print(f"\n== a batch of {args.missions} missions of {args.mission_images} images", flush=True)
    import replay
    from replay import AnalysisConfig, OutputConfig
    from replay.distributed.batch import MissionTask, mission_name, run_batch

    def tasks(where: Path) -> list:
        return [MissionTask(mission_name(d), d, where / mission_name(d), AnalysisConfig(log=d, workers=1),
                            OutputConfig(out_dir=where / mission_name(d), quiet=True), "") for d in dives]

    batch: dict[str, float] = {}
    for n in (1, 2):
        c, client = cluster(n)
        try:
            warm(client)
            cpu0 = cpu_seconds(client)
            with PeakRss() as mem:
                t = time.perf_counter()
                outcomes = run_batch(client, tasks(out / f"batch{n}"))
                batch[f"w{n}"] = time.perf_counter() - t
            batch[f"cpu{n}"] = cpu_seconds(client) - cpu0
            assert all(o.ok for o in outcomes), [o.message for o in outcomes if not o.ok]
            print(f"  {n} worker(s): {batch[f'w{n}']:.1f} s (CPU {batch[f'cpu{n}']:.1f} s); driver peak RSS "
                  f"+{mem.mb:.0f} MB; {load()}", flush=True)
        finally:
            client.close()
            c.close()
    t, cpu0 = time.perf_counter(), cpu_seconds()
    for task in tasks(out / "serial"):
        replay.analyse(AnalysisConfig(log=task.log, workers=1), task.outputs)
    batch["serial1"] = time.perf_counter() - t
    print(f"  single process, one mission after the other, 1 thread: {batch['serial1']:.1f} s "
          f"(CPU {cpu_seconds() - cpu0:.1f} s); {load()}", flush=True)
    print(f"  speed-up 1 -> 2 workers: {batch['w1'] / batch['w2']:.2f}x (goal 1.7x); "
          f"overhead of 1 worker over the serial loop: {100 * (batch['w1'] / batch['serial1'] - 1):+.0f} %", flush=True)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
