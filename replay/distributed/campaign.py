"""The campaign table: one row per mission of a batch, from its report (or its failure).

Columns (units in the names): nodes, camera links measured and predicted on the flown track,
max std flown (measured links) and re-planned (predicted links), m, area flown and re-planned,
m^2 (union of the camera footprints, docs/report.md), the featureless fraction of the nodes,
the warnings, and the status with the exit code and message of a failed mission.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ..output.provenance import provenance
from .batch import MissionOutcome

SCHEMA = "survey-replay/campaign/1"
COLUMNS = ("mission", "log", "status", "exit_code", "nodes", "links_measured", "links_predicted",
           "max_std_flown_m", "max_std_replanned_m", "area_flown_m2", "area_replanned_m2",
           "featureless_fraction", "warnings", "message")


def mission_row(o: MissionOutcome) -> dict[str, Any]:
    """A mission's row; the numbers are None for a failed mission. `warnings` is the list of
    the report's warnings (the CSV and the markdown give their count)."""
    row: dict[str, Any] = {c: None for c in COLUMNS}
    row.update(mission=o.name, log=o.log, status=o.status, exit_code=o.exit_code, message=o.message,
               warnings=[])
    r = o.report
    if r is not None:
        flown, replanned = r.get("flown") or {}, r.get("replanned") or {}
        row.update(nodes=flown.get("nodes"), links_measured=flown.get("links_measured"),
                   links_predicted=flown.get("links_predicted"), max_std_flown_m=flown.get("max_std_m"),
                   max_std_replanned_m=replanned.get("max_std_m"), area_flown_m2=flown.get("area_m2"),
                   area_replanned_m2=replanned.get("area_m2"),
                   featureless_fraction=(r.get("featureless") or {}).get("fraction"),
                   warnings=list(r.get("warnings") or []))
    return row


def campaign_document(outcomes: Sequence[MissionOutcome],
                      configuration: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """campaign.json: the rows, each with its fingerprint, output report and whether it was
    resumed, the counts, and last the `provenance` of the driver (`replay.output.provenance`)
    with `configuration`: each mission's, by name (each mission's report has its own too)."""
    missions = []
    for o in outcomes:
        row = mission_row(o)
        outputs = (o.report or {}).get("outputs") or {}
        row.update(fingerprint=o.fingerprint, resumed=o.resumed, report=outputs.get("report"))
        missions.append(row)
    failed = [o.name for o in outcomes if not o.ok]
    return {"schema": SCHEMA, "missions": missions,
            "summary": {"missions": len(outcomes), "ok": len(outcomes) - len(failed), "failed": len(failed),
                        "resumed": sum(o.resumed for o in outcomes), "failed_missions": failed},
            "columns": {"max_std_flown_m": "largest node xy std of the flown track, measured links (m)",
                        "max_std_replanned_m": "largest node xy std of the re-planned survey, predicted links (m)",
                        "area_flown_m2": "union of the flown nodes' camera footprints (m^2)",
                        "area_replanned_m2": "union of the re-planned camera nodes' footprints (m^2)",
                        "featureless_fraction": "featureless nodes over all nodes",
                        "links_predicted": "camera links the model predicts on the flown track",
                        "exit_code": "0 ok; else the exit code a single run gives (docs/exit-codes.md)"},
            "provenance": provenance(configuration)}
