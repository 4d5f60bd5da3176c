"""Benchmark of the mosaic stage on simulated 640 x 480 missions of 1,000 and 10,000 images.

Budget: the mosaic may add at most 20 % to the 10,000-image run (~150 s), about
3 ms per image including decoding the JPEG a second time at reduced size, with flat memory.

    .venv/bin/python benchmarks/bench_mosaic.py [--sizes 1000,10000] [--resolution 0.015]

Images: a lawnmower block of 1,000 images (crlb.survey.boustrophedon, d = 0.3 m, h = 0.8 m,
20 m lines; 1.5 m altitude, 40 deg FOV) rendered once from a replay.sim.seabed.Seabed with sensor
noise and JPEG q80, as replay.simulate writes them (held in memory, ~45 MB); the 10,000-image
mission flies that block ten times, each time further north, so every image sits at its true
pose relative to its neighbours (only the links across block seams see different seabed).
Links: every pair closer than C_thresh (the paper's predicted links, about twice the
measured ones).

Each size runs in a child process (its own peak RSS from os.wait4). In the same process,
the baseline cv2.imdecode of every image (full size, as the reader does, and reduced as the
mosaic does) is timed first, then the mosaic, then its outputs. Wall and CPU seconds; the
machine is shared, so the load average is printed with the figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


BLOCK = 1000


FOV_DEG, Z, W, H = 40.0, 1.5, 640, 480


def block_poses():
    from crlb.survey import boustrophedon

    return boustrophedon(0.3, 0.8, BLOCK, line_length=20.0)


def render_pool(path: Path) -> None:
    """The block's JPEGs, rendered once (in the parent, so the children's peak RSS is theirs)."""
    import cv2
    import numpy as np

    from replay.sim.seabed import Seabed, render_view

    fov = math.radians(FOV_DEG)
    block = block_poses()
    pad = 2 * Z * math.tan(fov / 2)
    lo, hi = block[:, :2].min(axis=0) - pad, block[:, :2].max(axis=0) + pad
    seabed = Seabed(seed=3, bounds=(*lo, *hi))
    jpegs = [cv2.imencode(".jpg", render_view(seabed, *p, Z, fov, W, H, rng=np.random.default_rng(i)),
                          [cv2.IMWRITE_JPEG_QUALITY, 80])[1] for i, p in enumerate(block)]
    np.savez(path, data=np.concatenate(jpegs), ends=np.cumsum([len(j) for j in jpegs]))


def rss_now_mb() -> float:
    """Current resident set size of this process, MB (Linux /proc)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return math.nan


