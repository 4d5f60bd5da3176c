"""`survey-replay design`: the paper's survey design tool (§II.D, §III.A, Fig. 6/7).

Sweeps boustrophedon spacings (d along-track, h cross-track) at a fixed node
count, computes each plan's CRLB max std and coverage area, picks the plan with
the largest area within an uncertainty budget, and writes a contour picture
(PNG) and the numbers (JSON). Options take metres and degrees; with
--normalised, lengths (d, h, line length, width, max std, marks) are in units of
the scene depth, as in the paper's Fig. 5/6.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from typing import Sequence

import numpy as np

from ..errors import UsageError

SCHEMA = "survey-replay/design/1"
MAX_CELLS = 20_000      # a typo in STEP should not start a day-long sweep


# ----------------------------------------------------------------------------- option parsing
from .argtypes import fov_deg, integer_at_least, non_negative, number, positive  # noqa: E402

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
    g.add_argument("--nodes", type=node_count, default=1060, metavar="N",
                   help="node (image) count, fixed over the sweep (default 1060)")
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
    s = parser.add_argument_group("sensor model (DESIGN.md §3)")
    s.add_argument("--sigma-v", type=positive, default=0.012, metavar="M/S",
                   help="DVL velocity noise, m/s (default 0.012)")
    s.add_argument("--dvl-period", type=positive, default=1.0, metavar="S",
                   help="period of independent DVL pings, s (default 1)")
    s.add_argument("--speed", type=positive, default=0.2, metavar="M/S",
                   help="survey speed, m/s (default 0.2)")
    s.add_argument("--sigma-h", type=positive, default=1.0, metavar="DEG",
                   help="compass noise, degrees (default 1)")
    s.add_argument("--sigma-c0", type=positive, default=1.0, metavar="DEG",
                   help="camera noise at full footprint separation, degrees (default 1)")
    s.add_argument("--gamma-exponent", type=non_negative, default=5.0, metavar="K",
                   help="camera noise law sigma_c0 * gamma^K (default 5)")
    s.add_argument("--sigma-floor", type=positive, default=0.01, metavar="DEG",
                   help="floor on the camera noise, degrees (default 0.01)")
    s.add_argument("--anchor-information", type=positive, default=1e6, metavar="W",
                   help="prior information fixing node 0 (default 1e6, paper §II.C)")
    s.add_argument("--camera-frame", choices=("world", "body"), default="world",
                   help="camera azimuth in the world frame (the paper's) or relative to the heading")
    o = parser.add_argument_group("output")
    o.add_argument("--png", metavar="PATH", help="write the contour picture (paper Fig. 6/7)")
    o.add_argument("--json", metavar="PATH", help="write the grid, arrays, best plan, Pareto front, marks")
    o.add_argument("--jobs", type=_jobs, default=1, metavar="N",
                   help="worker processes for the sweep (default 1)")
    o.add_argument("--quiet", action="store_true", help="no progress bar")




# ----------------------------------------------------------------------------- running
def _model(args: argparse.Namespace):
    from crlb.sensors import DEG, SensorModel

    try:
        return SensorModel(sigma_v=args.sigma_v, dvl_period=args.dvl_period, speed=args.speed,
                           sigma_h=args.sigma_h * DEG, fov=args.fov * DEG, scene_depth=args.scene_depth,
                           sigma_c0=args.sigma_c0 * DEG, gamma_exponent=args.gamma_exponent,
                           sigma_floor=args.sigma_floor * DEG,
                           anchor_information=args.anchor_information, camera_frame=args.camera_frame)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _progress_sweep(run_sweep, total: int, quiet: bool):
    """Run `run_sweep(progress_fn)` under a rich progress bar on stderr."""
    if quiet:
        return run_sweep(None)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    console = Console(stderr=True)
    with Progress(TextColumn("sweeping (d, h)"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("eta"), TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task("sweep", total=total)
        return run_sweep(lambda done, _total: bar.update(task, completed=done))


def run(args: argparse.Namespace) -> int:
    from crlb.design import best_plan, pareto_front, sweep
    from crlb.survey import AREA_DEFINITION
    from crlb.metrics import COVERAGE_AREA_DEFINITION, METRIC_DEFINITION

    model = _model(args)
    z = args.scene_depth
    scale = z if args.normalised else 1.0          # option units -> metres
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

    def run_sweep(progress):
        if args.jobs > 1:
            from crlb.design import process_map

            with process_map(args.jobs, chunksize=max(1, min(8, total // (8 * args.jobs)))) as pmap:
                return sweep(d_m, h_m, args.nodes, model, line_length=line_length_m, width=width_m,
                             progress=progress, map_fn=pmap)
        return sweep(d_m, h_m, args.nodes, model, line_length=line_length_m, width=width_m,
                     progress=progress)

    try:
        result = _progress_sweep(run_sweep, total, args.quiet)
        marks = {name: _mark_plan(result, d * scale, h * scale, model, line_length_m, width_m)
                 for name, d, h in args.mark}
    except ValueError as exc:     # e.g. a trackline length that cannot be flown
        raise UsageError(str(exc)) from None
    best = best_plan(result, budget_m, margin=args.margin) if budget_m is not None else None
    if not np.any(np.nan_to_num(result.area_m2) > 0):
        print("survey-replay: warning: no plan of the grid has a path longer than one trackline, so "
              "every coverage area is 0 (L h (k - 1) with k < 1); use more --nodes or a shorter "
              "--line-length", file=sys.stderr)
    front = pareto_front(result)

    doc = {
        "schema": SCHEMA,
        "camera": {"fov_deg": args.fov, "scene_depth_m": z, "c_thresh_m": model.c_thresh},
        "model": {"sigma_v_mps": model.sigma_v, "dvl_period_s": model.dvl_period, "speed_mps": model.speed,
                  "sigma_h_deg": args.sigma_h, "sigma_c0_deg": args.sigma_c0,
                  "gamma_exponent": model.gamma_exponent, "sigma_floor_deg": args.sigma_floor,
                  "anchor_information": model.anchor_information, "camera_frame": model.camera_frame,
                  "metric": METRIC_DEFINITION, "area_definition": AREA_DEFINITION,
                  "footprint_area_definition": COVERAGE_AREA_DEFINITION},
        "survey": {"pattern": "boustrophedon", "nodes": args.nodes, "line_length_m": line_length_m,
                   "width_m": width_m, "normalised_options": bool(args.normalised),
                   "units": "metres; divide by camera.scene_depth_m (areas by its square) for the "
                            "paper's normalised axes"},
        "grid": {"d_m": d_m.tolist(), "h_m": h_m.tolist(), "layout": "arrays are [h index][d index]"},
        "max_std_m": _nan_to_none(result.max_std_m),
        "max_det_std_m": _nan_to_none(result.max_det_std_m),
        "area_m2": _nan_to_none(result.area_m2),
        "max_std_budget_m": budget_m,
        "best_margin_cells": args.margin,
        "best": best.to_dict() if best else None,
        "pareto_front": [p.to_dict() for p in front],
        "marks": {name: _mark_dict(p, model) for name, p in marks.items()},
    }
    if args.json:
        from ..outputs import write_atomic

        write_atomic(args.json, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    if args.png:
        from ..outputs import write_atomic

        write_atomic(args.png, lambda tmp: _plot(tmp, result, model, marks, best, budget_m,
                                                 args.normalised, line_length_m, width_m))
    _summary(sys.stdout, model, result, marks, best, budget_m, args)
    return 0


def _mark_plan(result, d: float, h: float, model, line_length_m, width_m):
    """The marked plan: the sweep's cell when the mark is on the grid, else evaluated."""
    from crlb.design import evaluate_plan

    i = np.flatnonzero(np.isclose(result.h, h, rtol=0, atol=1e-9))
    j = np.flatnonzero(np.isclose(result.d, d, rtol=0, atol=1e-9))
    if i.size and j.size:
        return result.plan(int(i[0]), int(j[0]))
    return evaluate_plan(d, h, result.nodes, model, line_length=line_length_m, width=width_m)


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if not math.isfinite(v) else float(v) for v in row] for row in np.asarray(a, float)]


