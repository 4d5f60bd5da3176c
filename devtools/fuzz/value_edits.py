"""Carry out one planned setting on a deserialised message: a field set to a value, a quaternion
scaled, a header stamp moved, image bytes replaced by junk, or a raw image's header made to
disagree with its data."""
from __future__ import annotations

from typing import Any

import numpy as np

from .records import NS, UINT32_MAX, MutantError


def _get(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _set(msg: Any, path: str, value: Any) -> None:
    *parents, last = path.split(".")
    for part in parents:
        msg = getattr(msg, part)
    setattr(msg, last, value)


def _junk_image(data: np.ndarray, which: str, seed: int, fmt_field: bool) -> tuple[np.ndarray, str | None]:
    """(new data, new CompressedImage format or None) for an image_junk variant."""
    r = np.random.default_rng(seed)
    n = int(data.size)
    if which == "random":
        return r.integers(0, 256, max(n, 1), dtype=np.uint8), None
    if which == "empty":
        return np.zeros(0, np.uint8), None
    if which == "prefix":
        return data[: int(r.integers(0, max(n, 1)))].copy(), None
    if which == "header_kept":
        keep = min(n, 700)
        return np.concatenate([data[:keep], r.integers(0, 256, max(n - keep, 1), dtype=np.uint8)]), None
    if which == "huge_random":
        return r.integers(0, 256, 2 * 1024 * 1024, dtype=np.uint8), None
    if which == "jpeg_bomb":
        out = data.copy()
        b = out.tobytes()
        for marker in (b"\xff\xc0", b"\xff\xc2", b"\xff\xc1"):
            p = b.find(marker)
            if p >= 0:
                h, w = [(32000, 32000), (65500, 16000), (60000, 8), (1, 65500)][int(r.integers(4))]
                out[p + 5:p + 7] = np.frombuffer(h.to_bytes(2, "big"), np.uint8)
                out[p + 7:p + 9] = np.frombuffer(w.to_bytes(2, "big"), np.uint8)
                return out, None
        return r.integers(0, 256, max(n, 1), dtype=np.uint8), None   # not a JPEG: random instead
    if which == "format" and fmt_field:
        return data, str(r.choice(["png", "", "16UC1; compressedDepth", "rgb8; tiff compressed", "\x00junk"]))
    return r.integers(0, 256, max(n, 1), dtype=np.uint8), None


def _raw_header(msg: Any, which: str) -> None:
    """Make a sensor_msgs/Image's data disagree with its height / width / step / encoding."""
    h, w = int(msg.height), int(msg.width)
    if which == "taller":
        msg.height = h * 4 + 1
    elif which == "wider":
        msg.width = w * 4 + 1
        msg.step = msg.width
    elif which == "height_max":
        msg.height = UINT32_MAX
    elif which == "width_max":
        msg.width = UINT32_MAX
        msg.step = UINT32_MAX
    elif which == "step_zero":
        msg.step = 0
    elif which == "step_short":
        msg.step = max(0, w // 2)
    elif which == "step_huge":
        msg.step = UINT32_MAX
    elif which == "data_half":
        msg.data = np.asarray(msg.data, np.uint8)[: int(np.asarray(msg.data).size) // 2].copy()
    elif which == "data_empty":
        msg.data = np.zeros(0, np.uint8)
    elif which == "rgb8":
        msg.encoding = "rgb8"          # needs 3 bytes a pixel, data holds one
    elif which == "mono16_odd":
        msg.encoding, msg.is_bigendian = "mono16", 1
        msg.width = w // 2 + 1         # 2 bytes a pixel: step no longer matches
    elif which == "encoding_junk":
        msg.encoding = "\x00\xffjunk"
    elif which == "zero_size":
        msg.height, msg.width = 0, 0
    else:  # pragma: no cover
        raise MutantError(f"unknown raw header variant {which!r}")


def apply_setting(msg: Any, path: str, value: Any) -> Any:
    """Apply one planned setting; return the value that was set (for the edit record)."""
    if isinstance(value, tuple) and value and value[0] == "scale":
        q = _get(msg, path)
        for a in "xyzw":
            setattr(q, a, float(getattr(q, a)) * value[1])
        return value
    if isinstance(value, tuple) and value and value[0] == "stamp":
        st = _get(msg, path)
        _, how, a, b, lo, hi = value
        if how == "abs":
            st.sec, st.nanosec = int(min(max(a, lo), hi)), int(b)
        elif how == "add":
            st.sec = int(min(max(int(st.sec) + a, lo), hi))
        elif how == "boot":   # stamps counted from boot: the log start is 100 s after boot
            ns = int(st.sec) * NS + int(st.nanosec) - a + 100 * NS
            st.sec, st.nanosec = int(min(max(ns // NS, lo), hi)), int(ns % NS)
        elif how == "nsec":
            st.nanosec = int(a)
        return (int(st.sec), int(st.nanosec))
    if isinstance(value, tuple) and value and value[0] == "junk":
        fmt_field = hasattr(msg, "format")
        data, new_format = _junk_image(np.asarray(msg.data, np.uint8).reshape(-1), value[1], value[2], fmt_field)
        msg.data = data
        if new_format is not None:
            msg.format = new_format
        return (value[1], int(data.size), new_format)
    if isinstance(value, tuple) and value and value[0] == "raw_header":
        _raw_header(msg, value[1])
        return (value[1], int(msg.height), int(msg.width), int(msg.step), str(msg.encoding),
                int(np.asarray(msg.data).size))
    _set(msg, path, value)
    return value
