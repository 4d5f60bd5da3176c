"""Mutational fuzz campaign against `survey-replay info` and the analysis.

    .venv/bin/python benchmarks/fuzz_logs.py [--count 20] [--formats mcap,ros1,ros2]
        [--kinds all|byte|value|KIND,...] [--seed 0] [--jobs 2] [--timeout 60] [--mem-gb 8]
        [--rss-gb 2] [--rrd-fraction 0.1] [--keep DIR] [--source-args "..."] [--source FMT=PATH]
        [--only-failed RESULTS]
    .venv/bin/python benchmarks/fuzz_logs.py --summarise RESULTS [RESULTS...]

Source logs are written by `survey-replay simulate` (a small mission by default, about a second
of analysis each; override with --source-args, or give a log with --source mcap=PATH). For every
format and kind, --count mutants with seeds --seed, --seed+1, ... are made by devtools.fuzz.mutants
(the same seed makes the same choices in every format), and each one goes through

    python -m replay.cli info MUTANT
    python -m replay.cli MUTANT --out DIR --quiet --no-png --no-rrd   (the recording on for
                                                                       --rrd-fraction of them)

in subprocesses capped at --mem-gb of address space and --timeout seconds (devtools.fuzz.harness;
a run whose peak RSS passes --rss-gb counts as out of memory).
Each run is classified: ok, clean error by exit code (2/3/4/5, one line), traceback, timeout,
oom, crash, unclean error, bad exit code, bad report (an exit-0 report whose flown / replanned
max_std_m, mean_std_m or area_m2 is null or not finite), changed input (the mutant's digest
before and after). Prints the counts per format and level, the distinct failures (deduplicated by
exception type + innermost project frame) with a reproducing command, the first line and the last
frames, and the CPU-time / peak-RSS spread of the runs. Results go to DIR/results.jsonl with
--keep DIR, and the mutants behind failures are kept in DIR/failures/.

After a fix, `--only-failed RESULTS` runs again only the mutants (format, kind, seed) that
failed in an earlier campaign, with the same mutants and recording choices; `--summarise A B`
reads both, a later file's record of a mutant replacing an earlier one's.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
import zlib
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from devtools.fuzz import harness as H
from devtools.fuzz import mutants as M

DEFAULT_SOURCE_ARGS = ("--nodes 40 --line-length 3 --h 0.5 --image-size 320x240 "
                       "--featureless 1.0,0.2,2.0,0.8 --seed 1")
EXT = {"mcap": ".mcap", "ros1": ".bag", "ros2": ""}
PY = shlex.quote(sys.executable)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--count", type=int, default=20, help="mutants per format and kind [20]")
    p.add_argument("--formats", default="mcap,ros1,ros2")
    p.add_argument("--kinds", default="all", help="all, byte, value, or a comma list of kinds [all]")
    p.add_argument("--seed", type=int, default=0, help="first mutant seed [0]")
    p.add_argument("--jobs", type=int, default=2, help="mutants in flight (processes) [2]")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per command [60]")
    p.add_argument("--mem-gb", type=float, default=8.0, help="address-space cap per command, GiB [8]")
    p.add_argument("--rss-gb", type=float, default=2.0, help="peak RSS counted as out of memory, GiB [2]")
    p.add_argument("--only-failed", type=Path, metavar="RESULTS",
                   help="only the mutants that failed in this earlier results.jsonl")
    p.add_argument("--rrd-fraction", type=float, default=0.1,
                   help="fraction of analyses run with the Rerun recording on [0.1]")
    p.add_argument("--keep", type=Path, metavar="DIR",
                   help="keep sources, results.jsonl and the failing mutants here")
    p.add_argument("--source-args", default=DEFAULT_SOURCE_ARGS,
                   help=f"simulate options of the source logs [{DEFAULT_SOURCE_ARGS}]")
    p.add_argument("--source", action="append", default=[], metavar="FMT=PATH",
                   help="use this log as the source of a format (e.g. mcap=sample_data/mission.mcap)")
    p.add_argument("--show", type=int, default=2, help="example reproductions per distinct failure [2]")
    p.add_argument("--summarise", type=Path, nargs="+", metavar="RESULTS",
                   help="print the summary of earlier campaigns' results.jsonl (later files' records of "
                        "a mutant replace earlier ones) and exit")
    return p.parse_args(argv)


def select_kinds(fmt: str, spec: str) -> list[str]:
    every = list(M.kinds(fmt, "byte")) + list(M.kinds(fmt, "value"))
    if spec == "all":
        return every
    if spec in ("byte", "value"):
        return list(M.kinds(fmt, spec))
    wanted = [k.strip() for k in spec.split(",") if k.strip()]
    unknown = [k for k in wanted if k not in M.BYTE_KINDS + M.METADATA_KINDS + M.VALUE_KINDS]
    if unknown:
        raise SystemExit(f"fuzz_logs: unknown kinds {unknown}")
    return [k for k in wanted if k in every]


def simulate_command(fmt: str, out: Path, source_args: str) -> list[str]:
    return [sys.executable, "-m", "replay.cli", "simulate", str(out), "--format", fmt,
            *shlex.split(source_args), "--quiet"]


def make_sources(work: Path, formats: list[str], source_args: str,
                 given: dict[str, str]) -> dict[str, tuple[Path, str]]:
    """format -> (source log, the shell command that made it, or '' for a given log)."""
    (work / "sources").mkdir(parents=True, exist_ok=True)
    out: dict[str, tuple[Path, str]] = {}
    for fmt in formats:
        if fmt in given:
            out[fmt] = (Path(given[fmt]).resolve(), "")
            continue
        path = work / "sources" / f"source_{fmt}{EXT[fmt]}"
        cmd = simulate_command(fmt, path, source_args)
        if not path.exists():
            subprocess.run(cmd, check=True)
        out[fmt] = (path, " ".join(shlex.quote(c) for c in cmd))
    return out


def uses_rrd(fmt: str, kind: str, seed: int, fraction: float) -> bool:
    return zlib.crc32(f"{fmt}:{kind}:{seed}".encode()) % 10_000 < fraction * 10_000


def read_results(path: Path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def run_job(spec: dict) -> dict:
    """Make one mutant, run both commands on it, clean up; return a JSON-able record."""
    fmt, kind, seed = spec["format"], spec["kind"], spec["seed"]
    work = Path(spec["work"])
    name = f"{fmt}-{kind}-{seed}"
    mut = work / "mutants" / f"{name}{EXT[fmt]}"
    out_dir = work / "out" / name
    rec: dict = {"format": fmt, "kind": kind, "seed": seed, "level": M.level_of(kind),
                 "source": spec["source"], "made": False}
    mut.parent.mkdir(parents=True, exist_ok=True)
    try:
        m = M.mutate(spec["source"], mut, kind, seed)
    except M.MutantError as exc:
        rec["not_made"] = str(exc)
        return rec
    except Exception:
        rec["mutator_bug"] = traceback.format_exc()
        return rec
    rec.update(made=True, note=m.note, mutate_command=m.command())
    try:
        case = H.fuzz_log(m.path, out_dir, rrd=spec["rrd"], timeout_s=spec["timeout"],
                          mem_bytes=spec["mem_bytes"], rss_limit_mb=spec["rss_limit_mb"])
        rec["case"] = case.to_dict()
        rec["failed"] = case.failed
    except Exception:
        rec["made"] = False
        rec["harness_bug"] = traceback.format_exc()
    else:
        if case.failed and spec.get("keep"):
            dest = Path(spec["keep"]) / "failures" / mut.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            if not dest.exists():
                shutil.move(str(mut), dest)
            rec["kept"] = str(dest)
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
        if mut.is_dir():
            shutil.rmtree(mut, ignore_errors=True)
        elif mut.exists():
            mut.unlink()
    return rec


# ------------------------------------------------------------------------------ reporting
def _runs(rec: dict):
    case = rec.get("case")
    if case:
        yield "info", case["info"]
        yield "analyze", case["analyze"]


def reproduce(rec: dict, run: dict, sources: dict[str, tuple[Path, str]]) -> list[str]:
    """Shell lines that rebuild the mutant from scratch and rerun the failing command."""
    fmt = rec["format"]
    src, sim = sources.get(fmt, (Path(rec["source"]), ""))
    mut = f"/tmp/fuzz-{fmt}-{rec['kind']}-{rec['seed']}{EXT[fmt]}"
    lines = [sim] if sim else []
    lines.append(f"PYTHONPATH={shlex.quote(str(ROOT))} {PY} -m devtools.fuzz.mutants {shlex.quote(str(src))} {mut} "
                 f"--kind {rec['kind']} --seed {rec['seed']}")
    args = [mut if a == rec["case"]["path"] else a for a in run["args"]]
    if "--out" in args:
        args[args.index("--out") + 1] = f"{mut}.out"
    lines.append(f"{PY} -m replay.cli " + " ".join(shlex.quote(a) for a in args))
    return lines


def summarise(records: list[dict], sources: dict[str, tuple[Path, str]], show: int, elapsed: float, args) -> None:
    """Print a campaign's tables: outcomes per format / level / command, failing runs per kind,
    the distinct failures with their reproductions, and the runs' resources."""
    from rich.console import Console

    con = Console(width=200)
    made = [r for r in records if r["made"]]
    _outcome_table(con, records, made, elapsed)
    _kind_table(con, made)
    _distinct_failures(con, made, sources, show)
    _resources(con, made)


