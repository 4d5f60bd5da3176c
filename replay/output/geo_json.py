"""The survey on a map: a GeoJSON FeatureCollection (RFC 7946: WGS 84 longitude, latitude in
that order, closed rings, exterior rings counter-clockwise, no `crs` member).

Layers (property `layer`): `flown_track` (dead reckoning) and `slam_track` (LineStrings),
`image_footprint` (one Polygon per readable image at the SLAM pose, with the node's `std_m`,
`featureless`), `featureless_region`, `holiday` (with `area_m2`), `replanned_survey`
(LineStrings, one per run of waypoints with the camera on or off: `camera`, `segment`) and
`replanned_waypoint` (Points). Every feature has `segment` and `featureless` so a GIS user can
style by them. The KML (`replay.output.geo_kml`) is made from the same features.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.results import Analysis
from ..geo.reference import GeoReference
from .files import write_atomic

#: Decimal places of the coordinates (1e-9 degrees is 0.1 mm).
DIGITS = 9


def _coords(geo: GeoReference, xy: np.ndarray) -> list[list[float]]:
    lat, lon = geo.lat_lon(np.asarray(xy, float).reshape(-1, 2))
    return [[round(float(a), DIGITS), round(float(b), DIGITS)] for a, b in zip(lon, lat)]


def _ring(geo: GeoReference, xy: np.ndarray) -> list[list[float]]:
    """A closed ring, counter-clockwise in ENU (so in lon, lat too: both frames are right-handed)."""
    p = np.asarray(xy, float).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) < 0:
        p = p[::-1]
    c = _coords(geo, p)
    return c + [c[0]]


def _feature(geometry: dict, **props: Any) -> dict:
    props.setdefault("segment", None)
    props.setdefault("featureless", False)
    return {"type": "Feature", "geometry": geometry, "properties": props}


def _line(geo: GeoReference, xy: np.ndarray) -> dict:
    return {"type": "LineString", "coordinates": _coords(geo, xy)}


def _polygon(geo: GeoReference, xy: np.ndarray) -> dict:
    return {"type": "Polygon", "coordinates": [_ring(geo, xy)]}


def _replan_features(a: Analysis, geo: GeoReference) -> list[dict]:
    if a.replanned is None:             # the re-plan stage did not complete
        return []
    rp = a.replanned.replan
    wp, cam, seg = rp.waypoints, np.asarray(rp.waypoint_camera, bool), list(rp.waypoint_segment)
    out = []
    start = 0
    for k in range(1, len(wp) + 1):       # a run ends where the camera or the segment changes
        if k == len(wp) or cam[k] != cam[start] or seg[k] != seg[start]:
            stop = min(k, len(wp) - 1)
            if stop > start:
                out.append(_feature(_line(geo, wp[start:stop + 1]), layer="replanned_survey",
                                    camera="on" if cam[start] else "off", segment=seg[start]))
            start = k
    for k, (p, c, s) in enumerate(zip(wp, cam, seg)):
        out.append(_feature({"type": "Point", "coordinates": _coords(geo, p)[0]}, layer="replanned_waypoint",
                            waypoint=k, camera="on" if c else "off", segment=s))
    return out


def geojson_document(a: Analysis, geo: GeoReference) -> dict:
    """The FeatureCollection of an analysis (module docstring); needs an origin."""
    if not geo.available:
        raise ValueError("a GeoJSON needs a geodetic origin")
    b = a.bounds
    feats = [_feature(_line(geo, b.graph.positions), layer="flown_track", segment="flown",
                      source="dead reckoning", max_std_m=float(np.max(b.measured.std_m)))]
    if a.slam is not None:
        feats.append(_feature(_line(geo, a.slam.states[:, :2]), layer="slam_track", segment="flown",
                              source="SLAM estimate"))
    fl = np.asarray(a.texture.featureless, bool)
    if a.coverage is not None:
        for i, fp in enumerate(a.coverage.footprints):
            if np.all(np.isfinite(fp)):
                feats.append(_feature(_polygon(geo, fp), layer="image_footprint", node=i, segment="flown",
                                      std_m=float(b.measured.std_m[i]), featureless=bool(fl[i])))
    for k, r in enumerate(a.replanned.regions if a.replanned is not None else ()):
        feats.append(_feature(_polygon(geo, r.outline_m), layer="featureless_region", region=k, featureless=True,
                              nodes=int(len(r.nodes))))
    if a.coverage is not None:
        for k, h in enumerate(a.coverage.holidays):
            feats.append(_feature(_polygon(geo, h.outline_m), layer="holiday", holiday=k,
                                  area_m2=round(h.area_m2, 6)))
    feats += _replan_features(a, geo)
    return {"type": "FeatureCollection", "name": Path(a.config.log).name, "features": feats}


def write_geojson(path: str | Path, doc: dict) -> Path:
    """Write a FeatureCollection atomically (compact JSON: footprints make it large)."""
    return write_atomic(path, json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n")
