"""`survey-replay design`: the paper's survey design tool (§II.D, §III.A, Fig. 6/7).

Sweeps boustrophedon spacings (d along-track, h cross-track) at a fixed node
count, or under an endurance budget (a mission time or an energy: each plan then
flies the path the budget allows, with as many images as fit on it), computes each
plan's CRLB max std and coverage area, picks the plan with the largest area within
an uncertainty budget, and writes a contour picture (PNG) and the numbers (JSON).
Options take metres and degrees; with --normalised, lengths (d, h, line length,
width, max std, marks) are in units of the scene depth, as in the paper's Fig. 5/6.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Callable

import numpy as np

from crlb.design import Budget, SweepResult, best_plan, pareto_front, plan_at, process_map, sweep
from crlb.sensors import DEG, SensorModel

from ..errors import UsageError
from .argtypes import add_model_options, fov_deg, integer_at_least, number, positive

SCHEMA = "survey-replay/design/1"
MAX_CELLS = 20_000      # a typo in STEP should not start a day-long sweep
MAX_PLAN_NODES = 200_000   # nor a budget of a week at d = 1 cm (one such plan takes minutes)
DEFAULT_NODES = 1060    # the Saratoga survey


# ----------------------------------------------------------------------------- option parsing
node_count = integer_at_least(2, "node count (a survey needs at least 2 nodes)")
_margin = integer_at_least(0, "margin")
_jobs = integer_at_least(1, "job count")


def spacing_range(text: str) -> np.ndarray:
    """START:STOP:STEP (STOP included when on the grid), or a single value."""
    parts = text.split(":")
    if len(parts) == 1:
        parts = [parts[0], parts[0], "1"]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP (e.g. 0.1:1.0:0.05), got {text!r}")
    start, stop, step = (number(p, "range") for p in parts)
    if start <= 0:
        raise argparse.ArgumentTypeError(f"spacings must be positive, but START is {parts[0]}")
    if step <= 0:
        raise argparse.ArgumentTypeError(f"STEP must be positive, got {parts[2]}")
    if stop < start:
        raise argparse.ArgumentTypeError(f"empty range {text!r}: STOP is below START")
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    if count > MAX_CELLS:
        raise argparse.ArgumentTypeError(f"range {text!r} has {count} values; use a larger STEP")
    return np.round(start + step * np.arange(count), 12)   # 0.7, not 0.7000000000000001


_MARK = re.compile(r"^\s*([A-Za-z0-9_.+-]+)\s*=\s*([^,]+),([^,]+)$")


def mark(text: str) -> tuple[str, float, float]:
    m = _MARK.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected NAME=D,H (e.g. G=0.2,0.5), got {text!r}")
    d, h = number(m.group(2), f"mark {m.group(1)} d"), number(m.group(3), f"mark {m.group(1)} h")
    if d <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"mark {m.group(1)}: spacings must be positive, got {text!r}")
    return m.group(1), d, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[1].replace("\n", " ")
    g = parser.add_argument_group("survey")
    g.add_argument("--scene-depth", type=positive, default=1.5, metavar="M",
                   help="altitude / stand-off z, metres (default 1.5, the Saratoga survey)")
    g.add_argument("--fov", type=fov_deg, default=40.0, metavar="DEG",
                   help="camera field of view, degrees (default 40); C_thresh = 2 z tan(FOV/2)")
    count = g.add_mutually_exclusive_group()
    count.add_argument("--nodes", type=node_count, metavar="N",
                       help=f"node (image) count, fixed over the sweep (default {DEFAULT_NODES} without a "
                            "budget)")
    count.add_argument("--duration-s", type=positive, metavar="T",
                       help="endurance budget: mission time, s; each plan flies --speed x T metres of path with "
                            "n = floor(path / d) + 1 images")
    count.add_argument("--energy-wh", type=positive, metavar="E",
                       help="endurance budget: energy, Wh, drawn at --power-w (mission time 3600 E / P)")
    g.add_argument("--power-w", type=positive, metavar="P",
                   help="power drawn at survey speed, W (with --energy-wh)")
    g.add_argument("--max-images", type=node_count, metavar="N",
                   help="storage limit: at most N images per plan (with --duration-s or --energy-wh)")
    size = g.add_mutually_exclusive_group()
    size.add_argument("--line-length", type=positive, metavar="M",
                      help="trackline length L, metres (default 30 m)")
    size.add_argument("--width", type=positive, metavar="M",
                      help="survey width (cross-track extent) instead of --line-length; L then follows "
                           "from the node count")
    g.add_argument("--d", type=spacing_range, default=spacing_range("0.1:1.0:0.05"),
                   metavar="START:STOP:STEP", help="along-track node spacings, metres (default 0.1:1.0:0.05)")
    g.add_argument("--h", type=spacing_range, default=spacing_range("0.1:1.5:0.05"),
                   metavar="START:STOP:STEP", help="cross-track trackline spacings, metres "
                   "(default 0.1:1.5:0.05)")
    g.add_argument("--max-std", type=positive, metavar="M",
                   help="uncertainty budget: the best plan is the largest area with max std within it")
    g.add_argument("--margin", type=_margin, default=0, metavar="N",
                   help="the best plan's neighbours within N grid steps must meet --max-std too "
                        "(default 0; 1 avoids isolated cells near C_thresh)")
    g.add_argument("--mark", type=mark, action="append", default=[], metavar="NAME=D,H",
                   help="evaluate and mark a plan (repeatable), e.g. --mark G=0.2,0.5")
    g.add_argument("--normalised", action="store_true",
                   help="lengths (--d, --h, --line-length, --width, --max-std, --mark) are in units of "
                        "the scene depth, as in the paper's Fig. 5/6; the picture is drawn normalised")
    s = parser.add_argument_group("sensor model (docs/model.md)")
    add_model_options(s, from_log=False)     # --sigma-v, --sigma-h, --camera-sigma0, --gamma-exponent
    s.add_argument("--dvl-period", type=positive, default=1.0, metavar="S",
                   help="period of independent DVL pings, s (default 1)")
    s.add_argument("--speed", type=positive, default=0.2, metavar="M/S",
                   help="survey speed, m/s (default 0.2)")
    s.add_argument("--sigma-floor", type=positive, default=0.01, metavar="DEG",
                   help="floor on the camera noise, degrees (default 0.01)")
    s.add_argument("--anchor-information", type=positive, default=1e6, metavar="W",
                   help="prior information fixing node 0 (default 1e6, paper §II.C)")
    s.add_argument("--camera-frame", choices=("world", "body"), default="world",
                   help="the model's camera azimuth: world (the paper's, default) or body (relative to the "
                        "heading: the bearing a registration measures)")
    o = parser.add_argument_group("output")
    o.add_argument("--png", metavar="PATH", help="write the contour picture (paper Fig. 6/7)")
    o.add_argument("--json", metavar="PATH", help="write the grid, arrays, best plan, Pareto front, marks")
    o.add_argument("--jobs", type=_jobs, default=1, metavar="N",
                   help="worker processes for the sweep on this machine (default 1)")
    from .cluster_options import add_cluster_options  # --scheduler ADDRESS | --workers N (dask)

    add_cluster_options(o)
    o.add_argument("--quiet", action="store_true", help="no progress bar")




# ----------------------------------------------------------------------------- running
def _model(args: argparse.Namespace) -> SensorModel:
    try:
        return SensorModel(sigma_v=args.sigma_v_mps, dvl_period=args.dvl_period, speed=args.speed,
                           sigma_h=args.sigma_h_deg * DEG, fov=args.fov * DEG, scene_depth=args.scene_depth,
                           sigma_c0=args.camera_sigma0_deg * DEG, gamma_exponent=args.gamma_exponent,
                           sigma_floor=args.sigma_floor * DEG,
                           anchor_information=args.anchor_information, camera_frame=args.camera_frame)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _budget(args: argparse.Namespace) -> Budget | None:
    """The endurance budget of the options, or None for a fixed node count (UsageError naming
    the option for a combination that does not make one)."""
    if args.power_w is not None and args.energy_wh is None:
        raise UsageError("--power-w needs --energy-wh (the energy it draws)")
    if args.energy_wh is not None and args.power_w is None:
        raise UsageError("--energy-wh needs --power-w (the power drawn at survey speed) to make a mission time")
    if args.max_images is not None and args.duration_s is None and args.energy_wh is None:
        raise UsageError("--max-images limits the images of a budgeted sweep: give --duration-s or --energy-wh "
                         "(with a fixed count, use --nodes)")
    try:
        if args.duration_s is not None:
            return Budget.for_duration(args.duration_s, args.speed, args.max_images)
        if args.energy_wh is not None:
            return Budget.for_energy(args.energy_wh, args.power_w, args.speed, args.max_images)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return None


def run(args: argparse.Namespace) -> int:
    from ..output.design_plot import render_design
    from ..output.design_report import design_document, summary_lines, write_design_json
    from ..output.progress import ProgressBars

    model = _model(args)
    budget = _budget(args)
    nodes = None if budget is not None else (args.nodes or DEFAULT_NODES)
    scale = args.scene_depth if args.normalised else 1.0          # option units -> metres
    if args.width:
        line_length_m, width_m = None, args.width * scale
    else:   # default: the Saratoga survey's 30 m tracklines
        line_length_m, width_m = (args.line_length * scale if args.line_length else 30.0), None
    d_m, h_m = args.d * scale, args.h * scale
    budget_m = args.max_std * scale if args.max_std else None
    names = [m[0] for m in args.mark]
    if len(set(names)) != len(names):
        raise UsageError(f"--mark: the name {next(n for n in names if names.count(n) > 1)!r} is used twice")
    total = d_m.size * h_m.size
    if total > MAX_CELLS:
        raise UsageError(f"--d and --h make {total} plans (limit {MAX_CELLS}); use larger steps")
    if budget is not None and budget.nodes(float(d_m.min())) > MAX_PLAN_NODES:
        raise UsageError(f"--d {args.d.min():g}: the budget's {budget.path_m:.4g} m of path make plans of "
                         f"{budget.nodes(float(d_m.min()))} images (limit {MAX_PLAN_NODES}); use a larger --d START, "
                         "--max-images or a shorter budget")

    def run_sweep(progress: Callable[[int, int], None]) -> SweepResult:
        from .cluster_options import cluster_spec

        cluster = cluster_spec(args)
        if cluster is not None:      # chunks of cells on a dask cluster: the same arrays
            from ..distributed.cluster import connect
            from ..distributed.sweep import DaskMap

            with connect(cluster) as client:
                return sweep(d_m, h_m, args.nodes, model, line_length=line_length_m, width=width_m,
                             progress=progress, map_fn=DaskMap(client))
        if args.jobs > 1:
            with process_map(args.jobs, chunksize=max(1, min(8, total // (8 * args.jobs)))) as pmap:
                return sweep(d_m, h_m, nodes, model, line_length=line_length_m, width=width_m,
                             progress=progress, map_fn=pmap, budget=budget)
        return sweep(d_m, h_m, nodes, model, line_length=line_length_m, width=width_m,
                     progress=progress, budget=budget)

    try:
        with ProgressBars(args.quiet) as bars:
            result = run_sweep(bars.task("sweeping (d, h)", total, "plans"))
        marks = {name: plan_at(result, d * scale, h * scale, model, line_length_m, width_m)
                 for name, d, h in args.mark}
    except ValueError as exc:     # e.g. a trackline length that cannot be flown
        raise UsageError(str(exc)) from None
    best = best_plan(result, budget_m, margin=args.margin) if budget_m is not None else None
    if not np.any(np.nan_to_num(result.area_m2) > 0):
        more = "a longer budget" if budget is not None else "more --nodes"
        print("survey-replay: warning: no plan of the grid has a path longer than one trackline, so "
              f"every coverage area is 0 (L h (k - 1) with k < 1); use {more} or a shorter "
              "--line-length", file=sys.stderr)
    if args.json:
        write_design_json(args.json, design_document(
            result, model, fov_deg=args.fov, line_length_m=line_length_m, width_m=width_m,
            normalised=args.normalised, budget_m=budget_m, margin=args.margin, best=best,
            front=pareto_front(result), marks=marks,
            configuration={k: v for k, v in vars(args).items() if k != "command"}))
    if args.png:
        render_design(args.png, result, model, marks, best, budget_m, args.normalised, line_length_m, width_m)
    print("\n".join(summary_lines(result, model, fov_deg=args.fov, budget_m=budget_m, margin=args.margin,
                                  best=best, marks=marks)))
    return 0
