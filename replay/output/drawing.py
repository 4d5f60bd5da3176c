"""Drawing geometry shared by the recording and the summary picture: covariance ellipses
as outlines and colours by value. Metres in, metres out (local ENU)."""
from __future__ import annotations

import numpy as np


def ellipse_strips(centres: np.ndarray, cov: np.ndarray, scale: float,
                   samples: int = 25) -> np.ndarray:
    """(n, samples, 2) closed 1-sigma ellipse outlines of 2x2 covariances (m^2), scaled."""
    S = np.asarray(cov, dtype=float)[:, :2, :2]
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    w, V = np.linalg.eigh(S)
    w = np.sqrt(np.maximum(w, 0.0)) * scale
    t = np.linspace(0.0, 2 * np.pi, samples)
    circle = np.stack([np.cos(t), np.sin(t)], axis=0)           # (2, s)
    pts = np.einsum("nij,nj,js->nsi", V, w, circle)
    return np.asarray(centres, dtype=float)[:, None, :2] + pts


def colormap_rgba(values: np.ndarray, name: str, lo: float, hi: float) -> np.ndarray:
    """(n, 4) uint8 RGBA of `values` through a matplotlib colormap over [lo, hi] (NaN: lo)."""
    from matplotlib import colormaps

    v = np.asarray(values, dtype=float)
    x = np.clip((v - lo) / max(hi - lo, 1e-12), 0, 1)
    x[~np.isfinite(v)] = 0.0
    return (colormaps[name](x) * 255).astype(np.uint8)


def density_colors(density: np.ndarray, featureless: np.ndarray | None = None,
                   featureless_rgba: tuple[int, int, int, int] = (230, 40, 40, 255)) -> np.ndarray:
    """(n, 4) uint8 RGBA: viridis by feature density (2-98 % range), featureless nodes in
    `featureless_rgba`."""
    d = np.asarray(density, dtype=float)
    ok = np.isfinite(d)
    lo, hi = (np.percentile(d[ok], [2, 98]) if ok.any() else (0.0, 1.0))
    rgba = colormap_rgba(d, "viridis", float(lo), float(hi))
    if featureless is not None:
        rgba[np.asarray(featureless, bool)] = featureless_rgba
    return rgba


def std_colors(std_m: np.ndarray) -> np.ndarray:
    """(n, 4) uint8 RGBA: plasma by std over [0, max std]."""
    s = np.asarray(std_m, dtype=float)
    return colormap_rgba(s, "plasma", 0.0, max(float(np.nanmax(s)) if s.size else 0.0, 1e-300))
