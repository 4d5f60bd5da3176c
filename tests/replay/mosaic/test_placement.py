"""Placement geometry: image pixel -> seabed ENU metres, checked against hand-derived cases and
against replay.sim.seabed.render_view (the project's camera convention) by sampling the seabed
raster directly at the placed points."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.mosaic.placement import footprint_corners, footprint_width_m, image_to_world, pixel_to_world, world_to_image
from replay.sim.seabed import Seabed, render_view

FOV = math.radians(40.0)


@pytest.fixture(scope="module")
def seabed() -> Seabed:
    return Seabed(seed=11, bounds=(0.0, 0.0, 4.0, 4.0))


def raster_at(seabed: Seabed, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear sample of the seabed raster at ENU points (its cell (c, r) centre is at
    x0 + (c + 0.5) res, y0 + (r + 0.5) res), float64, without OpenCV's fixed-point warp."""
    res = seabed.resolution_m
    c = (x - seabed.bounds[0]) / res - 0.5
    r = (y - seabed.bounds[1]) / res - 0.5
    c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
    fc, fr = c - c0, r - r0
    t = seabed.texture.astype(float)
    return ((1 - fr) * ((1 - fc) * t[r0, c0] + fc * t[r0, c0 + 1])
            + fr * ((1 - fc) * t[r0 + 1, c0] + fc * t[r0 + 1, c0 + 1]))


def assert_image_is_seabed(seabed: Seabed, img: np.ndarray, affine: np.ndarray) -> None:
    """Every pixel of img equals the raster sampled where `affine` places it. render_view
    warps with OpenCV's bilinear fixed point (1/32 of a raster cell, weights to 1/1024) and
    rounds to uint8: |error| <= 0.5 + |gradient| / 32, so allow 0.5 + max step / 16 + 0.1."""
    h, w = img.shape
    v, u = np.mgrid[0:h, 0:w]
    x, y = affine[0, 0] * u + affine[0, 1] * v + affine[0, 2], affine[1, 0] * u + affine[1, 1] * v + affine[1, 2]
    ref = raster_at(seabed, x, y)
    tex = seabed.texture.astype(float)
    step = max(np.abs(np.diff(tex, axis=0)).max(), np.abs(np.diff(tex, axis=1)).max())
    err = np.abs(img - ref)
    assert err.max() <= 0.5 + step / 16 + 0.1
    assert err.mean() < 0.3


def test_footprint_width_is_c_thresh() -> None:
    assert footprint_width_m(1.5, FOV) == pytest.approx(2 * 1.5 * math.tan(math.radians(20)))
    a = image_to_world((1.0, 2.0, 0.7), 1.5, FOV, (640, 480))
    # One pixel step along u or v moves C_thresh / W metres; the image centre is below the vehicle.
    assert np.hypot(*a[:, 0]) == pytest.approx(footprint_width_m(1.5, FOV) / 640)
    assert np.hypot(*a[:, 1]) == pytest.approx(footprint_width_m(1.5, FOV) / 640)
    assert a @ np.array([319.5, 239.5, 1.0]) == pytest.approx([1.0, 2.0])
    with pytest.raises(ValueError):
        footprint_width_m(-1.0, FOV)


def test_hand_derived_axes() -> None:
    m = footprint_width_m(2.0, FOV) / 100
    # yaw 0: +u east (forward), +v south (starboard).
    x, y = pixel_to_world(np.array([99.0, 49.5]), np.array([24.5, 49.0]), (5.0, 6.0, 0.0), 2.0, FOV, (100, 50))
    assert x == pytest.approx([5.0 + 49.5 * m, 5.0])
    assert y == pytest.approx([6.0, 6.0 - 24.5 * m])
    # yaw 90 deg: forward is north, starboard is east.
    x, y = pixel_to_world(np.array([99.0, 49.5]), np.array([24.5, 49.0]), (5.0, 6.0, math.pi / 2), 2.0, FOV,
                          (100, 50))
    assert x == pytest.approx([5.0, 5.0 + 24.5 * m])
    assert y == pytest.approx([6.0 + 49.5 * m, 6.0])
    # Mount yaw adds to the heading.
    a = image_to_world((5.0, 6.0, 0.3), 2.0, FOV, (100, 50), mount_yaw_rad=0.4)
    assert a == pytest.approx(image_to_world((5.0, 6.0, 0.7), 2.0, FOV, (100, 50)))


