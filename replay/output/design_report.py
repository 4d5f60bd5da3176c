"""The design tool's numbers: the JSON document (`survey-replay/design/1`) and the summary
lines printed on the terminal. Lengths metres, standard deviations metres, areas m^2."""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from crlb import PLAN_AREA_DEFINITION, PlanResult, SensorModel, SweepResult
from crlb.design import footprint_area_m2
from crlb.metrics import FOOTPRINT_AREA_DEFINITION

from .files import write_atomic
from .plain_json import json_float
from .provenance import DESIGN_LIBRARIES, provenance
from .report import model_dict

SCHEMA = "survey-replay/design/1"


def _grid(a: np.ndarray) -> list:
    return [[json_float(v) for v in row] for row in np.asarray(a, float)]


def mark_dict(p: PlanResult, model: SensorModel) -> dict[str, Any]:
    """A marked plan: its spacings, nodes, CRLB and areas (the plan area, and the union of its
    footprints, the definition used for flown surveys)."""
    d = p.to_dict()
    out = {"d": d["d"], "h": d["h"], "nodes": d["nodes"], "max_std_m": d["max_std_m"],
           "max_det_std_m": d["max_det_std_m"], "area_m2": d["area_m2"],
           "line_length_m": d["line_length"], "camera_links": d["camera_links"], "status": d["status"]}
    if math.isfinite(p.line_length):
        out["footprint_area_m2"] = footprint_area_m2(p, model)
    return out


def design_document(result: SweepResult, model: SensorModel, *, fov_deg: float,
                    line_length_m: float | None, width_m: float | None, normalised: bool,
                    budget_m: float | None, margin: int, best: PlanResult | None,
                    front: list[PlanResult], marks: Mapping[str, PlanResult],
                    configuration: Mapping[str, Any] | None = None, sources: Mapping[str, str] | None = None,
                    paper_law: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON document of a sweep: camera, model, survey, grid, arrays (rows h, columns d;
    null where a plan cannot be flown), best plan, Pareto front and marks. Under an endurance
    budget `survey.nodes` is the grid of node counts (rows h, columns d) and `survey.budget`
    says what set them; with a fixed count it is that count and `budget` is null. Last the
    `provenance` (`replay.output.provenance`), with `configuration`: the options the sweep ran
    with. `sources`: where each model and camera value came from (an option, a report's noise
    with --noise-from, the default); `paper_law`: with --noise-from, the same sweep under the
    report's paper-law noise (its values, best plan, marks, range of max std)."""
    b = result.budget
    nodes: Any = result.node_counts.tolist() if b is not None else result.nodes
    return {
        "schema": SCHEMA,
        "camera": {"fov_deg": fov_deg, "scene_depth_m": model.scene_depth, "c_thresh_m": model.c_thresh},
        "model": {**model_dict(model), "area_definition": PLAN_AREA_DEFINITION,
                  "footprint_area_definition": FOOTPRINT_AREA_DEFINITION},
        "survey": {"pattern": "boustrophedon", "nodes": nodes, "budget": None if b is None else b.to_dict(),
                   "limited_by": None if b is None else [b.limited_by(float(d)) for d in result.d],
                   "line_length_m": line_length_m,
                   "width_m": width_m, "normalised_options": bool(normalised),
                   "units": "metres; divide by camera.scene_depth_m (areas by its square) for the "
                            "paper's normalised axes"},
        "grid": {"d_m": result.d.tolist(), "h_m": result.h.tolist(), "layout": "arrays are [h index][d index]"},
        "max_std_m": _grid(result.max_std_m),
        "max_det_std_m": _grid(result.max_det_std_m),
        "area_m2": _grid(result.area_m2),
        "max_std_budget_m": budget_m,
        "best_margin_cells": margin,
        "best": best.to_dict() if best else None,
        "pareto_front": [p.to_dict() for p in front],
        "marks": {name: mark_dict(p, model) for name, p in marks.items()},
        "sources": dict(sources or {}),
        "paper_law": None if paper_law is None else dict(paper_law),
        "provenance": provenance(configuration, DESIGN_LIBRARIES),
    }


def write_design_json(path: str | Path, doc: Mapping[str, Any]) -> Path:
    """Write the design document atomically (strict JSON)."""
    return write_atomic(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def summary_lines(result: SweepResult, model: SensorModel, *, fov_deg: float, budget_m: float | None,
                  margin: int, best: PlanResult | None, marks: Mapping[str, PlanResult]) -> list[str]:
    """What the design tool prints: C_thresh, the grid's range of max std, the best plan
    within the budget and every marked plan."""
    b = result.budget
    if b is None:
        plans = f"{result.d.size} x {result.h.size} plans of {result.nodes} nodes"
    else:
        n = result.node_counts[0]
        plans = (f"{result.d.size} x {result.h.size} plans under a {b.describe()}: "
                 f"{int(n.min())} to {int(n.max())} images (n = floor(path / d) + 1)")
    lines = [f"C_thresh = {model.c_thresh:.4f} m (scene depth {model.scene_depth:g} m, FOV {fov_deg:g} deg); "
             + plans]
    if np.isfinite(result.max_std_m).any():
        lines.append(f"max std over the grid: {np.nanmin(result.max_std_m):.4g} .. "
                     f"{np.nanmax(result.max_std_m):.4g} m")
    if budget_m is not None:
        if best is None:
            lines.append(f"no plan in the grid has max std <= {budget_m:g} m")
        else:
            robust = f" (and its neighbours within {margin} steps)" if margin else ""
            lines.append(f"best within max std {budget_m:g} m{robust}: d = {best.d:.4g} m, h = {best.h:.4g} m, "
                         f"{best.nodes} nodes, area {best.area_m2:.2f} m^2, max std {best.max_std_m:.4f} m")
    for name, p in marks.items():
        lines.append(f"mark {name}: d = {p.d:.4g} m, h = {p.h:.4g} m, {p.nodes} nodes, area {p.area_m2:.2f} m^2, "
                     f"max std {p.max_std_m:.4f} m, max det std {p.max_det_std_m:.4f} m")
    return lines
