"""`survey-replay LOG` / `survey-replay analyze LOG`: flown vs re-planned CRLB, featureless
re-plan, Rerun recording, report, CSVs and PNG (docs/architecture.md).

This module maps the command line to the configuration (`AnalysisConfig`, `OutputConfig`),
calls `replay.analyse` (`replay.api`) and prints the run's summary; configuration errors are
worded with the flag that sets the field (`FLAGS`).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..analysis import AnalysisConfig, CameraConfig, ModelConfig, OutputConfig
from ..analysis.config import DEFAULT_MOSAIC_RESOLUTION_M
from ..analysis.implementations import StageImplementations
from ..api import Outcome, analyse
from ..errors import ConfigError
from ..logs.selection import TopicSelection
from ..record.budget import ImageBudget
from .argtypes import (
    MODEL_FLAGS,
    add_model_options,
    angle_deg,
    fov_deg,
    integer_at_least,
    non_negative,
    positive,
    topic_field,
)
from .geo_options import GEO_FLAGS, add_geo_options, geo_fields

#: Configuration field -> the flag that sets it (for error messages).
FLAGS = {"dvl": "--dvl", "dvl_field": "--dvl", "heading": "--heading", "images": "--images",
         "altitude": "--altitude", "ground_truth": "--ground-truth", "frame": "--frame",
         "heading_units": "--heading-units", "fov_deg": "--fov", "scene_depth_m": "--scene-depth",
         "mount_yaw_deg": "--camera-yaw", "featureless_threshold": "--featureless-threshold",
         "suggest_max_std_m": "--suggest-max-std", "workers": "--workers", "node_period_s": "--node-period",
         "rrd": "--rrd", "connect": "--connect", "camera_frame": "--camera-frame", "noise": "--noise",
         "mosaic_resolution_m": "--mosaic-resolution", "rrd_images": "--rrd-images", **MODEL_FLAGS, **GEO_FLAGS}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="survey log: .mcap, ROS 1 .bag, or ROS 2 bag directory")
    add_analysis_options(parser)


def add_analysis_options(parser: argparse.ArgumentParser, single_log: bool = True) -> None:
    """The options of one analysis. single_log False (`survey-replay batch`): without --out,
    --rrd PATH, --spawn, --connect and the thread count, which the batch decides per mission."""
    o = parser.add_argument_group("outputs")
    if single_log:
        o.add_argument("--out", metavar="DIR", type=Path,
                       help="output directory (default: beside the log); files are named after the log")
        rrd = o.add_mutually_exclusive_group()
        rrd.add_argument("--rrd", metavar="PATH", type=Path, help="save the Rerun recording here "
                         "(default: DIR/<log>.rrd)")
        rrd.add_argument("--no-rrd", action="store_true", help="do not save a Rerun recording")
        o.add_argument("--spawn", action="store_true", help="open a Rerun viewer and stream to it live")
        o.add_argument("--connect", metavar="URL", help="stream live to a running Rerun viewer "
                       "(e.g. rerun+http://127.0.0.1:9876/proxy)")
    else:
        o.add_argument("--no-rrd", action="store_true", help="do not save the Rerun recordings")
    o.add_argument("--no-png", action="store_true", help="do not write the summary PNG")
    o.add_argument("--rrd-images", type=rrd_images, default=ImageBudget().count, metavar="all|N|none",
                   help=f"images the recording keeps: all, none, or N: the first N, then about N more spread "
                        f"over the mission, and every image that looks featureless (default "
                        f"{ImageBudget().count})")
    mos = o.add_mutually_exclusive_group()
    mos.add_argument("--no-mosaic", action="store_true",
                     help="do not build the photomosaic (LOG.mosaic.png and .pgw, the seabed under the summary "
                     "picture and the recording's maps)")
    mos.add_argument("--mosaic-resolution", type=positive, default=DEFAULT_MOSAIC_RESOLUTION_M, metavar="M",
                     help=f"photomosaic metres per pixel (default {DEFAULT_MOSAIC_RESOLUTION_M})")
    o.add_argument("--quiet", action="store_true", help="no progress bars or summary table")
    t = parser.add_argument_group("topics and conventions")
    t.add_argument("--dvl", metavar="TOPIC[:FIELD.PATH]", type=topic_field,
                   help="topic to use as DVL (default: detected), optionally with the field path of its "
                   "velocity vector, e.g. /dvl:velocity.mean (any message type)")
    for role in ("heading", "images", "altitude"):
        t.add_argument(f"--{role}", metavar="TOPIC", help=f"topic to use as {role} (default: detected)")
    t.add_argument("--ground-truth", metavar="TOPIC",
                   help="topic with the true poses (geometry_msgs Pose/Odometry types) to check the SLAM "
                   "estimate and the bound against (default: detected, e.g. /ground_truth/pose)")
    t.add_argument("--frame", choices=("enu", "ned"), default="enu",
                   help="the log's frames: enu (ENU world, FLU body: ROS REP 103, the default) or ned (NED "
                   "world, FRD body)")
    t.add_argument("--heading-units", choices=("deg", "rad"), default="deg",
                   help="units of a plain Float64 heading topic (default deg)")
    m = parser.add_argument_group("camera and model")
    m.add_argument("--fov", type=fov_deg, default=None, metavar="DEG",
                   help="camera horizontal field of view across the image width, degrees (default: from "
                   "the image topic's sensor_msgs/CameraInfo, else 40)")
    m.add_argument("--camera-yaw", type=angle_deg, default=None, metavar="DEG",
                   help="camera mount: rotation of image +u from body forward, degrees counter-clockwise "
                   "(default: from /tf_static base_link -> the images' frame_id, else 0)")
    m.add_argument("--scene-depth", type=positive, metavar="M",
                   help="altitude / stand-off, metres (default: median DVL altitude, else 1.5)")
    add_model_options(m, from_log=True)
    m.add_argument("--featureless-threshold", type=non_negative, metavar="DENSITY",
                   help="absolute feature-density threshold (default: relative to the mission)")
    m.add_argument("--suggest-max-std", type=positive, metavar="M",
                   help="also sweep (d, h) at this mission's scene depth and node count and print "
                   "the plan covering most area within M metres max std")
    if single_log:
        m.add_argument("--workers", type=integer_at_least(1, "worker count"), default=2, metavar="N",
                       help="threads extracting the image features, and worker processes matching the "
                       "images and scoring the mosaic on large missions (default 2)")
        from .cluster_options import add_cluster_options

        add_cluster_options(m, workers=False)     # --scheduler: one huge mission on a dask cluster
    m.add_argument("--camera-frame", choices=("world", "body"), default="body",
                   help="camera azimuth of the model: body (the default: the bearing a registration measures, "
                   "relative to the heading, whose bound the estimate meets) or world (the paper's); see "
                   "docs/model.md")
    m.add_argument("--noise", choices=("calibrated", "paper"), default="calibrated",
                   help="measurement noise of the bounds and the estimate: calibrated (the default: each link's "
                   "own registration noise, then every sensor's noise scaled to what the mission's residuals "
                   "say) or paper (the paper's camera law, the configured or logged odometry and compass "
                   "noise); see docs/model.md")
    m.add_argument("--node-period", type=positive, metavar="S",
                   help="analyse the navigation alone (no images): a node every S seconds; the "
                   "dead-reckoning bound and the bound every predicted camera link would give")
    add_geo_options(parser, single_log)


def rrd_images(text: str) -> int | None:
    """--rrd-images: all (None), none (0) or a count."""
    import argparse

    try:
        return ImageBudget.parse(text).count
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def configs_from_args(args: argparse.Namespace) -> tuple[AnalysisConfig, OutputConfig]:
    """The analysis and output configurations of the command line (a bad value: UsageError
    naming its flag)."""
    dvl, dvl_field = args.dvl if args.dvl is not None else (None, None)
    geo_analysis, geo_outputs = geo_fields(args)
    try:
        topics = TopicSelection(dvl=dvl, dvl_field=dvl_field, heading=args.heading, images=args.images,
                                altitude=args.altitude, ground_truth=args.ground_truth, frame=args.frame,
                                heading_units=args.heading_units, navsat=getattr(args, "navsat", None),
                                depth=getattr(args, "depth", None))
        camera = CameraConfig(fov_deg=args.fov, scene_depth_m=args.scene_depth, mount_yaw_deg=args.camera_yaw)
        model = ModelConfig(sigma_v_mps=args.sigma_v_mps, sigma_h_deg=args.sigma_h_deg,
                            camera_sigma0_deg=args.camera_sigma0_deg, gamma_exponent=args.gamma_exponent)
        config = AnalysisConfig(log=Path(args.log), topics=topics, camera=camera, model=model,
                                featureless_threshold=args.featureless_threshold,
                                suggest_max_std_m=args.suggest_max_std, workers=getattr(args, "workers", 2),
                                node_period_s=args.node_period, camera_frame=args.camera_frame, noise=args.noise,
                                mosaic_resolution_m=None if args.no_mosaic else args.mosaic_resolution,
                                **geo_analysis)
        outputs = OutputConfig(out_dir=args.out, rrd=getattr(args, "rrd", None), record=not args.no_rrd,
                               spawn=getattr(args, "spawn", False), connect=getattr(args, "connect", None),
                               png=not args.no_png, quiet=args.quiet, rrd_images=args.rrd_images, **geo_outputs)
    except ConfigError as exc:
        raise for_command_line(exc) from None
    return config, outputs


def for_command_line(exc: ConfigError) -> Exception:
    """A configuration error worded with the flag that sets its field."""
    return exc.for_option(FLAGS[exc.field]) if exc.field in FLAGS else exc


def analyse_on_command_line(config: AnalysisConfig, outputs: OutputConfig,
                            stages: StageImplementations | None = None) -> Outcome:
    """`replay.analyse`, with a configuration error worded with its flag."""
    try:
        return analyse(config, outputs, stages=stages)
    except ConfigError as exc:          # e.g. a topic named for a role that the log lacks
        raise for_command_line(exc) from None


def run(args: argparse.Namespace) -> int:
    config, outputs = configs_from_args(args)
    from .cluster_options import cluster_spec

    # --scheduler: read and match on a dask cluster (--workers here is the feature threads)
    cluster = cluster_spec(args, workers_option=False)
    if cluster is not None:
        from ..distributed.cluster import connect
        from ..distributed.mission import ClusterStages

        with connect(cluster) as client:
            on_cluster = ClusterStages(client, ImageBudget(outputs.rrd_images),
                                       record=outputs.record or outputs.spawn or outputs.connect is not None)
            outcome = analyse_on_command_line(config, outputs, on_cluster.stages())
    else:
        outcome = analyse_on_command_line(config, outputs)
    if not outputs.quiet:
        from rich.console import Console

        from ..output.tables import print_run_summary

        print_run_summary(Console(), outcome.report, outcome.paths.rrd)
    return 0
