"""The mosaic in a Rerun recording, under the 2-D map layers.

Two forms, one entity per tile under `world/mosaic` (static), in world coordinates (local ENU
metres, the frame the map layers are logged in):

- "image" (default), for the project's Spatial2DView maps: each tile an rr.EncodedImage
  (grey + alpha PNG, unseen pixels transparent) with draw order MOSAIC_DRAW_ORDER, below
  every default 2-D layer (images -10, boxes 10, lines 20, points 30), and an rr.Transform3D
  scaling its pixels to metres and moving it to its place. Image pixel (u, v) covers
  [u, u + 1] x [v, v + 1] in the image's space, so with translation (x_west, y_south) and
  scale s the rows must run northwards: the texture is the tile flipped upside down.
- "mesh", for a Spatial3DView seen from above: each tile an rr.Mesh3D quad at z = z_m
  (slightly below 0, where the map layers lie) with the tile as albedo texture. Texture
  coordinates (0, 0) are the texture's top-left pixel, here the tile's north-west corner.

Tiles are cut to the part that was seen and reduced by a power of two if the whole mosaic
would exceed `max_pixels` (replay.mosaic.export.reduction_factor), keeping the recording small.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .export import encode_png, reduce_block, reduction_factor
from .grid import MosaicGrid
from .tilestore import TileStore

if TYPE_CHECKING:
    from .stage import Mosaic

#: Draw order of the mosaic tiles in 2-D views: under everything the viewer draws by default.
MOSAIC_DRAW_ORDER = -100.0
#: Default cap on the recorded mosaic, pixels (PNG-compressed, about 1 byte each for texture).
RECORDING_MAX_PIXELS = 16_000_000


def _reduced(store: TileStore, key: tuple[int, int], k: int, rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray]:
    tile = store.read(key)
    return reduce_block(np.asarray(tile[0, rows, cols]), np.asarray(tile[1, rows, cols]), k)


def _tiles(store: TileStore, grid: MosaicGrid, k: int):
    """(key, x_west, y_south, metres per px, grey, alpha) of each tile's seen part, reduced by
    k, rows north first. Each tile carries one more column and row from its east and south
    neighbours: the viewer anti-aliases a quad's edges, so tiles that only met edge to edge
    would show a hairline seam; overlapping by one pixel hides it."""
    t, r = grid.tile_px, grid.resolution_m
    n = t // k
    everything = slice(None)
    for (tc, tr), tile in store.items():
        gray = np.zeros((n + 1, n + 1), np.uint8)
        alpha = np.zeros((n + 1, n + 1), np.uint8)
        gray[:n, :n], alpha[:n, :n] = reduce_block(np.asarray(tile[0]), np.asarray(tile[1]), k)
        if (tc + 1, tr) in store:
            gray[:n, n:], alpha[:n, n:] = _reduced(store, (tc + 1, tr), k, everything, slice(0, k))
        if (tc, tr + 1) in store:
            gray[n:, :n], alpha[n:, :n] = _reduced(store, (tc, tr + 1), k, slice(0, k), everything)
        if (tc + 1, tr + 1) in store:
            gray[n:, n:], alpha[n:, n:] = _reduced(store, (tc + 1, tr + 1), k, slice(0, k), slice(0, k))
        rows = np.flatnonzero(alpha[:n, :n].any(axis=1))
        if not len(rows):
            continue
        cols = np.flatnonzero(alpha[:n, :n].any(axis=0))
        r0, r1, c0, c1 = rows[0], rows[-1] + 2, cols[0], cols[-1] + 2      # + the overlap
        s = r * k
        # Global pixel (col, row) spans x in [col r, (col + 1) r], y in [-(row + 1) r, -row r].
        x_west = (tc * t + c0 * k) * r
        y_south = -(tr * t + r1 * k) * r
        yield (tc, tr), x_west, y_south, s, gray[r0:r1, c0:c1], alpha[r0:r1, c0:c1]


def log_mosaic(rec: Any, mosaic: Mosaic, entity: str = "world/mosaic",
               form: Literal["image", "mesh"] = "image", max_pixels: int = RECORDING_MAX_PIXELS,
               z_m: float = -0.01) -> int:
    """Log a Mosaic's tiles to the rerun.RecordingStream `rec` (static) under `entity`.
    Returns the number of tiles logged (0 if nothing was seen)."""
    import rerun as rr

    store, grid, bbox = mosaic.canvas.store, mosaic.grid, mosaic.bbox
    if bbox is None:
        return 0
    k = reduction_factor(bbox[2] - bbox[0], bbox[3] - bbox[1], grid.tile_px, max_pixels)
    n = 0
    for (tc, tr), x0, y0, s, gray, alpha in _tiles(store, grid, k):
        path = f"{entity}/tile_{tc}_{tr}"
        h, w = gray.shape
        if form == "image":
            rec.log(path, rr.Transform3D(translation=[x0, y0, 0.0], scale=[s, s, 1.0]),
                    rr.EncodedImage(contents=encode_png(gray[::-1], alpha[::-1]), media_type="image/png",
                                    draw_order=MOSAIC_DRAW_ORDER), static=True)
        elif form == "mesh":
            x1, y1 = x0 + w * s, y0 + h * s
            rec.log(path, rr.Mesh3D(
                vertex_positions=[[x0, y0, z_m], [x1, y0, z_m], [x1, y1, z_m], [x0, y1, z_m]],
                triangle_indices=[[0, 1, 2], [0, 2, 3]],
                vertex_normals=[[0.0, 0.0, 1.0]] * 4,
                vertex_texcoords=[[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
                albedo_texture=np.dstack([gray, gray, gray, alpha])), static=True)
        else:
            raise ValueError(f"mosaic form must be 'image' or 'mesh', got {form!r}")
        n += 1
    return n


def log_footprints(rec: Any, entity: str, polygons: np.ndarray,
                   color: tuple[int, int, int, int] = (230, 60, 60, 255), radius_m: float = 0.006) -> None:
    """Closed outlines of footprint polygons (n, 4, 2) ENU metres (e.g. the featureless nodes')
    as one LineStrips2D, static; polygons with NaN corners are left out."""
    import rerun as rr

    p = np.asarray(polygons, float).reshape(-1, 4, 2)
    p = p[np.all(np.isfinite(p), axis=(1, 2))]
    if not len(p):
        return
    strips = np.concatenate([p, p[:, :1]], axis=1)
    rec.log(entity, rr.LineStrips2D(list(strips), colors=[color], radii=radius_m), static=True)
