"""Seeded mutants of survey logs, for fuzzing the readers and the analysis.

Formats: an MCAP file with ROS 2 CDR messages (`mcap`), a ROS 1 `.bag` (`ros1`), a ROS 2 bag
directory (`ros2`: metadata.yaml + sqlite3 `.db3`, or mcap storage).

Two levels of damage:

* **Byte level** (`BYTE_KINDS`, module byte_level): the container itself is hit: bit flips,
  zeroed runs, a truncation, a byte range spliced over another, a byte range duplicated in place.
  For a ROS 2 bag directory the kinds without a prefix hit the storage file (`.db3`); the
  `yaml_*` kinds (`METADATA_KINDS`) hit metadata.yaml instead: the same byte operations, plus
  `yaml_numbers` (hostile numbers in otherwise valid YAML) and `yaml_paths` (storage file names
  that are missing, duplicated, or point outside the bag, e.g. at /dev/zero). Half the positions
  are drawn uniformly over the file, a quarter in its first and a quarter in its last 16 KiB,
  where headers, schemas, indexes and summaries live.
* **Value level** (`VALUE_KINDS`, modules value_plan, value_edits, value_level, sinks): the
  container is rewritten sound in the same format (rosbags reads it back without complaint) but
  some values are hostile: non-finite or absurd DVL velocities, flipped validity flags, absurd
  altitudes, zero or non-unit quaternions, absurd poses, junk image bytes (including a JPEG whose
  header declares a giant image), raw images whose data disagrees with their height / width /
  step / encoding, zero / far-future / far-past header stamps, far-away log times, dropped
  stretches and duplicated messages. Messages the mutant does not touch are copied byte for
  byte. Targets are found by message structure (a `velocity` Vector3, an `orientation`
  quaternion, a `header`...), not by topic names, so any log of these types works
  (sample_data/mission.mcap, or `survey-replay simulate` output).

Reproducibility: a mutant is a pure function of (source log, kind, seed). The random stream is
numpy's PCG64 seeded with (seed, crc32(kind)); messages are visited in the reader's (log-time)
order; the writers are deterministic, so the same arguments give the same bytes. The source is
only read; the mutant goes to a new path, which must not exist.

Depends on numpy, OpenCV (decoding JPEGs for the raw-image kind), mcap and rosbags; nothing from
`replay`, so it can fuzz any version of the readers. From the repository root:

    python -m devtools.fuzz.mutants SOURCE OUT --kind KIND --seed N
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .byte_level import EDGE_BYTES, MAX_RUN_BYTES, byte_mutant, mutate_bytes
from .records import (
    BYTE_KINDS,
    FORMATS,
    METADATA_KINDS,
    VALUE_KINDS,
    ByteEdit,
    Mutant,
    MutantError,
    ValueEdit,
)
from .value_level import value_mutant

__all__ = ["BYTE_KINDS", "EDGE_BYTES", "FORMATS", "MAX_RUN_BYTES", "METADATA_KINDS", "VALUE_KINDS",
           "ByteEdit", "Mutant", "MutantError", "ValueEdit", "kinds", "level_of", "log_format", "main",
           "mutate", "mutate_bytes", "rng_for", "tree_digest"]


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
    """"byte" or "value": the level of a mutant kind."""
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
    edits: Sequence[ByteEdit | ValueEdit]
    try:
        if level == "byte":
            note, edits = byte_mutant(source, out, fmt, kind, rng)
        else:
            note, edits = value_mutant(source, out, fmt, kind, rng)
    except BaseException:
        if out.is_dir():
            shutil.rmtree(out, ignore_errors=True)
        elif out.exists():
            out.unlink()
        raise
    return Mutant(source, out, fmt, level, kind, int(seed), note, tuple(edits))


def main(argv: Sequence[str] | None = None) -> int:
    """Write one mutant from the command line; 0, or 2 when it cannot be made."""
    p = argparse.ArgumentParser(prog="python -m devtools.fuzz.mutants",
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
