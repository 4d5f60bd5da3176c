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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crlb.design import Budget, PlanResult, SweepResult, best_plan, pareto_front, plan_at, process_map, sweep
from crlb.sensors import DEG, SensorModel

from ..errors import InputError, UsageError
from .argtypes import MODEL_OPTIONS, add_model_options, fov_deg, integer_at_least, number, positive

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
    g.add_argument("--noise-from", metavar="REPORT.json", type=Path,
                   help="design with the noise measured on a flown mission: the calibrated sigmas, camera law, "
                        "scene depth, FOV and camera frame of its report (`survey-replay LOG`); options given "
                        "here override them, and the best plan is compared with the paper-law design")
    g.add_argument("--scene-depth", type=positive, default=None, metavar="M",
                   help="altitude / stand-off z, metres (default 1.5, the Saratoga survey, or the report's)")
    g.add_argument("--fov", type=fov_deg, default=None, metavar="DEG",
                   help="camera field of view, degrees (default 40, or the report's); C_thresh = 2 z tan(FOV/2)")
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
    # --sigma-v, --sigma-h, --camera-sigma0, --gamma-exponent
    add_model_options(s, from_log=False, from_report=True)
    s.add_argument("--dvl-period", type=positive, default=None, metavar="S",
                   help="period of independent DVL pings, s (default 1, or the report's)")
    s.add_argument("--speed", type=positive, default=0.2, metavar="M/S",
                   help="survey speed, m/s (default 0.2)")
    s.add_argument("--sigma-floor", type=positive, default=0.01, metavar="DEG",
                   help="floor on the camera noise, degrees (default 0.01)")
    s.add_argument("--anchor-information", type=positive, default=1e6, metavar="W",
                   help="prior information fixing node 0 (default 1e6, paper §II.C)")
    s.add_argument("--camera-frame", choices=("world", "body"), default=None,
                   help="the model's camera azimuth: world (the paper's, default; the report's with "
                        "--noise-from) or body (relative to the heading: the bearing a registration measures)")
    o = parser.add_argument_group("output")
    o.add_argument("--png", metavar="PATH", help="write the contour picture (paper Fig. 6/7)")
    o.add_argument("--json", metavar="PATH", help="write the grid, arrays, best plan, Pareto front, marks")
    o.add_argument("--jobs", type=_jobs, default=1, metavar="N",
                   help="worker processes for the sweep on this machine (default 1)")
    from .cluster_options import add_cluster_options  # --scheduler ADDRESS | --workers N (dask)

    add_cluster_options(o)
    o.add_argument("--quiet", action="store_true", help="no progress bar")




# ----------------------------------------------------------------------------- running
#: The values --noise-from may set (argparse dest), their default without a report, and where a
#: report holds them: (block, key) read directly, or the noise block's calibrated sigma.
REPORT_VALUES = {"scene_depth": (1.5, ("camera", "scene_depth_m")), "fov": (40.0, ("camera", "fov_deg")),
                 "camera_frame": ("world", ("model", "camera_frame")), "dvl_period": (1.0, ("model", "dvl_period_s")),
                 **{o.field: (o.default, ("noise", o.field)) for o in MODEL_OPTIONS}}
#: Report key of each model option in its noise block (`noise.sigmas`).
NOISE_KEYS = {"sigma_v_mps": "sigma_v_mps", "sigma_h_deg": "sigma_h_deg", "camera_sigma0_deg": "camera_sigma0_deg",
              "gamma_exponent": "gamma_exponent"}


def read_report(path: Path) -> dict:
    """The analysis report at `path` (InputError if unreadable or not a report)."""
    import json

    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"--noise-from {path}: cannot read the report ({exc})") from None
    if not isinstance(doc, dict) or not str(doc.get("schema", "")).startswith("survey-replay/report/"):
        raise InputError(f"--noise-from {path}: not a survey-replay report (schema survey-replay/report/N)")
    return doc


