"""Dead reckoning (replay.navigation) against hand derivations and Monte Carlo.

All logs here are built in memory as SurveyLog objects (no files). World ENU,
body FLU, yaw CCW from east, times in seconds.
"""
from __future__ import annotations

import numpy as np
import pytest

from crlb import SensorModel
from replay.errors import MissingDataError
from replay.logs.samples import AltitudeSeries, DvlSeries, HeadingSeries, Roles, SurveyLog
from replay.navigation import dead_reckon

SIGMA_V = 0.012
PERIOD = 0.2           # 5 Hz DVL


def make_log(dvl_t, v_body, yaw_fn, image_t, *, cov=None, valid=None, heading_t=None,
             dvl_alt=None, altitude=None, image_ok=None) -> SurveyLog:
    dvl_t = np.asarray(dvl_t, dtype=float)
    k = len(dvl_t)
    v = np.zeros((k, 3))
    v[:, :2] = np.broadcast_to(np.asarray(v_body, dtype=float), (k, 2)) if np.ndim(v_body) < 2 else v_body
    heading_t = np.arange(dvl_t.min() - 1.0, dvl_t.max() + 1.0, 0.1) if heading_t is None else heading_t
    image_t = np.asarray(image_t, dtype=float)
    return SurveyLog(
        path="mem.mcap", format="mcap", t0_ns=0, duration_s=float(dvl_t.max()),
        roles=Roles(dvl="/dvl", heading="/imu", images="/cam"), frame="enu",
        dvl=DvlSeries(t=dvl_t, velocity=v,
                      cov=np.full((k, 3, 3), np.nan) if cov is None else np.broadcast_to(cov, (k, 3, 3)).copy(),
                      valid=np.ones(k, bool) if valid is None else np.asarray(valid, bool),
                      altitude=np.full(k, np.nan) if dvl_alt is None else np.asarray(dvl_alt, float)),
        heading=HeadingSeries(t=np.asarray(heading_t, float), yaw=yaw_fn(np.asarray(heading_t, float))),
        image_t=image_t, image_ok=np.ones(len(image_t), bool) if image_ok is None else np.asarray(image_ok, bool),
        altitude=altitude)


def model(**kw) -> SensorModel:
    return SensorModel(sigma_v=SIGMA_V, dvl_period=kw.pop("dvl_period", 1.0), **kw)


def pings(t0, t1, dt=PERIOD):
    # Integer multiples, so node stamps chosen on the same lattice coincide exactly.
    return np.arange(int(round(t0 / dt)), int(round(t1 / dt)) + 1) * dt


# ---------------------------------------------------------------- straight line, constant velocity

def design_leg_cov(image_t, C_ping, dt_ping=PERIOD):
    """Hand-derived attributed leg covariances for uniform pings (period Delta, on
    the lattice k * Delta) extending beyond the node window, constant yaw, pings
    of world covariance C_ping.

    Every ping strictly inside the window has total trapezoid weight Delta (its
    hat function integrates to Delta whether or not a node splits its interval),
    and leg i's weights integrate a constant (they sum to dt_i); so the attributed
    covariance sum_k w_ik * M_k * C of an inner leg is Delta * dt_i * C. With the
    model's C = sigma_v^2 tau / Delta * I that is the sigma_v^2 tau dt I of docs/model.md.
    The first and last legs miss the part of the two pings that bound the window
    beyond it: with node 0 at delta after ping k (lambda = delta / Delta) the
    window weights are M_k = (1 - lambda)(Delta - delta)/2 and
    M_k+1 = Delta - delta^2 / (2 Delta); with the last node at delta' after ping j,
    M_j = Delta/2 + delta' - delta'^2 / (2 Delta), M_j+1 = delta'^2 / (2 Delta).
    Those pings lie wholly in the end leg (legs >= 2 Delta long), so the leg loses
    sum M (Delta - M) C.
    """
    D = dt_ping
    dt = np.diff(image_t)
    out = D * dt[:, None, None] * C_ping
    d0 = image_t[0] - np.floor(image_t[0] / D + 1e-9) * D
    d1 = image_t[-1] - np.floor(image_t[-1] / D + 1e-9) * D
    first = [(1 - d0 / D) * (D - d0) / 2, D - d0 ** 2 / (2 * D)]
    last = [D / 2 + d1 - d1 ** 2 / (2 * D), d1 ** 2 / (2 * D)]
    out[0] -= sum(M * (D - M) for M in first) * C_ping
    out[-1] -= sum(M * (D - M) for M in last) * C_ping
    return out


