"""Local boustrophedon generator for the marginals benchmarks and tests.

Nodes are spaced d along the whole path (turn legs included); tracklines of
length L run along +x / -x alternately, h apart in +y. Heading = direction of
travel (rad, ENU yaw). Kept local so the benchmark does not depend on crlb.survey.
"""
from __future__ import annotations

import numpy as np


def boustrophedon_states(d: float, h: float, nodes: int, line_length: float) -> np.ndarray:
    """(nodes, 3) states [x, y, theta] in metres / radians."""
    L = float(line_length)
    s = np.arange(nodes) * d
    period = L + h
    seg = np.floor(s / period).astype(np.int64)
    u = s - seg * period                    # distance into [trackline, turn leg]
    fwd = seg % 2 == 0
    on_line = u < L
    x = np.where(on_line, np.where(fwd, u, L - u), np.where(fwd, L, 0.0))
    y = seg * h + np.where(on_line, 0.0, u - L)
    theta = np.where(on_line, np.where(fwd, 0.0, np.pi), np.pi / 2)
    return np.stack([x, y, theta], axis=1)
