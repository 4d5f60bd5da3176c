"""The campaign files of `survey-replay batch`: campaign.csv, campaign.json, campaign.md and
campaign.png (the missions side by side: max std and area, flown vs re-planned), each written
atomically."""
from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .files import atomic_path, write_atomic


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def campaign_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> str:
    """One line per mission; `warnings` is their count; empty cells for a failed mission's numbers."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([len(r["warnings"]) if c == "warnings" else ("" if r[c] is None else r[c]) for c in columns])
    return buf.getvalue()


def campaign_markdown(doc: Mapping[str, Any]) -> str:
    """The table of campaign.md, with the failed missions' messages under it."""
    s = doc["summary"]
    lines = [f"# Campaign: {s['missions']} missions, {s['ok']} ok, {s['failed']} failed", "",
             "| mission | status | nodes | links measured / predicted | max std flown / re-planned (m) | "
             "area flown / re-planned (m^2) | featureless | warnings |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in doc["missions"]:
        status = "ok" + (" (resumed)" if r.get("resumed") else "") if r["status"] == "ok" \
            else f"**failed** (exit {r['exit_code']})"
        if r["status"] == "ok":
            frac = r["featureless_fraction"]
            cells = [_fmt(r["nodes"]), f"{_fmt(r['links_measured'])} / {_fmt(r['links_predicted'])}",
                     f"{_fmt(r['max_std_flown_m'])} / {_fmt(r['max_std_replanned_m'])}",
                     f"{_fmt(r['area_flown_m2'], 5)} / {_fmt(r['area_replanned_m2'], 5)}",
                     "" if frac is None else f"{100 * frac:.1f} %", str(len(r["warnings"]))]
        else:
            cells = ["", "", "", "", "", ""]
        lines.append(f"| {r['mission']} | {status} | " + " | ".join(cells) + " |")
    failed = [r for r in doc["missions"] if r["status"] != "ok"]
    if failed:
        lines += ["", "Failed missions:", ""]
        lines += [f"- {r['mission']} ({r['log']}): exit {r['exit_code']}: {r['message']}" for r in failed]
    return "\n".join(lines) + "\n"


def render_campaign(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """campaign.png: per mission, max std (m) and area (m^2), flown vs re-planned, side by side;
    a failed mission is an empty slot labelled with its exit code."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [r["mission"] for r in rows]
    x = np.arange(len(rows))
    width = 0.38
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 1.1 * len(rows) + 4), 4.2), constrained_layout=True)
    panels = (("max std (m)", "max_std_flown_m", "max_std_replanned_m"),
              ("area (m$^2$)", "area_flown_m2", "area_replanned_m2"))
    for ax, (label, flown, replanned) in zip(axes, panels):
        f = np.array([np.nan if r[flown] is None else r[flown] for r in rows], float)
        p = np.array([np.nan if r[replanned] is None else r[replanned] for r in rows], float)
        ax.bar(x - width / 2, f, width, label="flown (measured links)", color="#1f77b4")
        ax.bar(x + width / 2, p, width, label="re-planned (predicted links)", color="#2ca02c")
        top = np.nanmax(np.concatenate([f, p])) if np.isfinite(np.concatenate([f, p])).any() else 1.0
        for k, r in enumerate(rows):
            if r["status"] != "ok":
                ax.text(k, 0.02 * top, f"failed\n(exit {r['exit_code']})", ha="center", va="bottom",
                        fontsize=8, color="#d62728")
        ax.set_xticks(x, names, rotation=30 if len(rows) > 4 else 0, ha="right" if len(rows) > 4 else "center")
        ax.set_ylabel(label)
        ax.set_ylim(0, 1.15 * top)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_title("uncertainty: largest node std")
    axes[1].set_title("coverage: camera footprint area")
    axes[1].legend(loc="upper right", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)


def campaign_json(doc: Mapping[str, Any]) -> str:
    """campaign.json's text (numpy numbers as plain ones; NaN is refused: the rows hold None)."""
    def plain(o: Any) -> Any:
        if hasattr(o, "item"):
            return o.item()
        raise TypeError(f"not JSON: {type(o).__name__}")
    return json.dumps(doc, indent=2, allow_nan=False, default=plain) + "\n"


def write_campaign(out_dir: str | Path, doc: Mapping[str, Any], columns: Sequence[str],
                   png: bool = True) -> list[Path]:
    """campaign.csv, .json, .md (and .png) in out_dir; returns their paths."""
    out = Path(out_dir)
    rows = doc["missions"]
    paths = [write_atomic(out / "campaign.csv", campaign_csv(rows, columns)),
             write_atomic(out / "campaign.json", campaign_json(doc)),
             write_atomic(out / "campaign.md", campaign_markdown(doc))]
    if png:
        paths.append(render_campaign(out / "campaign.png", rows))
    return paths