@pytest.mark.parametrize("offset", [0.0, 0.07])
def test_straight_line_exact_positions_and_design_covariance(offset):
    """Constant body velocity (0.3, 0.1) m/s at constant yaw 0.5 rad.

    Positions: x_i = R(0.5) v (t_i - t_0) exactly (linear interpolation of a
    constant is exact; the trapezoid rule integrates it exactly). Covariance:
    inner legs sigma_v^2 tau dt_i I, end legs as derived in `design_leg_cov`.
    """
    tau = 1.0
    dvl_t = pings(-3.0, 40.0)
    image_t = np.array([0.0, 1.0, 2.5, 2.6, 7.0, 20.0, 33.3]) + offset
    yaw = 0.5
    log = make_log(dvl_t, (0.3, 0.1), lambda t: np.full_like(t, yaw), image_t)
    tr = dead_reckon(log, model(dvl_period=tau))
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    expected = (image_t - image_t[0])[:, None] * (R @ [0.3, 0.1])
    np.testing.assert_allclose(tr.graph.states[:, :2], expected, atol=1e-12)
    np.testing.assert_allclose(tr.graph.states[:, 2], yaw)
    dt = np.diff(image_t)
    cov = tr.graph.odometry_cov
    np.testing.assert_allclose(cov[1:-1], SIGMA_V ** 2 * tau * dt[1:-1, None, None] * np.eye(2),
                               rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(cov, design_leg_cov(image_t, SIGMA_V ** 2 * tau / PERIOD * np.eye(2)),
                               rtol=1e-9, atol=1e-18)
    np.testing.assert_array_equal(tr.graph.odometry_edges, np.column_stack([np.arange(6), np.arange(1, 7)]))
    np.testing.assert_allclose(tr.graph.compass_sigma, model().sigma_h)
    assert len(tr.graph.camera_links) == 0
    np.testing.assert_allclose(tr.t, image_t)
    np.testing.assert_array_equal(tr.image_index, np.arange(7))
    assert tr.warnings == []


def test_first_leg_at_first_ping_hand_sum():
    """Node 0 on the first ping: that ping has weight Delta/2 only (no interval
    before it). Leg 0 from t=0 to t=1 (5 intervals): weights Delta/2, Delta x4,
    Delta/2; totals Delta/2, Delta x4, Delta. Attributed: sum w_i0 * w_tot * C
    = (Delta^2/4 + 4 Delta^2 + Delta^2/2) C = 4.75 Delta^2 C."""
    dvl_t = pings(0.0, 10.0)
    log = make_log(dvl_t, (0.5, 0.0), lambda t: np.zeros_like(t), [0.0, 1.0, 2.0, 3.0])
    tr = dead_reckon(log, model(dvl_period=PERIOD))
    c = SIGMA_V ** 2 * PERIOD / PERIOD          # per-ping variance
    np.testing.assert_allclose(tr.graph.odometry_cov[0], 4.75 * PERIOD ** 2 * c * np.eye(2), rtol=1e-9)
    np.testing.assert_allclose(tr.graph.odometry_cov[1], 5.0 * PERIOD ** 2 * c * np.eye(2), rtol=1e-9)


# ---------------------------------------------------------------- constant-rate turn vs the arc

def arc(t, V, psi0, omega):
    """Analytic displacement from t=0 of body velocity (V, 0) at yaw psi0 + omega t."""
    z = V * (np.exp(1j * (psi0 + omega * t)) - np.exp(1j * psi0)) / (1j * omega)
    return np.column_stack([z.real, z.imag])


def test_turn_on_ping_grid_matches_trapezoid_closed_form_and_arc():
    """Uniform trapezoid of V exp(i(psi0 + omega t)) over steps Delta equals the
    exact integral times (omega Delta / 2) cot(omega Delta / 2) (geometric sum);
    the arc error is then bounded by T Delta^2 V omega^2 / 12."""
    V, psi0, omega = 0.5, 0.3, 0.1
    dvl_t = pings(0.0, 60.0)
    image_t = np.arange(0, 61) * 1.0
    log = make_log(dvl_t, (V, 0.0), lambda t: psi0 + omega * t, image_t, heading_t=np.arange(-10, 700) * 0.1)
    tr = dead_reckon(log, model())
    exact = arc(image_t, V, psi0, omega)
    x = omega * PERIOD / 2
    np.testing.assert_allclose(tr.graph.states[:, :2], exact * (x / np.tan(x)), atol=1e-12)
    err = np.linalg.norm(tr.graph.states[:, :2] - exact, axis=1)
    bound = image_t * PERIOD ** 2 * V * omega ** 2 / 12
    assert np.all(err <= bound + 1e-12)
    # Over a short arc (chord ~ arc length) the bound is nearly attained: not vacuous.
    assert np.all(err[1:6] > 0.9 * bound[1:6])
    np.testing.assert_allclose(tr.graph.states[:, 2], np.angle(np.exp(1j * (psi0 + omega * image_t))), atol=1e-12)


def test_turn_heading_wraps_through_pi_and_nodes_off_grid():
    """A full circle (yaw crosses +-pi, wrapped input): off-grid nodes stay within
    the non-uniform trapezoid bound sum h^3/12 |w''| <= T h_max^2 V omega^2 / 12."""
    V, psi0, omega = 0.4, 2.5, 0.2
    dvl_t = pings(-1.0, 40.0)
    image_t = np.arange(0, 39) * 1.0 + 0.137
    wrapped = lambda t: np.angle(np.exp(1j * (psi0 + omega * t)))
    log = make_log(dvl_t, (V, 0.0), wrapped, image_t, heading_t=np.arange(-20, 450) * 0.1)
    tr = dead_reckon(log, model())
    exact = arc(image_t, V, psi0, omega)
    exact -= exact[0]
    err = np.linalg.norm(tr.graph.states[:, :2] - exact, axis=1)
    assert np.all(err <= (image_t - image_t[0]) * PERIOD ** 2 * V * omega ** 2 / 12 + 1e-12)


# ---------------------------------------------------------------- message covariance rotation

@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_anisotropic_message_covariance_rotated_into_world(yaw):
    """Body covariance diag(a, b) (a along the vehicle axis) at constant yaw: leg
    covariance R diag(a, b) R^T * Delta * dt (by the same weight argument as the
    straight-line test); its major axis lies along the heading."""
    a, b = 4e-4, 2.5e-5
    cov = np.diag([a, b, 1e-3])
    cov[0, 1] = cov[1, 0] = 0.0
    dvl_t = pings(-2.0, 20.0)
    image_t = np.array([0.0, 3.0, 4.1, 9.0, 12.33])
    log = make_log(dvl_t, (0.2, 0.0), lambda t: np.full_like(t, yaw), image_t, cov=cov)
    tr = dead_reckon(log, model())
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    Cw = R @ np.diag([a, b]) @ R.T
    np.testing.assert_allclose(tr.graph.odometry_cov[1:-1], PERIOD * np.diff(image_t)[1:-1, None, None] * Cw,
                               rtol=1e-9)
    np.testing.assert_allclose(tr.graph.odometry_cov, design_leg_cov(image_t, Cw), rtol=1e-9)
    w, v = np.linalg.eigh(tr.graph.odometry_cov[1])
    assert abs(abs(v[:, 1] @ [np.cos(yaw), np.sin(yaw)]) - 1) < 1e-9
    assert tr.stats["dvl_message_cov_used"] == len(dvl_t)


def test_unknown_message_covariance_falls_back_to_model():
    """ROS 'unknown' conventions (-1 diagonal, all zeros) use the SensorModel."""
    dvl_t = pings(-2.0, 10.0)
    cov = np.zeros((len(dvl_t), 3, 3))
    cov[::2] = -np.eye(3)
    image_t = np.array([0.0, 2.0, 4.0])
    log = make_log(dvl_t, (0.2, 0.0), lambda t: np.zeros_like(t), image_t, cov=cov)
    tr = dead_reckon(log, model())
    np.testing.assert_allclose(tr.graph.odometry_cov, design_leg_cov(image_t, SIGMA_V ** 2 / PERIOD * np.eye(2)),
                               rtol=1e-9)
    assert tr.stats["dvl_message_cov_used"] == 0


# ---------------------------------------------------------------- gaps

def window_weights(s, T0, T1):
    """Trapezoid weights of pings s (sorted) over [T0, T1] (T0, T1 on pings)."""
    s = s[(s >= T0 - 1e-12) & (s <= T1 + 1e-12)]
    h = np.diff(s)
    w = np.zeros(len(s))
    w[:-1] += h / 2
    w[1:] += h / 2
    return w


def test_gap_inside_interpolates_and_inflates_by_bridge_variance():
    """Pings invalid (lost lock) for 5 s < t < 12 s. Constant velocity: positions
    exact. Sum of leg covariances = exact covariance of the whole path:
    per-ping variance * sum of squared trapezoid weights over the valid pings
    (the two pings bounding the gap get weight (Delta + G)/2), plus the bridge
    q G^3 / 12 per axis for the gap of length G."""
    dvl_t = pings(0.0, 30.0)
    valid = ~((dvl_t > 5.0 + 1e-9) & (dvl_t < 12.0 - 1e-9))
    image_t = np.arange(0, 31) * 1.0
    walk = 0.02
    log = make_log(dvl_t, (0.25, 0.05), lambda t: np.full_like(t, 1.0), image_t, valid=valid)
    tr = dead_reckon(log, model(dvl_period=PERIOD), max_gap_s=3.0, gap_velocity_walk=walk)
    R = np.array([[np.cos(1.0), -np.sin(1.0)], [np.sin(1.0), np.cos(1.0)]])
    np.testing.assert_allclose(tr.graph.states[:, :2], image_t[:, None] * (R @ [0.25, 0.05]), atol=1e-12)
    G = 7.0
    w = window_weights(dvl_t[valid], 0.0, 30.0)
    expected_total = SIGMA_V ** 2 * np.sum(w ** 2) + walk ** 2 * G ** 3 / 12
    total = tr.graph.odometry_cov.sum(axis=0)
    np.testing.assert_allclose(total, expected_total * np.eye(2), rtol=1e-9, atol=1e-15)
    # Legs away from the gap are untouched; legs in it are inflated.
    np.testing.assert_allclose(tr.graph.odometry_cov[20], SIGMA_V ** 2 * PERIOD * np.eye(2), rtol=1e-9)
    assert tr.graph.odometry_cov[8, 0, 0] > 10 * tr.graph.odometry_cov[20, 0, 0]
    assert tr.stats["dvl_gaps"] == 1 and tr.stats["dvl_gaps_long"] == 1
    assert tr.stats["dvl_invalid"] == int((~valid).sum())
    assert tr.stats["dvl_gap_time_s"] == pytest.approx(G)
    assert any("no valid velocity for 7.00 s (t = 5.000 to 12.000 s)" in m for m in tr.warnings)


def test_short_gap_not_warned_and_single_dropped_ping_only_reweights():
    dvl_t = pings(-1.0, 12.0)
    valid = np.ones(len(dvl_t), bool)
    valid[[10, 30]] = False                        # one lost ping: an interval of 2 periods (a gap)
    valid[40:47] = False                           # 8 periods = 1.6 s < max_gap_s
    log = make_log(dvl_t, (0.25, 0.0), lambda t: np.zeros_like(t), np.arange(0, 12) * 1.0, valid=valid)
    tr = dead_reckon(log, model(dvl_period=PERIOD), max_gap_s=2.0)
    assert tr.stats["dvl_gaps"] == 3 and tr.stats["dvl_gaps_long"] == 0
    assert not any("no valid velocity" in m for m in tr.warnings)
    np.testing.assert_allclose(tr.graph.states[:, 0], np.arange(12) * 0.25, atol=1e-12)


def test_turn_during_gap_follows_compass():
    """Lost lock for 10 s during a constant-rate turn: the held/interpolated body
    velocity is rotated by the measured heading at points every DVL period, so the
    arc is followed to the trapezoid bound (zeroing or world-frame interpolation
    would be off by metres)."""
    V, psi0, omega = 0.5, 0.0, 0.15
    dvl_t = pings(0.0, 30.0)
    valid = ~((dvl_t > 10.0) & (dvl_t < 20.0))
    image_t = np.arange(0, 31) * 1.0
    log = make_log(dvl_t, (V, 0.0), lambda t: psi0 + omega * t, image_t, valid=valid,
                   heading_t=np.arange(-5, 400) * 0.1)
    tr = dead_reckon(log, model())
    err = np.linalg.norm(tr.graph.states[:, :2] - arc(image_t, V, psi0, omega), axis=1)
    assert err.max() <= 30.0 * PERIOD ** 2 * V * omega ** 2 / 12 + 1e-12


def test_hold_before_first_valid_ping_random_walk_variance():
    """Nodes start 1.5 s before the first valid ping: velocity held, inflation
    q G0^3 / 3 (random walk from the first ping) on top of the ping noise."""
    dvl_t = pings(0.0, 10.0)
    image_t = np.array([-1.5, -0.5, 1.0, 3.0])
    walk = 0.05
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), image_t,
                   heading_t=np.arange(-30, 120) * 0.1)
    tr = dead_reckon(log, model(dvl_period=PERIOD), gap_velocity_walk=walk)
    np.testing.assert_allclose(tr.graph.states[:, 0], 0.3 * (image_t + 1.5), atol=1e-12)
    # Ping 0 carries the held stretch: weight 1.5 + Delta/2; then pings to t=3.
    w = window_weights(dvl_t, 0.0, 3.0)
    w[0] += 1.5
    expected = SIGMA_V ** 2 * np.sum(w ** 2) + walk ** 2 * 1.5 ** 3 / 3
    np.testing.assert_allclose(tr.graph.odometry_cov.sum(axis=0), expected * np.eye(2), rtol=1e-9)


