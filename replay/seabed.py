"""Procedural seabed texture and downward-camera image rendering (synthetic missions, tests).

World frame: local ENU, metres. The texture is a precomputed grey raster over
`bounds` = (x0, y0, x1, y1); raster row r, column c holds the seabed at
x = x0 + (c + 0.5) * res, y = y0 + (r + 0.5) * res (the raster is "y up" in rows;
that is internal, the camera convention below is what users rely on).

Camera convention (docs common.md / DESIGN.md): a downward camera whose image column
axis +u points along body +x (forward) and whose row axis +v points along body -y
(starboard, body FLU). The horizontal FOV spans the image width: the footprint width on
the seabed is C_thresh = 2 z tan(fov / 2), so metres per pixel = C_thresh / width.
The optical centre is the pixel centre ((W - 1) / 2, (H - 1) / 2). Consequently a
vehicle moving forward by dx metres moves image content by -dx / mpp pixels in u, and a
move to port (+y body) moves content by +dy / mpp pixels in v.

Texture: sum of band-limited value-noise octaves (sediment), rocks and pebbles with
shading and shadows, and sand ripples whose phase and amplitude are warped by
low-frequency noise (no global period, so no false matches between distant places).
Featureless rectangles are uniform sand: only a very low-amplitude, low-frequency shading,
blended into the surroundings over `edge_m`.

Everything is deterministic for a given seed, bounds, rectangles and resolution.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

Rect = tuple[float, float, float, float]

#: Largest raster the constructor accepts (pixels); ~4 bytes each while building.
MAX_RASTER_PIXELS = 60_000_000


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """Zero-mean, unit-std smooth noise with features about `cell_px` raster pixels wide."""
    h, w = shape
    gh = max(2, int(math.ceil(h / cell_px)) + 3)
    gw = max(2, int(math.ceil(w / cell_px)) + 3)
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    # Resize the coarse grid so that one grid cell spans cell_px output pixels, then crop:
    # bicubic interpolation of white noise is band-limited noise at that scale.
    big = cv2.resize(grid, (int(round(gw * cell_px)), int(round(gh * cell_px))),
                     interpolation=cv2.INTER_CUBIC)
    off_y = int(rng.integers(0, max(1, big.shape[0] - h + 1)))
    off_x = int(rng.integers(0, max(1, big.shape[1] - w + 1)))
    out = np.ascontiguousarray(big[off_y:off_y + h, off_x:off_x + w])
    if out.shape != (h, w):  # rounding guard
        out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    std = float(out.std()) or 1.0
    out -= float(out.mean())
    out /= std
    return out


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass
class Seabed:
    """A deterministic procedural seabed over `bounds` (ENU metres).

    Parameters
    ----------
    seed : RNG seed; same seed, bounds, featureless and resolution -> identical raster.
    bounds : (x0, y0, x1, y1) metres, ENU. Views outside are mirrored at the border
        (still textured, but pad the bounds by a footprint to avoid it).
    featureless : rectangles (x0, y0, x1, y1) metres rendered as smooth uniform sand.
    resolution_m : raster cell size, metres. Render at a working resolution no coarser
        than ~2.5x the image's metres per pixel for ORB-rich images.
    edge_m : width of the blend between texture and a featureless patch, metres.
    """

    seed: int
    bounds: Rect
    featureless: Sequence[Rect] = field(default_factory=tuple)
    resolution_m: float = 0.004
    edge_m: float = 0.15
    texture: np.ndarray = field(init=False, repr=False)  # float32 (rows, cols), grey 0..255

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = (float(v) for v in self.bounds)
        if not all(map(math.isfinite, (x0, y0, x1, y1))) or x1 <= x0 or y1 <= y0:
            raise ValueError(f"Seabed bounds must be finite with x0 < x1 and y0 < y1, got {self.bounds!r}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"Seabed resolution_m must be positive, got {self.resolution_m!r}")
        self.bounds = (x0, y0, x1, y1)
        rects = []
        for r in self.featureless:
            a, b, c, d = (float(v) for v in r)
            if not (c > a and d > b):
                raise ValueError(f"featureless rectangle must have X0 < X1 and Y0 < Y1, got {r!r}")
            rects.append((a, b, c, d))
        self.featureless = tuple(rects)
        cols = int(math.ceil((x1 - x0) / self.resolution_m))
        rows = int(math.ceil((y1 - y0) / self.resolution_m))
        if rows * cols > MAX_RASTER_PIXELS:
            raise ValueError(f"seabed raster of {cols}x{rows} cells exceeds {MAX_RASTER_PIXELS}: "
                             "use a coarser resolution_m or smaller bounds")
        self.texture = self._build(rows, cols)

    # -- construction ---------------------------------------------------------------
    def _build(self, rows: int, cols: int) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        res = self.resolution_m
        shape = (rows, cols)

        # Sediment: octaves from 0.6 m down to ~2 raster cells with a nearly flat spectrum, so the
        # scales ORB sees at typical working resolutions (5-40 px patches) all carry contrast.
        tex = np.zeros(shape, np.float32)
        scale_m = 0.6
        weight = 1.0
        while scale_m / res >= 1.8:
            tex += weight * _value_noise(rng, shape, scale_m / res)
            scale_m *= 0.5
            weight *= 0.9
        tex *= 16.0 / max(float(tex.std()), 1e-6)  # grey levels

        # Patchy sediment: a steep sigmoid of 6 cm noise gives sharp-edged, curved blotches
        # (corners for FAST at any orientation), their amplitude modulated at 1 m.
        blot = _value_noise(rng, shape, 0.06 / res)
        blot = np.tanh(2.5 * blot, out=blot)
        blot *= np.clip(0.6 + 0.4 * _value_noise(rng, shape, 1.0 / res), 0.1, 1.0) * 22.0
        tex += blot
        del blot

        # Sand ripples: ~9 cm wavelength, phase warped by 0.6 m noise (several radians), amplitude
        # modulated by 1.5 m noise so ripple fields come and go (no global period). Computed in
        # row blocks to keep peak memory near one float32 raster.
        wavelength = 0.09 * (0.85 + 0.3 * rng.random())
        theta = rng.uniform(0, math.pi)
        kx, ky = math.cos(theta) * 2 * math.pi / wavelength, math.sin(theta) * 2 * math.pi / wavelength
        warp = _value_noise(rng, shape, 0.6 / res) * 2.5
        amp = np.clip(_value_noise(rng, shape, 1.5 / res) * 0.7 + 0.1, 0.0, 1.0) * 16.0
        xs = (np.arange(cols, dtype=np.float32) + 0.5) * res
        for r0 in range(0, rows, 512):
            r1 = min(rows, r0 + 512)
            ys = ((np.arange(r0, r1, dtype=np.float32) + 0.5) * res)[:, None]
            phase = kx * xs[None, :] + ky * ys + warp[r0:r1]
            tex[r0:r1] += amp[r0:r1] * np.sin(phase)
        del warp, amp

        # Rocks (bright, with a shadow on the side away from the light) and gravel; counts are
        # proportional to the area so the density does not depend on the bounds.
        area = rows * cols * res * res
        light = np.array([math.cos(0.8), math.sin(0.8)])
        rocks = np.zeros(shape, np.float32)
        for count, rmin, rmax, bright in ((int(2.0 * area), 0.03, 0.12, 55.0),
                                          (int(70.0 * area), 0.004, 0.016, 55.0)):
            cx = rng.uniform(0, cols, count)
            cy = rng.uniform(0, rows, count)
            rad = rng.uniform(rmin, rmax, count) / res
            ecc = rng.uniform(0.5, 1.0, count)
            ang = rng.uniform(0, 180, count)
            val = rng.uniform(0.4, 1.0, count) * bright * rng.choice([1.0, -0.8], count, p=[0.7, 0.3])
            for i in range(count):
                axes = (max(1, int(round(rad[i]))), max(1, int(round(rad[i] * ecc[i]))))
                centre = (int(round(cx[i])), int(round(cy[i])))
                sh = (int(round(cx[i] - light[0] * rad[i] * 0.4)), int(round(cy[i] - light[1] * rad[i] * 0.4)))
                cv2.ellipse(rocks, sh, axes, float(ang[i]), 0, 360, -0.5 * abs(float(val[i])), -1, cv2.LINE_AA)
                cv2.ellipse(rocks, centre, axes, float(ang[i]), 0, 360, float(val[i]), -1, cv2.LINE_AA)
        tex += rocks
        del rocks

        tex += 120.0
        if self.featureless:
            self._apply_featureless(tex, rng)
        np.clip(tex, 0.0, 255.0, out=tex)
        return tex

    def _apply_featureless(self, tex: np.ndarray, rng: np.random.Generator) -> None:
        """Blend smooth sand into the rectangles: weight 1 inside, smoothstep over edge_m outside."""
        rows, cols = tex.shape
        res = self.resolution_m
        x0, y0 = self.bounds[0], self.bounds[1]
        # Sand: mean grey with +-~2 grey levels of 1.5 m shading: below any FAST threshold.
        sand = 128.0 + 2.0 * _value_noise(rng, tex.shape, 1.5 / res)
        xs = x0 + (np.arange(cols) + 0.5) * res
        ys = y0 + (np.arange(rows) + 0.5) * res
        weight = np.zeros(tex.shape, np.float32)
        edge = max(self.edge_m, 1e-9)
        for (a, b, c, d) in self.featureless:
            # Distance outside the rectangle along each axis (0 inside).
            dx = np.maximum(np.maximum(a - xs, xs - c), 0.0)
            dy = np.maximum(np.maximum(b - ys, ys - d), 0.0)
            wx = 1.0 - _smoothstep(dx / edge)
            wy = 1.0 - _smoothstep(dy / edge)
            np.maximum(weight, np.outer(wy, wx).astype(np.float32), out=weight)
        tex *= 1.0 - weight
        tex += weight * sand

    # -- queries --------------------------------------------------------------------
    def in_featureless(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """True where world point(s) (x, y) metres lie inside a featureless rectangle."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        out = np.zeros(np.broadcast(x, y).shape, bool)
        for (a, b, c, d) in self.featureless:
            out |= (x >= a) & (x <= c) & (y >= b) & (y <= d)
        return out


