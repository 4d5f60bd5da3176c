"""A ROS 1 bag read by walking its records from the start, for a bag whose index is missing or
damaged (the recorder was killed, the file is truncated, a byte flip hit the index section).

The format (ROS 1 bag v2.0, wiki.ros.org/Bags/Format/2.0): the line `#ROSBAG V2.0\\n`, then
records, each `header_len:u32, header, data_len:u32, data`; a header is a run of fields
`field_len:u32, name=value`, and its `op` field (one byte) says what the record is:

  0x03 bag header   where the index starts (`index_pos`, 0 while recording)
  0x05 chunk        `compression` (none, bz2, lz4) and `size` (uncompressed); its data holds
                    connection and message-data records
  0x07 connection   `conn` (id), `topic`; its data is a header-format block with `type`,
                    `md5sum`, `message_definition` (and optionally `callerid`, `latching`)
  0x02 message data `conn`, `time` (sec:u32, nsec:u32); its data is the serialised message
  0x04 index data, 0x06 chunk info: the index, rebuilt here, so skipped

The index (connections and chunk infos after the last chunk, index-data records after each
chunk) is only a summary of the chunks: every connection record is also written in the chunk
where its topic first appears, so the chunks alone give everything. `rosbag record` writes a
chunk's header with sizes of 0 and fills them in when the chunk is done: an uncompressed chunk
cut short by a kill is a zero-length chunk followed by bare connection and message records,
read here as such.

Kept: every message of a record read before the first record that is truncated, malformed or
longer than the bytes left in the file (an uncompressed chunk cut short gives its complete
records; a compressed one is lost whole), in time order; connections whose stored definitions
parse and reproduce their md5 (as `TolerantBag` checks them). Lost: everything from the damage
on, messages of connections never seen, and the bag's own counts and chunk times (recomputed).

Memory: the scan keeps five numbers per message (time, connection, chunk, offset, length), not
payloads. Uncompressed payloads are read from the file when yielded; compressed chunks are
decompressed once while scanning and again when their messages are yielded, the last few kept
(at most `CACHE_BYTES`). No allocation is sized by a length field before it is checked against
the bytes left in the file, and a chunk decompresses to at most its declared size, itself
at most `MAX_CHUNK`. (rosbags' own `Header.read` and chunk decompressors are not reused for
this reason: they read and decompress as much as a length field or a stream asks.)
"""
from __future__ import annotations

import bz2
import struct
from array import array
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from lz4.frame import LZ4FrameDecompressor
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    MessageDefinition,
    MessageDefinitionFormat,
    TopicInfo,
)
from rosbags.typesys import Stores, get_typestore

from . import types as T
from .tolerant_bag import add_checked_types

MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA, OP_BAGHEADER, OP_IDXDATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
# Real chunks are about 768 KiB (rosbag record's default) or one large message; a declared size
# beyond this is taken as damage rather than allocated.
MAX_CHUNK = 256 << 20
MAX_CONNECTION = 16 << 20       # a connection record's data: message definitions are kilobytes
CACHE_BYTES = 64 << 20          # decompressed chunks kept for `messages`

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")


class Damage(Exception):
    """The scan stops at file offset `pos` because of `reason`."""

    def __init__(self, reason: str, pos: int) -> None:
        super().__init__(reason)
        self.reason, self.pos = reason, pos


class Record(NamedTuple):
    op: int
    header: dict[str, bytes]
    pos: int          # where the record starts
    data_pos: int
    data_len: int     # as declared
    cut: bool         # data_len runs past the end: only the bytes up to the end exist


def parse_fields(block: bytes, pos: int) -> dict[str, bytes]:
    """The `field_len:u32 name=value` fields of a header block (found at file offset `pos`)."""
    fields: dict[str, bytes] = {}
    i, n = 0, len(block)
    while i < n:
        if n - i < 4:
            raise Damage("a header field length is cut short", pos)
        (size,) = _U32.unpack_from(block, i)
        i += 4
        if size > n - i:
            raise Damage(f"a header field length of {size} exceeds its header", pos)
        name, sep, value = block[i:i + size].partition(b"=")
        if not sep:
            raise Damage("a header field has no '='", pos)
        fields[name.decode("latin-1")] = value
        i += size
    return fields


