"""`survey-replay LOG` / `survey-replay analyze LOG`: flown vs re-planned CRLB, featureless
re-plan, Rerun recording, report, CSVs and PNG (docs/architecture.md).

This module maps the command line to the configuration (`AnalysisConfig`, `OutputConfig`),
runs the analysis with its observers (recorder, progress bars, stage timer) and hands the
result to the sinks.
"""
from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..analysis import (
    Analysis,
    AnalysisConfig,
    CameraConfig,
    ModelConfig,
    Observers,
    OutputConfig,
    StageTimer,
    run_analysis,
)
from ..analysis.config import DEFAULT_MOSAIC_RESOLUTION_M
from ..analysis.memory import release_freed_memory
from ..analysis.observers import Observer
from ..errors import ConfigError
from ..logs.logfile import open_log
from ..logs.selection import TopicSelection
from ..output.paths import OutputPaths
from ..output.progress import ProgressBars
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
         "rrd": "--rrd", "connect": "--connect", "camera_frame": "--camera-frame",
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
                   help=f"images the recording keeps: all, none, or N: the first N, then every k-th and "
                        f"every featureless one (default {ImageBudget().count})")
    mos = o.add_mutually_exclusive_group()
    mos.add_argument("--no-mosaic", action="store_true",
                     help="no photomosaic (LOG.mosaic.png / .pgw, the picture's and the recording's seabed)")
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
                   help="world/body convention of the log (default enu: ROS REP 103)")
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
                       help="feature-extraction threads (default 2)")
        from ..distributed.cluster import add_cluster_options

        add_cluster_options(m, workers=False)     # --scheduler: one huge mission on a dask cluster
    m.add_argument("--camera-frame", choices=("world", "body"), default="world",
                   help="camera azimuth of the model: world (the paper's, default) or body (the bearing "
                   "a registration measures, relative to the heading); see docs/model.md")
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
                                node_period_s=args.node_period, camera_frame=args.camera_frame,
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


class StageProgress(Observer):
    """Progress bars of the long stages: reading (images/s), matching (pairs), sweeping (plans)."""

    def __init__(self, bars: ProgressBars) -> None:
        self.bars = bars
        self.images = 0
        self.tasks: dict[str, Any] = {}

    def stage_started(self, stage: str, total: float | None = None) -> None:
        from ..analysis import stages as S

        if stage == S.READ:
            self.tasks[stage] = self.bars.task("reading log", total, "images", rate_count=lambda: self.images)

    def stage_progress(self, stage: str, done: float, total: float | None = None) -> None:
        from ..analysis import stages as S

        # The other bars appear when their work starts (a log without images matches nothing).
        bars = {S.MATCH: ("matching images", "pairs"), S.SWEEP: ("design sweep", "plans"),
                S.MOSAIC: ("mosaic", "images")}
        if stage not in self.tasks and stage in bars:
            self.tasks[stage] = self.bars.task(bars[stage][0], total, bars[stage][1])
        if stage in self.tasks:
            self.tasks[stage](done, total)

    def image_read(self, index: int, t_ns: int, image: object) -> None:
        self.images += 1


@dataclass(frozen=True)
class Outcome:
    """What `analyse_log` did: the analysis, the report as written, the paths and the timings."""

    analysis: Analysis
    report: dict
    paths: OutputPaths
    timings: dict[str, float]


@contextmanager
def _output_step(timer: StageTimer, name: str) -> Iterator[None]:
    """Time one output's writing, then give the pages it freed back to the system, as between
    the stages: the next output's peak would come on top of what the last one left in the heap
    (the mosaic picture's 70 MB at 10,000 images; the summary figure takes about 300 MB at
    100,000)."""
    with timer.timed(name):
        yield
    release_freed_memory()


