"""MCAP backend (mcap + mcap-ros2-support + mcap-ros1-support).

Uses the summary section (statistics, channels, chunk indexes) when present: cheap `info` and
log-time-ordered reading. A file without a usable summary (a recorder that was killed, a cut
copy) is read with the non-seeking stream reader in file order up to the first damaged record;
what was read is kept and a warning says where reading stopped.

ROS 2 messages (CDR, ros2msg schemas) are decoded with rosbags' generated deserialisers, the
ones the ROS 2 bag backend uses (the same message objects, numeric arrays as numpy arrays):
about 1.6x faster than mcap_ros2's, which decoded a quarter of the 10,000-image mission's read
stage in the main thread. mcap_ros2 stays the fallback, for a schema rosbags cannot parse and
for a message it cannot decode.
"""
from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator
from typing import Any

from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Schema, Statistics
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..errors import InputError
from . import types as T
from .source import LogSource, SourceTopic, one_line

MAGIC = b"\x89MCAP0\r\n"
_DECODABLE = {("cdr", "ros2msg"), ("ros1", "ros1msg")}


def _factories() -> list:
    return [Ros2DecoderFactory(), Ros1DecoderFactory()]


class _RosbagsCdr:
    """Decoders of ROS 2 CDR messages from their ros2msg schemas, with rosbags' typestore. The
    first definition of a shared type (std_msgs/msg/Header, ...) serves every schema."""

    def __init__(self) -> None:
        self.store = get_typestore(Stores.EMPTY)

    def decoder(self, schema: Schema | None, fallback: Any) -> Any:
        """The schema's decoder, trying `fallback` (mcap_ros2's decoder, or None) on a message
        rosbags cannot decode; `fallback` alone when rosbags cannot parse the schema."""
        try:
            assert schema is not None
            name = schema.name
            types = get_types_from_msg(schema.data.decode(), name)
            self.store.register({k: v for k, v in types.items() if k not in self.store.fielddefs})
            deserialize = self.store.deserialize_cdr
        except Exception:
            return fallback

        def decode(data: bytes) -> Any:
            try:
                return deserialize(data, name)
            except Exception:
                if fallback is None:
                    raise
                return fallback(data)
        return decode