def walk(read: Callable[[int, int], bytes], start: int, end: int) -> Iterator[Record]:
    """The records in [start, end) of a file or a decompressed chunk; `read(pos, n)` returns the
    n bytes at pos, called only within [start, end). A record whose data runs past `end` is
    yielded with `cut` set, and is the last; a malformed one raises Damage. Every record moves
    on by at least 8 bytes, so the walk ends."""
    pos = start
    while pos < end:
        left = end - pos
        if left < 8:
            raise Damage(f"{left} bytes at the end are too short for a record", pos)
        (hlen,) = _U32.unpack(read(pos, 4))
        if hlen > left - 8:
            raise Damage(f"a record header length of {hlen} exceeds the {left - 8} bytes left", pos)
        block = read(pos + 4, hlen + 4)
        header = parse_fields(block[:hlen], pos)
        op = header.get("op", b"")
        if len(op) != 1:
            raise Damage("a record header has no op", pos)
        (dlen,) = _U32.unpack_from(block, hlen)
        dpos = pos + 8 + hlen
        cut = dlen > end - dpos
        yield Record(op[0], header, pos, dpos, dlen, cut)
        if cut:
            return
        pos = dpos + dlen


def field_u32(rec: Record, name: str) -> int:
    value = rec.header.get(name, b"")
    if len(value) != 4:
        raise Damage(f"a record of op {rec.op} has no 4-byte field {name!r}", rec.pos)
    return int(_U32.unpack(value)[0])


def inflate(data: bytes, compression: str, size: int, pos: int) -> bytes:
    """A compressed chunk's data, which must decompress to exactly `size` bytes (no more is
    ever produced: the declared size bounds the allocation)."""
    if compression == "bz2":
        d: Any = bz2.BZ2Decompressor()
    elif compression == "lz4":
        d = LZ4FrameDecompressor()
    else:
        raise Damage(f"a chunk has an unknown compression {compression!r}", pos)
    try:
        out = d.decompress(data, max_length=size)
        if len(out) == size and not d.eof and d.decompress(b"", max_length=1):
            raise Damage(f"a chunk decompresses to more than its declared {size} bytes", pos)
    except Damage:
        raise
    except Exception as exc:  # bz2 OSError / EOFError, lz4 RuntimeError: a damaged stream
        raise Damage(f"a {compression} chunk does not decompress ({type(exc).__name__}: {exc})", pos) from None
    if len(out) != size or not d.eof:
        raise Damage(f"a {compression} chunk is cut short ({len(out)} of {size} bytes)", pos)
    return bytes(out)


def _text(value: bytes) -> str:
    return value.decode("utf-8", errors="replace")


def _topic(name: str) -> str:
    """Topic names as rosbags normalises them (no empty or trailing path parts)."""
    return "/" * name.startswith("/") + "/".join(x for x in name.split("/") if x)


