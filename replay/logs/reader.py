"""Public entry points for logs: `inspect_log`, `detect_roles`, `read_survey`.

Formats: MCAP files (ROS 2 CDR or ROS 1 messages), ROS 1 `.bag` files, ROS 2 bag directories
(sqlite3 or mcap storage; a bare `.db3` too). Times in the returned series are seconds since the
log start (`t0_ns`, the first message's log time). Sample times are the messages' header stamps
when a topic's stamps agree with its log times (within `STAMP_TOLERANCE_S` on the first message),
otherwise the log (receive) times, with a warning.

Role rule (several topics fit a role): the most specific type wins (see `types.ROLE_TYPES`, groups
in `RANK_GROUPS`), then the topic with the most messages, then the first name alphabetically.
Altitude comes from the DVL message when its type carries one, otherwise from a sensor_msgs/Range.
"""
from __future__ import annotations

import math
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError, MissingDataError, UsageError
from . import convert as C
from . import types as T
from .samples import (AltitudeSeries, DvlSeries, HeadingSeries, LogInfo, PoseSeries, Roles,
                      SurveyLog, TopicInfo)
from .source import LogSource

STAMP_TOLERANCE_S = 60.0       # header stamps further than this from log time: another clock
IMAGE_QUEUE = 6                # images decoding ahead of the sink (bounds memory)
PROGRESS_EVERY = 256

# Types of equal rank within a role (a raw and a compressed image are equally good).
RANK_GROUPS: dict[str, tuple[tuple[str, ...], ...]] = {
    "dvl": ((T.DVL, T.A50), (T.TWIST_COV,), (T.TWIST,), (T.ODOM,)),
    "heading": ((T.IMU,), (T.QUAT, T.POSE), (T.ODOM,), (T.POSE_COV,), (T.FLOAT64,)),
    "images": ((T.COMPRESSED, T.IMAGE),),
    "altitude": ((T.RANGE,),),
    "ground_truth": ((T.POSE,), (T.ODOM,), (T.POSE_COV,)),
}
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


# ------------------------------------------------------------------ opening
def open_source(path: str | os.PathLike) -> LogSource:
    """Open a log with the right backend; InputError (exit 3) naming the file otherwise."""
    from .mcap import MAGIC as MCAP_MAGIC, McapSource
    from .rosbag import RosbagSource

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            try:
                return RosbagSource(str(p))
            except InputError as exc:
                mcaps = sorted(p.glob("*.mcap"))
                if len(mcaps) != 1:
                    raise
                # rosbags needs an intact MCAP; the mcap reader recovers a truncated one
                src = McapSource(str(mcaps[0]))
                src.format, src.path = "ros2", str(p)
                src.warnings.insert(0, f"{p}: rosbags could not open the bag ({exc}); read its "
                                       f"MCAP storage file {mcaps[0].name} directly")
                return src
        raise InputError(f"{p}: directory is not a ROS 2 bag (no metadata.yaml); "
                         "give an .mcap or .bag file or a ROS 2 bag directory")
    if not os.access(p, os.R_OK):
        raise InputError(f"{p}: permission denied")
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{p}: file is empty (0 bytes)")
    with open(p, "rb") as f:
        head = f.read(16)
    suffix = p.suffix.lower()
    if head.startswith(MCAP_MAGIC):
        return McapSource(str(p))
    if head.startswith(ROS1_MAGIC):
        return RosbagSource(str(p))
    if head.startswith(SQLITE_MAGIC) and suffix == ".db3":
        return RosbagSource(str(p))
    if suffix == ".mcap":
        raise InputError(f"{p}: not an MCAP file (bad magic bytes); the file is corrupt or "
                         "not an MCAP log")
    if suffix == ".bag":
        raise InputError(f"{p}: not a ROS 1 bag (bad magic bytes); the file is corrupt or "
                         "not a ROS 1 bag")
    raise InputError(f"{p}: unsupported log format '{suffix or '(no extension)'}'; "
                     "give an .mcap file, a ROS 1 .bag or a ROS 2 bag directory")


