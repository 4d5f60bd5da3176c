"""The streaming read of a survey log into typed sensor series (`SurveyLog`).

Times in the returned series are seconds since the log start (`t0_ns`, the first message's
log time). Sample times are the messages' header stamps when a topic's stamps agree with its
log times (within `STAMP_TOLERANCE_S` on the first message), otherwise the log (receive)
times, with a warning. Images are decoded on worker threads and handed to a sink in order;
no image is kept.
"""
from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from typing import Any

import numpy as np

from . import convert as C
from . import types as T
from .camera_meta import Intrinsics, StaticTransform, transforms_from_message
from .image_pipe import ImagePipe, image_payload
from .plausibility import gate_survey
from .samples import (
    AltitudeSeries,
    DepthSeries,
    DvlSeries,
    FixSeries,
    HeadingSeries,
    PoseSeries,
    Roles,
    SurveyLog,
    TopicInfo,
)
from .selection import TopicSelection
from .source import LogSource

STAMP_TOLERANCE_S = 60.0       # header stamps further than this from log time: another clock
PROGRESS_EVERY = 256


class _Clock:
    """Per-topic choice of header stamp vs log time (decided on the topic's first message)."""

    def __init__(self, t0_ns: int, warnings: list[str]) -> None:
        self.t0 = t0_ns
        self.use_header: dict[str, bool] = {}
        self.warnings = warnings

    def t(self, topic: str, msg: Any, log_ns: int) -> float:
        use = self.use_header.get(topic)
        st = C.stamp_ns(msg)
        if use is None:
            use = st is not None and abs(st - log_ns) <= STAMP_TOLERANCE_S * 1e9
            self.use_header[topic] = use
            if not use:
                why = "no header stamp" if st is None else (
                    f"header stamps {abs(st - log_ns) / 1e9:.3g} s away from log time")
                if st is not None:
                    self.warnings.append(f"{topic}: {why}; using log (receive) times")
                elif getattr(msg, "header", None) is not None:
                    self.warnings.append(f"{topic}: header stamps are zero; using log "
                                         "(receive) times")
        ns = st if (use and st is not None) else log_ns
        return (ns - self.t0) / 1e9


#: A DVL sample as the collector keeps it: t, velocity (3), covariance (9, row-major), lock
#: (NaN when the type has none, else 0 / 1), altitude, good beams (-1: not reported), water track.
_DVL_ROW = 17


def _floats(values: array) -> np.ndarray:
    """An array('d') as a float64 array of its own."""
    return np.frombuffer(values, dtype=np.float64).copy() if len(values) else np.zeros(0)


