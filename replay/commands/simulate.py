"""`survey-replay simulate OUT`: write a synthetic survey log (ROS 2 MCAP, ROS 1 bag, ROS 2 bag).

The vehicle flies a boustrophedon (crlb.survey) at constant speed with a little current and
heading wander; DVL bottom track, IMU heading, rendered seabed images (JPEG) and the ground
truth pose are written in log-time order. Same --seed -> identical samples in every format.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError, UsageError
from .argtypes import accept_negative_values, lat_lon

if TYPE_CHECKING:
    from ..sim.mission import MissionConfig


def _floats(option: str, text: str, n: int) -> tuple[float, ...]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != n or not all(map(math.isfinite, values)):
        raise UsageError(f"{option} {text!r}: need {n} comma-separated numbers")
    return values


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise UsageError(f"--image-size {text!r}: need WxH in pixels, e.g. 640x480") from None


def _index_range(text: str) -> tuple[int, int]:
    """FIRST:LAST image indices (inclusive)."""
    try:
        first, last = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: need FIRST:LAST image indices, e.g. 40:45") from None
    if not 0 <= first <= last:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= FIRST <= LAST")
    return first, last


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # `--featureless -3,-1,2,4`, `--current -0.02,0.01` and `--origin -33.86,151.21` as typed
    accept_negative_values(parser)
    parser.add_argument("out", metavar="OUT",
                        help="output: FILE.mcap (ROS 2 MCAP), FILE.bag (ROS 1), or a directory (ROS 2 bag)")
    parser.add_argument("--format", choices=("mcap", "ros1", "ros2"), default=None,
                        help="output format (default: from OUT's suffix: .mcap, .bag, else ros2)")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")
    g = parser.add_argument_group("survey geometry")
    g.add_argument("--nodes", type=int, default=200, metavar="N", help="number of images, one per node (default 200)")
    g.add_argument("--d", type=float, default=0.3, metavar="M", help="image spacing along the path, m (default 0.3)")
    g.add_argument("--h", type=float, default=0.8, metavar="M", help="trackline spacing, m (default 0.8)")
    g.add_argument("--line-length", type=float, default=10.0, metavar="M", help="trackline length, m (default 10)")
    g.add_argument("--speed", type=float, default=0.2, metavar="M/S", help="ground speed, m/s (default 0.2)")
    g.add_argument("--current", default="0.02,0.01", metavar="CE,CN",
                   help="water current east,north, m/s (default 0.02,0.01)")
    g.add_argument("--heading-wander", type=float, default=2.0, metavar="DEG",
                   help="amplitude of the slow yaw wander, deg (default 2)")
    c = parser.add_argument_group("camera and seabed")
    c.add_argument("--scene-depth", type=float, default=1.5, metavar="M",
                   help="altitude above the seabed, m (default 1.5)")
    c.add_argument("--fov", type=float, default=40.0, metavar="DEG",
                   help="field of view across the image width, deg (default 40)")
    c.add_argument("--camera-yaw", type=float, default=0.0, metavar="DEG",
                   help="camera mount: rotation of image +u from body forward, deg counter-clockwise (default 0)")
    c.add_argument("--camera-info", action="store_true",
                   help="also write sensor_msgs/CameraInfo on /camera/camera_info (pinhole K of --fov)")
    c.add_argument("--tf-static", action="store_true",
                   help="also write the camera mount on /tf_static (base_link -> camera_link -> "
                   "camera_optical_frame; images stamped in the optical frame)")
    c.add_argument("--image-size", default="640x480", metavar="WxH", help="image size, px (default 640x480)")
    c.add_argument("--jpeg-quality", type=int, default=80, metavar="Q", help="JPEG quality 1..100 (default 80)")
    c.add_argument("--featureless", action="append", default=[], metavar="X0,Y0,X1,Y1",
                   help="featureless sand rectangle in ENU metres (repeatable)")
    c.add_argument("--seed", type=int, default=0, metavar="N",
                   help="seed of the path, sensor and image noise and of the seabed (default 0)")
    s = parser.add_argument_group("sensors")
    s.add_argument("--dvl-rate", type=float, default=5.0, metavar="HZ", help="DVL rate, Hz (default 5)")
    s.add_argument("--sigma-v", type=float, default=0.012, metavar="M/S",
                   help="DVL velocity noise per axis, m/s (default 0.012)")
    s.add_argument("--heading-rate", type=float, default=10.0, metavar="HZ", help="heading (IMU) rate, Hz (default 10)")
    s.add_argument("--sigma-h", type=float, default=1.0, metavar="DEG", help="heading noise, deg (default 1)")
    s.add_argument("--dvl-invalid", type=float, default=0.0, metavar="FRACTION",
                   help="share of the DVL pings written invalid (no bottom lock, garbage velocity), "
                        "as real drivers do (default 0)")
    s.add_argument("--origin", type=lat_lon, default=None, metavar="LAT,LON",
                   help="WGS 84 position of node 0 (the world's 0,0), decimal degrees: also write a "
                   "sensor_msgs/NavSatFix on /gps/fix, a fix at the surface at the log start and no fix "
                   "(NaN) under water")
    s.add_argument("--vehicle-depth", type=float, default=None, metavar="M",
                   help="also write the vehicle's depth below the surface (m) on /depth (std_msgs/Float64)")
    s.add_argument("--drop-images", action="append", type=_index_range, default=[], metavar="FIRST:LAST",
                   help="lose images FIRST..LAST (indices, inclusive; repeatable): not written, the other "
                   "sensors go on (a coverage holiday)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


#: MissionConfig field -> the flag that sets it (for error messages).
FLAGS = {"nodes": "--nodes", "d": "--d", "h": "--h", "line_length": "--line-length", "speed": "--speed",
         "scene_depth": "--scene-depth", "fov_deg": "--fov", "camera_yaw_deg": "--camera-yaw",
         "image_size": "--image-size",
         "featureless": "--featureless", "current": "--current", "heading_wander_deg": "--heading-wander",
         "sigma_v": "--sigma-v", "sigma_h_deg": "--sigma-h", "dvl_rate": "--dvl-rate",
         "heading_rate": "--heading-rate", "dvl_invalid_fraction": "--dvl-invalid",
         "jpeg_quality": "--jpeg-quality", "seed": "--seed",
         "format": "--format", "origin": "--origin", "drop_images": "--drop-images",
         "vehicle_depth": "--vehicle-depth"}


def _for_command_line(exc: ConfigError) -> Exception:
    return exc.for_option(FLAGS[exc.field]) if exc.field in FLAGS else exc


def config_from_args(args: argparse.Namespace) -> MissionConfig:
    """The mission of the command line (a bad value: UsageError naming its flag)."""
    try:
        return _mission_config(args)
    except ConfigError as exc:
        raise _for_command_line(exc) from None


def _mission_config(args: argparse.Namespace) -> MissionConfig:
    from ..sim.mission import MissionConfig

    return MissionConfig(
        nodes=args.nodes, d=args.d, h=args.h, line_length=args.line_length, speed=args.speed,
        scene_depth=args.scene_depth, fov_deg=args.fov, camera_yaw_deg=args.camera_yaw,
        camera_info=args.camera_info, tf_static=args.tf_static, image_size=_image_size(args.image_size),
        featureless=tuple(_floats("--featureless", f, 4) for f in args.featureless),  # type: ignore[misc]
        current=_floats("--current", args.current, 2),  # type: ignore[arg-type]
        heading_wander_deg=args.heading_wander, sigma_v=args.sigma_v, sigma_h_deg=args.sigma_h,
        dvl_rate=args.dvl_rate, heading_rate=args.heading_rate, dvl_invalid_fraction=args.dvl_invalid,
        jpeg_quality=args.jpeg_quality, seed=args.seed, origin=args.origin, drop_images=tuple(args.drop_images),
        vehicle_depth=args.vehicle_depth)


def run(args: argparse.Namespace) -> int:
    from ..output.progress import ProgressBars
    from ..sim.writers import write_mission

    cfg = config_from_args(args)
    out = Path(args.out)
    with ProgressBars(quiet=args.quiet or not sys.stderr.isatty(), transient=True) as bars:
        update = bars.task(f"simulate {out.name}", None, "")
        try:
            summary = write_mission(cfg, out, fmt=args.format, force=args.force,
                                    on_progress=lambda done, total: update(done, total) if done % 50 == 0 else None)
        except ConfigError as exc:
            raise _for_command_line(exc) from None
    if not args.quiet:
        lines = [f"wrote {summary.path} ({summary.format}, {summary.bytes / 1e6:.2f} MB, "
                 f"{summary.duration_s:.1f} s of mission)"]
        for kind, (topic, msgtype) in summary.topics.items():
            lines.append(f"  {topic:<30} {msgtype:<34} {summary.counts[kind]:>6}")
        lines.append(f"  C_thresh {cfg.c_thresh:.4f} m, seabed raster {summary.seabed_resolution_m * 1000:.2f} mm/cell")
        print("\n".join(lines))
    return 0
