"""The mosaic stage inside a run: the log's images read a second time and placed at the node
poses give the simulated seabed (the simulator's own raster, sampled at the mosaic's pixels),
and every measured link is scored."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from replay.analysis import AnalysisConfig, run_analysis
from replay.cli import main
from replay.logs.logfile import open_log
from replay.sim.mission import MissionConfig, make_seabed, plan_mission

from mosaic_helpers import direct_render

pytestmark = pytest.mark.e2e

ARGS = ["--nodes", "60", "--line-length", "4", "--h", "0.5", "--image-size", "320x240", "--seed", "6"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("mos") / "m.mcap"
    assert main(["simulate", str(path), *ARGS, "--quiet"]) == 0
    config = AnalysisConfig(log=path)
    with open_log(path) as log:
        analysis = run_analysis(log, config)
    yield path, analysis
    analysis.mosaic.close()


def test_mosaic_of_the_run_is_the_seabed(run) -> None:
    """With the true poses given to the stage, the mosaic is the simulated seabed: this checks
    the second read (image order, node mapping, depth, FOV) apart from the estimate's error
    (dead reckoning drifts several cm after 90 s at 1.2 cm/s, more than a mosaic pixel)."""
    from dataclasses import replace

    from replay.analysis import stages as S
    from replay.analysis.observers import Observer

    path, a = run
    cfg = MissionConfig(nodes=60, line_length=4, h=0.5, image_size=(320, 240), seed=6)
    plan = plan_mission(cfg)
    truth = np.asarray(plan.img_pose)[a.trajectory.image_index]
    slam = replace(a.slam, solution=replace(a.slam.solution, states=truth))
    with open_log(path) as log:
        m = S.build_mosaic(log, a.config, a.log, a.trajectory, slam, a.texture, a.camera, Observer())
    with m.mosaic:
        assert m.mosaic.n_drawn == a.trajectory.graph.n_nodes and m.mosaic.n_empty == 0
        pic = m.mosaic.picture()
        ref = direct_render(make_seabed(plan), pic, cfg.scene_depth)
        seen = pic.alpha == 255
        corr = np.corrcoef(pic.gray[seen].astype(float), ref[seen])[0, 1]
        assert corr > 0.9, corr
        # the same picture moved by 4 pixels (6 cm) no longer lines up with the seabed
        s4 = seen[:, 4:]
        assert np.corrcoef(pic.gray[:, 4:][s4].astype(float), ref[:, :-4][s4])[0, 1] < corr - 0.3
        # and with every true link scored, the images agree where the poses are right
        assert np.nanmedian(m.mosaic.quality.ncc) > 0.9
    # Dead reckoning: placed where it drifted, the cross-track links disagree more.
    assert a.mosaic.pose_source == "SLAM"
    assert np.nanmedian(a.mosaic.mosaic.quality.ncc) < np.nanmedian(m.mosaic.quality.ncc)


def test_every_measured_link_is_scored(run) -> None:
    _, a = run
    q = a.mosaic.mosaic.quality
    links = a.bounds.graph.camera_links
    assert q is not None and len(q.ncc) == len(links) > 0
    np.testing.assert_array_equal(q.links, links)
    assert np.nanmedian(q.ncc) > 0.5


def test_no_mosaic_when_off(run) -> None:
    path, _ = run
    with open_log(path) as log:
        a = run_analysis(log, AnalysisConfig(log=Path(path), mosaic_resolution_m=None))
    assert a.mosaic is None