class _Collector:
    """The values of one read, per role, as the messages arrive, with one handler per topic
    role. They are kept as raw doubles (array('d'), 8 bytes a value) and turned into series once
    the read is done: a day-long log has millions of navigation messages, and as Python lists of
    floats and small arrays they took about 4 kB per image of the 100,000-image mission."""

    def __init__(self, by_name: dict[str, TopicInfo], roles: Roles, selection: TopicSelection,
                 pipe: Any, payload_of: Callable[[Any], tuple]) -> None:
        if roles.dvl is None or roles.heading is None:   # `require_roles` has checked them
            raise ValueError("a survey read needs the DVL and heading roles")
        self.roles, self.frame, self.heading_units = roles, selection.frame, selection.heading_units
        self.dvl_topic, self.heading_topic = roles.dvl, roles.heading
        self.dvl_type = by_name[roles.dvl].msgtype
        self.head_type = by_name[roles.heading].msgtype
        # Read by `on_gt` only, which handles messages only when the role has a topic.
        self.gt_type = by_name[roles.ground_truth].msgtype if roles.ground_truth else ""
        self.head_cov = self.head_type in C.HEADING_COVARIANCE_TYPES
        self.pipe, self.payload_of = pipe, payload_of
        self.stats = {"dvl_nonfinite": 0, "dvl_invalid": 0, "dvl_water_track": 0, "heading_missing": 0,
                      "images_undecodable": 0, "altitude_invalid": 0}
        self.dvl = array("d")                  # _DVL_ROW values per sample
        self.hd_t, self.hd_y, self.hd_s = array("d"), array("d"), array("d")
        self.al_t, self.al_v = array("d"), array("d")
        self.gt_t, self.gt_p = array("d"), array("d")     # gt_p: x, y, yaw per pose
        self.im_t = array("d")
        self.fixes = array("d")                # t, lat, lon, height, status per fix
        self.dp_t, self.dp_v = array("d"), array("d")
        self.fix_type = by_name[roles.navsat].msgtype if roles.navsat else None
        self.image_frame: list[str] = []
        self.infos: dict[str, Intrinsics] = {}
        self.transforms: list[StaticTransform] = []

    def handlers(self, topics: list[TopicInfo]) -> dict[str, list[Callable[[Any, float], None]]]:
        """topic -> its handlers; one topic may serve several roles (Odometry: DVL and heading)."""
        roles = self.roles
        out: dict[str, list] = {}
        out.setdefault(self.dvl_topic, []).append(self.on_dvl)
        out.setdefault(self.heading_topic, []).append(self.on_heading)
        if roles.images:
            out.setdefault(roles.images, []).append(self.on_image)
        # The first message of every CameraInfo topic (the camera stage matches one to the images
        # by namespace or frame_id) and the static transforms (the camera mount).
        for t in topics:
            if t.msgtype == T.CAMERA_INFO and t.count > 0:
                out.setdefault(t.name, []).append(self.camera_info_handler(t.name))
        if roles.tf_static:
            out.setdefault(roles.tf_static, []).append(self.on_tf_static)
        if roles.altitude and roles.altitude != roles.dvl:
            out.setdefault(roles.altitude, []).append(self.on_range)
        if roles.ground_truth:
            out.setdefault(roles.ground_truth, []).append(self.on_gt)
        if roles.navsat:
            out.setdefault(roles.navsat, []).append(self.on_fix)
        if roles.depth:
            out.setdefault(roles.depth, []).append(self.on_depth)
        return out

    @property
    def n_dvl(self) -> int:
        return len(self.dvl) // _DVL_ROW

    def _keep_finite(self, t: float, value: float, times: array, values: array, dropped: str) -> None:
        if math.isfinite(value):
            times.append(t)
            values.append(value)
        else:
            self.stats[dropped] += 1

    def on_dvl(self, msg: Any, t: float) -> None:
        v, cov, lock, alt, ngb, water = C.dvl_values(msg, self.dvl_type, self.roles.dvl_layout)
        row = np.empty(_DVL_ROW)
        row[0] = t
        row[1:4] = np.asarray(v, dtype=float).reshape(3)
        row[4:13] = np.asarray(cov, dtype=float).reshape(9)
        row[13:] = (math.nan if lock is None else float(bool(lock)), alt, ngb, float(bool(water)))
        self.dvl.frombytes(row.tobytes())

    def on_heading(self, msg: Any, t: float) -> None:
        n = len(self.hd_t)
        self._keep_finite(t, C.heading_yaw(msg, self.head_type, self.frame, self.heading_units),
                          self.hd_t, self.hd_y, "heading_missing")
        if self.head_cov and len(self.hd_t) > n:
            self.hd_s.append(C.heading_sigma(msg, self.head_type))

    def on_image(self, msg: Any, t: float) -> None:
        idx = len(self.im_t)
        self.im_t.append(t)
        if not self.image_frame:
            header = getattr(msg, "header", None)
            self.image_frame.append(str(header.frame_id) if header is not None else "")
        if self.pipe is not None:
            self.pipe.submit(idx, t, self.payload_of(msg))

    def on_range(self, msg: Any, t: float) -> None:
        self._keep_finite(t, C.range_value(msg), self.al_t, self.al_v, "altitude_invalid")

    def on_gt(self, msg: Any, t: float) -> None:
        pose = np.asarray(C.pose_values(msg, self.gt_type, self.frame), dtype=np.float64).reshape(3)
        self.gt_t.append(t)
        self.gt_p.frombytes(pose.tobytes())

    def on_fix(self, msg: Any, t: float) -> None:
        lat, lon, h, status = C.fix_values(msg, self.fix_type or "")
        self.fixes.extend((t, lat, lon, h, float(status)))

    def on_depth(self, msg: Any, t: float) -> None:
        value = float(getattr(msg, "data", math.nan))
        if math.isfinite(value):
            self.dp_t.append(t)
            self.dp_v.append(value)

    def depth_series(self) -> DepthSeries | None:
        """The depth role's samples (None without the role)."""
        if not self.roles.depth:
            return None
        return DepthSeries(self.roles.depth, _floats(self.dp_t), _floats(self.dp_v))

    def fix_series(self) -> FixSeries | None:
        """The navsat role's fixes (None without the role)."""
        if not self.roles.navsat:
            return None
        f = _floats(self.fixes).reshape(-1, 5)
        kind = "origin_topic" if self.fix_type in T.ORIGIN_TYPES else "navsat"
        return FixSeries(self.roles.navsat, kind, f[:, 0], f[:, 1], f[:, 2], f[:, 3], f[:, 4].astype(np.int64))

    def camera_info_handler(self, topic: str) -> Callable[[Any, float], None]:
        def keep_first(msg: Any, t: float) -> None:
            if topic not in self.infos:
                try:
                    self.infos[topic] = Intrinsics.from_message(topic, msg)
                except (AttributeError, TypeError, ValueError):
                    self.stats["camera_info_unreadable"] = self.stats.get("camera_info_unreadable", 0) + 1
        return keep_first

    def on_tf_static(self, msg: Any, t: float) -> None:
        try:
            self.transforms.extend(transforms_from_message(msg))
        except (AttributeError, TypeError, ValueError):
            self.stats["tf_static_unreadable"] = self.stats.get("tf_static_unreadable", 0) + 1


