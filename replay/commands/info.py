"""`survey-replay info LOG [--json]`: format, size, duration, topics (type, count, rate, role).

Like `mcap info` / `ros2 bag info`, read from the log's summary or index (no decoding). Rates are
messages per second over the log's duration. The roles an analysis needs but the log lacks are
listed with what to do; like `mcap info`, every readable log exits 0 (only the analysis exits 4).
Exit codes (docs/exit-codes.md): 3 unreadable input.
"""
from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime

from ..logs.logfile import inspect_log
from ..logs.roles import MISSING_HINT, missing_roles
from ..logs.samples import LogInfo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="MCAP file, ROS 1 .bag, or ROS 2 bag directory")
    parser.add_argument("--json", action="store_true", help="print machine-readable JSON")


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.2f} {unit}"
        n /= 1024
    return str(n)


def info_dict(info: LogInfo) -> dict:
    """JSON form of a LogInfo (schema `survey-replay/info/1`)."""
    r = info.roles
    return {
        "schema": "survey-replay/info/1",
        "path": info.path, "format": info.format, "storage": info.storage,
        "size_bytes": info.size_bytes, "duration_s": info.duration_s,
        "start_ns": info.t0_ns, "end_ns": info.end_ns,
        "start": _iso(info.t0_ns) if info.message_count else None,
        "end": _iso(info.end_ns) if info.message_count else None,
        "message_count": info.message_count,
        "topics": [{"name": t.name, "type": t.msgtype, "count": t.count, "rate_hz": t.rate_hz,
                    "role": t.role, "fits": list(t.fits), "fits_when_named": list(t.named_fits)}
                   for t in info.topics],
        "roles": {"dvl": r.dvl, "heading": r.heading, "images": r.images,
                  "altitude": r.altitude, "ground_truth": r.ground_truth, "navsat": r.navsat, "depth": r.depth,
                  "camera_info": r.camera_info, "tf_static": r.tf_static},
        "dvl_velocity_field": r.dvl_layout.velocity_path if r.dvl_layout else None,
        "missing_roles": missing_roles(r),
        "missing_hints": {m: MISSING_HINT[m] for m in missing_roles(r)},
        "notes": list(r.notes),
        "warnings": list(info.warnings),
    }


def run(args: argparse.Namespace) -> int:
    info = inspect_log(args.log)
    if args.json:
        print(json.dumps(info_dict(info), indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    # Wide enough for full topic and type names when piped (rich assumes 80 columns then).
    need = 70 + max((len(t.name) + len(t.msgtype) for t in info.topics), default=0)
    con = Console(soft_wrap=True)
    if not con.is_terminal:
        con = Console(soft_wrap=True, width=max(80, need))
    fmt = info.format + (f" ({info.storage} storage)" if info.storage else "")
    con.print(f"[bold]path:[/]     {info.path}")
    con.print(f"[bold]format:[/]   {fmt}")
    con.print(f"[bold]size:[/]     {_size(info.size_bytes)}")
    con.print(f"[bold]messages:[/] {info.message_count}")
    con.print(f"[bold]duration:[/] {info.duration_s:.3f} s")
    if info.message_count:
        con.print(f"[bold]start:[/]    {_iso(info.t0_ns)} ({info.t0_ns / 1e9:.3f})")
        con.print(f"[bold]end:[/]      {_iso(info.end_ns)} ({info.end_ns / 1e9:.3f})")
    table = Table(title=None, show_lines=False)
    table.add_column("topic", overflow="fold")
    table.add_column("type", overflow="fold")
    table.add_column("count", justify="right")
    table.add_column("rate (Hz)", justify="right")
    table.add_column("role")
    for t in info.topics:
        table.add_row(t.name, t.msgtype, str(t.count),
                      f"{t.rate_hz:.2f}" if t.rate_hz is not None else "-", t.role or "")
    con.print(table)
    for note in info.roles.notes:
        con.print(f"note: {note}", markup=False, highlight=False)
    for w in info.warnings:
        con.print(f"[yellow]warning:[/] {w}", markup=False, highlight=False)
    for m in missing_roles(info.roles):
        con.print(f"missing: no {m} topic detected; an analysis needs {MISSING_HINT[m]}",
                  markup=False, highlight=False)
    return 0
