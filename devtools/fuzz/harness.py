"""Run `survey-replay` on one (hostile) log in a resource-limited subprocess and classify what
happened. Used by benchmarks/fuzz_logs.py and tests/devtools/fuzz/test_fuzz_logs.py.

Limits: the child's address space is capped (RLIMIT_AS, set by a two-line launcher inside the
child before `replay.cli` is imported, so no preexec_fn is needed and callers may use threads)
so that a runaway allocation ends as a MemoryError or a kill instead of freezing a shared
machine. The cap is on address space, not memory: a run with the Rerun recording reserves
about 4.3 GiB of it (Rerun's runtime maps 2.8 GiB it never touches) for a peak RSS of 230 MB,
so at a 4 GiB cap it could not start its threads. What a run really used is checked apart: a
peak RSS above rss_limit_mb is an `oom` too. A wall-clock timeout ends hangs. On a timeout the
child first gets SIGABRT, which faulthandler (PYTHONFAULTHANDLER=1) turns into a dump of every
thread's Python stack on stderr: that is where it hung. Then its whole process group is killed.

Outcome classes (one per command run):

    ok             exit 0 (for `analyze`: and a report with finite headline numbers, else
                   bad_report / no_report)
    error_2..5     a clean error: exit 2 usage, 3 unreadable input, 4 input lacks what analysis
                   needs, 5 output cannot be written; stderr is one line, no traceback (`info`
                   may print its log's "warning: ..." lines before the error line)
    unclean_error  exit 2..5 but stderr is not one line
    traceback      exit 1, or a Python traceback anywhere in the output
    oom            MemoryError / failed allocation in the output, killed by SIGKILL, or a peak
                   RSS above the limit
    crash          killed by another signal (segfault, abort)
    timeout        still running after the timeout
    bad_exit       an exit code outside the table 0..5
The input's digest is compared before and after every run (`changed_input`).
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .mutants import tree_digest

EXIT_TABLE = (0, 1, 2, 3, 4, 5)
CLEAN_ERRORS = ("error_2", "error_3", "error_4", "error_5")
FAILURES = ("traceback", "oom", "crash", "timeout", "bad_exit", "unclean_error", "bad_report",
            "no_report", "changed_input")
CLASSES = ("ok",) + CLEAN_ERRORS + FAILURES
#: The report numbers that must be finite in every exit-0 report: a run that exits 0 with a NaN
#: headline has hidden its failure from the user.
HEADLINE = (("flown", "max_std_m"), ("flown", "mean_std_m"), ("flown", "area_m2"),
            ("replanned", "max_std_m"), ("replanned", "mean_std_m"), ("replanned", "area_m2"))
DEFAULT_MEM_BYTES = 8 * 1024**3
#: Peak RSS above which a run counts as `oom`: ten times what a small log's analysis takes.
DEFAULT_RSS_LIMIT_MB = 2048.0
DEFAULT_TIMEOUT_S = 60.0

_LAUNCHER = ("import resource, runpy, sys; lim = int(sys.argv.pop(1)); mod = sys.argv.pop(1); "
             "resource.setrlimit(resource.RLIMIT_AS, (lim, lim)); "
             "runpy.run_module(mod, run_name='__main__', alter_sys=True)")
_FRAME = re.compile(r'^\s*File "([^"]+)", line (\d+),? in (\S+)', re.M)
_OOM_TEXT = ("MemoryError", "Unable to allocate", "std::bad_alloc", "Insufficient memory",
             "Cannot allocate memory", "failed to allocate", "memory allocation of")


@dataclass
class RunResult:
    """One command run: the `survey-replay` arguments, exit status, resources, classification."""

    args: list[str]
    returncode: int | None
    outcome: str
    wall_s: float
    cpu_s: float
    maxrss_mb: float
    stderr: str
    stdout_tail: str = ""
    signature: str = ""          # exception type @ innermost project frame (dedup key)
    first_line: str = ""         # first line of the error / traceback message
    frames: list[str] = field(default_factory=list)    # last frames, innermost last
    problems: list[str] = field(default_factory=list)  # report problems (bad_report)

    @property
    def failed(self) -> bool:
        return self.outcome in FAILURES

    def command(self) -> str:
        import shlex

        return " ".join(shlex.quote(a) for a in [sys.executable, "-m", "replay.cli", *self.args])


def _signal_name(rc: int) -> str:
    try:
        return signal.Signals(-rc).name
    except ValueError:
        return f"signal {-rc}"


def parse_traceback(text: str) -> tuple[str, list[tuple[str, int, str]]]:
    """(last exception line, frames (file, line, function) innermost last) of the last Python
    traceback or faulthandler dump in `text`; ("", []) when there is none."""
    starts = [m.start() for m in re.finditer(r"Traceback \(most recent call last\):|"
                                             r"Fatal Python error:", text)]
    if not starts:
        return "", []
    block = text[starts[-1]:]
    if block.startswith("Fatal Python error"):
        # faulthandler: "Current thread ..." first, most recent call first
        cur = block.find("Current thread")
        cur_block = block[cur:] if cur >= 0 else block
        cur_block = re.split(r"\n\s*\n|\nThread 0x", cur_block)[0]
        frames = [(f, int(n), fn) for f, n, fn in _FRAME.findall(cur_block)][::-1]
        return block.splitlines()[0], frames
    frames = [(f, int(n), fn) for f, n, fn in _FRAME.findall(block)]
    lines = [ln for ln in block.splitlines() if ln.strip()]
    exc = next((ln for ln in reversed(lines) if not ln.startswith(" ") and ":" in ln
                and not ln.startswith("Traceback")), lines[-1] if lines else "")
    return exc.strip(), frames


def _project_frame(frames: Sequence[tuple[str, int, str]]) -> str:
    """Innermost frame inside replay/ or crlb/ (not the CLI's dispatch), as path:function."""
    for f, _, fn in reversed(frames):
        m = re.search(r"/((?:replay|crlb)/[^\s]+\.py)$", f)
        if m and not m.group(1).startswith(("replay/cli.py", "replay/sim/")):
            return f"{m.group(1)}:{fn}"
    return ""


def _short(f: str) -> str:
    m = re.search(r"/((?:replay|crlb)/.+|site-packages/.+|python3\.\d+/.+)$", f)
    return m.group(1) if m else f


def classify(rc: int | None, stderr: str, timed_out: bool, stdout: str = "") -> str:
    """The outcome class of a run (module docstring)."""
    both = stderr + stdout
    if timed_out:
        return "timeout"
    if any(s in both for s in _OOM_TEXT):
        return "oom"
    if rc is not None and rc < 0:
        return "oom" if -rc == signal.SIGKILL else "crash"
    if "Traceback (most recent call last)" in both or rc == 1:
        return "traceback"
    if rc == 0:
        return "ok"
    if rc in (2, 3, 4, 5):
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        errors = [ln for ln in lines if not ln.startswith("warning:")]
        return f"error_{rc}" if len(errors) == 1 else "unclean_error"
    return "bad_exit"


def run_cli(args: Sequence[str | os.PathLike[str]], *, timeout_s: float = DEFAULT_TIMEOUT_S,
            mem_bytes: int = DEFAULT_MEM_BYTES, cwd: str | Path | None = None,
            module: str = "replay.cli", extra_env: dict[str, str] | None = None,
            rss_limit_mb: float = DEFAULT_RSS_LIMIT_MB) -> RunResult:
    """Run `python -m MODULE ARGS` (the survey-replay CLI unless told otherwise) with an
    address-space cap of mem_bytes and a timeout of timeout_s seconds; classify it (a peak
    RSS above rss_limit_mb is `oom`)."""
    args = [str(a) for a in args]
    env = dict(os.environ, PYTHONFAULTHANDLER="1", PYTHONUNBUFFERED="1", **(extra_env or {}))
    cmd = [sys.executable, "-c", _LAUNCHER, str(int(mem_bytes)), module, *args]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.monotonic()
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=env,
                             cwd=cwd, start_new_session=True)
        timed_out = False
        status, ru = _wait(p.pid, t0 + timeout_s)
        if status is None:
            timed_out = True
            _signal(p.pid, signal.SIGABRT, group=False)     # faulthandler dumps the stacks
            status, ru = _wait(p.pid, time.monotonic() + 5.0)
            if status is None:
                _signal(p.pid, signal.SIGKILL, group=True)
                _, status, ru = os.wait4(p.pid, 0)
        wall = time.monotonic() - t0
        p.returncode = rc = os.waitstatus_to_exitcode(status)
        _signal(p.pid, signal.SIGKILL, group=True)          # anything the child left behind
        out.seek(0)
        err.seek(0)
        stdout = out.read().decode(errors="replace")
        stderr = err.read().decode(errors="replace")
    outcome = classify(rc, stderr, timed_out, stdout)
    res = RunResult(args, rc, outcome, wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0,
                    stderr[-20000:], stdout[-2000:])
    describe(res)
    if res.maxrss_mb > rss_limit_mb and outcome not in ("timeout", "oom"):
        res.outcome, res.signature = "oom", f"oom @ peak RSS above {rss_limit_mb:.0f} MB"
        res.first_line = f"peak RSS {res.maxrss_mb:.0f} MB (limit {rss_limit_mb:.0f} MB), exit {rc}"
    return res


