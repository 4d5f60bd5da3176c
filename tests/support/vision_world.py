"""Test images for the vision tests, independent of replay.sim.seabed: a cv2 noise texture
over the world plane, viewed through cv2.warpAffine following the camera convention
(docs/camera.md): +u = body forward, +v = body starboard, width = C_thresh, centre at
((W-1)/2, (H-1)/2)."""
from __future__ import annotations

import math

import cv2
import numpy as np


class NoiseWorld:
    """Grey texture over [x0, x0 + cols*res] x [y0, y0 + rows*res] (ENU m); raster rows go with +y.
    Pixels inside `flat` rectangles (x0, y0, x1, y1) are smooth (featureless)."""

    def __init__(self, seed: int, bounds=(-2.0, -2.0, 6.0, 6.0), res: float = 0.0025, flat=()):
        rng = np.random.default_rng(seed)
        self.x0, self.y0 = bounds[0], bounds[1]
        self.res = res
        cols = int(math.ceil((bounds[2] - bounds[0]) / res))
        rows = int(math.ceil((bounds[3] - bounds[1]) / res))
        tex = np.zeros((rows, cols), np.float32)
        for sigma_px, w in ((1.5, 1.0), (4.0, 1.0), (12.0, 0.7)):
            n = cv2.GaussianBlur(rng.standard_normal((rows, cols)).astype(np.float32), (0, 0), sigma_px)
            tex += w * n / n.std()
        tex = 128 + 40 * tex / tex.std()
        xs = self.x0 + (np.arange(cols) + 0.5) * res
        ys = self.y0 + (np.arange(rows) + 0.5) * res
        for (a, b, c, d) in flat:
            inside = ((ys >= b) & (ys <= d))[:, None] & ((xs >= a) & (xs <= c))[None, :]
            tex[inside] = 128.0
        self.flat = tuple(flat)
        self.tex = np.clip(tex, 0, 255).astype(np.uint8)

    def view(self, x: float, y: float, yaw: float, c_thresh: float, width: int = 640, height: int = 480,
             noise: float = 1.5, rng: np.random.Generator | None = None) -> np.ndarray:
        m_img = c_thresh / width
        c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        flip = np.diag([1.0, -1.0])
        lin = rot @ flip * (m_img / self.res)                      # dst px -> src px
        off = (np.array([x - self.x0, y - self.y0]) / self.res - 0.5) - lin @ c
        M = np.hstack([lin, off[:, None]])
        img = cv2.warpAffine(self.tex, M, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT_101)
        if rng is not None and noise > 0:
            img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        return img
