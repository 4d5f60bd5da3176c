"""Seeded mutational fuzz test, and tests of the mutant library itself.

The fuzz part writes small missions with `survey-replay simulate` in all three formats, makes a
few dozen byte-level and value-level mutants (devtools.fuzz.mutants, fixed seeds), runs
`survey-replay info` and `survey-replay MUTANT --quiet --no-rrd --no-png` on each in a subprocess
capped in memory and time (devtools.fuzz.harness: an out-of-memory run must not take the test
runner down with it), two at a time, and requires: no traceback / exit 1, no hang, no OOM, no
crash, exit codes only from the README's table, one-line errors, finite headline numbers in
every exit-0 report, and the mutant unchanged. A kind known to fail is marked xfail
(strict=False) with the failure seen; the long campaign is benchmarks/fuzz_logs.py.

The library tests check each mutant against an independent reading of the bytes / messages:
the source and the mutant are compared byte by byte (byte level) or message by message with
rosbags and with the mcap library's own ROS 2 decoder (value level).
"""
from __future__ import annotations

import math
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devtools.fuzz import harness as H
from devtools.fuzz import mutants as M
from replay.cli import main as cli_main

SIM_ARGS = ["--nodes", "24", "--line-length", "2", "--h", "0.5", "--image-size", "200x150",
            "--featureless", "0.8,0.2,1.6,0.8", "--seed", "3", "--quiet"]
EXT = {"mcap": ".mcap", "ros1": ".bag", "ros2": ""}
TIMEOUT_S = 60.0
MEM_BYTES = 3 * 1024**3

# Kinds that fail at the seeds below (root causes and fixes: benchmarks/FUZZ_FINDINGS.md): none
# since the reader's plausibility gates, the bounded dead-reckoning grid, the guarded reader
# boundary and the native-stderr filter. A kind listed here runs as xfail.
KNOWN_FAILURES: dict[str, str] = {}


def _cases() -> list[tuple[str, str, int]]:
    """(format, kind, seed): every byte kind on every format (and the metadata.yaml kinds on
    the ROS 2 bag), every value kind once, rotating over the formats."""
    cases = []
    for fmt in M.FORMATS:
        cases += [(fmt, k, 11) for k in M.kinds(fmt, "byte")]
    cases += [(M.FORMATS[i % 3], k, 7) for i, k in enumerate(M.VALUE_KINDS)]
    return cases


CASES = _cases()


def _param(fmt: str, kind: str, seed: int):
    known = KNOWN_FAILURES.get(kind)
    marks = [pytest.mark.xfail(strict=False, reason=known)] if known else []
    return pytest.param(fmt, kind, seed, id=f"{fmt}-{kind}-{seed}", marks=marks)


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("fuzz_sources")
    out = {}
    for fmt in M.FORMATS:
        path = root / f"mission{EXT[fmt]}"
        assert cli_main(["simulate", str(path), "--format", fmt, *SIM_ARGS]) == 0
        out[fmt] = path
    return out


@pytest.fixture(scope="module")
def fuzz_results(sources, tmp_path_factory) -> dict[tuple[str, str, int], tuple[M.Mutant, H.FuzzCase]]:
    """Every case of CASES made and run once (two at a time: the machine has two cores)."""
    root = tmp_path_factory.mktemp("fuzz_runs")
    digests = {fmt: M.tree_digest(p) for fmt, p in sources.items()}

    def one(case):
        fmt, kind, seed = case
        m = M.mutate(sources[fmt], root / f"{fmt}-{kind}-{seed}{EXT[fmt]}", kind, seed)
        return case, (m, H.fuzz_log(m.path, root / f"out-{fmt}-{kind}-{seed}",
                                     timeout_s=TIMEOUT_S, mem_bytes=MEM_BYTES))

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = dict(pool.map(one, CASES))
    assert {fmt: M.tree_digest(p) for fmt, p in sources.items()} == digests, "a source log changed"
    return results