# ---------------------------------------------------------------- stamps, missing data, nodes

def test_backwards_and_duplicate_stamps_sorted_dropped_counted():
    dvl_t = pings(-1.0, 10.0)
    yaw = lambda t: 0.1 * t
    image_t = np.arange(0, 10) * 1.0
    clean = dead_reckon(make_log(dvl_t, (0.3, 0.0), yaw, image_t), model())

    perm = np.arange(len(dvl_t))
    perm[[5, 6]] = perm[[6, 5]]                    # one swap: 1 backwards step
    d_t = np.concatenate([dvl_t[perm], dvl_t[[20, 21]]])      # 2 duplicates appended (backwards once more)
    h_t = np.arange(-10, 110) * 0.1
    h_t = np.concatenate([h_t[:50], h_t[49:50], h_t[50:]])    # 1 duplicate, in order
    i_t = np.concatenate([image_t[:3], image_t[2:3], image_t[4:2:-1], image_t[5:]])  # dup 2.0; 4,3 backwards
    log = make_log(d_t, (0.3, 0.0), yaw, i_t, heading_t=h_t)
    # Corrupt the duplicates' payload: the first occurrence must win.
    log.dvl.velocity[-2:] = [9.0, 9.0, 0.0]
    tr = dead_reckon(log, model())
    np.testing.assert_allclose(tr.graph.states, clean.graph.states, atol=1e-12)
    np.testing.assert_allclose(tr.graph.odometry_cov, clean.graph.odometry_cov, rtol=1e-12)
    assert tr.stats["duplicate_stamps_dvl"] == 2
    assert tr.stats["duplicate_stamps_heading"] == 1
    assert tr.stats["duplicate_stamps_images"] == 1
    assert tr.stats["backwards_time_dvl"] == 2
    assert tr.stats["backwards_time_images"] == 1      # 0,1,2,2,4,3,5..: only 4 -> 3 goes back
    assert tr.stats["duplicate_stamps"] == 4
    assert tr.stats["dropped_images"] == 1
    # image_index points into the original image stream.
    np.testing.assert_allclose(i_t[tr.image_index], image_t)
    assert sum("backwards" in m for m in tr.warnings) == 2