def _outcome_table(con, records: list[dict], made: list[dict], elapsed: float) -> None:
    """Outcomes per format, level and command; the mutants not made; the tooling's own bugs."""
    from rich.table import Table

    for r in made:   # signatures from the stored stderr (results files of older harnesses too)
        for cmd in ("info", "analyze"):
            run = H.RunResult(**r["case"][cmd])
            if run.outcome not in ("bad_report", "no_report"):
                H.describe(run)
                r["case"][cmd].update(signature=run.signature, first_line=run.first_line, frames=run.frames)
    cols = ["ok", "error_2", "error_3", "error_4", "error_5", "traceback", "timeout", "oom", "crash",
            "unclean_error", "bad_exit", "bad_report", "no_report"]
    took = f"{elapsed / 60:.1f} min, " if elapsed == elapsed else ""
    tab = Table(title=f"fuzz campaign: {len(made)} mutants, {2 * len(made)} runs, "
                      f"{took}load average {os.getloadavg()[0]:.2f}")
    for c in ["format", "level", "command", "mutants"] + cols + ["changed input"]:
        left = c in ("format", "level", "command")
        tab.add_column(c.replace("error_", "exit "), justify="left" if left else "right")
    groups: dict[tuple, Counter] = defaultdict(Counter)
    mutants: Counter = Counter()
    changed: Counter = Counter()
    for r in made:
        mutants[(r["format"], r["level"])] += 1
        changed[(r["format"], r["level"])] += int(r["case"]["changed_input"])
        for cmd, run in _runs(r):
            groups[(r["format"], r["level"], cmd)][run["outcome"]] += 1
    total: dict[str, Counter] = defaultdict(Counter)
    for key in sorted(groups, key=lambda k: (k[0], k[1], k[2] != "info")):
        fmt, level, cmd = key
        cnt = groups[key]
        total[cmd].update(cnt)
        tab.add_row(fmt, level, cmd, str(mutants[(fmt, level)]), *[str(cnt.get(c, 0) or "") for c in cols],
                    str(changed[(fmt, level)] or "") if cmd == "analyze" else "")
    for cmd in ("info", "analyze"):
        tab.add_row("all", "", cmd, str(len(made)), *[str(total[cmd].get(c, 0) or "") for c in cols],
                    str(sum(changed.values())) if cmd == "analyze" else "", style="bold")
    con.print(tab)
    not_made = Counter((r["format"], r["kind"]) for r in records if not r["made"] and "not_made" in r)
    bugs = [r for r in records if "mutator_bug" in r or "harness_bug" in r]
    if not_made:
        con.print("mutants not made (no target in the source): " +
                  ", ".join(f"{f}/{k} x{n}" for (f, k), n in sorted(not_made.items())))
    for r in bugs[:3]:
        con.print(f"[red]mutator / harness bug[/] {r['format']} {r['kind']} {r['seed']}:\n"
                  f"{r.get('mutator_bug') or r.get('harness_bug')}", markup=False)


