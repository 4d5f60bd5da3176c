"""Report files: JSON contract and null handling, CSV round trips, link counts, and the
footprint coverage area against closed-form areas."""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from crlb.metrics import footprint_union_area
from replay.output import csvs, tables
from replay.output import report as rep


def _minimal(**over) -> dict:
    blk = rep.graph_block(nodes=3, links_predicted=2, links_measured=1, std_m=np.array([0.1, 0.2, 0.3]),
                          det_std_m=np.array([0.05, 0.1, np.nan]), area_m2=1.5, path_length_m=2.0)
    r = {"schema": rep.SCHEMA, "input": {}, "analysis": {}, "camera": {}, "model": {}, "flown": blk,
         "replanned": {**blk, "removed_nodes": 0, "added_nodes": 0}, "featureless": {},
         "outputs": {}, "warnings": []}
    r.update(over)
    return r


def test_graph_block_values_and_nan_becomes_null() -> None:
    r = _minimal()
    b = r["flown"]
    assert set(rep.GRAPH_KEYS) <= set(b)
    assert b["max_std_m"] == 0.3 and b["mean_std_m"] == pytest.approx(0.2)
    assert b["max_det_std_m"] is None          # a NaN anywhere is not hidden behind a max
    text = rep.report_json({**r, "extra": {"x": np.float64("nan"), "a": np.arange(3)}})
    back = json.loads(text)                          # strict JSON: no NaN literals
    assert back["extra"] == {"x": None, "a": [0, 1, 2]}
    assert "NaN" not in text


def test_report_json_refuses_missing_contract_keys() -> None:
    r = _minimal()
    del r["featureless"]
    with pytest.raises(ValueError, match="featureless"):
        rep.report_json(r)


def test_write_report_atomic_roundtrip(tmp_path: Path) -> None:
    path = rep.write_report(tmp_path / "m.report.json", _minimal())
    assert json.loads(path.read_text())["schema"] == "survey-replay/report/1"
    assert [p.name for p in tmp_path.iterdir()] == ["m.report.json"]


def test_nodes_csv_roundtrip() -> None:
    n = 4
    states = np.array([[0, 0, 0], [0.3, 0.01, 0.1], [0.6, 0.0, -0.1], [0.9, 0.02, 3.0]])
    text = csvs.nodes_csv_text(time_s=np.array([1.0, 2.5, 4.0, 5.5]), states=states,
                              std_m=np.array([0.01, 0.02, 0.03, 0.04]), det_std_m=np.full(n, 0.01),
                              feature_density=np.array([0.9, 0.1, 0.8, 0.7]),
                              featureless=np.array([0, 1, 0, 0], bool), measured_links=np.array([1, 0, 2, 1]))
    rows = list(csv.DictReader(io.StringIO(text)))
    assert tuple(rows[0]) == csvs.NODES_COLUMNS and len(rows) == n
    np.testing.assert_allclose([[float(r["x"]), float(r["y"]), float(r["heading"])] for r in rows], states)
    assert [int(r["featureless"]) for r in rows] == [0, 1, 0, 0]
    assert [float(r["time"]) for r in rows] == [1.0, 2.5, 4.0, 5.5]


def test_waypoints_csv() -> None:
    text = csvs.waypoints_csv_text(np.array([[0, 0], [10, 0.5]]), np.array([True, False]),
                                  ["flown", "extension"])
    rows = list(csv.DictReader(io.StringIO(text)))
    assert rows == [{"waypoint": "0", "x": "0.0000", "y": "0.0000", "camera": "on", "segment": "flown",
                     "lat": "", "lon": ""},
                    {"waypoint": "1", "x": "10.0000", "y": "0.5000", "camera": "off",
                     "segment": "extension", "lat": "", "lon": ""}]


def test_measured_link_counts_brute_force() -> None:
    rng = np.random.default_rng(2)
    links = np.sort(rng.integers(0, 10, size=(30, 2)), axis=1)
    links = links[links[:, 0] != links[:, 1]]
    expected = [sum((a == i) + (b == i) for a, b in links) for i in range(12)]
    np.testing.assert_array_equal(csvs.measured_link_counts(12, links), expected)


