"""Static summary picture of a run (matplotlib, PNG): flown and re-planned surveys
side by side on the same axes limits, nodes coloured by their CRLB std, 1-sigma
ellipses scaled for visibility (the factor is in the title), featureless regions,
removed nodes and measured links. Local ENU metres."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .outputs import write_atomic
from .viz import ellipse_strips


def render_summary(path: str | Path, *, flown_xy: np.ndarray, flown_cov: np.ndarray,
                   flown_std: np.ndarray, replanned_xy: np.ndarray, replanned_cov: np.ndarray,
                   replanned_std: np.ndarray, replanned_camera: np.ndarray,
                   removed_xy: np.ndarray, regions_bbox: Sequence[Sequence[float]],
                   measured_links: np.ndarray, ellipse_scale: float,
                   featureless: np.ndarray | None = None, replanned_added: np.ndarray | None = None,
                   title: str = "",
                   flown_label: str = "flown (measured links)",
                   replanned_label: str = "re-planned (predicted links)",
                   dpi: int = 110) -> Path:
    """Write the two-panel summary PNG atomically to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Rectangle

    fxy = np.asarray(flown_xy, float)[:, :2]
    rxy = np.asarray(replanned_xy, float)[:, :2]
    allxy = np.vstack([fxy, rxy])
    lo, hi = allxy.min(axis=0), allxy.max(axis=0)
    pad = 0.05 * max(hi - lo) + 0.2
    span = hi - lo + 2 * pad
    both = np.concatenate([flown_std, replanned_std])
    both = both[np.isfinite(both) & (both > 0)]
    # Log colour scale: the two surveys' bounds can differ by 10x and node 0's is ~0;
    # a shared scale keeps the panels comparable.
    if len(both) and both.max() > 2 * np.percentile(both, 2):
        norm = LogNorm(vmin=float(np.percentile(both, 2)), vmax=float(both.max()))
    else:
        norm = Normalize(vmin=0.0, vmax=float(both.max()) if len(both) else 1.0)
    wide = span[0] >= span[1]
    fig_w, fig_h = (12.0, max(4.0, 12.0 * span[1] / span[0] / 2 * 1.0 + 1.3)) if wide else \
        (max(7.0, 2 * 6.0 * span[0] / span[1]), 7.5)
    fig, axes = plt.subplots(1, 2, figsize=(min(fig_w, 16), min(fig_h, 10)),
                             sharex=True, sharey=True, layout="constrained")
    panels = [
        (axes[0], fxy, np.asarray(flown_cov), np.asarray(flown_std), flown_label, None),
        (axes[1], rxy, np.asarray(replanned_cov), np.asarray(replanned_std), replanned_label,
         np.asarray(replanned_camera, bool)),
    ]
    sc = None
    for ax, xy, cov, std, label, camera in panels:
        for k, b in enumerate(regions_bbox):
            ax.add_patch(Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], facecolor=(0.9, 0.2, 0.2, 0.12),
                                   edgecolor=(0.85, 0.1, 0.1), lw=1.2, ls="--",
                                   label="featureless region" if k == 0 else None))
        ax.plot(xy[:, 0], xy[:, 1], "-", color="0.6", lw=0.7, zorder=1, label="path")
        if ax is axes[0] and len(measured_links):
            ml = np.asarray(measured_links)
            segs = np.stack([xy[ml[:, 0]], xy[ml[:, 1]]], axis=1)
            ax.add_collection(LineCollection(segs, colors=[(0.1, 0.4, 0.9, 0.35)], lw=0.5, zorder=1,
                                             label="measured links"))
        strips = ellipse_strips(xy, cov, ellipse_scale)
        ax.add_collection(LineCollection(strips, colors="k", lw=0.35, alpha=0.55, zorder=2,
                                         label=f"1-sigma ellipse x{ellipse_scale:g}"))
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=np.clip(std, norm.vmin, None), cmap="plasma", norm=norm,
                        s=9, zorder=3,
                        edgecolors="none")
        if camera is not None and (~camera).any():
            ax.scatter(xy[~camera, 0], xy[~camera, 1], s=14, facecolors="none", edgecolors="k",
                       lw=0.6, zorder=4, label="no camera")
        if ax is axes[1] and replanned_added is not None and np.any(replanned_added):
            a = np.asarray(replanned_added, bool)
            ax.scatter(xy[a, 0], xy[a, 1], marker="^", s=22, facecolors="none",
                       edgecolors=(0.0, 0.6, 0.2), lw=0.8, zorder=4, label=f"added ({int(a.sum())})")
        if ax is axes[1] and len(removed_xy):
            rm = np.asarray(removed_xy)
            ax.scatter(rm[:, 0], rm[:, 1], marker="x", s=10, color="0.45", lw=0.6, zorder=2,
                       label=f"removed ({len(rm)})")
        if ax is axes[0] and featureless is not None and np.any(featureless):
            f = np.asarray(featureless, bool)
            ax.scatter(xy[f, 0], xy[f, 1], s=16, facecolors="none", edgecolors="r", lw=0.6,
                       zorder=4, label=f"featureless ({int(f.sum())})")
        ax.set_title(f"{label}: max std {np.nanmax(std):.4f} m, mean {np.nanmean(std):.4f} m",
                     fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].set_ylabel("y north (m)")
    axes[0].set_xlim(lo[0] - pad, hi[0] + pad)
    axes[0].set_ylim(lo[1] - pad, hi[1] + pad)
    handles, labels = [], []
    for ax in axes:                 # one legend for both panels, below them
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 7), fontsize=8,
               frameon=False, markerscale=1.5)
    cb = fig.colorbar(sc, ax=list(axes), shrink=0.85, pad=0.01)
    cb.set_label("CRLB std per node (m, 1-sigma semi-major axis)")
    if title:
        fig.suptitle(title, fontsize=11)
    try:
        return write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
