"""Ground truth at the nodes: a reference pose topic (`PoseSeries`, world ENU metres and yaw
in radians counter-clockwise from east, times seconds from the log start) sampled at the
node (image) stamps.

A node takes the sample stamped at its time when there is one (the simulator writes one per
image); otherwise x, y and the unwrapped yaw are interpolated linearly between the two samples
around it, if they are at most `max_gap_s` apart. Nodes outside the series, or inside a longer
gap, get NaN: no truth is invented.
"""
from __future__ import annotations

import numpy as np

from crlb.geometry import wrap_angle

from ..logs.samples import PoseSeries

#: Stamps closer than this (s) are the same instant.
SAME_STAMP_S = 1e-6


def truth_at_nodes(series: PoseSeries, t_s: np.ndarray, max_gap_s: float = 2.0) -> np.ndarray:
    """(n, 3) ground-truth [x, y, yaw] (ENU m, m, rad wrapped) at node times t_s (s); NaN rows
    where the series does not cover the time (see the module docstring)."""
    t = np.asarray(series.t, dtype=float)
    xy = np.asarray(series.xy, dtype=float).reshape(-1, 2)
    yaw = np.asarray(series.yaw, dtype=float).reshape(-1)
    ok = np.isfinite(t) & np.all(np.isfinite(xy), axis=1) & np.isfinite(yaw)
    t, xy, yaw = t[ok], xy[ok], yaw[ok]
    order = np.argsort(t, kind="stable")
    t, xy, yaw = t[order], xy[order], np.unwrap(yaw[order])
    q = np.asarray(t_s, dtype=float).reshape(-1)
    out = np.full((len(q), 3), np.nan)
    if not len(t):
        return out
    right = np.clip(np.searchsorted(t, q), 0, len(t) - 1)
    left = np.clip(right - 1, 0, len(t) - 1)
    exact_r = np.abs(t[right] - q) <= SAME_STAMP_S
    exact_l = np.abs(t[left] - q) <= SAME_STAMP_S
    exact = exact_r | exact_l
    k = np.where(exact_r, right, left)
    out[exact] = np.column_stack([xy[k[exact]], yaw[k[exact]]])
    inside = ~exact & (t[left] < q) & (q < t[right]) & (t[right] - t[left] <= max_gap_s)
    if inside.any():
        lo, hi = left[inside], right[inside]
        w = ((q[inside] - t[lo]) / (t[hi] - t[lo]))[:, None]
        out[inside, :2] = (1 - w) * xy[lo] + w * xy[hi]
        out[inside, 2] = (1 - w[:, 0]) * yaw[lo] + w[:, 0] * yaw[hi]
    out[:, 2] = wrap_angle(out[:, 2])
    return out
