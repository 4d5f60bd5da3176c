"""The output files of one run, planned once: named after the log, beside it or in a
directory, never over or inside an input, and checked writable before any work starts."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..analysis.config import OutputConfig
from .files import probe_writable, refuse_inputs


@dataclass(frozen=True)
class OutputPaths:
    """Paths of a run's outputs (None: not written)."""

    report: Path
    nodes_csv: Path
    waypoints_csv: Path
    png: Path | None
    rrd: Path | None
    mosaic_png: Path | None = None
    mosaic_pgw: Path | None = None

    @staticmethod
    def plan(log: Path, config: OutputConfig, mosaic: bool = False) -> OutputPaths:
        """The outputs of analysing `log`: `<out>/<stem>.report.json`, `.nodes.csv`,
        `.waypoints.csv`, `.png`, `.rrd`, and with `mosaic` `.mosaic.png` and its `.mosaic.pgw`
        world file, with <out> the configured directory or the log's.
        OutputError (exit 5) if one would replace or go inside the input, or if a directory
        cannot be written."""
        log = Path(log)
        stem = log.name if log.is_dir() else log.stem
        out = Path(config.out_dir) if config.out_dir is not None else log.resolve().parent
        rrd = None if not config.record else (Path(config.rrd) if config.rrd else out / f"{stem}.rrd")
        paths = OutputPaths(out / f"{stem}.report.json", out / f"{stem}.nodes.csv",
                            out / f"{stem}.waypoints.csv", out / f"{stem}.png" if config.png else None, rrd,
                            out / f"{stem}.mosaic.png" if mosaic else None,
                            out / f"{stem}.mosaic.pgw" if mosaic else None)
        targets = [t for t in paths.files() if t is not None]
        refuse_inputs(targets, [log])           # before touching anything
        for d in dict.fromkeys(t.parent for t in targets):
            probe_writable(d)
        return paths

    def files(self) -> list[Path | None]:
        return [self.report, self.nodes_csv, self.waypoints_csv, self.png, self.rrd, self.mosaic_png,
                self.mosaic_pgw]

    def as_dict(self) -> dict[str, str | None]:
        """The report's `outputs` block."""
        return {"rrd": None if self.rrd is None else str(self.rrd), "nodes_csv": str(self.nodes_csv),
                "waypoints_csv": str(self.waypoints_csv), "report": str(self.report),
                "png": None if self.png is None else str(self.png),
                "mosaic_png": None if self.mosaic_png is None else str(self.mosaic_png),
                "mosaic_pgw": None if self.mosaic_pgw is None else str(self.mosaic_pgw)}