def analyse_log(config: AnalysisConfig, outputs: OutputConfig | None = None,
                stages: dict[str, Any] | None = None) -> Outcome:
    """Analyse a log and write every output: the recording streams during the run, then the
    CSVs, the summary PNG, the recording's report text, and the report JSON last (it carries
    every stage's timing, the recording's included). stages: other implementations of the read
    and matching stages (`run_analysis`'s keywords; a cluster's, replay.distributed.mission)."""
    from ..output.csvs import write_nodes_csv, write_waypoints_csv
    from ..output.geo_outputs import GeoPaths, mosaic_picture, with_geo_outputs, write_geo_outputs
    from ..output.report import final_report, report_body, write_report
    from ..output.tables import report_markdown
    from ..record import Recorder

    outputs = outputs or OutputConfig()
    timer = StageTimer()
    with timer.timed("inspect"):
        log = open_log(config.log)                     # InputError (exit 3) if unreadable
    with log:
        # OutputError (exit 5) before any work
        paths = OutputPaths.plan(config.log, outputs, mosaic=config.mosaic_resolution_m is not None)
        geo_paths = GeoPaths.plan(paths.report, config.log, outputs.exports)       # geo-referenced files
        try:
            images = log.info(config.topics).roles.images if not config.navigation_only else None
        except ConfigError as exc:          # a topic named for a role that the log lacks
            raise for_command_line(exc) from None
        total_images = next((t.count for t in log.topics() if t.name == images), 0) if images else 0
        recorder = Recorder.open(paths.rrd, spawn=outputs.spawn, connect=outputs.connect,
                                 recording_name=config.log.name, images=ImageBudget(outputs.rrd_images),
                                 total_images=total_images)
        ok = False
        analysis: Analysis | None = None
        try:
            with ProgressBars(outputs.quiet) as bars:
                try:
                    analysis = run_analysis(log, config, Observers([timer, StageProgress(bars), recorder]),
                                            **(stages or {}))
                except ConfigError as exc:
                    raise for_command_line(exc) from None
            if paths.mosaic_png is not None:
                from ..output.mosaic import write_mosaic

                with _output_step(timer, "write mosaic"):
                    if analysis.mosaic is None or write_mosaic(paths.mosaic_png, analysis.mosaic) is None:
                        paths = replace(paths, mosaic_png=None, mosaic_pgw=None)    # nothing was seen
            with _output_step(timer, "write geo"):
                geo_written = write_geo_outputs(analysis, geo_paths, outputs, mosaic_picture(analysis))
            with _output_step(timer, "report"):
                body = with_geo_outputs(report_body(analysis, paths), geo_written)
            recorder.report(report_markdown(body))
            with _output_step(timer, "write csv"):
                write_nodes_csv(paths.nodes_csv, analysis)
                write_waypoints_csv(paths.waypoints_csv, analysis)
            if paths.png is not None:
                from ..output.summary import render_summary

                with _output_step(timer, "summary png"):
                    render_summary(paths.png, analysis)
            ok = True
        finally:
            with timer.timed("write rrd"):
                recorder.close(ok=ok)
            if analysis is not None:
                analysis.close()
    recording = {"images_logged": recorder.images_logged, "images": total_images,
                 "image_policy": recorder.image_policy()} if recorder.enabled else None
    report = final_report(body, timer.timings, recorder.warnings,
                          {"recording": recording} if recording else None)
    write_report(paths.report, report)
    return Outcome(analysis, report, paths, dict(timer.timings))


def run(args: argparse.Namespace) -> int:
    config, outputs = configs_from_args(args)
    from ..distributed.cluster import ClusterSpec

    # --scheduler: read and match on a dask cluster (--workers here is the feature threads)
    cluster = ClusterSpec.from_args(args, workers_option=False)
    if cluster is not None:
        from ..distributed.cluster import connect
        from ..distributed.mission import ClusterStages

        with connect(cluster) as client:
            on_cluster = ClusterStages(client, ImageBudget(outputs.rrd_images),
                                       record=outputs.record or outputs.spawn or outputs.connect is not None)
            outcome = analyse_log(config, outputs, stages=on_cluster.stages())
    else:
        outcome = analyse_log(config, outputs)
    if not outputs.quiet:
        from rich.console import Console

        from ..output.tables import print_run_summary

        print_run_summary(Console(), outcome.report, outcome.paths.rrd)
    return 0
