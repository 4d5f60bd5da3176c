"""Vision stage benchmark: rendered 640x480 JPEG images end to end through replay.vision
(decode + CLAHE + ORB + candidate pairs + matching of every candidate), against a bare
OpenCV loop doing the same detections and matching the same pairs, in the same process.

    .venv/bin/python benchmarks/bench_vision.py                 # simulate's default plan
    .venv/bin/python benchmarks/bench_vision.py --plan G        # the paper's dense plan G
    .venv/bin/python benchmarks/bench_vision.py --memory-nodes 10000

Figures printed:
- images/s of the stage as the main job runs it (2 worker threads, guided matching).
- ratio against the bare loop (cv2.imdecode, CLAHE, ORB, BFMatcher.knnMatch(k=2) on all
  descriptors + ratio test + estimateAffinePartial2D RANSAC, one pair after another).
- the same stage with guidance, the octave window and the keypoint cap off (exactly the
  bare loop's matches) on one thread: the pure overhead of the Python wrapping.
- peak traced memory (tracemalloc) for M images' features and links, extrapolated
  linearly to 10,000 images (features are O(1) per image; candidates O(1) per image for
  a fixed plan), and the process's peak RSS.
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import time
import tracemalloc
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from crlb.sensors import SensorModel
from replay.sim.seabed import Seabed, render_view
from replay.vision import FeatureExtractor, MatchParams, measure_links

PLANS = {"sim": (0.3, 0.8), "G": (0.2, 0.5), "I": (0.5, 0.6)}   # (d, h) metres


#: measure_links options that make it do exactly the bare loop's matching work.
SAME_WORK = dict(guided=False, octave_window=None, max_pair_keypoints=None)

def boustrophedon(n: int, d: float, h: float, length: float) -> np.ndarray:
    """(n, 3) states [x, y, yaw] spaced d along a lawn-mower path of trackline length `length`."""
    s = np.arange(n) * d
    period = length + h
    k = np.floor(s / period).astype(int)
    r = s - k * period
    out = np.zeros((n, 3))
    on_line = r < length
    fwd = k % 2 == 0
    out[:, 0] = np.where(on_line, np.where(fwd, r, length - r), np.where(fwd, length, 0.0))
    out[:, 1] = k * h + np.where(on_line, 0.0, r - length)
    out[:, 2] = np.where(on_line, np.where(fwd, 0.0, math.pi), math.pi / 2)
    return out


def render_jpegs(states: np.ndarray, model: SensorModel, seed: int = 0) -> list[bytes]:
    pad = model.c_thresh
    x0, y0 = states[:, :2].min(axis=0) - pad
    x1, y1 = states[:, :2].max(axis=0) + pad
    sb = Seabed(seed=seed, bounds=(x0, y0, x1, y1))
    rng = np.random.default_rng(seed)
    out = []
    for x, y, t in states:
        img = render_view(sb, x, y, t, model.scene_depth, model.fov, rng=rng)
        out.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes())
    return out


def dead_reckoned(states: np.ndarray, model: SensorModel, d: float, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dt = d / model.speed
    drift = np.cumsum(rng.normal(0, model.sigma_v * math.sqrt(dt * model.dvl_period), (len(states), 2)), axis=0)
    return np.column_stack([states[:, :2] + drift, states[:, 2] + rng.normal(0, model.sigma_h, len(states))])


def bare_loop(jpegs: list[bytes], pairs: np.ndarray, ext: FeatureExtractor) -> tuple[float, int]:
    """The textbook OpenCV loop: same detections (CLAHE + ORB, same parameters), every
    candidate pair matched with BFMatcher.knnMatch on all descriptors."""
    t0 = time.perf_counter()
    orb = cv2.ORB.create(nfeatures=ext.n_features, edgeThreshold=ext.edge_threshold,
                         patchSize=ext.edge_threshold, fastThreshold=ext.fast_threshold)
    clahe = cv2.createCLAHE(clipLimit=ext.clahe_clip, tileGridSize=ext.clahe_tiles)
    kps, descs = [], []
    for buf in jpegs:
        g = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert g is not None          # the benchmark's own renders
        k, d = orb.detectAndCompute(clahe.apply(g), None)
        kps.append(np.array([p.pt for p in k], np.float32).reshape(-1, 2))
        descs.append(d)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    links = 0
    for i, j in pairs:
        knn = bf.knnMatch(descs[i], descs[j], k=2)
        good = [m for m in knn if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        if len(good) < 8:
            continue
        pa = kps[i][[m[0].queryIdx for m in good]]
        pb = kps[j][[m[0].trainIdx for m in good]]
        A, mask = cv2.estimateAffinePartial2D(pb, pa, method=cv2.RANSAC, ransacReprojThreshold=3.0,
                                              maxIters=2000, confidence=0.995, refineIters=10)
        links += int(A is not None and mask.sum() >= 20)
    return time.perf_counter() - t0, links


def stage(jpegs: list[bytes], dr: np.ndarray, model: SensorModel, workers: int, guided: bool = True,
          octave_window: int | None = 1, max_pair_keypoints: int | None = 500):
    t0 = time.perf_counter()
    ext = FeatureExtractor()
    feats = ext.extract_many(jpegs, workers=workers)
    t1 = time.perf_counter()
    res = measure_links(feats, dr, model, guided=guided, params=MatchParams(octave_window=octave_window,
                                                                    max_pair_keypoints=max_pair_keypoints),
                        workers=workers)
    t2 = time.perf_counter()
    return t2 - t0, t1 - t0, t2 - t1, res, feats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plan", choices=sorted(PLANS), default="sim", help="(d, h): sim (0.3, 0.8) "
                    "= simulate's default, G (0.2, 0.5), I (0.5, 0.6)")
    ap.add_argument("--nodes", type=int, default=400)
    ap.add_argument("--line-length", type=float, default=10.0)
    ap.add_argument("--memory-nodes", type=int, default=2000,
                    help="images whose features are kept for the memory figure (cycled renders)")
    ap.add_argument("--repeat", type=int, default=2, help="timed repetitions (best is reported)")
    args = ap.parse_args()

    model = SensorModel()
    d, h = PLANS[args.plan]
    states = boustrophedon(args.nodes, d, h, args.line_length)
    t = time.perf_counter()
    jpegs = render_jpegs(states, model)
    print(f"plan {args.plan}: d={d} m h={h} m, {args.nodes} images 640x480 JPEG q80 "
          f"(rendered in {time.perf_counter() - t:.1f} s, not timed); C_thresh {model.c_thresh:.4f} m; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    dr = dead_reckoned(states, model, d)
    cv2_threads = cv2.getNumThreads()

    best: dict[str, tuple[Any, ...]] = {}      # stage(...)'s results, and the bare loop's (s, links)
    for _ in range(args.repeat):
        for key, kw in (("stage 2 threads", dict(workers=2)),
                        ("stage 1 thread", dict(workers=1)),
                        ("stage same-work 2 threads", dict(workers=2, **SAME_WORK)),
                        ("stage same-work 1 thread", dict(workers=1, **SAME_WORK))):
            r = stage(jpegs, dr, model, **kw)
            if key not in best or r[0] < best[key][0]:
                best[key] = r
        res_plain = best["stage same-work 1 thread"][3]
        # Right after the same-work run, so both see about the same machine load.
        bt, blinks = bare_loop(jpegs, res_plain.candidates, FeatureExtractor())
        best["bare"] = min(best.get("bare", (np.inf, 0)), (bt, blinks))

    n = args.nodes
    res = best["stage 2 threads"][3]
    bare_t = best["bare"][0]
    print(f"candidate pairs {res.n_candidates} ({res.n_candidates / n:.1f} per image, radius "
          f"{res.radius_m:.3f} m = C_thresh + {res.margin_m:.3f} m); links measured {res.n_links}")
    print(f"{'run':32s} {'total s':>8s} {'images/s':>9s} {'extract s':>9s} {'match s':>8s} {'links':>6s} "
          f"{'vs bare':>8s}")
    for key in ("stage 2 threads", "stage 1 thread", "stage same-work 2 threads", "stage same-work 1 thread"):
        tot, te, tm, r, _ = best[key]
        print(f"{key:32s} {tot:8.2f} {n / tot:9.1f} {te:9.2f} {tm:8.2f} {r.n_links:6d} {tot / bare_t:8.2f}")
    print(f"{'bare OpenCV loop (1 thread)':32s} {bare_t:8.2f} {n / bare_t:9.1f} {'':9s} {'':8s} "
          f"{best['bare'][1]:6d} {1.0:8.2f}")
    print(f"(OpenCV internal threads: {cv2_threads}; 'same-work' = {SAME_WORK}: "
          f"the bare loop's exact matches)")

    # ------------------------------------------------------------------ memory
    m = args.memory_nodes
    reps = [jpegs[k % n] for k in range(m)]
    sm = boustrophedon(m, d, h, args.line_length)
    drm = dead_reckoned(sm, model, d)
    del best
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    t = time.perf_counter()
    feats = FeatureExtractor().extract_many(reps, workers=2)
    after_feats = tracemalloc.get_traced_memory()[0] - base
    # Links on cycled images: the matching results are meaningless, the memory is not.
    res = measure_links(feats, drm, model, workers=2)
    cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    elapsed = time.perf_counter() - t
    per = (peak - base) / m
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"memory: {m} images -> features {after_feats / 2**20:.1f} MiB ({after_feats / m / 1024:.1f} KiB/image), "
          f"peak traced with links {(peak - base) / 2**20:.1f} MiB ({res.n_candidates} candidates), "
          f"{elapsed:.1f} s")
    print(f"memory extrapolated to 10,000 images: {per * 10000 / 2**30:.3f} GiB traced "
          f"+ process peak RSS so far {rss:.0f} MiB (interpreter, OpenCV, renders of this run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
