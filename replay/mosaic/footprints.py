"""Footprints of nodes as polygons on the seabed (ENU metres), e.g. to mark featureless images.

A footprint is the oriented rectangle an image covers: C_thresh = 2 z tan(fov / 2) wide
across the image width and C_thresh x H / W long across its height, centred below the vehicle,
turned by yaw + mount yaw (replay.mosaic.placement). Outer corners, pixel edges included.
"""
from __future__ import annotations

import numpy as np

from .placement import footprint_corners, image_to_world


def footprint_polygons(poses: np.ndarray, depth_m: np.ndarray | float, fov_rad: float,
                       image_size: tuple[int, int], mount_yaw_rad: float = 0.0) -> np.ndarray:
    """(n, 4, 2) ENU metres: footprint corners of each pose (x, y, yaw) (image top-left,
    top-right, bottom-right, bottom-left), for a scene depth per pose or one for all.
    Poses or depths that are not finite give NaN corners."""
    p = np.asarray(poses, float).reshape(-1, 3)
    z = np.broadcast_to(np.asarray(depth_m, float), (len(p),))
    out = np.full((len(p), 4, 2), np.nan)
    for k, (pose, depth) in enumerate(zip(p, z)):
        if np.all(np.isfinite(pose)) and np.isfinite(depth) and depth > 0:
            out[k] = footprint_corners(image_to_world(pose, float(depth), fov_rad, image_size, mount_yaw_rad),
                                       image_size)
    return out
