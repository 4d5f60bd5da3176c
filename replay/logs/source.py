"""What every log backend (mcap.py, rosbag.py) provides to the reader."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterator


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
    `messages(names)` yielding (topic, log_time_ns, decoded message) in log-time order; damage
    stops the iteration and adds a warning instead of raising."""

    format: str = ""
    path: str = ""
    start_ns: int = 0
    end_ns: int = 0
    size_bytes: int = 0
    storage: str | None = None

    def __init__(self) -> None:
        self.topics: list[SourceTopic] = []
        self.warnings: list[str] = []

    def messages(self, names: set[str]) -> Iterator[tuple[str, int, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
