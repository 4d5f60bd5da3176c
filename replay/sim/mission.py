"""A synthetic survey mission: a ground-truth boustrophedon flown at constant speed with a
little current and heading wander, and every sensor sample drawn from one seed.

Frames: world ENU (x east, y north, yaw counter-clockwise from east), body FLU (x forward,
y left), per ROS REP 103/105. Units SI (m, s, rad) except where a field says degrees.

The mission is planned once from the seed (`plan_mission`, pure numpy); images are rendered
from the procedural seabed (`replay.sim.seabed`) one at a time when written
(`replay.sim.writers`), so the same seed yields identical samples in all formats and memory
stays at one seabed raster + one image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from crlb.geometry import wrap_angle
from crlb.survey import boustrophedon, boustrophedon_waypoints, sample_path

from ..errors import ConfigError
from .seabed import Seabed, metres_per_pixel, render_view

#: Absolute time of the mission's first sensor sample: 2026-01-01T00:00:00Z, fixed so that
#: the same seed gives byte-identical logs.
EPOCH_NS = 1_767_225_600 * 1_000_000_000
#: Sensors run this long before the first image and after the last one (s), so every node
#: has DVL and heading samples on both sides.
LEAD_S = 1.0
#: Period of the no-fix NavSatFix messages under water (s), with `origin`.
FIX_PERIOD_S = 1.0
#: Seabed raster cap for simulate (cells, ~2.5 bytes each while building); beyond it the raster
#: gets coarser (softer images) rather than memory growing.
MAX_SEABED_CELLS = 80_000_000


@dataclass(frozen=True)
class MissionConfig:
    """Parameters of a synthetic mission (SI units unless the name says deg), validated at
    construction (ConfigError naming the field).

    nodes: image count; d: along-path image spacing (m, turn legs included); h: trackline
    spacing (m); line_length: trackline length L (m); speed: ground speed (m/s);
    scene_depth: altitude (m); fov_deg: horizontal FOV across the image width (deg);
    camera_yaw_deg: the camera mount, rotation of image +u from body forward (deg, CCW about
    body +z; 0: +u forward, +v starboard, docs/camera.md); camera_info / tf_static: also
    write a sensor_msgs/CameraInfo per image and the mount on /tf_static;
    image_size: (width, height) px; featureless: ENU rectangles (x0, y0, x1, y1) m;
    current: water current (east, north) m/s; heading_wander_deg: amplitude of the slow
    yaw wander around the crab-corrected course; sigma_v: DVL noise per axis (m/s);
    sigma_h_deg: heading noise (deg); dvl_rate / heading_rate (Hz); altitude_sigma (m);
    dvl_invalid_fraction: share of the DVL pings written as a real driver writes a lost bottom
    lock (invalid flag, fewer than 3 good beams, a garbage velocity), drawn from their own
    seeded stream so that the other samples do not change with it;
    jpeg_quality 1..100; seed: one seed for path noise, seabed and image noise.
    origin: (lat, lon) degrees of the world's (0, 0), node 0: also write a NavSatFix, a valid fix
    at the log start (the surface) and a no-fix NaN one every FIX_PERIOD_S under water.
    drop_images: (first, last) index ranges of images that are not written (lost images: the
    other sensors go on), e.g. to leave a coverage holiday. vehicle_depth: the vehicle's depth
    below the surface (m): also write it on /depth (std_msgs/Float64) at every DVL sample.
    """

    nodes: int = 200
    d: float = 0.3
    h: float = 0.8
    line_length: float = 10.0
    speed: float = 0.2
    scene_depth: float = 1.5
    fov_deg: float = 40.0
    camera_yaw_deg: float = 0.0
    camera_info: bool = False
    tf_static: bool = False
    image_size: tuple[int, int] = (640, 480)
    featureless: tuple[tuple[float, float, float, float], ...] = ()
    current: tuple[float, float] = (0.02, 0.01)
    heading_wander_deg: float = 2.0
    sigma_v: float = 0.012
    sigma_h_deg: float = 1.0
    dvl_rate: float = 5.0
    heading_rate: float = 10.0
    altitude_sigma: float = 0.005
    dvl_invalid_fraction: float = 0.0
    jpeg_quality: int = 80
    seed: int = 0
    origin: tuple[float, float] | None = None
    drop_images: tuple[tuple[int, int], ...] = ()
    vehicle_depth: float | None = None

    def __post_init__(self) -> None:
        def bad(name: str, value: object, need: str) -> ConfigError:
            return ConfigError(name, f"{value!r}: {need}")

        if int(self.nodes) != self.nodes or self.nodes < 2:
            raise bad("nodes", self.nodes, "need an integer of at least 2")
        for name in ("d", "h", "line_length", "speed", "scene_depth", "dvl_rate", "heading_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise bad(name, value, "need a positive number")
        for name in ("sigma_v", "sigma_h_deg", "heading_wander_deg", "altitude_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise bad(name, value, "need a number >= 0")
        if not (math.isfinite(self.dvl_invalid_fraction) and 0 <= self.dvl_invalid_fraction < 1):
            raise bad("dvl_invalid_fraction", self.dvl_invalid_fraction, "need a fraction in [0, 1)")
        if not 0 < self.fov_deg < 180:
            raise bad("fov_deg", self.fov_deg, "need degrees in (0, 180)")
        if not math.isfinite(self.camera_yaw_deg):
            raise bad("camera_yaw_deg", self.camera_yaw_deg, "need a finite angle in degrees")
        w, h = self.image_size
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise bad("image_size", f"{w}x{h}", "need WxH with each side in 16..8192 px")
        if not 1 <= self.jpeg_quality <= 100:
            raise bad("jpeg_quality", self.jpeg_quality, "need an integer in 1..100")
        if self.seed < 0:
            raise bad("seed", self.seed, "need an integer >= 0")
        for r in self.featureless:
            if not (len(r) == 4 and all(map(math.isfinite, r)) and r[2] > r[0] and r[3] > r[1]):
                raise bad("featureless", ",".join(map(str, r)),
                          "need X0,Y0,X1,Y1 with X0 < X1 and Y0 < Y1 (m)")
        cx, cy = self.current
        if not (math.isfinite(cx) and math.isfinite(cy)) or math.hypot(cx, cy) >= 0.5 * self.speed:
            raise bad("current", f"{cx},{cy}",
                      f"need a current below half the speed ({0.5 * self.speed:g} m/s)")
        if self.origin is not None:
            from ..geo import OriginError, check_lat_lon

            try:
                check_lat_lon(*self.origin)
            except (OriginError, TypeError) as exc:
                raise bad("origin", self.origin, str(exc)) from None
        for span in self.drop_images:
            if not (len(span) == 2 and 0 <= span[0] <= span[1]
                    and int(span[0]) == span[0] and int(span[1]) == span[1]):
                raise bad("drop_images", span, "need FIRST:LAST image indices with 0 <= FIRST <= LAST")
        if self.vehicle_depth is not None and not (math.isfinite(self.vehicle_depth) and self.vehicle_depth > 0):
            raise bad("vehicle_depth", self.vehicle_depth, "need a positive depth in metres")
        if self.speed / self.dvl_rate > self.d:
            raise bad("dvl_rate", self.dvl_rate,
                      "need at least one DVL sample per image interval (rate >= speed / d)")

    @property
    def fov(self) -> float:
        """Field of view, rad."""
        return math.radians(self.fov_deg)

    @property
    def camera_yaw(self) -> float:
        """Camera mount yaw, rad."""
        return math.radians(self.camera_yaw_deg)

    @property
    def c_thresh(self) -> float:
        """Footprint width C_thresh = 2 z tan(fov/2), m."""
        return 2.0 * self.scene_depth * math.tan(self.fov / 2.0)


@dataclass(frozen=True)
class MissionPlan:
    """Every sample of a mission except the image pixels. Times t are seconds from the first
    image (negative before it); `t_ns` are absolute log times (ns)."""

    config: MissionConfig
    nodes: np.ndarray          # (n, 3) planned node states [x, y, theta] (crlb.survey.boustrophedon)
    img_t: np.ndarray          # (n,) s
    img_pose: np.ndarray       # (n, 3) true [x, y, yaw] at the image times
    dvl_t: np.ndarray          # (k,) s
    dvl_velocity: np.ndarray   # (k, 3) measured body-frame (FLU) ground velocity, m/s (garbage where invalid)
    dvl_true: np.ndarray       # (k, 3) true body-frame velocity, m/s
    dvl_altitude: np.ndarray   # (k,) measured altitude, m
    imu_t: np.ndarray          # (j,) s
    imu_yaw: np.ndarray        # (j,) measured ENU yaw, rad in (-pi, pi]
    imu_yaw_true: np.ndarray   # (j,) true yaw, rad (unwrapped)
    imu_yaw_rate: np.ndarray   # (j,) measured yaw rate, rad/s
    t_first: float = 0.0       # s, time of the first sensor sample (log start)
    fix_t: np.ndarray = field(default_factory=lambda: np.zeros(0))      # (f,) s, NavSatFix times
    fix_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (f, 2) true ENU m (NaN: no fix)
    dvl_valid: np.ndarray | None = None   # (k,) bool, the ping has bottom lock (None: every ping)

    def to_ns(self, t: np.ndarray) -> np.ndarray:
        """Absolute log time (int64 ns) of mission times t (s)."""
        return EPOCH_NS + np.rint((np.asarray(t, float) - self.t_first) * 1e9).astype(np.int64)

    @property
    def duration(self) -> float:
        return float(max(self.dvl_t[-1], self.imu_t[-1]) - self.t_first)


def _line_count(cfg: MissionConfig) -> int:
    # As crlb.survey.boustrophedon, plus one so the sensors' tail after the last image stays on a
    # turn-consistent path.
    return int(math.floor((cfg.nodes - 1) * cfg.d / (cfg.line_length + cfg.h))) + 2


def plan_mission(cfg: MissionConfig) -> MissionPlan:
    """Plan the ground truth and draw every sensor sample (deterministic in cfg.seed).

    The vehicle moves along the boustrophedon polyline at constant ground speed (so the images
    sit exactly on crlb.survey.boustrophedon's nodes). Its yaw is the course that holds that
    ground track against the current (crab angle), turned smoothly through the corners
    (Gaussian-smoothed course, sigma 0.5 s), plus a slow wander. The DVL measures the true
    ground velocity rotated into the body frame plus white noise.
    """
    rng = np.random.default_rng(cfg.seed)
    dt_img = cfg.d / cfg.speed
    nodes = boustrophedon(cfg.d, cfg.h, cfg.nodes, line_length=cfg.line_length)
    wp = boustrophedon_waypoints(cfg.h, cfg.line_length, _line_count(cfg))
    t_end = (cfg.nodes - 1) * dt_img

    def ground_state(t: np.ndarray) -> np.ndarray:
        """[x, y, course] on the path at times t (s); arc length s = speed * t."""
        t = np.asarray(t, float)
        if t.size == 0:
            return np.zeros((0, 3))
        # sample_path needs evenly spaced arc lengths: sample each time separately in one call
        # by building the states on the exact arc lengths.
        s = cfg.speed * t
        order = np.argsort(s)
        out = np.empty((len(s), 3))
        out[order] = _states_at(wp, s[order])
        return out

    # Fine yaw model on a 50 Hz grid covering all sensors.
    fine_dt = 0.02
    t_fine = np.arange(-LEAD_S - 1.0, t_end + LEAD_S + 1.0 + fine_dt, fine_dt)
    course = ground_state(t_fine)[:, 2]
    vg = cfg.speed * np.column_stack([np.cos(course), np.sin(course)])
    sig = 0.5 / fine_dt
    vg_s = gaussian_filter1d(vg, sig, axis=0, mode="nearest")
    vw = vg_s - np.asarray(cfg.current, float)   # water-relative velocity the vehicle must hold
    yaw_fine = np.unwrap(np.arctan2(vw[:, 1], vw[:, 0]))
    n_wander = 3
    periods = rng.uniform(15.0, 90.0, n_wander)
    phases = rng.uniform(0.0, 2 * np.pi, n_wander)
    amps = rng.dirichlet(np.ones(n_wander)) * math.radians(cfg.heading_wander_deg)
    for a, p, ph in zip(amps, periods, phases):
        yaw_fine = yaw_fine + a * np.sin(2 * np.pi * t_fine / p + ph)

    def yaw_at(t: np.ndarray) -> np.ndarray:
        return np.interp(t, t_fine, yaw_fine)

    def yaw_rate_at(t: np.ndarray) -> np.ndarray:
        return np.interp(t, t_fine, np.gradient(yaw_fine, fine_dt))

    # Images: exactly at the planned nodes.
    img_t = np.arange(cfg.nodes) * dt_img
    img_pose = np.column_stack([nodes[:, :2], yaw_at(img_t)])

    # DVL (phase offset so stamps do not tie with images) and heading.
    dvl_t = np.arange(-LEAD_S + 0.013, t_end + LEAD_S, 1.0 / cfg.dvl_rate)
    st = ground_state(dvl_t)
    vgx, vgy = cfg.speed * np.cos(st[:, 2]), cfg.speed * np.sin(st[:, 2])
    yaw_d = yaw_at(dvl_t)
    c, s = np.cos(yaw_d), np.sin(yaw_d)
    dvl_true = np.column_stack([c * vgx + s * vgy, -s * vgx + c * vgy, np.zeros_like(vgx)])
    dvl_velocity = dvl_true + rng.normal(0.0, cfg.sigma_v, dvl_true.shape)
    dvl_altitude = cfg.scene_depth + rng.normal(0.0, cfg.altitude_sigma, len(dvl_t))
    dvl_valid = _invalid_pings(cfg, dvl_velocity)

    imu_t = np.arange(-LEAD_S + 0.037, t_end + LEAD_S, 1.0 / cfg.heading_rate)
    imu_yaw_true = yaw_at(imu_t)
    imu_yaw = wrap_angle(imu_yaw_true + rng.normal(0.0, math.radians(cfg.sigma_h_deg), len(imu_t)))
    imu_yaw_rate = yaw_rate_at(imu_t) + rng.normal(0.0, 0.002, len(imu_t))

    t_first = float(min(dvl_t[0], imu_t[0], img_t[0]))
    plan = MissionPlan(cfg, nodes, img_t, img_pose, dvl_t, dvl_velocity, dvl_true, dvl_altitude,
                       imu_t, imu_yaw, imu_yaw_true, imu_yaw_rate, t_first, dvl_valid=dvl_valid)
    if cfg.origin is None:
        return plan
    # A fix at the log start (the vehicle's true position then), then no fix under water.
    fix_t = np.concatenate([[t_first], np.arange(t_first + FIX_PERIOD_S, plan.duration + t_first, FIX_PERIOD_S)])
    fix_xy = np.full((len(fix_t), 2), np.nan)
    fix_xy[0] = ground_state(fix_t[:1])[0, :2]
    return replace(plan, fix_t=fix_t, fix_xy=fix_xy)


def _invalid_pings(cfg: MissionConfig, velocity: np.ndarray) -> np.ndarray | None:
    """Mark cfg.dvl_invalid_fraction of the pings invalid and overwrite their velocity with
    garbage, as drivers do on a lost bottom lock (uniform in +-5 m/s per axis, or a vendor's
    'bad' value -32.768 m/s); in place. Its own random stream ([seed, 11]): the other samples
    of a seed are the same with or without invalid pings. None when there are none."""
    if cfg.dvl_invalid_fraction <= 0:
        return None
    rng = np.random.default_rng([cfg.seed, 11])
    k = len(velocity)
    bad = np.zeros(k, dtype=bool)
    bad[rng.choice(k, size=int(round(cfg.dvl_invalid_fraction * k)), replace=False)] = True
    garbage = rng.uniform(-5.0, 5.0, (int(bad.sum()), 3))
    garbage[rng.random(len(garbage)) < 0.3] = -32.768
    velocity[bad] = garbage
    return ~bad


def _states_at(wp: np.ndarray, s_sorted: np.ndarray) -> np.ndarray:
    """States at sorted arc lengths along the polyline (extended beyond both ends), via
    crlb.survey.sample_path on each run of equal spacing (one call per sensor stream)."""
    if len(s_sorted) == 1:
        return sample_path(wp, 1.0, 1, offset=float(s_sorted[0]))
    ds = np.diff(s_sorted)
    if np.allclose(ds, ds[0], rtol=1e-9, atol=1e-12) and ds[0] > 0:
        return sample_path(wp, float(ds[0]), len(s_sorted), offset=float(s_sorted[0]))
    return np.vstack([sample_path(wp, 1.0, 1, offset=float(v)) for v in s_sorted])


def make_seabed(plan: MissionPlan) -> Seabed:
    """The mission's seabed: covers every image footprint with a margin; same seed as the plan."""
    cfg = plan.config
    w, h = cfg.image_size
    c = cfg.c_thresh
    pad = 0.5 * math.hypot(c, c * h / w) + 0.3
    x0, y0 = plan.img_pose[:, :2].min(axis=0) - pad
    x1, y1 = plan.img_pose[:, :2].max(axis=0) + pad
    mpp = metres_per_pixel(cfg.scene_depth, cfg.fov, w)
    res = max(0.004, mpp, math.sqrt((x1 - x0) * (y1 - y0) / MAX_SEABED_CELLS))
    # Round so the raster is independent of float noise in the bounds.
    res = float(f"{res:.6g}")
    return Seabed(seed=cfg.seed, bounds=(float(x0), float(y0), float(x1), float(y1)),
                  featureless=cfg.featureless, resolution_m=res)


def render_image(plan: MissionPlan, seabed: Seabed, i: int) -> np.ndarray:
    """Image i (uint8 grey), with sensor noise seeded by (seed, i): identical in every format.
    The camera is mounted at cfg.camera_yaw (image +u = body forward rotated by it)."""
    cfg = plan.config
    x, y, yaw = plan.img_pose[i]
    rng = np.random.default_rng([cfg.seed, 7, i])
    return render_view(seabed, x, y, yaw, cfg.scene_depth, cfg.fov, cfg.image_size[0], cfg.image_size[1],
                       noise_sigma=1.5, rng=rng, camera_yaw=cfg.camera_yaw)


def encode_jpeg(img: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 grey image
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