def child(n: int, resolution: float, pool_path: Path) -> dict:
    import resource

    import cv2
    import numpy as np

    from replay.mosaic import MosaicBuilder, MosaicParams, decode_reduced, reduction_for, stage, write_picture
    from replay.mosaic.rerun_view import log_mosaic
    from replay.vision.pairs import candidate_pairs

    fov, z, w = math.radians(FOV_DEG), Z, W
    c_thresh = 2 * z * math.tan(fov / 2)
    with np.load(pool_path) as f:
        data, ends = f["data"], f["ends"]
    pool = [data[a:b].tobytes() for a, b in zip(np.r_[0, ends[:-1]], ends)]
    del data
    # The mission flies the block n / BLOCK times, each time further north.
    block = block_poses()
    height = block[:, 1].max() - block[:, 1].min() + 1.8
    poses = np.vstack([block + [0.0, b * height, 0.0] for b in range(math.ceil(n / BLOCK))])[:n]
    links = candidate_pairs(poses[:, :2], c_thresh)
    bufs = [pool[i % BLOCK] for i in range(n)]
    rss_setup = rss_now_mb()
    k = reduction_for(w, c_thresh, resolution)
    REDUCED = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
               8: cv2.IMREAD_REDUCED_GRAYSCALE_8}
    rss_setup = rss_now_mb()

    def timed(fn):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        return out, time.perf_counter() - t, time.process_time() - c

    def decode_all(flag: int) -> None:
        for b in bufs:
            cv2.imdecode(np.frombuffer(b, np.uint8), flag)

    _, full_w, full_c = timed(lambda: decode_all(cv2.IMREAD_GRAYSCALE))
    _, red_w, red_c = timed(lambda: decode_all(REDUCED[k]))
    params = MosaicParams(resolution_m=resolution)

    mosaic_held = 0

    def run(with_links: bool, worker_process: bool = False):
        nonlocal mosaic_held
        b = MosaicBuilder(fov, links=links if with_links else None, params=params, worker_process=worker_process)
        for i, buf in enumerate(bufs):
            b.add(i, decode_reduced(buf, k), poses[i], z)
        if b.meter is not None:
            mosaic_held = b.meter.peak_held
        return b.finish()

    def children_cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    plain, mos_w, mos_c = timed(lambda: run(False))
    rss_mosaic = rss_now_mb()
    plain.close()
    here, q_w, q_c = timed(lambda: run(True))
    rss_quality = rss_now_mb()
    peak_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    stage.MIN_LINKS = 0                      # the worker process whatever the number of links
    cpu0 = children_cpu()
    mosaic, qp_w, qp_c = timed(lambda: run(True, worker_process=True))
    qp_c += children_cpu() - cpu0
    same = all(np.array_equal(getattr(here.quality, f), getattr(mosaic.quality, f), equal_nan=True)
               for f in ("ncc", "null_sigma", "pixels", "reason"))
    here.close()

    import rerun as rr

    with tempfile.TemporaryDirectory() as tmp:
        pic, pic_w, pic_c = timed(lambda: mosaic.picture())
        _, png_w, png_c = timed(lambda: write_picture(Path(tmp) / "LOG.mosaic.png", pic))
        png_mb = (Path(tmp) / "LOG.mosaic.png").stat().st_size / 1e6

        def record():
            rec = rr.RecordingStream("bench-mosaic")
            rec.save(str(Path(tmp) / "m.rrd"))
            n_tiles = log_mosaic(rec, mosaic)
            rec.flush()
            rec.disconnect()
            return n_tiles
        n_tiles, rr_w, rr_c = timed(record)
        rrd_mb = (Path(tmp) / "m.rrd").stat().st_size / 1e6
    q = mosaic.quality
    out = dict(n=n, k=k, links=len(links), tiles=len(mosaic.canvas.store), spills=mosaic.canvas.store.spills,
               picture=list(pic.gray.shape), reduction=pic.reduction, png_mb=png_mb, rrd_mb=rrd_mb, rr_tiles=n_tiles,
               median_ncc=q.median, disagree=int(q.disagree.sum()),
               full_w=full_w, full_c=full_c, red_w=red_w, red_c=red_c, mos_w=mos_w, mos_c=mos_c, q_w=q_w, q_c=q_c,
               qp_w=qp_w, qp_c=qp_c, same=same, warnings=list(mosaic.warnings),
               pic_w=pic_w, png_w=png_w, rr_w=rr_w, rss_setup=rss_setup, rss_mosaic=rss_mosaic, rss_quality=rss_quality,
               peak_before=peak_before, peak_after=peak_after, held=mosaic_held)
    mosaic.close()
    return out