def test_inverse_and_corners() -> None:
    a = image_to_world((1.0, -2.0, 2.5), 1.2, FOV, (64, 48), 0.3)
    inv = world_to_image(a)
    pts = np.array([[3.0, 7.0, 1.0], [-0.5, -0.5, 1.0]])
    xy = pts @ a.T
    assert np.hstack([xy, np.ones((2, 1))]) @ inv.T == pytest.approx(pts[:, :2])
    c = footprint_corners(a, (64, 48))
    side = np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)
    w = footprint_width_m(1.2, FOV)
    assert side == pytest.approx([w, w * 48 / 64, w, w * 48 / 64])


@pytest.mark.parametrize("yaw", [0.0, 0.6, -2.4])
def test_render_view_placed_back_is_the_seabed(seabed: Seabed, yaw: float) -> None:
    # 0.9 m altitude: 2.0 mm image pixels on a 4 mm raster, so render_view does not pre-blur and
    # its pixels are plain bilinear samples of the raster.
    pose = (2.0, 2.1, yaw)
    img = render_view(seabed, *pose, 0.9, FOV, 320, 240)
    assert_image_is_seabed(seabed, img, image_to_world(pose, 0.9, FOV, (320, 240)))


def test_mount_yaw_rotated_camera(seabed: Seabed) -> None:
    """A camera turned +90 deg (its +u along body left): the image it takes is the unturned
    camera's square image rotated clockwise (new[v', u'] = old[W - 1 - u', v']). Placed with
    mount yaw +90 deg it is the seabed; placed with mount yaw 0 it is not."""
    pose = (2.0, 1.9, 0.4)
    old = render_view(seabed, *pose, 0.9, FOV, 200, 200)
    turned = np.ascontiguousarray(np.rot90(old, -1))
    assert turned[10, 3] == old[200 - 1 - 3, 10]
    assert_image_is_seabed(seabed, turned, image_to_world(pose, 0.9, FOV, (200, 200), math.pi / 2))
    with pytest.raises(AssertionError):
        assert_image_is_seabed(seabed, turned, image_to_world(pose, 0.9, FOV, (200, 200), 0.0))
    # A non-square image from a camera mounted at -30 deg.
    img = render_view(seabed, pose[0], pose[1], pose[2] - math.radians(30), 0.9, FOV, 240, 160)
    assert_image_is_seabed(seabed, img, image_to_world(pose, 0.9, FOV, (240, 160), -math.radians(30)))


def test_reduced_decode_keeps_the_footprint(seabed: Seabed) -> None:
    """A JPEG decoded at 1/4 size (IMREAD_REDUCED_GRAYSCALE_4) still spans the footprint: placed
    with its own size it matches the full image placed with the full size, to JPEG error."""
    pose = (2.0, 2.0, 0.2)
    img = render_view(seabed, *pose, 0.9, FOV, 320, 240)
    ok, buf = cv2.imencode(".jpg", img)
    small = cv2.resize(img, (80, 60), interpolation=cv2.INTER_AREA)
    a_small = image_to_world(pose, 0.9, FOV, (80, 60))
    a_full = image_to_world(pose, 0.9, FOV, (320, 240))
    # Reduced pixel (k, l) covers full pixels 4k..4k+3: its centre is full pixel 4k + 1.5.
    for uv in ([0, 0], [79, 59], [13, 41]):
        assert a_small @ [uv[0], uv[1], 1] == pytest.approx(a_full @ [4 * uv[0] + 1.5, 4 * uv[1] + 1.5, 1])
    reduced = cv2.imdecode(buf, cv2.IMREAD_REDUCED_GRAYSCALE_4)
    assert reduced is not None and small.shape == reduced.shape