def test_duplicate_dvl_stamp_prefers_valid_sample():
    dvl_t = pings(-1.0, 5.0)
    d_t = np.concatenate([dvl_t[:10], dvl_t[9:10], dvl_t[10:]])
    valid = np.ones(len(d_t), bool)
    valid[9] = False                               # the first copy is invalid, the second valid
    v = np.tile([0.3, 0.0], (len(d_t), 1))
    v[9] = np.nan
    log = make_log(d_t, v, lambda t: np.zeros_like(t), [0.0, 1.0, 2.0, 3.0], valid=valid)
    tr = dead_reckon(log, model())
    assert tr.stats["dvl_gaps"] == 0
    np.testing.assert_allclose(tr.graph.states[:, 0], [0, 0.3, 0.6, 0.9], atol=1e-12)


def test_nodes_without_heading_dropped_or_nearest_within_tolerance():
    dvl_t = pings(-5.0, 20.0)
    image_t = np.array([-3.0, -0.5, 1.0, 5.0, 10.0, 10.8, 14.0])
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.full_like(t, 0.4), image_t,
                   heading_t=np.arange(0, 101) * 0.1)      # heading 0..10 s
    tr = dead_reckon(log, model(), heading_tolerance_s=1.0)
    np.testing.assert_allclose(tr.t, [-0.5, 1.0, 5.0, 10.0, 10.8])
    np.testing.assert_array_equal(tr.image_index, [1, 2, 3, 4, 5])
    assert tr.stats["dropped_images"] == 2
    assert any("2 image(s) outside the heading coverage" in m for m in tr.warnings)
    np.testing.assert_allclose(tr.graph.states[:, 2], 0.4)


