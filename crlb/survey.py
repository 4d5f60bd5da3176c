"""Boustrophedon survey plans (paper Fig. 1; docs/model.md).

A boustrophedon ("lawn-mower") survey flies tracklines of length L, spaced h
apart, joined by turn legs of length h. Nodes (camera images) are spaced d
along the *whole* path, turn legs included, so the node count fixes the path
length (n - 1) d. Everything here is geometry: metres and radians in a local
ENU frame (x east, y north, theta = yaw counter-clockwise from east).

Normalised mode takes d, h and L in units of the scene depth z (the paper's
Fig. 5/6 axes): they are multiplied by z before the geometry is built, so the
returned states are always in metres.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

PLAN_AREA_DEFINITION = ("boustrophedon coverage area = L * h * (k - 1), with trackline length L, "
                   "trackline spacing h and k = ((n - 1) d + h) / (L + h) the fractional number of "
                   "tracklines flown by n nodes spaced d along the path (turn legs included); "
                   "paper §II.D / Table I")

Side = Literal["left", "right"]


def _check_positive(**values: float) -> None:
    for name, v in values.items():
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be positive and finite, got {v!r}")


def resolve_line_length(d: float, h: float, nodes: int, line_length: float | None = None,
                        width: float | None = None) -> float:
    """Trackline length L (same units as d, h) from either L or the survey width.

    The survey width W is the cross-track extent h (k - 1) of the tracklines, so
    that the covered area is L * W. Given W, L solves
    k = ((n - 1) d + h) / (L + h) = W / h + 1.
    """
    if (line_length is None) == (width is None):
        raise ValueError("give exactly one of line_length and width")
    if line_length is not None:
        _check_positive(line_length=line_length)
        return float(line_length)
    assert width is not None
    _check_positive(width=width)
    k = width / h + 1.0
    L = ((nodes - 1) * d + h) / k - h
    if L <= 0:
        raise ValueError(f"a survey {width!r} wide cannot be flown with {nodes} nodes at d={d!r}, "
                         f"h={h!r}: the path is too short for one trackline per spacing")
    return float(L)


def plan_area(d: float, h: float, nodes: int, line_length: float) -> float:
    """Coverage area L * h * (k - 1) of a boustrophedon plan (units of d squared).

    k = ((n - 1) d + h) / (L + h) is the fractional number of tracklines
    (gives the paper's Table I areas to 0.2%). See PLAN_AREA_DEFINITION.
    A path shorter than one trackline (k < 1) covers no area by this definition: 0.
    """
    _check_positive(d=d, h=h, line_length=line_length)
    if nodes < 2:
        raise ValueError(f"nodes must be at least 2, got {nodes!r}")
    k = ((nodes - 1) * d + h) / (line_length + h)
    return float(line_length * h * max(k - 1.0, 0.0))


def boustrophedon_waypoints(h: float, line_length: float, n_lines: int,
                            start: tuple[float, float] = (0.0, 0.0), heading: float = 0.0,
                            side: Side = "left") -> np.ndarray:
    """(2 * n_lines, 2) turn points of `n_lines` whole tracklines, metres (ENU).

    The first trackline starts at `start` and runs along `heading` (rad, ENU
    yaw); each next trackline is h further to the `side` of the first and runs
    the other way. Rows are [start of line 0, end of line 0, start of line 1, ...]
    so consecutive rows alternate trackline and turn leg. Use this to write
    waypoints, or to extend a survey with more tracklines of the same pattern
    (pass the next line's start point and the same heading, flipping it when the
    next line runs backwards).
    """
    _check_positive(h=h, line_length=line_length)
    if n_lines < 1:
        raise ValueError(f"n_lines must be at least 1, got {n_lines!r}")
    along = np.array([np.cos(heading), np.sin(heading)])
    across = np.array([-along[1], along[0]]) * (1.0 if side == "left" else -1.0)
    i = np.arange(n_lines)
    a0 = np.where(i % 2 == 0, 0.0, line_length)            # backwards on odd lines
    a1 = line_length - a0
    c = i * h
    pts = np.empty((2 * n_lines, 2))
    pts[0::2] = a0[:, None] * along + c[:, None] * across
    pts[1::2] = a1[:, None] * along + c[:, None] * across
    return pts + np.asarray(start, dtype=float)


def sample_path(waypoints: np.ndarray, d: float, nodes: int, offset: float = 0.0) -> np.ndarray:
    """(nodes, 3) states [x, y, theta] every d metres along a polyline.

    Node i sits at arc length offset + i * d from the first waypoint; theta is
    the direction of the segment it lies on (a node exactly on a corner takes
    the heading of the segment leaving it). The polyline is extended along its
    last segment if it is shorter than the nodes need.
    """
    w = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if len(w) < 2:
        raise ValueError("a path needs at least two waypoints")
    _check_positive(d=d)
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 0
    seg, seg_len, w0 = seg[keep], seg_len[keep], w[:-1][keep]
    if len(seg) == 0:
        raise ValueError("the path has zero length")
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = offset + d * np.arange(nodes)
    # Small tolerance so rounding at a corner does not put a node on the wrong leg.
    k = np.searchsorted(cum, s + 1e-9 * max(1.0, cum[-1]), side="right") - 1
    k = np.clip(k, 0, len(seg) - 1)
    t = s - cum[k]
    u = seg[k] / seg_len[k, None]
    xy = w0[k] + t[:, None] * u
    theta = np.arctan2(u[:, 1], u[:, 0])
    return np.column_stack([xy, theta])


def boustrophedon(d: float, h: float, nodes: int, line_length: float | None = None,
                  width: float | None = None, start: tuple[float, float] = (0.0, 0.0),
                  heading: float = 0.0, normalised: bool = False, scene_depth: float = 1.5,
                  side: Side = "left") -> np.ndarray:
    """(nodes, 3) node states [x, y, theta] of a boustrophedon plan (ENU, m, rad).

    Parameters
    ----------
    d : along-path node spacing (turn legs included), m (or scene depths).
    h : cross-track trackline spacing = turn leg length, m (or scene depths).
    nodes : node count n >= 2.
    line_length : trackline length L, m (or scene depths); or give `width`, the
        cross-track extent h (k - 1) of the survey (see resolve_line_length).
    start : first node's position, m (never scaled).
    heading : direction of the first trackline, rad (ENU yaw).
    normalised : d, h, L, width are in units of `scene_depth` (paper Fig. 5).
    scene_depth : z, m; used only when `normalised`.
    side : which side of the first trackline the survey grows to.
    """
    if int(nodes) != nodes or nodes < 2:
        raise ValueError(f"nodes must be an integer of at least 2, got {nodes!r}")
    nodes = int(nodes)
    _check_positive(d=d, h=h)
    if normalised:
        _check_positive(scene_depth=scene_depth)
        z = float(scene_depth)
        d, h = d * z, h * z
        line_length = None if line_length is None else line_length * z
        width = None if width is None else width * z
    L = resolve_line_length(d, h, nodes, line_length, width)
    path = (nodes - 1) * d
    # One line more than the path reaches, so a path ending inside a turn leg still turns.
    n_lines = int(np.floor(path / (L + h))) + 2
    wp = boustrophedon_waypoints(h, L, n_lines, start, heading, side)
    return sample_path(wp, d, nodes)


def extend_boustrophedon(d: float, h: float, nodes: int, extra_nodes: int,
                         line_length: float, **kwargs: object) -> np.ndarray:
    """(extra_nodes, 3) states that continue a `nodes`-node boustrophedon plan.

    The extension keeps the pattern (same d, h, L, side), as the re-plan does
    with a saved node budget (paper §III.B). kwargs as for `boustrophedon`.
    """
    if extra_nodes < 0:
        raise ValueError(f"extra_nodes must be >= 0, got {extra_nodes!r}")
    full = boustrophedon(d, h, nodes + extra_nodes, line_length=line_length, **kwargs)  # type: ignore[arg-type]
    return full[nodes:]