def metres_per_pixel(altitude: float, fov_rad: float, width: int) -> float:
    """Seabed metres per image pixel: C_thresh / width with C_thresh = 2 z tan(fov/2)."""
    return 2.0 * altitude * math.tan(fov_rad / 2.0) / width


def pixel_to_body(u: np.ndarray, v: np.ndarray, altitude: float, fov_rad: float,
                  width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame (FLU) seabed offsets (x forward, y left), metres, of image pixels (u, v)."""
    mpp = metres_per_pixel(altitude, fov_rad, width)
    bx = (np.asarray(u, float) - (width - 1) / 2.0) * mpp
    by = -(np.asarray(v, float) - (height - 1) / 2.0) * mpp
    return bx, by


def render_view(seabed: Seabed, x: float, y: float, yaw: float, altitude: float, fov_rad: float,
                width: int = 640, height: int = 480, noise_sigma: float = 1.5,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """Render the downward camera image at vehicle pose (x, y, yaw) (ENU m, rad CCW from east).

    Returns uint8 grey (height, width): +u along body forward, +v along body starboard,
    width spanning C_thresh = 2 altitude tan(fov/2). `noise_sigma` grey levels of Gaussian
    sensor noise are added when `rng` is given (none otherwise), so renders are reproducible.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not (altitude > 0 and 0 < fov_rad < math.pi):
        raise ValueError(f"altitude must be > 0 and fov in (0, pi), got {altitude!r}, {fov_rad!r}")
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    bx, by = pixel_to_body(u[None, :], v[:, None], altitude, fov_rad, width, height)
    c, s = math.cos(yaw), math.sin(yaw)
    wx = x + c * bx - s * by
    wy = y + s * bx + c * by
    res = seabed.resolution_m
    x0, y0 = seabed.bounds[0], seabed.bounds[1]
    map_x = ((wx - x0) / res - 0.5).astype(np.float32)
    map_y = ((wy - y0) / res - 0.5).astype(np.float32)
    mpp = metres_per_pixel(altitude, fov_rad, width)
    src = seabed.texture
    if mpp > 1.5 * res:
        # Minification: pre-blur so remap's bilinear sampling does not alias.
        sigma = 0.45 * mpp / res
        x_lo, x_hi = int(max(0, map_x.min() - 4 * sigma - 2)), int(min(src.shape[1], map_x.max() + 4 * sigma + 3))
        y_lo, y_hi = int(max(0, map_y.min() - 4 * sigma - 2)), int(min(src.shape[0], map_y.max() + 4 * sigma + 3))
        if x_hi > x_lo and y_hi > y_lo:
            src = cv2.GaussianBlur(src[y_lo:y_hi, x_lo:x_hi], (0, 0), sigma)
            map_x -= x_lo
            map_y -= y_lo
    img = cv2.remap(src, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    if rng is not None and noise_sigma > 0:
        img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
