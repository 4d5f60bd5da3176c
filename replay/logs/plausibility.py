"""Physical plausibility of the samples read from a log: what no vehicle produces is dropped
and counted, never a reason to allocate or to trust a number.

Applied to a SurveyLog once it is read (`gate_survey`), before anything is computed from it:

- **Time.** Every sample whose time lies far outside the log's bulk of samples (a stamp
  decades away, a clock counted from boot on one message, a corrupted log time) is dropped: its
  time becomes NaN, which the stages drop and count (an image keeps its index, so the images
  stay aligned with the log). The bulk is the interval holding the central 98 % of all sample
  times; "far" is beyond half its length plus a minute on either side. A real mission's first
  and last samples are within that; an outlier years away is not.
- **DVL speed.** A bottom-track velocity faster than MAX_DVL_SPEED_MPS (no survey vehicle
  flies at 10 m/s, and dead reckoning through one such ping would move the vehicle kilometres)
  is marked invalid.
- **Altitude.** Altitudes above MAX_ALTITUDE_M (beyond any DVL's bottom-track range) are
  dropped; non-positive ones are already unknown (the readers give NaN).
- **Orientation.** Quaternions far from unit length are rejected where they are read
  (`replay.logs.convert.quat_yaw`).

Units: seconds from the log start, metres, metres per second.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .samples import AltitudeSeries, PoseSeries, SurveyLog

MAX_DVL_SPEED_MPS = 10.0
MAX_ALTITUDE_M = 1000.0
#: The bulk of sample times: this central fraction of them.
BULK_FRACTION = 0.98
#: Samples further than this share of the bulk's length (plus TIME_SLACK_S) outside it are dropped.
TIME_MARGIN_FRACTION = 0.5
TIME_SLACK_S = 60.0


def plausible_window(times: list[np.ndarray]) -> tuple[float, float] | None:
    """(lo, hi) seconds: the central BULK_FRACTION of all finite sample times, widened by
    TIME_MARGIN_FRACTION of its length plus TIME_SLACK_S on each side. None without samples."""
    t = np.concatenate([np.asarray(x, float).ravel() for x in times]) if times else np.zeros(0)
    t = t[np.isfinite(t)]
    if not len(t):
        return None
    tail = (1.0 - BULK_FRACTION) / 2
    lo, hi = np.quantile(t, [tail, 1.0 - tail])
    pad = TIME_MARGIN_FRACTION * (hi - lo) + TIME_SLACK_S
    return float(lo - pad), float(hi + pad)


def gate_survey(log: SurveyLog) -> SurveyLog:
    """The log with implausible samples dropped (see the module docstring), their counts in
    `stats` and one warning per kind."""
    warnings = list(log.warnings)
    stats = dict(log.stats)
    roles = log.roles
    series = [log.dvl.t, log.heading.t, log.image_t]
    if log.altitude is not None:
        series.append(log.altitude.t)
    if log.ground_truth is not None:
        series.append(log.ground_truth.t)
    window = plausible_window(series)

    def outside(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        if window is None:
            return np.zeros(len(t), bool)
        return np.isfinite(t) & ((t < window[0]) | (t > window[1]))

    def drop_times(t: np.ndarray, what: str, key: str) -> np.ndarray:
        bad = outside(t)
        if window is not None and bad.any():
            stats[key] = int(bad.sum())
            warnings.append(f"{what}: {int(bad.sum())} sample(s) stamped far outside the log's time span "
                            f"[{window[0]:.1f}, {window[1]:.1f}] s (a clock jump or a corrupted stamp), "
                            "dropped")
            t = np.where(bad, np.nan, t)
        return t

    dvl = log.dvl
    dvl_t = drop_times(dvl.t, f"{roles.dvl}", "dvl_time_implausible")
    v = np.abs(np.nan_to_num(dvl.velocity, nan=0.0, posinf=np.inf, neginf=np.inf))
    # One component beyond the limit is too fast already; the others' norm then cannot overflow.
    too_fast_component = (v > MAX_DVL_SPEED_MPS).any(axis=1)
    speed = np.linalg.norm(np.where(too_fast_component[:, None], 0.0, v), axis=1)
    fast = np.asarray(dvl.valid, bool) & (too_fast_component | (speed > MAX_DVL_SPEED_MPS))
    valid = np.asarray(dvl.valid, bool) & ~fast
    if fast.any():
        stats["dvl_too_fast"] = int(fast.sum())
        warnings.append(f"{roles.dvl}: {int(fast.sum())} DVL velocities faster than {MAX_DVL_SPEED_MPS:g} m/s "
                        "(no survey vehicle flies that fast), marked invalid")
    alt = np.asarray(dvl.altitude, float).copy()
    high = np.isfinite(alt) & (alt > MAX_ALTITUDE_M)
    alt[high] = np.nan
    altitude = log.altitude
    high_range = 0
    if altitude is not None:
        a = np.asarray(altitude.altitude, float)
        ok = ~(np.isfinite(a) & (a > MAX_ALTITUDE_M))
        if roles.altitude != roles.dvl:      # the DVL's own altitude is counted above
            high_range = int((~ok).sum())
        at = drop_times(altitude.t, f"{roles.altitude}", "altitude_time_implausible")
        altitude = AltitudeSeries(at[ok], a[ok])
    if high.any() or high_range:
        stats["altitude_implausible"] = int(high.sum()) + high_range
        warnings.append(f"{roles.altitude or roles.dvl}: {stats['altitude_implausible']} altitude(s) above "
                        f"{MAX_ALTITUDE_M:g} m (beyond any DVL's range), dropped")
    gated_dvl = dataclasses.replace(dvl, t=dvl_t, valid=valid, altitude=alt)
    heading = dataclasses.replace(log.heading, t=drop_times(log.heading.t, f"{roles.heading}",
                                                             "heading_time_implausible"))
    image_t = drop_times(log.image_t, f"{roles.images}", "image_time_implausible")
    gt = log.ground_truth
    if gt is not None:
        gt = PoseSeries(drop_times(gt.t, f"{roles.ground_truth}", "ground_truth_time_implausible"), gt.xy, gt.yaw)
    return dataclasses.replace(log, dvl=gated_dvl, heading=heading, image_t=image_t,
                               altitude=altitude, ground_truth=gt, warnings=warnings, stats=stats)
