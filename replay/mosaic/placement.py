"""Where a downward camera image lies on the seabed plane: pixel (u, v) -> local ENU metres.

Frames and units: world = local ENU, metres, yaw in radians counter-clockwise from east.
Image pixels: u to the right (columns), v down (rows), origin at the centre of the top-left
pixel, so pixel k covers [k - 0.5, k + 0.5].

Camera convention (the project's, replay.sim.seabed.render_view): with mount yaw 0, image +u
points along body forward (+x, FLU) and image +v along body starboard (-y). The horizontal
field of view spans the image width, so the footprint is C_thresh = 2 z tan(fov / 2) wide
(crlb.sensors.SensorModel.c_thresh) and one pixel is m = C_thresh / W metres on the seabed,
in both directions (square pixels). The optical axis meets the seabed at the image centre
c = ((W - 1) / 2, (H - 1) / 2), directly below the vehicle position.

Derivation. Body-frame offset of pixel (u, v): b = m (u - c_u, -(v - c_v)) (forward, left).
A camera mounted with yaw psi (image +u rotated by psi from body forward, CCW seen from
above, about the vertical through the vehicle position) has its image axes rotated by psi in
the body frame, so b_body = R(psi) b. The world point is p + R(yaw) R(psi) b = p + R(yaw + psi) b:

    [x]   [ m cos a    m sin a ] [u - c_u]   [x_p]
    [y] = [ m sin a   -m cos a ] [v - c_v] + [y_p],     a = yaw + psi.

The linear part has determinant -m^2: the image is a mirror image of the seabed seen from
above (v down, y up), which is why the ENU picture needs no extra flip.
"""
from __future__ import annotations

import math

import numpy as np


def footprint_width_m(depth_m: float, fov_rad: float) -> float:
    """Width of the footprint on the seabed, C_thresh = 2 z tan(fov / 2), metres."""
    if not (math.isfinite(depth_m) and depth_m > 0 and 0 < fov_rad < math.pi):
        raise ValueError(f"scene depth must be > 0 m and FOV in (0, pi) rad, got {depth_m!r}, {fov_rad!r}")
    return 2.0 * depth_m * math.tan(fov_rad / 2.0)


def image_to_world(pose: np.ndarray | tuple[float, float, float], depth_m: float, fov_rad: float,
                   image_size: tuple[int, int], mount_yaw_rad: float = 0.0) -> np.ndarray:
    """(2, 3) affine A with [x, y] = A @ [u, v, 1]: image pixel -> seabed ENU metres.

    pose : (x, y, yaw) of the vehicle, ENU metres and radians.
    depth_m : scene depth z (altitude above the seabed), metres.
    fov_rad : horizontal field of view across the image width, radians.
    image_size : (width, height) of the image being placed, pixels (a downscaled image has
        its own size: the footprint always spans its width).
    mount_yaw_rad : rotation of image +u from body forward, radians (0: the project's convention).
    """
    w, h = int(image_size[0]), int(image_size[1])
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {w}x{h}")
    x, y, yaw = (float(v) for v in pose)
    m = footprint_width_m(depth_m, fov_rad) / w
    a = yaw + float(mount_yaw_rad)
    c, s = math.cos(a), math.sin(a)
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    return np.array([[m * c, m * s, x - m * (c * cu + s * cv)],
                     [m * s, -m * c, y - m * (s * cu - c * cv)]])


def pixel_to_world(u: np.ndarray | float, v: np.ndarray | float, pose: np.ndarray | tuple[float, float, float],
                   depth_m: float, fov_rad: float, image_size: tuple[int, int],
                   mount_yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """ENU metres (x, y) of image pixels (u, v) (arrays broadcast); see `image_to_world`."""
    a = image_to_world(pose, depth_m, fov_rad, image_size, mount_yaw_rad)
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    return a[0, 0] * u + a[0, 1] * v + a[0, 2], a[1, 0] * u + a[1, 1] * v + a[1, 2]


def world_to_image(affine: np.ndarray) -> np.ndarray:
    """(2, 3) inverse of an image -> world affine: ENU metres -> image pixels."""
    a = np.asarray(affine, float)
    lin = np.linalg.inv(a[:, :2])
    return np.hstack([lin, -(lin @ a[:, 2])[:, None]])


def footprint_corners(affine: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(4, 2) ENU metres of the outer corners of an image's footprint (pixel edges, not
    pixel centres): top-left, top-right, bottom-right, bottom-left of the image."""
    w, h = int(image_size[0]), int(image_size[1])
    uv = np.array([[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [w - 0.5, h - 0.5, 1.0], [-0.5, h - 0.5, 1.0]])
    return uv @ np.asarray(affine, float).T
