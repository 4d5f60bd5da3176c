"""The re-plan in the formats vehicles load (docs/geo.md):

- QGroundControl `.plan` (JSON, ArduSub): `SimpleItem`s only; MAV_CMD_NAV_WAYPOINT (16) with
  params [hold s, acceptance radius m, pass radius m, yaw (null: unchanged), lat, lon, alt];
  frame 10 (MAV_FRAME_GLOBAL_TERRAIN_ALT: altitude above the seabed) or frame 3
  (MAV_FRAME_GLOBAL_RELATIVE_ALT: negative altitude = depth), the two ArduSub accepts; the camera
  on / off segments as MAV_CMD_DO_SET_CAM_TRIGG_DIST (206, param 1: the distance between
  images, 0 = off) after the waypoint they start at, in frame 2 (MAV_FRAME_MISSION);
  vehicleType 12 (submarine), firmwareType 3 (ArduPilot), plannedHomePosition at the origin.
- Mission Planner `QGC WPL 110`: the same items, tab-separated
  `index current frame command p1 p2 p3 p4 lat lon alt autocontinue`, line 0 the home.
- MOOS-IvP `BHV_Waypoint`: `points = pts={x1,y1:x2,y2:...}` metres east / north of the
  mission's LatOrigin / LongOrigin; with an origin those are MOOSGeodesy's local UTM grid
  (the point's UTM minus the origin's, so grid axes), without one the local ENU frame, with the
  origin lines left for the user to fill in. Camera segments as comments.

Numbers: degrees with 9 decimals (0.1 mm), metres with 3.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from ..geo.reference import GeoReference

NAV_WAYPOINT, DO_SET_CAM_TRIGG_DIST = 16, 206
FRAME_MISSION, FRAME_RELATIVE_ALT, FRAME_TERRAIN_ALT = 2, 3, 10
VEHICLE_SUBMARINE, FIRMWARE_ARDUPILOT = 12, 3
ACCEPTANCE_RADIUS_M = 0.5


@dataclass(frozen=True)
class Route:
    """The re-plan as vehicles take it: waypoints (w, 2) local ENU m, camera (w,) bool (on from
    each waypoint on), segment names, the along-track image spacing d (m), the altitude kind
    ("terrain" or "depth"), its value (m, positive: altitude above the seabed or depth), where
    it came from, and the cruise speed (m/s)."""

    waypoints: np.ndarray
    camera: np.ndarray
    segment: list[str]
    spacing_m: float
    altitude_kind: str
    altitude_m: float
    altitude_source: str
    speed_mps: float

    @property
    def frame(self) -> int:
        return FRAME_TERRAIN_ALT if self.altitude_kind == "terrain" else FRAME_RELATIVE_ALT

    @property
    def alt(self) -> float:
        """The MAVLink altitude: above the seabed (frame 10), or minus the depth (frame 3)."""
        return round(self.altitude_m if self.altitude_kind == "terrain" else -self.altitude_m, 3)


def mission_items(route: Route, geo: GeoReference) -> list[dict]:
    """The mission as MAVLink items (command, frame, params 1..7) in order: each waypoint, then
    a camera trigger item where the camera state changes."""
    lat, lon = geo.lat_lon(route.waypoints)
    items, cam = [], None
    for k in range(len(route.waypoints)):
        items.append({"command": NAV_WAYPOINT, "frame": route.frame,
                      "params": [0, ACCEPTANCE_RADIUS_M, 0, None, round(float(lat[k]), 9), round(float(lon[k]), 9),
                                 route.alt]})
        on = bool(route.camera[k]) and k < len(route.waypoints) - 1      # off at the end of the mission
        if on != cam:
            items.append({"command": DO_SET_CAM_TRIGG_DIST, "frame": FRAME_MISSION,
                          "params": [round(route.spacing_m, 3) if on else 0, 0, 1 if on else 0, 0, 0, 0, 0]})
            cam = on
    return items


def qgc_plan(route: Route, geo: GeoReference) -> str:
    """The `.plan` JSON text (module docstring); needs an origin."""
    o = geo.origin
    assert o is not None
    items = [{"type": "SimpleItem", "autoContinue": True, "doJumpId": i + 1, **it}
             for i, it in enumerate(mission_items(route, geo))]
    plan = {"fileType": "Plan", "version": 1, "groundStation": "survey-replay",
            "mission": {"version": 2, "firmwareType": FIRMWARE_ARDUPILOT, "vehicleType": VEHICLE_SUBMARINE,
                        "cruiseSpeed": route.speed_mps, "hoverSpeed": route.speed_mps,
                        "plannedHomePosition": [round(o.lat_deg, 9), round(o.lon_deg, 9), 0], "items": items},
            "geoFence": {"version": 2, "circles": [], "polygons": []},
            "rallyPoints": {"version": 2, "points": []}}
    return json.dumps(plan, indent=2) + "\n"


def wpl_text(route: Route, geo: GeoReference) -> str:
    """Mission Planner's `QGC WPL 110` text (module docstring); needs an origin."""
    o = geo.origin
    assert o is not None
    rows = [[0, 1, 0, NAV_WAYPOINT, 0, 0, 0, 0, f"{o.lat_deg:.9f}", f"{o.lon_deg:.9f}", 0, 1]]
    for i, it in enumerate(mission_items(route, geo), start=1):
        p = [0 if v is None else v for v in it["params"]]
        la, lo = (f"{p[4]:.9f}", f"{p[5]:.9f}") if it["command"] == NAV_WAYPOINT else (p[4], p[5])
        rows.append([i, 0, it["frame"], it["command"], *p[:4], la, lo, p[6], 1])
    return "QGC WPL 110\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows)