def _error_line(stderr: str) -> str:
    return next((ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("warning:")), "")


def message_key(line: str) -> str:
    """An error message with paths and numbers blanked, cut after the library exception it
    quotes (if any): equal for the same failure on different files."""
    line = re.sub(r"^survey-replay: (internal )?error: ", "", line)
    line = re.sub(r"(?:/[^\s:;,()'\"]+)+", "PATH", line)
    line = re.sub(r"\d+(\.\d+)?", "N", line)
    m = re.search(r"\((\w+(?:Error|Exception|Warning)): ?((?:\S+ ?){0,4})", line)
    return line[:m.end()].strip() if m else line[:80]


def describe(res: RunResult) -> None:
    """Fill in the signature (dedup key), first line and frames of a run from its stderr:
    exception type @ innermost project frame for tracebacks and dumps, else the exception
    type @ the normalised message (message_key)."""
    exc, frames = parse_traceback(res.stderr)
    res.signature, res.frames = "", []
    if res.outcome in FAILURES:
        where = _project_frame(frames)
        if res.outcome == "timeout":
            kind = "hang"
        elif res.outcome == "crash":
            kind = _signal_name(res.returncode or 0)
        elif exc:
            kind = exc.split(":")[0].strip().rsplit(".", 1)[-1]
        else:
            m = re.search(r"\((\w+(?:Error|Exception)):", _error_line(res.stderr))
            kind = m.group(1) if m else res.outcome
        if not where and frames:
            where = f"{_short(frames[-1][0])}:{frames[-1][2]}"
        res.signature = f"{kind} @ {where or repr(message_key(_error_line(res.stderr)))}"
        res.first_line = exc or _error_line(res.stderr)
        res.frames = [f"{_short(f)}:{n} {fn}" for f, n, fn in frames[-8:]]
    elif res.outcome in CLEAN_ERRORS:
        res.first_line = _error_line(res.stderr)