def test_too_few_nodes_and_no_valid_dvl_are_missing_data():
    dvl_t = pings(0.0, 10.0)
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), [2.0])
    with pytest.raises(MissingDataError, match="only 1 node") as e:
        dead_reckon(log, model())
    assert e.value.exit_code == 4 and "'/cam'" in str(e.value)
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), [1.0, 2.0], valid=np.zeros(len(dvl_t), bool))
    with pytest.raises(MissingDataError, match="no valid velocity"):
        dead_reckon(log, model())
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.full_like(t, np.nan), [1.0, 2.0])
    with pytest.raises(MissingDataError, match="heading"):
        dead_reckon(log, model())


def test_undecodable_images_stay_nodes():
    dvl_t = pings(-1.0, 6.0)
    ok = np.array([True, False, True, True, False])
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), np.arange(5) * 1.0, image_ok=ok)
    tr = dead_reckon(log, model())
    assert tr.graph.n_nodes == 5 and tr.stats["undecodable_nodes"] == 2
    np.testing.assert_array_equal(tr.image_ok, ok)


def test_altitude_from_range_topic_else_dvl_nan_when_far():
    dvl_t = pings(-1.0, 20.0)
    dvl_alt = 2.0 + 0.01 * dvl_t
    dvl_alt[dvl_t > 15] = np.nan
    image_t = np.array([0.0, 5.05, 10.0, 18.0])
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), image_t, dvl_alt=dvl_alt)
    tr = dead_reckon(log, model(), max_gap_s=2.0)
    np.testing.assert_allclose(tr.altitude[:3], 2.0 + 0.01 * image_t[:3], rtol=1e-12)
    assert np.isnan(tr.altitude[3])                  # last DVL altitude at 15 s, 3 s away
    rng_t = np.arange(0, 20, 0.5)
    log.altitude = AltitudeSeries(t=rng_t, altitude=1.0 + 0.1 * rng_t)
    tr = dead_reckon(log, model())
    np.testing.assert_allclose(tr.altitude, 1.0 + 0.1 * image_t, rtol=1e-12)


