"""The SLAM stage on a log written as real drivers write one (15 % invalid DVL pings with
garbage velocities, `simulate --dvl-invalid`; one featureless patch; the world-frame camera
model), with 2 % of its measured links replaced by false registrations (random relative
poses). Before the robust solve this exited 4 with "cannot solve the flown pose graph: the
pose graph's information is not positive definite" (the false links dragged linked nodes onto
each other); now every false link is flagged and the estimate is as good as without them."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from replay.analysis import stages as S
from replay.analysis.config import AnalysisConfig
from replay.analysis.observers import Observer
from replay.logs.logfile import open_log
from replay.navigation.ground_truth import truth_at_nodes
from replay.sim.mission import MissionConfig
from replay.sim.writers import write_mission

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    path = tmp_path_factory.mktemp("robust") / "invalid.mcap"
    write_mission(MissionConfig(nodes=200, dvl_invalid_fraction=0.15, featureless=((1.0, 0.0, 4.0, 2.0),),
                                seed=1), path)
    config = AnalysisConfig(log=path, mosaic_resolution_m=None, camera_frame="world")
    with open_log(path) as log:
        data = S.read_log(log, config, Observer())
    trajectory = S.dead_reckoning(data, config)
    cam = S.camera(data, trajectory, config)
    texture = S.node_texture(data, trajectory, config)
    links = S.match_images(texture, trajectory, cam, config, Observer())
    bounds = S.bound_flown(trajectory, links, cam, data.survey.image_shape)
    return data, trajectory, cam, links, bounds


@pytest.mark.parametrize("seed", [3, 2])
def test_false_registrations_are_flagged_and_the_solve_does_not_fail(flown, seed: int) -> None:
    data, trajectory, cam, links, bounds = flown
    assert trajectory.stats["dvl_invalid"] == round(0.15 * trajectory.stats["dvl_samples"])
    rng = np.random.default_rng(seed)
    k = len(links.links)
    false = rng.choice(k, int(round(0.02 * k)), replace=False)
    bearing, heading = links.bearing_body.copy(), links.rel_heading.copy()
    bearing[false] = rng.uniform(-np.pi, np.pi, len(false))
    heading[false] = rng.uniform(-np.pi, np.pi, len(false))
    corrupted = dataclasses.replace(links, bearing_body=bearing, rel_heading=heading)
    slam = S.estimate_slam(trajectory, corrupted, bounds, cam)
    sol = slam.solution
    assert sol.success
    assert set(false.tolist()) <= set(sol.outliers.tolist())          # every link of bounds.graph is kept
    clean = S.estimate_slam(trajectory, links, bounds, cam).solution
    extra = np.setdiff1d(sol.outliers, np.union1d(false, clean.outliers))
    assert len(extra) <= 3
    # Errors against the simulator's truth (gauge at node 0): below dead reckoning's, and as
    # small as without the false links.
    truth = truth_at_nodes(data.survey.ground_truth, trajectory.t)[:, :2]
    rms = lambda xy: float(np.sqrt(np.mean(np.sum(((xy - xy[0]) - (truth - truth[0])) ** 2, axis=1))))
    assert rms(slam.states[:, :2]) < rms(trajectory.graph.positions)
    # The estimate is that of the log without those links (its own bound and solve).
    keep = np.setdiff1d(np.arange(k), false)
    fewer = dataclasses.replace(links, **{f.name: getattr(links, f.name)[keep] for f in dataclasses.fields(links)
                                          if isinstance(getattr(links, f.name), np.ndarray)
                                          and len(getattr(links, f.name)) == k})
    without = S.estimate_slam(trajectory, fewer, S.bound_flown(trajectory, fewer, cam), cam)
    # Deviations against the flown bound's largest std per node: the two estimates differ by
    # the few good links flagged beside the false ones (at most 3 here), a fraction of a sigma.
    std = np.sqrt(np.max(np.diagonal(bounds.measured.cov[:, :2, :2], axis1=1, axis2=2), axis=1))
    assert np.max(np.abs(slam.states[:, :2] - without.states[:, :2]).max(axis=1) / std) < 1.0
