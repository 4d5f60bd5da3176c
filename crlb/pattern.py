"""The survey pattern of a flown track: trackline axis, length L, spacing h and node
spacing d, estimated from node positions (paper §III.B needs it to spend a saved node
budget on the same pattern).

Positions are in a local world frame (ENU, metres); angles in radians or degrees as named.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Steps within this angle of the trackline axis count as on a trackline.
LINE_ANGLE_DEG = 35.0


@dataclass(frozen=True)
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


