"""Planar geometry shared by the model and the tools.

Frames: the world is a local ENU frame (x east, y north, metres) and a heading is a
yaw in radians counter-clockwise from east. The body frame is FLU (x forward, y left):
a body vector b is seen in the world as R(yaw) b, with R the rotation by yaw.

- `wrap_angle`: angles to (-pi, pi].
- `rotation`, `body_to_world`, `world_to_body`: the body <-> world rotation.
- `arc_length`, `path_length`: distance along a polyline, metres.
- `oriented_box`, `points_in_convex_polygon`: boxes aligned with a survey's
  tracklines (a featureless region on a diagonal track is a rotated box, not an
  axis-aligned one).
"""
from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles (rad) wrapped to (-pi, pi], same shape (a 0-d array for a scalar)."""
    a = np.asarray(angle, dtype=float)
    return np.arctan2(np.sin(a), np.cos(a))


def rotation(yaw: np.ndarray | float) -> np.ndarray:
    """(..., 2, 2) rotation matrices body -> world for yaw (rad, ENU, CCW from east)."""
    y = np.asarray(yaw, dtype=float)
    c, s = np.cos(y), np.sin(y)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def body_to_world(body_xy: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """(..., 2) world (ENU) vectors of body-frame (FLU) vectors `body_xy` at heading yaw."""
    b = np.asarray(body_xy, dtype=float)
    y = np.asarray(yaw, dtype=float)
    c, s = np.cos(y), np.sin(y)
    return np.stack([c * b[..., 0] - s * b[..., 1], s * b[..., 0] + c * b[..., 1]], axis=-1)


def world_to_body(world_xy: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """(..., 2) body-frame (FLU: forward, left) components of world vectors at heading yaw."""
    w = np.asarray(world_xy, dtype=float)
    y = np.asarray(yaw, dtype=float)
    c, s = np.cos(y), np.sin(y)
    return np.stack([c * w[..., 0] + s * w[..., 1], -s * w[..., 0] + c * w[..., 1]], axis=-1)


def arc_length(points: np.ndarray) -> np.ndarray:
    """(n,) distance along the polyline through `points` (n, 2+) from its first vertex, metres."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through `points` (n, 2+), metres (0 for fewer than two)."""
    s = arc_length(points)
    return float(s[-1]) if len(s) > 1 else 0.0


def oriented_box(points: np.ndarray, axis: np.ndarray, pad_m: float = 0.0) -> np.ndarray:
    """(4, 2) corners (counter-clockwise) of the smallest box aligned with `axis` (a 2-vector,
    e.g. a survey's trackline direction) that holds `points` (n, 2+) padded by pad_m metres."""
    p = np.asarray(points, dtype=float)[:, :2]
    a = np.asarray(axis, dtype=float)[:2]
    a = a / np.linalg.norm(a)
    c = np.array([-a[1], a[0]])
    u, v = p @ a, p @ c
    u0, u1 = u.min() - pad_m, u.max() + pad_m
    v0, v1 = v.min() - pad_m, v.max() + pad_m
    return np.array([u0 * a + v0 * c, u1 * a + v0 * c, u1 * a + v1 * c, u0 * a + v1 * c])


def points_in_convex_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(n,) bool: points (n, 2+) inside or on the convex polygon (k, 2) with vertices in
    counter-clockwise order (as `oriented_box` returns them)."""
    p = np.asarray(points, dtype=float)[:, :2]
    q = np.asarray(polygon, dtype=float)[:, :2]
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    edge = np.roll(q, -1, axis=0) - q                      # (k, 2)
    rel = p[:, None, :] - q[None, :, :]                    # (n, k, 2)
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    scale = np.linalg.norm(edge, axis=1).max() if len(edge) else 1.0
    return np.all(cross >= -1e-12 * scale * scale, axis=1)