def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1000,10000")
    ap.add_argument("--resolution", type=float, default=0.015)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--pool", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.resolution, args.pool)))
        return 0
    tmp = tempfile.TemporaryDirectory(prefix="bench_mosaic.")
    pool = Path(tmp.name) / "pool.npz"
    t = time.perf_counter()
    render_pool(pool)
    print(f"rendered the {BLOCK}-image block in {time.perf_counter() - t:.1f} s "
          f"({pool.stat().st_size / 1e6:.0f} MB of JPEG)")
    for n in (int(s) for s in args.sizes.split(",")):
        load0 = os.getloadavg()
        proc = subprocess.Popen([sys.executable, __file__, "--child", str(n), "--resolution", str(args.resolution),
                                 "--pool", str(pool)], stdout=subprocess.PIPE, cwd=ROOT, text=True)
        out_text = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            print(f"{n} images: child failed")
            return 1
        r = json.loads(out_text)
        load1 = os.getloadavg()
        def per(s: float, n: int = n) -> float:
            return 1e3 * s / n

        print(f"== {n} images, 640x480 JPEG q80, mosaic {args.resolution * 100:g} cm/px, decode 1/{r['k']}, "
              f"{r['links']} links ({r['links'] / n:.1f} per image)")
        print(f"  cv2.imdecode full size        {per(r['full_w']):6.2f} ms/image wall  "
              f"{per(r['full_c']):6.2f} CPU")
        print(f"  cv2.imdecode reduced 1/{r['k']}        {per(r['red_w']):6.2f} ms/image wall  "
              f"{per(r['red_c']):6.2f} CPU")
        print(f"  decode 1/{r['k']} + mosaic            {per(r['mos_w']):6.2f} ms/image wall  "
              f"{per(r['mos_c']):6.2f} CPU"
              f"   = {r['mos_w'] / r['full_w']:.2f} x full decode (CPU {r['mos_c'] / r['full_c']:.2f} x)")
        print(f"  decode 1/{r['k']} + mosaic + quality  {per(r['q_w']):6.2f} ms/image wall  {per(r['q_c']):6.2f} CPU"
              f"   = {r['q_w'] / r['full_w']:.2f} x full decode (CPU {r['q_c'] / r['full_c']:.2f} x)")
        print(f"    quality in a worker process    {per(r['qp_w']):6.2f} ms/image wall  {per(r['qp_c']):6.2f} CPU"
              f"   = {r['qp_w'] / r['full_w']:.2f} x full decode, {r['q_w'] / r['qp_w']:.2f}x faster; "
              f"same scores: {r['same']}; warnings: {r['warnings'] or 'none'}")
        print(f"  outputs: assemble {r['pic_w']:.2f} s, PNG {r['png_w']:.2f} s ({r['png_mb']:.1f} MB, "
              f"{r['picture'][1]}x{r['picture'][0]} px, 1/{r['reduction']}), Rerun tiles {r['rr_w']:.2f} s "
              f"({r['rr_tiles']} tiles, {r['rrd_mb']:.1f} MB)")
        total = r["q_w"] + r["pic_w"] + r["png_w"] + r["rr_w"]
        cpu = r["q_c"] + r["pic_w"] + r["png_w"] + r["rr_w"]
        print(f"  mosaic added to the run (second decode, mosaic, quality, outputs): {total:.1f} s wall = "
              f"{1e3 * total / n:.2f} ms/image; {cpu:.1f} s with CPU time for the per-image part = "
              f"{1e3 * cpu / n:.2f} ms/image  [budget 3 ms/image: wall {'OK' if total / n <= 3e-3 else 'OVER'}, "
              f"CPU {'OK' if cpu / n <= 3e-3 else 'OVER'}]")
        print(f"  tiles {r['tiles']} ({r['spills']} spills to disk); quality held at most {r['held']} images; "
              f"median NCC {r['median_ncc']:.3f}, {r['disagree']} links disagree")
        print(f"  RSS: after set-up {r['rss_setup']:.0f} MB (imports, the JPEGs), with the mosaic "
              f"{r['rss_mosaic']:.0f} MB, with mosaic + quality {r['rss_quality']:.0f} MB; peak "
              f"{r['peak_before']:.0f} MB before the mosaic, {r['peak_after']:.0f} MB after it, "
              f"{usage.ru_maxrss / 1024:.0f} MB with the outputs")
        print(f"  load average {load0[0]:.2f} -> {load1[0]:.2f} (2 cores, shared)")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
