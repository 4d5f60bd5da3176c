"""The mosaic's pixel lattice and its tiling, anchored at the local ENU origin.

Global mosaic pixel (col, row) has its centre at

    x = (col + 0.5) r,    y = -(row + 0.5) r        (ENU metres, r = resolution_m),

so columns run east and rows run south (north up, as a picture and a GeoTIFF world file
expect), and the lattice does not depend on which images arrive first: a tiled mosaic and an
untiled one share every pixel. Tile (tc, tr) holds the global pixels with
col in [tc T, (tc + 1) T) and row in [tr T, (tr + 1) T), T = tile_px; indices may be negative.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MosaicGrid:
    """resolution_m : metres per mosaic pixel (square). tile_px : tile side, pixels."""

    resolution_m: float = 0.015
    tile_px: int = 512

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"mosaic resolution must be a positive number of metres per pixel, "
                             f"got {self.resolution_m!r}")
        if int(self.tile_px) != self.tile_px or self.tile_px < 16:
            raise ValueError(f"mosaic tile size must be an integer of at least 16 pixels, got {self.tile_px!r}")

    def world_to_pixel(self) -> np.ndarray:
        """(2, 3) affine: ENU metres -> global mosaic pixel (col, row), fractional."""
        r = self.resolution_m
        return np.array([[1.0 / r, 0.0, -0.5], [0.0, -1.0 / r, -0.5]])

    def pixel_to_world(self) -> np.ndarray:
        """(2, 3) affine: global mosaic pixel (col, row) -> ENU metres of its centre."""
        r = self.resolution_m
        return np.array([[r, 0.0, 0.5 * r], [0.0, -r, -0.5 * r]])

    def tile_range(self, col0: float, row0: float, col1: float, row1: float) -> tuple[range, range]:
        """Tile columns and rows touched by the global pixel box [col0, col1] x [row0, row1]."""
        t = self.tile_px
        return (range(math.floor(col0 / t), math.floor(col1 / t) + 1),
                range(math.floor(row0 / t), math.floor(row1 / t) + 1))
