"""Holidays on exact synthetic footprints: a grid of axis-aligned image footprints over three
tracklines with known gaps; the areas and places against the rectangles' arithmetic; the
planned area of a pattern; the infill passes."""
from __future__ import annotations

from collections.abc import Set

import numpy as np
import pytest

from crlb import estimate_pattern
from crlb.infill import infill_passes
from replay.coverage import find_holidays, planned_area
from replay.coverage.planned_area import across_swath

D, H, L, A, B = 0.25, 0.8, 6.0, 1.0, 0.9       # spacing along, across, line length, footprint along / across


def survey(drop: Set[int] = frozenset()) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 2) of a 3-line boustrophedon (nodes D apart along each line, turns of H) and
    footprints (n, 4, 2) A x B centred on them (NaN where dropped)."""
    xs = np.arange(0.0, L + 1e-9, D)
    points: list[tuple[float, float]] = []
    for k in range(3):
        line = xs if k % 2 == 0 else xs[::-1]
        points += [(x, k * H) for x in line]
        if k < 2:
            points += [(line[-1], k * H + H / 3), (line[-1], k * H + 2 * H / 3)]
    pos = np.array(points)
    off = np.array([[-A / 2, -B / 2], [A / 2, -B / 2], [A / 2, B / 2], [-A / 2, B / 2]])
    fps = pos[:, None, :] + off[None]
    for i in drop:
        fps[i] = np.nan
    return pos, fps


def middle_line(x0: float, x1: float) -> set[int]:
    pos, _ = survey()
    return {i for i, (x, y) in enumerate(pos) if abs(y - H) < 1e-9 and x0 <= x <= x1}


def test_planned_area_of_three_lines() -> None:
    pos, fps = survey()
    pattern = estimate_pattern(pos)
    assert pattern.kind == "boustrophedon"
    swath = across_swath(fps, pattern.cross)
    assert swath == pytest.approx(B)
    area = planned_area(pattern, pos, swath)
    assert area is not None
    # three bands of L x min(H, B), meeting
    assert area.area_m2 == pytest.approx(3 * L * min(H, B), rel=1e-6)


def test_full_coverage_has_no_holiday() -> None:
    pos, fps = survey()
    area = planned_area(estimate_pattern(pos), pos, B)
    assert area is not None
    assert find_holidays(area, fps, 0.01, 0.005) == []


def test_a_gap_mid_line_has_the_rectangles_area() -> None:
    drop = middle_line(2.0, 3.0)                   # 5 images lost: x = 2.0 .. 3.0 on y = H
    pos, fps = survey(drop)
    area = planned_area(estimate_pattern(pos), pos, B)
    assert area is not None
    hs = find_holidays(area, fps, 0.01, 0.005)
    assert len(hs) == 1
    along = (3.25 - A / 2) - (1.75 + A / 2)                    # between the neighbours' footprints
    across = (2 * H - B / 2) - (B / 2)                          # between the other lines' footprints
    assert hs[0].area_m2 == pytest.approx(along * across, rel=0.05)
    assert hs[0].centroid_m == pytest.approx([2.5, H], abs=0.01)
    x0, y0, x1, y1 = hs[0].bbox_m
    assert (x0, x1, y0, y1) == pytest.approx((1.75 + A / 2, 3.25 - A / 2, B / 2, 2 * H - B / 2), abs=0.02)


def test_two_gaps_largest_first() -> None:
    drop = middle_line(1.0, 1.75) | middle_line(4.0, 5.0)     # gaps of 0.25 m and 0.5 m along
    pos, fps = survey(drop)
    area = planned_area(estimate_pattern(pos), pos, B)
    assert area is not None
    hs = find_holidays(area, fps, 0.01, 0.005)
    assert len(hs) == 2 and hs[0].area_m2 > hs[1].area_m2      # largest first
    assert hs[0].centroid_m[0] == pytest.approx(4.5, abs=0.01)
    assert hs[1].centroid_m[0] == pytest.approx(1.375, abs=0.01)
    assert hs[0].area_m2 == pytest.approx(2 * hs[1].area_m2, rel=0.08)


def test_infill_passes_cover_the_holiday() -> None:
    outline = np.array([[2.0, 0.5], [3.0, 0.5], [3.0, 1.1], [2.0, 1.1]])
    v = infill_passes(outline, np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.25, 0.3)
    ys = sorted(set(np.round(v[:, 1], 9)))
    assert len(ys) == 3 and ys == pytest.approx([0.55, 0.8, 1.05])     # ceil(0.6 / 0.25) lines, centred
    assert v[:, 0].min() == pytest.approx(1.7) and v[:, 0].max() == pytest.approx(3.3)
    assert v[0, 0] < v[1, 0] and v[2, 0] > v[3, 0]                       # alternating
