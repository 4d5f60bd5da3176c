"""Value-level mutants: the log is rewritten sound in the same format (rosbags reads it back
without complaint) but some values are hostile. The source is read once in log-time order; each
message is dropped, moved in log time, duplicated, deserialised and edited, or copied byte for
byte, as the plan (value_plan) says."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .records import MutantError, ValueEdit
from .sinks import open_sink
from .value_edits import apply_setting
from .value_plan import LogSpan, Plan, Topic, plan_values

IMAGE = "sensor_msgs/msg/Image"


def _flat_fields(ts: Any, msgtype: str, prefix: str = "", depth: int = 0) -> dict[str, str]:
    """Dotted paths of the scalar fields of `msgtype` (through nested messages, not arrays) ->
    their base type ("float64", "uint32", "string"...)."""
    out: dict[str, str] = {}
    if depth > 8 or msgtype not in ts.fielddefs:
        return out
    for name, (node, spec) in ts.fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        if int(node) == 1:          # BASE
            out[path] = spec[0]
        elif int(node) == 2:        # NAME: a nested message
            out.update(_flat_fields(ts, spec, path + ".", depth + 1))
    return out


def _ensure_image_type(ts: Any, fmt: str) -> None:
    """Register sensor_msgs/msg/Image (from rosbags' own store) when the log does not define it."""
    if IMAGE in ts.fielddefs:
        return
    from rosbags.typesys import Stores, get_typestore

    ref = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    ts.register({IMAGE: ref.fielddefs[IMAGE]})


def _to_raw(msg: Any, ts: Any) -> Any:
    """CompressedImage -> sensor_msgs/Image mono8 (decoded with OpenCV), same header."""
    import cv2

    img = cv2.imdecode(np.asarray(msg.data, np.uint8).reshape(-1), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MutantError("a source CompressedImage does not decode; cannot convert it to raw")
    h, w = img.shape
    return ts.types[IMAGE](header=msg.header, height=h, width=w, encoding="mono8",
                           is_bigendian=0, step=w, data=img.reshape(-1).copy())


def _log_span(reader: Any, fmt: str) -> LogSpan:
    """The topics of an open rosbags reader (counts summed over connections), sorted by name."""
    ts = reader.typestore
    by_topic: dict[str, Topic] = {}
    for c in sorted(reader.connections, key=lambda c: (c.topic, c.id)):
        t = by_topic.setdefault(c.topic, Topic(c.topic, c.msgtype, 0, _flat_fields(ts, c.msgtype)))
        t.count += int(c.msgcount)
    topics = sorted(by_topic.values(), key=lambda t: t.name)
    return LogSpan(topics, fmt, int(reader.start_time), int(reader.end_time))


def _copy(reader: Any, sink: Any, plan: Plan, edits: list[ValueEdit]) -> None:
    """Write every message of `reader` to `sink` as `plan` says, recording each edit."""
    ts = reader.typestore
    handles: dict[int, tuple[Any, str, str]] = {}
    for c in sorted(reader.connections, key=lambda c: c.id):
        if c.topic == plan.to_raw:
            handles[c.id] = (sink.add(plan.raw_topic, IMAGE, None), plan.raw_topic, IMAGE)
        else:
            handles[c.id] = (sink.add(c.topic, c.msgtype, c), c.topic, c.msgtype)
    seen: dict[str, int] = {}
    for conn, t_ns, raw in reader.messages():
        i = seen.get(conn.topic, 0)
        seen[conn.topic] = i + 1
        key = (conn.topic, i)
        handle, out_topic, out_type = handles[conn.id]
        w = plan.drop_window
        if key in plan.drop or (w is not None and w[0] <= t_ns < w[1] and w[2] in (None, conn.topic)):
            edits.append(ValueEdit(conn.topic, i, "drop"))
            continue
        data = raw
        settings = plan.sets.get((out_topic, i)) or plan.sets.get(key)
        if settings or conn.topic == plan.to_raw:
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == plan.to_raw:
                msg = _to_raw(msg, ts)
            for path, value in settings or ():
                done = apply_setting(msg, path, value)
                edits.append(ValueEdit(out_topic, i, "set", path, done))
            data = sink.serialize(msg, out_type)
        t_out = plan.log_times.get(key, t_ns)
        if t_out != t_ns:
            edits.append(ValueEdit(conn.topic, i, "log_time", "", t_out))
        sink.write(handle, t_out, data)
        for _ in range(plan.dups.get(key, 0)):
            sink.write(handle, t_out + plan.dup_offset_ns, data)
        if key in plan.dups:
            edits.append(ValueEdit(conn.topic, i, "duplicate", str(plan.dup_offset_ns), plan.dups[key]))


def value_mutant(source: Path, out: Path, fmt: str, kind: str,
                 rng: np.random.Generator) -> tuple[str, list[ValueEdit]]:
    """Write the value-level mutant `kind` of `source` at `out`; return (note, edits)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([source]) as reader:
        plan = plan_values(kind, rng, _log_span(reader, fmt))
        if plan.to_raw:
            _ensure_image_type(reader.typestore, fmt)
        sink: Any = open_sink(fmt, out, reader.typestore, source)
        edits: list[ValueEdit] = []
        if plan.to_raw:
            edits.append(ValueEdit(plan.to_raw, -1, "retype", "", f"{plan.raw_topic} {IMAGE}"))
        try:
            _copy(reader, sink, plan, edits)
        finally:
            sink.close()
    if not edits or all(e.op == "retype" for e in edits):
        raise MutantError(f"kind {kind}: nothing was changed ({plan.note})")
    return plan.note, edits
