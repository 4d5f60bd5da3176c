"""crlb.survey: boustrophedon geometry checked against hand-derived cases."""
import numpy as np
import pytest

from crlb.survey import (
    boustrophedon,
    boustrophedon_waypoints,
    extend_boustrophedon,
    plan_area,
    resolve_line_length,
    sample_path,
)


def test_hand_case_nodes_and_headings():
    # d = h = 1, L = 2: path (0,0)->(2,0)->(2,1)->(0,1)->(0,2)->...; node i at arc length i.
    s = boustrophedon(1.0, 1.0, 7, line_length=2.0)
    expected_xy = [(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1), (0, 2)]
    np.testing.assert_allclose(s[:, :2], expected_xy, atol=1e-12)
    # A node on a corner takes the heading of the leg leaving it.
    np.testing.assert_allclose(s[:, 2], [0, 0, np.pi / 2, np.pi, np.pi, np.pi / 2, 0], atol=1e-12)


def test_path_ending_inside_a_turn_leg_turns():
    # L = 2, h = 1, d = 0.5, 6 nodes: the last node is half way up the first turn leg.
    s = boustrophedon(0.5, 1.0, 6, line_length=2.0)
    np.testing.assert_allclose(s[-1], [2.0, 0.5, np.pi / 2], atol=1e-12)


def test_spacing_along_path_includes_turn_legs():
    d, h, L, n = 0.3, 0.5, 4.0, 200
    s = boustrophedon(d, h, n, line_length=L)
    # Tracklines at y = 0, h, 2h, ...; x within [0, L]; turn legs at x = 0 or L.
    on_line = np.isclose((s[:, 1] / h) % 1.0, 0.0, atol=1e-9) | np.isclose((s[:, 1] / h) % 1.0, 1.0, atol=1e-9)
    on_turn = np.isclose(s[:, 0], 0.0, atol=1e-9) | np.isclose(s[:, 0], L, atol=1e-9)
    assert np.all(on_line | on_turn)
    assert s[:, 0].min() >= -1e-12 and s[:, 0].max() <= L + 1e-12
    # Chord between consecutive nodes is d, or shorter across a corner (never longer).
    chords = np.linalg.norm(np.diff(s[:, :2], axis=0), axis=1)
    assert np.all(chords <= d + 1e-12)
    straight = np.isclose(np.diff(s[:, 2]), 0.0)
    np.testing.assert_allclose(chords[straight], d, rtol=1e-9)
    # Arc length: project each node onto the path's own parametrisation.
    k = ((n - 1) * d + h) / (L + h)
    assert int(np.floor(k)) + 1 >= len(np.unique(np.round(s[on_line & ~on_turn, 1], 9)))


def test_whole_tracklines_area_is_the_rectangle():
    # (n - 1) d = m L + (m - 1) h exactly: k = m tracklines, area = L * (m - 1) h.
    L, h, d, m = 10.0, 0.5, 0.25, 4
    n = int(round((m * L + (m - 1) * h) / d)) + 1
    assert plan_area(d, h, n, L) == pytest.approx(L * (m - 1) * h, rel=1e-12)
    s = boustrophedon(d, h, n, line_length=L)
    np.testing.assert_allclose(s[-1, :2], [L if m % 2 else 0.0, (m - 1) * h], atol=1e-9)


@pytest.mark.parametrize("d,h,paper_area", [(0.2, 0.5, 89.4), (0.45, 0.3, 132.6), (0.5, 0.6, 293.5)])
def test_table_one_areas(d, h, paper_area):
    assert plan_area(d, h, 1060, 30.0) == pytest.approx(paper_area, rel=0.01)


def test_table_one_areas_design_figures():
    # docs/model.md figures: G 89.41, H 132.64, I 293.82 m^2.
    for (d, h), a in {(0.2, 0.5): 89.41, (0.45, 0.3): 132.64, (0.5, 0.6): 293.82}.items():
        assert plan_area(d, h, 1060, 30.0) == pytest.approx(a, abs=0.01)


def test_short_path_covers_nothing():
    assert plan_area(0.1, 0.5, 10, 30.0) == 0.0


def test_start_and_heading_are_a_rigid_motion():
    base = boustrophedon(0.4, 0.7, 80, line_length=5.0)
    a = 0.7
    moved = boustrophedon(0.4, 0.7, 80, line_length=5.0, start=(3.0, -2.0), heading=a)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(moved[:, :2], base[:, :2] @ R.T + [3.0, -2.0], atol=1e-9)
    dtheta = np.angle(np.exp(1j * (moved[:, 2] - base[:, 2] - a)))
    np.testing.assert_allclose(dtheta, 0.0, atol=1e-9)


def test_right_side_mirrors():
    left = boustrophedon(0.4, 0.7, 80, line_length=5.0)
    right = boustrophedon(0.4, 0.7, 80, line_length=5.0, side="right")
    np.testing.assert_allclose(right[:, :2], left[:, :2] * [1, -1], atol=1e-12)


def test_normalised_is_scaled_metres():
    z = 1.7
    a = boustrophedon(0.7, 0.5, 40, line_length=3.0, normalised=True, scene_depth=z)
    b = boustrophedon(0.7 * z, 0.5 * z, 40, line_length=3.0 * z)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_width_gives_line_length_with_area_l_times_w():
    d, h, n, W = 0.3, 0.6, 500, 6.0
    L = resolve_line_length(d, h, n, width=W)
    assert plan_area(d, h, n, L) == pytest.approx(L * W, rel=1e-12)
    s = boustrophedon(d, h, n, width=W)
    np.testing.assert_allclose(s, boustrophedon(d, h, n, line_length=L), atol=1e-12)
    with pytest.raises(ValueError, match="exactly one"):
        boustrophedon(d, h, n, line_length=3.0, width=W)
    with pytest.raises(ValueError, match="too short"):
        resolve_line_length(d, h, 5, width=100.0)


def test_waypoints_alternate_trackline_and_turn():
    wp = boustrophedon_waypoints(0.5, 30.0, 4)
    legs = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    np.testing.assert_allclose(legs, [30, 0.5, 30, 0.5, 30, 0.5, 30])
    # Sampling the waypoints at d reproduces the plan.
    np.testing.assert_allclose(sample_path(wp, 0.2, 300), boustrophedon(0.2, 0.5, 300, line_length=30.0),
                               atol=1e-9)


def test_extension_continues_the_pattern():
    full = boustrophedon(0.45, 0.3, 1126, line_length=30.0)
    ext = extend_boustrophedon(0.45, 0.3, 1060, 66, line_length=30.0)
    assert ext.shape == (66, 3)
    np.testing.assert_allclose(ext, full[1060:])
    np.testing.assert_allclose(boustrophedon(0.45, 0.3, 1060, line_length=30.0), full[:1060])


@pytest.mark.parametrize("kwargs", [dict(d=0.0, h=0.5, nodes=10), dict(d=0.2, h=-1.0, nodes=10),
                                    dict(d=0.2, h=0.5, nodes=1), dict(d=0.2, h=0.5, nodes=2.5)])
def test_bad_values(kwargs):
    with pytest.raises(ValueError):
        boustrophedon(line_length=10.0, **kwargs)