def _read_messages(src: LogSource, clock: _Clock, handlers: dict[str, list], total: int,
                   progress: Callable[[int, int], None] | None, pipe: Any) -> None:
    """Hand every message of the handlers' topics, in log-time order, to its handlers; the
    image pipe is drained at the end (aborted on an error)."""
    done = 0
    try:
        for topic, log_ns, msg in src.messages(set(handlers)):
            t = clock.t(topic, msg, log_ns)
            for h in handlers[topic]:
                h(msg, t)
            done += 1
            if progress is not None and done % PROGRESS_EVERY == 0:
                progress(done, total)
    except BaseException:
        if pipe is not None:
            pipe.abort()
        raise
    if pipe is not None:
        pipe.finish()
    if progress is not None:
        progress(done, total)


def _dvl_series(c: _Collector, warnings: list[str]) -> DvlSeries:
    """The DVL samples with their validity (finite, bottom lock, three good beams, not water
    track) and velocities in the body frame FLU, counted in `c.stats`, warned in `warnings`."""
    roles, stats = c.roles, c.stats
    k = c.n_dvl
    rows = _floats(c.dvl).reshape(k, _DVL_ROW)
    vel = rows[:, 1:4].copy()
    cov = rows[:, 4:13].reshape(k, 3, 3).copy()
    finite = np.isfinite(vel).all(axis=1)
    valid = finite.copy()
    lock_flag = rows[:, 13]
    lock = np.isnan(lock_flag) | (lock_flag != 0)
    has_lock = bool(np.any(~np.isnan(lock_flag)))
    native_marine = c.dvl_type == T.DVL and roles.dvl_layout is None
    if has_lock:
        if native_marine and not lock.any() and k:
            # marine_acoustic_msgs has no lock flag; drivers that never set
            # beam_velocities_valid report derived velocities only: fall back to the beam count.
            warnings.append(f"{roles.dvl}: beam_velocities_valid is never set; validity from "
                            "num_good_beams only")
        else:
            valid &= lock
    # Good / locked beams (-1: not reported). A 3-D velocity needs three beams. Drivers that
    # never fill num_good_beams leave it 0: then the count is not used.
    ngb = rows[:, 15].astype(int)
    known = ngb >= 0
    if native_marine and not (ngb > 0).any():
        known[:] = False
    valid &= ~known | (ngb >= 3)
    water = rows[:, 16] != 0
    valid &= ~water
    stats["dvl_nonfinite"] = int((~finite).sum())
    stats["dvl_water_track"] = int(water.sum())
    stats["dvl_invalid"] = int((~valid).sum())
    if c.frame == "ned":
        vel = vel * C.FRD_TO_FLU
        cov = cov * np.outer(C.FRD_TO_FLU, C.FRD_TO_FLU)
    vel[~finite] = np.nan
    if stats["dvl_nonfinite"]:
        warnings.append(f"{roles.dvl}: {stats['dvl_nonfinite']} DVL messages with NaN/inf "
                        "velocity, marked invalid")
    if stats["dvl_water_track"]:
        warnings.append(f"{roles.dvl}: {stats['dvl_water_track']} water-track DVL messages, "
                        "marked invalid")
    if k and stats["dvl_invalid"]:
        warnings.append(f"{roles.dvl}: {stats['dvl_invalid']} of {k} DVL velocities invalid "
                        "(no bottom lock, too few beams or not finite)")
    return DvlSeries(rows[:, 0].copy(), vel, cov, valid, rows[:, 14].copy())


