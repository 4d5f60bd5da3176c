"""Report files of `survey-replay LOG`: report.json (DESIGN.md §8), nodes.csv,
waypoints.csv, and the side-by-side summary table printed on the terminal.

Everything is written through `replay.outputs` (atomic, never over an input).
Positions are local ENU metres (x east, y north, origin at the dead-reckoning
start), headings are yaw in radians counter-clockwise from east, times are
seconds from the log start.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .outputs import write_atomic

SCHEMA = "survey-replay/report/1"

#: The contract keys of DESIGN.md §8 (tests check every one is present).
GRAPH_KEYS = ("nodes", "links_predicted", "links_measured", "max_std_m", "mean_std_m",
              "max_det_std_m", "area_m2", "path_length_m")
TOP_KEYS = ("schema", "input", "camera", "model", "flown", "replanned", "featureless",
            "outputs", "warnings")

NODES_COLUMNS = ("node", "time", "x", "y", "heading", "std_m", "det_std_m", "feature_density",
                 "featureless", "measured_links")
NODES_UNITS = {"node": "index", "time": "s from log start", "x": "m (ENU east)",
               "y": "m (ENU north)", "heading": "rad (yaw, CCW from east)",
               "std_m": "m (1-sigma semi-major axis)", "det_std_m": "m (det(S_xy)^(1/4))",
               "feature_density": "vision score (higher = more texture)",
               "featureless": "0/1", "measured_links": "count of measured camera links"}
WAYPOINT_COLUMNS = ("waypoint", "x", "y", "camera", "segment")


def _f(x: Any) -> float | None:
    """JSON-safe float (NaN / inf become null)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def path_length(positions: np.ndarray) -> float:
    """Length of the polyline through `positions` (n, 2), metres."""
    p = np.asarray(positions, dtype=float)
    return float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def graph_block(*, nodes: int, links_predicted: int, links_measured: int | None,
                std_m: np.ndarray, det_std_m: np.ndarray, area_m2: float,
                path_length_m: float, **extra: Any) -> dict:
    """One `flown` / `replanned` block of the report (DESIGN.md §8), plus extras."""
    std = np.asarray(std_m, dtype=float)
    det = np.asarray(det_std_m, dtype=float)
    block = {
        "nodes": int(nodes),
        "links_predicted": int(links_predicted),
        "links_measured": None if links_measured is None else int(links_measured),
        "max_std_m": _f(np.max(std)) if std.size else None,
        "mean_std_m": _f(np.mean(std)) if std.size else None,
        "max_det_std_m": _f(np.max(det)) if det.size else None,
        "area_m2": _f(area_m2),
        "path_length_m": _f(path_length_m),
    }
    block.update(extra)
    return block


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _f(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def report_json(report: dict) -> str:
    """The report as JSON text (NaN -> null, numpy -> plain)."""
    missing = [k for k in TOP_KEYS if k not in report]
    if missing:
        raise ValueError(f"report lacks contract keys {missing}")
    return json.dumps(_jsonable(report), indent=2, allow_nan=False) + "\n"


def write_report(path: str | Path, report: dict) -> Path:
    """Write `report` (a dict with the §8 keys) as JSON, atomically."""
    return write_atomic(path, report_json(report))


def nodes_csv_text(*, time_s: np.ndarray, states: np.ndarray, std_m: np.ndarray,
                   det_std_m: np.ndarray, feature_density: np.ndarray,
                   featureless: np.ndarray, measured_links: np.ndarray) -> str:
    """nodes.csv for the flown nodes (columns `NODES_COLUMNS`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(NODES_COLUMNS)
    for i in range(len(states)):
        w.writerow([i, f"{time_s[i]:.6f}", f"{states[i, 0]:.6f}", f"{states[i, 1]:.6f}",
                    f"{states[i, 2]:.6f}", f"{std_m[i]:.6g}", f"{det_std_m[i]:.6g}",
                    f"{feature_density[i]:.6g}", int(bool(featureless[i])), int(measured_links[i])])
    return buf.getvalue()


def waypoints_csv_text(waypoints: np.ndarray, camera: np.ndarray, segment: Sequence[str]) -> str:
    """waypoints.csv of the re-planned survey: camera on/off from each waypoint on."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(WAYPOINT_COLUMNS)
    for k, (p, c, s) in enumerate(zip(waypoints, camera, segment)):
        w.writerow([k, f"{p[0]:.4f}", f"{p[1]:.4f}", "on" if c else "off", s])
    return buf.getvalue()


def measured_link_counts(n: int, links: np.ndarray) -> np.ndarray:
    """(n,) number of measured camera links touching each node."""
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.bincount(links.ravel(), minlength=n)[:n]


# ------------------------------------------------------------------------ terminal

def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    return f"{float(v) * scale:.{digits}g}{unit}"


def summary_rows(report: dict) -> list[tuple[str, str, str]]:
    """(quantity, flown, re-planned) rows of the side-by-side summary."""
    f, r = report["flown"], report["replanned"]
    rows = [
        ("CRLB computed with", "measured links", "predicted links"),
        ("nodes", _fmt(f["nodes"]), _fmt(r["nodes"])),
        ("  removed / added", "", f"-{r['removed_nodes']} / +{r['added_nodes']}"),
        ("camera links measured", _fmt(f["links_measured"]), "-"),
        ("camera links predicted", _fmt(f["links_predicted"]), _fmt(r["links_predicted"])),
        ("max std (m)", _fmt(f["max_std_m"]), _fmt(r["max_std_m"])),
        ("mean std (m)", _fmt(f["mean_std_m"]), _fmt(r["mean_std_m"])),
        ("max det std (m)", _fmt(f["max_det_std_m"]), _fmt(r["max_det_std_m"])),
        ("area (m^2)", _fmt(f["area_m2"], digits=5), _fmt(r["area_m2"], digits=5)),
        ("path length (m)", _fmt(f["path_length_m"], digits=5), _fmt(r["path_length_m"], digits=5)),
    ]
    fp = report.get("flown_predicted")
    if fp:
        rows.insert(6, ("  max std if all predicted links", _fmt(fp["max_std_m"]), ""))
    return rows


def summary_table(report: dict):  # -> rich.table.Table
    """A rich Table: flown (measured links) vs re-planned (predicted links)."""
    from rich.table import Table

    t = Table(title="flown vs re-planned (CRLB, 1-sigma)", title_justify="left")
    t.add_column("")
    t.add_column("flown", justify="right")
    t.add_column("re-planned", justify="right")
    for row in summary_rows(report):
        t.add_row(*row)
    return t


def summary_markdown(report: dict) -> str:
    """The same summary as a markdown table (for the recording and the README)."""
    lines = ["| | flown | re-planned |", "| --- | ---: | ---: |"]
    lines += [f"| {a.strip()} | {b} | {c} |" for a, b, c in summary_rows(report)]
    return "\n".join(lines)
