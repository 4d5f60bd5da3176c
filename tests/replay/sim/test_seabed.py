"""Procedural seabed and camera rendering: determinism, texture richness, featureless patches,
and the image convention of docs/camera.md (+u = body forward, +v = body starboard)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.sim.seabed import Seabed, metres_per_pixel, pixel_to_body, render_view

FOV = math.radians(40.0)


@pytest.fixture(scope="module")
def seabed() -> Seabed:
    return Seabed(seed=3, bounds=(0.0, 0.0, 6.0, 4.0), featureless=[(3.5, 1.0, 5.5, 3.0)])


def test_deterministic_per_seed() -> None:
    a = Seabed(seed=11, bounds=(0, 0, 2, 2))
    b = Seabed(seed=11, bounds=(0, 0, 2, 2))
    c = Seabed(seed=12, bounds=(0, 0, 2, 2))
    assert np.array_equal(a.texture, b.texture)
    assert not np.allclose(a.texture, c.texture)
    ra = render_view(a, 1, 1, 0.3, 1.0, FOV, 160, 120, rng=np.random.default_rng(0))
    rb = render_view(b, 1, 1, 0.3, 1.0, FOV, 160, 120, rng=np.random.default_rng(0))
    assert ra.dtype == np.uint8 and ra.shape == (120, 160)
    assert np.array_equal(ra, rb)


def test_featureless_patch_has_almost_no_orb_keypoints(seabed: Seabed) -> None:
    orb = cv2.ORB.create(1000)
    textured = [render_view(seabed, x, y, yaw, 1.5, FOV, 640, 480, rng=np.random.default_rng(1))
                for x, y, yaw in ((1.2, 1.2, 0.0), (2.0, 2.8, 1.0), (1.0, 3.0, -2.0))]
    plain = render_view(seabed, 4.5, 2.0, 0.4, 1.5, FOV, 640, 480, rng=np.random.default_rng(1))
    n_tex = [len(orb.detect(img, None)) for img in textured]
    n_plain = len(orb.detect(plain, None))
    assert min(n_tex) > 300, n_tex        # rich texture at the working resolution
    assert n_plain <= 5, n_plain          # uniform sand: essentially nothing to match
    assert seabed.in_featureless(4.5, 2.0) and not seabed.in_featureless(1.2, 1.2)
    # Inside the patch the raster itself is smooth: a few grey levels of slow shading only.
    r0, r1 = int(1.3 / seabed.resolution_m), int(2.7 / seabed.resolution_m)
    c0, c1 = int(3.8 / seabed.resolution_m), int(5.2 / seabed.resolution_m)
    patch = seabed.texture[r0:r1, c0:c1]
    assert patch.std() < 4.0
    assert np.abs(np.diff(patch.astype(int), axis=1)).max() <= 1   # uint8 raster: 1-level steps at most


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.4])
@pytest.mark.parametrize("bx,by", [(0.05, 0.0), (0.0, 0.03), (0.02, -0.04)])
def test_render_convention_phase_correlation(seabed: Seabed, yaw: float, bx: float, by: float) -> None:
    """Moving the vehicle by a body-frame offset (bx forward, by port) shifts the image content by
    (-bx, +by) / mpp pixels in (u, v): forward motion moves content toward -u."""
    z, w, h = 1.0, 320, 240
    mpp = metres_per_pixel(z, FOV, w)
    x0, y0 = 1.5, 2.0
    a = render_view(seabed, x0, y0, yaw, z, FOV, w, h).astype(np.float32)
    x1 = x0 + math.cos(yaw) * bx - math.sin(yaw) * by
    y1 = y0 + math.sin(yaw) * bx + math.cos(yaw) * by
    b = render_view(seabed, x1, y1, yaw, z, FOV, w, h).astype(np.float32)
    (du, dv), response = cv2.phaseCorrelate(a, b)
    assert response > 0.3
    assert du == pytest.approx(-bx / mpp, abs=0.3)
    assert dv == pytest.approx(by / mpp, abs=0.3)


def test_width_spans_c_thresh(seabed: Seabed) -> None:
    """Image width on the seabed is C_thresh = 2 z tan(fov/2), independent of pixel count: the same
    view rendered at two sizes matches after resizing."""
    z = 1.2
    c_thresh = 2 * z * math.tan(FOV / 2)
    assert metres_per_pixel(z, FOV, 400) * 400 == pytest.approx(c_thresh)
    bx, by = pixel_to_body(np.array([0.0, 399.0]), np.array([0.0, 299.0]), z, FOV, 400, 300)
    assert bx[1] - bx[0] == pytest.approx(c_thresh * 399 / 400)
    assert by[0] > 0 > by[1]          # top row is to port, bottom row to starboard
    big = render_view(seabed, 2.0, 2.0, 0.2, z, FOV, 400, 300).astype(np.float32)
    small = render_view(seabed, 2.0, 2.0, 0.2, z, FOV, 200, 150).astype(np.float32)
    down = cv2.resize(big, (200, 150), interpolation=cv2.INTER_AREA)
    corr = np.corrcoef(down.ravel(), small.ravel())[0, 1]
    assert corr > 0.9


def test_not_self_similar_at_distance(seabed: Seabed) -> None:
    """No false matches: views 1 m apart share no ORB matches passing a ratio test beyond chance."""
    orb = cv2.ORB.create(800)
    a = render_view(seabed, 1.0, 1.0, 0.0, 1.0, FOV, 320, 240, rng=np.random.default_rng(0))
    b = render_view(seabed, 2.0, 2.5, 0.0, 1.0, FOV, 320, 240, rng=np.random.default_rng(1))
    near = render_view(seabed, 1.05, 1.0, 0.0, 1.0, FOV, 320, 240, rng=np.random.default_rng(2))
    ka, da = orb.detectAndCompute(a, None)
    kb, db = orb.detectAndCompute(b, None)
    kn, dn = orb.detectAndCompute(near, None)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)

    def good(d1: np.ndarray, d2: np.ndarray) -> int:
        return sum(1 for m in bf.knnMatch(d1, d2, k=2) if len(m) == 2 and m[0].distance < 0.75 * m[1].distance)

    assert good(da, dn) > 50
    assert good(da, db) < 0.1 * good(da, dn)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        Seabed(seed=0, bounds=(1, 0, 0, 1))
    with pytest.raises(ValueError):
        Seabed(seed=0, bounds=(0, 0, 1, 1), featureless=[(0.5, 0.5, 0.2, 0.8)])
    sb = Seabed(seed=0, bounds=(0, 0, 1, 1))
    with pytest.raises(ValueError):
        render_view(sb, 0.5, 0.5, 0.0, -1.0, FOV, 64, 48)