def _heading_series(c: _Collector, warnings: list[str]) -> HeadingSeries:
    if c.stats["heading_missing"]:
        warnings.append(f"{c.roles.heading}: {c.stats['heading_missing']} heading messages without a usable "
                        "orientation (none, zero, non-unit or not finite), skipped")
    sigma = _floats(c.hd_s) if c.head_cov else None
    return HeadingSeries(_floats(c.hd_t), _floats(c.hd_y), sigma)


def _altitude_series(c: _Collector, dvl: DvlSeries, warnings: list[str]) -> AltitudeSeries | None:
    """The altitude role's series: the DVL's own altitudes when the role is the DVL topic."""
    roles = c.roles
    if not roles.altitude:
        return None
    if roles.altitude == roles.dvl:
        m = np.isfinite(dvl.altitude)
        return AltitudeSeries(dvl.t[m], dvl.altitude[m])
    if c.stats["altitude_invalid"]:
        warnings.append(f"{roles.altitude}: {c.stats['altitude_invalid']} ranges out of limits, skipped")
    return AltitudeSeries(_floats(c.al_t), _floats(c.al_v))


def _image_ok(c: _Collector, warnings: list[str]) -> np.ndarray:
    """Per image, decoded or not (all True when the images were not decoded in this read)."""
    if c.pipe is None:
        return np.ones(len(c.im_t), dtype=bool)
    image_ok = np.array(c.pipe.ok, dtype=bool)
    c.stats["images_undecodable"] = int((~image_ok).sum())
    for reason, count in sorted(c.pipe.errors.items()):
        warnings.append(f"{c.roles.images}: {count} image(s) undecodable, skipped ({reason})")
    return image_ok


def _empty_and_unreadable(c: _Collector, warnings: list[str]) -> None:
    for role, count in (("dvl", c.n_dvl), ("heading", len(c.hd_t)), ("images", len(c.im_t))):
        if count == 0 and getattr(c.roles, role):
            warnings.append(f"{getattr(c.roles, role)}: no usable {role} messages were read")
    for kind in ("camera_info_unreadable", "tf_static_unreadable"):
        if c.stats.get(kind):
            warnings.append(f"{c.stats[kind]} {kind.split('_unreadable')[0]} message(s) could not be read, skipped")


