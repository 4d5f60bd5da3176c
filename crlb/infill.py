"""Passes over areas a survey missed (coverage holidays): a small boustrophedon per area, along
the survey's trackline axis, so that the re-plan covers them. Numbers only; local ENU metres."""
from __future__ import annotations

import numpy as np


def infill_passes(outline: np.ndarray, axis: np.ndarray, cross: np.ndarray, spacing_m: float,
                  run_in_m: float) -> np.ndarray:
    """Vertices (w, 2) ENU m of lines along `axis` over the polygon `outline` (k, 2): m lines
    `spacing_m` apart across it, centred on its extent across (m = ceil(width / spacing), at
    least one), each running `run_in_m` beyond its extent along, alternating in direction,
    starting at the end nearest the outline's first point along the axis."""
    p = np.asarray(outline, float).reshape(-1, 2)
    ax = np.asarray(axis, float) / np.linalg.norm(axis)
    cr = np.asarray(cross, float) / np.linalg.norm(cross)
    if spacing_m <= 0 or not np.all(np.isfinite(p)):
        raise ValueError("infill needs a positive spacing and a finite outline")
    u, v = p @ ax, p @ cr
    u0, u1 = u.min() - run_in_m, u.max() + run_in_m
    width = float(v.max() - v.min())
    m = max(1, int(np.ceil(width / spacing_m - 1e-9)))
    centre = 0.5 * (v.max() + v.min())
    vs = centre + (np.arange(m) - 0.5 * (m - 1)) * spacing_m
    verts = []
    for i, vv in enumerate(vs):
        a, b = (u0, u1) if i % 2 == 0 else (u1, u0)
        verts += [a * ax + vv * cr, b * ax + vv * cr]
    return np.array(verts)
