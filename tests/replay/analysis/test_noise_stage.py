"""The noise stage and the bounds that use it, on a dead-reckoned mission whose measurements are
drawn here from a known model (tests/support/model_noise.py): no images, the links given as the
vision stage would give them.

- `--noise calibrated` recovers the true noise (registrations 2x too optimistic, the compass
  better than its sigma), its flown bound is crlb.evaluate of the graph with that noise, and the
  paper-law bound beside it is today's bound (the paper's law on the measured links).
- `--noise paper` is today's analysis: the paper-law bound, the estimate solved as before.
- Too few links: the paper's law, with a warning saying why.
- The defaults: the body-frame camera model and the calibrated noise.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crlb import SensorModel, boustrophedon, evaluate, overlap_ratio, planned_graph
from crlb.geometry import world_to_body
from crlb.graph import PoseGraph
from crlb.sensors import gamma_from_overlap
from replay.analysis import AnalysisConfig
from replay.analysis.results import Camera
from replay.analysis.stages import bound_flown, calibrate_noise, estimate_slam
from replay.navigation import FlownTrajectory
from replay.vision.matching import MeasuredLinks

from model_noise import draw

MODEL = SensorModel(camera_frame="body")
LOG = Path("x.mcap")
TRUE_REG = 2.0        # true camera sigmas over the registrations' claims
TRUE_COMPASS = 0.7


def mission(n: int = 240, keep_links: int | None = None):
    """(trajectory, links, camera) of a drawn mission: registration sigmas lognormal about the
    paper's law, the truth TRUE_REG times them; compass TRUE_COMPASS times its sigma."""
    truth = boustrophedon(0.3, 0.5, n, line_length=6.0)
    g = planned_graph(truth, MODEL)
    rng = np.random.default_rng(8)
    links = g.camera_links if keep_links is None else g.camera_links[:keep_links]
    r = np.linalg.norm(truth[links[:, 1], :2] - truth[links[:, 0], :2], axis=1)
    reg = MODEL.camera_sigma(r)[:, None] * np.exp(rng.normal(0.0, 0.4, (len(links), 2)))
    reg = np.maximum(reg, 2 * MODEL.sigma_floor)
    true = PoseGraph(truth, g.odometry_edges, g.odometry_cov, g.compass_sigma * TRUE_COMPASS, links, reg * TRUE_REG)
    d = draw(truth, true, MODEL.anchor_information, rng, "body")
    dr = PoseGraph(d.start, g.odometry_edges, g.odometry_cov, g.compass_sigma)
    t = np.arange(n) * 1.5
    traj = FlownTrajectory(dr, t, np.arange(n), np.full(n, MODEL.scene_depth))
    gamma = r / MODEL.c_thresh
    overlap = overlap_ratio(gamma)
    offset = np.array([world_to_body(truth[j, :2] - truth[i, :2], truth[i, 2]) for i, j in links])
    k = len(links)
    measured = MeasuredLinks(links=links, inliers=np.full(k, 80), matches=np.full(k, 90), overlap=overlap,
                             gamma=gamma, rel_heading=d.camera[:, 1], bearing_body=d.camera[:, 0], offset_m=offset,
                             scale=np.ones(k), sigma=MODEL.camera_sigma_from_gamma(gamma_from_overlap(overlap)),
                             rotation_sigma=reg[:, 1], candidates=links, candidate_inliers=np.full(k, 80),
                             margin_m=0.1, radius_m=1.2, registration_sigma=reg)
    cam = Camera(MODEL, 40.0, MODEL.scene_depth, "test")
    return traj, measured, cam


