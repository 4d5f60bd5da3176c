"""Vision stage: feature extraction, bad images, bit depths, density score."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.vision import FeatureExtractor, ImageFeatures, StreamingExtractor, decode_image, to_gray8

from vision_world import NoiseWorld

C = 1.0919


@pytest.fixture(scope="module")
def world() -> NoiseWorld:
    return NoiseWorld(seed=11, bounds=(-1.0, -1.0, 3.0, 3.0), res=0.0025, flat=[(1.0, -1.0, 3.0, 3.0)])


@pytest.fixture(scope="module")
def ext() -> FeatureExtractor:
    return FeatureExtractor()


@pytest.fixture(scope="module")
def textured(world: NoiseWorld) -> np.ndarray:
    return world.view(0.0, 1.0, 0.2, C, rng=np.random.default_rng(0))


def _assert_empty(f: ImageFeatures) -> None:
    assert f.n == 0 and f.keypoints.shape == (0, 2) and f.descriptors.shape == (0, 32)
    assert f.descriptors.dtype == np.uint8 and f.density == 0.0


@pytest.mark.parametrize("image", [
    None,
    np.zeros((480, 640), np.uint8),                      # blank
    np.full((480, 640), 200, np.uint8),                  # blank bright
    np.full((480, 640), 40000, np.uint16),               # blank 16 bit
    np.random.default_rng(0).integers(0, 255, (5, 5)).astype(np.uint8),   # tiny
    np.zeros((0, 0), np.uint8),                          # empty
    np.zeros((480,), np.uint8),                          # 1-D
    np.zeros((4, 480, 640), np.uint8),                   # 4 channels in front: not an image
    np.zeros((480, 640, 2), np.uint8),                   # 2 channels
    np.full((480, 640), np.nan, np.float32),             # all NaN
    np.array([[object()]], dtype=object),                # object dtype
    np.zeros((480, 640), bool),                          # bool
    b"",                                                 # empty buffer
    b"\xff\xd8\xff\xe0 this is not a jpeg",              # corrupt JPEG
])
def test_bad_images_give_zero_features(ext: FeatureExtractor, image: object) -> None:
    _assert_empty(ext.extract(image))  # type: ignore[arg-type]


def test_truncated_jpeg_never_raises(ext: FeatureExtractor, textured: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", textured)
    f = ext.extract(buf.tobytes()[: len(buf) // 3])
    assert isinstance(f, ImageFeatures)          # libjpeg may decode a partial image or give None


def test_textured_image(ext: FeatureExtractor, textured: np.ndarray) -> None:
    f = ext.extract(textured)
    assert f.ok and 500 <= f.n <= 1000
    assert f.keypoints.dtype == np.float32 and f.descriptors.shape == (f.n, 32)
    assert f.size == (640, 480) and f.original_size == (640, 480)
    assert f.octaves is not None and np.all(np.diff(f.octaves) >= 0)    # stored grouped by level
    assert f.keypoints[:, 0].min() >= 0 and f.keypoints[:, 0].max() < 640
    assert f.density > 0.7


def test_colour_uint16_float_give_same_features_as_grey(ext: FeatureExtractor, textured: np.ndarray) -> None:
    ref = ext.extract(textured)
    colour = cv2.cvtColor(textured, cv2.COLOR_GRAY2BGR)
    assert np.array_equal(ext.extract(colour).descriptors, ref.descriptors)
    bgra = cv2.cvtColor(textured, cv2.COLOR_GRAY2BGRA)
    assert np.array_equal(ext.extract(bgra).keypoints, ref.keypoints)
    # 12-bit data in a uint16 container (a machine-vision camera): stretched, not left dark.
    deep = (textured.astype(np.uint16) * 16 + 3).astype(np.uint16)
    f16 = ext.extract(deep)
    assert f16.ok and f16.n > 0.8 * ref.n and f16.density > 0.7
    g = to_gray8(deep)
    assert g.dtype == np.uint8 and g.max() == 255 and g.min() == 0
    f32 = ext.extract(textured.astype(np.float32) / 255.0)
    assert f32.n > 0.8 * ref.n


def test_downscale_once_to_working_width(world: NoiseWorld) -> None:
    """A 1280x960 view of the same footprint gives keypoints in 640-px working units
    that land on the same seabed points as those of a native 640x480 view."""
    ext = FeatureExtractor(working_width=640)
    big = world.view(0.0, 1.0, 0.2, C, width=1280, height=960)
    small = world.view(0.0, 1.0, 0.2, C, width=640, height=480)
    fb, fs = ext.extract(big), ext.extract(small)
    assert fb.size == (640, 480) and fb.original_size == (1280, 960)
    # Nearest keypoint of the other image for the strongest matches: same place within 2 px.
    dist, idx = cv2.batchDistance(fb.descriptors, fs.descriptors, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=1)
    good = dist[:, 0] < 20
    assert good.sum() > 100
    err = np.linalg.norm(fb.keypoints[good] - fs.keypoints[idx[good, 0].astype(np.intp)], axis=1)
    assert np.median(err) < 1.5


def test_density_separates_textured_featureless_and_a_corner(ext: FeatureExtractor, world: NoiseWorld,
                                                             textured: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    flat = world.view(2.0, 1.0, 0.0, C, rng=rng)                  # fully inside the flat area
    half = world.view(1.0, 1.0, 0.0, C, rng=rng)                  # centre on the edge x = 1
    corner = np.full((480, 640), 128, np.uint8)
    corner[:80, :110] = textured[:80, :110]                       # one textured corner
    d_tex = ext.extract(textured).density
    d_flat = ext.extract(flat).density
    d_half = ext.extract(half).density
    f_corner = ext.extract(corner)
    assert d_flat < 0.05
    assert f_corner.n > 50 and f_corner.density < 0.06      # many keypoints, one corner: low
    assert 0.3 * d_tex < d_half < 0.75 * d_tex               # about half the area textured


def test_density_robust_to_vignetting_and_low_contrast(ext: FeatureExtractor, textured: np.ndarray) -> None:
    """Field imagery: strong vignetting (corners at 20 %), a turbid low-contrast image and blur
    keep their score well above the default relative threshold (0.5 x the mission's textured
    level), so density measures texture rather than lighting."""
    h, w = textured.shape
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    vignetted = np.clip(textured * (1 - 0.8 * r2), 0, 255).astype(np.uint8)
    murky = np.clip(100 + (textured.astype(float) - 128) * 0.25, 0, 255).astype(np.uint8)
    blurred = cv2.GaussianBlur(textured, (0, 0), 1.2)
    d_ref = ext.extract(textured).density
    for img in (vignetted, murky, blurred):
        assert ext.extract(img).density > 0.65 * d_ref
    # Without CLAHE the murky image loses most of its keypoints: the assumption matters.
    raw = FeatureExtractor(clahe_clip=0)
    assert raw.extract(murky).n < 0.5 * raw.extract(textured).n


def test_density_hand_computed() -> None:
    ext = FeatureExtractor(n_features=960, grid_cols=8, cell_share=0.5, edge_threshold=31)
    size = (640, 480)
    cols, rows = ext.grid_shape(size)
    assert (cols, rows) == (8, 6)                 # interior 578 x 418 -> 8 x 5.8 -> 6 rows
    cap = 0.5 * 960 / 48                          # 10 keypoints fill a cell
    # 10 keypoints in one cell, 5 in another: (1 + 0.5) / 48.
    pts = np.array([[40.0, 40.0]] * 10 + [[600.0, 440.0]] * 5, np.float32)
    assert ext.density(pts, size) == pytest.approx(1.5 / 48)
    # A uniform grid of 30 per cell: every cell full.
    u = 31 + (np.arange(8 * 5) + 0.5) * 578 / 40
    v = 31 + (np.arange(6 * 5) + 0.5) * 418 / 30
    pts = np.array(np.meshgrid(u, v)).reshape(2, -1).T.astype(np.float32)
    assert len(pts) / 48 >= cap and ext.density(pts, size) == pytest.approx(1.0)


def test_streaming_extractor_order_and_determinism(ext: FeatureExtractor, world: NoiseWorld) -> None:
    imgs: list[np.ndarray | None] = [world.view(0.1 * k, 0.8, 0.1 * k, C) for k in range(6)]
    imgs[2] = None
    with StreamingExtractor(ext, workers=2) as sink:
        for k in (0, 1, 2, 3, 5, 4):            # out of order submission
            sink.submit(k, imgs[k])
        out = sink.results(7)
    single = [ext.extract(i) for i in imgs]
    assert len(out) == 7 and not out[6].ok and not out[2].ok
    for a, b in zip(out[:6], single):
        assert np.array_equal(a.descriptors, b.descriptors) and np.array_equal(a.keypoints, b.keypoints)
    many = ext.extract_many(iter(imgs), workers=2)
    assert all(np.array_equal(a.keypoints, b.keypoints) for a, b in zip(many, single))


def test_decode_image_keeps_depth() -> None:
    img16 = (np.arange(64 * 64, dtype=np.uint16).reshape(64, 64) * 13)
    ok, buf = cv2.imencode(".png", img16)
    out = decode_image(buf.tobytes())
    assert out is not None and out.dtype == np.uint16 and np.array_equal(out, img16)
    assert decode_image(b"garbage") is None


def test_memory_is_descriptors_not_images(ext: FeatureExtractor, textured: np.ndarray) -> None:
    f = ext.extract(textured)
    assert f.nbytes <= 1000 * (32 + 8 + 1 + 4)      # descriptor, xy, level, response
    assert not any(isinstance(v, np.ndarray) and v.size >= textured.size for v in vars(f).values())
    assert math.isfinite(f.density)