def test_compass_sigma_from_heading_series_when_given():
    dvl_t = pings(-1.0, 6.0)
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), np.arange(5) * 1.0)
    sig = np.full(len(log.heading.t), 0.03)
    sig[log.heading.t > 2.5] = np.nan               # unknown: model's sigma_h
    log.heading.sigma = sig
    tr = dead_reckon(log, model())
    np.testing.assert_allclose(tr.graph.compass_sigma, [0.03, 0.03, 0.03, model().sigma_h, model().sigma_h])


# ---------------------------------------------------------------- Monte Carlo

def mission_path():
    """Two 40 s lines joined by a 10 s U-turn: body velocity (0.5, 0.02) m/s."""
    def yaw(t):
        return np.pi * np.clip((t - 40.0) / 10.0, 0.0, 1.0)
    return yaw


@pytest.mark.e2e
@pytest.mark.parametrize("msg_cov", [False, True])
def test_monte_carlo_endpoint_error_matches_odometry_covariance(msg_cov):
    """400 seeded runs of white DVL noise (1.2 cm/s per axis per ping, 5 Hz, or an
    anisotropic message covariance) along a path with a U-turn, exact heading.
    Empirical covariance of the endpoint error vs the sum of leg covariances (the
    exact linear prediction): within 15 % (sampling std of a variance over 400
    runs is about 7 %). Also every node's error, whitened by the running sum of
    leg covariances, is chi-square with 2 dof (mean 2). Single legs are not
    checked alone: a ping straddling a node is shared by two legs, and the
    attributed leg covariance (right for sums of legs) exceeds the marginal of one
    leg by about Delta / (2 dt) (10 % here)."""
    yaw = mission_path()
    dvl_t = pings(-0.6, 90.6)
    image_t = np.arange(0, 90) * 1.0 + 0.03
    v_true = np.tile([0.5, 0.02], (len(dvl_t), 1))
    body_cov = np.array([[4e-4, 1e-4], [1e-4, 1e-4]]) if msg_cov else SIGMA_V ** 2 * np.eye(2)
    cov3 = np.eye(3) * 1e-4
    cov3[:2, :2] = body_cov
    base = make_log(dvl_t, v_true, yaw, image_t, cov=cov3 if msg_cov else None,
                    heading_t=np.arange(-20, 950) * 0.1)
    m = model(dvl_period=PERIOD)
    truth = dead_reckon(base, m)
    L = np.linalg.cholesky(body_cov)
    rng = np.random.default_rng(20261212)
    ends, nodes = [], []
    for _ in range(400):
        base.dvl.velocity[:, :2] = v_true + rng.standard_normal((len(dvl_t), 2)) @ L.T
        tr = dead_reckon(base, m)
        e = tr.graph.states[:, :2] - truth.graph.states[:, :2]
        ends.append(e[-1])
        nodes.append(e[1:])
    ends = np.array(ends)
    emp = np.cov(ends.T)
    pred = truth.graph.odometry_cov.sum(axis=0)
    assert np.linalg.norm(emp - pred) / np.linalg.norm(pred) < 0.15
    np.testing.assert_allclose(np.diag(emp), np.diag(pred), rtol=0.15)
    nodes = np.array(nodes)                              # (runs, n - 1, 2)
    Li = np.linalg.inv(np.linalg.cholesky(np.cumsum(truth.graph.odometry_cov, axis=0)))
    z = np.einsum("lab,rlb->rla", Li, nodes)
    assert abs(np.mean(np.sum(z ** 2, axis=-1)) / 2 - 1) < 0.1


