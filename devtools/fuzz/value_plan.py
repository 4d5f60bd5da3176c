"""The plan of a value-level mutant: which messages of which topics get which hostile values,
drawn from the mutant's random stream. The copy loop (value_level) carries it out.

Targets are found by message structure (a `velocity` Vector3, an `orientation` quaternion, a
`header`...), not by topic names, so any log of these types works. Every planner draws from the
random stream in a fixed order, so a plan is a pure function of (kind, seed, the log's topics)."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .records import DAY_S, INT32_MAX, NS, UINT32_MAX, YEAR_S, MutantError

#: "A few messages": at most this many are picked when a mutant does not hit a run or a topic.
FEW = 5


@dataclass
class Topic:
    """A topic of the source log: its type, message count and scalar fields (dotted path -> base type)."""

    name: str
    msgtype: str
    count: int
    fields: dict[str, str]


@dataclass(frozen=True)
class LogSpan:
    """What a planner knows of the source log: its topics (sorted by name), its format and its
    first and last log times (ns)."""

    topics: list[Topic]
    fmt: str
    start_ns: int
    end_ns: int


@dataclass
class Plan:
    """What the copy loop does: per (topic, index) field settings, drops, duplicates, log
    times; whole-topic conversions; a log-time window to drop."""

    note: str = ""
    sets: dict[tuple[str, int], list[tuple[str, Any]]] = field(default_factory=dict)
    drop: set[tuple[str, int]] = field(default_factory=set)
    drop_window: tuple[int, int, str | None] | None = None     # [t0, t1) ns, topic or all
    dups: dict[tuple[str, int], int] = field(default_factory=dict)
    dup_offset_ns: int = 0
    log_times: dict[tuple[str, int], int] = field(default_factory=dict)
    to_raw: str | None = None                                   # CompressedImage topic -> Image
    raw_topic: str = ""

    def set_all(self, t: Topic, idx: list[int], pairs: list[tuple[str, Any]]) -> None:
        """Set every (field, value) of `pairs` on the messages `idx` of topic `t`."""
        for i in idx:
            self.sets.setdefault((t.name, i), []).extend(pairs)

    def add(self, topic: str, idx: list[int], setting: tuple[str, Any]) -> None:
        """Append one (field, value) setting to the messages `idx` of `topic`."""
        for i in idx:
            self.sets.setdefault((topic, i), []).append(setting)


def _where(t: Topic, idx: list[int], how: str) -> str:
    shown = idx if len(idx) <= 8 else f"{idx[:3]}..{idx[-1]}"
    return f"{t.name} ({how}: {len(idx)} of {t.count}, index {shown})"


def _pick(rng: np.random.Generator, count: int, allow_all: bool = True) -> tuple[list[int], str]:
    """Message indices: a few (70 %), a contiguous run of 10-30 % (15 %), or all (15 %)."""
    r = rng.random()
    if count <= 0:
        raise MutantError("topic has no messages")
    if r < 0.70 or count < 4 or (not allow_all and r >= 0.85):
        k = int(rng.integers(1, min(count, FEW) + 1))
        return sorted(int(i) for i in rng.choice(count, size=k, replace=False)), "a few messages"
    if r < 0.85:
        n = max(1, int(count * rng.uniform(0.1, 0.3)))
        a = int(rng.integers(0, count - n + 1))
        return list(range(a, a + n)), f"a run of {n} messages"
    return list(range(count)), "every message"


def _choose(rng: np.random.Generator, topics: Sequence[Topic], what: str, kind: str) -> Topic:
    if not topics:
        raise MutantError(f"kind {kind}: the log has no topic with {what}")
    return topics[int(rng.integers(len(topics)))]


def _vector_prefix(t: Topic) -> str:
    for p in ("velocity", "twist.twist.linear", "twist.linear"):
        if f"{p}.x" in t.fields:
            return p
    raise AssertionError(t)  # pragma: no cover - filtered by _velocity_topics


def _velocity_topics(topics: Iterable[Topic]) -> list[Topic]:
    return [t for t in topics if t.count and any(f"{p}.x" in t.fields and t.fields[f"{p}.x"] == "float64"
                                                 for p in ("velocity", "twist.twist.linear", "twist.linear"))]


def _quat_prefixes(t: Topic) -> list[str]:
    return [f[:-2] for f in t.fields if f.endswith(("orientation.w", "quaternion.w"))]


def _stamp_limits(fmt: str) -> tuple[int, int]:
    """Header-stamp seconds that both sides agree on: ROS 2 stores int32; ROS 1 stores uint32,
    which rosbags packs as int32, so 0..2**31-1 there."""
    return (0, INT32_MAX) if fmt == "ros1" else (-2**31, INT32_MAX)


def _log_time_max(fmt: str) -> int:
    """Largest log time (ns) the container stores: ROS 1 uint32 s, sqlite int64, MCAP uint64."""
    return {"ros1": UINT32_MAX * NS + NS - 1, "ros2": 2**63 - 1, "mcap": 2**64 - 1}[fmt]


# ------------------------------------------------------------------------------------ planners
def _plan_velocity(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """dvl_nonfinite, dvl_huge: non-finite or absurd components of a velocity vector."""
    t = _choose(rng, _velocity_topics(log.topics), "a velocity vector", kind)
    idx, how = _pick(rng, t.count)
    pre = _vector_prefix(t)
    axes = [a for a in "xyz" if rng.random() < 0.5] or [str(rng.choice(list("xyz")))]
    pool = ((math.nan, math.inf, -math.inf) if kind == "dvl_nonfinite" else
            (1e300, -1e300, 1.7976931348623157e308, 1e150, 1e30, 1e9, 1e3, 50.0, -50.0))
    v = float(rng.choice(pool))
    plan.set_all(t, idx, [(f"{pre}.{a}", v) for a in axes])
    plan.note = f"{pre}.{'/'.join(axes)} = {v!r} on {_where(t, idx, how)}"


def _plan_dvl_flags(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """dvl_flags: a DVL validity flag, mode or beam count set to a wrong value."""
    flag_names = ("beam_velocities_valid", "velocity_valid", "num_good_beams", "velocity_mode",
                  "beam_ranges_valid", "valid", "bottom_lock")
    cands = [t for t in log.topics if t.count and any(f in t.fields for f in flag_names)]
    t = _choose(rng, cands, "a DVL validity flag", kind)
    idx, how = _pick(rng, t.count)
    present = [f for f in flag_names if f in t.fields]
    name = str(rng.choice(present))
    typ = t.fields[name]
    if typ == "bool":
        value: Any = bool(rng.random() < 0.5)
    elif name == "velocity_mode":
        value = int(rng.choice([0, 2, 3, 255]))
    else:
        value = int(rng.choice([0, 1, 2, 5, 255]))
    plan.set_all(t, idx, [(name, value)])
    plan.note = f"{name} = {value!r} on {_where(t, idx, how)}"


def _plan_altitude(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """altitude: a negative, zero, absurd or non-finite altitude or range."""
    cands = [t for t in log.topics if t.count and (t.fields.get("altitude") in ("float64", "float32")
                                                   or t.fields.get("range") == "float32")]
    t = _choose(rng, cands, "an altitude or range field", kind)
    name = "altitude" if "altitude" in t.fields else "range"
    idx, how = _pick(rng, t.count)
    v = float(rng.choice([-1.5, -1e6, 0.0, 1e-9, 1e6, 1e300, math.nan, math.inf, -math.inf]))
    plan.set_all(t, idx, [(name, v)])
    plan.note = f"{name} = {v!r} on {_where(t, idx, how)}"


def _plan_quaternion(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """quat_zero: an all-zero quaternion; quat_nonunit: one scaled off the unit sphere, or one
    component non-finite or absurd."""
    cands = [t for t in log.topics if t.count and _quat_prefixes(t)]
    t = _choose(rng, cands, "a quaternion", kind)
    pre = str(rng.choice(sorted(_quat_prefixes(t))))
    idx, how = _pick(rng, t.count)
    if kind == "quat_zero":
        plan.note = f"{pre} = (0, 0, 0, 0) on {_where(t, idx, how)}"
        plan.set_all(t, idx, [(f"{pre}.{a}", 0.0) for a in "xyzw"])
    elif rng.random() < 0.6:
        s = float(rng.choice([1e-9, 1e-4, 0.5, 2.0, 1e4, 1e150, 1e300]))
        plan.add(t.name, idx, (pre, ("scale", s)))
        plan.note = f"{pre} scaled by {s!r} on {_where(t, idx, how)}"
    else:
        a = str(rng.choice(list("xyzw")))
        v = float(rng.choice([math.nan, math.inf, -math.inf, 1e300]))
        plan.set_all(t, idx, [(f"{pre}.{a}", v)])
        plan.note = f"{pre}.{a} = {v!r} on {_where(t, idx, how)}"


def _plan_pose(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """pose_hostile: non-finite or absurd horizontal position."""
    cands = [t for t in log.topics if t.count and any(f.endswith("position.x") for f in t.fields)]
    t = _choose(rng, cands, "a pose position", kind)
    pre = sorted(f[:-2] for f in t.fields if f.endswith("position.x"))[0]
    idx, how = _pick(rng, t.count)
    axes = [a for a in "xy" if rng.random() < 0.6] or ["x"]
    v = float(rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e9]))
    plan.set_all(t, idx, [(f"{pre}.{a}", v) for a in axes])
    plan.note = f"{pre}.{'/'.join(axes)} = {v!r} on {_where(t, idx, how)}"


def _plan_image_junk(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """image_junk: image bytes replaced (the variants are in value_edits)."""
    cands = [t for t in log.topics if t.count and t.msgtype in
             ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")]
    t = _choose(rng, cands, "images", kind)
    idx, how = _pick(rng, t.count)
    variants = ["random", "empty", "prefix", "header_kept", "huge_random"]
    if t.msgtype == "sensor_msgs/msg/CompressedImage":
        variants += ["jpeg_bomb", "format"]
    which = str(rng.choice(variants))
    for i in idx:   # each message its own junk seed, drawn in message order
        plan.sets.setdefault((t.name, i), []).append(("data", ("junk", which, int(rng.integers(2**32)))))
    plan.note = f"image data {which} on {_where(t, idx, how)}"


def _plan_image_header(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """image_header: a raw image whose data disagrees with its header; a log with compressed
    images only has one topic converted to raw images first."""
    raw = [t for t in log.topics if t.count and t.msgtype == "sensor_msgs/msg/Image"]
    comp = [t for t in log.topics if t.count and t.msgtype == "sensor_msgs/msg/CompressedImage"]
    if raw:
        t = _choose(rng, raw, "images", kind)
        name = t.name
    else:
        t = _choose(rng, comp, "images", kind)
        plan.to_raw = t.name
        name = plan.raw_topic = (t.name.removesuffix("/compressed") if t.name.endswith("/compressed")
                                 else t.name + "/raw")
    idx, how = _pick(rng, t.count)
    which = str(rng.choice(["taller", "wider", "height_max", "width_max", "step_zero",
                            "step_short", "step_huge", "data_half", "data_empty", "rgb8",
                            "mono16_odd", "encoding_junk", "zero_size"]))
    plan.add(name, idx, ("", ("raw_header", which)))
    conv = f" ({t.name} converted to sensor_msgs/msg/Image on {name})" if plan.to_raw else ""
    plan.note = f"raw image header {which} on {_where(t, idx, how)}{conv}"


def _stamp_op(kind: str, rng: np.random.Generator, log: LogSpan, lo: int, hi: int) -> tuple[str, tuple]:
    """(variant name, stamp operation) of a stamp_zero / stamp_future / stamp_past mutant."""
    if kind == "stamp_zero":
        return "zero", ("stamp", "abs", 0, 0)
    if kind == "stamp_future":
        which = str(rng.choice(["plus_6_days", "plus_10_years", "plus_decades", "max", "nanosec_max"]))
        return which, {"plus_6_days": ("stamp", "add", 6 * DAY_S, 0),
                       "plus_10_years": ("stamp", "add", 10 * YEAR_S, 0),
                       "plus_decades": ("stamp", "add", 60 * YEAR_S, 0),
                       "max": ("stamp", "abs", hi, 999_999_999),
                       "nanosec_max": ("stamp", "nsec", UINT32_MAX, 0)}[which]
    which = str(rng.choice(["minus_6_days", "minus_decades", "epoch", "from_boot", "negative"]))
    if which == "negative" and lo == 0:
        which = "epoch"
    # the dict is built whole, so "negative"'s draw happens whichever variant was chosen
    return which, {"minus_6_days": ("stamp", "add", -6 * DAY_S, 0),
                   "minus_decades": ("stamp", "add", -30 * YEAR_S, 0),
                   "epoch": ("stamp", "abs", 1, 0),
                   "from_boot": ("stamp", "boot", log.start_ns, 0),
                   "negative": ("stamp", "abs", int(rng.choice([-1, lo])), 0)}[which]


def _plan_stamp(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """stamp_zero, stamp_future, stamp_past: header stamps at zero, far ahead or far behind."""
    cands = [t for t in log.topics if t.count and "header.stamp.sec" in t.fields]
    t = _choose(rng, cands, "a header stamp", kind)
    idx, how = _pick(rng, t.count)
    lo, hi = _stamp_limits(log.fmt)
    which, op = _stamp_op(kind, rng, log, lo, hi)
    plan.add(t.name, idx, ("header.stamp", (*op, lo, hi)))
    plan.note = f"header stamp {which} on {_where(t, idx, how)}"


def _plan_log_time(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """logtime_far: messages moved to far-away log times (never a whole topic)."""
    t = _choose(rng, [t for t in log.topics if t.count], "messages", kind)
    idx, how = _pick(rng, t.count, allow_all=False)
    which = str(rng.choice(["zero", "one_ns", "minus_decades", "plus_decades", "plus_6_days", "max"]))
    start_ns, top = log.start_ns, _log_time_max(log.fmt)
    value = {"zero": 0, "one_ns": 1, "minus_decades": max(0, start_ns - 30 * YEAR_S * NS),
             "plus_decades": min(top, start_ns + 30 * YEAR_S * NS),
             "plus_6_days": start_ns + 6 * DAY_S * NS, "max": top}[which]
    for i in idx:
        plan.log_times[(t.name, i)] = int(value)
    plan.note = f"log time {which} ({value} ns) on {_where(t, idx, how)}"


def _plan_drop_stretch(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """drop_stretch: a log-time window of every topic or of one, a run of one topic, or a whole
    topic dropped."""
    span = max(log.end_ns - log.start_ns, 1)
    which = str(rng.choice(["window_all", "window_topic", "topic_run", "whole_topic"],
                           p=[0.35, 0.3, 0.25, 0.1]))
    t = _choose(rng, [t for t in log.topics if t.count], "messages", kind)
    if which in ("window_all", "window_topic"):
        w = int(span * rng.uniform(0.05, 0.5))
        a = log.start_ns + int(rng.integers(0, max(1, span - w)))
        plan.drop_window = (a, a + w, t.name if which == "window_topic" else None)
        plan.note = (f"messages of {'every topic' if which == 'window_all' else t.name} dropped for "
                     f"{w / NS:.3g} s from {(a - log.start_ns) / NS:.3g} s")
        return
    if which == "whole_topic":
        idx = list(range(t.count))
    else:   # a contiguous quarter of the topic's messages
        a0 = int(rng.integers(t.count))
        idx = list(range(a0, min(t.count, a0 + max(1, t.count // 4))))
    plan.drop.update((t.name, i) for i in idx)
    plan.note = f"dropped {len(idx)} of {t.count} messages of {t.name}"


def _plan_duplicate(plan: Plan, kind: str, rng: np.random.Generator, log: LogSpan) -> None:
    """duplicate: extra copies of messages, at the same log time or 1 ms later."""
    t = _choose(rng, [t for t in log.topics if t.count], "messages", kind)
    idx, how = _pick(rng, t.count)
    copies = int(rng.choice([1, 1, 2, 10]))
    plan.dup_offset_ns = int(rng.choice([0, 0, 1_000_000]))
    for i in idx:
        plan.dups[(t.name, i)] = copies
    plan.note = (f"{copies} extra copies (log time +{plan.dup_offset_ns} ns) of {_where(t, idx, how)}")


_Planner = Callable[[Plan, str, np.random.Generator, LogSpan], None]
_PLANNERS: dict[str, _Planner] = {
    "dvl_nonfinite": _plan_velocity, "dvl_huge": _plan_velocity, "dvl_flags": _plan_dvl_flags,
    "altitude": _plan_altitude, "quat_zero": _plan_quaternion, "quat_nonunit": _plan_quaternion,
    "pose_hostile": _plan_pose, "image_junk": _plan_image_junk, "image_header": _plan_image_header,
    "stamp_zero": _plan_stamp, "stamp_future": _plan_stamp, "stamp_past": _plan_stamp,
    "logtime_far": _plan_log_time, "drop_stretch": _plan_drop_stretch, "duplicate": _plan_duplicate,
}


def plan_values(kind: str, rng: np.random.Generator, log: LogSpan) -> Plan:
    """The plan of the value-level mutant `kind` of a log, drawn from `rng`."""
    planner = _PLANNERS.get(kind)
    if planner is None:  # pragma: no cover - level_of checked the kind
        raise MutantError(f"unknown value kind {kind!r}")
    plan = Plan()
    planner(plan, kind, rng, log)
    return plan
