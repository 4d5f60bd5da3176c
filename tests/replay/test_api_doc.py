"""docs/api.md's worked example runs as written (its python blocks, in order, in one
namespace) and prints what the doc shows: the node count is the simulated image count, the
printed bound is the CSV's, and the rerun from the report's provenance gives the same bound."""
from __future__ import annotations

import csv
import re
import tempfile

import pytest

import replay

from repo import ROOT

DOC = ROOT / "docs" / "api.md"


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOC.read_text(), re.S)


def test_public_names_resolve():
    for name in replay.__all__:
        assert getattr(replay, name) is not None, name
    with pytest.raises(AttributeError):
        replay.no_such_name  # noqa: B018


@pytest.mark.e2e
def test_the_worked_example(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tempfile, "mkdtemp", lambda *a, **k: str(tmp_path))
    code = blocks("python")
    assert len(code) == 2
    namespace: dict = {"__name__": "api_doc"}
    for block in code:
        exec(compile(block, str(DOC), "exec"), namespace)
    printed = capsys.readouterr().out.splitlines()

    rows = list(csv.DictReader((tmp_path / "out" / "mission.nodes.csv").open()))
    assert len(rows) == 36 and "nodes: 36" in printed          # MissionConfig(nodes=36): one node per image
    line = next(p for p in printed if p.startswith("max std flown:"))
    assert float(line.split()[3]) == pytest.approx(max(float(r["std_m"]) for r in rows), abs=6e-5)
    assert "same bound: True" in printed
    assert (tmp_path / "again" / "mission.report.json").is_file() and not (tmp_path / "again" / "mission.rrd").exists()
    # The doc's output block shows the lines the example prints (their numbers aside).
    label = lambda text: re.sub(r"[-\d.]+|/\S+", "#", text)
    shown = [s for s in blocks("text")[0].splitlines() if s != "..."]
    assert [label(s) for s in shown] == [label(p) for p in printed[:len(shown)]]
