"""Decoding images for the mosaic at about its resolution (JPEG's reduced decoding).

A JPEG decoded with cv2.IMREAD_REDUCED_GRAYSCALE_k (k = 2, 4, 8) gives ceil(W / k) x
ceil(H / k) pixels, each the mean of a k x k block (for k = 8 the DC coefficient of the DCT
block, no inverse transform), several times faster than a full decode. The reduced image
still spans the footprint, so replay.mosaic.placement places it with its own size; when W is
a multiple of k its pixel centres fall exactly on the full image's (k u + (k - 1) / 2).
"""
from __future__ import annotations

import cv2
import numpy as np

_FLAGS = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
          4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


def reduction_for(width_px: int, footprint_m: float, resolution_m: float) -> int:
    """Largest k in (1, 2, 4, 8) whose reduced pixels, footprint_m / (width_px / k) metres, are
    no coarser than the mosaic's resolution_m (so the mosaic still reduces, never enlarges)."""
    k = 1
    while k < 8 and footprint_m * (2 * k) / width_px <= resolution_m:
        k *= 2
    return k


def decode_reduced(buf: bytes | bytearray | memoryview | np.ndarray, k: int) -> np.ndarray | None:
    """Grey uint8 image decoded at 1/k size (k in 1, 2, 4, 8); None if it cannot be decoded.
    Non-JPEG formats are decoded whole and then reduced by OpenCV in the same call."""
    arr = np.frombuffer(buf, np.uint8) if not isinstance(buf, np.ndarray) else buf.reshape(-1)
    if arr.size == 0:
        return None
    try:
        return cv2.imdecode(arr, _FLAGS[int(k)])
    except cv2.error:
        return None