class McapSource(LogSource):
    """An MCAP file with ROS 2 (CDR) or ROS 1 messages."""

    format = "mcap"

    def __init__(self, path: str) -> None:
        super().__init__()
        self.path = path
        self.size_bytes = os.path.getsize(path)
        self._file = open(path, "rb")  # noqa: SIM115 (held open for the source's life; closed by close())
        try:
            self._reader = make_reader(self._file, decoder_factories=_factories())
        except Exception as exc:
            self._file.close()
            raise InputError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc}); "
                             "check that it is an MCAP log") from None
        self.summary: Summary | None = None
        try:
            summary = self._reader.get_summary()
            if summary is not None and summary.statistics is not None and summary.chunk_indexes:
                self.summary = summary
        except Exception:
            summary = None
        if self.summary is None or self.summary.statistics is None:
            self._scan()
        else:
            self._from_summary(self.summary, self.summary.statistics)

    # ------------------------------------------------------------ topics
    def _topic(self, channel: Channel, schema: Schema | None, count: int) -> SourceTopic:
        if schema is None:
            return SourceTopic(channel.topic, "(no schema)", count, {}, decodable=False)
        msgtype = T.normalize(schema.name)
        try:
            text = schema.data.decode()
        except UnicodeDecodeError:
            text = ""
        decodable = (channel.message_encoding, schema.encoding) in _DECODABLE
        typesdict = T.parse_definition(msgtype, text) if decodable else {}
        return SourceTopic(channel.topic, msgtype, count, typesdict, decodable=decodable)

    def _merge(self, chans: dict[int, Channel], schemas: dict[int, Schema],
               counts: dict[int, int]) -> None:
        by_name: dict[str, SourceTopic] = {}
        for cid, ch in sorted(chans.items()):
            t = self._topic(ch, schemas.get(ch.schema_id), counts.get(cid, 0))
            if t.name in by_name:  # several channels, one topic (e.g. two recorders)
                by_name[t.name].count += t.count
            else:
                by_name[t.name] = t
        self.topics = sorted(by_name.values(), key=lambda t: t.name)

    def _from_summary(self, s: Summary, st: Statistics) -> None:
        self.start_ns, self.end_ns = st.message_start_time, st.message_end_time
        self._merge(s.channels, s.schemas, dict(st.channel_message_counts))

    def _scan(self) -> None:
        """No summary: count messages with one pass over the records (no decoding)."""
        chans: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        counts: dict[int, int] = {}
        lo, hi = None, None
        n = 0
        with open(self.path, "rb") as f:
            records = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except Exception as exc:
                    self.warnings.append(self._damage_note(f.tell(), n, exc))
                    break
                if isinstance(rec, Message):
                    n += 1
                    counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                    lo = rec.log_time if lo is None else min(lo, rec.log_time)
                    hi = rec.log_time if hi is None else max(hi, rec.log_time)
                elif isinstance(rec, Channel):
                    chans[rec.id] = rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
        if not self.warnings:
            self.warnings.append(f"{self.path}: MCAP has no summary section; read in file order")
        self.start_ns, self.end_ns = lo or 0, hi or 0
        self._merge(chans, schemas, counts)

    def _damage_note(self, offset: int, n: int, exc: Exception) -> str:
        return (f"{self.path}: MCAP damaged or truncated near byte {offset} of {self.size_bytes} "
                f"({type(exc).__name__}: {exc}); kept the {n} messages read before it")

    # ------------------------------------------------------------ messages
    def messages(self, names: set[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, Any]]:
        names = {t.name for t in self.topics if t.name in names and t.decodable}
        if not names:
            return
        self._file.seek(0)
        if self.summary is not None:
            # the chunk indexes take the reader straight to the chunks of [start_ns, end_ns)
            it = make_reader(self._file).iter_messages(topics=sorted(names), log_time_order=True,
                                                       starting_at=start_ns, ending_before=end_ns)
        else:
            # log_time_order=True would sort the whole file in memory: read in file order.
            it = NonSeekingReader(self._file).iter_messages(topics=sorted(names), log_time_order=False,
                                                            starting_at=start_ns, ending_before=end_ns)
        # Decode each message ourselves with the library's decoders (what iter_decoded_messages
        # does) so that one undecodable message is skipped and counted, not fatal.
        factories = _factories()
        cdr = _RosbagsCdr()
        decoders: dict[int, Any] = {}

        def decoder(schema: Schema | None, channel: Channel) -> Any:
            """The channel's decoder, made once; None (with a warning naming the topic) when its
            schema record cannot be parsed: that topic's messages are skipped, the rest read."""
            if channel.id not in decoders:
                dec = None
                failure: Exception | None = None
                try:
                    # the vendored rosidl parser prints its error before raising: keep it in the warning
                    with contextlib.redirect_stderr(io.StringIO()):
                        for f in factories:
                            dec = f.decoder_for(channel.message_encoding, schema)
                            if dec is not None:
                                break
                except Exception as exc:      # a damaged schema record (mcap_ros2 / genpy parsers)
                    dec = None
                    failure = exc
                if (channel.message_encoding, getattr(schema, "encoding", None)) == ("cdr", "ros2msg"):
                    dec = cdr.decoder(schema, dec)
                if dec is None and failure is not None:
                    self.warnings.append(
                        f"{self.path}: topic {channel.topic}: its schema "
                        f"{getattr(schema, 'name', '?')!r} cannot be parsed ({type(failure).__name__}: "
                        f"{one_line(failure, 120)}); its messages are skipped")
                decoders[channel.id] = dec
            return decoders[channel.id]

        def decode(record: tuple[Schema | None, Channel, Message]) -> tuple[str, int, Any]:
            schema, channel, message = record
            dec = decoder(schema, channel)
            if dec is None:
                raise ValueError(f"no decoder for topic {channel.topic}")
            return channel.topic, message.log_time, dec(message.data)

        yield from self.tolerant(it, decode, lambda n, exc: self._damage_note(self._file.tell(), n, exc))

    def close(self) -> None:
        self._file.close()
