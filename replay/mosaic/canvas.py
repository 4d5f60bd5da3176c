"""Compositing images onto the tiled mosaic: downscale, warp, feathered "over" blend.

An image arrives with its placement, the affine A (image pixel -> ENU metres) of
replay.mosaic.placement. It is first reduced with cv2.INTER_AREA to about the mosaic
resolution (never enlarged); the reduced image still spans the same footprint, so its affine
is A composed with the pixel-centre map u = s_x (u' + 0.5) - 0.5, v = s_y (v' + 0.5) - 0.5
(s = original / reduced size per axis). One cv2.warpAffine (bilinear, inverse map computed
here in float64) resamples it onto the mosaic lattice over its footprint's box, and each tile
the footprint touches blends its slice of that patch (so the tiling cannot change a pixel).

Blending. Each image carries a feathered weight a(u, v) = min(1, d / f): d is the distance of
the pixel centre from the nearest image edge (pixels), f = feather x the shorter side. Image
and weight are warped premultiplied, (a I, a), with zero outside the footprint: the
interpolated colour (a I) / a is then a weighted mean of image pixels only (no dark rim at
the edge), and a falls to 0 across the footprint's boundary pixel (anti-aliased coverage).
The new layer goes "over" the tile (Porter-Duff, straight colour C and weight W):

    W' = a + (1 - a) W,        C' = (a I + (1 - a) W C) / W'.

Inside an image (a = 1) the newest image replaces what was there (latest on top); over its
feathered border of width f it fades into the older images, so seams are soft; where nothing
was seen before (W = 0) the new colour is taken whole whatever a is, so the survey's outer
edge keeps its true grey and only its weight W is soft. W > 0 marks what was seen.
C and W are stored as uint8 (W x 255, at least 1 where a layer had any weight).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..vision.features import to_gray8
from .grid import MosaicGrid
from .tilestore import TileStore

#: Layer weights below this are treated as "not touched" (avoids 0/0 and specks).
_MIN_WEIGHT = 1e-4


def feather_weights(width: int, height: int, feather: float) -> np.ndarray:
    """(height, width) float32 weights min(1, d / f), d = distance of each pixel centre to the
    nearest image edge in pixels (0.5 for edge pixels), f = max(1, feather * min(width, height))."""
    f = max(1.0, float(feather) * min(width, height))
    du = np.minimum(np.arange(width) + 0.5, width - 0.5 - np.arange(width))
    dv = np.minimum(np.arange(height) + 0.5, height - 0.5 - np.arange(height))
    d = np.minimum(dv[:, None], du[None, :])
    return np.minimum(1.0, d / f).astype(np.float32)


class MosaicCanvas:
    """A mosaic being built image by image.

    grid : lattice and tile size (MosaicGrid). feather : width of the soft border of each
    image as a fraction of its shorter side (0.15: about 12 cm of a 0.8 m footprint).
    max_live_tiles, spill_dir : see TileStore (memory is about max_live_tiles x 2 T^2 bytes).
    """

    def __init__(self, grid: MosaicGrid = MosaicGrid(), feather: float = 0.15, max_live_tiles: int = 8,
                 spill_dir: str | Path | None = None) -> None:
        if not 0 <= feather <= 0.5:
            raise ValueError(f"feather must be a fraction in [0, 0.5] of the image's shorter side, got {feather!r}")
        self.grid = grid
        self.feather = float(feather)
        self.store = TileStore(grid.tile_px, max_live_tiles, spill_dir)
        self.n_added = 0
        self.n_skipped = 0
        #: Global pixel box (col0, row0, col1, row1), half-open, of every pixel given weight.
        self.bbox: tuple[int, int, int, int] | None = None
        self._weights: dict[tuple[int, int], np.ndarray] = {}

    # -- input ------------------------------------------------------------------------
    def reduce(self, image: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The image reduced (INTER_AREA) to about the mosaic resolution, and its affine
        (reduced pixel -> ENU metres). Images already at or coarser than the mosaic's
        resolution are returned as they are."""
        a = np.asarray(affine, float)
        h, w = image.shape[:2]
        mpp = math.sqrt(abs(np.linalg.det(a[:, :2])))        # metres per input pixel
        k = mpp / self.grid.resolution_m                     # reduced px per input px
        if k >= 1.0:
            return image, a
        w2, h2 = max(1, int(round(w * k))), max(1, int(round(h * k)))
        small = cv2.resize(image, (w2, h2), interpolation=cv2.INTER_AREA)
        sx, sy = w / w2, h / h2
        s = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        return small, a @ s

    @staticmethod
    def prepare(image: np.ndarray | None) -> np.ndarray | None:
        """The image as uint8 grey (replay.vision.features.to_gray8), or None if there is no
        usable image (None, empty, not an image array)."""
        if image is None:
            return None
        try:
            img = to_gray8(image)
        except (ValueError, TypeError, cv2.error):
            return None
        return img if img.size > 0 else None

    def add(self, image: np.ndarray | None, affine: np.ndarray) -> bool:
        """Composite one image (grey/colour array of any depth; None or empty: skipped and
        counted) placed by `affine` (2, 3), input image pixel -> ENU metres. True if drawn."""
        img = self.prepare(image)
        if img is None:
            self.n_skipped += 1
            return False
        self.composite(*self.reduce(img, affine))
        return True

    # -- compositing ----------------------------------------------------------------------
    def _feather(self, w: int, h: int) -> np.ndarray:
        key = (w, h)
        wt = self._weights.get(key)
        if wt is None:
            if len(self._weights) > 16:
                self._weights.clear()
            wt = self._weights[key] = feather_weights(w, h, self.feather)
        return wt

    def composite(self, small: np.ndarray, affine: np.ndarray) -> None:
        """Blend an already reduced uint8 grey image whose pixels map to ENU metres by `affine`."""
        self.n_added += 1
        h, w = small.shape
        g = self.grid
        t = g.tile_px
        to_px = g.world_to_pixel()
        m = to_px[:, :2] @ affine[:, :2]
        m = np.hstack([m, (to_px[:, :2] @ affine[:, 2] + to_px[:, 2])[:, None]])  # image px -> global px
        corners = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [w - 0.5, h - 0.5, 1], [-0.5, h - 0.5, 1]]) @ m.T
        # Global pixels whose centres can get weight: within half a pixel of the footprint.
        c0, r0 = (int(v) for v in np.floor(corners.min(axis=0) - 0.5))
        c1, r1 = (int(v) + 1 for v in np.ceil(corners.max(axis=0) + 0.5))
        # One warp per image onto the global lattice over the footprint's box (dst -> src map
        # computed in float64); tiles then take slices, so the tiling cannot change a pixel.
        inv = np.linalg.inv(m[:, :2])
        minv = np.hstack([inv, (inv @ (np.array([c0, r0], float) - m[:, 2]))[:, None]])
        wt = self._feather(w, h)
        layer = np.dstack([wt * small, wt])                  # premultiplied (a I, a), float32
        warped = cv2.warpAffine(layer, minv, (c1 - c0, r1 - r0),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cols, rows = g.tile_range(c0, r0, c1 - 1, r1 - 1)
        for tr in rows:
            for tc in cols:
                # Part of this tile inside the box, tile-local [x0, x1) x [y0, y1).
                x0, x1 = max(c0 - tc * t, 0), min(c1 - tc * t, t)
                y0, y1 = max(r0 - tr * t, 0), min(r1 - tr * t, t)
                if x1 <= x0 or y1 <= y0:
                    continue
                px, py = tc * t + x0 - c0, tr * t + y0 - r0        # same part in the patch
                self._blend(warped[py:py + y1 - y0, px:px + x1 - x0], (tc, tr), x0, y0)

    def _blend(self, warped: np.ndarray, key: tuple[int, int], x0: int, y0: int) -> None:
        a = warped[:, :, 1]
        touched = a > _MIN_WEIGHT
        rows_hit = np.flatnonzero(touched.any(axis=1))
        if len(rows_hit) == 0:
            return
        cols_hit = np.flatnonzero(touched.any(axis=0))
        ra, rb = int(rows_hit[0]), int(rows_hit[-1]) + 1
        ca, cb = int(cols_hit[0]), int(cols_hit[-1]) + 1
        a = a[ra:rb, ca:cb]
        pc = warped[ra:rb, ca:cb, 0]
        touched = touched[ra:rb, ca:cb]
        tile = self.store.get(key)
        ys, xs = slice(y0 + ra, y0 + rb), slice(x0 + ca, x0 + cb)
        c_old = tile[0, ys, xs]
        w_old = tile[1, ys, xs]
        keep = (1.0 - a) * w_old * np.float32(1.0 / 255.0)
        w_new = a + keep
        num = pc + keep * c_old
        c_new = np.divide(num, w_new, out=np.zeros_like(num), where=touched)
        c8 = np.clip(np.rint(c_new), 0, 255).astype(np.uint8)
        w8 = np.clip(np.rint(w_new * 255.0), 1, 255).astype(np.uint8)
        np.copyto(c_old, c8, where=touched)
        np.copyto(w_old, w8, where=touched)
        t = self.grid.tile_px
        gc, gr = key[0] * t + x0, key[1] * t + y0
        box = (gc + ca, gr + ra, gc + cb, gr + rb)
        if self.bbox is None:
            self.bbox = box
        else:
            b = self.bbox
            self.bbox = (min(b[0], box[0]), min(b[1], box[1]), max(b[2], box[2]), max(b[3], box[3]))

    def close(self) -> None:
        """Release the tiles and their temporary directory."""
        self.store.close()
