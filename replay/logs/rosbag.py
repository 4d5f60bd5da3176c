"""ROS 1 `.bag` and ROS 2 bag (directory with metadata.yaml, sqlite3 or mcap storage) backend,
through rosbags' AnyReader, or `TolerantBag` when a damaged type definition makes AnyReader
refuse the bag, or, for a `.bag` whose index is missing or damaged, `BagScan` (its records
walked from the start, read up to the damage with a warning).

Types come from the definitions stored in the bag; types the bag does not define (ROS 2 bags
before Iron store none) come from rosbags' typestore (ROS 2 Humble / ROS 1 Noetic) plus the
marine DVL types of `types.py`.
"""
from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from ..errors import InputError
from . import types as T
from .bag_scan import BagScan
from .source import LogSource, SourceTopic, disk_size, one_line
from .tolerant_bag import TolerantBag


def _count(value: object) -> int:
    """A message count from the bag's index or metadata: a finite integer >= 0, else 0 (a
    count never sizes anything here; it only names the topics in `info`)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 0
    return int(v) if math.isfinite(v) and v >= 0 else 0


class RosbagSource(LogSource):
    """A ROS 1 bag file or a ROS 2 bag directory."""

    def __init__(self, path: str) -> None:
        super().__init__()
        self.path = path
        p = Path(path)
        self.format = "ros1" if p.suffix == ".bag" and p.is_file() else "ros2"
        self.size_bytes = disk_size(p)
        self._fallback = T.typestore(1 if self.format == "ros1" else 2)
        what = f"{path}: cannot open as a {self.format.upper()} bag"
        self._reader: Any = self._open(p, what)
        self._complete_typestore()
        r = self._reader
        try:
            # rosbags end_time is one ns after the last message
            self.start_ns, self.end_ns = int(r.start_time), int(r.end_time) - 1
        except Exception:  # empty bag, or hostile times in metadata.yaml
            self.start_ns = self.end_ns = 0
        if self.end_ns < self.start_ns:
            self.start_ns = self.end_ns = 0
        fielddefs = r.typestore.fielddefs
        try:
            topics = list(r.topics.items())
        except Exception as exc:        # metadata.yaml's counts are not numbers
            raise InputError(f"{what}: its metadata.yaml does not describe the topics "
                             f"({type(exc).__name__}: {one_line(exc)}); check that it is a complete "
                             "ROS 2 bag") from None
        for name, info in topics:
            msgtype = T.normalize(info.msgtype or "(mixed types)")
            typesdict = T.dependencies(fielddefs, [msgtype])
            self.topics.append(SourceTopic(name, msgtype, _count(info.msgcount), typesdict,
                                           decodable=msgtype in fielddefs))
        self.topics.sort(key=lambda t: t.name)

    def _open(self, p: Path, what: str) -> Any:
        """AnyReader on the bag; when it refuses the bag, the bag read one type definition at a
        time (`TolerantBag`: a damaged definition loses its topic, not the bag); when that fails
        too on a `.bag`, its records scanned up to the damage (`BagScan`)."""
        ros1 = self.format == "ros1"
        try:
            reader = AnyReader([p], default_typestore=self._fallback)
            reader.open()
            return reader
        except MemoryError:
            # rosbags sizes a read by a record's length field: a damaged one asks for gigabytes
            scanned = self._scan(p, "a record length in its index asks for more memory than the file holds") \
                if ros1 else None
            if scanned is not None:
                return scanned
            raise InputError(f"{what}: a record length in the bag is damaged (it asks for more memory "
                             "than the file holds); check that it is a complete ROS bag") from None
        except Exception as exc:
            refused = exc
        try:
            bag = TolerantBag(p, ros2=not ros1)
        except Exception:
            bag = None
        if bag is None and ros1:
            scanned = self._scan(p, f"{type(refused).__name__}: {one_line(refused)}")
            if scanned is not None:
                return scanned
        if bag is None or not bag.skipped:     # not a definition problem: AnyReader's reason stands
            if bag is not None:
                bag.close()
            hint = ("the bag is truncated or was not closed: run `rosbag reindex` on it"
                    if ros1 and "index" in str(refused).lower() else
                    "check that it is a complete ROS bag")
            raise InputError(f"{what} ({type(refused).__name__}: {one_line(refused)}); {hint}") from None
        self.warnings.extend(f"{self.path}: {line}" for line in bag.skipped)
        return bag

    def _scan(self, p: Path, refused: str) -> BagScan | None:
        """The bag read by walking its records (`BagScan`) when its index cannot be read; None
        when the scan finds no message either (the caller's error stands)."""
        try:
            bag = BagScan(p)
        except Exception:           # not a bag at all, or unreadable
            return None
        if not bag.message_count:
            bag.close()
            return None
        unknown = f"; {bag.unknown} messages of connections never described are skipped" if bag.unknown else ""
        self.warnings.append(
            f"{self.path}: the bag's index is missing or damaged ({refused}); "
            f"read {bag.message_count} messages of {len(bag.connections)} connections by scanning its records "
            f"up to byte {bag.stop} of {bag.size} (stopped: {bag.reason}){unknown}; "
            "run `rosbag reindex` for a full repair")
        self.warnings.extend(f"{self.path}: {line}" for line in bag.skipped)
        return bag

    def _complete_typestore(self) -> None:
        """Register types used by connections but not defined in the bag."""
        store = self._reader.typestore
        missing = {c.msgtype for c in self._reader.connections} - set(store.fielddefs)
        if missing:
            extra = T.dependencies(self._fallback.fielddefs, missing)
            extra = {k: v for k, v in extra.items() if k not in store.fielddefs}
            if extra:
                try:
                    store.register(extra)
                except Exception as exc:
                    self.warnings.append(f"{self.path}: could not add definitions of "
                                         f"{sorted(missing)}: {exc}")

    def messages(self, names: set[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, Any]]:
        conns = [c for c in self._reader.connections if c.topic in names
                 and c.msgtype in self._reader.typestore.fielddefs]
        if not conns:
            return
        def decode(record: tuple[Any, int, bytes]) -> tuple[str, int, Any]:
            conn, t_ns, raw = record
            return conn.topic, t_ns, self._reader.deserialize(raw, conn.msgtype)

        yield from self.tolerant(
            self._reader.messages(connections=conns, start=start_ns, stop=end_ns), decode,
            lambda n, exc: (f"{self.path}: bag damaged or truncated after {n} messages "
                            f"({type(exc).__name__}: {exc}); kept what was read"))

    def close(self) -> None:
        with contextlib.suppress(Exception):    # a reader that failed to open has nothing to close
            self._reader.close()
