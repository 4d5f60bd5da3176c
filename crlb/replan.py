"""Re-plan a flown survey around its featureless regions (paper §III.B).

Numbers only (numpy + crlb): no files, images or viewers.

1. The camera nodes in featureless regions are removed. The vehicle still flies
   through them, so the odometry of the removed legs is merged: the kept nodes on
   either side are joined by one odometry edge whose covariance is the sum of the
   merged legs' covariances (independent increments add).
2. The saved node budget is spent extending the survey with the same pattern,
   estimated from the flown track (`crlb.pattern`): trackline direction, extent,
   cross-track spacing h and along-track node spacing d. Nodes are spaced d along the
   whole extension path, turn legs included, as in the paper's plans. A track that is
   not a boustrophedon is extended straight along its last leg, and the result says so.
3. Camera links of the re-planned survey are the predicted ones (every pair of
   imaging nodes closer than C_thresh, noise sigma(r / C_thresh)); none touch a
   node inside a featureless region.

All positions are in the flown graph's local world frame (ENU, metres); headings
are yaw in radians, counter-clockwise from east.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .geometry import arc_length, path_length, points_in_convex_polygon
from .graph import PoseGraph, predicted_camera_links
from .pattern import SurveyPattern, estimate_pattern
from .sensors import SensorModel
from .survey import sample_path


@dataclass(frozen=True)
class Replan:
    """A re-planned survey.

    graph: PoseGraph of the re-planned survey (predicted camera links).
    source: (n,) index of the flown node each re-planned node is, or -1 for an
        added (extension) node. camera: (n,) bool, nodes that take images and may link.
    removed: flown node indices removed (camera nodes in featureless regions).
    waypoints: (w, 2) metres; waypoint_camera: (w,) bool, camera on from this
    waypoint on; waypoint_segment: "flown" or "extension" per waypoint.
    path_length_m: length of the whole re-planned path, including the legs flown
    through the removed stretches.
    """

    graph: PoseGraph
    source: np.ndarray
    camera: np.ndarray
    removed: np.ndarray
    pattern: SurveyPattern
    waypoints: np.ndarray
    waypoint_camera: np.ndarray
    waypoint_segment: list[str]
    path_length_m: float
    warnings: list[str] = field(default_factory=list)

    @property
    def removed_nodes(self) -> int:
        return int(len(self.removed))

    @property
    def added_nodes(self) -> int:
        return int(np.count_nonzero(self.source < 0))



# --------------------------------------------------------------------------- extension

def _extension_polyline(pattern: SurveyPattern, start: np.ndarray, last_sign: int,
                        last_v: float, needed_m: float) -> np.ndarray:
    """Vertices (w, 2) of the pattern continued from `start`, long enough for `needed_m`."""
    ax, cr = pattern.axis, pattern.cross
    if pattern.kind != "boustrophedon":
        return np.array([start, start + ax * max(needed_m, 1e-6) * 1.01])
    lo, hi = pattern.u_range
    L, h = max(pattern.line_length_m, 1e-6), max(pattern.spacing_h_m, 1e-6)
    # Ideal lawnmower: finish the last trackline, turn by h, next line the other way, ...
    corners: list[np.ndarray] = []
    v, sgn = last_v, last_sign
    u_end = hi if sgn > 0 else lo
    corners.append(u_end * ax + v * cr)
    total = 0.0
    while total < needed_m + 2 * (L + h):
        v += h
        corners.append(u_end * ax + v * cr)
        sgn = -sgn
        u_end = hi if sgn > 0 else lo
        corners.append(u_end * ax + v * cr)
        total += L + h
    pts = np.array(corners)
    # If the vehicle is still on its last trackline, finish it; otherwise join the
    # ideal path at its point nearest to `start` (mid-turn), within the first turn.
    u_s = float(start @ ax)
    on_line = (last_sign > 0 and u_s < hi) or (last_sign < 0 and u_s > lo)
    if on_line and abs(float(start @ cr) - last_v) < 0.5 * h:
        return np.vstack([start, pts])
    best, best_k, best_t = np.inf, 0, 0.0
    for kk in range(min(3, len(pts) - 1)):
        a, b = pts[kk], pts[kk + 1]
        ab = b - a
        t = float(np.clip(np.dot(start - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0))
        dist = float(np.linalg.norm(a + t * ab - start))
        if dist < best - 1e-12:
            best, best_k, best_t = dist, kk, t
    a, b = pts[best_k], pts[best_k + 1]
    join = a + best_t * (b - a)
    return np.vstack([start, join, pts[best_k + 1:]])


def odometry_rate(graph: PoseGraph) -> float:
    """Median odometry variance per metre of path (m^2 / m) over the graph's legs.

    Used to give the extension legs the same noise per distance as the flown ones.
    """
    e = graph.odometry_edges
    if not len(e):
        return float("nan")
    legs = np.linalg.norm(graph.states[e[:, 1], :2] - graph.states[e[:, 0], :2], axis=1)
    var = 0.5 * np.trace(graph.odometry_cov, axis1=1, axis2=2)
    ok = (legs > 1e-6) & np.isfinite(var)
    return float(np.median(var[ok] / legs[ok])) if ok.any() else float("nan")




def _leg_covariances(flown: PoseGraph, rate: float) -> np.ndarray:
    """(n - 1, 2, 2) covariance of each flown leg i -> i + 1: its odometry edge's, or `rate`
    (m^2 per metre) times its length where the graph has no such edge."""
    legs = np.linalg.norm(np.diff(flown.positions, axis=0), axis=1)
    cov = rate * legs[:, None, None] * np.eye(2)
    e = flown.odometry_edges
    chain = e[:, 1] == e[:, 0] + 1
    cov[e[chain, 0]] = flown.odometry_cov[chain]
    return cov


def _sums_between(leg_cov: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """(len(cuts) - 1, 2, 2): the legs' covariances summed from node cuts[k] to cuts[k + 1]
    (independent increments add)."""
    if len(cuts) < 2:
        return np.zeros((0, 2, 2))
    padded = np.concatenate([leg_cov, np.zeros((1, 2, 2))])     # cuts may end at the last node
    return np.add.reduceat(padded, cuts, axis=0)[:len(cuts) - 1]


def replan(flown: PoseGraph, featureless: np.ndarray, model: SensorModel, *,
           regions: Sequence[np.ndarray] = (), pattern: SurveyPattern | None = None) -> Replan:
    """Re-plan `flown` without its featureless camera nodes, re-using the node budget.

    Parameters
    ----------
    flown : the flown PoseGraph (states in local ENU metres / radians, odometry
        between consecutive nodes). Its camera links are not used.
    featureless : (n,) bool, nodes whose images are featureless; these are removed
        (node 0, the anchor of the gauge, is always kept).
    model : SensorModel (c_thresh, camera sigma law, compass noise).
    regions : convex polygons (k, 2) (metres, counter-clockwise) of the featureless
        regions; extension nodes falling inside one take no image either.
    pattern : a known pattern, else estimated from the flown positions.

    Returns a `Replan` with as many nodes as the flown graph.
    """
    n = flown.n_nodes
    mask = np.asarray(featureless, dtype=bool).reshape(-1)
    if len(mask) != n:
        raise ValueError(f"featureless mask has {len(mask)} entries for {n} nodes")
    warnings: list[str] = []
    mask = mask.copy()
    if n and mask[0]:
        mask[0] = False
        warnings.append("node 0 is featureless but kept: it anchors the gauge")
    pos = flown.positions
    pattern = pattern or estimate_pattern(pos)
    if pattern.kind != "boustrophedon":
        warnings.append(f"flown track is not a boustrophedon ({'; '.join(pattern.notes)}): "
                        "the re-plan extends it straight along its last leg")
    kept = np.flatnonzero(~mask)
    removed = np.flatnonzero(mask)
    budget = len(removed)
    rate = odometry_rate(flown)
    if not np.isfinite(rate):
        rate = model.sigma_v ** 2 * model.dvl_period / model.speed
    leg_cov = _leg_covariances(flown, rate)
    kept_cov = _sums_between(leg_cov, kept)
    legs = np.linalg.norm(np.diff(pos, axis=0), axis=1)

    # Extension: continue the pattern from the last flown position, nodes every d metres.
    d = pattern.spacing_d_m if pattern.spacing_d_m > 0 else float(np.median(legs)) if len(legs) else 0.1
    ext = np.zeros((0, 3))
    verts = np.zeros((0, 2))
    ext_cov = np.zeros((0, 2, 2))
    if budget > 0 and n > 0:
        if pattern.kind == "boustrophedon":
            a0, b0 = pattern.lines[-1]
            last_sign = 1 if (pos[b0] - pos[a0]) @ pattern.axis > 0 else -1
            last_v = float(np.median(pos[a0:b0 + 1] @ pattern.cross))
        else:
            last_sign, last_v = 1, float(pos[-1] @ pattern.cross)
        verts = _extension_polyline(pattern, pos[-1], last_sign, last_v, d * budget)
        try:
            ext = sample_path(verts, d, budget, offset=d)
        except ValueError:          # a degenerate track (no length, no direction)
            ext = np.zeros((0, 3))
        if not np.all(np.isfinite(ext)):
            ext = np.zeros((0, 3))
        if len(ext) < budget:
            warnings.append(f"the flown track gives no direction to continue in: the {budget} saved "
                            "node(s) are not spent")
            ext, verts = np.zeros((0, 3)), np.zeros((0, 2))
        ext_legs = np.linalg.norm(np.diff(np.vstack([pos[-1:], ext[:, :2]]), axis=0), axis=1)
        ext_cov = rate * ext_legs[:, None, None] * np.eye(2)
        # The last kept node might not be the last flown node: the leg to the first
        # extension node starts from it and flies through the rest of the flown path.
        if kept[-1] != n - 1 and len(ext_cov):
            ext_cov[0] = ext_cov[0] + _sums_between(leg_cov, np.array([kept[-1], n - 1]))[0]
    finite = flown.compass_sigma[np.isfinite(flown.compass_sigma)]
    sig_h = float(np.median(finite)) if len(finite) else model.sigma_h
    states_all = np.vstack([flown.states[kept], ext])
    source_all = np.concatenate([kept, np.full(len(ext), -1, dtype=np.int64)]).astype(np.int64)
    compass = np.concatenate([flown.compass_sigma[kept], np.full(len(ext), sig_h)])
    odo_cov = np.concatenate([kept_cov, ext_cov]).reshape(-1, 2, 2)
    m = len(states_all)
    edges = np.column_stack([np.arange(m - 1), np.arange(1, m)]) if m > 1 else np.zeros((0, 2), np.int64)
    camera = np.ones(m, dtype=bool)
    if len(regions) and len(ext):
        in_reg = np.zeros(len(ext), dtype=bool)
        for poly in regions:
            in_reg |= points_in_convex_polygon(ext[:, :2], poly)
        camera[len(kept):] = ~in_reg
        if in_reg.any():
            warnings.append(f"{int(in_reg.sum())} extension node(s) fall inside a featureless "
                            "region and take no camera links")
    links, sigma = predicted_camera_links(states_all, model, camera)
    graph = PoseGraph(states_all, edges, odo_cov, compass, links, sigma)
    way_xy, way_cam, way_seg = _waypoints(pos, mask, removed, pattern, ext[:, :2], verts, d * budget)
    path = float(legs.sum()) + (path_length(np.vstack([pos[-1:], ext[:, :2]])) if len(ext) else 0.0)
    return Replan(graph, source_all, camera, removed, pattern,
                  np.array(way_xy, dtype=float).reshape(-1, 2), np.array(way_cam, dtype=bool),
                  way_seg, path, warnings)


def _waypoints(pos: np.ndarray, mask: np.ndarray, removed: np.ndarray, pattern: SurveyPattern,
               ext_xy: np.ndarray, verts: np.ndarray,
               ext_length_m: float) -> tuple[list[np.ndarray], list[bool], list[str]]:
    """Waypoints of the re-plan: flown trackline ends, camera off / on where removed runs
    begin / end, the end of the flown track, then the extension's turns. The camera flag
    holds from a waypoint to the next one."""
    n = len(pos)
    keys = {0, n - 1} if n else set()
    for a0, b0 in pattern.lines:
        keys |= {int(a0), int(b0)}
    if len(removed):
        run_start = np.concatenate([[True], np.diff(removed) > 1])
        run_stop = np.concatenate([np.diff(removed) > 1, [True]])
        keys |= set(int(k) for k in removed[run_start])
        keys |= set(int(k) + 1 for k in removed[run_stop] if k + 1 < n)
    order = sorted(keys)
    way_xy = [pos[k] for k in order]
    way_cam = [bool(not mask[k]) for k in order]
    way_seg = ["flown"] * len(order)
    if len(ext_xy):
        if mask[n - 1]:
            way_xy.append(ext_xy[0])       # camera back on at the first extension node
            way_cam.append(True)
            way_seg.append("extension")
        for v, s in zip(verts[1:], arc_length(verts)[1:]):
            if s >= ext_length_m - 1e-9:
                break
            if np.linalg.norm(v - way_xy[-1]) < 1e-6:
                continue
            way_xy.append(v)
            way_cam.append(True)
            way_seg.append("extension")
        way_xy.append(ext_xy[-1])
        way_cam.append(True)
        way_seg.append("extension")
    return way_xy, way_cam, way_seg


def cross_track(positions: np.ndarray, links: np.ndarray, min_path_m: float) -> np.ndarray:
    """(k,) bool: links joining nodes more than `min_path_m` metres apart ALONG the path
    (i.e. not along-track neighbours: links across tracklines or loop closures)."""
    s = arc_length(positions)
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.abs(s[links[:, 1]] - s[links[:, 0]]) > min_path_m