def _mark_dict(p, model) -> dict:
    from crlb.metrics import footprint_union_area
    from crlb.survey import boustrophedon

    d = p.to_dict()
    out = {"d": d["d"], "h": d["h"], "nodes": d["nodes"], "max_std_m": d["max_std_m"],
           "max_det_std_m": d["max_det_std_m"], "area_m2": d["area_m2"],
           "line_length_m": d["line_length"], "camera_links": d["camera_links"], "status": d["status"]}
    # The general area definition (union of footprints) too, to compare with flown surveys.
    if math.isfinite(p.line_length):
        states = boustrophedon(p.d, p.h, p.nodes, line_length=p.line_length)
        out["footprint_area_m2"] = footprint_union_area(states[:, :2], model.c_thresh)
    return out


def _summary(out, model, result, marks, best, budget_m, args) -> None:
    z = args.scene_depth
    print(f"C_thresh = {model.c_thresh:.4f} m (scene depth {z:g} m, FOV {args.fov:g} deg); "
          f"{result.d.size} x {result.h.size} plans of {args.nodes} nodes", file=out)
    finite = np.isfinite(result.max_std_m)
    if finite.any():
        print(f"max std over the grid: {np.nanmin(result.max_std_m):.4g} .. "
              f"{np.nanmax(result.max_std_m):.4g} m", file=out)
    if budget_m is not None:
        if best is None:
            print(f"no plan in the grid has max std <= {budget_m:g} m", file=out)
        else:
            robust = f" (and its neighbours within {args.margin} steps)" if args.margin else ""
            print(f"best within max std {budget_m:g} m{robust}: d = {best.d:.4g} m, h = {best.h:.4g} m, "
                  f"area {best.area_m2:.2f} m^2, max std {best.max_std_m:.4f} m", file=out)
    for name, p in marks.items():
        print(f"mark {name}: d = {p.d:.4g} m, h = {p.h:.4g} m, area {p.area_m2:.2f} m^2, "
              f"max std {p.max_std_m:.4f} m, max det std {p.max_det_std_m:.4f} m", file=out)