def _wait(pid: int, deadline: float):
    delay = 0.005
    while True:
        wpid, status, ru = os.wait4(pid, os.WNOHANG)
        if wpid:
            return status, ru
        if time.monotonic() >= deadline:
            return None, None
        time.sleep(delay)
        delay = min(delay * 2, 0.05)


def _signal(pid: int, sig: int, group: bool) -> None:
    try:
        if group:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def report_headline(out_dir: str | Path) -> dict | None:
    """The HEADLINE numbers ("flown.max_std_m": ...), flown.nodes and the warning count of the
    one report in out_dir; None without a readable report."""
    reports = sorted(Path(out_dir).glob("*.report.json"))
    try:
        rpt = json.loads(reports[0].read_text(), parse_constant=lambda c: float(c))
    except (IndexError, OSError, ValueError):
        return None
    out = {f"{b}.{k}": (rpt.get(b) or {}).get(k) for b, k in HEADLINE}
    out["flown.nodes"] = (rpt.get("flown") or {}).get("nodes")
    out["warnings"] = len(rpt.get("warnings") or [])
    return out


def report_problems(out_dir: str | Path) -> list[str]:
    """What is wrong with the exit-0 report in out_dir: missing, unreadable, or a headline number
    (HEADLINE) that is absent, null or not finite. [] when it is fine."""
    reports = sorted(Path(out_dir).glob("*.report.json"))
    if len(reports) != 1:
        return [f"{len(reports)} report.json files in {out_dir}"]
    try:
        rpt = json.loads(reports[0].read_text(), parse_constant=lambda c: float(c))
    except (OSError, ValueError) as exc:
        return [f"{reports[0].name} unreadable: {exc}"]
    bad = []
    for block, key in HEADLINE:
        v = (rpt.get(block) or {}).get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            bad.append(f"{block}.{key} = {v!r}")
    return bad