def test_calibrated_noise_and_its_bounds() -> None:
    traj, links, cam = mission()
    noise = calibrate_noise(traj, links, cam, AnalysisConfig(log=LOG))
    assert noise.status == "calibrated" and noise.calibration is not None and not noise.warnings
    cal = noise.calibration
    assert cal.sigma_scale("bearing") == pytest.approx(TRUE_REG, rel=0.1)
    assert cal.sigma_scale("heading") == pytest.approx(TRUE_REG, rel=0.1)
    assert cal.sigma_scale("compass") == pytest.approx(TRUE_COMPASS, rel=0.1)
    assert cal.sigma_scale("odometry") == pytest.approx(1.0, rel=0.1)
    assert noise.registered.all()
    np.testing.assert_allclose(noise.link_sigma, links.registration_sigma * [cal.sigma_scale("bearing"),
                                                                             cal.sigma_scale("heading")])
    b = bound_flown(traj, links, noise.camera, noise=noise)
    g = traj.graph
    calibrated = PoseGraph(g.states, g.odometry_edges, g.odometry_cov * cal.factors["odometry"],
                           g.compass_sigma * cal.sigma_scale("compass"), links.links, noise.link_sigma)
    np.testing.assert_allclose(b.measured.std_m, evaluate(calibrated, noise.camera.model).std_m, rtol=1e-9)
    assert b.paper is not None          # today's bound beside it: the paper's law on the measured links
    np.testing.assert_allclose(b.paper.std_m, evaluate(g.with_camera_links(links.links, links.sigma), MODEL).std_m,
                               rtol=1e-9)
    # the calibrated model: sigma_h scaled, the camera law fitted to the links
    assert noise.camera.model.sigma_h == pytest.approx(MODEL.sigma_h * cal.sigma_scale("compass"))
    assert noise.law is not None and noise.camera.model.sigma_c0 == noise.law.sigma0
    slam = estimate_slam(traj, links, b, noise.camera, noise)
    assert slam.solution is cal.solution and len(slam.solution.outliers) <= 3 * slam.expected_false_alarms + 3


def test_paper_noise_is_today_s_analysis() -> None:
    traj, links, cam = mission()
    noise = calibrate_noise(traj, links, cam, AnalysisConfig(log=LOG, noise="paper"))
    assert noise.status == "paper" and noise.calibration is None and noise.camera is cam
    b = bound_flown(traj, links, noise.camera, noise=noise)
    g = traj.graph
    assert b.paper is None
    np.testing.assert_array_equal(b.measured.std_m,
                                  evaluate(g.with_camera_links(links.links, links.sigma), MODEL).std_m)
    np.testing.assert_array_equal(b.measured.std_m, bound_flown(traj, links, cam).measured.std_m)


def test_too_few_links_fall_back_to_the_paper_law_with_a_warning() -> None:
    traj, links, cam = mission(keep_links=12)
    noise = calibrate_noise(traj, links, cam, AnalysisConfig(log=LOG))
    assert noise.status == "fallback" and "only 12 measured links" in str(noise.reason)
    assert any("the paper's law is used" in w and "only 12" in w for w in noise.warnings)
    assert noise.camera is cam and not noise.registered.any()


def test_the_defaults_are_the_body_frame_and_the_calibrated_noise() -> None:
    from replay.cli import build_parsers
    from replay.commands.analyze import configs_from_args

    assert AnalysisConfig(log=LOG).camera_frame == "body" and AnalysisConfig(log=LOG).noise == "calibrated"
    _, parsers = build_parsers()
    args = parsers["analyze"].parse_args(["x.mcap"])
    config, _ = configs_from_args(args)
    assert (config.camera_frame, config.noise) == ("body", "calibrated")
    config, _ = configs_from_args(parsers["analyze"].parse_args(["x.mcap", "--noise", "paper", "--camera-frame",
                                                                 "world"]))
    assert (config.camera_frame, config.noise) == ("world", "paper")
    # the design tool keeps the paper's world frame (Table I) unless a report says otherwise
    from replay.commands.design import design_values

    values, sources, _ = design_values(parsers["design"].parse_args([]), None)
    assert values["camera_frame"] == "world" and sources["camera_frame"] == "default"


def test_a_failing_calibration_falls_back_to_the_paper_law(monkeypatch) -> None:
    import replay.analysis.noise as noise_stage

    def broken(*args, **kwargs):
        raise ValueError("the pose graph's information is not positive definite: some direction of the graph "
                         "is not observed")

    monkeypatch.setattr(noise_stage, "calibrate", broken)
    traj, links, cam = mission(n=60)
    noise = calibrate_noise(traj, links, cam, AnalysisConfig(log=LOG))
    assert noise.status == "fallback" and noise.camera is cam and noise.calibration is None
    assert "the calibration's SLAM solve failed (the pose graph's information is not positive definite" in \
        str(noise.reason)
    assert len(noise.warnings) == 1 and "the paper's law is used" in noise.warnings[0]
    # the bounds are then the paper's, and the estimate is solved as before
    b = bound_flown(traj, links, noise.camera, noise=noise)
    assert b.paper is None
    assert estimate_slam(traj, links, b, noise.camera, noise).solution.success
