"""The mosaic as one picture: assembled from tiles, optionally reduced, with a world file.

Assembly crops the tiles to the box of pixels that were seen. If that picture would exceed
`max_pixels`, it is reduced by the smallest power of two k that fits (k must divide the tile
size, so every output pixel comes from one tile): each output pixel is the k x k block's
weight-averaged grey (sum W C / sum W) and mean weight, i.e. the premultiplied average, so
unseen pixels do not darken the seen ones. The result's metres per pixel is k times the
mosaic's.

World file (.pgw, ESRI/GeoTIFF convention), six lines A, D, B, E, C, F with
x = A col + B row + C, y = D col + E row + F for output pixel (col, row):
A = metres per pixel, D = B = 0 (north up), E = -metres per pixel, and (C, F) the local ENU
coordinates (metres) of the centre of the top-left pixel. Output pixel (p, q) covers global
mosaic pixels [c0 + k p, c0 + k (p + 1)) x [r0 + k q, ...), whose centre is
x = r (c0 + k p + k / 2), y = -r (r0 + k q + k / 2) (replay.mosaic.grid), so
C = r (c0 + k / 2), F = -r (r0 + k / 2).
"""
from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..output.files import write_atomic
from .grid import MosaicGrid
from .tilestore import TileStore

#: Default cap on the assembled picture (pixels): 2 bytes each while assembling (grey + alpha).
MAX_PIXELS = 40_000_000


