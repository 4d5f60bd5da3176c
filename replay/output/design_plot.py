"""The design tool's picture (paper Fig. 6/7): max std over the (d, h) grid, coverage area
contours, the uncertainty budget, C_thresh, marked plans and the best plan. Under an endurance
budget the title names it and a top axis gives each spacing's image count."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from crlb import PlanResult, SensorModel, SweepResult

from .files import write_atomic


def render_design(path: str | Path, result: SweepResult, model: SensorModel, marks: Mapping[str, PlanResult],
                  best: PlanResult | None, budget_m: float | None, normalised: bool,
                  line_length_m: float | None, width_m: float | None) -> Path:
    """Write the design picture (PNG, atomically): colour max std (log), white contours of the
    coverage area, the budget contour, C_thresh lines, marked plans and the best plan.
    Lengths metres; `normalised` draws them in units of the scene depth."""
    return write_atomic(path, lambda tmp: _plot(tmp, result, model, marks, best, budget_m, normalised,
                                                line_length_m, width_m))


def design_title(result: SweepResult, model: SensorModel, normalised: bool, line_length_m: float | None,
                 width_m: float | None) -> str:
    """The picture's title: the node count or the endurance budget (its kind, the path it allows
    and the node rule), the survey size and camera, and how to read the colours and marks."""
    s = model.scene_depth if normalised else 1.0
    if line_length_m:
        size = f"L = {line_length_m / s:g}" + ("" if normalised else " m")
    elif width_m is not None:
        size = f"width {width_m / s:g}" + ("" if normalised else " m")
    else:
        raise ValueError("design_title needs line_length_m or width_m")
    b = result.budget
    what = f"{result.nodes} nodes" if b is None else \
        b.describe().replace(" budget", " budget,", 1) + ", n = floor(path / d) + 1"
    return (f"Boustrophedon design: {what}\n{size}, scene depth {model.scene_depth:g} m, "
            f"FOV {np.degrees(model.fov):g}°\ncolour: max std (log); white lines: coverage area"
            + (" (scene depths²)" if normalised else " (m²)") + "; marks: name, max std, area"
            + (", n" if b is not None else ""))


def _count_ticks(D: np.ndarray, d_to_n, n_to_d) -> list[float]:
    """Node counts (1, 2, 5 x 10^k) for the top axis of a budgeted sweep, at least 7 % of the
    axis apart in d (n = path / d + 1 crowds at small d)."""
    lo, hi = float(D.min()), float(D.max())
    n_hi, n_lo = float(d_to_n(lo)), float(d_to_n(hi))
    if not (np.isfinite(n_hi) and n_lo > 1 and hi > lo):
        return []
    exps = range(int(np.floor(np.log10(n_lo))), int(np.ceil(np.log10(n_hi))) + 1)
    cands = sorted({m * 10.0 ** e for e in exps for m in (1, 2, 5) if n_lo <= m * 10.0 ** e <= n_hi})
    chosen: list[float] = []
    last_d = None
    for n in cands:                         # from few images (large d) to many (small d)
        d = float(n_to_d(n))
        if last_d is None or abs(last_d - d) >= 0.07 * (hi - lo):
            chosen.append(n)
            last_d = d
    return chosen


_LABEL_BOX = dict(boxstyle="round,pad=0.2", fc="white", alpha=0.8, lw=0)


def _draw_std_and_area(fig, ax, D: np.ndarray, H: np.ndarray, std: np.ma.MaskedArray, area: np.ma.MaskedArray,
                       budget_m: float | None, s: float, normalised: bool, legend: list) -> None:
    """Filled log contours of the max std, white contours of the area, the budget's contour in red."""
    from matplotlib import colors, patheffects, ticker
    from matplotlib.lines import Line2D

    unit = " (scene depths)" if normalised else " (m)"
    if not (std.count() and D.size >= 2 and H.size >= 2):
        if std.count():
            mesh = ax.pcolormesh(D, H, std, shading="nearest", cmap="viridis", norm=colors.LogNorm())
            fig.colorbar(mesh, ax=ax, label="max node std" + unit)
        return
    lo, hi = float(std.min()), float(std.max())
    if hi <= lo * 1.0001:
        hi = lo * 1.01
    levels = np.geomspace(lo, hi, 16)
    cf = ax.contourf(D, H, std, levels=levels, norm=colors.LogNorm(lo, hi), cmap="viridis", extend="neither")
    cb = fig.colorbar(cf, ax=ax, pad=0.02)
    cb.set_label("max node std, 1-sigma semi-major axis" + unit)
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


