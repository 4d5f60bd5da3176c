"""Writers of value-level mutants, one a format, each with the same four calls: add a connection,
serialise a message, write raw bytes at a log time, close. Messages the mutant does not touch
are written with their source bytes, so they stay byte for byte the same."""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any


class McapSink:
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


class Ros1Sink:
    """ROS 1 bag: the source's message definitions and MD5 sums where it has them."""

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


class Ros2Sink:
    """ROS 2 bag directory: sqlite3 or mcap storage, the source's QoS profiles."""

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


def ros2_layout(source: Path) -> tuple[int, str]:
    """(metadata version for rosbags' writer: 8 or 9, storage: sqlite3 or mcap)."""
    m = re.search(r"^\s*version:\s*(\d+)", (source / "metadata.yaml").read_text(), re.M)
    version = 9 if m and int(m.group(1)) >= 9 else 8
    storage = "mcap" if any(p.suffix == ".mcap" for p in source.iterdir()) else "sqlite3"
    return version, storage


def open_sink(fmt: str, out: Path, ts: Any, source: Path) -> McapSink | Ros1Sink | Ros2Sink:
    """The writer of a mutant in the source's format (a ROS 2 bag: its metadata version and storage)."""
    if fmt == "mcap":
        return McapSink(out, ts)
    if fmt == "ros1":
        return Ros1Sink(out, ts)
    return Ros2Sink(out, ts, *ros2_layout(source))
