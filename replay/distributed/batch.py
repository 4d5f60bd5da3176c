"""`survey-replay batch`: every log of a campaign analysed as one task on a dask cluster,
through the function `survey-replay LOG --out DIR` runs (`replay.analyse`), so each mission's
files are those a single run writes.

A task never raises for a mission's problem: a log that cannot be read, lacks a DVL or cannot
be written comes back as a failed `MissionOutcome` with its exit code and one-line message, and
the other missions go on. A worker that dies (killed, out of memory) takes its task with it;
the scheduler runs it again on another worker (dask's `distributed.scheduler.allowed-failures`
times), and the files of the lost attempt are cleaned up first: outputs are written atomically,
so an attempt that died leaves only its temporary `.NAME.*.part*` files behind.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .. import __version__
from ..analysis import AnalysisConfig, OutputConfig
from ..errors import ConfigError, SurveyReplayError

#: How a configuration error reaches the campaign: the command line words it with its flag.
Explain = Callable[[ConfigError], Exception]


@dataclass(frozen=True)
class MissionTask:
    """One log of a batch: its name (the output directory `out_dir` = DIR/<name>), the
    configurations of its analysis, and the fingerprint that says whether a report is current."""

    name: str
    log: Path
    out_dir: Path
    config: AnalysisConfig
    outputs: OutputConfig
    fingerprint: str


@dataclass(frozen=True)
class MissionOutcome:
    """What became of a mission: status "ok" or "failed"; exit_code per docs/exit-codes.md;
    message: the one-line error of a failed mission; report: the report as written (None when
    failed); resumed: its report was current and the mission was not analysed again."""

    name: str
    log: str
    status: str
    exit_code: int
    message: str | None
    report: dict | None
    fingerprint: str
    resumed: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def mission_name(log: Path) -> str:
    """The output directory name of a log: its file stem (a ROS 2 bag directory: its name)."""
    return log.name if log.is_dir() else log.stem


def _input_state(log: Path) -> list:
    """(relative path, size, mtime_ns) of the log's files: changes when the log does."""
    try:
        files = sorted(p for p in log.rglob("*") if p.is_file()) if log.is_dir() else [log]
        return [[str(p.relative_to(log) if log.is_dir() else p.name), p.stat().st_size, p.stat().st_mtime_ns]
                for p in files]
    except OSError:
        return []


def fingerprint(log: Path, config: AnalysisConfig, outputs: OutputConfig) -> str:
    """A digest of what decides a mission's outputs: the log's files (size, modification time),
    the analysis and output configurations and the survey-replay version."""
    doc = {"log": str(log.resolve()), "files": _input_state(log), "config": repr(config),
           "outputs": repr(replace(outputs, quiet=True)), "version": __version__}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:32]


def clean_lost_attempt(out_dir: Path, name: str) -> None:
    """Remove the temporary files an attempt that died left in out_dir (`atomic_path` names
    them `.<file>.<random>.part<suffix>`), so a retry leaves what a single run leaves."""
    if not out_dir.is_dir():
        return
    pattern = re.compile(rf"^\.{re.escape(name)}\..*\.part(\.[^.]*)?$")
    for p in out_dir.iterdir():
        if p.is_file() and pattern.match(p.name):
            p.unlink(missing_ok=True)


def analyse_mission(task: MissionTask, explain: Explain | None = None) -> MissionOutcome:
    """Analyse one log as `survey-replay LOG --out DIR/<name>` does (runs on a worker).
    explain: the error a configuration error is reported as (default: itself)."""
    from ..api import analyse
    from ..output.native_stderr import filtered_native_stderr

    clean_lost_attempt(task.out_dir, task.name)

    def failed(code: int, message: str) -> MissionOutcome:
        return MissionOutcome(task.name, str(task.log), "failed", code, message, None, task.fingerprint)

    try:
        try:
            with filtered_native_stderr():
                outcome = analyse(task.config, task.outputs)
        except ConfigError as exc:
            raise (explain(exc) if explain is not None else exc) from None
    except SurveyReplayError as exc:
        return failed(exc.exit_code, " ".join(str(exc).split()))
    except Exception as exc:  # a bug: the campaign says which mission and what
        return failed(1, f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}")
    return MissionOutcome(task.name, str(task.log), "ok", 0, None, outcome.report, task.fingerprint)


def current_outcome(task: MissionTask, previous: dict | None) -> MissionOutcome | None:
    """The outcome of an earlier run of this mission if its report is current: the same
    fingerprint in the previous campaign.json, status ok, and every output of the report on
    disk. None: analyse it again."""
    if not previous or previous.get("fingerprint") != task.fingerprint or previous.get("status") != "ok":
        return None
    report_path = task.out_dir / f"{task.name}.report.json"
    try:
        report = json.loads(report_path.read_text())
    except (OSError, ValueError):
        return None
    outputs = [p for p in (report.get("outputs") or {}).values() if p]
    if not all(os.path.exists(p) for p in outputs):
        return None
    return MissionOutcome(task.name, str(task.log), "ok", 0, None, report, task.fingerprint, resumed=True)


def worker_lost(task: MissionTask, exc: BaseException) -> MissionOutcome:
    """A mission whose workers kept dying (dask gave up on it): exit 1, with what happened."""
    return MissionOutcome(task.name, str(task.log), "failed", 1,
                          f"the workers analysing it died ({type(exc).__name__}: {' '.join(str(exc).split())[:200]}); "
                          "check the workers' memory", None, task.fingerprint)


def run_batch(client: Any, tasks: Sequence[MissionTask],
              on_done: Callable[[MissionOutcome], None] | None = None,
              explain: Explain | None = None) -> list[MissionOutcome]:
    """Analyse every task on the cluster (one task per mission, longest logs first so that the
    last one to start is short); outcomes in the order of `tasks`. explain: see
    `analyse_mission` (a module-level function: it travels to the workers by name)."""
    from distributed import as_completed

    order = sorted(range(len(tasks)), key=lambda k: -_size(tasks[k].log))
    futures = {client.submit(analyse_mission, tasks[k], explain, pure=False, key=f"mission-{k}-{tasks[k].name}"): k
               for k in order}
    outcomes: list[MissionOutcome | None] = [None] * len(tasks)
    try:
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                outcomes[k] = fut.result()
            except Exception as exc:       # KilledWorker: dask gave up after repeated worker deaths
                outcomes[k] = worker_lost(tasks[k], exc)
            if on_done is not None:
                on_done(outcomes[k])       # type: ignore[arg-type]
    finally:
        for fut in futures:
            fut.cancel()
    return [o for o in outcomes if o is not None]


def _size(log: Path) -> int:
    return sum(s for _, s, _ in _input_state(log)) if log.exists() else 0


def duplicate_names(logs: Iterable[Path]) -> dict[str, list[str]]:
    """Names given to more than one log (their outputs would collide)."""
    seen: dict[str, list[str]] = {}
    for log in logs:
        seen.setdefault(mission_name(log), []).append(str(log))
    return {k: v for k, v in seen.items() if len(v) > 1}
