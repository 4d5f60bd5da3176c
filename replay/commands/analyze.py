"""`survey-replay LOG` / `survey-replay analyze LOG` (DESIGN.md §7): flown vs
re-planned CRLB, featureless re-plan, Rerun recording, report, CSVs and PNG."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import UsageError
from .argtypes import fov_deg, non_negative, positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="survey log: .mcap, ROS 1 .bag, or ROS 2 bag directory")
    o = parser.add_argument_group("outputs")
    o.add_argument("--out", metavar="DIR", type=Path,
                   help="output directory (default: beside the log); files are named after the log")
    o.add_argument("--rrd", metavar="PATH", type=Path, help="save the Rerun recording here "
                   "(default: DIR/<log>.rrd)")
    o.add_argument("--no-rrd", action="store_true", help="do not save a Rerun recording")
    o.add_argument("--spawn", action="store_true", help="open a Rerun viewer and stream to it live")
    o.add_argument("--connect", metavar="URL", help="stream live to a running Rerun viewer "
                   "(e.g. rerun+http://127.0.0.1:9876/proxy)")
    o.add_argument("--no-png", action="store_true", help="do not write the summary PNG")
    o.add_argument("--quiet", action="store_true", help="no progress bars or summary table")
    t = parser.add_argument_group("topics and conventions")
    for role in ("dvl", "heading", "images", "altitude"):
        t.add_argument(f"--{role}", metavar="TOPIC", help=f"topic to use as {role} (default: detected)")
    t.add_argument("--frame", choices=("enu", "ned"), default="enu",
                   help="world/body convention of the log (default enu: ROS REP 103)")
    t.add_argument("--heading-units", choices=("deg", "rad"), default="deg",
                   help="units of a plain Float64 heading topic (default deg)")
    m = parser.add_argument_group("model")
    m.add_argument("--fov", type=fov_deg, default=40.0, metavar="DEG",
                   help="camera horizontal field of view, degrees (default 40)")
    m.add_argument("--scene-depth", type=positive, metavar="M",
                   help="altitude / stand-off, metres (default: median DVL altitude, else 1.5)")
    m.add_argument("--featureless-threshold", type=non_negative, metavar="DENSITY",
                   help="absolute feature-density threshold (default: relative to the mission)")
    m.add_argument("--suggest-max-std", type=positive, metavar="M",
                   help="also sweep (d, h) at this mission's scene depth and node count and print "
                   "the plan covering most area within M metres max std")
    m.add_argument("--workers", type=int, default=2, metavar="N",
                   help="feature-extraction threads (default 2)")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from ..pipeline import Options, run as run_pipeline
    from ..report import summary_table

    if args.no_rrd and args.rrd:
        raise UsageError("--rrd and --no-rrd contradict each other; give one")
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    opts = Options(log=Path(args.log), out_dir=args.out, rrd=args.rrd, no_rrd=args.no_rrd,
                   spawn=args.spawn, connect=args.connect, dvl=args.dvl, heading=args.heading,
                   images=args.images, altitude=args.altitude, frame=args.frame,
                   heading_units=args.heading_units, fov_deg=args.fov, scene_depth_m=args.scene_depth,
                   featureless_threshold=args.featureless_threshold,
                   suggest_max_std=args.suggest_max_std, quiet=args.quiet, workers=args.workers,
                   png=not args.no_png)
    result = run_pipeline(opts)
    if args.quiet:
        return 0
    console = Console()
    rpt = result.report
    console.print(summary_table(rpt))
    c = rpt["camera"]
    console.print(f"scene depth {c['scene_depth_m']:.3g} m ({c['scene_depth_source']}), "
                  f"C_thresh {c['c_thresh_m']:.4g} m; featureless nodes {rpt['featureless']['nodes']} "
                  f"in {len(rpt['featureless']['regions'])} region(s)")
    sug = rpt.get("suggestion")
    if sug is not None:
        b = sug["best"]
        if b is None:
            console.print(f"design sweep: no plan of {sug['nodes']} nodes keeps max std within "
                          f"{sug['max_std_m']} m on the grid")
        else:
            console.print(f"suggested plan ({sug['nodes']} nodes, lines {sug['line_length_m']:.3g} m, "
                          f"max std <= {sug['max_std_m']} m): d = {b['d']:.3g} m, h = {b['h']:.3g} m "
                          f"-> max std {b['max_std_m']:.4g} m, area {b['area_m2']:.4g} m^2")
            if sug.get("best_at_grid_edge"):
                console.print(f"  (at the edge of the sweep grid in {', '.join(sug['best_at_grid_edge'])}: "
                              "a wider sweep with `survey-replay design` may do better)")
    timings = ", ".join(f"{k} {v:.2f}s" for k, v in result.timings.items())
    console.print(f"stage timings: {timings}")
    if rpt["warnings"]:
        console.print(f"[yellow]{len(rpt['warnings'])} warning(s)[/yellow] (see the report):")
        for w in rpt["warnings"][:8]:
            console.print(f"  - {w}", markup=False, highlight=False)
    console.print("outputs:")
    for key, path in rpt["outputs"].items():
        if path:
            console.print(f"  {key:14s} {path}", markup=False, highlight=False)
    if result.outputs.rrd is not None:
        console.print(f"open the recording with: rerun {result.outputs.rrd}", markup=False,
                      highlight=False)
    return 0
