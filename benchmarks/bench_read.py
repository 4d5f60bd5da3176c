"""Reading speed and memory of `read_survey` against a bare mcap loop over the same file.

    .venv/bin/python benchmarks/bench_read.py [--images 1000] [--repeat 3] [--keep DIR]

Writes a 1,000-image 640x480 JPEG MCAP (ROS 2 CDR; DVL 5 Hz, heading 10 Hz, images 1 Hz) in a
temporary directory, then times, each in a fresh subprocess (so peak RSS is per variant):

  bare      for _ in make_reader(f, [DecoderFactory()]).iter_decoded_messages(): pass
  nosink    read_survey(path)                                 (images not decoded)
  full      read_survey(path, image_sink=drop)                (every JPEG decoded at 640x480)
  reduce2   read_survey(path, image_sink=drop, image_reduce=2) (JPEG DCT-scaled to 320x240)
  reduce4   read_survey(path, image_sink=drop, image_reduce=4)

Prints wall time (best of --repeat), MB/s of file, the speed ratio against `bare` (the target
is >= 0.5, with images decoded lazily or downscaled once), peak RSS and the tracemalloc peak of
Python/numpy allocations (a separate run, tracemalloc slows Python down).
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

VARIANTS = ("bare", "nosink", "full", "reduce2", "reduce4")


def write_mission(path: Path, n_images: int, seed: int = 0) -> None:
    """A seabed-like texture seen along a straight track, written with mcap_ros2's Writer."""
    import cv2
    from mcap_ros2.writer import Writer

    from replay.logs import types as T

    st = T.typestore(2)
    rng = np.random.default_rng(seed)
    tex = rng.normal(128, 40, (480 + 64, 4000)).astype(np.float32)
    tex = cv2.GaussianBlur(tex, (0, 0), 2.0)
    tex = np.clip(tex + rng.normal(0, 6, tex.shape), 0, 255).astype(np.uint8)
    t0 = 1_700_000_000_000_000_000
    with open(path, "wb") as f:
        w = Writer(f)
        sch = {k: w.register_msgdef(k, st.generate_msgdef(k, ros_version=2)[0])
               for k in (T.DVL, T.IMU, T.COMPRESSED)}

        def hdr(t):
            return {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base_link"}

        dur_ns = n_images * 10**9
        events = [(k * 200_000_000, 0) for k in range(dur_ns // 200_000_000)]
        events += [(k * 100_000_000 + 50_000_000, 1) for k in range(dur_ns // 100_000_000)]
        events += [(k * 10**9 + 30_000_000, 2) for k in range(n_images)]
        events.sort()
        for dt, kind in events:
            t = t0 + dt
            if kind == 0:
                msg = {"header": hdr(t), "velocity_mode": 1, "dvl_type": 0,
                       "velocity": {"x": 0.5, "y": 0.01, "z": 0.0}, "velocity_covar": [-1.0] * 9,
                       "altitude": 2.0, "course_gnd": 0.0, "speed_gnd": 0.5, "num_good_beams": 4,
                       "sound_speed": 1500.0, "beam_ranges_valid": True,
                       "beam_velocities_valid": True,
                       "beam_unit_vec": [{"x": 0.0, "y": 0.0, "z": 1.0}] * 4,
                       "range": [2.3] * 4, "range_covar": [0.01] * 4, "beam_quality": [1.0] * 4,
                       "beam_velocity": [0.1] * 4, "beam_velocity_covar": [0.01] * 4}
                w.write_message("/dvl", sch[T.DVL], msg, log_time=t, publish_time=t)
            elif kind == 1:
                msg = {"header": hdr(t), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                       "orientation_covariance": [0.0003] + [0.0] * 8,
                       "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "angular_velocity_covariance": [0.0] * 9,
                       "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
                       "linear_acceleration_covariance": [0.0] * 9}
                w.write_message("/imu", sch[T.IMU], msg, log_time=t, publish_time=t)
            else:
                i = dt // 10**9
                x = (i * 3) % (tex.shape[1] - 640)
                ok, buf = cv2.imencode(".jpg", tex[32:512, x:x + 640], [cv2.IMWRITE_JPEG_QUALITY, 90])
                w.write_message("/camera/image/compressed", sch[T.COMPRESSED],
                                {"header": hdr(t), "format": "jpeg", "data": buf.tobytes()},
                                log_time=t, publish_time=t)
        w.finish()


def run_variant(variant: str, path: str, trace: bool) -> dict:
    """Run one variant in this process; return its figures."""
    if trace:
        import tracemalloc
        tracemalloc.start()
    t = time.perf_counter()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    n = 0
    if variant == "bare":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        with open(path, "rb") as f:
            for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n += 1
    else:
        from replay.logs.logfile import read_survey
        shapes = []

        def drop(i, ts, img):  # keeps nothing
            if not shapes and img is not None:
                shapes.append(img.shape)

        kw = {} if variant == "nosink" else {"image_sink": drop}
        if variant.startswith("reduce"):
            kw["image_reduce"] = int(variant[-1])
        s = read_survey(path, **kw)
        n = len(s.dvl.t) + len(s.heading.t) + len(s.image_t)
        n_shape = shapes[0] if shapes else None
    ru = resource.getrusage(resource.RUSAGE_SELF)
    cpu = ru.ru_utime + ru.ru_stime - ru0.ru_utime - ru0.ru_stime
    out = {"variant": variant, "seconds": time.perf_counter() - t, "cpu_s": cpu, "messages": n,
           "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if variant not in ("bare", "nosink"):
        out["image_shape"] = list(n_shape) if n_shape else None
    if trace:
        out["traced_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
    return out


def _sub(variant: str, path: str, trace: bool = False) -> dict:
    cmd = [sys.executable, __file__, "--variant", variant, "--file", path]
    if trace:
        cmd.append("--trace")
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", type=Path, help="write the MCAP here and keep it")
    ap.add_argument("--variant", choices=VARIANTS, help=argparse.SUPPRESS)
    ap.add_argument("--file", help=argparse.SUPPRESS)
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--write", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.write:
        write_mission(Path(a.write), a.images)
        return
    if a.variant:
        print(json.dumps(run_variant(a.variant, a.file, a.trace)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = (a.keep or Path(tmp)) / "bench_mission.mcap"
        path.parent.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        # in a child process: a forked/exec'd child's peak RSS starts from its parent's
        subprocess.run([sys.executable, __file__, "--write", str(path), "--images",
                        str(a.images)], check=True)
        size_mb = path.stat().st_size / 1e6
        print(f"wrote {path.name}: {a.images} JPEG 640x480 images, DVL 5 Hz, heading 10 Hz, "
              f"{size_mb:.1f} MB in {time.perf_counter() - t:.1f} s")
        print(f"load average: {os.getloadavg()[0]:.2f} (2 cores); best of {a.repeat} runs\n")
        best: dict[str, dict] = {}
        for _ in range(a.repeat):  # interleave variants so load changes hit all of them
            for v in VARIANTS:
                r = _sub(v, str(path))
                if v not in best or r["seconds"] < best[v]["seconds"]:
                    best[v] = r
        traced = {v: _sub(v, str(path), trace=True)["traced_peak_mb"] for v in VARIANTS}
        bare = best["bare"]["seconds"]
        print(f"{'variant':9s} {'seconds':>8s} {'MB/s':>7s} {'ratio':>6s} {'CPU s':>6s} "
              f"{'peak RSS MB':>11s} {'traced MB':>9s}  images to sink")
        for v in VARIANTS:
            r = best[v]
            print(f"{v:9s} {r['seconds']:8.2f} {size_mb / r['seconds']:7.1f} "
                  f"{bare / r['seconds']:6.2f} {r['cpu_s']:6.2f} {r['maxrss_mb']:11.0f} "
                  f"{traced[v]:9.1f}  "
                  f"{r.get('image_shape', '-')}")
        print("\nratio = bare loop time / variant time (>= 0.5 required for the lazy or "
              "downscaled read);\nCPU s = user + system time of the variant (all threads): "
              "the load-independent cost")


if __name__ == "__main__":
    main()
