"""Paths of the repository for tests: the root and the sample mission."""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_data" / "mission.mcap"