def stream_survey(src: LogSource, topics: list[TopicInfo], roles: Roles, selection: TopicSelection,
                  image_sink: Callable[[int, float, np.ndarray | None], None] | None,
                  progress: Callable[[int, int], None] | None, image_reduce: int,
                  image_pipe: Any = None) -> SurveyLog:
    """Read `src`'s messages of the chosen roles in log-time order into a SurveyLog (see
    `replay.logs.open.LogFile.read`, which checks the roles first), gated for plausibility
    (`replay.logs.plausibility`).

    image_pipe: what decodes the images in place of the reader's own threads, for images decoded
    elsewhere (on a cluster's workers, `replay.distributed.mission`): `payload(msg)`,
    `submit(index, t_s, payload)`, `finish()`, `abort()`, and after `finish` the per-image `ok`
    list, the `errors` {reason: count} and the decoded `shape` (h, w) or None."""
    by_name = {t.name: t for t in topics}
    img_type = by_name[roles.images].msgtype if roles.images else None
    pipe: Any = None
    payload_of: Callable[[Any], tuple] = lambda msg: image_payload(msg, img_type or "")
    if image_pipe is not None and img_type:
        pipe, payload_of = image_pipe, image_pipe.payload
    elif image_sink is not None and img_type:
        pipe = ImagePipe(image_sink, image_reduce)
    warnings: list[str] = []
    c = _Collector(by_name, roles, selection, pipe, payload_of)
    handlers = c.handlers(topics)
    _read_messages(src, _Clock(src.start_ns, warnings), handlers, sum(by_name[n].count for n in handlers),
                   progress, pipe)
    warnings[:0] = [*src.warnings, *roles.warnings]

    dvl = _dvl_series(c, warnings)
    heading = _heading_series(c, warnings)
    altitude = _altitude_series(c, dvl, warnings)
    truth = None
    if roles.ground_truth:
        p = _floats(c.gt_p).reshape(-1, 3)
        truth = PoseSeries(_floats(c.gt_t), p[:, :2], p[:, 2])
    image_ok = _image_ok(c, warnings)
    _empty_and_unreadable(c, warnings)
    return gate_survey(SurveyLog(
        path=src.path, format=src.format, t0_ns=src.start_ns,
        duration_s=max(0.0, (src.end_ns - src.start_ns) / 1e9), roles=roles, frame=selection.frame,
        dvl=dvl, heading=heading, image_t=_floats(c.im_t),
        image_ok=image_ok, altitude=altitude, ground_truth=truth, topics=topics,
        warnings=warnings, image_shape=pipe.shape if pipe else None, image_reduce=image_reduce,
        images_decoded=pipe is not None, stats=c.stats, camera_infos=tuple(c.infos.values()),
        static_transforms=tuple(c.transforms), image_frame_id=c.image_frame[0] if c.image_frame else None,
        navsat=c.fix_series(), depth=c.depth_series()))


def stream_images(src: LogSource, topics: list[TopicInfo], roles: Roles,
                  image_sink: Callable[[int, float, np.ndarray | None], None], image_reduce: int) -> int:
    """Read only the image topic of `src` again, decoding each image shrunk `image_reduce` times
    and handing it to `image_sink(index, t_s, image_or_None)` in stream order (the same
    indices as SurveyLog.image_t; t_s from the log time). Returns the number of images."""
    if roles.images is None:      # `require_roles` has checked it
        raise ValueError("an image read needs the images role")
    img_type = {t.name: t for t in topics}[roles.images].msgtype
    pipe = ImagePipe(image_sink, image_reduce)
    n = 0
    try:
        for _, log_ns, msg in src.messages({roles.images}):
            pipe.submit(n, (log_ns - src.start_ns) / 1e9, image_payload(msg, img_type))
            n += 1
    except BaseException:
        pipe.abort()
        raise
    pipe.finish()
    return n