def moos_points(route: Route, geo: GeoReference) -> np.ndarray:
    """(w, 2) metres of the MOOS points: UTM grid offsets from the origin, or local ENU."""
    if geo.origin is None or geo.grid is None:
        return np.asarray(route.waypoints, float)
    e0, n0 = geo.grid.to_grid(geo.origin.lat_deg, geo.origin.lon_deg)
    lat, lon = geo.lat_lon(route.waypoints)
    e, n = geo.grid.to_grid(lat, lon)
    return np.column_stack([e - e0, n - n0])


def moos_text(route: Route, geo: GeoReference, name: str) -> str:
    """A pHelmIvP behaviour block (module docstring), written with or without an origin."""
    pts = moos_points(route, geo)
    o = geo.origin
    head = [f"// survey-replay re-plan of {name}: BHV_Waypoint for pHelmIvP (MOOS-IvP)"]
    if o is not None:
        head += [f"// in the .moos mission file: LatOrigin = {o.lat_deg:.9f}, LongOrigin = {o.lon_deg:.9f}",
                 "// points: metres east / north of that origin in its UTM grid (MOOSGeodesy)"]
    else:
        head += ["// in the .moos mission file: LatOrigin = <fill in>, LongOrigin = <fill in>: the position of",
                 "// node 0 (the first image); points are metres east / north of it (local ENU)"]
    head.append(f"// altitude: {route.altitude_kind} {route.altitude_m:.3f} m ({route.altitude_source})")
    seg = []
    cam = None
    for k, (c, s) in enumerate(zip(route.camera, route.segment)):
        if bool(c) != cam:
            seg.append(f"//   camera {'on' if c else 'off'} from point {k} ({s})")
            cam = bool(c)
    body = ":".join(f"{x:.3f},{y:.3f}" for x, y in pts)
    lines = [*head, "// camera segments:", *seg, "", "Behavior = BHV_Waypoint", "{",
             "  name      = survey_replay_replan", "  pwt       = 100", f"  speed     = {route.speed_mps:g}",
             "  capture_radius = 1.0", "  slip_radius    = 2.0", f"  points    = pts={{{body}}}", "}"]
    return "\n".join(lines) + "\n"


def route_of(waypoints: np.ndarray, camera: np.ndarray, segment: list[str], spacing_m: float, kind: str,
             altitude_m: float, source: str, speed_mps: float) -> Route:
    if not (math.isfinite(altitude_m) and altitude_m > 0):
        raise ValueError(f"the {kind} of the exports must be a positive number of metres, got {altitude_m}")
    return Route(np.asarray(waypoints, float).reshape(-1, 2), np.asarray(camera, bool), list(segment),
                 float(spacing_m), kind, float(altitude_m), source, float(speed_mps))
