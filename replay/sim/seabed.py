"""Procedural seabed texture and downward-camera image rendering (synthetic missions, tests).

World frame: local ENU, metres. The texture is a precomputed grey raster over
`bounds` = (x0, y0, x1, y1); raster row r, column c holds the seabed at
x = x0 + (c + 0.5) * res, y = y0 + (r + 0.5) * res (the raster is "y up" in rows;
that is internal, the camera convention below is what users rely on).

Camera convention (docs/camera.md): a downward camera whose image column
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
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

Rect = tuple[float, float, float, float]

#: Largest raster the constructor accepts (cells, one byte each).
MAX_RASTER_PIXELS = 150_000_000
#: Rows built at a time: peak memory while building is the uint8 raster plus a few float32 blocks.
_BLOCK_ROWS = 256


def _cubic_noise_std() -> float:
    """Std of bicubic-interpolated unit white noise (OpenCV's kernel, a = -0.75), averaged over
    the sub-pixel phase: sqrt of (mean_t sum_i w_i(t)^2)^2 for the separable 2D kernel."""
    a = -0.75
    t = (np.arange(4096) + 0.5) / 4096
    d = np.stack([1 + t, t, 1 - t, 2 - t])          # distances to the 4 taps
    w = np.where(d <= 1, (a + 2) * d ** 3 - (a + 3) * d ** 2 + 1,
                 a * d ** 3 - 5 * a * d ** 2 + 8 * a * d - 4 * a)
    return float((w ** 2).sum(axis=0).mean())


_NOISE_STD = _cubic_noise_std()


class _Noise:
    """Band-limited value noise with features about `cell_px` raster cells wide, zero mean and
    unit standard deviation (in expectation): a coarse grid of white noise upsampled by an
    integer factor with bicubic interpolation (separable cv2.resize, y then x), rendered block
    by block so no full-size temporary exists. A random integer offset sets the phase."""

    def __init__(self, rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> None:
        rows, cols = shape
        self.cell = max(2, int(round(cell_px)))
        c = self.cell
        self.gh = int(math.ceil(rows / c)) + 6
        self.gw = int(math.ceil(cols / c)) + 6
        self.grid = rng.standard_normal((self.gh, self.gw)).astype(np.float32)
        self.oy, self.ox = (int(v) for v in rng.integers(2 * c, 3 * c, 2))
        self.cols = cols

    def block(self, r0: int, r1: int) -> np.ndarray:
        """Rows r0..r1 as float32 (r1 - r0, cols)."""
        c = self.cell
        a, b = r0 + self.oy, r1 + self.oy            # rows of the (virtual) full upsampled field
        g0 = max(0, a // c - 2)
        g1 = min(self.gh, -(-b // c) + 2)
        col = cv2.resize(self.grid[g0:g1], (self.gw, (g1 - g0) * c), interpolation=cv2.INTER_CUBIC)
        rows = col[a - g0 * c:b - g0 * c]
        full = cv2.resize(rows, (self.gw * c, b - a), interpolation=cv2.INTER_CUBIC)
        out = full[:, self.ox:self.ox + self.cols]
        out = out * (1.0 / _NOISE_STD)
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
    resolution_m : raster cell size, metres. Keep it no coarser than ~2.5x the image's
        metres per pixel for ORB-rich images (texture scales are fixed in metres).
    edge_m : width of the blend between texture and a featureless patch, metres.

    `texture` is the uint8 raster (rows = y, cols = x), one byte per cell.
    """

    seed: int
    bounds: Rect
    featureless: Sequence[Rect] = field(default_factory=tuple)
    resolution_m: float = 0.004
    edge_m: float = 0.15
    texture: np.ndarray = field(init=False, repr=False)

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
            if not (all(map(math.isfinite, (a, b, c, d))) and c > a and d > b):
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
        """Draw every random quantity first (fixed order), then render the rows in blocks into
        the uint8 raster; the result does not depend on the block size."""
        rng = np.random.default_rng(self.seed)
        res = self.resolution_m
        shape = (rows, cols)

        # Sediment: octaves from 0.6 m down to ~2 raster cells with a nearly flat spectrum, so the
        # scales ORB sees at typical working resolutions (5-40 px patches) all carry contrast.
        octaves: list[tuple[float, _Noise]] = []
        scale_m, weight = 0.6, 1.0
        while scale_m / res >= 1.8:
            octaves.append((weight, _Noise(rng, shape, scale_m / res)))
            scale_m *= 0.5
            weight *= 0.9
        gain = 16.0 / math.sqrt(sum(w * w for w, _ in octaves) or 1.0)   # 16 grey levels std

        # Patchy sediment: a steep sigmoid of 6 cm noise gives sharp-edged, curved blotches
        # (corners for FAST at any orientation), their amplitude modulated at 1 m.
        blot = _Noise(rng, shape, 0.06 / res)
        blot_mod = _Noise(rng, shape, 1.0 / res)

        # Sand ripples: ~9 cm wavelength, phase warped by 0.6 m noise (several radians), amplitude
        # modulated by 1.5 m noise so ripple fields come and go (no global period).
        wavelength = 0.09 * (0.85 + 0.3 * rng.random())
        theta = rng.uniform(0, math.pi)
        kx, ky = math.cos(theta) * 2 * math.pi / wavelength, math.sin(theta) * 2 * math.pi / wavelength
        warp = _Noise(rng, shape, 0.6 / res)
        ripple_amp = _Noise(rng, shape, 1.5 / res)

        # Rocks (bright, with a shadow on the side away from the light) and gravel; counts are
        # proportional to the area so the density does not depend on the bounds.
        area = rows * cols * res * res
        parts = []
        for count, rmin, rmax, bright in ((int(2.0 * area), 0.03, 0.12, 55.0),
                                          (int(70.0 * area), 0.004, 0.016, 55.0)):
            parts.append((rng.uniform(0, cols, count), rng.uniform(0, rows, count),
                          rng.uniform(rmin, rmax, count) / res, rng.uniform(0.5, 1.0, count),
                          rng.uniform(0, 180, count),
                          rng.uniform(0.4, 1.0, count) * bright * rng.choice([1.0, -0.8], count, p=[0.7, 0.3])))
        cx, cy, rad, ecc, ang, val = (np.concatenate(k) for k in zip(*parts))
        sand = _Noise(rng, shape, 1.5 / res) if self.featureless else None

        tex = np.empty(shape, np.uint8)
        xs = (np.arange(cols, dtype=np.float32) + 0.5) * res
        lx, ly = math.cos(0.8), math.sin(0.8)       # light direction; shadows fall opposite
        reach = rad * 1.5 + 3.0                      # rock + shadow extent, cells
        ax_a = np.maximum(1, np.rint(rad)).astype(int).tolist()
        ax_b = np.maximum(1, np.rint(rad * ecc)).astype(int).tolist()
        ccx, ccy = np.rint(cx).astype(int).tolist(), np.rint(cy).astype(int).tolist()
        scx = np.rint(cx - lx * rad * 0.4).astype(int).tolist()
        scy = np.rint(cy - ly * rad * 0.4).astype(int).tolist()
        ang_l, val_l = ang.tolist(), val.tolist()
        for r0 in range(0, rows, _BLOCK_ROWS):
            r1 = min(rows, r0 + _BLOCK_ROWS)
            blk = np.zeros((r1 - r0, cols), np.float32)
            for w, noise in octaves:
                blk += (w * gain) * noise.block(r0, r1)
            b = np.tanh(2.5 * blot.block(r0, r1))
            b *= np.clip(0.6 + 0.4 * blot_mod.block(r0, r1), 0.1, 1.0) * 22.0
            blk += b
            ys = ((np.arange(r0, r1, dtype=np.float32) + 0.5) * res)[:, None]
            phase = kx * xs[None, :] + ky * ys + 2.5 * warp.block(r0, r1)
            blk += np.clip(0.7 * ripple_amp.block(r0, r1) + 0.1, 0.0, 1.0) * 16.0 * np.sin(phase)
            # Rocks touching this block, in their global order (same result for any block size).
            for i in np.flatnonzero((cy + reach >= r0) & (cy - reach < r1)).tolist():
                _add_rock(blk, (scx[i], scy[i] - r0), (ccx[i], ccy[i] - r0), (ax_a[i], ax_b[i]), ang_l[i], val_l[i])
            blk += 120.0
            if sand is not None:
                self._apply_featureless(blk, r0, r1, sand)
            np.clip(blk, 0.0, 255.0, out=blk)
            tex[r0:r1] = np.rint(blk)
        return tex

    def _apply_featureless(self, blk: np.ndarray, r0: int, r1: int, sand: _Noise) -> None:
        """Blend smooth sand into the rectangles: weight 1 inside, smoothstep over edge_m outside."""
        res = self.resolution_m
        x0, y0 = self.bounds[0], self.bounds[1]
        xs = x0 + (np.arange(blk.shape[1]) + 0.5) * res
        ys = y0 + (np.arange(r0, r1) + 0.5) * res
        edge = max(self.edge_m, 1e-9)
        weight = None
        for (a, b, c, d) in self.featureless:
            # Distance outside the rectangle along each axis (0 inside).
            wy = 1.0 - _smoothstep(np.maximum(np.maximum(b - ys, ys - d), 0.0) / edge)
            if not wy.any():
                continue
            wx = 1.0 - _smoothstep(np.maximum(np.maximum(a - xs, xs - c), 0.0) / edge)
            w = np.outer(wy, wx).astype(np.float32)
            weight = w if weight is None else np.maximum(weight, w)
        if weight is None:
            return
        # Sand: mean grey with +-~2 grey levels of 1.5 m shading: below any FAST threshold.
        s = sand.block(r0, r1)
        s *= 2.0
        s += 128.0
        blk *= 1.0 - weight
        blk += weight * s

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
                  width: int, height: int, camera_yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame (FLU) seabed offsets (x forward, y left), metres, of image pixels (u, v) of a
    camera mounted at yaw `camera_yaw` (rad): R(camera_yaw) (u - cu, -(v - cv)) mpp."""
    mpp = metres_per_pixel(altitude, fov_rad, width)
    cu = (np.asarray(u, float) - (width - 1) / 2.0) * mpp
    cv_ = -(np.asarray(v, float) - (height - 1) / 2.0) * mpp
    c, s = math.cos(camera_yaw), math.sin(camera_yaw)
    return c * cu - s * cv_, s * cu + c * cv_


def render_view(seabed: Seabed, x: float, y: float, yaw: float, altitude: float, fov_rad: float,
                width: int = 640, height: int = 480, noise_sigma: float = 1.5,
                rng: np.random.Generator | None = None, camera_yaw: float = 0.0) -> np.ndarray:
    """Render the downward camera image at vehicle pose (x, y, yaw) (ENU m, rad CCW from east).

    Returns uint8 grey (height, width): +u along body forward rotated by `camera_yaw` (rad,
    the mount; CCW about body +z), +v along body starboard rotated by it, width spanning
    C_thresh = 2 altitude tan(fov/2). A mounted camera sees what a camera at yaw
    yaw + camera_yaw with the default mount sees. `noise_sigma` grey levels of Gaussian
    sensor noise are added when `rng` is given (none otherwise), so renders are reproducible.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not (altitude > 0 and 0 < fov_rad < math.pi):
        raise ValueError(f"altitude must be > 0 and fov in (0, pi), got {altitude!r}, {fov_rad!r}")
    # The view is an affine map of the raster: image (u, v) -> raster (col, row).
    mpp = metres_per_pixel(altitude, fov_rad, width)
    res = seabed.resolution_m
    x0, y0 = seabed.bounds[0], seabed.bounds[1]
    c, s = math.cos(yaw + camera_yaw), math.sin(yaw + camera_yaw)
    cu, cv_ = (width - 1) / 2.0, (height - 1) / 2.0
    # camera axes: (u - cu) mpp, -(v - cv) mpp; world = (x, y) + R(yaw + camera_yaw) (those)
    m = np.array([[c * mpp, s * mpp, x - c * mpp * cu - s * mpp * cv_],
                  [s * mpp, -c * mpp, y - s * mpp * cu + c * mpp * cv_]])
    m[:, 2] -= (x0, y0)
    m /= res
    m[:, 2] -= 0.5                                    # raster cell centres at (k + 0.5) res
    src = seabed.texture
    if mpp > 1.5 * res:
        # Minification: pre-blur the covered part of the raster so bilinear sampling does not alias.
        sigma = 0.45 * mpp / res
        corners = m @ np.array([[0, width - 1, 0, width - 1], [0, 0, height - 1, height - 1], [1, 1, 1, 1]])
        pad = 4 * sigma + 3
        x_lo, y_lo = (max(0, int(v)) for v in corners.min(axis=1) - pad)
        x_hi = min(src.shape[1], int(corners[0].max() + pad))
        y_hi = min(src.shape[0], int(corners[1].max() + pad))
        if x_hi > x_lo and y_hi > y_lo:
            src = cv2.GaussianBlur(src[y_lo:y_hi, x_lo:x_hi], (0, 0), sigma)
            m[:, 2] -= (x_lo, y_lo)
    img = cv2.warpAffine(src, m, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REFLECT_101)
    if rng is not None and noise_sigma > 0:
        noisy = img.astype(np.float32)
        noisy += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
        np.rint(noisy, out=noisy)
        img = np.clip(noisy, 0, 255).astype(np.uint8)
    return img


def _add_rock(blk: np.ndarray, shadow: tuple[int, int], centre: tuple[int, int], axes: tuple[int, int],
              ang: float, val: float) -> None:
    """Paint one rock over its shadow in a small layer, then add the layer to `blk`."""
    ext = max(axes) + 2
    x_lo = max(0, min(shadow[0], centre[0]) - ext)
    x_hi = min(blk.shape[1], max(shadow[0], centre[0]) + ext + 1)
    y_lo = max(0, min(shadow[1], centre[1]) - ext)
    y_hi = min(blk.shape[0], max(shadow[1], centre[1]) + ext + 1)
    if x_hi <= x_lo or y_hi <= y_lo:
        return
    layer = np.zeros((y_hi - y_lo, x_hi - x_lo), np.float32)
    cv2.ellipse(layer, (shadow[0] - x_lo, shadow[1] - y_lo), axes, ang, 0, 360, -0.5 * abs(val), -1, cv2.LINE_AA)
    cv2.ellipse(layer, (centre[0] - x_lo, centre[1] - y_lo), axes, ang, 0, 360, val, -1, cv2.LINE_AA)
    blk[y_lo:y_hi, x_lo:x_hi] += layer