def design_values(args: argparse.Namespace, report: dict | None,
                  which: str = "calibrated") -> tuple[dict[str, Any], dict[str, str], list[str]]:
    """(values, their sources, warnings) of the REPORT_VALUES: the option where given, else the
    report's (`which`: its calibrated or its paper-law noise), else the default."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    warnings: list[str] = []
    noise = (report or {}).get("noise") or {}
    if report is not None and which == "calibrated" and noise.get("status") != "calibrated":
        why = noise.get("reason") or noise.get("status", "no noise block")
        warnings.append(f"--noise-from {args.noise_from}: the report's noise is not calibrated ({why}): its "
                        "paper-law values are used")
        which = "paper"
    for dest, (default, (block, key)) in REPORT_VALUES.items():
        given = getattr(args, dest)
        if given is not None:
            values[dest], sources[dest] = given, "option"
            continue
        found = None
        if report is not None and block == "noise":
            found = ((noise.get("sigmas") or {}).get(NOISE_KEYS[key]) or {}).get(which)
            where = f"{args.noise_from}: noise.sigmas.{NOISE_KEYS[key]}.{which}"
        elif report is not None:
            found = (report.get(block) or {}).get(key)
            where = f"{args.noise_from}: {block}.{key}"
        if found is not None:
            values[dest], sources[dest] = found, f"report {where}"
        else:
            values[dest], sources[dest] = default, "default"
    return values, sources, warnings


def _model(args: argparse.Namespace, values: dict[str, Any]) -> SensorModel:
    try:
        return SensorModel(sigma_v=float(values["sigma_v_mps"]), dvl_period=float(values["dvl_period"]),
                           speed=args.speed, sigma_h=float(values["sigma_h_deg"]) * DEG,
                           fov=float(values["fov"]) * DEG, scene_depth=float(values["scene_depth"]),
                           sigma_c0=float(values["camera_sigma0_deg"]) * DEG,
                           gamma_exponent=float(values["gamma_exponent"]), sigma_floor=args.sigma_floor * DEG,
                           anchor_information=args.anchor_information, camera_frame=values["camera_frame"])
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


@dataclass(frozen=True)
class _Plan:
    """The sweep's geometry, from the options (metres)."""

    nodes: int | None
    budget: Budget | None
    line_length_m: float | None
    width_m: float | None
    d_m: np.ndarray
    h_m: np.ndarray
    budget_m: float | None
    scale: float


def _plan(args: argparse.Namespace, scene_depth: float) -> _Plan:
    """The geometry of the sweep (UsageError for options that do not make one)."""
    budget = _budget(args)
    nodes = None if budget is not None else (args.nodes or DEFAULT_NODES)
    scale = scene_depth if args.normalised else 1.0          # option units -> metres
    if args.width:
        line_length_m, width_m = None, args.width * scale
    else:   # default: the Saratoga survey's 30 m tracklines
        line_length_m, width_m = (args.line_length * scale if args.line_length else 30.0), None
    d_m, h_m = args.d * scale, args.h * scale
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
    return _Plan(nodes, budget, line_length_m, width_m, d_m, h_m, args.max_std * scale if args.max_std else None,
                 scale)


