"""What a log says about its camera: intrinsics (sensor_msgs/CameraInfo) and the mount
(static transforms on /tf_static), as plain values, and the two numbers the analysis takes
from them: the horizontal field of view across the image width and the mount yaw.

Field of view. The footprint model (docs/camera.md) needs the angle the image width spans.
For a pinhole camera (intrinsics K, width W px) the left and right image edges, at pixel
coordinates u = -0.5 and u = W - 0.5 (ROS puts pixel centres on integers), are at normalised
image coordinates x = (u - c_x) / f_x, so at scene depth z they are z W / f_x apart whatever
the principal point c_x: the footprint width is that of a centred lens with
FOV = 2 atan(W / (2 f_x)). With lens distortion the edge pixels are first undistorted
(OpenCV: `undistortPoints` for plumb_bob / rational_polynomial, `fisheye.undistortPoints` for
equidistant) and FOV = 2 atan((x_right - x_left) / 2). A region of interest (`roi.width`)
crops the image, so its width is used; binning scales W and f_x alike and cancels.

Mount yaw. The image's `frame_id` is an optical frame (REP 103: z out of the lens, x along
image +u, y along image +v). The static transforms give its rotation R in the body frame
(`base_link`, REP 105; else the root of the camera's static tree). For a downward camera the
optical z axis points down; the mount yaw is the direction of image +u in the body xy plane,
psi = atan2(R[1, 0], R[0, 0]) (counter-clockwise from body forward, about body +z). The
default mount (psi = 0: +u forward, +v starboard, optical z down) is R = diag(1, -1, -1).
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Image transport suffixes: `/camera/image_raw/compressed` is the image `/camera/image_raw`.
TRANSPORTS = ("compressed", "compresseddepth", "theora", "ffmpeg", "h264", "zstd")
#: Body frame names tried first (REP 105).
BODY_FRAMES = ("base_link",)
#: A camera whose optical axis is further than this from straight down is not a downward camera.
MAX_TILT_DEG = 60.0


def camera_namespace(image_topic: str) -> str:
    """The namespace of an image topic: its parent after dropping a transport suffix
    (`/camera/image_raw/compressed` -> `/camera`)."""
    parts = image_topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1].lower() in TRANSPORTS:
        parts = parts[:-1]
    return "/".join(parts[:-1])


def info_namespace(info_topic: str) -> str:
    """The namespace of a CameraInfo topic (`/camera/camera_info` -> `/camera`)."""
    return "/".join(info_topic.rstrip("/").split("/")[:-1])


# ---------------------------------------------------------------- intrinsics
@dataclass(frozen=True)
class Intrinsics:
    """One sensor_msgs/CameraInfo: size (px), K (3x3, px), distortion model and coefficients,
    the region of interest's width (0: whole image) and the frame."""

    topic: str
    frame_id: str
    width: int
    height: int
    k: tuple[float, ...]            # row-major 3x3
    distortion_model: str
    d: tuple[float, ...]
    roi_width: int = 0

    @staticmethod
    def from_message(topic: str, msg: Any) -> Intrinsics:
        """From a decoded CameraInfo (ROS 2 `k`/`d`, ROS 1 `K`/`D`)."""
        k = getattr(msg, "k", None)
        if k is None:
            k = msg.K
        d = getattr(msg, "d", None)
        if d is None:
            d = msg.D
        roi = getattr(msg, "roi", None)
        return Intrinsics(topic=topic, frame_id=str(msg.header.frame_id), width=int(msg.width),
                          height=int(msg.height), k=tuple(float(v) for v in np.asarray(k).reshape(-1)),
                          distortion_model=str(msg.distortion_model),
                          d=tuple(float(v) for v in np.asarray(d).reshape(-1)),
                          roi_width=int(roi.width) if roi is not None else 0)

    @property
    def image_width(self) -> int:
        """Width of the published image, px (the region of interest when one is set)."""
        return self.roi_width if 0 < self.roi_width <= self.width else self.width

    def problem(self) -> str | None:
        """Why the intrinsics cannot give a field of view (None when they can)."""
        if len(self.k) != 9 or not all(map(math.isfinite, self.k)):
            return "K is not 9 finite numbers"
        if not (self.k[0] > 0 and self.k[4] > 0 and self.k[8] == 1.0):
            return f"K = {list(self.k)} is not a camera matrix (fx, fy > 0, K[2][2] = 1); uncalibrated"
        if self.width <= 0 or self.height <= 0:
            return f"size {self.width}x{self.height} px"
        return None

    def fov_rad(self) -> float:
        """Horizontal field of view across the image width, rad (module docstring)."""
        import cv2

        K = np.array(self.k, dtype=float).reshape(3, 3)
        W = self.image_width
        cy = K[1, 2]
        edges = np.array([[[-0.5, cy]], [[W - 0.5, cy]]], dtype=np.float64)
        d = np.array(self.d, dtype=float)
        model = self.distortion_model.lower()
        if not d.size or not np.any(d):
            x = (edges[:, 0, 0] - K[0, 2]) / K[0, 0]
        elif model == "equidistant" and d.size >= 4:
            x = cv2.fisheye.undistortPoints(edges, K, d[:4]).reshape(-1, 2)[:, 0]
        elif model in ("plumb_bob", "rational_polynomial") and d.size in (4, 5, 8, 12, 14):
            # iterated to convergence (by default OpenCV stops after 5 iterations); OpenCV 4 names
            # that variant undistortPointsIter, OpenCV 5 gives undistortPoints the criteria
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
            if hasattr(cv2, "undistortPointsIter"):
                pts = cv2.undistortPointsIter(edges, K, d, None, None, crit)
            else:
                pts = cv2.undistortPoints(edges, K, d, R=None, P=None, criteria=crit)
            x = pts.reshape(-1, 2)[:, 0]
        else:
            x = (edges[:, 0, 0] - K[0, 2]) / K[0, 0]
        return 2.0 * math.atan(float(x[1] - x[0]) / 2.0)

    def distortion_note(self) -> str:
        """How the distortion was handled, for the report."""
        d = np.array(self.d, dtype=float)
        if not d.size or not np.any(d):
            return "no distortion"
        model = self.distortion_model.lower()
        if model in ("equidistant", "plumb_bob", "rational_polynomial"):
            return f"{self.distortion_model} distortion undistorted at the image edges"
        return f"distortion model {self.distortion_model!r} not supported: pinhole K only"


