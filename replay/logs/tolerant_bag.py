"""A ROS 1 / ROS 2 bag opened one type definition at a time.

rosbags' AnyReader parses the definition stored with every connection and checks every digest
before anything is read: one damaged definition (a flipped byte in a `.bag` connection record,
a corrupted row of a `.db3`'s definitions) refuses the whole bag. This reader opens the same file
with the format's own reader (`rosbags.rosbag1.Reader` / `rosbags.rosbag2.Reader`) and checks
each connection alone: its definition must parse, and the types it defines must reproduce its
digest (ROS 1 md5, ROS 2 RIHS01), as AnyReader requires. A connection that fails is left out
with a warning naming its topic; the others are read as AnyReader would read them (the same
typestore, the same ROS 1 / CDR deserialisation).

It offers what `RosbagSource` uses of AnyReader: `connections`, `typestore`, `topics`,
`start_time`, `end_time`, `messages`, `deserialize` and `close`.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from .source import one_line

_IDL_SEPARATOR = "=" * 80 + "\n"


def connection_types(connection: Any) -> dict:
    """The types (rosbags Typesdict) defined by one connection's stored definition; {} when it
    stores none (ROS 2 bags before Iron)."""
    msgdef = connection.msgdef
    if msgdef.format == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(msgdef.data, connection.msgtype))
    if msgdef.format == MessageDefinitionFormat.IDL:
        types: dict = {}
        if msgdef.data.startswith(f"{_IDL_SEPARATOR}IDL: "):
            for part in msgdef.data.split(_IDL_SEPARATOR)[1:]:
                _, idl = part.split("\n", 1)
                types.update(get_types_from_idl(idl))
        else:
            types.update(get_types_from_idl(msgdef.data))
        return types
    return {}


def _digest(store: Any, msgtype: str, ros2: bool) -> str:
    return store.hash_rihs01(msgtype) if ros2 else store.generate_msgdef(msgtype)[1]


def add_checked_types(connection: Any, typestore: Any, ros2: bool) -> str | None:
    """Register in `typestore` the types of one connection's stored definition, if it parses and
    reproduces the connection's digest (ROS 1 md5, ROS 2 RIHS01) as AnyReader requires; else
    register nothing and return one line naming the topic and the fault."""
    try:
        types = connection_types(connection)
        if types and connection.digest:
            alone = get_typestore(Stores.EMPTY)
            alone.register(types)
            have = _digest(alone, connection.msgtype, ros2)
            if have != connection.digest:
                raise ValueError(f"digest {have} != the stored {connection.digest}")
        # The first sound definition of a shared type (std_msgs/Header, ...) serves all.
        typestore.register({k: v for k, v in types.items() if k not in typestore.fielddefs})
    except Exception as exc:
        return (f"topic {connection.topic}: its stored type definition of {connection.msgtype} "
                f"is damaged ({type(exc).__name__}: {one_line(exc)}); the topic is skipped")
    return None


class TolerantBag:
    """One bag (a `.bag` file or a ROS 2 bag directory) with only its connections whose type
    definitions are sound; `skipped` holds one line per connection left out, naming its topic."""

    def __init__(self, path: Path, ros2: bool) -> None:
        self.ros2 = ros2
        self.reader = Reader2(path) if ros2 else Reader1(path)
        self.reader.open()
        self.typestore = get_typestore(Stores.EMPTY)
        self.connections: list[Any] = []
        self.skipped: list[str] = []
        try:
            for connection in self.reader.connections:
                note = add_checked_types(connection, self.typestore, ros2)
                if note is None:
                    self.connections.append(connection)
                else:
                    self.skipped.append(note)
        except BaseException:
            self.reader.close()
            raise

    @property
    def topics(self) -> dict[str, Any]:
        """{topic: rosbags TopicInfo} of the connections kept."""
        kept = {c.topic for c in self.connections}
        return {name: info for name, info in self.reader.topics.items() if name in kept}

    @property
    def start_time(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_time(self) -> int:
        return int(self.reader.end_time)

    def messages(self, connections: list[Any], start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[Any, int, bytes]]:
        return self.reader.messages(connections=connections, start=start, stop=stop)

    def deserialize(self, rawdata: bytes, msgtype: str) -> object:
        if self.ros2:
            return self.typestore.deserialize_cdr(rawdata, msgtype)
        return self.typestore.deserialize_ros1(rawdata, msgtype)

    def close(self) -> None:
        self.reader.close()
