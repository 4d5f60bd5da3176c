"""Uncertainty and coverage metrics of a pose graph (paper §II.D; docs/model.md).

Uncertainty: per node, the 2x2 xy block S_xy of S = J^-1 (`crlb.marginals`).
Coverage: the area of the union of the circular camera footprints, for any
trajectory (flown, re-planned or planned). The boustrophedon-plan area of the
paper, L * h * (k - 1), lives in `crlb.survey` (PLAN_AREA_DEFINITION).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .fisher import fisher_blocks
from .graph import PoseGraph
from .marginals import handed_block_covariances
from .sensors import SensorModel

METRIC_DEFINITION = ("std_m = sqrt(largest eigenvalue of the node's 2x2 xy covariance block of "
                     "J^-1): the 1-sigma semi-major axis, metres; max_std_m is its maximum over nodes. "
                     "det_std_m = det(S_xy)^(1/4), the paper's determinant reading.")

FOOTPRINT_AREA_DEFINITION = ("area_m2 = area of the union of the circular camera footprints (diameter "
                   "C_thresh = 2 z tan(FOV/2), centred on every camera node), exact up to rounding "
                   "(boundary-arc integration, no rasterisation), m^2")


def xy_std(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-node (std_m, det_std_m) from (n, 3, 3) or (n, 2, 2) covariance blocks, metres."""
    S = np.asarray(cov)[:, :2, :2]
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    eig = np.linalg.eigvalsh(S)
    std = np.sqrt(np.maximum(eig[:, -1], 0.0))
    det = np.maximum(np.linalg.det(S), 0.0)
    return std, det ** 0.25


def footprint_union_area(positions: np.ndarray, diameter: float) -> float:
    """Area (m^2) of the union of discs of `diameter` metres centred on `positions` (n, 2+).

    Exact method (see FOOTPRINT_AREA_DEFINITION): by Green's theorem the area is the sum, over
    the boundary arcs of the union, of 1/2 * closed-integral (x dy - y dx). A disc's
    boundary arc is on the union boundary where no other disc covers it; disc j
    covers the arc of disc i within arccos(r_ij / diameter) of the direction to j.
    Neighbours come from a KD-tree, the interval unions from one sort, so 100,000
    nodes take about a second. Coincident centres count once.
    """
    from scipy.spatial import cKDTree

    if not np.isfinite(diameter) or diameter < 0:
        raise ValueError(f"footprint diameter must be finite and >= 0, got {diameter!r}")
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"positions must be (n, 2) or (n, 3), got shape {p.shape}")
    p = p[:, :2]
    if not np.all(np.isfinite(p)):
        raise ValueError("positions hold non-finite values")
    if len(p) == 0 or diameter == 0:
        return 0.0
    p = np.unique(p, axis=0)
    p = p - p.mean(axis=0)                  # keep the Green's-theorem sums well scaled
    r = 0.5 * diameter
    n = len(p)
    pairs = cKDTree(p).query_pairs(diameter, output_type="ndarray")
    if len(pairs):
        i = np.concatenate([pairs[:, 0], pairs[:, 1]])
        j = np.concatenate([pairs[:, 1], pairs[:, 0]])
        v = p[j] - p[i]
        dist = np.hypot(v[:, 0], v[:, 1])
        ok = dist < diameter                 # tangent discs do not overlap
        i, v, dist = i[ok], v[ok], dist[ok]
        half = np.arccos(dist / diameter)    # (0, pi/2]
        two_pi = 2.0 * np.pi
        s = np.mod(np.arctan2(v[:, 1], v[:, 0]) - half, two_pi)
        e = s + 2.0 * half
        wrap = e > two_pi                    # split arcs crossing angle 0
        i = np.concatenate([i, i[wrap]])
        s = np.concatenate([s, np.zeros(wrap.sum())])
        e = np.concatenate([np.minimum(e, two_pi), e[wrap] - two_pi])
    else:
        i = np.zeros(0, dtype=np.int64)
        s = e = np.zeros(0)
    # Per disc, the union of covered intervals; gaps are the boundary arcs.
    order = np.lexsort((s, i))
    i, s, e = i[order], s[order], e[order]
    offset = 8.0 * i                         # > 2 pi apart: one running max serves all discs
    reach = np.maximum.accumulate(e + offset) - offset if len(e) else e
    first = np.r_[True, i[1:] != i[:-1]] if len(i) else np.zeros(0, dtype=bool)
    last = np.r_[i[1:] != i[:-1], True] if len(i) else np.zeros(0, dtype=bool)
    # gap before each interval: from the previous reach (or 0 for the first) to its start
    prev = np.where(first, 0.0, np.r_[0.0, reach[:-1]])
    gap = s > prev
    arc_i = [i[gap], i[last]]
    arc_a = [prev[gap], reach[last]]
    arc_b = [s[gap], np.full(last.sum(), 2.0 * np.pi)]
    covered = np.zeros(n, dtype=bool)
    covered[i] = True
    free = np.flatnonzero(~covered)          # discs touching no other: whole circle
    ti = np.concatenate(arc_i + [free])
    ta = np.concatenate(arc_a + [np.zeros(len(free))])
    tb = np.concatenate(arc_b + [np.full(len(free), 2.0 * np.pi)])
    keep = tb > ta
    ti, ta, tb = ti[keep], ta[keep], tb[keep]
    cx, cy = p[ti, 0], p[ti, 1]
    area = 0.5 * np.sum(r * r * (tb - ta) + r * cx * (np.sin(tb) - np.sin(ta))
                        - r * cy * (np.cos(tb) - np.cos(ta)))
    return float(area)


