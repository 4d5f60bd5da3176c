"""The ORB features of one image: the record the extractor makes (`features`), the store keeps
(`store`) and matching reads.

Units: keypoints are in WORKING pixels (the image after the one downscale to the extractor's
`working_width`), u to the right, v down, origin at the centre of the top-left pixel. Because
the camera's horizontal footprint spans the image width (C_thresh, docs/camera.md), one
footprint diameter is `size[0]` working pixels whatever the camera's native resolution.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImageFeatures:
    """ORB features of one image.

    keypoints : (k, 2) float32 working pixels (u right, v down).
    descriptors : (k, 32) uint8 ORB descriptors (row i describes keypoint i).
    size : (width, height) of the working image, pixels; (0, 0) if unreadable.
    original_size : (width, height) of the input image, pixels; (0, 0) if unreadable.
    density : feature-density score in [0, 1] (see `FeatureExtractor.density`).
    ok : False when the image was missing, unreadable, too small or corrupt.
    octaves : (k,) int8 ORB pyramid level of each keypoint, ascending (keypoints are
        stored sorted by level), or None if unknown.
    responses : (k,) float32 ORB (Harris) corner response of each keypoint, or None.
    """

    keypoints: np.ndarray
    descriptors: np.ndarray
    size: tuple[int, int]
    original_size: tuple[int, int]
    density: float
    ok: bool
    octaves: np.ndarray | None = None
    responses: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of keypoints."""
        return int(len(self.keypoints))

    @property
    def nbytes(self) -> int:
        return int(self.keypoints.nbytes + self.descriptors.nbytes
                   + sum(0 if a is None else a.nbytes for a in (self.octaves, self.responses)))

    @staticmethod
    def empty(original_size: tuple[int, int] = (0, 0), size: tuple[int, int] = (0, 0),
              ok: bool = False) -> ImageFeatures:
        """Zero features (a failed, blank or featureless image)."""
        return ImageFeatures(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8),
                             size, original_size, 0.0, ok, np.zeros(0, np.int8),
                             np.zeros(0, np.float32))
