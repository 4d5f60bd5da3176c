"""The summary picture of a run (matplotlib, PNG): flown and re-planned surveys side by side
on the same axes limits, nodes coloured by their CRLB std, 1-sigma ellipses scaled for
visibility (the factor is in the title), featureless regions (outlined along the tracklines),
removed and added nodes and measured links; the SLAM track (and the ground truth) on the flown
panel, whose title gives the paper-law bound beside the calibrated one. With ground truth, a
strip below: the position error of dead reckoning and of SLAM along the mission against the
CRLB's sqrt(trace S). Local ENU metres."""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.results import Analysis
from .drawing import ellipse_strips
from .files import write_atomic

#: Narrowest a panel may get (inches): its two-line title must fit above it.
MIN_PANEL_IN = 4.6
#: Height of the error strip (inches), when the log has ground truth.
ERROR_STRIP_IN = 2.6


@dataclass(frozen=True)
class _Panel:
    label: str
    xy: np.ndarray
    cov: np.ndarray
    std: np.ndarray


def _figure_size(span: np.ndarray) -> tuple[float, float]:
    """(width, height) inches for two panels side by side of a survey spanning span (m)."""
    aspect = float(span[1] / span[0])               # panel height / width
    width = 12.0 if aspect <= 1 else max(2 * MIN_PANEL_IN + 1.5, 2 * 6.0 / aspect + 1.5)
    height = (width - 1.5) / 2 * aspect + 2.2
    return min(width, 16.0), float(np.clip(height, 4.0, 10.0))


def _mosaic_background(a: Analysis, max_pixels: int = 1_000_000) -> tuple[np.ndarray, tuple] | None:
    """(RGBA float image, imshow extent in ENU metres) of the seabed mosaic, faded so the layers
    on top stay readable; None without a mosaic."""
    if a.mosaic is None:
        return None
    pic = a.mosaic.mosaic.picture(max_pixels=max_pixels)
    if pic is None:
        return None
    grey = pic.gray.astype(np.float32) / 255.0
    rgba = np.dstack([grey, grey, grey, 0.85 * pic.alpha.astype(np.float32) / 255.0])
    h, w = pic.gray.shape
    return rgba, pic.world.extent(w, h)


def _error_strip(ax, a: Analysis) -> None:
    """|error| of dead reckoning and SLAM per node against the CRLB's sqrt(trace S) (log y)."""
    gt = a.ground_truth
    assert gt is not None and gt.dead_reckoning is not None
    c = gt.slam
    k = np.flatnonzero(gt.dead_reckoning.compared)
    ax.semilogy(k, gt.dead_reckoning.error_norm_m[k], "-", color="0.55", lw=0.9, label="dead reckoning |error|")
    if c is not None:
        ax.semilogy(k, c.error_norm_m[k], "-", color=(0.0, 0.55, 0.85), lw=0.9, label="SLAM |error|")
    ax.semilogy(k, gt.bound_m[k], "--", color="k", lw=1.0, label="CRLB sqrt(trace S)")
    ax.set_xlim(0, len(gt.covered) - 1)
    ax.set_xlabel("node")
    ax.set_ylabel("m")
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", fontsize=8, ncol=3, frameon=False)
    slam = (f"SLAM: mean NEES {c.mean_nees:.2f} (2 if efficient), {100 * c.fraction_inside_95:.0f} % inside "
            f"the 95 % ellipse, RMS {c.rms_error_m:.3g} m = {c.rms_ratio:.2f} x RMS CRLB std"
            if c is not None else "SLAM: the stage failed (see the report)")
    ax.set_title(f"position error against ground truth ({gt.topic}, gauge at node 0)\n"
                 f"{slam}; dead reckoning RMS {gt.dead_reckoning.rms_error_m:.3g} m", fontsize=9)


def _std_norm(flown: _Panel, replanned: _Panel) -> Any:
    """The colour scale of both panels: logarithmic when the bounds span more than 2x (the two
    surveys' bounds can differ by 10x and node 0's is ~0); shared, so the panels compare."""
    from matplotlib.colors import LogNorm, Normalize

    both = np.concatenate([flown.std, replanned.std])
    both = both[np.isfinite(both) & (both > 0)]
    if len(both) and both.max() > 2 * np.percentile(both, 2):
        return LogNorm(vmin=float(np.percentile(both, 2)), vmax=float(both.max()))
    return Normalize(vmin=0.0, vmax=float(both.max()) if len(both) else 1.0)