@dataclass
class Evaluation:
    """CRLB metrics of one pose graph.

    cov: (n, 3, 3) node covariance blocks (m^2, m*rad, rad^2); std_m, det_std_m: (n,)
    metres (see METRIC_DEFINITION). `area_m2` (see FOOTPRINT_AREA_DEFINITION) is computed on
    first use from `camera_positions` and `footprint_m` (C_thresh).
    """

    cov: np.ndarray
    std_m: np.ndarray
    det_std_m: np.ndarray
    camera_positions: np.ndarray | None = field(default=None, repr=False)
    footprint_m: float = float("nan")

    @property
    def max_std_m(self) -> float:
        return float(self.std_m.max())

    @property
    def mean_std_m(self) -> float:
        return float(self.std_m.mean())

    @property
    def max_det_std_m(self) -> float:
        return float(self.det_std_m.max())

    @cached_property
    def area_m2(self) -> float:
        """Coverage area, m^2 (FOOTPRINT_AREA_DEFINITION); nan if no camera positions were given."""
        if self.camera_positions is None or not np.isfinite(self.footprint_m):
            return float("nan")
        return footprint_union_area(self.camera_positions, self.footprint_m)

    @property
    def area_definition(self) -> str:
        return FOOTPRINT_AREA_DEFINITION


def evaluate(graph: PoseGraph, model: SensorModel,
             camera_mask: np.ndarray | None = None, headings: bool = True) -> Evaluation:
    """CRLB of `graph`: node covariances, xy standard deviations and coverage area.

    `camera_mask` (n,) bool marks the nodes that took an image (default: all); the
    coverage area is that of their footprints (diameter model.c_thresh).
    headings=False may skip the heading variances (NaN in `cov`) where they
    decouple from the positions; the xy metrics are unchanged.
    """
    # blocks freed early; symmetric by construction (their lower blocks are the upper ones transposed)
    cov = handed_block_covariances(list(fisher_blocks(graph, model)), headings=headings, check_symmetry=False)
    std, det_std = xy_std(cov)
    pos = graph.positions if camera_mask is None else graph.positions[np.asarray(camera_mask, bool)]
    return Evaluation(cov, std, det_std, camera_positions=pos, footprint_m=model.c_thresh)