@pytest.mark.e2e
@pytest.mark.parametrize("fmt,kind,seed", [_param(*c) for c in CASES])
def test_fuzz_mutant(fuzz_results, fmt: str, kind: str, seed: int) -> None:
    mutant, case = fuzz_results[(fmt, kind, seed)]
    where = f"{mutant.note}\n  reproduce: {mutant.command()}"
    assert not case.changed_input, f"the command changed its input\n{where}"
    for run in (case.info, case.analyze):
        detail = (f"{run.outcome} {run.signature}: {run.first_line}\n  at "
                  + "\n  at ".join(run.frames) + f"\n  {run.command()}\n{where}")
        assert run.returncode in H.EXIT_TABLE, detail
        assert run.outcome == "ok" or run.outcome in H.CLEAN_ERRORS, detail
        assert "Traceback" not in run.stderr, detail
    if case.analyze.outcome == "ok":
        assert H.report_problems(Path(case.analyze.args[2])) == []


def test_fuzz_cases_cover_every_kind_and_format() -> None:
    kinds = {k for _, k, _ in CASES}
    assert kinds == set(M.BYTE_KINDS + M.METADATA_KINDS + M.VALUE_KINDS)
    for level in ("byte", "value"):
        assert {f for f, k, _ in CASES if M.level_of(k) == level} == set(M.FORMATS)
    assert 30 <= len(CASES) <= 45


# ------------------------------------------------------------------------------ the harness
def test_classify_table() -> None:
    assert H.classify(0, "", False) == "ok"
    assert H.classify(3, "survey-replay: error: x.mcap: corrupt\n", False) == "error_3"
    assert H.classify(4, "warning: damaged\nsurvey-replay: error: no dvl\n", False) == "error_4"
    assert H.classify(3, "survey-replay: error: a\n  in <string>\n", False) == "unclean_error"
    assert H.classify(1, "survey-replay: internal error: ValueError\nTraceback (most recent call last):\n",
                      False) == "traceback"
    assert H.classify(0, "Traceback (most recent call last):\n", False) == "traceback"
    assert H.classify(1, "numpy._core._exceptions._ArrayMemoryError: Unable to allocate 8 GiB", False) == "oom"
    assert H.classify(-9, "", False) == "oom"
    assert H.classify(-11, "Fatal Python error: Segmentation fault", False) == "crash"
    assert H.classify(None, "", True) == "timeout"
    assert H.classify(7, "x\n", False) == "bad_exit"


HOSTILE_MODULES = {
    "hog": "import numpy as np\na = np.ones(2**34 // 8)\n",              # 16 GiB > the cap
    "sleeper": "import time\n\ndef wait():\n    time.sleep(600)\n\nwait()\n",
    "segv": "import ctypes\nctypes.string_at(0)\n",
    "bug": "def f():\n    return [][1]\n\nf()\n",
    "strange": "import sys\nsys.exit(7)\n",
}


@pytest.mark.e2e
@pytest.mark.parametrize("name,outcome", [("hog", "oom"), ("sleeper", "timeout"), ("segv", "crash"),
                                          ("bug", "traceback"), ("strange", "bad_exit")])
def test_harness_detects_real_failures(tmp_path: Path, name: str, outcome: str) -> None:
    """run_cli's limits and classes on child programs that really exhaust memory, hang, crash,
    raise or exit oddly (the fuzz test relies on them to see these failures at all)."""
    (tmp_path / f"{name}.py").write_text(HOSTILE_MODULES[name])
    res = H.run_cli([], module=name, extra_env={"PYTHONPATH": str(tmp_path)}, timeout_s=1.5,
                    mem_bytes=1024**3)
    assert res.outcome == outcome, (res.returncode, res.stderr[-2000:])
    assert res.failed
    if name == "sleeper":   # faulthandler's dump on SIGABRT says where it hung
        assert any("sleeper.py" in f and "wait" in f for f in res.frames), res.stderr
        assert res.wall_s < 1.5 + 6.0
    if name == "bug":
        assert res.first_line.startswith("IndexError") and res.frames[-1].endswith(" f")