def _draw_c_thresh(ax, D: np.ndarray, H: np.ndarray, ct: float, normalised: bool) -> None:
    """The grid sets the view; C_thresh is drawn as a line only inside it (else a note)."""
    ct_text = f"C_thresh = {ct:.3g}" + ("" if normalised else " m")
    if D.size >= 2 and H.size >= 2:
        ax.set_xlim(D.min(), D.max())
        ax.set_ylim(H.min(), H.max())
    if H.min() <= ct <= H.max():
        ax.axhline(ct, color="orange", ls="--", lw=1.5)
        ax.annotate("h = " + ct_text, (D.min(), ct), xytext=(4, 4), textcoords="offset points",
                    color="darkorange", fontsize=9, fontweight="bold", bbox=_LABEL_BOX)
    else:
        where = "above" if ct > H.max() else "below"
        ax.annotate(f"h = {ct_text} is {where} the grid", (0.01, 0.99 if where == "above" else 0.01),
                    xycoords="axes fraction", va="top" if where == "above" else "bottom",
                    color="darkorange", fontsize=9, fontweight="bold", bbox=_LABEL_BOX)
    if D.min() < ct < D.max():
        ax.axvline(ct, color="orange", ls=":", lw=1.2)
        ax.annotate("d = C_thresh", (ct, H.max()), xytext=(4, -14), textcoords="offset points",
                    color="darkorange", fontsize=8, bbox=_LABEL_BOX)


def _draw_marks(ax, D: np.ndarray, marks: Mapping[str, PlanResult], best: PlanResult | None, s: float,
                normalised: bool, with_counts: bool) -> None:
    """The marked plans and the best plan, labelled with max std and area (and image count)."""
    mid = 0.5 * (D.min() + D.max())

    def offset(x: float, dy: int) -> dict:    # keep labels inside the axes
        return dict(xytext=(8 if x <= mid else -8, dy), textcoords="offset points",
                    ha="left" if x <= mid else "right")

    for name, p in marks.items():
        ax.plot(p.d / s, p.h / s, "o", ms=7, mfc="white", mec="black", clip_on=False, zorder=5)
        count = f", n {p.nodes}" if with_counts else ""
        ax.annotate(f"{name}\n{p.max_std_m / s:.3g}, {p.area_m2 / s ** 2:.4g}{count}", (p.d / s, p.h / s),
                    **offset(p.d / s, 4), fontsize=8, color="black", bbox=_LABEL_BOX)
    if best is not None:
        ax.plot(best.d / s, best.h / s, "*", ms=16, mfc="red", mec="white", clip_on=False, zorder=5)
        ax.annotate(f"best: {best.area_m2 / s ** 2:.4g}" + ("" if normalised else " m²"),
                    (best.d / s, best.h / s), **offset(best.d / s, -14), fontsize=9,
                    color="red", fontweight="bold", bbox=_LABEL_BOX)


def _draw_count_axis(ax, D: np.ndarray, path_m: float, s: float) -> None:
    """A top axis with the images n = path / d + 1 that each along-track spacing d gets."""
    from matplotlib import ticker

    def d_to_n(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.where(x > 0, path_m / np.maximum(x * s, 1e-12) + 1, np.inf)

    def n_to_d(n: np.ndarray) -> np.ndarray:
        n = np.asarray(n, dtype=float)
        return np.where(n > 1, path_m / np.maximum(n - 1, 1e-12) / s, np.inf)

    top = ax.secondary_xaxis("top", functions=(d_to_n, n_to_d))
    top.set_xticks(_count_ticks(D, d_to_n, n_to_d))
    top.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:.0f}"))
    top.tick_params(labelsize=8)
    top.set_xlabel("images n of each plan", fontsize=8, labelpad=2)


def _plot(path: Path, result: SweepResult, model: SensorModel, marks: Mapping[str, PlanResult],
          best: PlanResult | None, budget_m: float | None, normalised: bool,
          line_length_m: float | None, width_m: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    s = model.scene_depth if normalised else 1.0
    unit = " (scene depths)" if normalised else " (m)"
    D, H = result.d / s, result.h / s
    std = np.ma.masked_invalid(result.max_std_m / s)
    area = np.ma.masked_invalid(result.area_m2 / s ** 2)
    fig, ax = plt.subplots(figsize=(9.5, 7.0), dpi=120)
    legend: list = []
    _draw_std_and_area(fig, ax, D, H, std, area, budget_m, s, normalised, legend)
    _draw_c_thresh(ax, D, H, model.c_thresh / s, normalised)
    _draw_marks(ax, D, marks, best, s, normalised, with_counts=result.budget is not None)
    legend.append(Line2D([], [], color="orange", ls="--", lw=1.5,
                         label="C_thresh = 2 z tan(FOV/2): no cross-track links above"))
    if best is not None:
        legend.append(Line2D([], [], color="red", marker="*", ms=12, ls="", mec="white",
                             label="best: largest area within the budget"))
    if marks:
        legend.append(Line2D([], [], color="black", marker="o", mfc="white", ls="", label="marked plans"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, fontsize=8,
              frameon=False)
    if result.budget is not None:
        _draw_count_axis(ax, D, result.budget.path_m, s)
    ax.set_title(design_title(result, model, normalised, line_length_m, width_m), fontsize=10)
    ax.set_xlabel("d, along-track node spacing" + unit)
    ax.set_ylabel("h, cross-track trackline spacing" + unit)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
