"""The photomosaic's files: `<log>.mosaic.png` (grey + alpha, north up) and its `.pgw` world file
in the local ENU frame of the report."""
from __future__ import annotations

from pathlib import Path

from ..analysis.results import SeabedMosaic
from ..mosaic import write_picture


def write_mosaic(png_path: str | Path, m: SeabedMosaic) -> tuple[Path, Path] | None:
    """Write the mosaic picture and its world file, atomically; None if nothing was seen."""
    pic = m.mosaic.picture()
    if pic is None:
        return None
    return write_picture(png_path, pic)

