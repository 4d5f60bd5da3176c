"""Reduced JPEG decoding: the right factor for a resolution, block means, placement unchanged."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from replay.mosaic.decode import decode_reduced, reduction_for


def test_reduction_for() -> None:
    # 640 px over 1.092 m: 1.7 mm pixels; /8 -> 13.6 mm <= 15 mm; /4 -> 6.8 mm for 1 cm.
    assert reduction_for(640, 1.092, 0.015) == 8
    assert reduction_for(640, 1.092, 0.010) == 4
    assert reduction_for(640, 1.092, 0.001) == 1
    assert reduction_for(4000, 1.092, 0.5) == 8        # never beyond 8


def test_decode_reduced_is_block_means() -> None:
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320)).astype(np.uint8), (0, 0), 3)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    for k in (1, 2, 4, 8):
        out = decode_reduced(buf.tobytes(), k)
        assert out is not None and out.shape == (240 // k, 320 // k)
        means = img.reshape(240 // k, k, 320 // k, k).mean(axis=(1, 3))
        assert np.abs(out - means).mean() < 2.0          # JPEG q95 error, a grey level or so
    assert decode_reduced(b"", 4) is None
    assert decode_reduced(b"not an image", 4) is None
    with pytest.raises(KeyError):
        decode_reduced(buf, 3)