def test_nodes_beyond_dvl_coverage_dropped_and_heading_gap_warned():
    dvl_t = pings(0.0, 10.0)
    image_t = np.array([-3.0, -1.0, 1.0, 5.0, 9.0, 11.5, 14.0])
    h_t = np.concatenate([np.arange(-40, 30) * 0.1, np.arange(60, 160) * 0.1])   # no heading 2.9..6.0 s
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), image_t, heading_t=h_t)
    tr = dead_reckon(log, model(), max_gap_s=2.0)
    np.testing.assert_allclose(tr.t, [-1.0, 1.0, 5.0, 9.0, 11.5])      # within 2 s of the pings
    np.testing.assert_allclose(tr.graph.states[:, 0], 0.3 * (tr.t + 1.0), atol=1e-12)  # held outside
    assert any("2 image(s) more than 2 s outside the valid DVL coverage [0.000, 10.000] s" in m
               for m in tr.warnings)
    assert tr.stats["heading_gaps_long"] == 1
    assert any("no heading for 3.10 s (t = 2.900 to 6.000 s)" in m for m in tr.warnings)


def test_many_long_gaps_listed_then_summarised():
    dvl_t = pings(0.0, 100.0)
    valid = (np.floor(dvl_t / 4.0) % 2) == 0                 # 4 s on, 4 s off
    log = make_log(dvl_t, (0.3, 0.0), lambda t: np.zeros_like(t), np.arange(0, 100) * 1.0, valid=valid)
    tr = dead_reckon(log, model(), max_gap_s=3.0)
    gap_msgs = [m for m in tr.warnings if "no valid velocity" in m]
    assert tr.stats["dvl_gaps_long"] == 12 and len(gap_msgs) == 10
    assert "... and 2 more DVL gaps" in tr.warnings
    np.testing.assert_allclose(tr.graph.states[:, 0], 0.3 * np.arange(100), atol=1e-9)


def test_a_stamp_decades_away_does_not_size_the_grid() -> None:
    """A DVL ping, a heading sample and an image 30 years after the rest (a corrupted clock):
    the integration grid stays a few points per message (the old grid of one point per DVL
    period would need 5e9 points), and the straight track before the jump is unchanged."""
    import resource
    import time

    far = 30 * 365.25 * 86400.0
    dvl_t = np.concatenate([pings(0.0, 20.0), [far]])
    image_t = np.array([2.0, 6.0, 10.0, 14.0, far])
    heading_t = np.concatenate([np.arange(-1.0, 21.0, 0.1), [far]])
    log = make_log(dvl_t, [0.2, 0.0], lambda t: np.zeros_like(t), image_t, heading_t=heading_t)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.process_time()
    traj = dead_reckon(log, model(), max_gap_s=1e12)
    assert time.process_time() - t0 < 5.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 200_000     # KiB
    # 0.2 m/s east between the first four images, 4 s apart: 0.8 m steps
    np.testing.assert_allclose(np.diff(traj.graph.positions[:4, 0]), 0.8, rtol=1e-9)
    assert np.all(np.isfinite(traj.graph.positions))
