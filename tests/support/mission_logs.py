"""Small synthetic logs for the distributed tests (helpers, no tests)."""
from __future__ import annotations

from pathlib import Path

from replay.sim.mission import MissionConfig
from replay.sim.writers import write_mission


def small_mission(path: Path, seed: int = 5, nodes: int = 36) -> Path:
    """A 36-image 200x150 boustrophedon with one featureless patch (about 20 measured links)."""
    write_mission(MissionConfig(nodes=nodes, line_length=3.0, d=0.3, h=0.5, image_size=(200, 150), seed=seed,
                                featureless=((0.5, 0.2, 1.5, 0.8),)), path)
    return path


def without_timings(report: dict) -> dict:
    """A report with its timings removed (the `timings_s` block and the SLAM solver's wall and CPU
    seconds): what must be equal between two runs of the same mission."""
    report.pop("timings_s")
    solver = report.get("slam", {}).get("solver", {})
    for key in ("time_s", "cpu_s"):
        solver.pop(key, None)
    return report