@pytest.mark.e2e
def test_a_run_past_the_rss_limit_is_out_of_memory(tmp_path: Path) -> None:
    """Within the address-space cap but past the RSS limit: 300 MB touched, limit 200 MB."""
    (tmp_path / "grower.py").write_text("import numpy as np\na = np.ones(300 * 2**20 // 8)\n")
    kw: dict[str, Any] = dict(module="grower", extra_env={"PYTHONPATH": str(tmp_path)}, timeout_s=30,
                              mem_bytes=MEM_BYTES)
    over = H.run_cli([], rss_limit_mb=200, **kw)
    assert (over.outcome, over.returncode) == ("oom", 0) and over.maxrss_mb > 300
    assert "peak RSS" in over.first_line and over.failed
    assert H.run_cli([], rss_limit_mb=1000, **kw).outcome == "ok"


@pytest.mark.e2e
def test_harness_on_clean_errors(tmp_path: Path) -> None:
    missing = H.run_cli(["analyze", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o")],
                        timeout_s=60, mem_bytes=MEM_BYTES)
    assert (missing.outcome, missing.returncode) == ("error_3", 3), missing.stderr
    assert "missing.mcap" in missing.first_line
    usage = H.run_cli(["analyze"], timeout_s=60, mem_bytes=MEM_BYTES)
    assert (usage.outcome, usage.returncode) == ("error_2", 2), usage.stderr


def test_parse_traceback() -> None:
    exc, frames = H.parse_traceback(
        'Traceback (most recent call last):\n  File "/x/replay/cli.py", line 60, in main\n    run()\n'
        '  File "/x/replay/vision/pairs.py", line 31, in candidate_pairs\n    tree.query_pairs()\n'
        '  File "_ckdtree.pyx", line 1152, in query_pairs\nValueError: Encountering floating point overflow\n')
    assert exc == "ValueError: Encountering floating point overflow"
    assert frames[1] == ("/x/replay/vision/pairs.py", 31, "candidate_pairs")
    assert H._project_frame(frames) == "replay/vision/pairs.py:candidate_pairs"


def test_report_problems(tmp_path: Path) -> None:
    good: dict[str, dict[str, float | None]] = {"flown": {"max_std_m": 0.1, "mean_std_m": 0.05, "area_m2": 3.0},
            "replanned": {"max_std_m": 0.1, "mean_std_m": 0.05, "area_m2": 3.0}}
    import json

    (tmp_path / "a.report.json").write_text(json.dumps(good))
    assert H.report_problems(tmp_path) == []
    good["replanned"]["area_m2"] = None
    good["flown"]["max_std_m"] = float("inf")
    (tmp_path / "a.report.json").write_text(json.dumps(good))
    assert H.report_problems(tmp_path) == ["flown.max_std_m = inf", "replanned.area_m2 = None"]


# ------------------------------------------------------------------------------ the library
def _read(path: Path) -> dict[str, list[tuple[int, bytes, object]]]:
    """topic -> [(log time, raw bytes, rosbags message)] in the reader's order."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([path]) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw), r.deserialize(raw, conn.msgtype)))
    return out


def _field(msg, path: str):
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


@pytest.mark.e2e
def test_same_seed_same_bytes_other_seed_other_bytes(sources, tmp_path: Path) -> None:
    for d in "abc":
        (tmp_path / d).mkdir()
    for fmt, src in sources.items():
        for kind in ("bitflip", "dvl_huge", "stamp_past"):
            name = f"{fmt}-{kind}{EXT[fmt]}"    # same name: a ROS 2 bag names its files after it
            a, b, c = (M.mutate(src, d / name, kind, seed) for d, seed in
                       ((tmp_path / "a", 5), (tmp_path / "b", 5), (tmp_path / "c", 6)))
            assert M.tree_digest(a.path) == M.tree_digest(b.path), (fmt, kind)
            assert M.tree_digest(a.path) != M.tree_digest(c.path), (fmt, kind)
            assert a.edits == b.edits and a.note == b.note


@pytest.mark.e2e
def test_mutate_never_writes_over_anything(sources, tmp_path: Path) -> None:
    src = sources["mcap"]
    before = M.tree_digest(src)
    with pytest.raises(M.MutantError):
        M.mutate(src, src, "bitflip", 0)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep me")
    with pytest.raises(M.MutantError):
        M.mutate(src, taken, "dvl_huge", 0)
    assert taken.read_bytes() == b"keep me"
    with pytest.raises(M.MutantError):
        M.mutate(sources["mcap"], tmp_path / "x.mcap", "yaml_numbers", 0)   # ROS 2 only
    assert M.tree_digest(src) == before


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", M.FORMATS)
def test_byte_mutants_differ_exactly_where_they_say(sources, tmp_path: Path, fmt: str) -> None:
    src = sources[fmt]
    for kind in M.BYTE_KINDS:
        for seed in range(4):
            m = M.mutate(src, tmp_path / f"{kind}-{seed}{EXT[fmt]}", kind, seed)
            if fmt == "ros2":
                name = m.edits[0].file
                assert name.endswith(".db3")
                before, after = (src / name).read_bytes(), (m.path / name).read_bytes()
                assert (m.path / "metadata.yaml").read_bytes() == (src / "metadata.yaml").read_bytes()
            else:
                before, after = src.read_bytes(), m.path.read_bytes()
            assert after != before
            _check_byte_edits(before, after, m)


def _check_byte_edits(before: bytes, after: bytes, m: M.Mutant) -> None:
    """Rebuild the mutant from the source and the edit list alone."""
    buf = bytearray(before)
    for e in m.edits:
        if e.op == "flip":
            buf[e.offset] ^= 1 << int(e.detail.split()[1])
        elif e.op == "zero":
            buf[e.offset:e.offset + e.length] = bytes(e.length)
        elif e.op == "truncate":
            assert e.offset + e.length == len(before)
            del buf[e.offset:]
        elif e.op == "duplicate":
            piece = before[e.offset:e.offset + e.length]
            buf[e.offset + e.length:e.offset + e.length] = piece
        elif e.op == "splice":
            span = re.match(r"bytes (\d+)\.\.(\d+)", e.detail)
            assert span is not None, e.detail
            a, b = map(int, span.groups())
            buf[e.offset:e.offset + e.length] = before[a:b]
    assert bytes(buf) == after, m.note


@pytest.mark.e2e
def test_metadata_mutants_hit_only_metadata(sources, tmp_path: Path) -> None:
    src = sources["ros2"]
    db3 = next(p.name for p in src.iterdir() if p.suffix == ".db3")
    for kind in M.METADATA_KINDS:
        m = M.mutate(src, tmp_path / kind, kind, 2)
        assert (m.path / db3).read_bytes() == (src / db3).read_bytes()
        new, old = (m.path / "metadata.yaml").read_bytes(), (src / "metadata.yaml").read_bytes()
        assert new != old
        if kind.removeprefix("yaml_") in M.BYTE_KINDS:
            _check_byte_edits(old, new, m)
        else:
            from ruamel.yaml import YAML  # rosbags' own YAML library

            assert YAML(typ="safe").load(new) is not None   # still YAML: hostile values only


@pytest.mark.e2e
@pytest.mark.parametrize("fmt", M.FORMATS)
def test_value_mutants_are_sound_containers_with_the_said_values(sources, tmp_path: Path, fmt: str) -> None:
    src = sources[fmt]
    orig = _read(src)
    for kind in M.VALUE_KINDS:
        m = M.mutate(src, tmp_path / f"{kind}{EXT[fmt]}", kind, 1)
        mut = _read(m.path)               # rosbags reads the whole container without error
        _check_value_edits(orig, mut, m)
        if fmt == "mcap":
            _check_with_mcap_decoder(m.path, mut)


def _check_value_edits(orig: dict, mut: dict, m: M.Mutant) -> None:
    """Every message of the source is in the mutant as the edits say: dropped, duplicated,
    moved in log time, its fields set, or else byte for byte the same."""
    drops = {(e.topic, e.index) for e in m.edits if e.op == "drop"}
    dups = {(e.topic, e.index): (int(e.value), int(e.field)) for e in m.edits if e.op == "duplicate"}
    log_times = {(e.topic, e.index): e.value for e in m.edits if e.op == "log_time"}
    retyped = {e.topic: e.value.split()[0] for e in m.edits if e.op == "retype"}
    sets: dict[tuple[str, int], list[M.ValueEdit]] = {}
    for e in m.edits:
        if e.op == "set":
            sets.setdefault((e.topic, e.index), []).append(e)
    assert set(mut) == {retyped.get(t, t) for t in orig} - (
        {t for t in orig if all((t, i) in drops for i in range(len(orig[t])))}), m.note
    for topic, msgs in orig.items():
        out_topic = retyped.get(topic, topic)
        got = mut.get(out_topic, [])
        # index the mutant's messages by log time (unique within a simulated topic)
        by_time: dict[int, list] = {}
        for t, raw, msg in got:
            by_time.setdefault(t, []).append((raw, msg))
        expected_at: dict[int, int] = {}
        for i, (t, raw, msg) in enumerate(msgs):
            if (topic, i) in drops:
                assert t not in by_time, (m.note, topic, i)
                continue
            t_new = log_times.get((topic, i), t)
            extra, offset_ns = dups.get((topic, i), (0, 0))
            expected_at[t_new] = expected_at.get(t_new, 0) + 1 + (0 if offset_ns else extra)
            if offset_ns:   # the extra copies sit offset_ns later
                expected_at[t_new + offset_ns] = expected_at.get(t_new + offset_ns, 0) + extra
                assert all(r == raw for r, _ in by_time.get(t_new + offset_ns, [])), m.note
            copies = by_time.get(t_new, [])
            edits = sets.get((out_topic, i), [])
            if not edits and topic not in retyped:
                assert raw in [r for r, _ in copies], (m.note, topic, i)   # byte for byte
                continue
            assert len(copies) == 1, (m.note, topic, i)
            new_msg = copies[0][1]
            for e in edits:
                _check_set(e, msg, new_msg, m)
            if not edits:   # converted CompressedImage -> Image: exactly the decoded JPEG
                import cv2

                img = cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
                assert img is not None
                assert (new_msg.height, new_msg.width, new_msg.step, new_msg.encoding) == \
                    (img.shape[0], img.shape[1], img.shape[1], "mono8")
                assert np.array_equal(np.asarray(new_msg.data).reshape(img.shape), img)
        assert {t: len(v) for t, v in by_time.items()} == expected_at, (m.note, topic)


def _check_set(e: M.ValueEdit, old_msg, new_msg, m: M.Mutant) -> None:
    v = e.value
    if e.field == "header.stamp":
        assert (new_msg.header.stamp.sec, new_msg.header.stamp.nanosec) == tuple(v), m.note
    elif e.field == "data":
        assert np.asarray(new_msg.data).size == v[1], m.note
        if v[2] is not None:
            assert new_msg.format == v[2]
    elif e.field == "":
        _, h, w, step, enc, size = v
        assert (new_msg.height, new_msg.width, new_msg.step, new_msg.encoding,
                np.asarray(new_msg.data).size) == (h, w, step, enc, size), m.note
    elif isinstance(v, tuple) and v[0] == "scale":
        q0, q1 = _field(old_msg, e.field), _field(new_msg, e.field)
        for a in "xyzw":
            assert _same(float(getattr(q1, a)), float(getattr(q0, a)) * v[1]), m.note
    else:
        got = _field(new_msg, e.field)
        assert _same(float(got) if isinstance(v, float) else got, v), (m.note, e)


def _check_with_mcap_decoder(path: Path, mut: dict) -> None:
    """The mcap library's own ROS 2 decoder reads every message rosbags read, with equal fields."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n: dict[str, int] = {}
    with open(path, "rb") as f:
        for _, channel, message, decoded in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=True):
            n[channel.topic] = n.get(channel.topic, 0) + 1
            if hasattr(decoded, "header"):
                ref = [g for t, _, g in mut[channel.topic] if t == message.log_time]
                assert any(r.header.stamp.sec == decoded.header.stamp.sec and
                           r.header.stamp.nanosec == decoded.header.stamp.nanosec for r in ref)
    assert n == {t: len(v) for t, v in mut.items()}