def _draw_panel(ax: Any, panel: _Panel, a: Analysis, norm: Any, background: tuple | None) -> Any:
    """Mosaic, featureless regions, path, ellipses and nodes coloured by their bound; returns
    the nodes' scatter (for the colour bar)."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    scale = a.bounds.ellipse_scale
    if background is not None:
        ax.imshow(background[0], extent=background[1], interpolation="nearest", zorder=0)
    for k, region in enumerate(a.replanned.regions if a.replanned is not None else ()):
        ax.add_patch(Polygon(region.outline_m, closed=True, facecolor=(0.9, 0.2, 0.2, 0.12),
                             edgecolor=(0.85, 0.1, 0.1), lw=1.2, ls="--",
                             label="featureless region" if k == 0 else None))
    for k, hol in enumerate(a.coverage.holidays if a.coverage is not None else ()):
        ax.add_patch(Polygon(hol.outline_m, closed=True, facecolor=(1.0, 0.6, 0.0, 0.3), edgecolor=(0.9, 0.45, 0.0),
                             lw=1.0, hatch="//", label="coverage holiday (no image)" if k == 0 else None))
    ax.plot(panel.xy[:, 0], panel.xy[:, 1], "-", color="0.6", lw=0.7, zorder=1, label="path")
    ax.add_collection(LineCollection(list(ellipse_strips(panel.xy, panel.cov, scale)), colors="k", lw=0.35,
                                     alpha=0.55, zorder=2, label=f"1-sigma ellipse x{scale:g}"))
    sc = ax.scatter(panel.xy[:, 0], panel.xy[:, 1], c=np.clip(panel.std, norm.vmin, None), cmap="plasma",
                    norm=norm, s=9, zorder=3, edgecolors="none")
    ax.set_title(f"{panel.label}\nmax std {np.nanmax(panel.std):.4f} m, mean {np.nanmean(panel.std):.4f} m",
                 fontsize=9.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    return sc


def _draw_flown_layers(ax: Any, a: Analysis, flown: _Panel, strip: bool) -> None:
    """The flown panel's own layers: SLAM estimate, ground truth, measured links, featureless nodes."""
    from matplotlib.collections import LineCollection

    if a.slam is not None:
        xy = a.slam.states
        ax.plot(xy[:, 0], xy[:, 1], "-", color=(0.0, 0.55, 0.85), lw=0.8, zorder=2, label="SLAM estimate")
    gt = a.ground_truth
    if strip and gt is not None:
        truth = gt.truth[:, :2] - gt.truth[0, :2]
        ax.plot(truth[gt.covered, 0], truth[gt.covered, 1], "--", color=(0.1, 0.6, 0.1), lw=0.8, zorder=2,
                label="ground truth")
    links = a.bounds.graph.camera_links
    if len(links):
        segs = np.stack([flown.xy[links[:, 0]], flown.xy[links[:, 1]]], axis=1)
        ax.add_collection(LineCollection(list(segs), colors=[(0.1, 0.4, 0.9, 0.35)], lw=0.5, zorder=1,
                                         label="measured links"))
    f = a.texture.featureless
    if f.any():
        ax.scatter(flown.xy[f, 0], flown.xy[f, 1], s=16, facecolors="none", edgecolors="r", lw=0.6,
                   zorder=4, label=f"featureless ({int(f.sum())})")


def _draw_replan_layers(ax: Any, a: Analysis, flown: _Panel, replanned: _Panel) -> None:
    """The re-planned panel's own layers: nodes without a camera, added and removed nodes."""
    assert a.replanned is not None
    rp = a.replanned.replan
    cam = rp.camera
    if (~cam).any():
        ax.scatter(replanned.xy[~cam, 0], replanned.xy[~cam, 1], s=14, facecolors="none", edgecolors="k",
                   lw=0.6, zorder=4, label="no camera")
    added = rp.source < 0
    if added.any():
        ax.scatter(replanned.xy[added, 0], replanned.xy[added, 1], marker="^", s=22, facecolors="none",
                   edgecolors=(0.0, 0.6, 0.2), lw=0.8, zorder=4, label=f"added ({int(added.sum())})")
    infill = np.array([s == "holiday" for s in rp.waypoint_segment], dtype=bool)
    if infill.any():
        ax.plot(rp.waypoints[infill, 0], rp.waypoints[infill, 1], "-", color=(0.9, 0.45, 0.0), lw=1.0, zorder=3,
                label="passes over the holidays")
    if len(rp.removed):
        rm = flown.xy[rp.removed]
        ax.scatter(rm[:, 0], rm[:, 1], marker="x", s=10, color="0.45", lw=0.6, zorder=2,
                   label=f"removed ({len(rm)})")