def _sweep(args: argparse.Namespace, model: SensorModel, plan: _Plan,
           label: str = "sweeping (d, h)") -> tuple[SweepResult, dict[str, PlanResult], PlanResult | None]:
    """The sweep of `plan` under `model`, its marks and its best plan within the budget."""
    from ..output.progress import ProgressBars

    total = plan.d_m.size * plan.h_m.size

    def run_sweep(progress: Callable[[int, int], None]) -> SweepResult:
        from .cluster_options import cluster_spec

        L, W = plan.line_length_m, plan.width_m
        cluster = cluster_spec(args)
        if cluster is not None:      # chunks of cells on a dask cluster: the same arrays
            from ..distributed.cluster import connect
            from ..distributed.sweep import DaskMap

            with connect(cluster) as client:
                return sweep(plan.d_m, plan.h_m, args.nodes, model, line_length=L, width=W, progress=progress,
                             map_fn=DaskMap(client))
        if args.jobs > 1:
            with process_map(args.jobs, chunksize=max(1, min(8, total // (8 * args.jobs)))) as pmap:
                return sweep(plan.d_m, plan.h_m, plan.nodes, model, line_length=L, width=W, progress=progress,
                             map_fn=pmap, budget=plan.budget)
        return sweep(plan.d_m, plan.h_m, plan.nodes, model, line_length=L, width=W, progress=progress,
                     budget=plan.budget)

    try:
        with ProgressBars(args.quiet) as bars:
            result = run_sweep(bars.task(label, total, "plans"))
        marks = {name: plan_at(result, d * plan.scale, h * plan.scale, model, plan.line_length_m, plan.width_m)
                 for name, d, h in args.mark}
    except ValueError as exc:     # e.g. a trackline length that cannot be flown
        raise UsageError(str(exc)) from None
    best = best_plan(result, plan.budget_m, margin=args.margin) if plan.budget_m is not None else None
    return result, marks, best


def run(args: argparse.Namespace) -> int:
    from ..output.design_plot import render_design
    from ..output.design_report import design_document, summary_lines, write_design_json

    report = read_report(args.noise_from) if args.noise_from is not None else None
    values, sources, warnings = design_values(args, report)
    for w in warnings:
        print(f"survey-replay: warning: {w}", file=sys.stderr)
    model = _model(args, values)
    plan = _plan(args, model.scene_depth)
    result, marks, best = _sweep(args, model, plan)
    compared = None
    if report is not None:           # the same design under the report's paper-law noise
        paper_values = design_values(args, report, "paper")[0]
        paper = _sweep(args, _model(args, paper_values), plan, "sweeping (d, h), the paper's noise")
        compared = (paper_values, paper)
    if not np.any(np.nan_to_num(result.area_m2) > 0):
        more = "a longer budget" if plan.budget is not None else "more --nodes"
        print("survey-replay: warning: no plan of the grid has a path longer than one trackline, so "
              f"every coverage area is 0 (L h (k - 1) with k < 1); use {more} or a shorter "
              "--line-length", file=sys.stderr)
    fov = float(values["fov"])
    if args.json:
        write_design_json(args.json, design_document(
            result, model, fov_deg=fov, line_length_m=plan.line_length_m, width_m=plan.width_m,
            normalised=args.normalised, budget_m=plan.budget_m, margin=args.margin, best=best,
            front=pareto_front(result), marks=marks,
            configuration={k: v for k, v in vars(args).items() if k != "command"},
            sources=sources, paper_law=None if compared is None else _paper_block(compared, model, marks, best)))
    if args.png:
        render_design(args.png, result, model, marks, best, plan.budget_m, args.normalised, plan.line_length_m,
                      plan.width_m)
    lines = summary_lines(result, model, fov_deg=fov, budget_m=plan.budget_m, margin=args.margin, best=best,
                          marks=marks)
    if report is not None:
        lines.append(f"noise from {args.noise_from}: " + ", ".join(f"{k} {values[k]:.4g}" if not isinstance(
            values[k], str) else f"{k} {values[k]}" for k in REPORT_VALUES if sources[k].startswith("report")))
    if compared is not None:
        lines += comparison_lines(compared[1], result, marks, best, plan.budget_m)
    print("\n".join(lines))
    return 0


def _paper_block(compared: tuple, model: SensorModel, marks: dict[str, PlanResult],
                 best: PlanResult | None) -> dict[str, Any]:
    """The design JSON's `paper_law`: the same sweep under the report's paper-law noise."""
    from ..output.design_report import mark_dict

    values, (result, pmarks, pbest) = compared
    return {"values": values, "best": pbest.to_dict() if pbest else None,
            "marks": {name: mark_dict(p, model) for name, p in pmarks.items()},
            "max_std_range_m": [float(np.nanmin(result.max_std_m)), float(np.nanmax(result.max_std_m))]
            if np.isfinite(result.max_std_m).any() else None}


def comparison_lines(paper: tuple, result: SweepResult, marks: dict[str, PlanResult], best: PlanResult | None,
                     budget_m: float | None) -> list[str]:
    """How the design with the mission's noise differs from the paper-law one: the best plans
    within the budget, each mark's max std, and the grid's range."""
    presult, pmarks, pbest = paper
    out = []
    if budget_m is not None:
        describe = lambda p: ("none within the budget" if p is None else f"d = {p.d:.4g} m, h = {p.h:.4g} m, "
                              f"area {p.area_m2:.2f} m^2, max std {p.max_std_m:.4f} m")
        out.append(f"best plan with the mission's noise: {describe(best)}; with the paper's: {describe(pbest)}")
        if best is not None and pbest is not None and pbest.area_m2 > 0:
            out.append(f"  the mission's noise covers {best.area_m2 / pbest.area_m2:.3g} times the paper-law "
                       f"design's area within max std {budget_m:g} m")
    for name, p in marks.items():
        q = pmarks[name]
        out.append(f"mark {name}: max std {p.max_std_m:.4f} m with the mission's noise, {q.max_std_m:.4f} m with "
                   f"the paper's ({p.max_std_m / q.max_std_m:.3g}x)" if q.max_std_m > 0 else f"mark {name}: -")
    if np.isfinite(presult.max_std_m).any() and np.isfinite(result.max_std_m).any():
        ratio = np.nanmedian(result.max_std_m / presult.max_std_m)
        out.append(f"over the grid the mission's noise gives {ratio:.3g} times the paper-law max std (median "
                   "over the plans)")
    return out