def camera_info_for(image_topic: str, image_frame_id: str | None,
                    infos: Iterable[Intrinsics]) -> tuple[Intrinsics | None, str]:
    """The CameraInfo of an image topic: same namespace first, else the same frame_id.
    Returns (intrinsics or None, how it was matched or why none was)."""
    infos = list(infos)
    ns = camera_namespace(image_topic)
    same_ns = [i for i in infos if info_namespace(i.topic) == ns]
    if same_ns:
        return same_ns[0], f"same namespace {ns} as {image_topic}"
    if image_frame_id:
        same_frame = [i for i in infos if i.frame_id == image_frame_id]
        if same_frame:
            return same_frame[0], f"same frame_id {image_frame_id!r} as {image_topic}"
    if infos:
        return None, (f"no CameraInfo in namespace {ns} or with frame_id {image_frame_id!r} "
                      f"(the log has {', '.join(i.topic for i in infos)})")
    return None, "the log has no sensor_msgs/CameraInfo"


# ---------------------------------------------------------------- static transforms
@dataclass(frozen=True)
class StaticTransform:
    """A transform from /tf_static: the child frame's pose in the parent frame (translation
    m, rotation quaternion x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


def transforms_from_message(msg: Any) -> list[StaticTransform]:
    """The transforms of one tf2_msgs/TFMessage."""
    out = []
    for ts in msg.transforms:
        t, q = ts.transform.translation, ts.transform.rotation
        out.append(StaticTransform(parent=str(ts.header.frame_id).lstrip("/"),
                                   child=str(ts.child_frame_id).lstrip("/"),
                                   translation=(float(t.x), float(t.y), float(t.z)),
                                   rotation=(float(q.x), float(q.y), float(q.z), float(q.w))))
    return out


@dataclass(frozen=True)
class Mount:
    """The camera frame's orientation in the body frame from the static transforms.

    rotation: (3, 3) R_body_camera (columns: the camera axes in body coordinates);
    body_frame / camera_frame: the frames; chain: the frames passed through."""

    rotation: np.ndarray
    body_frame: str
    camera_frame: str
    chain: tuple[str, ...]

    @property
    def yaw_rad(self) -> float:
        """Mount yaw: the direction of image +u (optical x) in the body xy plane, rad CCW from
        body forward."""
        return math.atan2(float(self.rotation[1, 0]), float(self.rotation[0, 0]))

    @property
    def tilt_deg(self) -> float:
        """Angle of the optical axis (z) from straight down, degrees."""
        return math.degrees(math.acos(float(np.clip(-self.rotation[2, 2], -1.0, 1.0))))


def mount_from_transforms(transforms: Iterable[StaticTransform], camera_frame: str,
                          body_frames: tuple[str, ...] = BODY_FRAMES) -> tuple[Mount | None, str]:
    """The rotation of `camera_frame` in the body frame through the static tree: (Mount or
    None, why none). The body frame is the first of `body_frames` in the camera's tree, else
    the tree's root. With R_root_f the rotation of frame f in the tree's root (the product of
    parent <- child rotations up the tree, composed by scipy), R_body_camera =
    R_root_body^-1 R_root_camera."""
    from scipy.spatial.transform import Rotation

    camera_frame = camera_frame.lstrip("/")
    parent_of: dict[str, StaticTransform] = {}
    for t in transforms:
        parent_of[t.child] = t            # the last one published for a child wins
    if camera_frame not in parent_of:
        return None, f"/tf_static has no transform to the image's frame {camera_frame!r}"

    def up(frame: str) -> tuple[list[str], Any]:
        """Frames from `frame` up to its root, and R_root_frame."""
        path, rot = [frame], Rotation.identity()
        while frame in parent_of:
            t = parent_of[frame]
            q = np.array(t.rotation, dtype=float)
            if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-9):
                raise ValueError(f"/tf_static transform {t.parent} -> {t.child} has no valid rotation")
            rot = Rotation.from_quat(q) * rot
            frame = t.parent
            if frame in path:
                raise ValueError(f"/tf_static has a loop through {frame!r}")
            path.append(frame)
        return path, rot

    try:
        cam_path, r_cam = up(camera_frame)
        root = cam_path[-1]
        body = root
        for f in body_frames:
            if f == root or (f in parent_of and up(f)[0][-1] == root):
                body = f
                break
        body_path, r_body = up(body)
    except ValueError as exc:
        return None, str(exc)
    common = next(f for f in body_path if f in cam_path)
    chain = (*body_path[:body_path.index(common) + 1], *reversed(cam_path[:cam_path.index(common)]))
    rot = (r_body.inv() * r_cam).as_matrix()
    return Mount(rotation=rot, body_frame=body, camera_frame=camera_frame, chain=chain), ""
