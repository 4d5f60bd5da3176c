"""The geo-referencing options of an analysis (docs/geo.md): --origin, --navsat, --export,
--export-altitude, and their configuration fields."""
from __future__ import annotations

import argparse

from ..analysis.config import EXPORT_ALTITUDES, EXPORT_FORMATS
from ..geo.reference import GEOGRAPHIC_EXPORTS
from .argtypes import accept_negative_values, lat_lon

#: Configuration field -> flag, for error messages.
GEO_FLAGS = {"origin": "--origin", "navsat": "--navsat", "depth": "--depth", "exports": "--export",
             "export_altitude": "--export-altitude"}


def export_list(text: str) -> tuple[str, ...]:
    """--export qgc,wpl,moos,geojson,kml (any of them, comma-separated)."""
    names = tuple(dict.fromkeys(p.strip().lower() for p in text.split(",") if p.strip()))
    bad = [n for n in names if n not in EXPORT_FORMATS]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: choose from {','.join(EXPORT_FORMATS)}")
    return names


def add_geo_options(parser: argparse.ArgumentParser, single_log: bool = True) -> None:
    """Add the options; a southern or western --origin (-33.86,151.21) is taken as typed."""
    accept_negative_values(parser)
    g = parser.add_argument_group("geo-referencing and vehicle exports (docs/geo.md)")
    if single_log:
        g.add_argument("--origin", type=lat_lon, default=None, metavar="LAT,LON",
                       help="WGS 84 position of node 0 (the first image), decimal degrees, e.g. -33.86,151.21 "
                       "(default: from the log's NavSatFix before the dive, or its geographic_msgs origin)")
    g.add_argument("--navsat", metavar="TOPIC", help="topic with the fixes or the origin (default: detected)")
    g.add_argument("--depth", metavar="TOPIC", help="std_msgs/Float64 topic with the vehicle's depth, m positive "
                   "down, for --export-altitude depth (default: a Float64 topic named *depth*)")
    g.add_argument("--export", type=export_list, default=(), metavar="FORMATS",
                   help=f"also write the re-plan as {','.join(EXPORT_FORMATS)} (QGroundControl .plan, Mission "
                   "Planner QGC WPL 110, MOOS-IvP BHV_Waypoint, GeoJSON, KML) beside the other outputs")
    g.add_argument("--export-altitude", choices=EXPORT_ALTITUDES, default="terrain",
                   help="waypoint altitude of the qgc / wpl exports: terrain (above the seabed, MAVLink frame 10; "
                   "default) or depth (frame 3, negative altitude; the median depth of the log's depth topic)")


def geo_fields(args: argparse.Namespace) -> tuple[dict, dict]:
    """(AnalysisConfig fields, OutputConfig fields) of the options."""
    exports = tuple(getattr(args, "export", ()) or ())
    analysis = {"origin": getattr(args, "origin", None),
                "origin_required": any(e in GEOGRAPHIC_EXPORTS for e in exports)}
    return analysis, {"exports": exports, "export_altitude": getattr(args, "export_altitude", "terrain")}
