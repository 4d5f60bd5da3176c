"""Photomosaic of a survey: every image placed on the seabed at its node pose, in tiles.

Modules (one job each):

- placement : image pixel -> seabed ENU metres for a pose, depth, FOV and camera mount yaw;
- grid : the mosaic's pixel lattice (anchored at the ENU origin, north up) and its tiles;
- tilestore : memory-bounded tile storage (least recently used tiles spill to disk).
"""
from .grid import MosaicGrid
from .placement import footprint_width_m, image_to_world, pixel_to_world

__all__ = ["MosaicGrid", "footprint_width_m", "image_to_world", "pixel_to_world"]