def _kind_table(con, made: list[dict]) -> None:
    """Failing runs per kind, all formats together."""
    from rich.table import Table

    per_kind: dict[tuple, Counter] = defaultdict(Counter)
    for r in made:
        for cmd, run in _runs(r):
            if run["outcome"] in H.FAILURES:
                per_kind[(r["level"], r["kind"])][f"{cmd}:{run['outcome']}"] += 1
        if r["case"]["changed_input"]:
            per_kind[(r["level"], r["kind"])]["changed_input"] += 1
    kind_tab = Table(title="failing runs per kind (all formats)")
    for c in ("level", "kind", "mutants", "failing runs"):
        kind_tab.add_column(c)
    made_per_kind = Counter((r["level"], r["kind"]) for r in made)
    for key in sorted(made_per_kind):
        fails = per_kind.get(key, Counter())
        kind_tab.add_row(key[0], key[1], str(made_per_kind[key]),
                         ", ".join(f"{k} {v}" for k, v in sorted(fails.items())) or "-")
    con.print(kind_tab)


def _distinct_failures(con, made: list[dict], sources, show: int) -> None:
    """Each distinct failure (outcome, signature) with `show` example reproductions."""
    distinct: dict[tuple, list] = defaultdict(list)
    for r in made:
        for cmd, run in _runs(r):
            if run["outcome"] in H.FAILURES:
                distinct[(run["outcome"], run["signature"])].append((r, cmd, run))
        if r["case"]["changed_input"]:
            distinct[("changed_input", "input digest changed")].append((r, "analyze", r["case"]["analyze"]))
    con.print(f"\n[bold]{len(distinct)} distinct failure(s)[/]")
    for (outcome, sig), hits in sorted(distinct.items(), key=lambda kv: -len(kv[1])):
        kinds_hit = Counter(f"{r['format']}/{r['kind']}" for r, _, _ in hits)
        cmds = Counter(c for _, c, _ in hits)
        con.print(f"\n[bold red]{outcome}[/] {sig}  -- {len(hits)} run(s); commands "
                  f"{dict(cmds)}; {', '.join(f'{k} {n}' for k, n in kinds_hit.most_common())}",
                  highlight=False)
        ordered = sorted(hits, key=lambda h: (h[0]["seed"], h[0]["format"], h[0]["kind"]))
        for r, _cmd, run in ordered[:show]:
            con.print(f"  seed {r['seed']} {r['format']} {r['kind']}: {r['note']}", markup=False, highlight=False)
            con.print(f"    {run['first_line'][:300]}", markup=False, highlight=False)
            for fr in run["frames"][-4:]:
                con.print(f"      at {fr}", markup=False, highlight=False)
            for line in reproduce(r, run, sources):
                con.print(f"    $ {line}", markup=False, highlight=False, soft_wrap=True)
            if r.get("kept"):
                con.print(f"    (mutant kept at {r['kept']})", markup=False, highlight=False)


