"""The Rerun recording of a run: an observer of the analysis that records each stage's result
as it finishes, images as the log is read and links as they are matched.

Where things go is `replay.record.layout`; where the recording goes (file, spawned or running
viewer) is `replay.record.stream`. A recorder with nowhere to send does nothing, so the
caller needs no ifs. World coordinates: local ENU metres.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from crlb import Evaluation
from crlb.consistency import CHI2_2DOF_95

from ..analysis.observers import ObservedImage, Observer
from ..analysis.results import (
    FlownBounds,
    GroundTruth,
    LogData,
    NodeTexture,
    Replanned,
    ReplannedBounds,
    SeabedMosaic,
    SlamEstimate,
)
from ..coverage import Coverage
from ..logs.samples import log_time_ns
from ..navigation import FlownTrajectory
from ..output.drawing import density_colors, ellipse_strips, std_colors
from ..vision import ImageFeatures, Region
from . import layout as L
from .budget import ImageBudget, ImageSelector
from .stream import RecordingStream, import_rerun

IMAGE_MAX_WIDTH = 320        # px: recorded image width (keeps a 1,000-image .rrd small)
JPEG_QUALITY = 80


def encode_image(gray: np.ndarray | bytes | None, max_width: int = IMAGE_MAX_WIDTH,
                 quality: int = JPEG_QUALITY) -> bytes | None:
    """Downscale a uint8 image to at most `max_width` px wide and JPEG-encode it. Bytes are an
    image this function already encoded elsewhere (on a cluster's worker) and pass unchanged."""
    import cv2

    if isinstance(gray, bytes):
        return gray
    if gray is None or gray.size == 0:
        return None
    h, w = gray.shape[:2]
    if w > max_width:
        gray = cv2.resize(gray, (max_width, max(1, round(h * max_width / w))),
                          interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


class GrowingLinks:
    """A growing set of links, re-sent whole (Rerun shows an entity's latest value) only when
    it has grown by GROWTH since it was last sent: the recording then holds at most about five
    times the final set, however long the mission."""

    GROWTH = 1.25
    MIN_SEND = 32

    def __init__(self, send: Callable[[np.ndarray], None]) -> None:
        self.send = send
        self.chunks: list[np.ndarray] = []
        self.count = 0
        self.sent = 0

    def add(self, links: np.ndarray) -> None:
        self.chunks.append(np.asarray(links, dtype=np.int64).reshape(-1, 2))
        self.count += len(self.chunks[-1])
        if self.count >= max(self.MIN_SEND, self.GROWTH * self.sent):
            self.chunks = [np.concatenate(self.chunks)]
            self.send(self.chunks[0])
            self.sent = self.count


class Recorder(Observer):
    """Records a run into a RecordingStream (see the module docstring and docs/recording.md)."""

    def __init__(self, stream: RecordingStream, images: ImageBudget = ImageBudget(),
                 total_images: int = 0) -> None:
        self.stream = stream
        self.rec = stream.rec
        self.enabled = stream.enabled
        self.images = images
        self.total_images = int(total_images)
        self._selector = ImageSelector(images, self.total_images)
        self._pending: dict[int, ObservedImage] = {}   # images waiting for their features
        self.images_logged = 0
        self.warnings: list[str] = []
        self._t0_ns = 0
        self._positions: np.ndarray | None = None
        self._live: GrowingLinks | None = None
        self._ellipse_scale = 1.0
        self._replanned: Replanned | None = None
        self._node_t_ns: np.ndarray | None = None
        if self.enabled:
            rr = import_rerun()       # loaded by the stream already, with its allocator settings
            self.rr = rr
            # A 2-D view draws +y down (image convention); mirror the ENU world so north is up.
            self._static(L.WORLD, rr.Transform3D(mat3x3=[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]))

    @staticmethod
    def open(rrd_path: Path | None = None, *, spawn: bool = False, connect: str | None = None,
             recording_name: str | None = None, images: ImageBudget = ImageBudget(),
             total_images: int = 0) -> Recorder:
        """A recorder on a new stream (see RecordingStream); `images` decides which of the
        `total_images` images are kept (replay.record.budget)."""
        return Recorder(RecordingStream(rrd_path=rrd_path, spawn=spawn, connect=connect,
                                        recording_name=recording_name), images, total_images)

    def image_policy(self) -> str:
        """Which images the recording keeps, in words (for the report and the recording)."""
        return self.images.describe(self.total_images)

    def close(self, ok: bool = True) -> Path | None:
        """Finish the recording (renamed into place if `ok`); its warnings join `warnings`."""
        path = self.stream.close(ok)
        self.warnings += self.stream.warnings
        return path

    # ------------------------------------------------------------------ observer events
    def image_read(self, index: int, t_ns: int, image: ObservedImage) -> None:
        """Hold the image until its features say whether the budget keeps it (a few images):
        an array is downscaled and encoded then, a worker's JPEG bytes are recorded as they are
        (`encode_image`)."""
        if self.enabled and self.images.count != 0:
            self._pending[index] = image

    def image_features(self, index: int, t_ns: int, features: ImageFeatures) -> None:
        """`camera/image` (downscaled JPEG) and `camera/image/keypoints` of a kept image, on
        both timelines."""
        image = self._pending.pop(index, None)
        if not self.enabled or not self._selector.keep(index, features.density, features.ok):
            return
        data = encode_image(image)
        if data is None:
            return
        self._at(index, t_ns)
        self.rec.log(L.IMAGE, self.rr.EncodedImage(contents=data, media_type="image/jpeg"))
        self.images_logged += 1
        if features.ok and features.n and features.original_size[0] and features.size[0]:
            scale = min(features.original_size[0], IMAGE_MAX_WIDTH) / features.size[0]
            self.rec.log(L.KEYPOINTS, self.rr.Points2D(np.asarray(features.keypoints, np.float32) * np.float32(scale),
                                                       radii=1.0, colors=[L.KEYPOINT_RGBA]))

    def links_matched(self, links: np.ndarray) -> None:
        if self._live is not None:
            self._live.add(links)

    def stage_finished(self, stage: str, result: object) -> None:
        if not self.enabled:
            return
        for kind, record in self._RECORDS:
            if isinstance(result, kind):
                record(self, result)

    # ------------------------------------------------------------------ stage results
    def log_data(self, data: LogData) -> None:
        """The log's start time (the nodes' timeline); the budget's note in the recording."""
        self._t0_ns = int(data.survey.t0_ns)
        self._pending.clear()
        if self.images.count is not None and self.images_logged < len(data.survey.image_t):
            self._static(L.IMAGE_NOTE, self.rr.TextDocument(
                f"camera/image holds {self.images_logged} of {len(data.survey.image_t)} images: "
                f"{self.image_policy()} (--rrd-images all to keep every one)"))

    def trajectory(self, traj: FlownTrajectory) -> None:
        """The flown path, and the vehicle at each node on the timelines."""
        pos = traj.graph.positions
        self._positions = pos
        self._live = GrowingLinks(lambda links: self._links(L.MEASURED_LINKS, pos, links, L.MEASURED_RGBA))
        t_ns = log_time_ns(self._t0_ns, traj.t)
        idx = np.asarray(traj.image_index, dtype=np.int64)
        if np.all(idx >= 0) and not np.array_equal(idx, np.arange(len(idx))):
            self.warnings.append("some image stamps were dropped or reordered: in the recording, "
                                 "camera/image is indexed by the image's position in the log on the "
                                 "`node` timeline (use the `time` timeline to match it to a node)")
        self._path(L.FLOWN_PATH, pos, L.PATH_FLOWN)
        self._static(L.VEHICLE, self.rr.Points2D.from_fields(radii=0.08, colors=[L.VEHICLE_RGBA]))
        self.rec.send_columns(L.VEHICLE, indexes=self._indexes(np.arange(len(pos)), t_ns),
                              columns=self.rr.Points2D.columns(positions=pos))
        self._node_t_ns = t_ns

    def texture(self, texture: NodeTexture) -> None:
        """Flown nodes coloured by feature density (featureless ones red), and the density plot."""
        if self._positions is None:
            return
        self._static(L.FLOWN_NODES, self.rr.Points2D(
            self._positions, radii=0.025, colors=density_colors(texture.density, texture.featureless,
                                                                L.FEATURELESS_RGBA)))
        self.scalars(L.DENSITY_PLOT, texture.density, "feature density", L.DENSITY_RGB, self._node_t_ns)

    def flown_bounds(self, b: FlownBounds) -> None:
        """Measured and predicted links, the flown CRLB ellipses and the std plots (the paper-law
        bound's too, when the flown one is calibrated)."""
        pos = b.graph.positions
        self._ellipse_scale = b.ellipse_scale
        self._live = None
        self._links(L.MEASURED_LINKS, pos, b.graph.camera_links, L.MEASURED_RGBA)
        self._links(L.FLOWN_PREDICTED_LINKS, pos, b.predicted_graph.camera_links, L.PREDICTED_RGBA)
        self._ellipses(L.FLOWN_ELLIPSES, pos, b.measured)
        self.scalars(L.STD_FLOWN, b.measured.std_m, "flown (measured links)", L.STD_FLOWN_RGB,
                     self._node_t_ns)
        self.scalars(L.STD_FLOWN_PREDICTED, b.predicted.std_m, "flown (predicted links)",
                     L.STD_PREDICTED_RGB, self._node_t_ns)
        if b.paper is not None:         # the paper-law bound beside the calibrated one
            self.scalars(L.STD_FLOWN_PAPER, b.paper.std_m, "flown (measured links, paper's noise)",
                         L.STD_FLOWN_PAPER_RGB, self._node_t_ns)

    def slam(self, e: SlamEstimate) -> None:
        """`world/slam/path`: the maximum-likelihood track; `world/slam/outliers`: the links
        left out beyond the gate."""
        pos = e.states[:, :2]
        self._path(L.SLAM_PATH, pos, L.PATH_SLAM)
        self._links(L.SLAM_OUTLIERS, pos, e.outlier_links, L.OUTLIER_RGBA)

    def ground_truth(self, g: GroundTruth) -> None:
        """`world/truth/path` (translated to share node 0) and the error plots: |error| of dead
        reckoning and SLAM against the bound sqrt(trace S), and the SLAM NEES with the 95 %
        ellipse's level. Nothing when the gauge could not be aligned; dead reckoning alone when
        the SLAM stage failed."""
        if g.dead_reckoning is None:
            return
        truth = g.truth[:, :2] - g.truth[0, :2]
        self._path(L.TRUTH_PATH, truth[g.covered], L.PATH_TRUTH)
        t = self._node_t_ns
        self.scalars(L.ERROR_DR, np.where(g.covered, g.dead_reckoning.error_norm_m, np.nan),
                     "dead reckoning |error|", L.ERROR_DR_RGB, t)
        self.scalars(L.ERROR_BOUND, g.bound_m, "CRLB sqrt(trace S)", L.ERROR_BOUND_RGB, t)
        if g.slam is None:
            return
        self.scalars(L.ERROR_SLAM, np.where(g.covered, g.slam.error_norm_m, np.nan), "SLAM |error|",
                     L.ERROR_SLAM_RGB, t)
        self.scalars(L.NEES_SLAM, g.slam.nees, "SLAM NEES", L.NEES_RGB, t)
        self.scalars(L.NEES_95, np.where(g.covered, CHI2_2DOF_95, np.nan), "95 % ellipse", L.NEES_95_RGB, t)

    def replanned(self, r: Replanned) -> None:
        """Featureless regions, and the re-planned path, nodes, added / removed nodes, links."""
        self._replanned = r
        self.regions(r.regions)
        rp = r.replan
        rpos = rp.graph.positions
        self._path(L.REPLANNED_PATH, rpos, L.PATH_REPLANNED)
        self._static(L.REPLANNED_NODES, self.rr.Points2D(rpos, radii=0.025))
        self._points(L.REPLANNED_ADDED, rpos[rp.source < 0], L.ADDED_RGBA, 0.03)
        if self._positions is not None:
            self._points(L.REPLANNED_REMOVED, self._positions[rp.removed], L.REMOVED_RGBA, 0.02)
        self._links(L.REPLANNED_LINKS, rpos, rp.graph.camera_links, L.REPLANNED_LINK_RGBA)

    def replanned_bounds(self, b: ReplannedBounds) -> None:
        """The re-planned survey's CRLB ellipses and std plot."""
        if self._replanned is None:
            return
        self._ellipses(L.REPLANNED_ELLIPSES, self._replanned.replan.graph.positions, b.evaluation)
        self.scalars(L.STD_REPLANNED, b.evaluation.std_m, "re-planned (predicted links)",
                     L.STD_REPLANNED_RGB)

    def mosaic(self, m: SeabedMosaic) -> None:
        """`world/mosaic`: the seabed under the maps (one image per tile, under every 2-D layer),
        and the featureless nodes' footprints."""
        from ..mosaic.rerun_view import log_footprints, log_mosaic

        self.rec.reset_time()
        log_mosaic(self.rec, m.mosaic, entity=L.MOSAIC)
        log_footprints(self.rec, L.FEATURELESS_FOOTPRINTS, m.featureless_footprints, color=L.FOOTPRINT_RGBA)

    def coverage(self, c: Coverage) -> None:
        """`world/holidays`: each coverage holiday's outline, labelled with its area."""
        if not c.holidays:
            return
        outlines = [np.vstack([h.outline_m, h.outline_m[:1]]) for h in c.holidays]
        labels = [f"coverage holiday {k} ({h.area_m2:.2f} m^2)" for k, h in enumerate(c.holidays)]
        self._static(L.HOLIDAYS, self.rr.LineStrips2D(outlines, colors=[L.HOLIDAY_RGBA], labels=labels, radii=0.02))

    def report(self, markdown: str) -> None:
        """`report`: the run's markdown summary."""
        if self.enabled:
            self._static(L.REPORT, self.rr.TextDocument(markdown, media_type=self.rr.MediaType.MARKDOWN))

    _RECORDS: Sequence[tuple[type, Callable[[Any, Any], None]]] = (
        (LogData, log_data), (FlownTrajectory, trajectory), (NodeTexture, texture),
        (FlownBounds, flown_bounds), (SlamEstimate, slam), (GroundTruth, ground_truth), (Replanned, replanned),
        (ReplannedBounds, replanned_bounds), (SeabedMosaic, mosaic), (Coverage, coverage))

    # ------------------------------------------------------------------ drawing
    def regions(self, regions: Sequence[Region]) -> None:
        """`world/featureless`: each region's outline (along the tracklines), labelled."""
        if not self.enabled or not regions:
            return
        outlines = [np.vstack([r.outline_m, r.outline_m[:1]]) for r in regions]
        labels = [f"featureless region {k} ({len(r.nodes)} nodes)" for k, r in enumerate(regions)]
        self._static(L.FEATURELESS, self.rr.LineStrips2D(outlines, colors=[L.FEATURELESS_RGBA],
                                                         labels=labels, radii=0.02))

    def scalars(self, entity: str, values: np.ndarray, name: str, color: tuple[int, int, int],
                t_ns: np.ndarray | None = None) -> None:
        """A per-node series on the `node` (and `time`) timeline, in one columnar send."""
        if not self.enabled:
            return
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        if not ok.any():
            return
        nodes = np.arange(len(v))[ok]
        self._static(entity, self.rr.SeriesLines(names=name, colors=color, widths=1.5))
        self.rec.send_columns(entity, indexes=self._indexes(nodes, None if t_ns is None else t_ns[ok]),
                              columns=self.rr.Scalars.columns(scalars=v[ok]))

    def _indexes(self, nodes: np.ndarray, t_ns: np.ndarray | None) -> list:
        rr = self.rr
        idx = [rr.TimeColumn(L.NODE_TIMELINE, sequence=np.asarray(nodes, dtype=np.int64))]
        if t_ns is not None:
            idx.append(rr.TimeColumn(L.TIME_TIMELINE, timestamp=np.asarray(t_ns).astype("datetime64[ns]")))
        return idx

    def _at(self, node: int, t_ns: int) -> None:
        self.rec.reset_time()
        self.rec.set_time(L.NODE_TIMELINE, sequence=int(node))
        self.rec.set_time(L.TIME_TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))

    def _static(self, entity: str, *archetypes: Any) -> None:
        self.rec.reset_time()
        self.rec.log(entity, *archetypes, static=True)

    def _path(self, entity: str, positions: np.ndarray, rgba: tuple[int, int, int, int]) -> None:
        self._static(entity, self.rr.LineStrips2D([np.asarray(positions)[:, :2]], colors=[rgba], radii=0.01))

    def _points(self, entity: str, positions: np.ndarray, rgba: tuple[int, int, int, int],
                radius: float) -> None:
        if len(positions):
            self._static(entity, self.rr.Points2D(np.asarray(positions)[:, :2], colors=[rgba], radii=radius))

    def _links(self, entity: str, positions: np.ndarray, links: np.ndarray,
               rgba: tuple[int, int, int, int]) -> None:
        """Camera links as line segments."""
        if not self.enabled or not len(links):
            return
        p = np.asarray(positions, dtype=float)[:, :2]
        self._static(entity, self.rr.LineStrips2D(np.stack([p[links[:, 0]], p[links[:, 1]]], axis=1),
                                                  colors=[rgba], radii=0.004))

    def _ellipses(self, entity: str, positions: np.ndarray, ev: Evaluation) -> None:
        """1-sigma ellipses drawn at the run's ellipse scale, coloured by std (plasma)."""
        if not len(positions):
            return
        strips = ellipse_strips(positions, ev.cov, self._ellipse_scale)
        self._static(entity, self.rr.LineStrips2D(list(strips), colors=std_colors(ev.std_m), radii=0.006),
                     self.rr.AnyValues(ellipse_scale=float(self._ellipse_scale)))