def test_summary_rows_side_by_side() -> None:
    r = _minimal(flown_predicted=rep.graph_block(nodes=3, links_predicted=2, links_measured=None,
                                                 std_m=np.full(3, 0.05), det_std_m=np.full(3, 0.01),
                                                 area_m2=1.5, path_length_m=2.0))
    rows = tables.summary_rows(r)
    names = [a.strip() for a, _, _ in rows]
    for n in ("nodes", "max std (m)", "mean std (m)", "area (m^2)", "path length (m)",
              "max std if all predicted links", "CRLB computed with"):
        assert n in names
    md = tables.summary_markdown(r)
    assert md.startswith("| | flown | re-planned |")


# ---------------------------------------------------------------- coverage area
# The pipeline's area is crlb's exact footprint union; check it here on the shapes the
# report uses, against closed forms and an independent rasterisation.

def raster_union_area(positions: np.ndarray, c: float, cells: int = 200) -> float:
    """Reference: union of discs of diameter c by counting grid cells (cell = c / cells)."""
    from scipy.spatial import cKDTree

    p = np.asarray(positions, float)[:, :2]
    r, cell = c / 2, c / cells
    lo, hi = p.min(axis=0) - r, p.max(axis=0) + r
    xs = lo[0] + (np.arange(int(np.ceil((hi[0] - lo[0]) / cell))) + 0.5) * cell
    ys = lo[1] + (np.arange(int(np.ceil((hi[1] - lo[1]) / cell))) + 0.5) * cell
    g = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    d, _ = cKDTree(p).query(g, k=1, distance_upper_bound=r)
    return float(np.count_nonzero(np.isfinite(d)) * cell * cell)


def _lens(r: float, s: float) -> float:
    """Intersection area of two discs of radius r whose centres are s apart."""
    if s >= 2 * r:
        return 0.0
    return 2 * r * r * math.acos(s / (2 * r)) - 0.5 * s * math.sqrt(4 * r * r - s * s)


@pytest.mark.parametrize("s", [0.0, 0.3, 0.8, 1.5])
def test_footprint_area_two_discs(s: float) -> None:
    c = 1.0919                                   # C_thresh, diameter
    r = c / 2
    p = np.array([[0.0, 0.0], [s, 0.0]])
    exact = 2 * math.pi * r * r - _lens(r, s)
    assert footprint_union_area(p, c) == pytest.approx(exact, rel=1e-9)
    assert raster_union_area(p, c) == pytest.approx(exact, rel=5e-3)


def test_footprint_area_dense_line_is_a_capsule() -> None:
    c, L = 1.0, 10.0
    p = np.column_stack([np.linspace(0, L, 2001), np.zeros(2001)])
    capsule = L * c + math.pi * (c / 2) ** 2
    assert footprint_union_area(p, c) == pytest.approx(capsule, rel=1e-4)


def test_footprint_area_of_a_lawnmower_matches_rasterisation() -> None:
    rng = np.random.default_rng(4)
    pts = [(x, k * 0.8) for k in range(4) for x in np.arange(0, 5, 0.3)]
    p = np.array(pts) + rng.normal(0, 0.02, (len(pts), 2))
    c = 1.0919
    assert footprint_union_area(p, c) == pytest.approx(raster_union_area(p, c, cells=150), rel=5e-3)


def test_geo_lines_of_the_terminal_summary() -> None:
    from replay.output.tables import geo_lines

    rep = {"geo": {"origin": {"lat_deg": -33.86, "lon_deg": 151.21, "source": "option"},
                   "utm": {"name": "WGS 84 / UTM zone 56S"}},
           "coverage": {"checked": True, "holiday_count": 2, "holiday_area_m2": 0.5, "planned_area_m2": 30.0}}
    assert geo_lines(rep) == ["origin: -33.8600000, 151.2100000 (option), WGS 84 / UTM zone 56S",
                              "coverage: 2 holiday(s), 0.5 m^2 of the planned 30 m^2 not imaged"]
    assert geo_lines({"geo": {"reason": "no fix"}, "coverage": {"checked": False}}) == ["origin: none (no fix)"]
    assert geo_lines({}) == []
