"""The coverage stage: every readable image's footprint on the seabed, the planned area of the
flown pattern and its holidays (`replay.coverage`). Footprints are placed as the mosaic places
the images: at the SLAM poses, with each node's altitude (the scene depth where unknown)."""
from __future__ import annotations

import numpy as np

from crlb import estimate_pattern

from ..mosaic import footprint_polygons
from .holidays import find_holidays
from .planned_area import across_swath, planned_area
from .result import Coverage

#: Raster cell of the holiday search, as a fraction of C_thresh (2 cm at 1.1 m).
CELL_FRACTION = 1.0 / 50
#: A holiday is at least this fraction of one image footprint's area.
MIN_AREA_FRACTION = 0.02


def coverage_of(states: np.ndarray, altitude: np.ndarray, readable: np.ndarray, fov_rad: float,
                image_shape: tuple[int, int] | None, mount_yaw_rad: float, scene_depth_m: float,
                c_thresh_m: float) -> Coverage:
    """Footprints, planned area and holidays of a flown survey. states (n, 3) ENU m, rad;
    altitude (n,) m (NaN: unknown); readable (n,) bool; image_shape (H, W) px (None: no images)."""
    n = len(states)
    if image_shape is None:
        return Coverage(np.full((n, 4, 2), np.nan), None, (), 0.0, 0.0, "no images were read (navigation only)")
    depth = np.where(np.isfinite(altitude) & (altitude > 0), altitude, scene_depth_m)
    fps = footprint_polygons(states, depth, fov_rad, (image_shape[1], image_shape[0]), mount_yaw_rad)
    fps[~np.asarray(readable, bool)] = np.nan
    pattern = estimate_pattern(states[:, :2])
    area = planned_area(pattern, states[:, :2], across_swath(fps, pattern.cross))
    cell = c_thresh_m * CELL_FRACTION
    min_area = MIN_AREA_FRACTION * c_thresh_m ** 2 * image_shape[0] / image_shape[1]
    if area is None:
        why = ("the flown track is not a boustrophedon (" + "; ".join(pattern.notes) + "): no planned area to check"
               if pattern.kind != "boustrophedon" else "no image footprint to measure the swath")
        return Coverage(fps, None, (), cell, min_area, why)
    holidays = tuple(find_holidays(area, fps, cell, min_area))
    warn: tuple[str, ...] = ()
    if holidays:
        total = sum(h.area_m2 for h in holidays)
        warn = (f"coverage: {len(holidays)} holiday(s), {total:.2f} m^2 of the planned {area.area_m2:.1f} m^2 not "
                "imaged; the re-plan passes over them",)
    return Coverage(fps, area, holidays, cell, min_area, None, warn)