def _resources(con, made: list[dict]) -> None:
    """CPU time and peak RSS of the runs (timeouts left out), the largest, and the exit codes seen."""
    runs = [(r, cmd, run) for r in made for cmd, run in _runs(r) if run["outcome"] not in ("timeout",)]
    if runs:
        import numpy as np

        for cmd in ("info", "analyze"):
            cpu = np.array([run["cpu_s"] for _, c, run in runs if c == cmd])
            rss = np.array([run["maxrss_mb"] for _, c, run in runs if c == cmd])
            if len(cpu):
                con.print(f"{cmd}: CPU s median {np.median(cpu):.2f} p99 {np.percentile(cpu, 99):.2f} "
                          f"max {cpu.max():.2f}; peak RSS MB median {np.median(rss):.0f} "
                          f"p99 {np.percentile(rss, 99):.0f} max {rss.max():.0f}")
        top = sorted(runs, key=lambda x: -x[2]["maxrss_mb"])[:5]
        con.print("largest peak RSS: " + "; ".join(
            f"{r['format']}/{r['kind']}/{r['seed']} {cmd} {run['maxrss_mb']:.0f} MB ({run['outcome']})"
            for r, cmd, run in top), highlight=False)
        top = sorted(runs, key=lambda x: -x[2]["cpu_s"])[:5]
        con.print("most CPU: " + "; ".join(
            f"{r['format']}/{r['kind']}/{r['seed']} {cmd} {run['cpu_s']:.1f} s ({run['outcome']})"
            for r, cmd, run in top), highlight=False)
    codes = Counter(run["returncode"] for r in made for _, run in _runs(r))
    con.print(f"exit codes seen: {dict(sorted(codes.items(), key=lambda kv: (kv[0] is None, kv[0] or 0)))}")


