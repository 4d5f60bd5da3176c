"""Coverage holidays: seabed inside the planned area that no image footprint covers.

A raster in the pattern frame (u along the tracklines, v across), cells of `cell_m`: the
planned bands are filled, every footprint (oriented rectangle, ENU) is filled over them
(sub-cell accurate edges), and what is planned but not covered is opened by one cell (slivers
narrower than about two cells, rounding between touching footprints, are not holidays) and
split into 8-connected regions. A region of at least `min_area_m2` is a holiday: its area
(cells x cell area), its outline (the region's outer contour, ENU, counter-clockwise), its
centroid and its bounding box. Local ENU metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .planned_area import PlannedArea

#: The raster's cap (cells): the cell grows beyond it rather than the memory.
MAX_CELLS = 40_000_000
SUBPIXEL_BITS = 4


@dataclass(frozen=True)
class Holiday:
    """One coverage holiday: outline (k, 2) ENU m counter-clockwise, area m^2, centroid (2,) m,
    bbox (x0, y0, x1, y1) m."""

    outline_m: np.ndarray
    area_m2: float
    centroid_m: np.ndarray
    bbox_m: tuple[float, float, float, float]

    def as_dict(self) -> dict:
        return {"area_m2": round(self.area_m2, 6), "centroid_m": [round(float(v), 6) for v in self.centroid_m],
                "bbox_m": [round(float(v), 6) for v in self.bbox_m],
                "outline_m": np.round(self.outline_m, 6).tolist()}


@dataclass(frozen=True)
class _Raster:
    u0: float
    v0: float
    cell: float
    shape: tuple[int, int]          # rows (v), cols (u)

    def pixels(self, area: PlannedArea, xy: np.ndarray) -> np.ndarray:
        """(k, 2) fractional (col, row) of ENU points (cell centres at integers)."""
        u, v = xy @ area.axis, xy @ area.cross
        return np.column_stack([(u - self.u0) / self.cell - 0.5, (v - self.v0) / self.cell - 0.5])

    def to_enu(self, area: PlannedArea, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return area.to_enu(self.u0 + (np.asarray(cols, float) + 0.5) * self.cell,
                           self.v0 + (np.asarray(rows, float) + 0.5) * self.cell)


def _raster(area: PlannedArea, cell_m: float) -> _Raster:
    b = area.bands
    u0, u1, v0, v1 = b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max()
    cell = max(cell_m, float(np.sqrt((u1 - u0) * (v1 - v0) / MAX_CELLS)))
    return _Raster(float(u0), float(v0), cell, (int(np.ceil((v1 - v0) / cell)) + 1, int(np.ceil((u1 - u0) / cell)) + 1))


def _fill(mask: np.ndarray, pts: np.ndarray) -> None:
    scale = 1 << SUBPIXEL_BITS
    cv2.fillPoly(mask, [np.round(pts * scale).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)


def coverage_masks(area: PlannedArea, footprints: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray, _Raster]:
    """(planned, covered) uint8 masks of the raster, and the raster."""
    r = _raster(area, cell_m)
    planned = np.zeros(r.shape, np.uint8)
    for u0, u1, v0, v1 in area.bands:
        c0, c1 = int(round((u0 - r.u0) / r.cell)), int(round((u1 - r.u0) / r.cell))
        r0, r1 = int(round((v0 - r.v0) / r.cell)), int(round((v1 - r.v0) / r.cell))
        planned[r0:r1, c0:c1] = 1
    covered = np.zeros(r.shape, np.uint8)
    for fp in np.asarray(footprints, float):
        if np.all(np.isfinite(fp)):
            _fill(covered, r.pixels(area, fp))
    return planned, covered, r


def find_holidays(area: PlannedArea, footprints: np.ndarray, cell_m: float, min_area_m2: float) -> list[Holiday]:
    """The holidays of the planned area under footprints (n, 4, 2) ENU m (module docstring),
    largest first."""
    planned, covered, r = coverage_masks(area, footprints, cell_m)
    gap = cv2.morphologyEx(planned & (1 - covered), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(gap, connectivity=8)
    out = []
    for k in range(1, count):
        area_m2 = float(stats[k, cv2.CC_STAT_AREA]) * r.cell ** 2
        if area_m2 < min_area_m2:
            continue
        contours, _ = cv2.findContours((labels == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = max(contours, key=len).reshape(-1, 2)
        ring = r.to_enu(area, c[:, 0], c[:, 1])
        if len(ring) >= 3 and _signed_area(ring) < 0:
            ring = ring[::-1]
        cen = r.to_enu(area, np.array([centroids[k, 0]]), np.array([centroids[k, 1]]))[0]
        lo, hi = ring.min(axis=0), ring.max(axis=0)
        out.append(Holiday(ring, area_m2, cen, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))))
    out.sort(key=lambda h: -h.area_m2)
    return out


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
