"""The side-by-side summary (flown vs re-planned) of a report: rows, a rich table for the
terminal, markdown for the recording and the README, and the run's closing lines."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

Report = Mapping[str, Any]


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    return f"{float(v) * scale:.{digits}g}{unit}"


def summary_rows(report: Report) -> list[tuple[str, str, str]]:
    """(quantity, flown, re-planned) rows of the side-by-side summary."""
    f, r = report["flown"], report["replanned"]
    nav = report.get("analysis", {}).get("mode") == "navigation-only"
    rows = [
        ("CRLB computed with", "dead reckoning" if nav else "measured links", "predicted links"),
        ("nodes", _fmt(f["nodes"]), _fmt(r["nodes"])),
        ("  removed / added", "", f"-{_fmt(r.get('removed_nodes'))} / +{_fmt(r.get('added_nodes'))}"),
        ("camera links measured", _fmt(f["links_measured"]), "-"),
        ("camera links predicted", _fmt(f["links_predicted"]), _fmt(r["links_predicted"])),
        ("max std (m)", _fmt(f["max_std_m"]), _fmt(r["max_std_m"])),
        ("mean std (m)", _fmt(f["mean_std_m"]), _fmt(r["mean_std_m"])),
        ("max det std (m)", _fmt(f["max_det_std_m"]), _fmt(r["max_det_std_m"])),
        ("area (m^2)", _fmt(f["area_m2"], digits=5), _fmt(r["area_m2"], digits=5)),
        ("path length (m)", _fmt(f["path_length_m"], digits=5), _fmt(r["path_length_m"], digits=5)),
    ]
    fp = report.get("flown_predicted")
    if fp and not nav:
        rows.insert(6, ("  max std if all predicted links", _fmt(fp["max_std_m"]), ""))
    paper = report.get("flown_paper")
    if paper:               # under the max and mean std of the flown (calibrated) bound
        at = [r[0] for r in rows].index("mean std (m)")
        rows.insert(at + 1, ("  mean std with the paper's noise", _fmt(paper["mean_std_m"]), ""))
        rows.insert(6, ("  max std with the paper's noise", _fmt(paper["max_std_m"]), ""))
    return rows


def noise_lines(report: Report) -> list[str]:
    """Which noise the bounds used, in a line or two (terminal and markdown): the calibrated
    factors with their uncertainty and the links' sources, or why the paper's law was used."""
    nz = report.get("noise")
    if not nz:
        return []
    if nz.get("status") == "paper":
        return ["noise: the paper's (--noise paper): its camera law on every link, the configured or logged "
                "odometry and compass noise"]
    if nz.get("status") != "calibrated":
        return [f"noise: the paper's law, not calibrated: {nz.get('reason')}"]
    groups = nz.get("groups", {})
    # the std of sqrt(f) is half the relative std of f, times sqrt(f)
    sd = lambda v: 0.5 * v["variance_factor_std"] / v["variance_factor"] * v["sigma_factor"]
    parts = [f"{g} x{v['sigma_factor']:.3g} +- {sd(v):.2g}" if v.get("estimated") else f"{g} not calibrated"
             for g, v in groups.items()]
    links, sig = nz["links"], nz["sigmas"]
    law = nz.get("camera_law_fit")
    fit = (f"; camera law fitted: sigma0 {law['sigma0_deg']:.3g} deg, exponent {law['exponent']:.3g} (paper "
           f"{sig['camera_sigma0_deg']['paper']:g} deg, {sig['gamma_exponent']['paper']:g})") if law else ""
    paper = report.get("flown_paper") or {}
    return [f"noise calibrated from the mission ({nz['iterations']} iterations): sigma factors " + ", ".join(parts)
            + f"; {links['registration_sigma']} of {links['measured']} links with their registration's own sigma{fit}",
            f"flown bound with the paper's noise: max std {_fmt(paper.get('max_std_m'))} m, mean "
            f"{_fmt(paper.get('mean_std_m'))} m (calibrated: {_fmt(report['flown']['max_std_m'])} m, "
            f"{_fmt(report['flown']['mean_std_m'])} m)"]


def _columns(report: Report) -> tuple[str, str, str]:
    """(title, first column, second column): flown vs re-planned, or, without images, the flown
    track without a camera vs with every predicted link (nothing is re-planned)."""
    if report.get("analysis", {}).get("mode") == "navigation-only":
        return ("navigation only: the flown track without a camera vs with every predicted link (CRLB, 1-sigma)",
                "no camera", "every predicted link")
    return "flown vs re-planned (CRLB, 1-sigma)", "flown", "re-planned"


def summary_table(report: Report) -> Any:  # -> rich.table.Table
    """A rich Table: flown (measured links) vs re-planned (predicted links)."""
    from rich.table import Table

    title, first, second = _columns(report)
    t = Table(title=title, title_justify="left")
    t.add_column("")
    t.add_column(first, justify="right")
    t.add_column(second, justify="right")
    for row in summary_rows(report):
        t.add_row(*row)
    return t


def summary_markdown(report: Report) -> str:
    """The same summary as a markdown table (for the recording and the README)."""
    _, first, second = _columns(report)
    lines = [f"| | {first} | {second} |", "| --- | ---: | ---: |"]
    lines += [f"| {a.strip()} | {b} | {c} |" for a, b, c in summary_rows(report)]
    return "\n".join(lines)


def _suggestion_line(sug: Mapping[str, Any]) -> str | None:
    b = sug.get("best")
    if not b:
        return None
    return (f"suggested plan within {sug['max_std_m']} m: d = {b['d']:.3g} m, h = {b['h']:.3g} m "
            f"(max std {b['max_std_m']:.4g} m, area {b['area_m2']:.4g} m^2)")


def slam_lines(report: Report) -> list[str]:
    """The SLAM estimate and the ground-truth check in a few lines (terminal and markdown)."""
    sl = report.get("slam")
    lines = []
    if sl and sl.get("status", "ok") != "ok":
        lines.append(f"SLAM: {sl['status']} ({sl.get('reason')})")
    elif sl:
        v, o = sl["solver"], sl["outliers"]
        state = "converged" if v["success"] else f"NOT converged ({v['message']})"
        lines.append(f"SLAM ({sl['camera_frame']}-frame camera model): {state} in {v['iterations']} iterations, "
                     f"{v['rounds']} round(s), {v['time_s']:.2f} s; chi2/dof {_fmt(v['chi2_per_dof'], digits=3)}; "
                     f"outliers beyond {o['gate_sigma']:g} sigma: {o['count']} of {sl['links']} links "
                     f"(<= {o['expected_false_alarms']:.1f} expected under the model)")
    gt = report.get("ground_truth")
    if gt is not None:
        if not gt.get("available"):
            lines.append(f"ground truth: not available ({gt.get('reason')})")
        elif gt["slam"] is None:
            lines.append(f"ground truth ({gt['topic']}, {gt['nodes_compared']} nodes): RMS error dead reckoning "
                         f"{_fmt(gt['dead_reckoning']['rms_error_m'])} m (no SLAM estimate to compare)")
        else:
            s, d = gt["slam"], gt["dead_reckoning"]
            ratio = _fmt(s["rms_error_over_rms_crlb_std"], digits=3)
            lines.append(f"ground truth ({gt['topic']}, {gt['nodes_compared']} nodes): mean NEES "
                         f"{_fmt(s['mean_nees'], digits=3)} (2 if efficient), "
                         f"{100 * s['fraction_inside_95']:.0f} % inside the 95 % CRLB ellipse; RMS error SLAM "
                         f"{_fmt(s['rms_error_m'])} m, dead reckoning {_fmt(d['rms_error_m'])} m; RMS CRLB std "
                         f"{_fmt(s['rms_crlb_std_m'])} m (SLAM / CRLB {ratio})")
    return lines


def report_markdown(report: Report) -> str:
    """The run's summary as a markdown document (the recording's `report` entity)."""
    c, f = report["camera"], report["featureless"]
    analysis = report.get("analysis", {})
    lines = [f"# survey-replay: {Path(report['input']['path']).name}", "",
             summary_markdown(report), ""]
    if analysis.get("mode") == "navigation-only":
        lines += [f"**{analysis['note']}**", ""]
    lines += [f"- camera: FOV {c['fov_deg']:g} deg ({c.get('fov_source', '')}), scene depth "
              f"{c['scene_depth_m']:.3g} m ({c['scene_depth_source']}), C_thresh {c['c_thresh_m']:.4g} m, "
              f"mount yaw {c.get('mount_yaw_deg', 0.0):g} deg ({c.get('mount_yaw_source', '')})",
              *[f"- {k}: {v}" for k, v in report["model"].get("sources", {}).items()],
             f"- featureless: {f['nodes']} node(s) ({100 * f['fraction']:.1f} %), "
             f"{len(f['regions'])} region(s); {_fmt(report['replanned'].get('removed_nodes'))} removed, "
             f"{_fmt(report['replanned'].get('added_nodes'))} added",
             f"- ellipses: 1-sigma CRLB, drawn x{report['model']['ellipse_scale']:g} for visibility",
             f"- metric: {report['model']['metric']}",
             f"- area: {report['model']['area_definition']}"]
    line = _suggestion_line(report.get("suggestion", {}))
    if line:
        lines.append(f"- {line}")
    lines += [f"- {x}" for x in noise_lines(report)]
    lines += [f"- {x}" for x in slam_lines(report)]
    if report["warnings"]:
        lines += ["", "## warnings", *[f"- {w}" for w in report["warnings"][:30]]]
    return "\n".join(lines) + "\n"


def geo_lines(report: Report) -> list[str]:
    """The origin (or why there is none) and the coverage holidays, for the terminal."""
    geo, cov = report.get("geo"), report.get("coverage")
    out = []
    if geo is not None:
        o = geo.get("origin")
        out.append(f"origin: {o['lat_deg']:.7f}, {o['lon_deg']:.7f} ({o['source']}), {geo['utm']['name']}" if o
                   else f"origin: none ({geo.get('reason')})")
    if cov is not None and cov.get("checked"):
        out.append(f"coverage: {cov['holiday_count']} holiday(s), {cov['holiday_area_m2']:.3g} m^2 of the planned "
                   f"{cov['planned_area_m2']:.3g} m^2 not imaged")
    return out


def print_run_summary(console: Any, report: Report, rrd: Path | None) -> None:
    """The terminal's closing lines of `survey-replay LOG`: the table, camera, suggestion,
    timings, warnings and output paths (a rich Console)."""
    console.print(summary_table(report))
    c = report["camera"]
    analysis = report.get("analysis", {})
    if analysis.get("mode") == "navigation-only":
        console.print(analysis["note"], markup=False, highlight=False, soft_wrap=True)
        console.print(f"dead-reckoning bound (no camera): max std {_fmt(report['flown']['max_std_m'])} m; "
                      f"with every predicted camera link: max std "
                      f"{_fmt(report['flown_predicted']['max_std_m'])} m", markup=False, highlight=False,
                      soft_wrap=True)
    console.print(f"scene depth {c['scene_depth_m']:.3g} m ({c['scene_depth_source']}), "
                  f"C_thresh {c['c_thresh_m']:.4g} m; FOV {c['fov_deg']:.4g} deg ({c.get('fov_source', '')}); "
                  f"mount yaw {c.get('mount_yaw_deg', 0.0):.4g} deg ({c.get('mount_yaw_source', '')}); "
                  f"featureless nodes {report['featureless']['nodes']} "
                  f"in {len(report['featureless']['regions'])} region(s)", markup=False, highlight=False,
                  soft_wrap=True)
    for k, v in report["model"].get("sources", {}).items():
        console.print(f"  {k}: {v}", markup=False, highlight=False, soft_wrap=True)
    sug = report.get("suggestion")
    if sug is not None and sug.get("status", "ok") != "ok":
        console.print(f"design sweep: {sug['status']} ({sug.get('reason')})", markup=False, highlight=False)
    elif sug is not None:
        b = sug["best"]
        if b is None:
            console.print(f"design sweep: no plan of {sug['nodes']} nodes keeps max std within "
                          f"{sug['max_std_m']} m on the grid")
        else:
            console.print(f"suggested plan ({sug['nodes']} nodes, lines {sug['line_length_m']:.3g} m, "
                          f"max std <= {sug['max_std_m']} m): d = {b['d']:.3g} m, h = {b['h']:.3g} m "
                          f"-> max std {b['max_std_m']:.4g} m, area {b['area_m2']:.4g} m^2")
            if sug.get("best_at_grid_edge"):
                console.print(f"  (at the edge of the sweep grid in {', '.join(sug['best_at_grid_edge'])}: "
                              "a wider sweep with `survey-replay design` may do better)")
    for line in [*noise_lines(report), *slam_lines(report), *geo_lines(report)]:
        console.print(line, markup=False, highlight=False)
    timings = ", ".join(f"{k} {v:.2f}s" for k, v in report.get("timings_s", {}).items())
    console.print(f"stage timings: {timings}")
    if report["warnings"]:
        console.print(f"[yellow]{len(report['warnings'])} warning(s)[/yellow] (see the report):")
        for w in report["warnings"][:8]:
            console.print(f"  - {w}", markup=False, highlight=False)
    console.print("outputs:")
    for key, path in report["outputs"].items():
        if path:
            console.print(f"  {key:14s} {path}", markup=False, highlight=False)
    for key, path in report.get("geo", {}).get("outputs", {}).get("files", {}).items():
        console.print(f"  {key:14s} {path}", markup=False, highlight=False)
    if rrd is not None:
        console.print(f"open the recording with: rerun {rrd}", markup=False, highlight=False)
