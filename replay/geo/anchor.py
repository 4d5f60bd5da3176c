"""The origin of the local frame from the log: which fix is taken, and the offset from it to node 0.

Rule (docs/geo.md):

- A fix is valid when its status is a fix (NavSatFix `status.status` >= 0), its latitude and
  longitude are finite, in range, and not 0,0 (what receivers report without a fix; NaN is what
  they report under water).
- A `sensor_msgs/NavSatFix` is a position of the vehicle at its time. The vehicle is at the
  surface until the dive starts, taken as the first valid DVL bottom-lock sample or node 0
  (the first image), whichever is earlier: a GNSS fix under water is at best stale. The
  origin is the last valid fix at or before the dive start; a log whose valid fixes all come
  later has none (`NoOrigin`, with the times).
- From the fix to node 0 the vehicle moved: the offset is dead-reckoned (the DVL's valid body
  velocity turned by the interpolated heading, trapezoid rule) over the valid DVL samples
  between the two times; a stretch without bottom lock (the descent) adds nothing, which the
  note says.
- A `geographic_msgs` GeoPoint / GeoPointStamped / GeoPoseStamped topic declares the origin
  (a datum): its first valid message is the position of node 0, whatever its time.

Times are seconds from the log start; positions degrees (WGS 84) and metres.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import trapezoid

from ..logs.samples import FixSeries
from .frames import enu_to_geodetic
from .origin import GeoOrigin, OriginError, check_lat_lon


class NoOrigin(ValueError):
    """The log's fixes give no origin; the message says why."""


#: The fixes of one topic (`replay.logs.samples.FixSeries`).
Fixes = FixSeries


def valid_fixes(f: Fixes) -> tuple[np.ndarray, dict[str, int]]:
    """(k,) bool of the valid fixes, and the counts of each reason a fix was refused."""
    lat, lon = np.asarray(f.lat, float), np.asarray(f.lon, float)
    finite = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(np.asarray(f.t, float))
    no_fix = np.asarray(f.status) < 0
    zero = finite & (lat == 0) & (lon == 0)
    out = finite & ((np.abs(lat) > 90) | (np.abs(lon) > 180))
    ok = finite & ~no_fix & ~zero & ~out
    return ok, {"not finite (NaN)": int((~finite).sum()), "no-fix status": int((no_fix & finite).sum()),
                "0,0": int(zero.sum()), "out of range": int(out.sum())}


def _refusal(f: Fixes, counts: dict[str, int]) -> str:
    why = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
    return f"{f.topic}: none of its {len(f.t)} fixes is valid ({why})"


#: A DVL velocity stands for the vehicle's within this many seconds of its sample (as dead
#: reckoning holds it across short gaps); further away (the descent) the vehicle is taken as still.
MAX_GAP_S = 2.0


def dead_reckoned_offset(t_from: float, t_to: float, dvl_t: np.ndarray, dvl_v: np.ndarray, dvl_ok: np.ndarray,
                         head_t: np.ndarray, head_yaw: np.ndarray) -> tuple[np.ndarray, float]:
    """((east, north) metres moved from t_from to t_to, seconds of it with DVL): the valid body
    velocities (FLU, m/s), interpolated between samples and held up to MAX_GAP_S beyond them,
    turned into ENU by the heading (unwrapped, interpolated), integrated by the trapezoid rule
    on the samples' times and both ends."""
    t = np.asarray(dvl_t, float)
    v = np.asarray(dvl_v, float)
    keep = np.asarray(dvl_ok, bool) & np.isfinite(t) & np.all(np.isfinite(v[:, :2]), axis=1)
    ht, hy = np.asarray(head_t, float), np.asarray(head_yaw, float)
    good = np.isfinite(ht) & np.isfinite(hy)
    if not keep.any() or not good.any() or not t_to > t_from:
        return np.zeros(2), 0.0
    order = np.argsort(t[keep])
    tv, vv = t[keep][order], v[keep][order]
    grid = np.unique(np.concatenate([[t_from, t_to], tv[(tv > t_from) & (tv < t_to)]]))
    idx = np.clip(np.searchsorted(tv, grid), 1, len(tv)) if len(tv) > 1 else np.ones(len(grid), int)
    lo, hi = tv[np.maximum(idx - 1, 0)], tv[np.minimum(idx, len(tv) - 1)]
    near = np.minimum(np.abs(grid - lo), np.abs(grid - hi)) <= MAX_GAP_S
    vel = np.column_stack([np.interp(grid, tv, vv[:, k]) for k in range(2)]) * near[:, None]
    ho = np.argsort(ht[good])
    yaw = np.interp(grid, ht[good][ho], np.unwrap(hy[good][ho]))
    world = np.column_stack([np.cos(yaw) * vel[:, 0] - np.sin(yaw) * vel[:, 1],
                             np.sin(yaw) * vel[:, 0] + np.cos(yaw) * vel[:, 1]])
    covered = float(np.sum(np.diff(grid)[near[:-1] & near[1:]]))
    return trapezoid(world, grid, axis=0), covered


