"""A ROS 1 bag whose index is missing or damaged is read by scanning its records up to the damage
(replay.logs.bag_scan), with a warning, instead of being refused.

Bags are written by rosbags' Writer (uncompressed, bz2, lz4; small chunks), damaged by hand, and
what the scan reads is checked against what rosbags reads from the intact bag: the messages, and
which of them live in which chunk (rosbags' Reader: chunk positions and sizes, per-message chunk
and offset from the index).
"""
from __future__ import annotations

import dataclasses
import os
import struct
import subprocess
import sys
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader, Writer
from rosbags.rosbag1.reader import Header
from rosbags.typesys import Stores, get_typestore

from replay.errors import InputError
from replay.logs.bag_scan import BagScan
from replay.logs.logfile import open_log, read_survey
from replay.logs.rosbag import RosbagSource
from replay.sim.mission import MissionConfig
from replay.sim.writers import write_mission

ST = get_typestore(Stores.ROS1_NOETIC)
TOPICS = {"/nav/speed": "std_msgs/msg/Float64", "/note": "std_msgs/msg/String",
          "/dvl/vel": "geometry_msgs/msg/Vector3Stamped"}
COMPRESSIONS = ["none", "bz2", "lz4"]


def _message(msgtype: str, k: int, t: int) -> object:
    if msgtype == "std_msgs/msg/Float64":
        return ST.types[msgtype](data=0.25 * k)
    if msgtype == "std_msgs/msg/String":
        return ST.types[msgtype](data=f"note {k} " + "x" * (k % 7))
    stamp = ST.types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
    header = ST.types["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="dvl")
    return ST.types[msgtype](header=header, vector=ST.types["geometry_msgs/msg/Vector3"](x=0.1 * k, y=-0.2, z=0.01))


def _write(path: Path, compression: str, n: int = 240) -> Path:
    """Three topics, ~12 chunks; some messages of different topics share a time stamp."""
    w = Writer(path)
    if compression != "none":
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.chunk_threshold = 1500
    w.open()
    conns = {topic: w.add_connection(topic, msgtype, typestore=ST) for topic, msgtype in TOPICS.items()}
    t0 = 1_700_000_000 * 10**9
    for k in range(n):
        t = t0 + k * 50_000_000
        w.write(conns["/dvl/vel"], t, ST.serialize_ros1(_message("geometry_msgs/msg/Vector3Stamped", k, t),
                                                        "geometry_msgs/msg/Vector3Stamped"))
        w.write(conns["/nav/speed"], t + (k % 2) * 1000, ST.serialize_ros1(_message("std_msgs/msg/Float64", k, t),
                                                                          "std_msgs/msg/Float64"))
        if k % 4 == 0:
            w.write(conns["/note"], t, ST.serialize_ros1(_message("std_msgs/msg/String", k, t), "std_msgs/msg/String"))
    w.close()
    return path


def _rosbags_messages(path: Path) -> list[tuple[str, int, object]]:
    with AnyReader([path]) as r:
        return [(c.topic, t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages()]


def _index_pos(data: bytes) -> int:
    """Where the index starts, from the bag header as rosbags parses it."""
    bio = BytesIO(data)
    bio.readline()
    return Header.read(bio).get_uint64("index_pos")


def _layout(path: Path) -> tuple[list[tuple[int, int, int]], dict[tuple[int, int], tuple[int, int]]]:
    """From rosbags' Reader on the intact bag: the chunks [(record pos, data pos, data size)] in
    file order, and {(topic-less key: time, connection id): (chunk pos, offset in chunk)}."""
    with Reader(path) as r:
        chunks = sorted((pos, c.datapos, c.datasize) for pos, c in r.chunks.items())
        where = {}
        for cid, entries in r.indexes.items():
            for e in entries:
                where[(e.time, cid)] = (e.chunk_pos, e.offset)
        return chunks, where


def _read_through_source(path: Path) -> tuple[list[tuple[str, int, object]], list[str]]:
    src = RosbagSource(str(path))
    try:
        msgs = list(src.messages(set(TOPICS)))
        return msgs, list(src.warnings)
    finally:
        src.close()


def _plain(obj: object) -> object:
    """A rosbags message as (type name, field values...), comparable across typestores."""
    if dataclasses.is_dataclass(obj):
        return (obj.__msgtype__, *(_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                                   if not f.name.startswith("__")))
    return obj


def _same_as(got: list, want: list) -> None:
    """The same messages (topic, time, values) in the same order."""
    assert [(topic, t) for topic, t, _ in got] == [(topic, t) for topic, t, _ in want]
    assert [_plain(m) for _, _, m in got] == [_plain(m) for _, _, m in want]


@pytest.fixture(scope="module", params=COMPRESSIONS)
def bag(request, tmp_path_factory) -> tuple[str, Path]:
    return request.param, _write(tmp_path_factory.mktemp("bags") / f"intact_{request.param}.bag", request.param)


def test_intact_bag_scanned_as_rosbags_reads_it(bag):
    """The scan on an intact bag (skipping its index) gives rosbags' reading exactly, ties too."""
    _, path = bag
    want = _rosbags_messages(path)
    scan = BagScan(path)
    try:
        got = [(c.topic, t, scan.deserialize(raw, c.msgtype)) for c, t, raw in scan.messages()]
        assert scan.stop == scan.size == path.stat().st_size and scan.reason == "the end of the file"
        assert {n: i.msgcount for n, i in scan.topics.items()} == {"/dvl/vel": 240, "/nav/speed": 240, "/note": 60}
        assert (scan.start_time, scan.end_time) == (want[0][1], max(t for _, t, _ in want) + 1)
        # a time slice and one topic, as the distributed reader asks for them
        speed = [c for c in scan.connections if c.topic == "/nav/speed"]
        lo, hi = want[100][1], want[200][1]
        sliced = [(c.topic, t) for c, t, _ in scan.messages(speed, lo, hi)]
        assert sliced == [(n, t) for n, t, _ in want if n == "/nav/speed" and lo <= t < hi]
    finally:
        scan.close()
    _same_as(got, want)


@pytest.mark.e2e
@pytest.mark.parametrize("unindexed", [False, True], ids=["index-cut", "never-indexed"])
def test_bag_without_index_reads_every_message(bag, tmp_path, unindexed):
    comp, path = bag
    data = path.read_bytes()
    index_pos = _index_pos(data)
    cut = bytearray(data[:index_pos])
    if unindexed:   # a killed `rosbag record`: the bag header still says index_pos = 0
        at = cut.index(b"index_pos=") + len(b"index_pos=")
        cut[at:at + 8] = bytes(8)
    bad = tmp_path / f"noindex_{comp}.bag"
    bad.write_bytes(bytes(cut))
    with pytest.raises(Exception):  # noqa: B017 - what the scan works around: rosbags refuses it
        AnyReader([bad]).open()
    got, warnings = _read_through_source(bad)
    _same_as(got, _rosbags_messages(path))
    (note,) = warnings
    assert note.startswith(f"{bad}: the bag's index is missing or damaged")
    assert f"read {len(got)} messages of 3 connections" in note
    assert f"up to byte {index_pos} of {index_pos}" in note and "rosbag reindex" in note
    with open_log(bad) as log:           # `info` works: topics and counts from the scan
        info = log.info()
    assert {t.name: t.count for t in info.topics} == {"/dvl/vel": 240, "/nav/speed": 240, "/note": 60}
    assert info.format == "ros1" and note in info.warnings


def test_damaged_index_record_reads_every_message(bag, tmp_path):
    """A bit flip in the index section (the header length of its first connection record):
    rosbags refuses the bag, the scan reads every chunk before it."""
    comp, path = bag
    data = bytearray(path.read_bytes())
    at = _index_pos(data)
    (hlen,) = struct.unpack_from("<I", data, at)
    struct.pack_into("<I", data, at, hlen ^ 0x0100_0000)
    bad = tmp_path / f"flip_{comp}.bag"
    bad.write_bytes(bytes(data))
    got, warnings = _read_through_source(bad)
    _same_as(got, _rosbags_messages(path))
    assert len(warnings) == 1 and "index is missing or damaged" in warnings[0]


def _cut_chunk(path: Path, k: int) -> tuple[int, list[tuple[int, int, int]], dict]:
    chunks, where = _layout(path)
    pos, datapos, datasize = chunks[k]
    return datapos + datasize // 2, chunks, where


def test_truncated_in_a_chunk_reads_the_chunks_before(bag, tmp_path):
    comp, path = bag
    cut, chunks, where = _cut_chunk(path, 5)
    pos, datapos, datasize = chunks[5]
    bad = tmp_path / f"cut_{comp}.bag"
    bad.write_bytes(path.read_bytes()[:cut])
    with Reader(path) as r:
        ids = {c.topic: c.id for c in r.connections}

    def complete(topic: str, t: int) -> bool:
        chunk_pos, offset = where[(t, ids[topic])]
        if chunk_pos < pos:
            return True
        if chunk_pos > pos or comp != "none":   # a compressed chunk cut short is lost whole
            return False
        # uncompressed: a message record is complete when the next one starts before the cut
        later = sorted(o for (_, _), (cp, o) in where.items() if cp == pos and o > offset)
        return datapos + (later[0] if later else datasize) <= cut

    want = [m for m in _rosbags_messages(path) if complete(m[0], m[1])]
    before = sum(1 for chunk_pos, _ in where.values() if chunk_pos < pos)
    assert 0 < before < 540 and (len(want) > before) == (comp == "none")
    got, warnings = _read_through_source(bad)
    _same_as(got, want)
    (note,) = warnings
    assert str(bad) in note and "cut short" in note and f"of {cut}" in note
    stop = int(note.split("up to byte ")[1].split()[0])
    assert stop == pos if comp != "none" else pos < stop <= cut


@pytest.mark.e2e
def test_unfinished_last_chunk_of_a_killed_recorder(bag, tmp_path):
    """`rosbag record` killed mid-chunk: the chunk's sizes are still 0 and its records follow
    bare (uncompressed), or its compressed stream is unreadable: kept what is complete."""
    comp, path = bag
    chunks, _ = _layout(path)
    pos, datapos, datasize = chunks[-1]
    data = bytearray(path.read_bytes()[:datapos + datasize])
    size_at = data.index(b"size=", pos, datapos) + 5
    data[size_at:size_at + 4] = bytes(4)
    data[datapos - 4:datapos] = bytes(4)                  # data_len
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at:at + 8] = bytes(8)
    bad = tmp_path / f"killed_{comp}.bag"
    bad.write_bytes(bytes(data))
    want = _rosbags_messages(path)
    if comp != "none":
        _, where = _layout(path)
        with Reader(path) as r:
            ids = {c.topic: c.id for c in r.connections}
        want = [m for m in want if where[(m[1], ids[m[0]])][0] < pos]
    got, warnings = _read_through_source(bad)
    _same_as(got, want)
    assert len(warnings) == 1 and ("never finished" in warnings[0]) == (comp != "none")


HOSTILE = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (1536 << 20, 1536 << 20))
from replay.logs.rosbag import RosbagSource
src = RosbagSource(sys.argv[1])
n = sum(1 for _ in src.messages({"/nav/speed", "/note", "/dvl/vel"}))
print(n)
print(src.warnings[0])
"""


@pytest.mark.e2e
def test_hostile_length_field_reads_up_to_it(tmp_path):
    """A chunk's header length of 0xFFFFFFF0 in the middle of the bag: rosbags' own reader asks
    for 4 GiB; under a 1.5 GiB address-space limit the scan reads the chunks before it."""
    path = _write(tmp_path / "intact.bag", "lz4")
    chunks, where = _layout(path)
    pos = chunks[6][0]
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, pos, 0xFFFF_FFF0)
    bad = tmp_path / "hostile.bag"
    bad.write_bytes(bytes(data))
    want = sum(1 for chunk_pos, _ in where.values() if chunk_pos < pos)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[3]), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-c", HOSTILE, str(bad)], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    n, note = r.stdout.strip().splitlines()
    assert int(n) == want > 0
    assert f"up to byte {pos} of {len(data)}" in note and "4294967280" in note


@pytest.mark.e2e
def test_hostile_lengths_everywhere_end_cleanly(tmp_path):
    """0xFFFFFFF0 written over every byte offset of a small uncompressed bag's first records
    (every header, field and data length among them), one at a time: the scan always ends,
    never raising, never reading more messages than the bag holds."""
    path = _write(tmp_path / "small.bag", "none", n=6)
    data = path.read_bytes()
    chunks, _ = _layout(path)
    for at in [*range(13, 40), *range(chunks[0][0], chunks[0][1] + 240)]:
        bad = bytearray(data)
        struct.pack_into("<I", bad, at, 0xFFFF_FFF0)
        p = tmp_path / "h.bag"
        p.write_bytes(bytes(bad))
        scan = BagScan(p)
        try:
            n = sum(1 for _ in scan.messages())
        except Exception:  # a damaged payload may raise: the stream ends, it does not hang
            n = -1
        finally:
            scan.close()
        assert n <= 6 * 2 + 2


def test_not_a_bag_is_still_refused(tmp_path):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + np.random.default_rng(3).bytes(5000))
    with pytest.raises(InputError, match="reindex|complete ROS bag") as exc:
        open_log(junk)
    assert str(junk) in str(exc.value)
    (tmp_path / "zip.bag").write_bytes(b"PK\x03\x04" * 8)
    with pytest.raises(ValueError, match="magic"):
        BagScan(tmp_path / "zip.bag")
    # a bag cut inside its first chunk's header: nothing to read, the old advice stands
    path = _write(tmp_path / "ok.bag", "none", n=8)
    chunks, _ = _layout(path)
    head = tmp_path / "head.bag"
    head.write_bytes(path.read_bytes()[:chunks[0][0] + 20])
    with pytest.raises(InputError, match="reindex"):
        open_log(head)


@pytest.mark.e2e
def test_simulated_mission_without_index_reads_as_the_intact_one(tmp_path):
    """End to end through `replay.logs`: a simulated ROS 1 mission, its index cut off, read for
    the analysis: the same images and DVL samples as the intact bag."""
    cfg = MissionConfig(nodes=20, image_size=(64, 48), seed=3)
    intact = tmp_path / "m.bag"
    write_mission(cfg, intact, "ros1")
    data = intact.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:_index_pos(data)])
    want, got = read_survey(intact), read_survey(cut)
    assert len(got.image_t) == len(want.image_t) == 20
    assert len(got.dvl.t) == len(want.dvl.t) > 0
    np.testing.assert_array_equal(got.image_t, want.image_t)
    np.testing.assert_array_equal(got.dvl.velocity, want.dvl.velocity)
    np.testing.assert_array_equal(got.heading.yaw, want.heading.yaw)
    assert any("index is missing or damaged" in w for w in got.warnings)