# ----------------------------------------------------------------------------- picture
def _plot(path, result, model, marks, best, budget_m, normalised: bool, line_length_m, width_m) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors, patheffects, ticker

    z = model.scene_depth
    s = z if normalised else 1.0
    unit = " (scene depths)" if normalised else " (m)"
    D, H = result.d / s, result.h / s
    std = np.ma.masked_invalid(result.max_std_m / s)
    area = np.ma.masked_invalid(result.area_m2 / s ** 2)
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(9.5, 7.0), dpi=120)
    legend: list = []
    if std.count() and D.size >= 2 and H.size >= 2:
        lo, hi = float(std.min()), float(std.max())
        if hi <= lo * 1.0001:
            hi = lo * 1.01
        levels = np.geomspace(lo, hi, 16)
        cf = ax.contourf(D, H, std, levels=levels, norm=colors.LogNorm(lo, hi), cmap="viridis",
                         extend="neither")
        cb = fig.colorbar(cf, ax=ax, pad=0.02)
        cb.set_label("max node std, 1-sigma semi-major axis" + (" (scene depths)" if normalised else " (m)"))
        cb.locator = ticker.LogLocator(subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0))
        cb.formatter = ticker.FuncFormatter(lambda v, _: f"{v:.3g}")
        cb.minorticks_off()
        cb.update_ticks()
        if area.count():
            a_levels = ticker.MaxNLocator(8).tick_values(float(area.min()), float(area.max()))
            a_levels = a_levels[(a_levels > area.min()) & (a_levels < area.max())]
            if a_levels.size:
                halo = [patheffects.withStroke(linewidth=2.2, foreground="black")]
                cs = ax.contour(D, H, area, levels=a_levels, colors="white", linewidths=1.0)
                cs.set(path_effects=halo)
                labels = ax.clabel(cs, fmt=lambda v: f"{v:g}" + ("" if normalised else " m²"), fontsize=8)
                for t in labels:
                    t.set_path_effects(halo)
        if budget_m is not None and lo < budget_m / s < hi:
            ax.contour(D, H, std, levels=[budget_m / s], colors="red", linewidths=2.0)
            legend.append(Line2D([], [], color="red", lw=2.0,
                                 label=f"max std = budget {budget_m / s:g}" + ("" if normalised else " m")))
    elif std.count():
        mesh = ax.pcolormesh(D, H, std, shading="nearest", cmap="viridis", norm=colors.LogNorm())
        fig.colorbar(mesh, ax=ax, label="max node std" + unit)
    ct = model.c_thresh / s
    ct_text = f"C_thresh = {ct:.3g}" + ("" if normalised else " m")
    if D.size >= 2 and H.size >= 2:     # the grid sets the view; C_thresh is drawn only inside it
        ax.set_xlim(D.min(), D.max())
        ax.set_ylim(H.min(), H.max())
    if H.min() <= ct <= H.max():
        ax.axhline(ct, color="orange", ls="--", lw=1.5)
        ax.annotate("h = " + ct_text, (D.min(), ct), xytext=(4, 4), textcoords="offset points",
                    color="darkorange", fontsize=9, fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0))
    else:
        where = "above" if ct > H.max() else "below"
        ax.annotate(f"h = {ct_text} is {where} the grid", (0.01, 0.99 if where == "above" else 0.01),
                    xycoords="axes fraction", va="top" if where == "above" else "bottom",
                    color="darkorange", fontsize=9, fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0))
    if D.min() < ct < D.max():
        ax.axvline(ct, color="orange", ls=":", lw=1.2)
        ax.annotate("d = C_thresh", (ct, H.max()), xytext=(4, -14), textcoords="offset points",
                    color="darkorange", fontsize=8, bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0))
    mid = 0.5 * (D.min() + D.max())

    def offset(x: float, dy: int) -> dict:    # keep labels inside the axes
        return dict(xytext=(8 if x <= mid else -8, dy), textcoords="offset points",
                    ha="left" if x <= mid else "right")

    for name, p in marks.items():
        ax.plot(p.d / s, p.h / s, "o", ms=7, mfc="white", mec="black", clip_on=False, zorder=5)
        ax.annotate(f"{name}\n{p.max_std_m / s:.3g}, {p.area_m2 / s ** 2:.4g}", (p.d / s, p.h / s),
                    **offset(p.d / s, 4), fontsize=8, color="black",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0))
    if best is not None:
        ax.plot(best.d / s, best.h / s, "*", ms=16, mfc="red", mec="white", clip_on=False, zorder=5)
        ax.annotate(f"best: {best.area_m2 / s ** 2:.4g}" + ("" if normalised else " m²"),
                    (best.d / s, best.h / s), **offset(best.d / s, -14), fontsize=9,
                    color="red", fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0))
    legend.append(Line2D([], [], color="orange", ls="--", lw=1.5,
                         label="C_thresh = 2 z tan(FOV/2): no cross-track links above"))
    if best is not None:
        legend.append(Line2D([], [], color="red", marker="*", ms=12, ls="", mec="white",
                             label="best: largest area within the budget"))
    if marks:
        legend.append(Line2D([], [], color="black", marker="o", mfc="white", ls="", label="marked plans"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, fontsize=8,
              frameon=False)
    size = (f"L = {line_length_m / s:g}" + ("" if normalised else " m")) if line_length_m else \
        (f"width {width_m / s:g}" + ("" if normalised else " m"))
    ax.set_title(f"Boustrophedon design: {result.nodes} nodes, {size}, scene depth {z:g} m, "
                 f"FOV {np.degrees(model.fov):g}°\ncolour: max std (log); white lines: coverage area"
                 + (" (scene depths²)" if normalised else " (m²)")
                 + "; marks: name, max std, area", fontsize=10)
    ax.set_xlabel("d, along-track node spacing" + unit)
    ax.set_ylabel("h, cross-track trackline spacing" + unit)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
