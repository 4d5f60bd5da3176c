"""Re-plan a flown survey around its featureless regions (paper §III.B, DESIGN.md §6).

Numbers only (numpy + crlb): no files, images or viewers.

1. The camera nodes in featureless regions are removed. The vehicle still flies
   through them, so the odometry of the removed legs is merged: the kept nodes on
   either side are joined by one odometry edge whose covariance is the sum of the
   merged legs' covariances (independent increments add).
2. The saved node budget is spent extending the survey with the same pattern,
   estimated from the flown track: trackline direction (principal axis of the
   step vectors), trackline extent, cross-track spacing h and along-track node
   spacing d. Nodes are spaced d along the whole extension path, turn legs
   included, as in the paper's plans. A track that is not a boustrophedon is
   extended straight along its last leg, and the result says so.
3. Camera links of the re-planned survey are the predicted ones (every pair of
   imaging nodes closer than C_thresh, noise sigma(r / C_thresh)); none touch a
   node inside a featureless region.

All positions are in the flown graph's local world frame (ENU, metres); headings
are yaw in radians, counter-clockwise from east.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crlb import PoseGraph, SensorModel, predicted_links

#: Steps within this angle of the trackline axis count as on a trackline.
LINE_ANGLE_DEG = 35.0


@dataclass
class SurveyPattern:
    """Survey pattern estimated from a track (local ENU, metres).

    kind: "boustrophedon" or "last-leg" (not a lawnmower: extended straight).
    axis: (2,) unit vector along the tracklines; cross: (2,) unit vector in
    which successive tracklines advance. u_range: (lo, hi) extent of the
    tracklines along `axis` (metres, projected coordinate u = p . axis).
    line_length_m (L), spacing_h_m (h), spacing_d_m (d): metres.
    lines: list of (first_node, last_node) index pairs of the detected tracklines.
    """

    kind: str
    axis: np.ndarray
    cross: np.ndarray
    u_range: tuple[float, float]
    line_length_m: float
    spacing_h_m: float
    spacing_d_m: float
    lines: list[tuple[int, int]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "axis": [float(v) for v in self.axis],
                "cross": [float(v) for v in self.cross],
                "line_length_m": float(self.line_length_m), "spacing_h_m": float(self.spacing_h_m),
                "spacing_d_m": float(self.spacing_d_m), "tracklines": len(self.lines),
                "notes": list(self.notes)}


@dataclass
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


# --------------------------------------------------------------------------- pattern

def _runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """(label, start, stop) runs of equal labels (stop exclusive)."""
    if len(labels) == 0:
        return []
    change = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(labels)]])
    return [(int(labels[a]), int(a), int(b)) for a, b in zip(starts, stops)]


def _last_leg_pattern(pos: np.ndarray, d: float, note: str) -> SurveyPattern:
    k = max(1, min(len(pos) - 1, 10))
    step = pos[-1] - pos[-1 - k] if len(pos) > 1 else np.array([1.0, 0.0])
    norm = float(np.linalg.norm(step))
    axis = step / norm if norm > 0 else np.array([1.0, 0.0])
    cross = np.array([-axis[1], axis[0]])
    u = pos @ axis
    return SurveyPattern("last-leg", axis, cross, (float(u.min()), float(u.max())),
                         float(u.max() - u.min()), 0.0, d, [], [note])


def estimate_pattern(positions: np.ndarray, *, line_angle_deg: float = LINE_ANGLE_DEG,
                     min_line_fraction: float = 0.4) -> SurveyPattern:
    """Estimate the survey pattern of a track of node positions (n, 2), metres.

    The trackline axis is the principal axis of the step vectors weighted by
    their length (turn legs are short, so the tracklines dominate; unlike PCA
    of the positions this also works when the survey is wider than long).
    Steps are classified as along +axis, along -axis or turning using a
    smoothed direction (positions +-2 nodes apart), and runs along the axis at
    least `min_line_fraction` of the longest run's length are tracklines.
    A boustrophedon needs at least two tracklines alternating in direction with
    a consistent spacing; otherwise the "last-leg" pattern is returned.
    """
    pos = np.asarray(positions, dtype=float)[:, :2]
    n = len(pos)
    steps = np.diff(pos, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    moving = lengths > 1e-9
    d = float(np.median(lengths[moving])) if moving.any() else 0.0
    if n < 6 or not moving.any():
        return _last_leg_pattern(pos, d, "track too short to estimate a pattern")
    # Principal axis of the step vectors: eigenvector of sum(s s^T / |s|) (length-weighted).
    s = steps[moving]
    w = 1.0 / np.linalg.norm(s, axis=1)
    scatter = (s * w[:, None]).T @ s
    evals, evecs = np.linalg.eigh(scatter)
    axis = evecs[:, -1]
    # Smoothed step directions (robust to jitter of single dead-reckoned steps).
    k = 2
    idx = np.arange(n - 1)
    a = pos[np.minimum(idx + 1 + k - 1, n - 1)] - pos[np.maximum(idx - k + 1, 0)]
    an = np.linalg.norm(a, axis=1)
    cosang = np.where(an > 0, (a @ axis) / np.maximum(an, 1e-300), 0.0)
    c = np.cos(np.deg2rad(line_angle_deg))
    labels = np.where(cosang > c, 1, np.where(cosang < -c, -1, 0))
    u = pos @ axis
    runs = [(lab, a0, b0) for lab, a0, b0 in _runs(labels) if lab != 0]
    if not runs:
        return _last_leg_pattern(pos, d, "no straight tracklines found")
    extent = np.array([abs(u[b0] - u[a0]) for _, a0, b0 in runs])
    keep = extent >= min_line_fraction * extent.max()
    lines = [(lab, a0, b0) for (lab, a0, b0), ok in zip(runs, keep) if ok]
    signs = np.array([lab for lab, _, _ in lines])
    if len(lines) < 2:
        return _last_leg_pattern(pos, d, "a single trackline: not a boustrophedon")
    if np.any(signs[1:] == signs[:-1]):
        return _last_leg_pattern(pos, d, "tracklines do not alternate in direction: "
                                 "not a boustrophedon")
    cross = np.array([-axis[1], axis[0]])
    for _, a0, b0 in lines:   # tracklines are straight: no arcs or spirals
        uu, vl = u[a0:b0 + 1], pos[a0:b0 + 1] @ cross
        ext = float(np.ptp(uu))
        if len(uu) >= 3 and ext > 0:
            slope, icpt = np.polyfit(uu, vl, 1)
            resid = np.abs(vl - (slope * uu + icpt)).max()
            if resid > 0.05 * ext or abs(slope) > np.tan(np.deg2rad(15.0)):
                return _last_leg_pattern(pos, d, "tracklines are not straight: not a boustrophedon")
    v_centres = np.array([np.median(pos[a0:b0 + 1] @ cross) for _, a0, b0 in lines])
    dv = np.diff(v_centres)
    h = float(np.median(np.abs(dv)))
    if h <= 0 or np.any(np.sign(dv) != np.sign(dv[0])) or \
            (len(dv) > 1 and np.max(np.abs(np.abs(dv) - h)) > 0.5 * h):
        return _last_leg_pattern(pos, d, "tracklines are not evenly spaced in one direction: "
                                 "not a boustrophedon")
    cross = cross * np.sign(dv[0])
    # The smoothed classification trims a few nodes at each line end: widen each
    # run to the neighbouring nodes that still lie on the line (within h/4 of it).
    vv = pos @ (cross * np.sign(dv[0]))
    widened = []
    for (lab, a0, b0), vc in zip(lines, v_centres):
        a1, b1 = a0, b0
        while a1 > 0 and abs(vv[a1 - 1] - vc) < 0.25 * h and (u[a1] - u[a1 - 1]) * lab > 0:
            a1 -= 1
        while b1 < n - 1 and abs(vv[b1 + 1] - vc) < 0.25 * h and (u[b1 + 1] - u[b1]) * lab > 0:
            b1 += 1
        widened.append((lab, a1, b1))
    lines = widened
    lo = float(np.median([min(u[a0], u[b0]) for _, a0, b0 in lines]))
    hi = float(np.median([max(u[a0], u[b0]) for _, a0, b0 in lines]))
    line_steps = np.concatenate([lengths[a0:b0] for _, a0, b0 in lines])
    line_steps = line_steps[line_steps > 1e-9]
    d_line = float(np.median(line_steps)) if len(line_steps) else d
    return SurveyPattern("boustrophedon", axis, cross, (lo, hi), hi - lo, h, d_line,
                         [(a0, b0) for _, a0, b0 in lines])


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
    pts = []
    v, sgn = last_v, last_sign
    u_end = hi if sgn > 0 else lo
    pts.append(u_end * ax + v * cr)
    total = 0.0
    while total < needed_m + 2 * (L + h):
        v += h
        pts.append(u_end * ax + v * cr)
        sgn = -sgn
        u_end = hi if sgn > 0 else lo
        pts.append(u_end * ax + v * cr)
        total += L + h
    pts = np.array(pts)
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


def _sample_polyline(verts: np.ndarray, spacing: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """`count` points (and segment yaws) every `spacing` metres along `verts`, after verts[0]."""
    seg = np.diff(verts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    ok = seg_len > 1e-12
    seg, seg_len, starts = seg[ok], seg_len[ok], verts[:-1][ok]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = spacing * np.arange(1, count + 1)
    s = np.minimum(s, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[k]) / seg_len[k]
    pts = starts[k] + t[:, None] * seg[k]
    yaw = np.arctan2(seg[k, 1], seg[k, 0])
    return pts, yaw


def _in_regions(xy: np.ndarray, regions_bbox: list) -> np.ndarray:
    inside = np.zeros(len(xy), dtype=bool)
    for x0, y0, x1, y1 in regions_bbox:
        inside |= (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    return inside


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


def replan(flown: PoseGraph, featureless: np.ndarray, model: SensorModel, *,
           regions_bbox: list | None = None, pattern: SurveyPattern | None = None) -> Replan:
    """Re-plan `flown` without its featureless camera nodes, re-using the node budget.

    Parameters
    ----------
    flown : the flown PoseGraph (states in local ENU metres / radians, odometry
        between consecutive nodes). Its camera links are not used.
    featureless : (n,) bool, nodes whose images are featureless; these are removed
        (node 0, the anchor of the gauge, is always kept).
    model : SensorModel (c_thresh, camera sigma law, compass noise).
    regions_bbox : optional [x0, y0, x1, y1] boxes (metres) of featureless regions;
        extension nodes falling inside one take no image either.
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

    # Odometry of the kept part: merge the legs across removed nodes (covariances add).
    edge_cov = {(int(i), int(j)): c for (i, j), c in zip(flown.odometry_edges, flown.odometry_cov)}
    legs = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    rate = odometry_rate(flown)
    if not np.isfinite(rate):
        rate = model.sigma_v ** 2 * model.dvl_period / model.speed
    k_edges, k_cov = [], []
    for a, b in zip(kept[:-1], kept[1:]):
        cov = np.zeros((2, 2))
        for i in range(a, b):
            c = edge_cov.get((i, i + 1))
            cov += c if c is not None else rate * legs[i] * np.eye(2)
        k_edges.append((len(k_edges), len(k_edges) + 1))
        k_cov.append(cov)
    states = [flown.states[kept]]
    compass = [flown.compass_sigma[kept]]
    source = [kept]

    # Extension: continue the pattern from the last flown position.
    d = pattern.spacing_d_m if pattern.spacing_d_m > 0 else float(np.median(legs)) if len(legs) else 0.1
    ext_xy = np.zeros((0, 2))
    ext_yaw = np.zeros(0)
    verts = np.zeros((0, 2))
    if budget > 0 and n > 0:
        if pattern.kind == "boustrophedon":
            a0, b0 = pattern.lines[-1]
            last_sign = 1 if (pos[b0] - pos[a0]) @ pattern.axis > 0 else -1
            last_v = float(np.median(pos[a0:b0 + 1] @ pattern.cross))
        else:
            last_sign, last_v = 1, float(pos[-1] @ pattern.cross)
        verts = _extension_polyline(pattern, pos[-1], last_sign, last_v, d * budget)
        ext_xy, ext_yaw = _sample_polyline(verts, d, budget)
        prev_xy = pos[-1]
        for p in ext_xy:
            leg = float(np.linalg.norm(p - prev_xy))
            k_edges.append((len(k_edges), len(k_edges) + 1))
            k_cov.append(rate * leg * np.eye(2))
            prev_xy = p
        finite = flown.compass_sigma[np.isfinite(flown.compass_sigma)]
        sig_h = float(np.median(finite)) if len(finite) else model.sigma_h
        states.append(np.column_stack([ext_xy, ext_yaw]))
        compass.append(np.full(budget, sig_h))
        source.append(np.full(budget, -1, dtype=np.int64))
        # The last kept node might not be the last flown node: the leg to the first
        # extension node starts from the end of the flown path, which it flies through.
        if len(kept) and kept[-1] != n - 1:
            extra = np.zeros((2, 2))
            for i in range(kept[-1], n - 1):
                c = edge_cov.get((i, i + 1))
                extra += c if c is not None else rate * legs[i] * np.eye(2)
            k_cov[len(kept) - 1] = k_cov[len(kept) - 1] + extra
    states_all = np.vstack(states)
    source_all = np.concatenate(source).astype(np.int64)
    camera = np.ones(len(states_all), dtype=bool)
    if regions_bbox:
        in_reg = _in_regions(ext_xy, regions_bbox)
        camera[len(kept):] = ~in_reg
        if in_reg.any():
            warnings.append(f"{int(in_reg.sum())} extension node(s) fall inside a featureless "
                            "region and take no camera links")
    cam_nodes = np.flatnonzero(camera)
    links = cam_nodes[predicted_links(states_all[cam_nodes, :2], model.c_thresh)] \
        if len(cam_nodes) > 1 else np.zeros((0, 2), dtype=np.int64)
    r = np.linalg.norm(states_all[links[:, 1], :2] - states_all[links[:, 0], :2], axis=1)
    graph = PoseGraph(states_all, np.array(k_edges, dtype=np.int64).reshape(-1, 2),
                      np.array(k_cov).reshape(-1, 2, 2), np.concatenate(compass), links,
                      model.camera_sigma(r))

    # Waypoints: flown trackline ends, camera off / on where removed runs begin / end, the
    # end of the flown track, then the extension's turns. The camera flag holds from a
    # waypoint to the next one.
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
    if budget > 0 and len(ext_xy) and n and mask[n - 1]:
        way_xy.append(ext_xy[0])       # camera back on at the first extension node
        way_cam.append(True)
        way_seg.append("extension")
    if budget > 0 and len(ext_xy):
        s_end = d * budget
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(verts, axis=0), axis=1))])
        for v, s in zip(verts[1:], cum[1:]):
            if s >= s_end - 1e-9:
                break
            if np.linalg.norm(v - way_xy[-1]) < 1e-6:
                continue
            way_xy.append(v)
            way_cam.append(True)
            way_seg.append("extension")
        way_xy.append(ext_xy[-1])
        way_cam.append(True)
        way_seg.append("extension")
    path = float(legs.sum()) + (float(np.linalg.norm(np.diff(np.vstack([pos[-1:], ext_xy]), axis=0),
                                                     axis=1).sum()) if len(ext_xy) else 0.0)
    return Replan(graph, source_all, camera, removed, pattern,
                  np.array(way_xy, dtype=float).reshape(-1, 2), np.array(way_cam, dtype=bool),
                  way_seg, path, warnings)


def with_predicted_links(graph: PoseGraph, model: SensorModel) -> PoseGraph:
    """`graph` with its camera links replaced by all predicted ones (r < C_thresh)."""
    links = predicted_links(graph.positions, model.c_thresh)
    r = np.linalg.norm(graph.positions[links[:, 1]] - graph.positions[links[:, 0]], axis=1)
    return graph.with_camera_links(links, model.camera_sigma(r))


def cross_track(positions: np.ndarray, links: np.ndarray, min_path_m: float) -> np.ndarray:
    """(k,) bool: links joining nodes more than `min_path_m` metres apart ALONG the path
    (i.e. not along-track neighbours: links across tracklines or loop closures)."""
    p = np.asarray(positions, dtype=float)[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.abs(s[links[:, 1]] - s[links[:, 0]]) > min_path_m
