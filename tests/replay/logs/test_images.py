"""Image messages -> grayscale uint8, through real logs (mcap-ros2 / rosbags) and read_survey.

References are computed independently: OpenCV's own colour conversion of the original picture,
a hand-made Bayer mosaic of a smooth colour image, integer shifts for 16-bit data.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from replay.logs import convert as C
from replay.logs import types as T
from replay.logs.logfile import read_survey

from log_fixtures import T0, basic_log, header, write_log

RNG = np.random.default_rng(3)
H, W = 24, 32


def _smooth_rgb() -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W].astype(float)
    r = 128 + 100 * np.sin(x / 7.0)
    g = 128 + 90 * np.cos(y / 5.0)
    b = 128 + 80 * np.sin((x + y) / 9.0)
    return np.stack([r, g, b], axis=-1).round().astype(np.uint8)


def _read_images(tmp_path, fmt, img_msgs, msgtype=T.IMAGE, **kw):
    log = basic_log(n_img=1)[:2]
    log.append(("/cam", msgtype, [(T0 + k * 100_000_000, dict(m, header=header(T0 + k * 100_000_000)))
                                  for k, m in enumerate(img_msgs)]))
    name = {"mcap": "i.mcap", "ros1": "i.bag", "ros2": "ibag"}[fmt]
    p = write_log(tmp_path / name, fmt, log)
    got: dict[int, np.ndarray | None] = {}
    s = read_survey(p, image_sink=lambda i, t, im: got.__setitem__(i, im), **kw)
    return s, [got[i] for i in range(len(got))]


def _raw(encoding, arr: np.ndarray, pad: int = 0, big: bool = False) -> dict:
    h, w = arr.shape[:2]
    row = arr.reshape(h, -1)
    if arr.dtype == np.uint16:
        row = row.astype(">u2" if big else "<u2").view(np.uint8).reshape(h, -1)
    row = np.ascontiguousarray(row, dtype=np.uint8)
    if pad:
        row = np.hstack([row, np.full((h, pad), 77, np.uint8)])  # padding must be ignored
    return {"height": h, "width": w, "encoding": encoding, "is_bigendian": int(big),
            "step": row.shape[1], "data": row.tobytes()}


@pytest.mark.parametrize("fmt", ["mcap", "ros1", "ros2"])
def test_colour_and_mono_encodings(tmp_path, fmt):
    rgb = _smooth_rgb()
    gray_ref = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    bgr = rgb[..., ::-1]
    alpha = np.full((H, W, 1), 200, np.uint8)
    msgs = [_raw("rgb8", rgb), _raw("bgr8", np.ascontiguousarray(bgr), pad=4),
            _raw("rgba8", np.concatenate([rgb, alpha], -1)),
            _raw("bgra8", np.concatenate([bgr, alpha], -1), pad=8),
            _raw("mono8", gray_ref, pad=3)]
    s, imgs = _read_images(tmp_path, fmt, msgs)
    assert s.image_ok.all() and len(imgs) == 5
    for im in imgs:
        assert im.dtype == np.uint8 and im.shape == (H, W)
        np.testing.assert_array_equal(im, gray_ref)


def test_mono16_little_big_endian_and_12bit(tmp_path):
    full = RNG.integers(0, 65536, (H, W), dtype=np.uint16)
    twelve = RNG.integers(0, 4096, (H, W), dtype=np.uint16)
    twelve[0, 0] = 4095
    s, imgs = _read_images(tmp_path, "mcap", [_raw("mono16", full), _raw("mono16", full, big=True,
                                                                          pad=2)])
    np.testing.assert_array_equal(imgs[0], (full >> 8).astype(np.uint8))
    np.testing.assert_array_equal(imgs[1], (full >> 8).astype(np.uint8))
    # 12-bit data in a 16-bit container: the topic's first image fixes the shift at 4 bits
    s, imgs = _read_images(tmp_path, "ros2", [_raw("16UC1", twelve), _raw("mono16", twelve)])
    np.testing.assert_array_equal(imgs[0], (twelve >> 4).astype(np.uint8))
    np.testing.assert_array_equal(imgs[1], (twelve >> 4).astype(np.uint8))


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns(tmp_path, pattern):
    rgb = _smooth_rgb()
    chan = {"r": 0, "g": 1, "b": 2}
    mosaic = np.zeros((H, W), np.uint8)
    for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        mosaic[dy::2, dx::2] = rgb[dy::2, dx::2, chan[pattern[k]]]
    ref = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(float)
    s, imgs = _read_images(tmp_path, "ros1", [_raw(f"bayer_{pattern}8", mosaic)])
    err = np.abs(imgs[0].astype(float) - ref)[2:-2, 2:-2]
    assert err.mean() < 4.0, err.mean()
    # the wrong pattern (red and blue swapped) is clearly worse: the test can tell them apart
    swap = {"rggb": "bggr", "bggr": "rggb", "gbrg": "grbg", "grbg": "gbrg"}[pattern]
    wrong = C.decode_image(C.raw_payload(type("M", (), _raw(f"bayer_{swap}8", mosaic))()))
    assert np.abs(wrong.astype(float) - ref)[2:-2, 2:-2].mean() > 2 * err.mean()


def test_compressed_jpeg_png_and_undecodable(tmp_path):
    rgb = _smooth_rgb()
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    _, png = cv2.imencode(".png", bgr)
    _, png_gray = cv2.imencode(".png", gray)
    _, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
    msgs = [{"format": "png", "data": png.tobytes()},
            {"format": "rgb8; jpeg compressed bgr8", "data": jpg.tobytes()},
            {"format": "jpeg", "data": RNG.integers(0, 256, 500, dtype=np.uint8).tobytes()},
            {"format": "png", "data": png_gray.tobytes()},
            {"format": "jpeg", "data": b""}]
    s, imgs = _read_images(tmp_path, "mcap", msgs, msgtype=T.COMPRESSED)
    assert list(s.image_ok) == [True, True, False, True, False]
    assert imgs[2] is None and imgs[4] is None
    assert abs(int(imgs[0].astype(int).max() - gray.max())) <= 1
    np.testing.assert_allclose(imgs[0], gray, atol=1)      # lossless (gray formula rounding)
    np.testing.assert_array_equal(imgs[3], gray)
    assert np.abs(imgs[1].astype(float) - gray).mean() < 2.0  # JPEG q95
    assert s.stats["images_undecodable"] == 2
    assert sum("undecodable" in w for w in s.warnings) == 2   # one line per reason
    assert len(s.image_t) == 5 and s.image_shape == (H, W)


def test_reduce_at_decode(tmp_path):
    rgb = _smooth_rgb()
    _, jpg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]))
    s, imgs = _read_images(tmp_path, "mcap", [{"format": "jpeg", "data": jpg.tobytes()}],
                           msgtype=T.COMPRESSED, image_reduce=2)
    assert imgs[0].shape == (H // 2, W // 2) and s.image_reduce == 2
    s, imgs = _read_images(tmp_path, "mcap", [_raw("mono8", np.zeros((H, W), np.uint8))],
                           image_reduce=4)
    assert imgs[0].shape == (H // 4, W // 4)


def test_bad_raw_images_are_counted(tmp_path):
    ok = _raw("mono8", np.zeros((H, W), np.uint8))
    short = dict(ok, data=ok["data"][:100])
    weird = dict(ok, encoding="yuv422")
    s, imgs = _read_images(tmp_path, "mcap", [short, weird, ok])
    assert list(s.image_ok) == [False, False, True]
    assert any("yuv422" in w for w in s.warnings)


def test_sink_error_propagates_once(tmp_path):
    log = basic_log(n_img=8)
    p = write_log(tmp_path / "s.mcap", "mcap", log)
    calls = []

    def sink(i, t, im):
        calls.append(i)
        if i == 2:
            raise RuntimeError("sink failed")

    with pytest.raises(RuntimeError, match="sink failed"):
        read_survey(p, image_sink=sink)
    assert calls == [0, 1, 2]


def test_a_jpeg_whose_header_claims_a_sliver_is_refused():
    """A corrupted JPEG frame header (SOF0 height 60000, width 8): OpenCV decodes the sliver, the
    gate refuses it before a footprint 7500 times its width reaches the mosaic."""
    ok, buf = cv2.imencode(".jpg", RNG.integers(0, 256, (480, 640), dtype=np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5:sof + 9] = (60000).to_bytes(2, "big") + (8).to_bytes(2, "big")
    with pytest.raises(C.ImageError, match="8x60000 px is not a camera image"):
        C.decode_image(("compressed", "jpeg", np.frombuffer(bytes(data), np.uint8)))
    square = np.zeros(8 * 64, np.uint8)      # 8:1 exactly is still a camera (64 x 8 raw mono8)
    assert C.decode_image(("raw", "mono8", 8, 64, 64, False, square)).shape == (8, 64)
    with pytest.raises(C.ImageError, match="aspect ratio"):
        C.decode_image(("raw", "mono8", 2, 64, 64, False, np.zeros(128, np.uint8)))