@dataclass
class FuzzCase:
    """The two commands run on one mutant, and whether the mutant changed under them."""

    path: str
    info: RunResult
    analyze: RunResult
    changed_input: bool
    rrd: bool
    headline: dict | None = None   # exit-0 report: the HEADLINE numbers, node count, warnings

    @property
    def failed(self) -> bool:
        return self.changed_input or self.info.failed or self.analyze.failed

    def outcomes(self) -> list[str]:
        out = [f"info:{self.info.outcome}", f"analyze:{self.analyze.outcome}"]
        return out + (["changed_input"] if self.changed_input else [])

    def to_dict(self) -> dict:
        return asdict(self)


def fuzz_log(log: str | Path, out_dir: str | Path, *, rrd: bool = False,
             timeout_s: float = DEFAULT_TIMEOUT_S, mem_bytes: int = DEFAULT_MEM_BYTES,
             rss_limit_mb: float = DEFAULT_RSS_LIMIT_MB) -> FuzzCase:
    """`survey-replay info LOG`, then `survey-replay LOG --out OUT_DIR --quiet --no-png`
    (`--no-rrd` unless rrd); classify both, check the report of an exit-0 analysis, and
    whether LOG changed."""
    log, out_dir = Path(log).absolute(), Path(out_dir).absolute()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    before = tree_digest(log)
    limits: dict[str, Any] = dict(timeout_s=timeout_s, mem_bytes=mem_bytes, rss_limit_mb=rss_limit_mb)
    info = run_cli(["info", log], cwd=out_dir.parent, **limits)
    args: list[str | Path] = [log, "--out", out_dir, "--quiet", "--no-png", *([] if rrd else ["--no-rrd"])]
    analyze = run_cli(args, cwd=out_dir.parent, **limits)
    headline = report_headline(out_dir) if analyze.outcome == "ok" else None
    if analyze.outcome == "ok":
        problems = report_problems(out_dir)
        if problems:
            analyze.outcome = "no_report" if "report.json files" in problems[0] else "bad_report"
            analyze.problems = problems
            analyze.signature = f"{analyze.outcome} @ {problems[0].split(' = ')[0]}"
            analyze.first_line = "; ".join(problems)
        elif rrd and not any(p.stat().st_size > 0 for p in out_dir.glob("*.rrd")):
            analyze.outcome, analyze.signature = "no_report", "no_report @ rrd"
            analyze.first_line = "exit 0 but no recording was written"
    changed = tree_digest(log) != before
    return FuzzCase(str(log), info, analyze, changed, rrd, headline)
