"""Per-link photometric agreement: high where poses are right, low where they are not, NaN
where it cannot be told; the chance level (null_sigma) agrees with Monte Carlo; strobe and
turbidity do not spoil it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from replay.mosaic.placement import image_to_world
from replay.mosaic.quality import FLAT, NO_IMAGE, OK, SMALL_OVERLAP, score_link, score_links
from replay.sim.seabed import Seabed, render_view

from mosaic_helpers import CANVAS, RES, placed, small_mission


@pytest.fixture(scope="module")
def mission():
    return small_mission()

@pytest.mark.e2e
def test_true_poses_agree(mission) -> None:
    """Right poses: the two images differ by noise, JPEG and resampling (about 1.5 grey levels
    rms at the mosaic resolution) against ~15 grey levels of local texture, so r ~ 0.99."""
    cfg, plan, images, links = mission
    q = score_links(placed(images, plan.img_pose, cfg), links, RES)
    assert len(links) > 100 and q.n_scored > 0.8 * len(links)
    assert q.median > 0.95
    assert not q.disagree.any()
    assert set(np.unique(q.reason)) <= {OK, SMALL_OVERLAP}
    # Unscored and uncertain links are the far apart ones (thin or no overlap).
    gap = np.linalg.norm(np.diff(plan.img_pose[links][:, :, :2], axis=1)[:, 0], axis=1)
    sure = (q.reason == OK) & ~q.uncertain
    assert gap[~sure].min() > np.median(gap[sure])


def relative_misplacement(poses: np.ndarray, true: np.ndarray, links: np.ndarray) -> np.ndarray:
    """(k,) metres: how far apart the two images put the same seabed point, at the midpoint
    of the two nodes (small-angle: the error of node i at p is e_i + dtheta_i x (p - x_i))."""
    err = poses - true
    i, j = links[:, 0], links[:, 1]
    p = 0.5 * (true[i, :2] + true[j, :2])

    def at(k: np.ndarray) -> np.ndarray:
        r = p - true[k, :2]
        return err[k, :2] + err[k, 2:3] * np.column_stack([-r[:, 1], r[:, 0]])
    return np.linalg.norm(at(i) - at(j), axis=1)


@pytest.mark.e2e
def test_perturbed_poses_disagree(mission) -> None:
    """Every pose 10 cm off in a random direction and 3 deg off in heading: the median sinks
    to chance. Links whose two images misplace the seabed relative to each other by more than
    5 cm (several texture correlation lengths) are flagged; pairs perturbed alike (under 2 cm
    apart, about one mosaic pixel) are not."""
    cfg, plan, images, links = mission
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * math.pi, cfg.nodes)
    poses = plan.img_pose + np.column_stack([0.1 * np.cos(ang), 0.1 * np.sin(ang),
                                             math.radians(3) * rng.choice([-1, 1], cfg.nodes)])
    good = score_links(placed(images, plan.img_pose, cfg), links, RES)
    bad = score_links(placed(images, poses, cfg), links, RES)
    assert bad.median < 0.3 < good.median
    off = relative_misplacement(poses, plan.img_pose, links)
    scored = np.isfinite(bad.ncc)
    far_off = scored & (off > 0.05)
    assert far_off.sum() > 0.5 * scored.sum()
    assert bad.disagree[far_off].mean() > 0.95
    alike = scored & (off < 0.02)
    assert alike.sum() >= 5 and not bad.disagree[alike].any()


def test_one_wrong_pose_is_found(mission) -> None:
    """Node 20 placed 25 cm off (a false registration pulled it there): the flagged links are
    its links, and most of its evaluated links are flagged."""
    cfg, plan, images, links = mission
    poses = plan.img_pose.copy()
    poses[20, :2] += (0.15, -0.2)
    q = score_links(placed(images, poses, cfg), links, RES)
    mine = (links == 20).any(axis=1)
    assert q.disagree.any()
    assert not q.disagree[~mine].any()
    assert q.disagree[mine].sum() >= 0.7 * np.isfinite(q.ncc[mine]).sum()


@pytest.mark.e2e
def test_null_sigma_matches_monte_carlo() -> None:
    """Images of unrelated places placed as if they overlapped: the scores scatter around 0
    with the predicted spread (the Cauchy-Schwarz bound is at or slightly above it)."""
    seabed = Seabed(seed=4, bounds=(0.0, 0.0, 9.0, 9.0))
    rng = np.random.default_rng(3)
    fov, z = math.radians(40), 1.5
    scores, sig = [], []
    for _ in range(120):
        pa = (rng.uniform(1, 8), rng.uniform(1, 8), rng.uniform(-3, 3))
        pu = (rng.uniform(1, 8), rng.uniform(1, 8), rng.uniform(-3, 3))     # where b really is
        d, t = rng.uniform(0.05, 0.4), rng.uniform(-3, 3)
        pb = (pa[0] + d * math.cos(t), pa[1] + d * math.sin(t), pa[2] + rng.normal(0, 0.2))
        a = CANVAS.reduce(render_view(seabed, *pa, z, fov, 160, 120, rng=rng), image_to_world(pa, z, fov, (160, 120)))
        b_img = render_view(seabed, *pu, z, fov, 160, 120, rng=rng)
        b = CANVAS.reduce(b_img, image_to_world(pb, z, fov, (160, 120)))
        s = score_link(*a, *b, RES)
        if s.reason == OK:
            scores.append(s.ncc)
            sig.append(s.null_sigma)
    scores, sig = np.array(scores), np.array(sig)
    assert len(scores) > 100
    assert abs(scores.mean()) < 3 * scores.std() / math.sqrt(len(scores))
    ratio = scores.std() / math.sqrt(np.mean(sig ** 2))
    assert 0.75 < ratio < 1.1
    assert np.mean(np.abs(scores / sig) > 3) < 0.02


def strobe_and_turbidity(img: np.ndarray, centre: tuple[float, float], contrast: float) -> np.ndarray:
    """Strobe-lit, turbid view: texture contrast scaled by `contrast` about mid-grey, a
    backscatter veil, and a gain falling from a hot spot at `centre` (fractions of the image)
    to 35 % at the far corner (vignetting and strobe cone), then 8-bit."""
    h, w = img.shape
    v, u = np.mgrid[0:h, 0:w]
    r2 = ((u / w - centre[0]) ** 2 + (v / h - centre[1]) ** 2) / 0.5
    gain = 0.35 + 0.65 * np.exp(-r2 * 2.0)
    out = gain * (128 + contrast * (img.astype(float) - 128)) * 0.8 + 25.0
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@pytest.mark.e2e
def test_strobe_and_turbidity_still_agree(mission) -> None:
    """Each image with its own lighting (hot spot placed at random) and half the contrast:
    the local normalisation takes the illumination out and right poses still agree."""
    cfg, plan, images, links = mission
    rng = np.random.default_rng(2)
    lit = [strobe_and_turbidity(img, tuple(rng.uniform(0.3, 0.7, 2)), 0.5) for img in images]
    q = score_links(placed(lit, plan.img_pose, cfg), links, RES)
    assert q.median > 0.8
    assert not q.disagree.any()


def test_flat_small_and_missing() -> None:
    seabed = Seabed(seed=6, bounds=(0.0, 0.0, 6.0, 4.0), featureless=[(0.5, 0.5, 4.0, 3.5)])
    fov, z = math.radians(40), 1.5
    frames = []
    poses = [(1.8, 2.0, 0.0), (2.1, 2.0, 0.0), (5.0, 2.0, 0.0), (5.3, 2.0, 0.0), (5.0, 2.85, 0.0)]
    for i, p in enumerate(poses):
        img = render_view(seabed, *p, z, fov, 160, 120, rng=np.random.default_rng(i))
        frames.append((i, *CANVAS.reduce(img, image_to_world(p, z, fov, (160, 120)))))
    frames.insert(1, (9, None, None))
    links = np.array([[0, 1], [2, 3], [2, 4], [0, 2], [3, 9], [7, 8]])
    q = score_links(frames, links, RES)
    # featureless sand; textured pair 30 cm apart; 0.85 m across track (footprint 0.82 m
    # across: a sliver); footprints far apart; node 9 without an image; nodes never seen.
    assert list(q.reason) == [FLAT, OK, SMALL_OVERLAP, SMALL_OVERLAP, NO_IMAGE, NO_IMAGE]
    assert q.ncc[1] > 0.95 and np.isnan(q.ncc[[0, 2, 3, 4, 5]]).all()
    assert q.counts()["ok"] == 1 and q.median == pytest.approx(q.ncc[1])


def test_meter_holds_about_a_trackline(mission) -> None:
    """Images are held only until their last link: about two tracklines' worth, not all."""
    from replay.mosaic.quality import LinkQualityMeter

    cfg, plan, images, links = mission
    meter = LinkQualityMeter(links, RES)
    for node, small, a in placed(images, plan.img_pose, cfg):
        meter.add(node, small, a)
    per_line = cfg.line_length / cfg.d + 1
    assert meter.peak_held <= 2.5 * per_line < cfg.nodes
    assert not meter._held
