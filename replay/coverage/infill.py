"""The re-plan's passes over the coverage holidays (crlb.infill), appended to its waypoints:
from the re-plan's last waypoint, to the nearest holiday not yet visited, and so on. The camera
is off on the transits (the re-plan's last waypoint turns it off) and on along each holiday's
lines; their segment is "holiday". Local ENU metres."""
from __future__ import annotations

import dataclasses

import numpy as np

from crlb import Replan, path_length
from crlb.infill import infill_passes

from .result import Coverage

SEGMENT = "holiday"


def with_holiday_infill(rp: Replan, coverage: Coverage, spacing_m: float, run_in_m: float) -> tuple[Replan, dict]:
    """The re-plan with passes over every holiday, and the report's `holiday_infill` block. The
    re-plan's graph and CRLB are those without the passes (they add images, not budget)."""
    area = coverage.area
    if area is None or not coverage.holidays or not len(rp.waypoints):
        return rp, {"holidays": 0, "waypoints": 0, "path_length_m": 0.0}
    xy, cam, seg = [rp.waypoints], list(map(bool, rp.waypoint_camera)), list(rp.waypoint_segment)
    cam[-1] = False                             # off on the way to the first holiday
    here = rp.waypoints[-1]
    todo = list(coverage.holidays)
    added, length = 0, 0.0
    while todo:
        k = int(np.argmin([np.linalg.norm(h.centroid_m - here) for h in todo]))
        h = todo.pop(k)
        passes = infill_passes(h.outline_m, area.axis, area.cross, spacing_m, run_in_m)
        if np.linalg.norm(passes[-1] - here) < np.linalg.norm(passes[0] - here):
            passes = passes[::-1]
        xy.append(passes)
        cam += [True] * (len(passes) - 1) + [False]
        seg += [SEGMENT] * len(passes)
        length += float(np.linalg.norm(passes[0] - here)) + path_length(passes)
        added += len(passes)
        here = passes[-1]
    new = dataclasses.replace(rp, waypoints=np.vstack(xy), waypoint_camera=np.array(cam, bool), waypoint_segment=seg)
    return new, {"holidays": len(coverage.holidays), "waypoints": added, "path_length_m": round(length, 6),
                 "line_spacing_m": spacing_m, "run_in_m": run_in_m,
                 "note": "lines along the survey's tracklines over each holiday, camera on; the transits between "
                         "them camera off; not counted in the re-planned CRLB (they add images to the plan)"}
