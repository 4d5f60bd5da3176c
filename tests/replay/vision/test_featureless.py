"""Vision stage: featureless nodes and regions; a rendered mission with featureless patches."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from crlb.sensors import SensorModel
from replay.vision import (
    FeatureExtractor,
    candidate_pairs,
    densities,
    featureless_nodes,
    featureless_regions,
    measure_links,
)


def _mix(n_tex: int, n_flat: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = np.concatenate([rng.uniform(0.6, 0.95, n_tex), rng.uniform(0.0, 0.045, n_flat)])
    truth = np.r_[np.zeros(n_tex, bool), np.ones(n_flat, bool)]
    p = rng.permutation(len(d))
    return d[p], truth[p]


@pytest.mark.parametrize("n_tex,n_flat", [(200, 0), (190, 10), (100, 100), (30, 170), (0, 200)])
def test_relative_threshold_is_robust_to_the_featureless_fraction(n_tex: int, n_flat: int) -> None:
    d, truth = _mix(n_tex, n_flat)
    mask, thr = featureless_nodes(d)
    assert np.array_equal(mask, truth), (n_tex, n_flat, thr)
    assert 0.05 <= thr < 0.6


def test_threshold_values() -> None:
    d = np.array([0.0, 0.1, 0.2, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 1.0])
    mask, thr = featureless_nodes(d)
    assert thr == pytest.approx(0.5 * np.quantile(d, 0.9))           # 0.5 * 0.91
    assert mask.tolist() == [True, True, True] + [False] * 7
    mask, thr = featureless_nodes(d, threshold=0.15)                 # absolute
    assert thr == 0.15 and mask.sum() == 2
    mask, thr = featureless_nodes(d, relative=0.1, floor=0.0)
    assert thr == pytest.approx(0.091) and mask.sum() == 1
    # Unreadable images (density 0) do not pull the reference down, and are featureless.
    d2 = np.r_[np.zeros(95), np.full(5, 0.8)]
    valid = np.r_[np.zeros(95, bool), np.ones(5, bool)]
    mask, thr = featureless_nodes(d2, valid=valid)
    assert thr == pytest.approx(0.4) and mask.sum() == 95
    with pytest.raises(ValueError):
        featureless_nodes(d, threshold=-1.0)
    assert featureless_nodes(np.zeros(0))[0].shape == (0,)


def test_regions_hand_layout() -> None:
    pos = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0], [0.6, 0.5],     # region A (L shape)
                    [5.0, 5.0],                                          # singleton
                    [9.0, 1.0], [9.3, 1.0],                              # region B
                    [2.0, 0.0]])                                         # textured node
    mask = np.array([1, 1, 1, 1, 1, 1, 1, 0], bool)
    regs = featureless_regions(pos, mask, link_radius_m=0.55)
    assert [r.nodes.tolist() for r in regs] == [[0, 1, 2, 3], [5, 6]]
    assert regs[0].bbox_m == pytest.approx((0.0, 0.0, 0.6, 0.5))
    assert regs[1].bbox_m == pytest.approx((9.0, 1.0, 9.3, 1.0))
    regs = featureless_regions(pos, mask, link_radius_m=0.55, min_nodes=1, pad_m=0.1)
    assert [r.size for r in regs] == [4, 1, 2]
    assert regs[1].bbox_m == pytest.approx((4.9, 4.9, 5.1, 5.1))
    assert featureless_regions(pos, np.zeros(8, bool), 0.5) == []


# --------------------------------------------------------------------- rendered mission
MODEL = SensorModel()
RECTS = [(1.9, 0.9, 4.9, 3.1), (6.0, -0.4, 7.6, 1.0)]


def _footprint_fraction(states: np.ndarray, inside) -> np.ndarray:
    """Fraction of each image's ground footprint (C x 0.75 C rectangle turned by the
    heading) inside the featureless rectangles, by sampling 32 x 24 ground points."""
    c = MODEL.c_thresh
    u = ((np.arange(32) + 0.5) / 32 - 0.5) * c
    v = ((np.arange(24) + 0.5) / 24 - 0.5) * 0.75 * c
    bx, by = np.meshgrid(u, v)
    return np.array([inside(x + math.cos(t) * bx - math.sin(t) * by,
                            y + math.sin(t) * bx + math.cos(t) * by).mean() for x, y, t in states])


@pytest.fixture(scope="module")
def mission():
    from replay.sim import seabed
    sb = seabed.Seabed(seed=21, bounds=(-1.5, -1.5, 9.5, 5.5), featureless=RECTS)
    xs = np.arange(0.0, 8.01, 0.3)
    rows = []
    for k, y in enumerate(np.arange(0.0, 4.01, 0.8)):        # boustrophedon, h = 0.8 m
        xx, th = (xs, 0.0) if k % 2 == 0 else (xs[::-1], math.pi)
        rows += [(x, y, th) for x in xx]
    states = np.array(rows)
    rng = np.random.default_rng(4)
    ext = FeatureExtractor()
    feats = []
    for x, y, t in states:                                    # JPEG like a real log
        img = seabed.render_view(sb, x, y, t + rng.normal(0, 0.02), MODEL.scene_depth, MODEL.fov, rng=rng)
        feats.append(ext.extract(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()))
    frac = _footprint_fraction(states, sb.in_featureless)
    return states, feats, frac


@pytest.mark.e2e
def test_featureless_precision_recall_and_no_links_inside(mission) -> None:
    states, feats, frac = mission
    truth = frac >= 0.5
    mask, thr = featureless_nodes(densities(feats), valid=[f.ok for f in feats])
    tp = np.sum(mask & truth)
    precision, recall = tp / max(1, mask.sum()), tp / truth.sum()
    assert truth.sum() >= 30 and precision >= 0.9 and recall >= 0.9, (precision, recall, thr)
    # Dead-reckoned positions with some drift; links measured over the whole mission.
    rng = np.random.default_rng(2)
    dr = states + np.column_stack([np.cumsum(rng.normal(0, 0.004, (len(states), 2)), axis=0),
                                   np.zeros(len(states))])
    links = measure_links(feats, dr, MODEL)
    assert links.n_links > len(states)
    # No link between two images lying inside a featureless patch (>= 95 % of both
    # footprints); images mostly inside may still share a textured strip and link.
    deep = frac >= 0.95
    near = candidate_pairs(dr, links.radius_m)
    tried = deep[near[:, 0]] & deep[near[:, 1]]
    both = deep[links.links[:, 0]] & deep[links.links[:, 1]]
    assert tried.sum() >= 20 and not np.any(both), links.links[both]
    # Regions: one per declared rectangle, each around it.
    regions = featureless_regions(states, mask, MODEL.c_thresh)
    assert len(regions) == len(RECTS)
    pad = 0.5 * MODEL.c_thresh
    for r, (a, b, c, d) in zip(sorted(regions, key=lambda r: r.bbox_m[0]), RECTS):
        x0, y0, x1, y1 = r.bbox_m
        assert a - pad <= x0 <= x1 <= c + pad and b - pad <= y0 <= y1 <= d + pad
        assert r.size >= 4
