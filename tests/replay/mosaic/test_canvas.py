"""Compositing: a simulated mission's mosaic is the seabed rendered directly at the mosaic's
resolution (to a derived tolerance), tiling changes nothing, newer images lie on top with soft
seams, and missing or featureless images are handled."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.mosaic.canvas import MosaicCanvas, feather_weights
from replay.mosaic.export import MosaicPicture, assemble
from replay.mosaic.grid import MosaicGrid
from replay.mosaic.placement import image_to_world
from replay.sim.mission import MissionConfig, make_seabed, plan_mission, render_image
from replay.sim.seabed import Seabed, render_view

from mosaic_helpers import compare, direct_render

RES = 0.015


@pytest.fixture(scope="module")
def mission():
    """A 60-image lawnmower from replay.simulate: ground-truth poses, its seabed, and the images
    as the log holds them (sensor noise, JPEG at the mission's quality, decoded)."""
    cfg = MissionConfig(nodes=60, d=0.3, h=0.5, line_length=4.0, image_size=(320, 240), seed=5)
    plan = plan_mission(cfg)
    seabed = make_seabed(plan)
    images, jpeg_err = [], []
    for i in range(cfg.nodes):
        img = render_image(plan, seabed, i)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        dec = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        jpeg_err.append(float(np.std(dec.astype(float) - img)))
        images.append(dec)
    return cfg, plan, seabed, images, float(np.mean(jpeg_err))


def mosaic_of(images, poses, cfg, grid=MosaicGrid(RES), **kw) -> tuple[MosaicCanvas, MosaicPicture]:
    canvas = MosaicCanvas(grid, **kw)
    for img, pose in zip(images, poses):
        canvas.add(img, image_to_world(pose, cfg.scene_depth, cfg.fov, (img.shape[1], img.shape[0])))
    return canvas, assemble(canvas.store, canvas.grid, canvas.bbox)


@pytest.mark.e2e
def test_mosaic_is_the_seabed(mission) -> None:
    cfg, plan, seabed, images, jpeg_err = mission
    _, pic = mosaic_of(images, plan.img_pose, cfg)
    ref = direct_render(seabed, pic, cfg.scene_depth)
    measured, predicted = compare(pic, ref, seabed, cfg.c_thresh / cfg.image_size[0], jpeg_err)
    # The second-order prediction leaves out aliasing and the blend of overlapping images: 2x.
    assert measured < 2.0 * predicted, (measured, predicted)
    # No shift: phase correlation of the two (sub-pixel), and raw agreement far below the texture.
    seen = pic.alpha == 255
    window = cv2.createHanningWindow(ref.shape[::-1], cv2.CV_64F)
    shift, _ = cv2.phaseCorrelate(np.where(seen, pic.gray, ref), ref, window)
    assert math.hypot(*shift) < 0.05
    assert np.sqrt(np.mean((pic.gray[seen] - ref[seen]) ** 2)) < 0.1 * ref[seen].std()
    assert seen.mean() > 0.5


def test_the_comparison_sees_a_one_tenth_pixel_misplacement(mission) -> None:
    """The tolerance is tight enough to catch a placement 1.5 mm (0.1 mosaic pixel) off."""
    cfg, plan, seabed, images, jpeg_err = mission
    poses = plan.img_pose + [0.1 * RES, 0.0, 0.0]
    _, pic = mosaic_of(images, poses, cfg)
    measured, predicted = compare(pic, direct_render(seabed, pic, cfg.scene_depth), seabed,
                                  cfg.c_thresh / cfg.image_size[0], jpeg_err)
    assert measured > 2.0 * predicted


def lawnmower_frames(seed: int = 0):
    """Frames on a seabed clear of the ENU axes, so a 4096 px tile holds the whole survey."""
    seabed = Seabed(seed=2, bounds=(0.3, 0.3, 5.0, 3.6))
    rng = np.random.default_rng(seed)
    fov, frames = math.radians(40), []
    for line, y in enumerate(np.arange(1.0, 3.0, 0.45)):
        xs = np.arange(1.0, 4.4, 0.25)
        for x in (xs[::-1] if line % 2 else xs):
            pose = (x, y, (math.pi if line % 2 else 0.0) + rng.normal(0, 0.05))
            frames.append((render_view(seabed, *pose, 1.5, fov, 160, 120, rng=rng),
                           image_to_world(pose, 1.5, fov, (160, 120))))
    return frames


@pytest.mark.e2e
def test_tiled_equals_untiled() -> None:
    frames = lawnmower_frames()
    big = MosaicCanvas(MosaicGrid(RES, 4096))
    small = MosaicCanvas(MosaicGrid(RES, 64), max_live_tiles=2)
    for img, a in frames:
        big.add(img, a)
        small.add(img, a)
    assert len(big.store) == 1 and len(small.store) > 10 and small.store.spills > 0
    assert small.store.live_count <= 2
    assert big.bbox == small.bbox
    pb = assemble(big.store, big.grid, big.bbox)
    ps = assemble(small.store, small.grid, small.bbox)
    np.testing.assert_array_equal(pb.gray, ps.gray)
    np.testing.assert_array_equal(pb.alpha, ps.alpha)
    assert pb.world == ps.world
    small.close()
    big.close()


def test_feather_weights_hand_case() -> None:
    w = feather_weights(6, 4, 0.5)        # f = 0.5 * 4 = 2 px
    # Distances to the nearest edge of a 6 x 4 image: rows 0.5, 1.5, 1.5, 0.5; columns 0.5 .. 2.5.
    want = np.minimum(1.0, np.minimum.outer([0.5, 1.5, 1.5, 0.5], [0.5, 1.5, 2.5, 2.5, 1.5, 0.5]) / 2)
    np.testing.assert_allclose(w, want)


def flat_image(value: int, w: int = 100, h: int = 80) -> np.ndarray:
    return np.full((h, w), value, np.uint8)


def test_latest_on_top_with_a_soft_seam() -> None:
    """Two uniform images, the second 0.5 m east of the first: east of the seam the new grey is
    there whole, west of it the old one, and across the new image's feathered border the grey
    rises monotonically from the old value to the new."""
    grid = MosaicGrid(0.01, 128)
    c = MosaicCanvas(grid, feather=0.2)
    fov = math.radians(40)
    a1 = image_to_world((1.0, -1.0, 0.0), 1.5, fov, (100, 80))
    a2 = image_to_world((1.5, -1.0, 0.0), 1.5, fov, (100, 80))
    c.add(flat_image(50), a1)
    c.add(flat_image(200), a2)
    pic = assemble(c.store, grid, c.bbox)
    row = pic.gray[pic.gray.shape[0] // 2]
    x = pic.world.pixel_to_world(np.arange(len(row)), 0)[0]
    width = 2 * 1.5 * math.tan(fov / 2)
    west_edge_new = 1.5 - width / 2
    feather_m = 0.2 * 80 * width / 100           # f = 0.2 x shorter side, in metres
    assert np.all(row[x < west_edge_new - 0.02] == 50)
    assert np.all(row[(x > west_edge_new + feather_m + 0.02) & (x < 1.5 + width / 2 - 0.02)] == 200)
    band = row[(x > west_edge_new) & (x < west_edge_new + feather_m)]
    assert len(band) > 5 and np.all(np.diff(band.astype(int)) >= 0) and 50 < band.mean() < 200
    assert pic.alpha[pic.gray.shape[0] // 2, (x > 0.8) & (x < 1.5 + width / 2 - 0.2)].min() == 255


def test_empty_none_and_featureless_images() -> None:
    grid = MosaicGrid(0.01, 128)
    c = MosaicCanvas(grid)
    a = image_to_world((1.0, -1.0, 0.3), 1.5, math.radians(40), (100, 80))
    assert not c.add(None, a)
    assert not c.add(np.zeros((0, 0), np.uint8), a)
    assert not c.add(np.zeros(7, np.uint8), a)           # not an image array
    assert c.n_skipped == 3 and c.bbox is None and len(c.store) == 0
    assert assemble(c.store, grid, c.bbox) is None
    # A featureless (uniform) image is drawn like any other, at its grey, over its footprint.
    assert c.add(flat_image(128), a)
    pic = assemble(c.store, grid, c.bbox)
    seen = pic.alpha > 0
    assert np.all(pic.gray[seen] == 128) and np.all(pic.gray[~seen] == 0)
    width = 2 * 1.5 * math.tan(math.radians(20))
    area = seen.sum() * 0.01 ** 2
    assert area == pytest.approx(width * width * 0.8, rel=0.05)
    # Colour and 16-bit images are converted to grey.
    assert c.add(np.full((80, 100, 3), 90, np.uint8), a)
    assert c.add(np.linspace(0, 4095, 8000).reshape(80, 100).astype(np.uint16), a)
    assert c.n_added == 3


def test_coverage_is_the_footprint() -> None:
    """alpha > 0 exactly on pixel centres inside the footprint (away from a 1 px boundary band)."""
    grid = MosaicGrid(0.01, 64)
    c = MosaicCanvas(grid)
    pose, fov, size = (0.4, 0.7, 0.9), math.radians(40), (120, 90)
    a = image_to_world(pose, 1.2, fov, size)
    c.add(flat_image(77, *size), a)
    pic = assemble(c.store, grid, c.bbox)
    h, w = pic.gray.shape
    x, y = pic.world.pixel_to_world(*np.meshgrid(np.arange(w), np.arange(h)))
    # Footprint test in image pixels: -0.5 <= u <= W - 0.5 and the same for v.
    inv = np.linalg.inv(a[:, :2])
    u, v = np.einsum("ij,jhw->ihw", inv, np.stack([x - a[0, 2], y - a[1, 2]]))
    margin = 1.5 * 0.01 / (a[0, 0] ** 2 + a[1, 0] ** 2) ** 0.5      # 1.5 mosaic px, in image px
    inside = (u > -0.5 + margin) & (u < size[0] - 0.5 - margin) & (v > -0.5 + margin) & (v < size[1] - 0.5 - margin)
    outside = (u < -0.5 - margin) | (u > size[0] - 0.5 + margin) | (v < -0.5 - margin) | (v > size[1] - 0.5 + margin)
    assert np.all(pic.alpha[inside] > 0) and np.all(pic.alpha[outside] == 0)


def test_reduce_keeps_the_footprint() -> None:
    c = MosaicCanvas(MosaicGrid(0.015, 64))
    a = image_to_world((0.0, 0.0, 0.4), 1.5, math.radians(40), (640, 480))
    small, a2 = c.reduce(np.zeros((480, 640), np.uint8), a)
    assert small.shape == (55, 73)
    # Outer corners of the reduced image are the outer corners of the original.
    for uv, uv2 in (((-0.5, -0.5), (-0.5, -0.5)), ((639.5, 479.5), (72.5, 54.5))):
        assert a2 @ [*uv2, 1] == pytest.approx(a @ [*uv, 1])
    # Coarser than the mosaic: left as it is.
    a64 = image_to_world((0.0, 0.0, 0.4), 1.5, math.radians(40), (64, 48))      # 17 mm pixels
    big, a3 = c.reduce(np.zeros((48, 64), np.uint8), a64)
    assert big.shape == (48, 64) and np.array_equal(a3, a64)