def _topic_infos(src: LogSource) -> list[TopicInfo]:
    dur = (src.end_ns - src.start_ns) / 1e9
    out = []
    for t in src.topics:
        rate = (t.count - 1) / dur if dur > 0 and t.count > 1 else None
        fits = T.fits(t.name, t.msgtype, t.typesdict) if t.decodable else ()
        named = T.fits_when_named(t.name, t.msgtype, t.typesdict) if t.decodable else ()
        out.append(TopicInfo(t.name, t.msgtype, t.count, rate, None, fits, named))
    return out


def _set_topic_roles(topics: list[TopicInfo], roles: Roles) -> None:
    for t in topics:
        rs = [r for r in ("dvl", "heading", "images", "altitude", "ground_truth")
              if getattr(roles, r) == t.name]
        t.role = "+".join(rs) or None


def inspect_log(path: str | os.PathLike) -> LogInfo:
    """Format, duration, topics (type, count, rate, role) of a log, from its summary/index.

    MCAP files without a summary are scanned once (records only, nothing decoded).
    """
    with open_source(path) as src:
        topics = _topic_infos(src)
        roles = detect_roles(topics)
        _set_topic_roles(topics, roles)
        return LogInfo(format=src.format, path=str(path), t0_ns=src.start_ns,
                       duration_s=max(0.0, (src.end_ns - src.start_ns) / 1e9),
                       size_bytes=src.size_bytes, topics=topics, roles=roles,
                       end_ns=src.end_ns, message_count=sum(t.count for t in topics),
                       storage=_storage(src), warnings=list(src.warnings))


def _storage(src: LogSource) -> str | None:
    if src.format != "ros2":
        return None
    p = Path(src.path)
    files = [p] if p.is_file() else list(p.iterdir())
    if any(f.suffix == ".mcap" for f in files):
        return "mcap"
    if any(f.suffix == ".db3" for f in files):
        return "sqlite3"
    return None


# ------------------------------------------------------------------ roles
def _listing(topics: list[TopicInfo]) -> str:
    return ", ".join(f"{t.name} ({t.msgtype})" for t in topics) or "none"


def _rank(role: str, msgtype: str) -> int:
    for i, group in enumerate(RANK_GROUPS[role]):
        if msgtype in group:
            return i
    return len(RANK_GROUPS[role])