def main(argv=None) -> int:
    args = parse_args(argv)
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in M.FORMATS]
    if bad:
        raise SystemExit(f"fuzz_logs: unknown formats {bad}")
    given = dict(s.split("=", 1) for s in args.source)
    if args.summarise:
        latest: dict[tuple, dict] = {}
        for results in args.summarise:
            for r in read_results(results):
                latest[(r["format"], r["kind"], r["seed"])] = r
        records: list[dict] = list(latest.values())
        records.sort(key=lambda r: (r["seed"], r["format"], r["kind"]))
        srcs: dict[str, tuple[Path, str]] = {}     # as make_sources gives them
        for r in records:
            path = Path(r["source"])
            srcs.setdefault(r["format"], (path, "" if r["format"] in given else " ".join(
                shlex.quote(c) for c in simulate_command(r["format"], path, args.source_args))))
        summarise(records, srcs, args.show, float("nan"), args)
        return 0
    tmp = None
    if args.keep:
        work = args.keep.resolve()
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="fuzz_logs.")
        work = Path(tmp.name)
    sources = make_sources(work, formats, args.source_args, given)
    only = None
    if args.only_failed:
        only = {(r["format"], r["kind"], r["seed"]) for r in read_results(args.only_failed) if r.get("failed")}
    specs = []
    for j in range(args.count):
        for fmt in formats:
            for kind in select_kinds(fmt, args.kinds):
                seed = args.seed + j
                if only is not None and (fmt, kind, seed) not in only:
                    continue
                specs.append({"format": fmt, "kind": kind, "seed": seed, "source": str(sources[fmt][0]),
                              "work": str(work), "rrd": uses_rrd(fmt, kind, seed, args.rrd_fraction),
                              "timeout": args.timeout, "mem_bytes": int(args.mem_gb * 1024**3),
                              "rss_limit_mb": args.rss_gb * 1024,
                              "keep": str(work) if args.keep else None})
    print(f"{len(specs)} mutants of {', '.join(formats)}; sources: " +
          ", ".join(f"{f}={p}" for f, (p, _) in sources.items()), flush=True)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    records = []
    t0 = time.monotonic()
    results_file = open(work / "results.jsonl", "a") if args.keep else None  # noqa: SIM115 (closed below)
    try:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool, Progress(
                TextColumn("fuzz"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[fails]} failing"),
                TimeRemainingColumn(), transient=True) as bar:
            task = bar.add_task("mutants", total=len(specs), fails=0)
            futures = [pool.submit(run_job, s) for s in specs]
            fails = 0
            for fut in as_completed(futures):
                rec = fut.result()
                records.append(rec)
                fails += int(bool(rec.get("failed")))
                if results_file:
                    results_file.write(json.dumps(rec) + "\n")
                    results_file.flush()
                bar.update(task, advance=1, fails=fails)
    finally:
        if results_file:
            results_file.close()
    records.sort(key=lambda r: (r["seed"], r["format"], r["kind"]))
    summarise(records, sources, args.show, time.monotonic() - t0, args)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
