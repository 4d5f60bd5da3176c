"""Featureless nodes (density below a threshold) and their grouping into regions."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from crlb.geometry import oriented_box

from .pairs import candidate_pairs

#: Default relative threshold: featureless below this fraction of the mission's reference density.
DEFAULT_RELATIVE = 0.5
#: Quantile of the readable images' densities used as the mission's reference ("well textured").
DEFAULT_QUANTILE = 0.9
#: Absolute floor of the relative threshold (density score units).
DEFAULT_FLOOR = 0.05


def featureless_nodes(density: np.ndarray, threshold: float | None = None,
                      relative: float = DEFAULT_RELATIVE, quantile: float = DEFAULT_QUANTILE,
                      floor: float = DEFAULT_FLOOR,
                      valid: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """(mask, threshold_used): nodes whose density score is below the threshold.

    threshold : absolute threshold in density-score units (`--featureless-threshold`);
        when None it is relative to the mission:
        max(relative * quantile_q(density of valid nodes), floor).
    The reference is an upper quantile, not the median, so it stays a "textured image"
    value when most of the mission is featureless (up to 1 - q of it may be textured);
    `floor` keeps a mission that is featureless throughout from calling half its images
    textured. With the default 0.5 and the density score (fraction of the image area with
    texture), a node is featureless when less than about half its image holds the texture
    typical of the mission, which for a straight edge of a featureless patch is when the
    image centre is over the patch. Blur and turbidity that halve the keypoints of a
    textured image do not flag it (the score saturates per cell).
    valid : (n,) bool, nodes whose image was read; others are not used for the reference
        (their density is 0, so they are featureless).
    """
    d = np.nan_to_num(np.asarray(density, dtype=float).reshape(-1), nan=0.0)
    if threshold is not None:
        thr = float(threshold)
        if not np.isfinite(thr) or thr < 0:
            raise ValueError(f"featureless threshold must be finite and >= 0, got {threshold!r}")
    else:
        if not (0 < relative <= 1 and 0 < quantile <= 1):
            raise ValueError("relative and quantile must be in (0, 1]")
        ref_set = d if valid is None else d[np.asarray(valid, bool).reshape(-1)]
        ref = float(np.quantile(ref_set, quantile)) if ref_set.size else 0.0
        thr = max(relative * ref, float(floor))
    return d < thr, thr


@dataclass(frozen=True)
class Region:
    """A connected group of featureless nodes.

    nodes : (m,) int node indices, ascending.
    bbox_m : (x0, y0, x1, y1) ENU metres: axis-aligned bounding box of the nodes' positions
        (image centres), padded by `pad_m`.
    outline_m : (4, 2) ENU metres, counter-clockwise: the box around the nodes aligned with
        the survey's trackline axis (on a diagonal track the axis-aligned box is mostly seabed
        that was never seen), each node standing for the cell it samples (half a node spacing
        along the axis, half a trackline spacing across it). The axis-aligned box if no axis
        is given.
    """

    nodes: np.ndarray
    bbox_m: tuple[float, float, float, float]
    outline_m: np.ndarray

    @property
    def size(self) -> int:
        return int(len(self.nodes))


def featureless_regions(positions: np.ndarray, mask: np.ndarray, link_radius_m: float,
                        min_nodes: int = 2, pad_m: float = 0.0, axis: np.ndarray | None = None,
                        cell_m: tuple[float, float] = (0.0, 0.0)) -> list[Region]:
    """Group featureless nodes into regions: connected components of the graph joining
    featureless nodes closer than link_radius_m (metres; e.g. C_thresh, so consecutive
    nodes of a run and neighbouring tracklines join). Regions with fewer than min_nodes
    nodes are dropped (min_nodes=1 keeps singletons). Sorted by their smallest node index.

    axis : (2,) trackline direction of the survey for the outlines (None: axis-aligned).
    cell_m : (along, across) size of the seabed cell each node samples, metres (the node
        spacing d and the trackline spacing h); outlines are padded by half of it.
    """
    pos = np.asarray(positions, dtype=float)[:, :2]
    m = np.asarray(mask, bool).reshape(-1)
    if len(m) != len(pos):
        raise ValueError(f"mask has {len(m)} entries for {len(pos)} positions")
    idx = np.flatnonzero(m & np.all(np.isfinite(pos), axis=1))
    if len(idx) == 0:
        return []
    pairs = candidate_pairs(pos[idx], link_radius_m)
    k = len(idx)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(k, k))
    _, labels = connected_components(adj, directed=False)
    regions = []
    for lab in np.unique(labels):
        members = idx[labels == lab]
        if len(members) < max(1, int(min_nodes)):
            continue
        p = pos[members]
        lo, hi = p.min(axis=0) - pad_m, p.max(axis=0) + pad_m
        a = np.array([1.0, 0.0]) if axis is None else np.asarray(axis, dtype=float)
        outline = oriented_box(p, a, pad_m)
        along = a / np.linalg.norm(a)
        du, dv = 0.5 * cell_m[0] * along, 0.5 * cell_m[1] * np.array([-along[1], along[0]])
        outline = outline + np.array([-du - dv, du - dv, du + dv, -du + dv])
        regions.append(Region(np.sort(members), (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
                              outline))
    regions.sort(key=lambda r: int(r.nodes[0]))
    return regions
