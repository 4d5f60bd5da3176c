"""The reader's plausibility gates (replay.logs.plausibility), on hand-built logs whose
implausible samples are known: each is dropped, counted under its key and warned about once,
and nothing plausible is touched."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from replay.logs.plausibility import (
    MAX_ALTITUDE_M,
    MAX_DVL_SPEED_MPS,
    TIME_SLACK_S,
    gate_survey,
    plausible_window,
)
from replay.logs.samples import AltitudeSeries, DvlSeries, HeadingSeries, PoseSeries, Roles, SurveyLog

ROLES = Roles(dvl="/dvl", heading="/imu", images="/camera", altitude="/alt", ground_truth="/truth")


def survey(dvl_t, velocity, altitude=None, heading_t=None, image_t=None, alt=None, truth_t=None) -> SurveyLog:
    dvl_t = np.asarray(dvl_t, float)
    k = len(dvl_t)
    dvl = DvlSeries(t=dvl_t, velocity=np.asarray(velocity, float), cov=np.full((k, 3, 3), np.nan),
                    valid=np.ones(k, bool),
                    altitude=np.full(k, 5.0) if altitude is None else np.asarray(altitude, float))
    heading_t = dvl_t.copy() if heading_t is None else np.asarray(heading_t, float)
    image_t = dvl_t[::2].copy() if image_t is None else np.asarray(image_t, float)
    gt = None if truth_t is None else PoseSeries(np.asarray(truth_t, float), np.zeros((len(truth_t), 2)),
                                                 np.zeros(len(truth_t)))
    return SurveyLog(path="hand.mcap", format="mcap", t0_ns=0, duration_s=float(np.nanmax(dvl_t)), roles=ROLES,
                     frame="enu", dvl=dvl, heading=HeadingSeries(heading_t, np.zeros(len(heading_t))),
                     image_t=image_t, image_ok=np.ones(len(image_t), bool), altitude=alt, ground_truth=gt)


def test_window_is_the_central_bulk_widened_by_half_its_length_and_a_minute():
    t = np.arange(0.0, 1001.0)                    # 1001 samples at 1 Hz
    window = plausible_window([t])
    assert window is not None
    lo, hi = window
    q_lo, q_hi = 10.0, 990.0                      # the 1 % and 99 % quantiles of 0..1000
    pad = 0.5 * (q_hi - q_lo) + TIME_SLACK_S
    assert lo == pytest.approx(q_lo - pad) and hi == pytest.approx(q_hi + pad)
    assert plausible_window([np.array([np.nan])]) is None and plausible_window([]) is None


def test_a_stamp_decades_away_is_dropped_from_every_series_and_counted():
    t = np.arange(0.0, 600.0, 1.0)
    bad = t.copy()
    bad[100] = 1.6e9                              # a wall-clock stamp in a log counted from boot
    heading_t = t.copy()
    heading_t[[5, 7]] = -3e8
    image_t = t[::2].copy()
    image_t[3] = 4e9
    s = gate_survey(survey(bad, np.tile([0.5, 0, 0], (len(t), 1)), heading_t=heading_t, image_t=image_t,
                           truth_t=np.r_[t[:50], 9e9]))
    assert np.isnan(s.dvl.t[100]) and np.isfinite(np.delete(s.dvl.t, 100)).all()
    assert np.isnan(s.heading.t[[5, 7]]).all() and np.isfinite(s.heading.t).sum() == len(t) - 2
    assert np.isnan(s.image_t[3]) and len(s.image_t) == len(image_t)   # images keep their index
    assert s.ground_truth is not None and np.isnan(s.ground_truth.t[-1]) and np.isfinite(s.ground_truth.t[:-1]).all()
    assert s.stats == {"dvl_time_implausible": 1, "heading_time_implausible": 2,
                       "image_time_implausible": 1, "ground_truth_time_implausible": 1}
    assert sum("stamped far outside" in w for w in s.warnings) == 4
    assert any(w.startswith("/imu: 2 sample(s)") for w in s.warnings)


def test_a_mission_with_a_quiet_start_keeps_all_its_samples():
    """Ten minutes of DVL on the surface before a two-hour dive, sparse at the ends: the
    window spans the whole mission (nothing plausible is dropped)."""
    t = np.r_[np.arange(0.0, 600.0, 30.0), np.arange(600.0, 7800.0, 1.0), 7800.0 + np.arange(0, 600, 30.0)]
    s = gate_survey(survey(t, np.tile([1.0, 0.2, 0], (len(t), 1))))
    assert np.isfinite(s.dvl.t).all() and np.isfinite(s.image_t).all() and s.stats == {}
    assert s.warnings == []


def test_dvl_faster_than_any_vehicle_is_marked_invalid_not_removed():
    t = np.arange(0.0, 20.0)
    v = np.tile([1.0, 0.0, 0.0], (20, 1))
    v[4] = [MAX_DVL_SPEED_MPS * 1.01, 0, 0]
    v[9] = [0, 0, -MAX_DVL_SPEED_MPS * 100]
    v[12] = [MAX_DVL_SPEED_MPS * 0.99, 0, 0]   # fast but possible
    v[15] = [np.inf, 0, 0]
    s = gate_survey(survey(t, v))
    assert list(np.flatnonzero(~s.dvl.valid)) == [4, 9, 15]
    assert len(s.dvl.t) == 20 and s.stats == {"dvl_too_fast": 3}
    assert any("3 DVL velocities faster than 10 m/s" in w for w in s.warnings)


def test_the_largest_float_velocity_is_too_fast_without_overflow():
    t = np.arange(0.0, 10.0)
    v = np.tile([1.0, 0.0, 0.0], (10, 1))
    v[2] = [1.7976931348623157e308] * 3        # its squared norm overflows float64
    v[5] = [8.0, 8.0, 0.0]                     # every component plausible, the norm (11.3 m/s) is not
    with np.errstate(all="raise"):
        s = gate_survey(survey(t, v))
    assert list(np.flatnonzero(~s.dvl.valid)) == [2, 5] and s.stats == {"dvl_too_fast": 2}


def test_altitudes_beyond_dvl_range_are_dropped_from_dvl_and_altitude_topic():
    t = np.arange(0.0, 10.0)
    dvl_alt = np.full(10, 4.0)
    dvl_alt[2] = MAX_ALTITUDE_M + 1
    dvl_alt[3] = np.nan                          # already unknown: not counted
    alt = AltitudeSeries(t.copy(), np.r_[np.full(8, 3.0), 65535.0, 2.0])
    s = gate_survey(survey(t, np.tile([1.0, 0, 0], (10, 1)), altitude=dvl_alt, alt=alt))
    assert np.isnan(s.dvl.altitude[[2, 3]]).all() and (s.dvl.altitude[[0, 1, 4]] == 4.0).all()
    assert s.altitude is not None and len(s.altitude.t) == 9 and 65535.0 not in s.altitude.altitude
    assert s.stats == {"altitude_implausible": 2}


def test_the_dvls_own_altitude_topic_is_counted_once():
    roles = Roles(dvl="/dvl", heading="/imu", images="/camera", altitude="/dvl")
    t = np.arange(0.0, 10.0)
    a = np.full(10, 3.0)
    a[5] = 5000.0
    log = survey(t, np.tile([1.0, 0, 0], (10, 1)), altitude=a, alt=AltitudeSeries(t.copy(), a.copy()))
    log = dataclasses.replace(log, roles=roles)
    s = gate_survey(log)
    assert s.stats == {"altitude_implausible": 1}
