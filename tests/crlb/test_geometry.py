"""crlb.geometry against hand-derived cases."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crlb.geometry import (
    arc_length,
    body_to_world,
    oriented_box,
    path_length,
    points_in_convex_polygon,
    rotation,
    world_to_body,
    wrap_angle,
)


def test_path_length() -> None:
    assert path_length(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    np.testing.assert_allclose(arc_length(np.array([[0, 0], [3, 4], [3, 5]])), [0, 5, 6])
    assert path_length(np.zeros((1, 2))) == 0.0 and len(arc_length(np.zeros((0, 2)))) == 0


def test_wrap_angle() -> None:
    np.testing.assert_allclose(wrap_angle(np.array([0.0, 3 * math.pi / 2, -3 * math.pi / 2, 7.0])),
                               [0.0, -math.pi / 2, math.pi / 2, 7.0 - 2 * math.pi])
    assert float(wrap_angle(math.pi)) == pytest.approx(math.pi)


def test_body_world_rotation() -> None:
    # heading north (yaw pi/2): body forward is world north, body left is world west
    np.testing.assert_allclose(body_to_world(np.array([1.0, 0.0]), math.pi / 2), [0, 1], atol=1e-15)
    np.testing.assert_allclose(body_to_world(np.array([0.0, 1.0]), math.pi / 2), [-1, 0], atol=1e-15)
    rng = np.random.default_rng(0)
    v, yaw = rng.normal(size=(20, 2)), rng.uniform(-4, 4, 20)
    np.testing.assert_allclose(world_to_body(body_to_world(v, yaw), yaw), v, atol=1e-12)
    np.testing.assert_allclose(np.einsum("kab,kb->ka", rotation(yaw), v), body_to_world(v, yaw), atol=1e-12)


def test_oriented_box_and_containment() -> None:
    axis = np.array([1.0, 1.0]) / math.sqrt(2)
    pts = np.array([[0.0, 0.0], [2.0, 2.0], [1.0, 1.2]])
    box = oriented_box(pts, axis, pad_m=0.1)
    # along the diagonal the box is |(2,2)| + 2 * pad long; across, the spread of (1, 1.2) + 2 pad
    assert np.linalg.norm(box[1] - box[0]) == pytest.approx(2 * math.sqrt(2) + 0.2)
    assert np.linalg.norm(box[3] - box[0]) == pytest.approx(0.2 / math.sqrt(2) + 0.2)
    assert points_in_convex_polygon(pts, box).all()
    # corners of the axis-aligned bounding box (0,0)-(2,2) off the diagonal are outside
    assert not points_in_convex_polygon(np.array([[2.0, 0.0], [0.0, 2.0]]), box).any()
