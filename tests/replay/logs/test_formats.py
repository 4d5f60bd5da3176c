"""End to end: a simulated mission written as ROS 2 MCAP, ROS 1 bag and ROS 2 bag, read back
and dead-reckoned: the same pose graph from every format, and dead reckoning against the
ground-truth topic within what the sensor noise predicts.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from crlb import SensorModel
from replay.logs.logfile import read_survey
from replay.navigation import dead_reckon
from replay.sim import mission as simulate
from replay.sim.writers import write_mission

pytestmark = pytest.mark.e2e

CFG = simulate.MissionConfig(nodes=120, image_size=(64, 48), seed=5)
FORMATS = {"mcap": "mission.mcap", "ros1": "mission.bag", "ros2": "mission_ros2"}


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """{format: (SurveyLog, FlownTrajectory)} of one mission written in every format."""
    root = tmp_path_factory.mktemp("formats")
    out = {}
    for fmt, name in FORMATS.items():
        path = root / name
        write_mission(CFG, path, fmt)
        log = read_survey(path)
        assert log.format == fmt
        out[fmt] = (log, dead_reckon(log, SensorModel()))
    return out


def test_same_pose_graph_from_every_format(flown):
    ref_log, ref = flown["mcap"]
    assert ref.graph.n_nodes == CFG.nodes and ref.warnings == []
    assert ref.stats["dvl_gaps"] == 0 and ref.stats["dvl_message_cov_used"] == ref.stats["dvl_samples"]
    for fmt in ("ros1", "ros2"):
        log, tr = flown[fmt]
        assert tr.graph.n_nodes == ref.graph.n_nodes
        np.testing.assert_allclose(tr.t, ref.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(tr.image_index, ref.image_index)
        np.testing.assert_allclose(tr.graph.states, ref.graph.states, rtol=0, atol=1e-9)
        np.testing.assert_allclose(tr.graph.odometry_cov, ref.graph.odometry_cov, rtol=1e-9, atol=0)
        np.testing.assert_array_equal(tr.graph.odometry_edges, ref.graph.odometry_edges)
        np.testing.assert_allclose(tr.graph.compass_sigma, ref.graph.compass_sigma)
        np.testing.assert_allclose(tr.altitude, ref.altitude, rtol=1e-6)
        assert tr.stats == ref.stats
    # Node stamps are the image stamps; altitude from the DVL (1.5 m, 5 mm noise).
    np.testing.assert_allclose(ref.t, ref_log.image_t, atol=1e-9)
    assert np.all(np.abs(ref.altitude - CFG.scene_depth) < 5 * CFG.altitude_sigma)


def test_dead_reckoning_within_predicted_error_of_ground_truth(flown):
    """Error of dead reckoning against the ground-truth topic, node by node.

    The error splits into three parts, each predicted independently:
    * e0, deterministic: dead reckoning of the noise-free DVL and heading of the same
      mission (`plan_mission` gives both). The simulator's ground track turns with sharp
      corners (its velocity steps), and linear interpolation between pings misses
      (v1 - v2) * ((t_c - s_k) - Delta / 2) per corner at t_c: at most |v1 - v2| Delta / 2.
    * DVL noise: the odometry covariance summed up to each node (the pings' message
      covariance, which the simulator fills with its true sigma_v^2).
    * Heading noise (1 deg white at 10 Hz, not in the odometry covariance by design): its
      covariance at every node by Monte Carlo, noise-free DVL and fresh heading noise.
    Along-path and cross-path components of e - e0 must lie within 4 sigma of the
    combined prediction at every node, and their normalised RMS must be of order one
    (the prediction is not vacuously large).
    """
    log, tr = flown["mcap"]
    gt = log.ground_truth
    assert gt is not None and len(gt.t) == CFG.nodes
    np.testing.assert_allclose(gt.t, tr.t, atol=1e-9)
    truth = gt.xy - gt.xy[0]
    e = tr.graph.states[:, :2] - truth

    plan = simulate.plan_mission(CFG)
    clean = copy.deepcopy(log)
    assert len(clean.dvl.t) == len(plan.dvl_true) and len(clean.heading.t) == len(plan.imu_yaw_true)
    clean.dvl.velocity[:] = plan.dvl_true
    clean.heading.yaw[:] = plan.imu_yaw_true
    e0 = dead_reckon(clean, SensorModel()).graph.states[:, :2] - truth
    # Corner bound: 90-degree corners of the ground track passed (plus the one in progress),
    # |v1 - v2| = speed * sqrt(2) each.
    path_s = CFG.speed * (tr.t - tr.t[0])
    corners = np.floor(path_s / (CFG.line_length + CFG.h)) * 2 + (np.mod(path_s, CFG.line_length + CFG.h)
                                                                   > CFG.line_length)
    period = 1.0 / CFG.dvl_rate
    bound = (corners + 1) * CFG.speed * np.sqrt(2) * period / 2
    assert np.all(np.linalg.norm(e0, axis=1) <= bound + 1e-6)
    assert np.linalg.norm(e0[: int(CFG.line_length / CFG.d) - 1], axis=1).max() < 1e-5  # straight line

    rng = np.random.default_rng(7)
    noisy = copy.deepcopy(clean)
    sig_h = np.radians(CFG.sigma_h_deg)
    runs = []
    for _ in range(48):
        noisy.heading.yaw[:] = plan.imu_yaw_true + rng.normal(0.0, sig_h, len(plan.imu_yaw_true))
        runs.append(dead_reckon(noisy, SensorModel()).graph.states[:, :2] - truth - e0)
    runs = np.array(runs)
    cov_h = np.einsum("rna,rnb->nab", runs, runs) / len(runs)
    cov_dvl = np.concatenate([np.zeros((1, 2, 2)), np.cumsum(tr.graph.odometry_cov, axis=0)])
    cov = cov_dvl + cov_h
    # The heading part is a minor term here: under (v sigma_h)^2 * Delta * t  (per-ping yaw errors
    # independent with variance <= sigma_h^2), about a tenth of the DVL part.
    assert np.all(cov_h[1:, 0, 0] + cov_h[1:, 1, 1] <= 2 * (CFG.speed * sig_h) ** 2 * period
                  * (tr.t[1:] - tr.t[0]) * 1.5)

    # Along-path direction from the truth (central differences).
    along = np.gradient(truth, axis=0)
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    cross = np.column_stack([-along[:, 1], along[:, 0]])
    r = e - e0
    z = []
    for d in (along, cross):
        sd = np.sqrt(np.einsum("na,nab,nb->n", d, cov, d))[1:]
        z.append(np.einsum("na,na->n", d, r)[1:] / sd)
    z = np.array(z)
    assert np.all(np.abs(z) < 4.0), np.abs(z).max()
    rms = np.sqrt(np.mean(z ** 2, axis=1))
    assert np.all((rms > 0.25) & (rms < 2.5)), rms