class BagScan:
    """A ROS 1 bag read by scanning its records (see the module docstring). Offers what
    `RosbagSource` uses of AnyReader: `connections`, `typestore`, `topics`, `start_time`,
    `end_time`, `messages`, `deserialize`, `close`; and what the scan found: `stop` (the file
    offset where it stopped), `size`, `reason` (why it stopped), `skipped` (one line per
    connection whose definition is damaged), `unknown` (messages of connections never seen).
    Raises ValueError when the file does not start with the bag magic."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "rb")  # noqa: SIM115 - held until close()
        try:
            self.size = self.path.stat().st_size
            if self._file.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{path}: not a ROS 1 bag v2.0 (bad magic bytes)")
            self._times, self._conns = array("q"), array("I")
            self._chunk_of, self._offsets, self._lengths = array("i"), array("q"), array("I")
            self._chunks: list[tuple[int, int, str, int]] = []   # data pos, data len, compression, size
            self._seen: dict[int, Connection] = {}
            self.stop, self.reason = len(MAGIC), "the end of the file"
            try:
                self._scan()
            except Damage as d:
                self.stop, self.reason = d.pos, d.reason
            except MemoryError:
                self.reason = "a record needs more memory than is free"
            self._finish()
        except BaseException:
            self._file.close()
            raise
        self._cache: OrderedDict[int, bytes] = OrderedDict()

    # -- the scan ------------------------------------------------------------------------------

    def _read(self, pos: int, n: int) -> bytes:
        self._file.seek(pos)
        data = self._file.read(n)
        if len(data) != n:  # the file shrank under us
            raise Damage(f"only {len(data)} of {n} bytes could be read", pos)
        return data

    def _scan(self) -> None:
        for rec in walk(self._read, len(MAGIC), self.size):
            if rec.op == OP_CHUNK:
                self._chunk(rec)
            elif rec.cut:
                raise Damage(f"a record of op {rec.op} is cut short by the end of the file", rec.pos)
            elif rec.op in (OP_CONNECTION, OP_MSGDATA):   # an unfinished chunk of a killed recorder
                self._inner(rec, -1, self._read)
            elif rec.op not in (OP_BAGHEADER, OP_IDXDATA, OP_CHUNK_INFO):
                raise Damage(f"a record has the unknown op {rec.op}", rec.pos)
            self.stop = rec.data_pos + rec.data_len

    def _chunk(self, rec: Record) -> None:
        compression = _text(rec.header.get("compression", b""))
        size = field_u32(rec, "size")
        if compression == "none":
            # walked in the file itself; the complete records of a cut chunk are kept
            end = min(rec.data_pos + rec.data_len, self.size)
            for inner in walk(self._read, rec.data_pos, end):
                if inner.cut:
                    raise Damage(f"a record in the chunk at byte {rec.pos} is cut short", inner.pos)
                self._inner(inner, -1, self._read)
            if rec.cut:
                raise Damage(f"the chunk at byte {rec.pos} is cut short by the end of the file", end)
            return
        if rec.data_len == 0:
            raise Damage(f"the {compression} chunk at byte {rec.pos} was never finished (its sizes are "
                         "not written: the recording was interrupted)", rec.pos)
        if rec.cut:
            raise Damage(f"the {compression} chunk at byte {rec.pos} is cut short by the end of the file", rec.pos)
        if size > MAX_CHUNK or rec.data_len > MAX_CHUNK:
            raise Damage(f"the chunk at byte {rec.pos} declares {size} bytes, more than the "
                         f"{MAX_CHUNK} taken as plausible", rec.pos)
        data = inflate(self._read(rec.data_pos, rec.data_len), compression, size, rec.pos)
        number = len(self._chunks)
        self._chunks.append((rec.data_pos, rec.data_len, compression, size))

        def read(pos: int, n: int) -> bytes:
            return data[pos:pos + n]

        try:
            for inner in walk(read, 0, len(data)):
                if inner.cut:
                    raise Damage(f"a record in the chunk at byte {rec.pos} is cut short", rec.pos)
                self._inner(inner, number, read)
        except Damage as d:  # positions inside the chunk mean nothing in the file
            raise Damage(d.reason if d.pos == rec.pos else f"{d.reason} in the chunk at byte {rec.pos}",
                         rec.pos) from None

    def _inner(self, rec: Record, chunk: int, read: Callable[[int, int], bytes]) -> None:
        """A connection or message-data record (in a chunk, or bare after a killed recording)."""
        if rec.op == OP_MSGDATA:
            conn = field_u32(rec, "conn")
            time = rec.header.get("time", b"")
            if len(time) != 8:
                raise Damage("a message record has no 8-byte time", rec.pos)
            sec, nsec = _TIME.unpack(time)
            self._times.append(sec * 1_000_000_000 + nsec)
            self._conns.append(conn)
            self._chunk_of.append(chunk)
            self._offsets.append(rec.data_pos)
            self._lengths.append(rec.data_len)
        elif rec.op == OP_CONNECTION:
            if rec.data_len > MAX_CONNECTION:
                raise Damage(f"a connection record's data of {rec.data_len} bytes is implausible", rec.pos)
            conn = field_u32(rec, "conn")
            info = parse_fields(read(rec.data_pos, rec.data_len), rec.pos)
            if conn not in self._seen:      # the copies in later chunks and the index repeat it
                self._seen[conn] = self._connection(conn, rec, info)
        else:
            raise Damage(f"a chunk holds a record of op {rec.op}", rec.pos)

    def _connection(self, conn: int, rec: Record, info: dict[str, bytes]) -> Connection:
        if "type" not in info or "message_definition" not in info:
            raise Damage(f"connection {conn} has no type or definition", rec.pos)
        latching = _text(info.get("latching", b""))
        return Connection(conn, _topic(_text(rec.header.get("topic", b""))), T.normalize(_text(info["type"])),
                          MessageDefinition(MessageDefinitionFormat.MSG, _text(info["message_definition"])),
                          _text(info.get("md5sum", b"")), 0,
                          ConnectionExtRosbag1(_text(info["callerid"]) if "callerid" in info else None,
                                               int(latching) if latching.isdigit() else None),
                          self)

    def _finish(self) -> None:
        """Arrays for `messages`; the connections kept, with their message counts."""
        self._t = np.array(self._times, dtype=np.int64)
        self._c = np.array(self._conns, dtype=np.uint32)
        self._ch = np.array(self._chunk_of, dtype=np.int32)
        self._off = np.array(self._offsets, dtype=np.int64)
        self._len = np.array(self._lengths, dtype=np.int64)
        del self._times, self._conns, self._chunk_of, self._offsets, self._lengths
        ids, counts = np.unique(self._c, return_counts=True)
        count = dict(zip(ids.tolist(), counts.tolist(), strict=True))
        self.typestore = get_typestore(Stores.EMPTY)
        self.connections: list[Connection] = []
        self.skipped: list[str] = []
        for conn in sorted(self._seen.values(), key=lambda c: c.id):
            conn = Connection(*conn[:5], count.get(conn.id, 0), *conn[6:])
            note = add_checked_types(conn, self.typestore, ros2=False)
            if note is None:
                self.connections.append(conn)
            else:
                self.skipped.append(note)
        self.unknown = int(sum(n for c, n in count.items() if c not in self._seen))
        kept = np.isin(self._c, [c.id for c in self.connections])
        self.message_count = int(kept.sum())
        self._t_kept = self._t[kept]

    # -- what RosbagSource uses ------------------------------------------------------------------

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """{topic: rosbags TopicInfo} of the connections kept."""
        out: dict[str, TopicInfo] = {}
        for name in sorted({c.topic for c in self.connections}):
            conns = [c for c in self.connections if c.topic == name]
            types, defs = {c.msgtype for c in conns}, {c.msgdef for c in conns}
            out[name] = TopicInfo(types.pop() if len(types) == 1 else None,
                                  defs.pop() if len(defs) == 1 else MessageDefinition(MessageDefinitionFormat.NONE, ""),
                                  sum(c.msgcount for c in conns), conns)
        return out

    @property
    def start_time(self) -> int:
        return int(self._t_kept.min()) if len(self._t_kept) else 2**63 - 1

    @property
    def end_time(self) -> int:
        """One ns after the last message, as rosbags has it."""
        return int(self._t_kept.max()) + 1 if len(self._t_kept) else 0

    def messages(self, connections: Sequence[Any] = (), start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[Any, int, bytes]]:
        """(connection, time ns, raw message) in time order; ties in the order of `connections`,
        then of the file (as rosbags' reader orders them)."""
        conns = list(connections) or self.connections
        by_id = {c.id: c for c in reversed(conns)}
        ids = np.array([c.id for c in conns], dtype=np.uint32)
        sel = np.isin(self._c, ids)
        if start is not None:
            sel &= self._t >= start
        if stop is not None:
            sel &= self._t < stop
        idx = np.flatnonzero(sel)
        first: dict[int, int] = {}
        for k, c in enumerate(conns):
            first.setdefault(c.id, k)
        known = np.array(sorted(first), dtype=np.uint32)
        rank = np.array([first[c] for c in known.tolist()], dtype=np.int64)[np.searchsorted(known, self._c[idx])]
        for i in idx[np.lexsort((rank, self._t[idx]))].tolist():
            yield by_id[int(self._c[i])], int(self._t[i]), self._payload(i)

    def _payload(self, i: int) -> bytes:
        off, n = int(self._off[i]), int(self._len[i])
        chunk = int(self._ch[i])
        if chunk < 0:
            return self._read(off, n)
        data = self._cache.get(chunk)
        if data is None:
            pos, length, compression, size = self._chunks[chunk]
            data = inflate(self._read(pos, length), compression, size, pos)
            self._cache[chunk] = data
            while len(self._cache) > 1 and sum(map(len, self._cache.values())) > CACHE_BYTES:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(chunk)
        return data[off:off + n]

    def deserialize(self, rawdata: bytes, msgtype: str) -> object:
        return self.typestore.deserialize_ros1(rawdata, msgtype)

    def close(self) -> None:
        self._cache.clear()
        self._file.close()
