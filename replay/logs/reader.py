"""The streaming read of a survey log into typed sensor series (`SurveyLog`).

Times in the returned series are seconds since the log start (`t0_ns`, the first message's
log time). Sample times are the messages' header stamps when a topic's stamps agree with its
log times (within `STAMP_TOLERANCE_S` on the first message), otherwise the log (receive)
times, with a warning. Images are decoded on worker threads and handed to a sink in order;
no image is kept.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from . import convert as C
from . import types as T
from .camera_meta import Intrinsics, StaticTransform, transforms_from_message
from .plausibility import gate_survey
from .samples import AltitudeSeries, DvlSeries, HeadingSeries, PoseSeries, Roles, SurveyLog, TopicInfo
from .selection import TopicSelection
from .source import LogSource

STAMP_TOLERANCE_S = 60.0       # header stamps further than this from log time: another clock
IMAGE_QUEUE = 6                # images decoding ahead of the sink (bounds memory)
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


def decode_payload(payload: tuple, reduce: int, scaler: Callable) -> tuple[np.ndarray | None, str | None]:
    """(grey uint8 image, None), or (None, the reason it cannot be decoded)."""
    try:
        return C.decode_image(payload, reduce, scaler), None
    except C.ImageError as exc:
        return None, str(exc)
    except Exception as exc:  # OpenCV errors on hostile data
        return None, f"{type(exc).__name__}: {exc}"


def image_payload(msg: Any, msgtype: str) -> tuple:
    """What `decode_payload` decodes, taken from an image message of `msgtype`; an unreadable
    message gives a payload that decodes to its reason."""
    try:
        return C.compressed_payload(msg) if msgtype == T.COMPRESSED else C.raw_payload(msg)
    except Exception as exc:
        return ("raw", f"unreadable ({exc})", 0, 0, 0, False, np.zeros(0, np.uint8))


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
        return decode_payload(payload, self.reduce, self.scaler)

    def submit(self, index: int, t: float, payload: tuple) -> None:
        self.pending.append((index, t, self.pool.submit(self._decode, payload)))
        while self.pending and (len(self.pending) > IMAGE_QUEUE or self.pending[0][2].done()):
            self._deliver()

    def _deliver(self) -> None:
        index, t, fut = self.pending.popleft()
        img, err = fut.result()
        if err is None and self.shape is not None and tuple(img.shape[:2]) != self.shape:
            # A camera does not change size mid-mission; a corrupted header (or another camera
            # on the topic) would break the footprint model: dropped and counted.
            err = (f"decoded size {img.shape[1]}x{img.shape[0]} differs from the topic's "
                   f"{self.shape[1]}x{self.shape[0]}")
            img = None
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


def stream_survey(src: LogSource, topics: list[TopicInfo], roles: Roles, selection: TopicSelection,
                  image_sink: Callable[[int, float, np.ndarray | None], None] | None,
                  progress: Callable[[int, int], None] | None, image_reduce: int,
                  image_pipe: Any = None) -> SurveyLog:
    """Read `src`'s messages of the chosen roles in log-time order into a SurveyLog (see
    `replay.logs.open.LogFile.read`, which checks the roles first).

    image_pipe: what decodes the images in place of the reader's own threads, for images decoded
    elsewhere (on a cluster's workers, `replay.distributed.mission`): `payload(msg)`,
    `submit(index, t_s, payload)`, `finish()`, `abort()`, and after `finish` the per-image `ok`
    list, the `errors` {reason: count} and the decoded `shape` (h, w) or None."""
    frame, heading_units = selection.frame, selection.heading_units
    by_name = {t.name: t for t in topics}
    warnings: list[str] = []
    clock = _Clock(src.start_ns, warnings)
    stats = {"dvl_nonfinite": 0, "dvl_invalid": 0, "dvl_water_track": 0, "heading_missing": 0,
             "images_undecodable": 0, "altitude_invalid": 0}

    dvl_type = by_name[roles.dvl].msgtype
    layout = roles.dvl_layout
    head_type = by_name[roles.heading].msgtype
    img_type = by_name[roles.images].msgtype if roles.images else None
    alt_from_dvl = roles.altitude is not None and roles.altitude == roles.dvl
    gt_type = by_name[roles.ground_truth].msgtype if roles.ground_truth else None

    dv_t, dv_v, dv_c, dv_lock, dv_alt, dv_ngb, dv_water = [], [], [], [], [], [], []
    hd_t, hd_y, hd_s = [], [], []
    al_t, al_v = [], []
    gt_t, gt_p = [], []
    im_t: list[float] = []
    image_frame: list[str] = []
    infos: dict[str, Intrinsics] = {}
    transforms: list[StaticTransform] = []
    pipe = _ImagePipe(image_sink, image_reduce) if image_sink is not None and img_type else None
    payload_of = C.compressed_payload if img_type == T.COMPRESSED else C.raw_payload
    if image_pipe is not None and img_type:
        pipe, payload_of = image_pipe, image_pipe.payload
    head_cov = head_type in C.HEADING_COVARIANCE_TYPES

    # topic -> handlers; one topic may serve several roles (Odometry: DVL and heading)
    def on_dvl(msg, t):
        v, cov, lock, alt, ngb, water = C.dvl_values(msg, dvl_type, layout)
        for series, value in ((dv_t, t), (dv_v, v), (dv_c, cov), (dv_lock, lock), (dv_alt, alt),
                              (dv_ngb, ngb), (dv_water, water)):
            series.append(value)

    def keep_finite(t: float, value: float, times: list, values: list, dropped: str) -> None:
        if math.isfinite(value):
            times.append(t)
            values.append(value)
        else:
            stats[dropped] += 1

    def on_heading(msg, t):
        n = len(hd_t)
        keep_finite(t, C.heading_yaw(msg, head_type, frame, heading_units), hd_t, hd_y, "heading_missing")
        if head_cov and len(hd_t) > n:
            hd_s.append(C.heading_sigma(msg, head_type))

    def on_image(msg, t):
        idx = len(im_t)
        im_t.append(t)
        if not image_frame:
            header = getattr(msg, "header", None)
            image_frame.append(str(header.frame_id) if header is not None else "")
        if pipe is not None:
            try:
                payload = payload_of(msg)
            except Exception as exc:
                payload = ("raw", f"unreadable ({exc})", 0, 0, 0, False, np.zeros(0, np.uint8))
            pipe.submit(idx, t, payload)

    def on_range(msg, t):
        keep_finite(t, C.range_value(msg), al_t, al_v, "altitude_invalid")

    def on_gt(msg, t):
        gt_t.append(t)
        gt_p.append(C.pose_values(msg, gt_type, frame))

    def on_camera_info(topic: str):
        def keep_first(msg, t):
            if topic not in infos:
                try:
                    infos[topic] = Intrinsics.from_message(topic, msg)
                except (AttributeError, TypeError, ValueError):
                    stats["camera_info_unreadable"] = stats.get("camera_info_unreadable", 0) + 1
        return keep_first

    def on_tf_static(msg, t):
        try:
            transforms.extend(transforms_from_message(msg))
        except (AttributeError, TypeError, ValueError):
            stats["tf_static_unreadable"] = stats.get("tf_static_unreadable", 0) + 1

    handlers: dict[str, list] = {}
    handlers.setdefault(roles.dvl, []).append(on_dvl)
    handlers.setdefault(roles.heading, []).append(on_heading)
    if roles.images:
        handlers.setdefault(roles.images, []).append(on_image)
    # The first message of every CameraInfo topic (the camera stage matches one to the images
    # by namespace or frame_id) and the static transforms (the camera mount).
    for t in topics:
        if t.msgtype == T.CAMERA_INFO and t.count > 0:
            handlers.setdefault(t.name, []).append(on_camera_info(t.name))
    if roles.tf_static:
        handlers.setdefault(roles.tf_static, []).append(on_tf_static)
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
    warnings[:0] = [*src.warnings, *roles.warnings]

    # ---- DVL arrays, validity, frame
    k = len(dv_t)
    vel = np.array(dv_v, dtype=float).reshape(k, 3)
    cov = np.array(dv_c, dtype=float).reshape(k, 3, 3)
    finite = np.isfinite(vel).all(axis=1)
    valid = finite.copy()
    lock = np.array([x if x is not None else True for x in dv_lock], dtype=bool)
    has_lock = any(x is not None for x in dv_lock)
    native_marine = dvl_type == T.DVL and layout is None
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
    ngb = np.array(dv_ngb, dtype=int).reshape(k)
    known = ngb >= 0
    if native_marine and not (ngb > 0).any():
        known[:] = False
    valid &= ~known | (ngb >= 3)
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
        warnings.append(f"{roles.heading}: {stats['heading_missing']} heading messages without a usable "
                        "orientation (none, zero, non-unit or not finite), skipped")
    hd_sigma = np.array(hd_s, dtype=float) if head_cov else None
    heading_series = HeadingSeries(np.array(hd_t, dtype=float), np.array(hd_y, dtype=float), hd_sigma)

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
        if len(arr) == 0 and getattr(roles, role):
            warnings.append(f"{getattr(roles, role)}: no usable {role} messages were read")
    for kind in ("camera_info_unreadable", "tf_static_unreadable"):
        if stats.get(kind):
            warnings.append(f"{stats[kind]} {kind.split('_unreadable')[0]} message(s) could not be read, skipped")

    return gate_survey(SurveyLog(
        path=src.path, format=src.format, t0_ns=src.start_ns,
        duration_s=max(0.0, (src.end_ns - src.start_ns) / 1e9), roles=roles, frame=frame,
        dvl=dvl_series, heading=heading_series, image_t=np.array(im_t, dtype=float),
        image_ok=image_ok, altitude=altitude_series, ground_truth=gt_series, topics=topics,
        warnings=warnings, image_shape=pipe.shape if pipe else None, image_reduce=image_reduce,
        images_decoded=pipe is not None, stats=stats, camera_infos=tuple(infos.values()),
        static_transforms=tuple(transforms), image_frame_id=image_frame[0] if image_frame else None))


def stream_images(src: LogSource, topics: list[TopicInfo], roles: Roles,
                  image_sink: Callable[[int, float, np.ndarray | None], None], image_reduce: int) -> int:
    """Read only the image topic of `src` again, decoding each image shrunk `image_reduce` times
    and handing it to `image_sink(index, t_s, image_or_None)` in stream order (the same
    indices as SurveyLog.image_t; t_s from the log time). Returns the number of images."""
    img_type = {t.name: t for t in topics}[roles.images].msgtype
    payload_of = C.compressed_payload if img_type == T.COMPRESSED else C.raw_payload
    pipe = _ImagePipe(image_sink, image_reduce)
    n = 0
    try:
        for _, log_ns, msg in src.messages({roles.images}):
            try:
                payload = payload_of(msg)
            except Exception as exc:
                payload = ("raw", f"unreadable ({exc})", 0, 0, 0, False, np.zeros(0, np.uint8))
            pipe.submit(n, (log_ns - src.start_ns) / 1e9, payload)
            n += 1
    except BaseException:
        pipe.abort()
        raise
    pipe.finish()
    return n
