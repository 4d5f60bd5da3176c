"""Vision stage on a simulated log: replay.sim writes an MCAP with JPEG images and a
featureless rectangle, replay.logs reads it (images streamed), replay.navigation dead-reckons
the nodes, and the vision stage measures links on the drifting dead-reckoned states.
Truths come from the simulator's plan (true image poses), not from the log."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb.sensors import SensorModel
from replay.logs.logfile import read_survey
from replay.navigation import dead_reckon
from replay.sim.mission import MissionConfig, plan_mission
from replay.sim.writers import write_mission
from replay.vision import (
    FeatureExtractor,
    StreamingExtractor,
    densities,
    featureless_nodes,
    featureless_regions,
    measure_links,
)

pytestmark = pytest.mark.e2e

RECT = (2.5, -0.5, 6.5, 2.1)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = MissionConfig(nodes=150, d=0.25, h=0.6, line_length=9.0, featureless=(RECT,), seed=3)
    path = tmp_path_factory.mktemp("vision") / "mission.mcap"
    write_mission(cfg, path)
    plan = plan_mission(cfg)
    with StreamingExtractor(FeatureExtractor(), workers=2) as sink:
        log = read_survey(str(path), image_sink=lambda i, t, img: sink.submit(i, img))
        feats_all = sink.results(len(log.image_t))
    model = SensorModel(fov=cfg.fov, scene_depth=cfg.scene_depth)
    traj = dead_reckon(log, model)
    idx = np.asarray(traj.image_index)
    return cfg, plan, model, traj, [feats_all[i] for i in idx], np.asarray(plan.img_pose)[idx]


def _inside_fraction(poses: np.ndarray, c: float) -> np.ndarray:
    u = ((np.arange(32) + 0.5) / 32 - 0.5) * c
    v = ((np.arange(24) + 0.5) / 24 - 0.5) * 0.75 * c
    bx, by = np.meshgrid(u, v)
    a, b, cc, d = RECT
    out = []
    for x, y, t in poses:
        wx, wy = x + math.cos(t) * bx - math.sin(t) * by, y + math.sin(t) * bx + math.cos(t) * by
        out.append(np.mean((wx >= a) & (wx <= cc) & (wy >= b) & (wy <= d)))
    return np.array(out)


def test_simulated_log_featureless_and_links(run) -> None:
    cfg, plan, model, traj, feats, truth_pose = run
    n = len(feats)
    assert n == len(truth_pose) >= 140 and all(f.ok for f in feats)
    frac = _inside_fraction(truth_pose, model.c_thresh)
    truth = frac >= 0.5
    mask, thr = featureless_nodes(densities(feats), valid=[f.ok for f in feats])
    tp = np.sum(mask & truth)
    assert truth.sum() >= 15
    assert tp / max(1, mask.sum()) >= 0.9 and tp / truth.sum() >= 0.9, (tp, mask.sum(), truth.sum(), thr)
    regions = featureless_regions(traj.graph.positions, mask, model.c_thresh)
    assert len(regions) == 1 and regions[0].size >= 0.9 * truth.sum()

    res = measure_links(feats, traj.graph.states, model)
    assert res.n_links >= n
    i, j = res.links[:, 0], res.links[:, 1]
    # Measured geometry against the simulator's true poses (the dead-reckoned ones drift).
    g_true = np.linalg.norm(truth_pose[j, :2] - truth_pose[i, :2], axis=1) / model.c_thresh
    assert np.all(g_true < 1.0)
    assert np.percentile(np.abs(res.gamma - g_true), 95) < 0.01
    dth = np.angle(np.exp(1j * (res.rel_heading - (truth_pose[j, 2] - truth_pose[i, 2]))))
    assert np.degrees(np.max(np.abs(dth))) < 1.0
    # The a-posteriori rotation error estimate is honest: errors within 4 of its sigmas.
    assert np.all(np.abs(dth) <= 4 * res.rotation_sigma + 1e-4)
    deep = frac >= 0.95
    assert not np.any(deep[i] & deep[j])
    assert np.all(res.sigma >= model.sigma_floor)


def test_pairs_skipped_before_matching_could_not_have_been_links(run) -> None:
    """measure_links skips a candidate whose keypoints in the predicted common area are fewer
    than a link's inliers (no overlap, or a featureless image). Matching every such pair in
    full anyway never gives a link, and the skipped pairs are a large share of the work."""
    from replay.vision import MatchParams, fit_pair, is_link, overlap_subsets
    from replay.vision.pairs import candidate_pairs

    cfg, plan, model, traj, feats, truth_pose = run
    params = MatchParams()
    states = traj.graph.states
    cand = candidate_pairs(states[:, :2], model.c_thresh * 1.25)
    skipped = 0
    for i, j in cand:
        sa, sb = overlap_subsets(feats[i], feats[j], states[i], states[j], model.c_thresh, 0.25 * model.c_thresh)
        if min(len(sa), len(sb)) < params.min_inliers:
            skipped += 1
            assert not is_link(fit_pair(feats[i], feats[j], params), params), (i, j)
    assert skipped >= 0.2 * len(cand)
