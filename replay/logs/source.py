"""What every log backend (mcap.py, rosbag.py) provides to the reader, and the tolerant
read loop they share: damage stops the iteration with a warning, an undecodable message is
skipped and counted, nothing raises."""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

Record = TypeVar("Record")


@dataclass
class SourceTopic:
    """A topic as the backend sees it. `typesdict` holds the parsed definitions (rosbags form)
    of its type and nested types, when known."""

    name: str
    msgtype: str                 # normalised pkg/msg/Name
    count: int
    typesdict: dict[str, Any] = field(default_factory=dict)
    decodable: bool = True       # False when no decoder / definition is available


class LogSource:
    """Base class: `format`, `path`, `start_ns`, `end_ns`, `size_bytes`, `topics`, `warnings`,
    `messages(names, start_ns, end_ns)` yielding (topic, log_time_ns, decoded message) in log-time
    order, optionally only those logged in [start_ns, end_ns) (through the file's index: a slice
    of a long log for one worker); damage stops the iteration and adds a warning instead of
    raising."""

    format: str = ""
    path: str = ""
    start_ns: int = 0
    end_ns: int = 0
    size_bytes: int = 0

    def __init__(self) -> None:
        self.topics: list[SourceTopic] = []
        self.warnings: list[str] = []

    def messages(self, names: set[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> LogSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def tolerant(self, records: Iterator[Record],
                 decode: Callable[[Record], tuple[str, int, Any]],
                 damage_note: Callable[[int, Exception], str]) -> Iterator[tuple[str, int, Any]]:
        """Yield decode(record) for each record of a library iterator, in order.

        An exception from the iterator (a damaged or truncated file) ends the stream with the
        warning `damage_note(messages_read, exc)`; an exception from `decode` skips that one
        message, and the count of skipped messages is warned about at the end.
        """
        n = bad = 0
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # a bad record: keep what was read
                note = damage_note(n, exc)
                if note not in self.warnings:
                    self.warnings.append(note)
                break
            try:
                item = decode(record)
            except Exception:
                bad += 1
                continue
            n += 1
            yield item
        if bad:
            self.warnings.append(f"{self.path}: {bad} messages could not be decoded, skipped")


def one_line(exc: BaseException, limit: int = 200) -> str:
    """A library's error message on one line, shortened (parsers quote whole definitions)."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def disk_size(path: str | os.PathLike) -> int:
    """Bytes on disk of a file, or of every file below a directory (a ROS 2 bag)."""
    p = Path(path)
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return p.stat().st_size
