"""The mosaic stage: images and their poses in, a tiled mosaic and per-link quality out.

Input: a stream of frames in mission order, each a node index, its image (grey or colour
array, any depth and size; None for a missing or undecodable image), the node's pose
(x, y, yaw: ENU metres, radians; the SLAM estimate where there is one) and the scene depth
z (metres). The camera: horizontal FOV across the image width (radians) and the mount yaw
(rotation of image +u from body forward, radians; 0 = the project's convention).

Each image is placed (replay.mosaic.placement), reduced to about the mosaic resolution and
composited latest-on-top with feathered seams (replay.mosaic.canvas); the same reduced image
feeds the per-link photometric agreement of the measured links (replay.mosaic.quality),
which holds an image only until its last link has been scored. From
quality_process.MIN_LINKS links up the scoring runs in a worker process beside the
compositing (replay.mosaic.quality_process), with the same scores.

Output: a `Mosaic` holding the tiles (memory-bounded, spilled to a temporary directory), the
counts, and the LinkQuality (None without links). Writing files and recordings is for the
sinks (replay.mosaic.export, replay.mosaic.rerun_view). Close the Mosaic (or use it as a
context manager) to remove its temporary directory.
"""
from __future__ import annotations

import math
import multiprocessing
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..processes import spawn_is_safe
from .canvas import MosaicCanvas
from .export import MAX_PIXELS, MosaicPicture, assemble
from .grid import MosaicGrid
from .placement import image_to_world
from .quality import LinkQuality, LinkQualityMeter, QualityParams
from .quality_process import MIN_LINKS, MeterProcess


class Frame(NamedTuple):
    """One image of the stream: node index, image (array or None), pose (x, y, yaw) in ENU
    metres / radians, scene depth in metres."""

    node: int
    image: np.ndarray | None
    pose: tuple[float, float, float] | np.ndarray
    depth_m: float


@dataclass(frozen=True)
class MosaicParams:
    """resolution_m : mosaic metres per pixel (0.015: a 1.1 m footprint is ~73 px across).
    tile_px : tile side, pixels. feather : soft image border, fraction of the shorter side.
    max_live_tiles : tiles kept in memory (2 tile_px^2 bytes each). quality : link scoring."""

    resolution_m: float = 0.015
    tile_px: int = 512
    feather: float = 0.15
    max_live_tiles: int = 8
    quality: QualityParams = field(default_factory=QualityParams)

    @property
    def grid(self) -> MosaicGrid:
        return MosaicGrid(self.resolution_m, self.tile_px)


@dataclass
class Mosaic:
    """The stage's result. n_drawn : images composited. n_empty : frames whose image was None,
    empty or not an image. n_unplaced : frames without a finite pose or a positive depth.
    quality : per-link agreement (None if no links were given). warnings : what went wrong
    that the result survived (one line each)."""

    canvas: MosaicCanvas
    n_drawn: int
    n_empty: int
    n_unplaced: int
    quality: LinkQuality | None
    warnings: tuple[str, ...] = ()

    @property
    def grid(self) -> MosaicGrid:
        return self.canvas.grid

    @property
    def bbox(self) -> tuple[int, int, int, int] | None:
        """Global pixel box (col0, row0, col1, row1), half-open, of what was seen."""
        return self.canvas.bbox

    def picture(self, max_pixels: int = MAX_PIXELS) -> MosaicPicture | None:
        """The mosaic as one picture (reduced by a power of two to fit max_pixels), or None."""
        return assemble(self.canvas.store, self.grid, self.bbox, max_pixels)

    def close(self) -> None:
        self.canvas.close()

    def __enter__(self) -> Mosaic:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MosaicBuilder:
    """Builds a Mosaic frame by frame (for readers that push images through a callback).

    fov_rad : horizontal FOV across the image width, rad. mount_yaw_rad : camera mount yaw, rad.
    links : (k, 2) measured camera links to score, or None. spill_dir : parent directory of
    the tile spill (None: the system's temporary directory). worker_process : score the
    links in a worker process when there are at least quality_process.MIN_LINKS of them
    and this process may spawn one (replay.processes); the scores are the same either way.
    """

    def __init__(self, fov_rad: float, mount_yaw_rad: float = 0.0, links: np.ndarray | None = None,
                 params: MosaicParams = MosaicParams(), spill_dir: str | Path | None = None,
                 worker_process: bool = True) -> None:
        if not 0 < fov_rad < math.pi:
            raise ValueError(f"camera FOV must be in (0, pi) rad, got {fov_rad!r}")
        self.fov_rad = float(fov_rad)
        self.mount_yaw_rad = float(mount_yaw_rad)
        self.params = params
        self.canvas = MosaicCanvas(params.grid, params.feather, params.max_live_tiles, spill_dir)
        self.meter: LinkQualityMeter | MeterProcess | None = None
        if links is not None:
            apart = (worker_process and len(links) >= MIN_LINKS and spawn_is_safe()
                     and not multiprocessing.current_process().daemon)    # a daemon may not have children
            self.meter = (MeterProcess if apart else LinkQualityMeter)(links, params.resolution_m, params.quality)
        self.n_empty = 0
        self.n_unplaced = 0

    def add(self, node: int, image: np.ndarray | None, pose: tuple[float, float, float] | np.ndarray,
            depth_m: float) -> bool:
        """Composite one frame (see Frame). True if it was drawn."""
        pose = np.asarray(pose, float).reshape(3)
        placed = bool(np.all(np.isfinite(pose)) and math.isfinite(depth_m) and depth_m > 0)
        small = affine = None
        if not placed:
            self.n_unplaced += 1
        else:
            img = self.canvas.prepare(image)
            if img is None:
                self.n_empty += 1
            else:
                affine = image_to_world(pose, depth_m, self.fov_rad, (img.shape[1], img.shape[0]),
                                        self.mount_yaw_rad)
                small, affine = self.canvas.reduce(img, affine)
                self.canvas.composite(small, affine)
        if self.meter is not None:
            self.meter.add(node, small, affine)
        return small is not None

    def abort(self) -> None:
        """Stop the link scoring and remove the tiles (after an error; idempotent)."""
        if isinstance(self.meter, MeterProcess):
            self.meter.stop()
        self.canvas.close()

    def finish(self) -> Mosaic:
        """The result; the builder must not be used afterwards."""
        n_drawn = self.canvas.n_added
        quality = self.meter.result() if self.meter is not None else None
        warnings = tuple(self.meter.warnings) if isinstance(self.meter, MeterProcess) else ()
        return Mosaic(self.canvas, n_drawn, self.n_empty, self.n_unplaced, quality, warnings)


def build_mosaic(frames: Iterable[Frame | tuple], fov_rad: float, mount_yaw_rad: float = 0.0,
                 links: np.ndarray | None = None, params: MosaicParams = MosaicParams(),
                 spill_dir: str | Path | None = None) -> Mosaic:
    """The mosaic of a stream of frames (node, image, pose, depth_m) in mission order; see
    MosaicBuilder for the arguments."""
    builder = MosaicBuilder(fov_rad, mount_yaw_rad, links, params, spill_dir)
    try:
        for f in frames:
            node, image, pose, depth = f
            builder.add(node, image, pose, depth)
    except BaseException:
        builder.abort()
        raise
    return builder.finish()
