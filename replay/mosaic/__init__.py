"""Photomosaic of a survey: every image placed on the seabed at its node pose, in tiles.

Modules (one job each):

- placement : image pixel -> seabed ENU metres for a pose, depth, FOV and camera mount yaw;
- grid : the mosaic's pixel lattice (anchored at the ENU origin, north up) and its tiles;
- tilestore : memory-bounded tile storage (least recently used tiles spill to disk);
- decode : JPEG reduced decoding at about the mosaic's resolution;
- canvas : reduce, warp and composite images (feathered, latest on top);
- quality : per-link photometric agreement (NCC of the normalised overlap) and flags;
- quality_process : the same scoring in a worker process, beside the compositing;
- footprints : footprint polygons of nodes (e.g. the featureless ones);
- stage : the pure stage, frames in -> Mosaic (tiles, counts, link quality) out;
- export : the assembled picture (reduced to a pixel cap), PNG and .pgw world file;
- rerun_view : the mosaic in a Rerun recording, under the 2-D map layers.
"""
from .decode import decode_reduced, reduction_for
from .export import MAX_PIXELS, MosaicPicture, WorldFile, assemble, world_file_path, write_picture
from .footprints import footprint_polygons
from .grid import MosaicGrid
from .placement import footprint_width_m, image_to_world, pixel_to_world
from .quality import LinkQuality, QualityParams
from .stage import Frame, Mosaic, MosaicBuilder, MosaicParams, build_mosaic

__all__ = ["MAX_PIXELS", "Frame", "LinkQuality", "Mosaic", "MosaicBuilder", "MosaicGrid", "MosaicParams",
           "MosaicPicture", "QualityParams", "WorldFile", "assemble", "build_mosaic", "decode_reduced",
           "footprint_polygons", "footprint_width_m", "image_to_world", "pixel_to_world", "reduction_for",
           "world_file_path", "write_picture"]
