"""The mosaic stage end to end: frames in (with missing images and poses), a Mosaic out, the
camera mount yaw honoured, temporary tiles removed."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.mosaic import Frame, MosaicParams, build_mosaic
from replay.mosaic.quality import NO_IMAGE
from replay.sim.seabed import Seabed, render_view

from mosaic_helpers import direct_render

FOV = math.radians(40)
Z = 1.5


@pytest.fixture(scope="module")
def survey():
    seabed = Seabed(seed=9, bounds=(0.0, 0.0, 6.0, 4.5))
    rng = np.random.default_rng(4)
    poses = []
    for line, y in enumerate(np.arange(1.2, 3.4, 0.45)):
        xs = np.arange(1.2, 4.9, 0.25)
        for x in (xs[::-1] if line % 2 else xs):
            poses.append((x, y, (math.pi if line % 2 else 0.0) + rng.normal(0, 0.05)))
    return seabed, np.array(poses)


def render(seabed: Seabed, pose, mount_yaw: float = 0.0, size: int = 200) -> np.ndarray:
    """The view of a camera mounted with yaw `mount_yaw` (its heading is yaw + mount yaw)."""
    return render_view(seabed, pose[0], pose[1], pose[2] + mount_yaw, Z, FOV, size, size,
                       rng=np.random.default_rng(int(1000 * pose[0] + 7 * pose[1])))


@pytest.mark.e2e
def test_stage_counts_and_quality(survey, tmp_path) -> None:
    seabed, poses = survey
    frames = [Frame(i, render(seabed, p), p, Z) for i, p in enumerate(poses)]
    frames[3] = Frame(3, None, poses[3], Z)                         # undecodable image
    frames[4] = Frame(4, frames[4].image, (np.nan, 0.0, 0.0), Z)     # no pose estimate
    frames[5] = Frame(5, frames[5].image, poses[5], float("nan"))     # no altitude
    links = np.array([[0, 1], [1, 2], [2, 3], [6, 7], [7, 8]])
    m = build_mosaic(frames, FOV, links=links, params=MosaicParams(tile_px=128, max_live_tiles=2),
                     spill_dir=tmp_path)
    with m:
        assert (m.n_drawn, m.n_empty, m.n_unplaced) == (len(poses) - 3, 1, 2)
        assert m.quality is not None
        assert m.quality.reason[2] == NO_IMAGE and np.isnan(m.quality.ncc[2])
        assert np.all(m.quality.ncc[[0, 1, 3, 4]] > 0.9)
        pic = m.picture()
        assert pic is not None and pic.reduction == 1
        assert any(tmp_path.iterdir())                 # tiles spilled there
    assert not any(tmp_path.iterdir())                 # and removed on close


def test_camera_mount_yaw(survey) -> None:
    """Images from a camera turned 90 deg, placed with mount yaw 90 deg, make the same mosaic
    as the unturned camera's (to bilinear rounding), and it is the seabed; placed with mount
    yaw 0 they are not."""
    seabed, poses = survey
    turn = math.pi / 2
    plain = build_mosaic(((i, render(seabed, p), p, Z) for i, p in enumerate(poses)), FOV).picture()
    turned = build_mosaic(((i, render(seabed, p, turn), p, Z) for i, p in enumerate(poses)), FOV,
                          mount_yaw_rad=turn).picture()
    wrong = build_mosaic(((i, render(seabed, p, turn), p, Z) for i, p in enumerate(poses)), FOV).picture()
    assert turned.world == plain.world and turned.gray.shape == plain.gray.shape
    seen = (plain.alpha == 255) & (turned.alpha == 255)
    diff = turned.gray.astype(float) - plain.gray
    assert np.sqrt(np.mean(diff[seen] ** 2)) < 1.0
    ref = direct_render(seabed, turned, Z)
    shift, _ = cv2.phaseCorrelate(np.where(seen, turned.gray, ref), ref,
                                  cv2.createHanningWindow(ref.shape[::-1], cv2.CV_64F))
    assert math.hypot(*shift) < 0.05
    assert np.sqrt(np.mean((turned.gray[seen] - ref[seen]) ** 2)) < 0.1 * ref[seen].std()
    ref_w, seen_w = direct_render(seabed, wrong, Z), wrong.alpha == 255
    assert np.sqrt(np.mean((wrong.gray[seen_w] - ref_w[seen_w]) ** 2)) > 0.5 * ref_w[seen_w].std()


def test_nothing_drawn() -> None:
    m = build_mosaic([(0, None, (0, 0, 0), Z), (1, np.zeros((0, 0), np.uint8), (1, 0, 0), Z)], FOV)
    assert (m.n_drawn, m.n_empty) == (0, 2) and m.picture() is None and m.quality is None


def test_bad_fov() -> None:
    with pytest.raises(ValueError, match="FOV"):
        build_mosaic([], 0.0)
