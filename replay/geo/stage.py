"""The geo stage of an analysis: the origin of the local frame, from `--origin`, else the log's
navsat role (`replay.geo.anchor`), else none.

A log whose navsat topic gives no usable origin (NaN or 0,0 fixes, no fix status, fixes only
after the dive) is a warning, and the geographic outputs are not written, unless the run asked
for geographic exports (`require`): then it is missing data (exit 4) naming --origin."""
from __future__ import annotations

import numpy as np

from ..errors import MissingDataError
from ..logs.samples import SurveyLog
from .anchor import NoOrigin, dead_reckoned_offset, origin_from_fixes
from .origin import GeoOrigin
from .reference import GeoReference

OPTION_NOTE = "given with --origin: the WGS 84 position of node 0 (the first image)"


def dive_start_s(survey: SurveyLog, node0_s: float) -> float:
    """The start of the dive (s from the log start): the first valid DVL bottom-lock sample, or
    node 0 when it comes first."""
    t = np.asarray(survey.dvl.t, float)[np.asarray(survey.dvl.valid, bool)]
    t = t[np.isfinite(t)]
    return float(min(t.min(), node0_s)) if len(t) else float(node0_s)


def geo_reference(survey: SurveyLog, node0_s: float, option: tuple[float, float] | None,
                  require: bool = False) -> GeoReference:
    """The origin of the analysis (module docstring). node0_s: node 0's time (s from the log
    start). require: geographic outputs were asked for, so a log without a usable fix is an
    error (MissingDataError, exit 4) rather than a warning."""
    fixes = survey.navsat
    topic = fixes.topic if fixes is not None else None
    if option is not None:
        note = OPTION_NOTE + (f"; the log's {topic} is not used" if topic else "")
        return GeoReference.at(GeoOrigin(option[0], option[1], 0.0, "option", None, note=note), topic)
    if fixes is None:
        return GeoReference(None, None, "no origin: the log has no navsat topic (NavSatFix or geographic_msgs "
                                        "origin) and --origin was not given", None)
    d = survey.dvl

    def offset(t0: float, t1: float) -> tuple[np.ndarray, float]:
        return dead_reckoned_offset(t0, t1, d.t, d.velocity, d.valid, survey.heading.t, survey.heading.yaw)

    try:
        origin = origin_from_fixes(fixes, dive_start_s(survey, node0_s), node0_s, offset)
    except NoOrigin as exc:
        why = f"no origin from the log: {exc}; give the position of node 0 with --origin LAT,LON"
        if require:
            raise MissingDataError(why) from None
        return GeoReference(None, None, why, topic, (why + " (no geographic outputs written)",))
    return GeoReference.at(origin, topic)
