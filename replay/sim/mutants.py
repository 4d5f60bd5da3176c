"""Seeded mutants of survey logs, for fuzzing the readers and the analysis (issue 9).

Formats: an MCAP file with ROS 2 CDR messages (`mcap`), a ROS 1 `.bag` (`ros1`), a ROS 2 bag
directory (`ros2`: metadata.yaml + sqlite3 `.db3`, or mcap storage).

Two levels of damage:

* **Byte level** (`BYTE_KINDS`): the container itself is hit: bit flips, zeroed runs, a truncation,
  a byte range spliced over another, a byte range duplicated in place. For a ROS 2 bag directory
  the kinds without a prefix hit the storage file (`.db3`); the `yaml_*` kinds (`METADATA_KINDS`)
  hit metadata.yaml instead: the same byte operations, plus `yaml_numbers` (hostile numbers in
  otherwise valid YAML) and `yaml_paths` (storage file names that are missing, duplicated, or point
  outside the bag, e.g. at /dev/zero). Half the positions are drawn uniformly over the file, a
  quarter in its first and a quarter in its last 16 KiB, where headers, schemas, indexes and
  summaries live.
* **Value level** (`VALUE_KINDS`): the container is rewritten sound in the same format (rosbags
  reads it back without complaint) but some values are hostile: non-finite or absurd DVL
  velocities, flipped validity flags, absurd altitudes, zero or non-unit quaternions, absurd
  poses, junk image bytes (including a JPEG whose header declares a giant image), raw images whose
  data disagrees with their height / width / step / encoding, zero / far-future / far-past header
  stamps, far-away log times, dropped stretches and duplicated messages. Messages the mutant does
  not touch are copied byte for byte. Targets are found by message structure (a `velocity`
  Vector3, an `orientation` quaternion, a `header`...), not by topic names, so any log of these
  types works (sample_data/mission.mcap, or `survey-replay simulate` output).

Reproducibility: a mutant is a pure function of (source log, kind, seed). The random stream is
numpy's PCG64 seeded with (seed, crc32(kind)); messages are visited in the reader's (log-time)
order; the writers are deterministic, so the same arguments give the same bytes. The source is
only read; the mutant goes to a new path, which must not exist.

Depends on numpy, OpenCV (decoding JPEGs for the raw-image kind), mcap and rosbags; nothing from
the rest of `replay`, so it can fuzz any version of the readers.

    python -m replay.sim.mutants SOURCE OUT --kind KIND --seed N
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import re
import shutil
import sys
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMATS: tuple[str, ...] = ("mcap", "ros1", "ros2")
BYTE_KINDS: tuple[str, ...] = ("bitflip", "zero_run", "truncate", "splice", "duplicate_range")
METADATA_KINDS: tuple[str, ...] = tuple(f"yaml_{k}" for k in BYTE_KINDS) + ("yaml_numbers", "yaml_paths")
VALUE_KINDS: tuple[str, ...] = (
    "dvl_nonfinite", "dvl_huge", "dvl_flags", "altitude", "quat_zero", "quat_nonunit",
    "pose_hostile", "image_junk", "image_header", "stamp_zero", "stamp_future", "stamp_past",
    "logtime_far", "drop_stretch", "duplicate")

#: Window at each end of a file where byte-level positions are drawn a quarter of the time each.
EDGE_BYTES = 16 * 1024
#: Longest zeroed / spliced / duplicated byte run.
MAX_RUN_BYTES = 4096
#: "A few messages": at most this many are picked when a mutant does not hit a run or a topic.
FEW = 5
NS = 1_000_000_000
DAY_S = 86_400
YEAR_S = 31_557_600            # Julian year
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1


class MutantError(ValueError):
    """The mutant cannot be made from this source (unknown kind, no target topic, bad path)."""


# ------------------------------------------------------------------------------------ records
@dataclass(frozen=True)
class ByteEdit:
    """One byte-level edit of `file` (a name inside a bag directory, else the log's name).

    op: flip (detail = bit), zero, truncate, splice (detail = source range and replaced
    length), duplicate, replace (yaml_numbers / yaml_paths: detail = old -> new text).
    `offset` and `length` are in the source file's bytes.
    """

    file: str
    op: str
    offset: int
    length: int
    detail: str = ""


@dataclass(frozen=True)
class ValueEdit:
    """One value-level edit. `index` is the message's position in its topic in the source
    (log-time order). op: set (`field` dotted path, `value` the new value), drop, duplicate
    (`value` extra copies, `field` the log-time offset of the copies in ns), log_time (`value`
    the new log time, ns), retype (`value` "new_topic new_type"; index -1: the whole topic)."""

    topic: str
    index: int
    op: str
    field: str = ""
    value: Any = None


@dataclass(frozen=True)
class Mutant:
    """A mutant written at `path`, made from `source` by (`kind`, `seed`)."""

    source: Path
    path: Path
    format: str
    level: str                      # "byte" or "value"
    kind: str
    seed: int
    note: str                       # the variant, in words
    edits: tuple = ()

    def to_dict(self) -> dict:
        d = asdict(self)
        d["source"], d["path"] = str(self.source), str(self.path)
        d["edits"] = [{**asdict(e), "value": _jsonable(getattr(e, "value", None))}
                      if isinstance(e, ValueEdit) else asdict(e) for e in self.edits]
        return d

    def command(self) -> str:
        """The shell command that rewrites this mutant."""
        return (f"{sys.executable} -m replay.sim.mutants {_q(self.source)} {_q(self.path)} "
                f"--kind {self.kind} --seed {self.seed}")


def _q(p: Any) -> str:
    import shlex

    return shlex.quote(str(p))


def _jsonable(v: Any) -> Any:
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, (bytes, bytearray, np.ndarray)):
        return f"<{len(v)} bytes>"
    if isinstance(v, np.generic):
        return v.item()
    return v


# ------------------------------------------------------------------------------------ helpers
def log_format(path: str | Path) -> str:
    """`mcap`, `ros1` or `ros2` from the path (a directory is a ROS 2 bag)."""
    p = Path(path)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise MutantError(f"{p}: a directory but not a ROS 2 bag (no metadata.yaml)")
        return "ros2"
    if p.suffix == ".mcap":
        return "mcap"
    if p.suffix == ".bag":
        return "ros1"
    raise MutantError(f"{p}: not an .mcap, a .bag or a ROS 2 bag directory")


def kinds(fmt: str, level: str) -> tuple[str, ...]:
    """The mutant kinds of a format at a level ("byte" or "value")."""
    if fmt not in FORMATS:
        raise MutantError(f"format {fmt!r}: need one of {FORMATS}")
    if level == "byte":
        return BYTE_KINDS + (METADATA_KINDS if fmt == "ros2" else ())
    if level == "value":
        return VALUE_KINDS
    raise MutantError(f"level {level!r}: need 'byte' or 'value'")


def level_of(kind: str) -> str:
    if kind in BYTE_KINDS or kind in METADATA_KINDS:
        return "byte"
    if kind in VALUE_KINDS:
        return "value"
    raise MutantError(f"unknown mutant kind {kind!r}; kinds: "
                      f"{', '.join(BYTE_KINDS + METADATA_KINDS + VALUE_KINDS)}")


def tree_digest(path: str | Path) -> str:
    """SHA-256 of a file, or of a directory's relative file names and contents (sorted)."""
    p = Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(f for f in p.rglob("*") if f.is_file())
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def rng_for(kind: str, seed: int) -> np.random.Generator:
    """The mutant's random stream: PCG64 seeded with (seed, crc32(kind))."""
    if int(seed) != seed or seed < 0:
        raise MutantError(f"seed {seed!r}: need an integer >= 0")
    return np.random.default_rng([int(seed), zlib.crc32(kind.encode())])


def mutate(source: str | Path, out: str | Path, kind: str, seed: int) -> Mutant:
    """Write the mutant (`kind`, `seed`) of `source` at `out` (must not exist); return it."""
    source, out = Path(source), Path(out)
    fmt = log_format(source)
    level = level_of(kind)
    if kind in METADATA_KINDS and fmt != "ros2":
        raise MutantError(f"kind {kind}: only for ROS 2 bag directories (metadata.yaml)")
    if out.exists() or out.is_symlink():
        raise MutantError(f"{out} exists; mutants are never written over anything")
    if out.resolve() == source.resolve():
        raise MutantError("the mutant must go to a new path, not over its source")
    rng = rng_for(kind, seed)
    edits: list[ByteEdit] | list[ValueEdit]
    try:
        if level == "byte":
            note, edits = _byte_mutant(source, out, fmt, kind, rng)
        else:
            note, edits = _value_mutant(source, out, fmt, kind, rng)
    except BaseException:
        if out.is_dir():
            shutil.rmtree(out, ignore_errors=True)
        elif out.exists():
            out.unlink()
        raise
    return Mutant(source, out, fmt, level, kind, int(seed), note, tuple(edits))


# ------------------------------------------------------------------------------------ byte level
def _pos(rng: np.random.Generator, size: int) -> int:
    """A byte position: uniform (1/2), in the first (1/4) or last (1/4) EDGE_BYTES."""
    edge = min(size, EDGE_BYTES)
    region = rng.choice(3, p=[0.5, 0.25, 0.25])
    if region == 0:
        return int(rng.integers(size))
    if region == 1:
        return int(rng.integers(edge))
    return int(size - edge + rng.integers(edge))


def _run(rng: np.random.Generator) -> int:
    """A run length, log-uniform in 1..MAX_RUN_BYTES."""
    return int(2 ** rng.uniform(0, math.log2(MAX_RUN_BYTES)))


def mutate_bytes(data: bytes, op: str, rng: np.random.Generator, name: str) -> tuple[bytes, str, list[ByteEdit]]:
    """Apply one byte-level operation (a BYTE_KINDS name) to `data`; never returns `data` itself."""
    size = len(data)
    if size == 0:
        raise MutantError(f"{name} is empty: nothing to mutate")
    for _ in range(64):  # redraw the rare no-op (zeros over zeros, a splice onto itself)
        buf = bytearray(data)
        edits: list[ByteEdit] = []
        if op == "bitflip":
            for _ in range(int(rng.integers(1, 9))):
                p, bit = _pos(rng, size), int(rng.integers(8))
                buf[p] ^= 1 << bit
                edits.append(ByteEdit(name, "flip", p, 1, f"bit {bit}"))
            note = f"{len(edits)} bit flip(s) in {name}"
        elif op == "zero_run":
            for _ in range(int(rng.integers(1, 4))):
                p, n = _pos(rng, size), _run(rng)
                buf[p:p + n] = bytes(len(buf[p:p + n]))
                edits.append(ByteEdit(name, "zero", p, min(n, size - p)))
            note = f"{len(edits)} zeroed run(s) in {name}"
        elif op == "truncate":
            cut = _pos(rng, size)
            del buf[cut:]
            edits.append(ByteEdit(name, "truncate", cut, size - cut))
            note = f"{name} cut to {cut} of {size} bytes"
        elif op == "splice":
            a, b, n = _pos(rng, size), _pos(rng, size), _run(rng)
            m = n if rng.random() < 0.5 else _run(rng)     # same length: sizes unchanged
            piece = data[a:a + n]
            buf[b:b + m] = piece
            edits.append(ByteEdit(name, "splice", b, min(m, size - b),
                                  f"bytes {a}..{a + len(piece)} written over {min(m, size - b)} bytes"))
            note = f"{len(piece)} bytes from {a} spliced over {min(m, size - b)} bytes at {b} in {name}"
        elif op == "duplicate_range":
            a, n = _pos(rng, size), _run(rng)
            piece = data[a:a + n]
            buf[a + len(piece):a + len(piece)] = piece
            edits.append(ByteEdit(name, "duplicate", a, len(piece)))
            note = f"bytes {a}..{a + len(piece)} of {name} repeated in place"
        else:
            raise MutantError(f"unknown byte operation {op!r}")
        if bytes(buf) != data:
            return bytes(buf), note, edits
    raise MutantError(f"{op} on {name}: could not make a changed copy")  # pragma: no cover


_YAML_NUMBER = re.compile(r"^(\s*(?:- )?[A-Za-z_]+:\s*)(-?\d+)\s*$", re.M)
_HOSTILE_YAML_NUMBERS = ("0", "-1", "-9223372036854775808", "9223372036854775807",
                         "18446744073709551616", "1" + "0" * 30, "1.0e308", ".nan", "-.inf",
                         "''", "[]", "{}", "null")


def _yaml_numbers(text: str, rng: np.random.Generator, name: str) -> tuple[str, str, list[ByteEdit]]:
    """Replace 1..3 integer scalars of metadata.yaml with hostile values (still valid YAML)."""
    found = list(_YAML_NUMBER.finditer(text))
    if not found:
        raise MutantError(f"{name}: no integer fields to mutate")
    picks = sorted(rng.choice(len(found), size=min(len(found), int(rng.integers(1, 4))), replace=False))
    out, last, edits = [], 0, []
    for i in picks:
        m = found[int(i)]
        new = str(rng.choice([v for v in _HOSTILE_YAML_NUMBERS if v != m.group(2)]))
        out += [text[last:m.start(2)], new]
        last = m.end(2)
        key = m.group(1).strip(" -:")
        edits.append(ByteEdit(name, "replace", len(text[:m.start(2)].encode()), len(m.group(2)),
                              f"{key}: {m.group(2)} -> {new}"))
    out.append(text[last:])
    return "".join(out), "; ".join(e.detail for e in edits) + f" in {name}", edits


def _yaml_paths(text: str, rng: np.random.Generator, name: str, storage: str) -> tuple[str, str, list[ByteEdit]]:
    """Point metadata.yaml's storage file entries somewhere hostile."""
    variants = {
        "missing": "no_such_file.db3",
        "dev_zero": "/dev/zero",
        "dev_urandom": "/dev/urandom",
        "escape": f"../../{storage}",
        "directory": ".",
        "empty": "''",
        "twice": None,          # the storage file listed twice
    }
    which = str(rng.choice(sorted(variants)))
    both = rng.random() < 0.7   # else only relative_file_paths (disagrees with files:)
    pat_rel = re.compile(rf"^(\s*- ){re.escape(storage)}\s*$", re.M)
    pat_files = re.compile(rf"^(\s*path:\s*){re.escape(storage)}\s*$", re.M)
    if not pat_rel.search(text):
        raise MutantError(f"{name}: relative_file_paths does not list {storage}")
    if which == "twice":
        new_text = pat_rel.sub(lambda m: f"{m.group(1)}{storage}\n{m.group(1)}{storage}", text, count=1)
    else:
        new_text = pat_rel.sub(lambda m: f"{m.group(1)}{variants[which]}", text, count=1)
        if both:
            new_text = pat_files.sub(lambda m: f"{m.group(1)}{variants[which]}", new_text, count=1)
    scope = "relative_file_paths and files" if both and which != "twice" else "relative_file_paths"
    detail = f"storage file {storage} -> {which} ({variants[which] or 'listed twice'}) in {scope}"
    return new_text, detail + f" of {name}", [ByteEdit(name, "replace", text.find(storage), len(storage), detail)]


def _byte_mutant(source: Path, out: Path, fmt: str, kind: str,
                 rng: np.random.Generator) -> tuple[str, list[ByteEdit]]:
    if fmt != "ros2":
        data, note, edits = mutate_bytes(source.read_bytes(), kind, rng, source.name)
        out.write_bytes(data)
        return note, edits
    storage = sorted(p for p in source.iterdir() if p.suffix in (".db3", ".mcap"))
    if not storage:
        raise MutantError(f"{source}: no .db3 or .mcap storage file")
    shutil.copytree(source, out)
    if kind in BYTE_KINDS:
        target = out / storage[int(rng.integers(len(storage)))].name
        data, note, edits = mutate_bytes(target.read_bytes(), kind, rng, target.name)
        target.write_bytes(data)
        return note, edits
    target = out / "metadata.yaml"
    text = target.read_text()
    if kind == "yaml_numbers":
        text, note, edits = _yaml_numbers(text, rng, target.name)
    elif kind == "yaml_paths":
        text, note, edits = _yaml_paths(text, rng, target.name, storage[0].name)
    else:
        data, note, edits = mutate_bytes(text.encode(), kind.removeprefix("yaml_"), rng, target.name)
        target.write_bytes(data)
        return note, edits
    target.write_text(text)
    return note, edits


# ------------------------------------------------------------------------------------ value level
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


def _get(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _set(msg: Any, path: str, value: Any) -> None:
    *parents, last = path.split(".")
    for part in parents:
        msg = getattr(msg, part)
    setattr(msg, last, value)


@dataclass
class _Topic:
    name: str
    msgtype: str
    count: int
    fields: dict[str, str]


@dataclass
class _Plan:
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


def _choose(rng: np.random.Generator, topics: Sequence[_Topic], what: str, kind: str) -> _Topic:
    if not topics:
        raise MutantError(f"kind {kind}: the log has no topic with {what}")
    return topics[int(rng.integers(len(topics)))]


def _with(topics: Iterable[_Topic], *suffixes: str) -> list[_Topic]:
    return [t for t in topics if any(f.endswith(s) for f in t.fields for s in suffixes) and t.count]


def _vector_prefix(t: _Topic) -> str:
    for p in ("velocity", "twist.twist.linear", "twist.linear"):
        if f"{p}.x" in t.fields:
            return p
    raise AssertionError(t)  # pragma: no cover - filtered by _velocity_topics


def _velocity_topics(topics: Iterable[_Topic]) -> list[_Topic]:
    return [t for t in topics if t.count and any(f"{p}.x" in t.fields and t.fields[f"{p}.x"] == "float64"
                                                 for p in ("velocity", "twist.twist.linear", "twist.linear"))]


def _quat_prefixes(t: _Topic) -> list[str]:
    return [f[:-2] for f in t.fields if f.endswith(("orientation.w", "quaternion.w"))]


def _stamp_limits(fmt: str) -> tuple[int, int]:
    """Header-stamp seconds that both sides agree on: ROS 2 stores int32; ROS 1 stores uint32,
    which rosbags packs as int32, so 0..2**31-1 there."""
    return (0, INT32_MAX) if fmt == "ros1" else (-2**31, INT32_MAX)


def _log_time_max(fmt: str) -> int:
    """Largest log time (ns) the container stores: ROS 1 uint32 s, sqlite int64, MCAP uint64."""
    return {"ros1": UINT32_MAX * NS + NS - 1, "ros2": 2**63 - 1, "mcap": 2**64 - 1}[fmt]


def _plan(kind: str, rng: np.random.Generator, topics: list[_Topic], fmt: str,
          start_ns: int, end_ns: int) -> _Plan:
    plan = _Plan()

    def set_all(t: _Topic, idx: list[int], pairs: list[tuple[str, Any]]) -> None:
        for i in idx:
            plan.sets.setdefault((t.name, i), []).extend(pairs)

    def where(t: _Topic, idx: list[int], how: str) -> str:
        shown = idx if len(idx) <= 8 else f"{idx[:3]}..{idx[-1]}"
        return f"{t.name} ({how}: {len(idx)} of {t.count}, index {shown})"

    if kind in ("dvl_nonfinite", "dvl_huge"):
        t = _choose(rng, _velocity_topics(topics), "a velocity vector", kind)
        idx, how = _pick(rng, t.count)
        pre = _vector_prefix(t)
        axes = [a for a in "xyz" if rng.random() < 0.5] or [str(rng.choice(list("xyz")))]
        pool = ((math.nan, math.inf, -math.inf) if kind == "dvl_nonfinite" else
                (1e300, -1e300, 1.7976931348623157e308, 1e150, 1e30, 1e9, 1e3, 50.0, -50.0))
        v = float(rng.choice(pool))
        set_all(t, idx, [(f"{pre}.{a}", v) for a in axes])
        plan.note = f"{pre}.{'/'.join(axes)} = {v!r} on {where(t, idx, how)}"
    elif kind == "dvl_flags":
        flag_names = ("beam_velocities_valid", "velocity_valid", "num_good_beams", "velocity_mode",
                      "beam_ranges_valid", "valid", "bottom_lock")
        cands = [t for t in topics if t.count and any(f in t.fields for f in flag_names)]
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
        set_all(t, idx, [(name, value)])
        plan.note = f"{name} = {value!r} on {where(t, idx, how)}"
    elif kind == "altitude":
        cands = [t for t in topics if t.count and (t.fields.get("altitude") in ("float64", "float32")
                                                     or t.fields.get("range") == "float32")]
        t = _choose(rng, cands, "an altitude or range field", kind)
        name = "altitude" if "altitude" in t.fields else "range"
        idx, how = _pick(rng, t.count)
        v = float(rng.choice([-1.5, -1e6, 0.0, 1e-9, 1e6, 1e300, math.nan, math.inf, -math.inf]))
        set_all(t, idx, [(name, v)])
        plan.note = f"{name} = {v!r} on {where(t, idx, how)}"
    elif kind in ("quat_zero", "quat_nonunit"):
        cands = [t for t in topics if t.count and _quat_prefixes(t)]
        t = _choose(rng, cands, "a quaternion", kind)
        pre = str(rng.choice(sorted(_quat_prefixes(t))))
        idx, how = _pick(rng, t.count)
        if kind == "quat_zero":
            pairs = [(f"{pre}.{a}", 0.0) for a in "xyzw"]
            plan.note = f"{pre} = (0, 0, 0, 0) on {where(t, idx, how)}"
            set_all(t, idx, pairs)
        elif rng.random() < 0.6:
            s = float(rng.choice([1e-9, 1e-4, 0.5, 2.0, 1e4, 1e150, 1e300]))
            for i in idx:
                plan.sets.setdefault((t.name, i), []).append((pre, ("scale", s)))
            plan.note = f"{pre} scaled by {s!r} on {where(t, idx, how)}"
        else:
            axis = str(rng.choice(list("xyzw")))
            v = float(rng.choice([math.nan, math.inf, -math.inf, 1e300]))
            set_all(t, idx, [(f"{pre}.{axis}", v)])
            plan.note = f"{pre}.{axis} = {v!r} on {where(t, idx, how)}"
    elif kind == "pose_hostile":
        cands = [t for t in topics if t.count and any(f.endswith("position.x") for f in t.fields)]
        t = _choose(rng, cands, "a pose position", kind)
        pre = sorted(f[:-2] for f in t.fields if f.endswith("position.x"))[0]
        idx, how = _pick(rng, t.count)
        axes = [a for a in "xy" if rng.random() < 0.6] or ["x"]
        v = float(rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e9]))
        set_all(t, idx, [(f"{pre}.{a}", v) for a in axes])
        plan.note = f"{pre}.{'/'.join(axes)} = {v!r} on {where(t, idx, how)}"
    elif kind == "image_junk":
        cands = [t for t in topics if t.count and t.msgtype in
                 ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")]
        t = _choose(rng, cands, "images", kind)
        idx, how = _pick(rng, t.count)
        variants = ["random", "empty", "prefix", "header_kept", "huge_random"]
        if t.msgtype == "sensor_msgs/msg/CompressedImage":
            variants += ["jpeg_bomb", "format"]
        which = str(rng.choice(variants))
        for i in idx:
            plan.sets.setdefault((t.name, i), []).append(("data", ("junk", which, int(rng.integers(2**32)))))
        plan.note = f"image data {which} on {where(t, idx, how)}"
    elif kind == "image_header":
        raw = [t for t in topics if t.count and t.msgtype == "sensor_msgs/msg/Image"]
        comp = [t for t in topics if t.count and t.msgtype == "sensor_msgs/msg/CompressedImage"]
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
        for i in idx:
            plan.sets.setdefault((name, i), []).append(("", ("raw_header", which)))
        conv = f" ({t.name} converted to sensor_msgs/msg/Image on {name})" if plan.to_raw else ""
        plan.note = f"raw image header {which} on {where(t, idx, how)}{conv}"
    elif kind in ("stamp_zero", "stamp_future", "stamp_past"):
        cands = [t for t in topics if t.count and "header.stamp.sec" in t.fields]
        t = _choose(rng, cands, "a header stamp", kind)
        idx, how = _pick(rng, t.count)
        lo, hi = _stamp_limits(fmt)
        if kind == "stamp_zero":
            which, op = "zero", ("stamp", "abs", 0, 0)
        elif kind == "stamp_future":
            which = str(rng.choice(["plus_6_days", "plus_10_years", "plus_decades", "max", "nanosec_max"]))
            op = {"plus_6_days": ("stamp", "add", 6 * DAY_S, 0),
                  "plus_10_years": ("stamp", "add", 10 * YEAR_S, 0),
                  "plus_decades": ("stamp", "add", 60 * YEAR_S, 0),
                  "max": ("stamp", "abs", hi, 999_999_999),
                  "nanosec_max": ("stamp", "nsec", UINT32_MAX, 0)}[which]
        else:
            which = str(rng.choice(["minus_6_days", "minus_decades", "epoch", "from_boot", "negative"]))
            if which == "negative" and lo == 0:
                which = "epoch"
            op = {"minus_6_days": ("stamp", "add", -6 * DAY_S, 0),
                  "minus_decades": ("stamp", "add", -30 * YEAR_S, 0),
                  "epoch": ("stamp", "abs", 1, 0),
                  "from_boot": ("stamp", "boot", start_ns, 0),
                  "negative": ("stamp", "abs", int(rng.choice([-1, lo])), 0)}[which]
        for i in idx:
            plan.sets.setdefault((t.name, i), []).append(("header.stamp", (*op, lo, hi)))
        plan.note = f"header stamp {which} on {where(t, idx, how)}"
    elif kind == "logtime_far":
        t = _choose(rng, [t for t in topics if t.count], "messages", kind)
        idx, how = _pick(rng, t.count, allow_all=False)
        which = str(rng.choice(["zero", "one_ns", "minus_decades", "plus_decades", "plus_6_days", "max"]))
        value = {"zero": 0, "one_ns": 1, "minus_decades": max(0, start_ns - 30 * YEAR_S * NS),
                 "plus_decades": min(_log_time_max(fmt), start_ns + 30 * YEAR_S * NS),
                 "plus_6_days": start_ns + 6 * DAY_S * NS, "max": _log_time_max(fmt)}[which]
        for i in idx:
            plan.log_times[(t.name, i)] = int(value)
        plan.note = f"log time {which} ({value} ns) on {where(t, idx, how)}"
    elif kind == "drop_stretch":
        span = max(end_ns - start_ns, 1)
        which = str(rng.choice(["window_all", "window_topic", "topic_run", "whole_topic"],
                               p=[0.35, 0.3, 0.25, 0.1]))
        t = _choose(rng, [t for t in topics if t.count], "messages", kind)
        if which in ("window_all", "window_topic"):
            w = int(span * rng.uniform(0.05, 0.5))
            a = start_ns + int(rng.integers(0, max(1, span - w)))
            plan.drop_window = (a, a + w, t.name if which == "window_topic" else None)
            plan.note = (f"messages of {'every topic' if which == 'window_all' else t.name} dropped for "
                         f"{w / NS:.3g} s from {(a - start_ns) / NS:.3g} s")
        elif which == "whole_topic":
            idx = list(range(t.count))
        else:   # a contiguous quarter of the topic's messages
            a0 = int(rng.integers(t.count))
            idx = list(range(a0, min(t.count, a0 + max(1, t.count // 4))))
        if which in ("whole_topic", "topic_run"):
            plan.drop.update((t.name, i) for i in idx)
            plan.note = f"dropped {len(idx)} of {t.count} messages of {t.name}"
    elif kind == "duplicate":
        t = _choose(rng, [t for t in topics if t.count], "messages", kind)
        idx, how = _pick(rng, t.count)
        copies = int(rng.choice([1, 1, 2, 10]))
        plan.dup_offset_ns = int(rng.choice([0, 0, 1_000_000]))
        for i in idx:
            plan.dups[(t.name, i)] = copies
        plan.note = (f"{copies} extra copies (log time +{plan.dup_offset_ns} ns) of {where(t, idx, how)}")
    else:  # pragma: no cover - level_of checked the kind
        raise MutantError(f"unknown value kind {kind!r}")
    return plan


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


def _apply(msg: Any, path: str, value: Any, ts: Any, fmt: str) -> Any:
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


class _McapSink:
    """ROS 2 MCAP: ros2msg schemas, CDR messages."""

    def __init__(self, out: Path, ts: Any) -> None:
        from mcap.writer import Writer

        self.ts = ts
        self.f = open(out, "wb")  # noqa: SIM115 (closed by close())
        self.w = Writer(self.f)
        self.w.start(profile="ros2", library="survey-replay mutants")
        self.schemas: dict[str, int] = {}
        self.seq: dict[int, int] = {}

    def add(self, topic: str, msgtype: str, conn: Any | None) -> int:
        if msgtype not in self.schemas:
            text = _msgdef_text(conn) or self.ts.generate_msgdef(msgtype, ros_version=2)[0]
            self.schemas[msgtype] = self.w.register_schema(name=msgtype, encoding="ros2msg", data=text.encode())
        cid = self.w.register_channel(topic=topic, message_encoding="cdr", schema_id=self.schemas[msgtype])
        self.seq[cid] = 0
        return cid

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, msgtype))

    def write(self, handle: int, t_ns: int, data: bytes) -> None:
        self.w.add_message(handle, log_time=t_ns, data=bytes(data), publish_time=t_ns, sequence=self.seq[handle])
        self.seq[handle] += 1

    def close(self) -> None:
        self.w.finish()
        self.f.close()


class _Ros1Sink:
    def __init__(self, out: Path, ts: Any) -> None:
        from rosbags.rosbag1 import Writer

        self.ts = ts
        self.w = Writer(out)
        self.w.open()

    def add(self, topic: str, msgtype: str, conn: Any | None) -> Any:
        text = _msgdef_text(conn)
        if text and conn is not None and conn.digest:
            return self.w.add_connection(topic, msgtype, msgdef=text, md5sum=conn.digest,
                                         callerid=getattr(conn.ext, "callerid", None),
                                         latching=getattr(conn.ext, "latching", None))
        return self.w.add_connection(topic, msgtype, typestore=self.ts)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.ts.serialize_ros1(msg, msgtype))

    def write(self, handle: Any, t_ns: int, data: bytes) -> None:
        self.w.write(handle, t_ns, data)

    def close(self) -> None:
        self.w.close()


class _Ros2Sink:
    def __init__(self, out: Path, ts: Any, version: int, storage: str) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.ts = ts
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.w = Writer(out, version=version, storage_plugin=plugin)  # type: ignore[arg-type]
        self.w.open()

    def add(self, topic: str, msgtype: str, conn: Any | None) -> Any:
        qos = getattr(getattr(conn, "ext", None), "offered_qos_profiles", ()) or ()
        return self.w.add_connection(topic, msgtype, typestore=self.ts, offered_qos_profiles=qos)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, msgtype))

    def write(self, handle: Any, t_ns: int, data: bytes) -> None:
        self.w.write(handle, t_ns, data)

    def close(self) -> None:
        self.w.close()


