"""The geo fields of the configuration, validated where it is made."""
from __future__ import annotations

from pathlib import Path

import pytest

from replay.analysis.config import AnalysisConfig, OutputConfig
from replay.errors import ConfigError


@pytest.mark.parametrize("origin", [(91.0, 0.0), (0.0, 0.0), (float("nan"), 3.0), (10.0, -181.0), ("a", "b")])
def test_bad_origin(origin) -> None:
    with pytest.raises(ConfigError) as exc:
        AnalysisConfig(log=Path("m.mcap"), origin=origin)
    assert exc.value.field == "origin"


def test_good_origin_and_exports() -> None:
    assert AnalysisConfig(log=Path("m.mcap"), origin=(-33.86, 151.21)).origin == (-33.86, 151.21)
    assert OutputConfig(exports=("qgc", "moos"), export_altitude="depth").exports == ("qgc", "moos")


@pytest.mark.parametrize("kw,field", [({"exports": ("kmz",)}, "exports"),
                                      ({"export_altitude": "agl"}, "export_altitude")])
def test_bad_outputs(kw, field) -> None:
    with pytest.raises(ConfigError) as exc:
        OutputConfig(**kw)
    assert exc.value.field == field