def _shared_legend(fig: Any, axes: list) -> None:
    """One legend for both panels, below them."""
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    width_in = fig.get_size_inches()[0]
    fig.legend(handles, labels, loc="outside lower center", ncol=max(1, min(len(labels), int(width_in // 2.2))),
               fontsize=8, frameon=False, markerscale=1.5)


def render_summary(path: str | Path, a: Analysis, dpi: int = 110) -> Path:
    """Write the two-panel summary PNG of an analysis atomically to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = a.bounds
    nav = a.navigation_only
    label = "flown, dead reckoning (no images)" if nav else "flown (measured links)"
    if b.paper is not None:         # the calibrated bound, and the paper-law one beside it
        label = (f"flown (measured links, calibrated noise)\nthe paper's noise: max std "
                 f"{np.nanmax(b.paper.std_m):.4f} m, mean {np.nanmean(b.paper.std_m):.4f} m; calibrated:")
    flown = _Panel(label, b.graph.positions, b.measured.cov, b.measured.std_m)
    replan_ok = a.replanned is not None and a.replanned_bounds is not None
    if replan_ok:
        assert a.replanned is not None and a.replanned_bounds is not None
        rp, ev_rp = a.replanned.replan, a.replanned_bounds.evaluation
        replanned = _Panel("flown with every predicted link (a camera's bound)" if nav else
                           "re-planned (predicted links)", rp.graph.positions, ev_rp.cov, ev_rp.std_m)
    else:                       # the re-plan (or its bound) failed: the flown track's predicted bound instead
        replanned = _Panel("re-plan failed (see the report): flown with every predicted link",
                           b.predicted_graph.positions, b.predicted.cov, b.predicted.std_m)
    allxy = np.vstack([flown.xy, replanned.xy])
    lo, hi = allxy.min(axis=0), allxy.max(axis=0)
    pad = 0.05 * max(hi - lo) + 0.2
    norm = _std_norm(flown, replanned)
    gt = a.ground_truth
    strip = gt is not None and gt.dead_reckoning is not None
    w_in, h_in = _figure_size(hi - lo + 2 * pad)
    fig = plt.figure(figsize=(w_in, h_in + (ERROR_STRIP_IN if strip else 0.0)), layout="constrained")
    grid = fig.add_gridspec(2 if strip else 1, 2, height_ratios=[h_in - 2.2, ERROR_STRIP_IN - 0.4] if strip else None)
    ax_f = fig.add_subplot(grid[0, 0])
    ax_r = fig.add_subplot(grid[0, 1], sharex=ax_f, sharey=ax_f)
    ax_err = fig.add_subplot(grid[1, :]) if strip else None
    background = _mosaic_background(a)
    sc: Any = None
    for ax, panel in ((ax_f, flown), (ax_r, replanned)):
        sc = _draw_panel(ax, panel, a, norm, background)
    ax_r.tick_params(labelleft=False)
    _draw_flown_layers(ax_f, a, flown, strip)
    if replan_ok:
        _draw_replan_layers(ax_r, a, flown, replanned)
    ax_f.set_ylabel("y north (m)")
    ax_f.set_xlim(lo[0] - pad, hi[0] + pad)
    ax_f.set_ylim(lo[1] - pad, hi[1] + pad)
    _shared_legend(fig, [ax_f, ax_r])
    cb = fig.colorbar(sc, ax=[ax_f, ax_r], shrink=0.85, pad=0.01)
    cb.set_label("CRLB std per node (m)\n1-sigma semi-major axis")
    if ax_err is not None:
        _error_strip(ax_err, a)
    what = "navigation only, without vs with a camera" if nav else "flown vs re-planned"
    title = (f"{Path(a.config.log).name}: CRLB, {what} "
             f"(C_thresh {a.camera.c_thresh_m:.3f} m, ellipses x{b.ellipse_scale:g})")
    width_in = fig.get_size_inches()[0]
    fig.suptitle("\n".join(textwrap.wrap(title, width=int(width_in * 9))), fontsize=11)
    try:
        return write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
