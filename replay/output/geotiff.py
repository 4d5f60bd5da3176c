"""The mosaic as a GeoTIFF in the local UTM zone (EPSG 326xx / 327xx), north up in the grid.

The mosaic is north up in the local ENU frame (true north). Grid north differs by the
meridian convergence (`replay.geo.utm`), so the picture is resampled into the grid: each
output pixel's centre (UTM) is taken back to local ENU through the inverse of the fitted
affine map (rotation by the convergence, the point scale factor, the translation) and read from
the mosaic, grey bilinear, alpha nearest (0 = not seen, outside too). Output pixels are the
mosaic's metres per pixel in grid metres times the scale factor, so the resolution is kept.

File: 8-bit grey + unassociated alpha (ExtraSamples 2), tiled 256 x 256, deflate-compressed,
written by tifffile with the GeoTIFF tags: ModelPixelScale (33550), ModelTiepoint (33922, the
top-left corner of the top-left pixel, PixelIsArea) and the GeoKeyDirectory (34735:
projected, EPSG code, metres). GDAL, rasterio and QGIS read it at its place.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..geo.reference import GeoReference
from ..mosaic.export import MosaicPicture
from .files import write_atomic

TILE = 256
#: GeoKey ids and values (GeoTIFF 1.1): model type, raster type, projected CRS, linear units.
GT_MODEL_TYPE, GT_RASTER_TYPE, PROJECTED_CRS, PROJ_LINEAR_UNITS = 1024, 1025, 3072, 3076
MODEL_PROJECTED, RASTER_PIXEL_IS_AREA, LINEAR_METRE = 1, 1, 9001


def geo_keys(epsg: int) -> tuple[int, ...]:
    """The GeoKeyDirectory of a projected CRS by EPSG code (header, then sorted keys)."""
    keys = [(GT_MODEL_TYPE, 0, 1, MODEL_PROJECTED), (GT_RASTER_TYPE, 0, 1, RASTER_PIXEL_IS_AREA),
            (PROJECTED_CRS, 0, 1, int(epsg)), (PROJ_LINEAR_UNITS, 0, 1, LINEAR_METRE)]
    return (1, 1, 0, len(keys), *(v for k in keys for v in k))


def grid_raster(picture: MosaicPicture, geo: GeoReference) -> tuple[np.ndarray, dict]:
    """(H, W, 2) uint8 grey + alpha resampled into the UTM grid, and its georeferencing:
    pixel size (m), top-left corner (easting, northing), EPSG, the convergence and the
    affine fit's residual."""
    assert geo.origin is not None and geo.grid is not None
    h, w = picture.gray.shape
    m = picture.metres_per_pixel
    left, right, bottom, top = picture.world.extent(w, h)
    aff = geo.grid.enu_affine(geo.origin, (left, bottom, right, top))
    cx, cy = np.array([left, right, right, left]), np.array([top, top, bottom, bottom])
    ce, cn = aff.apply(cx, cy)
    s = m * aff.scale
    e0, n1 = math.floor(ce.min() / s) * s, math.ceil(cn.max() / s) * s
    out_w, out_h = int(math.ceil((ce.max() - e0) / s)), int(math.ceil((n1 - cn.min()) / s))
    inv = np.linalg.inv(aff.matrix)
    # output (u, v) -> grid (E, N) -> ENU (x, y) -> mosaic (col, row), all affine: one 2 x 3 map
    to_grid = np.array([[s, 0.0, e0 + 0.5 * s], [0.0, -s, n1 - 0.5 * s]])
    to_enu = inv @ np.hstack([to_grid[:, :2], (to_grid[:, 2] - aff.offset)[:, None]])
    wf = picture.world
    to_px = np.array([[1 / m, 0.0, -wf.x_top_left_m / m], [0.0, -1 / m, wf.y_top_left_m / m]])
    full = to_px[:, :2] @ to_enu
    full[:, 2] += to_px[:, 2]
    gray, alpha = warp_blocks(picture, full, out_w, out_h)
    info = {"epsg": geo.grid.epsg, "crs": geo.grid.name, "pixel_size_m": s, "width": out_w, "height": out_h,
            "top_left_easting_m": e0, "top_left_northing_m": n1, "rotation_deg": aff.rotation_deg,
            "scale_factor": aff.scale, "affine_residual_m": aff.max_residual_m,
            "resampling": "grey bilinear, alpha nearest, from the local ENU mosaic rotated by the meridian "
                          "convergence into grid north"}
    return np.dstack([gray, alpha]), info


#: Output block side for the resampling (OpenCV's remap takes at most 32767 pixels a side).
BLOCK = 4096


def warp_blocks(picture: MosaicPicture, full: np.ndarray, out_w: int, out_h: int) -> tuple[np.ndarray, np.ndarray]:
    """Grey (bilinear) and alpha (nearest) of the output raster, whose pixel (u, v) reads the
    mosaic at full @ [u, v, 1], block by block."""
    gray = np.zeros((out_h, out_w), np.uint8)
    alpha = np.zeros((out_h, out_w), np.uint8)
    flags = cv2.WARP_INVERSE_MAP
    for v0 in range(0, out_h, BLOCK):
        for u0 in range(0, out_w, BLOCK):
            m = full.copy()
            m[:, 2] += full[:, 0] * u0 + full[:, 1] * v0        # the block's own origin
            size = (min(BLOCK, out_w - u0), min(BLOCK, out_h - v0))
            g = cv2.warpAffine(picture.gray, m, size, flags=cv2.INTER_LINEAR | flags, borderValue=0)
            a = cv2.warpAffine(picture.alpha, m, size, flags=cv2.INTER_NEAREST | flags, borderValue=0)
            g[a == 0] = 0
            gray[v0:v0 + size[1], u0:u0 + size[0]] = g
            alpha[v0:v0 + size[1], u0:u0 + size[0]] = a
    return gray, alpha


def write_geotiff(path: str | Path, picture: MosaicPicture, geo: GeoReference) -> dict:
    """Write the mosaic as a GeoTIFF (module docstring), atomically; returns its report block."""
    import tifffile

    raster, info = grid_raster(picture, geo)
    s = info["pixel_size_m"]
    tags = [(33550, "d", 3, (s, s, 0.0), False),
            (33922, "d", 6, (0.0, 0.0, 0.0, info["top_left_easting_m"], info["top_left_northing_m"], 0.0), False),
            (34735, "H", len(geo_keys(info["epsg"])), geo_keys(info["epsg"]), False)]
    tile = (TILE, TILE)

    def write(tmp: Path) -> None:
        tifffile.imwrite(tmp, raster, photometric="minisblack", planarconfig="contig", extrasamples=("unassalpha",),
                         tile=tile, compression="zlib", extratags=tags, software="survey-replay",
                         description=f"survey-replay mosaic, {info['crs']}")

    write_atomic(path, write)
    return {**info, "path": str(path), "tiled": list(tile), "compression": "deflate", "alpha": "band 2"}