@dataclass(frozen=True)
class WorldFile:
    """Georeferencing of a north-up picture in the local ENU frame (metres)."""

    metres_per_pixel: float
    x_top_left_m: float     # centre of the top-left pixel
    y_top_left_m: float

    def pixel_to_world(self, col: np.ndarray | float, row: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """ENU metres of picture pixel centres (col, row)."""
        return (self.x_top_left_m + self.metres_per_pixel * np.asarray(col, float),
                self.y_top_left_m - self.metres_per_pixel * np.asarray(row, float))

    def world_to_pixel(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Fractional picture pixel (col, row) of ENU points (metres)."""
        return ((np.asarray(x, float) - self.x_top_left_m) / self.metres_per_pixel,
                (self.y_top_left_m - np.asarray(y, float)) / self.metres_per_pixel)

    def extent(self, width: int, height: int) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) outer edges in ENU metres, as matplotlib's imshow takes."""
        m = self.metres_per_pixel
        left, top = self.x_top_left_m - 0.5 * m, self.y_top_left_m + 0.5 * m
        return left, left + width * m, top - height * m, top

    def text(self) -> str:
        """The six lines of a .pgw file."""
        m = self.metres_per_pixel
        return "".join(f"{v!r}\n" for v in (m, 0.0, 0.0, -m, self.x_top_left_m, self.y_top_left_m))

    @staticmethod
    def parse(text: str) -> WorldFile:
        """Read a north-up world file (rotation terms must be 0, pixels square)."""
        a, d, b, e, c, f = (float(v) for v in text.split())
        if d != 0 or b != 0 or not math.isclose(a, -e, rel_tol=1e-9) or a <= 0:
            raise ValueError("not a north-up world file with square pixels")
        return WorldFile(a, c, f)


@dataclass(frozen=True)
class MosaicPicture:
    """An assembled mosaic: grey (H, W) uint8, alpha (H, W) uint8 (0 = not seen), its world
    file, and the reduction factor k from the mosaic's own resolution (1 = full)."""

    gray: np.ndarray
    alpha: np.ndarray
    world: WorldFile
    reduction: int

    @property
    def metres_per_pixel(self) -> float:
        return self.world.metres_per_pixel


def reduction_factor(width: int, height: int, tile_px: int, max_pixels: int) -> int:
    """Smallest power of two k dividing tile_px with ceil(W / k) ceil(H / k) <= max_pixels."""
    k = 1
    while math.ceil(width / k) * math.ceil(height / k) > max_pixels:
        k *= 2
        if tile_px % k:
            raise ValueError(f"a mosaic of {width}x{height} pixels does not fit in {max_pixels} pixels "
                             f"with tiles of {tile_px} px; use a coarser mosaic resolution")
    return k


def reduce_block(gray: np.ndarray, weight: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k x k block means of a grey + weight pair whose sides are multiples of k: grey weighted
    by the weight (sum W C / sum W, 0 where nothing was seen), weight plain (at least 1 where
    any pixel of the block was seen, so 'seen' survives the reduction). uint8 in and out."""
    if k == 1:
        return gray, weight
    bh, bw = gray.shape[0] // k, gray.shape[1] // k
    wf = weight.astype(np.float32).reshape(bh, k, bw, k)
    wsum = wf.sum(axis=(1, 3))
    csum = (gray.astype(np.float32).reshape(bh, k, bw, k) * wf).sum(axis=(1, 3))
    g = np.divide(csum, wsum, out=np.zeros_like(csum), where=wsum > 0)
    a = np.where(wsum > 0, np.clip(np.rint(wsum / (k * k)), 1, 255), 0)
    return np.clip(np.rint(g), 0, 255).astype(np.uint8), a.astype(np.uint8)


def assemble(store: TileStore, grid: MosaicGrid, bbox: tuple[int, int, int, int] | None,
             max_pixels: int = MAX_PIXELS) -> MosaicPicture | None:
    """The picture of the seen box `bbox` (global pixels, half-open), reduced to fit
    `max_pixels`; None if nothing was seen. Reads the tiles one at a time."""
    if bbox is None:
        return None
    t = grid.tile_px
    col0, row0, col1, row1 = bbox
    k = reduction_factor(col1 - col0, row1 - row0, t, max_pixels)
    # Align the crop to the k lattice so each output pixel is one whole k x k block.
    col0, row0 = k * (col0 // k), k * (row0 // k)
    col1, row1 = k * -(-col1 // k), k * -(-row1 // k)
    out_w, out_h = (col1 - col0) // k, (row1 - row0) // k
    gray = np.zeros((out_h, out_w), np.uint8)
    alpha = np.zeros((out_h, out_w), np.uint8)
    for (tc, tr), tile in store.items():
        # Intersection of the tile with the crop, global pixels.
        gx0, gx1 = max(col0, tc * t), min(col1, (tc + 1) * t)
        gy0, gy1 = max(row0, tr * t), min(row1, (tr + 1) * t)
        if gx1 <= gx0 or gy1 <= gy0:
            continue
        c = tile[0, gy0 - tr * t:gy1 - tr * t, gx0 - tc * t:gx1 - tc * t]
        w = tile[1, gy0 - tr * t:gy1 - tr * t, gx0 - tc * t:gx1 - tc * t]
        ox, oy = (gx0 - col0) // k, (gy0 - row0) // k
        g, a = reduce_block(c, w, k)
        gray[oy:oy + g.shape[0], ox:ox + g.shape[1]] = g
        alpha[oy:oy + a.shape[0], ox:ox + a.shape[1]] = a
    r = grid.resolution_m
    world = WorldFile(r * k, r * (col0 + 0.5 * k), -r * (row0 + 0.5 * k))
    return MosaicPicture(gray, alpha, world, k)


def world_file_path(png_path: str | os.PathLike) -> Path:
    """The world file beside a picture: LOG.mosaic.png -> LOG.mosaic.pgw."""
    return Path(png_path).with_suffix(".pgw")


def encode_png(gray: np.ndarray, alpha: np.ndarray) -> bytes:
    """Grey + alpha PNG bytes. Pillow: OpenCV writes only 1-, 3- and 4-channel PNG. zlib level
    1: about 4x faster than level 6 for files about 8 % larger on seabed texture."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.dstack([gray, alpha])).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def write_picture(png_path: str | os.PathLike, picture: MosaicPicture) -> tuple[Path, Path]:
    """Write the picture as a grey + alpha PNG and its .pgw world file, each atomically.
    Returns both paths. Raises replay.errors.OutputError if they cannot be written."""
    png_path = Path(png_path)
    write_atomic(png_path, encode_png(picture.gray, picture.alpha))
    pgw = write_atomic(world_file_path(png_path), picture.world.text())
    return png_path, pgw