def _msgdef_text(conn: Any | None) -> str | None:
    md = getattr(conn, "msgdef", None)
    data = getattr(md, "data", None)
    fmt = getattr(getattr(md, "format", None), "name", "")
    return data if isinstance(data, str) and data.strip() and fmt == "MSG" else None


def _ros2_layout(source: Path) -> tuple[int, str]:
    """(metadata version for rosbags' writer: 8 or 9, storage: sqlite3 or mcap)."""
    m = re.search(r"^\s*version:\s*(\d+)", (source / "metadata.yaml").read_text(), re.M)
    version = 9 if m and int(m.group(1)) >= 9 else 8
    storage = "mcap" if any(p.suffix == ".mcap" for p in source.iterdir()) else "sqlite3"
    return version, storage


def _ensure_image_type(ts: Any, fmt: str) -> None:
    """Register sensor_msgs/msg/Image (from rosbags' own store) when the log does not define it."""
    if "sensor_msgs/msg/Image" in ts.fielddefs:
        return
    from rosbags.typesys import Stores, get_typestore

    ref = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    ts.register({"sensor_msgs/msg/Image": ref.fielddefs["sensor_msgs/msg/Image"]})


def _to_raw(msg: Any, ts: Any) -> Any:
    """CompressedImage -> sensor_msgs/Image mono8 (decoded with OpenCV), same header."""
    import cv2

    img = cv2.imdecode(np.asarray(msg.data, np.uint8).reshape(-1), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MutantError("a source CompressedImage does not decode; cannot convert it to raw")
    h, w = img.shape
    return ts.types["sensor_msgs/msg/Image"](header=msg.header, height=h, width=w, encoding="mono8",
                                             is_bigendian=0, step=w, data=img.reshape(-1).copy())


def _value_mutant(source: Path, out: Path, fmt: str, kind: str,
                  rng: np.random.Generator) -> tuple[str, list[ValueEdit]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([source]) as reader:
        ts = reader.typestore
        by_topic: dict[str, _Topic] = {}
        for c in sorted(reader.connections, key=lambda c: (c.topic, c.id)):
            t = by_topic.setdefault(c.topic, _Topic(c.topic, c.msgtype, 0, _flat_fields(ts, c.msgtype)))
            t.count += int(c.msgcount)
        topics = sorted(by_topic.values(), key=lambda t: t.name)
        start_ns, end_ns = int(reader.start_time), int(reader.end_time)
        plan = _plan(kind, rng, topics, fmt, start_ns, end_ns)
        if plan.to_raw:
            _ensure_image_type(ts, fmt)
        if fmt == "mcap":
            sink: Any = _McapSink(out, ts)
        elif fmt == "ros1":
            sink = _Ros1Sink(out, ts)
        else:
            sink = _Ros2Sink(out, ts, *_ros2_layout(source))
        edits: list[ValueEdit] = []
        if plan.to_raw:
            edits.append(ValueEdit(plan.to_raw, -1, "retype", "", f"{plan.raw_topic} sensor_msgs/msg/Image"))
        try:
            handles: dict[int, tuple[Any, str, str]] = {}
            for c in sorted(reader.connections, key=lambda c: c.id):
                if c.topic == plan.to_raw:
                    handles[c.id] = (sink.add(plan.raw_topic, "sensor_msgs/msg/Image", None),
                                     plan.raw_topic, "sensor_msgs/msg/Image")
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
                        done = _apply(msg, path, value, ts, fmt)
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
        finally:
            sink.close()
    if not edits or all(e.op == "retype" for e in edits):
        raise MutantError(f"kind {kind}: nothing was changed ({plan.note})")
    return plan.note, edits


# ------------------------------------------------------------------------------------ CLI
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m replay.sim.mutants",
                                description="Write one seeded mutant of a survey log.")
    p.add_argument("source", help="source log: .mcap, .bag or ROS 2 bag directory")
    p.add_argument("out", help="mutant path (must not exist)")
    p.add_argument("--kind", required=True, choices=BYTE_KINDS + METADATA_KINDS + VALUE_KINDS)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--json", action="store_true", help="print the mutant record as JSON")
    args = p.parse_args(argv)
    try:
        m = mutate(args.source, args.out, args.kind, args.seed)
    except MutantError as exc:
        print(f"mutants: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(m.to_dict(), indent=1) if args.json else f"{m.path}: {m.kind} seed {m.seed}: {m.note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