def _fits(t: TopicInfo) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(automatic, when named) roles of a topic; from the type table if not filled in."""
    fits = t.fits or T.fits(t.name, t.msgtype)
    named = t.named_fits or T.fits_when_named(t.name, t.msgtype)
    return fits, named


def detect_roles(topics: list[TopicInfo], dvl: str | None = None, heading: str | None = None,
                 images: str | None = None, altitude: str | None = None,
                 ground_truth: str | None = None) -> Roles:
    """Choose a topic for each role by message type, or take the topics named.

    A named topic that the log lacks, or whose type cannot serve the role, is a UsageError
    (exit 2) listing the log's topics. Roles without a candidate stay None (the caller decides
    whether that is fatal). `notes` explain every choice made among several candidates.
    """
    by_name = {t.name: t for t in topics}
    roles = Roles()
    named = {"dvl": dvl, "heading": heading, "images": images, "altitude": altitude,
             "ground_truth": ground_truth}
    labels = {"dvl": "--dvl", "heading": "--heading", "images": "--images",
              "altitude": "--altitude", "ground_truth": "--ground-truth"}
    for role, name in named.items():
        if name is None:
            continue
        t = by_name.get(name)
        if t is None:
            raise UsageError(f"{labels[role]} {name}: no such topic in the log; topics: "
                             f"{_listing(topics)}")
        if role not in _fits(t)[0] + _fits(t)[1]:
            need = {"dvl": "a DVL type, or a header and a geometry_msgs/Vector3 'velocity'",
                    "heading": "Imu, QuaternionStamped, PoseStamped, Odometry or Float64",
                    "images": "sensor_msgs/Image or CompressedImage",
                    "altitude": "sensor_msgs/Range or a DVL with an altitude field",
                    "ground_truth": "PoseStamped, PoseWithCovarianceStamped or Odometry"}[role]
            raise UsageError(f"{labels[role]} {name}: type {t.msgtype} cannot serve as {role} "
                             f"(needs {need})")
        setattr(roles, role, name)
        roles.notes.append(f"{role}: {name} (named on the command line)")

    for role in ("dvl", "heading", "images", "ground_truth"):
        if getattr(roles, role) is not None:
            continue
        cands = [t for t in topics if role in _fits(t)[0]]
        if not cands:
            continue
        cands.sort(key=lambda t: (_rank(role, t.msgtype), -t.count, t.name))
        best = cands[0]
        setattr(roles, role, best.name)
        if len(cands) > 1:
            roles.notes.append(
                f"{role}: chose {best.name} ({best.msgtype}, {best.count} msgs) among "
                f"{', '.join(t.name for t in cands)}: most specific type, then most messages, "
                "then name; name another with " + labels[role])

    if roles.altitude is None:
        d = by_name.get(roles.dvl) if roles.dvl else None
        if d is not None and "altitude" in _fits(d)[1]:
            roles.altitude = d.name
            ranges = [t.name for t in topics if "altitude" in _fits(t)[0]]
            if ranges:
                roles.notes.append(f"altitude: from the DVL ({d.name}) rather than "
                                   f"{', '.join(ranges)}; name one with --altitude")
        else:
            cands = sorted((t for t in topics if "altitude" in _fits(t)[0]),
                           key=lambda t: (-t.count, t.name))
            if cands:
                roles.altitude = cands[0].name
                if len(cands) > 1:
                    roles.notes.append(f"altitude: chose {cands[0].name} among "
                                       f"{', '.join(t.name for t in cands)} (most messages, "
                                       "then name); name another with --altitude")
    return roles


# ------------------------------------------------------------------ reading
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


class _ImagePipe:
    """Decode images in worker threads (OpenCV releases the GIL), hand them to the sink in order."""

    def __init__(self, sink: Callable, reduce: int) -> None:
        self.sink = sink
        self.reduce = reduce
        self.pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="img")
        self.pending: deque = deque()
        self.ok: list[bool] = []
        self.errors: dict[str, int] = {}
        self.shape: tuple[int, int] | None = None
        self.scaler = C.Mono16Scaler()

    def _decode(self, payload: tuple):
        try:
            return C.decode_image(payload, self.reduce, self.scaler), None
        except C.ImageError as exc:
            return None, str(exc)
        except Exception as exc:  # OpenCV errors on hostile data
            return None, f"{type(exc).__name__}: {exc}"

    def submit(self, index: int, t: float, payload: tuple) -> None:
        self.pending.append((index, t, self.pool.submit(self._decode, payload)))
        while self.pending and (len(self.pending) > IMAGE_QUEUE or self.pending[0][2].done()):
            self._deliver()

    def _deliver(self) -> None:
        index, t, fut = self.pending.popleft()
        img, err = fut.result()
        if err is not None:
            self.errors[err] = self.errors.get(err, 0) + 1
        elif self.shape is None:
            self.shape = (int(img.shape[0]), int(img.shape[1]))
        self.ok.append(img is not None)
        self.sink(index, t, img)

    def finish(self) -> None:
        try:
            while self.pending:
                self._deliver()
        finally:
            self.abort()

    def abort(self) -> None:
        """Drop what is still decoding (after an error: the sink is not called again)."""
        self.pending.clear()
        self.pool.shutdown(wait=True, cancel_futures=True)


def _require(roles: Roles, topics: list[TopicInfo]) -> None:
    missing = [r for r in ("dvl", "heading", "images") if getattr(roles, r) is None]
    if missing:
        raise MissingDataError(
            f"log has no {' / '.join(missing)} topic; topics: {_listing(topics)}; "
            "name them with " + ", ".join(f"--{m}" for m in missing) + " if present")


def read_survey(path: str | os.PathLike, *, dvl: str | None = None, heading: str | None = None,
                images: str | None = None, altitude: str | None = None,
                ground_truth: str | None = None, frame: str = "enu", heading_units: str = "deg",
                image_sink: Callable[[int, float, np.ndarray | None], None] | None = None,
                progress: Callable[[int, int], None] | None = None,
                image_reduce: int = 1) -> SurveyLog:
    """Read a survey log in one streaming pass (log-time order) into a SurveyLog.

    DVL velocities (body FLU, m/s), headings (ENU yaw, rad), altitude (m) and ground truth
    (ENU x, y m, yaw rad) are kept as arrays. Images are decoded only if `image_sink` is given,
    to grayscale uint8, shrunk `image_reduce` (1, 2, 4, 8) times at decode, handed to
    `image_sink(index, t_s, image_or_None)` in order and dropped. `frame="ned"` converts NED
    world / FRD body logs to ENU / FLU. `heading_units` ("deg"/"rad") applies to Float64 compass
    headings. `progress(done, total)` is called every few hundred messages.
    """
    if frame not in ("enu", "ned"):
        raise UsageError(f"--frame {frame!r}: use 'enu' or 'ned'")
    if heading_units not in ("deg", "rad"):
        raise UsageError(f"--heading-units {heading_units!r}: use 'deg' or 'rad'")
    if image_reduce not in (1, 2, 4, 8):
        raise UsageError(f"image_reduce {image_reduce!r}: use 1, 2, 4 or 8")
    with open_source(path) as src:
        topics = _topic_infos(src)
        roles = detect_roles(topics, dvl=dvl, heading=heading, images=images,
                             altitude=altitude, ground_truth=ground_truth)
        _set_topic_roles(topics, roles)
        _require(roles, topics)
        return _stream(src, topics, roles, frame, heading_units, image_sink, progress,
                       image_reduce)


def _stream(src: LogSource, topics: list[TopicInfo], roles: Roles, frame: str,
            heading_units: str, image_sink, progress, image_reduce: int) -> SurveyLog:
    by_name = {t.name: t for t in topics}
    src_by_name = {t.name: t for t in src.topics}
    warnings: list[str] = []
    clock = _Clock(src.start_ns, warnings)
    stats = {"dvl_nonfinite": 0, "dvl_invalid": 0, "dvl_water_track": 0, "heading_missing": 0,
             "images_undecodable": 0, "altitude_invalid": 0}

    dvl_type = by_name[roles.dvl].msgtype
    dvl_fields = T.field_names(dvl_type, src_by_name[roles.dvl].typesdict)
    head_type = by_name[roles.heading].msgtype
    img_type = by_name[roles.images].msgtype
    alt_from_dvl = roles.altitude is not None and roles.altitude == roles.dvl
    gt_type = by_name[roles.ground_truth].msgtype if roles.ground_truth else None

    dv_t, dv_v, dv_c, dv_lock, dv_alt, dv_ngb, dv_water = [], [], [], [], [], [], []
    hd_t, hd_y = [], []
    al_t, al_v = [], []
    gt_t, gt_p = [], []
    im_t: list[float] = []
    pipe = _ImagePipe(image_sink, image_reduce) if image_sink is not None else None
    payload_of = C.compressed_payload if img_type == T.COMPRESSED else C.raw_payload

    # topic -> handlers; one topic may serve several roles (Odometry: DVL and heading)
    def on_dvl(msg, t):
        v, cov, lock, alt, ngb, water = C.dvl_values(msg, dvl_type, dvl_fields)
        dv_t.append(t); dv_v.append(v); dv_c.append(cov); dv_lock.append(lock)
        dv_alt.append(alt); dv_ngb.append(ngb); dv_water.append(water)

    def on_heading(msg, t):
        y = C.heading_yaw(msg, head_type, frame, heading_units)
        if math.isfinite(y):
            hd_t.append(t); hd_y.append(y)
        else:
            stats["heading_missing"] += 1

    def on_image(msg, t):
        idx = len(im_t)
        im_t.append(t)
        if pipe is not None:
            try:
                payload = payload_of(msg)
            except Exception as exc:
                payload = ("raw", f"unreadable ({exc})", 0, 0, 0, False, np.zeros(0, np.uint8))
            pipe.submit(idx, t, payload)

    def on_range(msg, t):
        r = C.range_value(msg)
        if math.isfinite(r):
            al_t.append(t); al_v.append(r)
        else:
            stats["altitude_invalid"] += 1

    def on_gt(msg, t):
        gt_t.append(t); gt_p.append(C.pose_values(msg, gt_type, frame))

    handlers: dict[str, list] = {}
    handlers.setdefault(roles.dvl, []).append(on_dvl)
    handlers.setdefault(roles.heading, []).append(on_heading)
    handlers.setdefault(roles.images, []).append(on_image)
    if roles.altitude and not alt_from_dvl:
        handlers.setdefault(roles.altitude, []).append(on_range)
    if roles.ground_truth:
        handlers.setdefault(roles.ground_truth, []).append(on_gt)
    total = sum(by_name[n].count for n in handlers)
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
    warnings[:0] = src.warnings

    # ---- DVL arrays, validity, frame
    k = len(dv_t)
    vel = np.array(dv_v, dtype=float).reshape(k, 3)
    cov = np.array(dv_c, dtype=float).reshape(k, 3, 3)
    finite = np.isfinite(vel).all(axis=1)
    valid = finite.copy()
    lock = np.array([x if x is not None else True for x in dv_lock], dtype=bool)
    has_lock = any(x is not None for x in dv_lock)
    if has_lock:
        if dvl_type == T.DVL and not lock.any() and k:
            # marine_acoustic_msgs has no lock flag; drivers that never set
            # beam_velocities_valid report derived velocities only: fall back to the beam count.
            warnings.append(f"{roles.dvl}: beam_velocities_valid is never set; validity from "
                            "num_good_beams only")
        else:
            valid &= lock
    ngb = np.array(dv_ngb, dtype=int)
    if dvl_type == T.DVL and (ngb > 0).any():
        valid &= ngb >= 3  # a 3-D velocity needs three beams
    water = np.array(dv_water, dtype=bool)
    valid &= ~water
    stats["dvl_nonfinite"] = int((~finite).sum())
    stats["dvl_water_track"] = int(water.sum())
    stats["dvl_invalid"] = int((~valid).sum())
    alt = np.array(dv_alt, dtype=float)
    if frame == "ned":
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
    dvl_series = DvlSeries(np.array(dv_t, dtype=float), vel, cov, valid, alt)

    if stats["heading_missing"]:
        warnings.append(f"{roles.heading}: {stats['heading_missing']} heading messages without "
                        "an orientation, skipped")
    heading_series = HeadingSeries(np.array(hd_t, dtype=float), np.array(hd_y, dtype=float))

    altitude_series = None
    if alt_from_dvl:
        m = np.isfinite(alt)
        altitude_series = AltitudeSeries(dvl_series.t[m], alt[m])
    elif roles.altitude:
        altitude_series = AltitudeSeries(np.array(al_t, dtype=float), np.array(al_v, dtype=float))
        if stats["altitude_invalid"]:
            warnings.append(f"{roles.altitude}: {stats['altitude_invalid']} ranges out of limits, "
                            "skipped")
    gt_series = None
    if roles.ground_truth:
        p = np.array(gt_p, dtype=float).reshape(-1, 3)
        gt_series = PoseSeries(np.array(gt_t, dtype=float), p[:, :2], p[:, 2])

    n_img = len(im_t)
    if pipe is not None:
        image_ok = np.array(pipe.ok, dtype=bool)
        stats["images_undecodable"] = int((~image_ok).sum())
        for reason, count in sorted(pipe.errors.items()):
            warnings.append(f"{roles.images}: {count} image(s) undecodable, skipped ({reason})")
    else:
        image_ok = np.ones(n_img, dtype=bool)
    for role, arr in (("dvl", dv_t), ("heading", hd_t), ("images", im_t)):
        if len(arr) == 0:
            warnings.append(f"{getattr(roles, role)}: no usable {role} messages were read")

    return SurveyLog(
        path=src.path, format=src.format, t0_ns=src.start_ns,
        duration_s=max(0.0, (src.end_ns - src.start_ns) / 1e9), roles=roles, frame=frame,
        dvl=dvl_series, heading=heading_series, image_t=np.array(im_t, dtype=float),
        image_ok=image_ok, altitude=altitude_series, ground_truth=gt_series, topics=topics,
        warnings=warnings, image_shape=pipe.shape if pipe else None, image_reduce=image_reduce,
        images_decoded=pipe is not None, stats=stats)
