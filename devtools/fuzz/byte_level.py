"""Byte-level mutants: the container itself is hit (bit flips, zeroed runs, a truncation, a byte
range spliced over another or duplicated in place), or, in a ROS 2 bag directory, its
metadata.yaml (the same byte operations, hostile numbers, hostile storage paths).

Half the positions are drawn uniformly over the file, a quarter in its first and a quarter in its
last EDGE_BYTES, where headers, schemas, indexes and summaries live."""
from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np

from .records import BYTE_KINDS, ByteEdit, MutantError

#: Window at each end of a file where byte-level positions are drawn a quarter of the time each.
EDGE_BYTES = 16 * 1024
#: Longest zeroed / spliced / duplicated byte run.
MAX_RUN_BYTES = 4096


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


def byte_mutant(source: Path, out: Path, fmt: str, kind: str,
                rng: np.random.Generator) -> tuple[str, list[ByteEdit]]:
    """Write the byte-level mutant `kind` of `source` at `out`; return (note, edits). A ROS 2 bag
    directory is copied whole, then one storage file or its metadata.yaml is hit."""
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
