"""Footprint polygons: oriented rectangles C_thresh x C_thresh H / W at the node poses."""
from __future__ import annotations

import math

import numpy as np
import pytest

from replay.mosaic.footprints import footprint_polygons
from replay.mosaic.placement import pixel_to_world

FOV = math.radians(40)


def test_polygons_are_the_outer_image_corners() -> None:
    poses = np.array([[1.0, 2.0, 0.0], [-3.0, 0.5, 2.0], [np.nan, 0.0, 0.0]])
    depth = np.array([1.5, 2.0, 1.5])
    poly = footprint_polygons(poses, depth, FOV, (640, 480), mount_yaw_rad=0.25)
    assert poly.shape == (3, 4, 2) and np.isnan(poly[2]).all()
    for k in range(2):
        x, y = pixel_to_world(np.array([-0.5, 639.5, 639.5, -0.5]), np.array([-0.5, -0.5, 479.5, 479.5]),
                              poses[k], depth[k], FOV, (640, 480), 0.25)
        assert poly[k] == pytest.approx(np.column_stack([x, y]))
        # Hand check: sides C and 0.75 C, centred on the node.
        c = 2 * depth[k] * math.tan(FOV / 2)
        side = np.linalg.norm(np.diff(np.vstack([poly[k], poly[k][:1]]), axis=0), axis=1)
        assert side == pytest.approx([c, 0.75 * c, c, 0.75 * c])
        assert poly[k].mean(axis=0) == pytest.approx(poses[k, :2])


def test_yaw_zero_axes() -> None:
    """Yaw 0: the image's top edge (v = -0.5) is the port (north) side, its right edge (u = W)
    the forward (east) side."""
    poly = footprint_polygons(np.array([[0.0, 0.0, 0.0]]), 1.0, FOV, (100, 50))[0]
    c = 2 * math.tan(FOV / 2)
    assert poly == pytest.approx(np.array([[-c / 2, c / 4], [c / 2, c / 4], [c / 2, -c / 4], [-c / 2, -c / 4]]))