def origin_from_fixes(f: Fixes, dive_start_s: float, node0_s: float,
                      offset_of: Callable[[float, float], tuple[np.ndarray, float]] | None = None) -> GeoOrigin:
    """The origin of the local frame from a topic's fixes (module docstring); NoOrigin when
    they give none. offset_of(t_fix, t_node0) -> ((e, n) m, seconds dead-reckoned)."""
    ok, counts = valid_fixes(f)
    if not len(f.t):
        raise NoOrigin(f"{f.topic}: no fix in the log")
    if not ok.any():
        raise NoOrigin(_refusal(f, counts))
    t = np.asarray(f.t, float)
    if f.kind == "origin_topic":
        k = int(np.flatnonzero(ok)[0])
        return GeoOrigin(float(f.lat[k]), float(f.lon[k]), float(f.height[k]), "origin_topic", f.topic, float(t[k]),
                         note=f"{f.topic}: the first valid message of a declared origin (datum) topic, taken as "
                              "the position of node 0")
    before = ok & (t <= dive_start_s)
    if not before.any():
        first = float(t[ok].min())
        raise NoOrigin(f"{f.topic}: its valid fixes all come after the dive started (first at {first:.1f} s, dive "
                       f"at {dive_start_s:.1f} s from the log start): a fix under water is not the vehicle's "
                       "position")
    k = int(np.flatnonzero(before)[-1])
    offset, covered = offset_of(float(t[k]), node0_s) if offset_of is not None else (np.zeros(2), 0.0)
    lat, lon, h = (f.lat[k], f.lon[k], f.height[k]) if not np.any(offset) else \
        enu_to_geodetic(_fix_origin(f, k), offset[0], offset[1], 0.0)
    try:
        check_lat_lon(float(lat), float(lon))
    except OriginError as exc:
        raise NoOrigin(f"{f.topic}: {exc}") from None
    gap = max(0.0, node0_s - float(t[k]) - covered)
    note = (f"{f.topic}: the last valid fix at or before the dive start ({float(t[k]):.2f} s; dive at "
            f"{dive_start_s:.2f} s, node 0 at {node0_s:.2f} s), moved to node 0 by "
            f"({offset[0]:.3f}, {offset[1]:.3f}) m dead-reckoned over {covered:.2f} s of valid DVL"
            + (f"; {gap:.1f} s without bottom lock counted as not moving" if gap > 0.5 else ""))
    return GeoOrigin(float(lat), float(lon), float(h) if math.isfinite(float(h)) else 0.0, "navsat", f.topic,
                     float(t[k]), (float(offset[0]), float(offset[1])), note)


def _fix_origin(f: Fixes, k: int) -> GeoOrigin:
    h = float(f.height[k])
    return GeoOrigin(float(f.lat[k]), float(f.lon[k]), h if math.isfinite(h) else 0.0, "navsat", f.topic)
