"""A camera mounted rotated 90 deg (image +u = body port, +v = body forward), rendered by
replay.sim.seabed, its mount on /tf_static: the camera stage finds the yaw, and the vision
stage, given it, measures links whose body-frame offsets and relative headings match the
simulator's true poses. Without the mount (the default convention) the same images give
offsets 90 deg off, and the prior gate drops every link across tracklines."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb.geometry import world_to_body
from replay.analysis import AnalysisConfig
from replay.analysis import stages as S
from replay.analysis.results import LogData
from replay.logs.logfile import open_log
from replay.sim.mission import MissionConfig, plan_mission
from replay.sim.writers import write_mission
from replay.vision import FeatureExtractor, StreamingExtractor, fit_pair, measure_links

pytestmark = pytest.mark.e2e

MOUNT_DEG = 90.0


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    cfg = MissionConfig(nodes=80, d=0.3, h=0.8, line_length=5.0, image_size=(320, 240), seed=4,
                        camera_yaw_deg=MOUNT_DEG, camera_info=True, tf_static=True)
    path = tmp_path_factory.mktemp("mounted") / "mounted.mcap"
    write_mission(cfg, path)
    config = AnalysisConfig(log=path)
    with open_log(path) as log, StreamingExtractor(FeatureExtractor(), workers=2) as sink:
        info = log.info()
        survey = log.read(image_sink=lambda i, t, img: sink.submit(i, img))
        features = sink.results(len(survey.image_t))
    data = LogData(info, survey, tuple(features))
    traj = S.dead_reckoning(data, config)
    cam = S.camera(data, traj, config)
    feats = [features[i] for i in traj.image_index]
    truth = plan_mission(cfg).img_pose[traj.image_index]
    return cfg, traj, cam, feats, truth


def _truth(truth: np.ndarray, links: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True body-frame offsets (m, in node i's frame) and relative headings of node pairs."""
    i, j = links[:, 0], links[:, 1]
    off = np.array([world_to_body(truth[b, :2] - truth[a, :2], truth[a, 2]) for a, b in zip(i, j)])
    dth = np.angle(np.exp(1j * (truth[j, 2] - truth[i, 2])))
    return off.reshape(-1, 2), dth


def test_the_mount_comes_from_tf_static(mission):
    cfg, _, cam, _, _ = mission
    assert cam.mount_yaw_deg == pytest.approx(MOUNT_DEG, abs=1e-9)
    assert "/tf_static base_link -> camera_link -> camera_optical_frame" in cam.mount_yaw_source
    assert cam.fov_deg == pytest.approx(cfg.fov_deg, abs=1e-9) and cam.fov_source.startswith("CameraInfo")


def test_links_of_the_rotated_camera_match_the_true_poses(mission):
    _, traj, cam, feats, truth = mission
    res = measure_links(feats, traj.graph.states, cam.model, camera_yaw=cam.mount_yaw_rad)
    n = len(feats)
    assert res.n_links >= n
    off, dth = _truth(truth, res.links)
    err = np.linalg.norm(res.offset_m - off, axis=1)
    assert np.percentile(err, 95) < 0.01 * cam.c_thresh_m and err.max() < 0.03 * cam.c_thresh_m
    assert np.degrees(np.max(np.abs(np.angle(np.exp(1j * (res.rel_heading - dth)))))) < 1.0
    # The image width (the FOV) lies across track, so neighbouring tracklines h = 0.8 m apart
    # share a 1.09 - 0.8 = 0.29 m strip of seabed and can link. With the default mount a
    # 320x240 image spans only 0.75 C_thresh = 0.82 m across track: a 2 cm strip, no link.
    along = np.abs(res.links[:, 1] - res.links[:, 0])
    assert np.count_nonzero(along * 0.3 > 2 * cam.c_thresh_m) >= 3


def test_the_wrong_mount_reads_offsets_in_the_wrong_axes(mission):
    """With psi = 0 assumed, every offset is read as R(-90 deg) of the truth: consecutive images
    0.3 m apart still pass the prior gate (2 margins + 0.1 C_thresh = 0.66 m, the error is
    0.42 m), but no link across tracklines survives (its error, 1.1 m, is beyond the gate)."""
    _, traj, cam, feats, truth = mission
    right = measure_links(feats, traj.graph.states, cam.model, camera_yaw=cam.mount_yaw_rad)
    wrong = measure_links(feats, traj.graph.states, cam.model, camera_yaw=0.0)
    cross = lambda r: int(np.count_nonzero(np.abs(r.links[:, 1] - r.links[:, 0]) * 0.3 > 2 * cam.c_thresh_m))
    assert cross(right) >= 3 and cross(wrong) == 0 and wrong.n_links < right.n_links
    off, _ = _truth(truth, wrong.links)
    rotated = np.column_stack([off[:, 1], -off[:, 0]])          # R(-90 deg) (x, y) = (y, -x)
    assert np.percentile(np.linalg.norm(wrong.offset_m - rotated, axis=1), 95) < 0.01 * cam.c_thresh_m
    # Unguided, the registration is the same either way; only the axes of the offset differ.
    i, j = (int(v) for v in right.links[np.argmax(right.inliers)])
    m_right = fit_pair(feats[i], feats[j], camera_yaw=math.radians(MOUNT_DEG))
    m_wrong = fit_pair(feats[i], feats[j])
    off, _ = _truth(truth, np.array([[i, j]]))
    np.testing.assert_allclose(m_right.offset * cam.c_thresh_m, off[0], atol=0.01 * cam.c_thresh_m)
    np.testing.assert_allclose(m_wrong.offset * cam.c_thresh_m, [off[0, 1], -off[0, 0]],
                               atol=0.01 * cam.c_thresh_m)
    assert m_right.rel_heading == pytest.approx(m_wrong.rel_heading, abs=1e-12)
    assert m_right.gamma == pytest.approx(m_wrong.gamma, abs=1e-12)
