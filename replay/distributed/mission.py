"""One huge mission on a dask cluster: the read and matching stages of `survey-replay LOG`
(`replay.analysis.stages.read_log` / `match_images`) run on the workers; every other stage runs
on the driver, unchanged, on the same results.

Read. The image topic is cut into time slices; each worker reads its slices through the log's
index, decodes the images and extracts their features (`replay.distributed.slices`). The
features stay on the workers. The driver streams the navigation topics itself and, in their
log-time order, a stand-in for each image message (its log time, header stamp and frame_id, from
the workers' summaries), through the single-process reader (`replay.logs.reader.stream_survey`):
clocks, warnings, the decoded-size rule and the plausibility gates are those of a local run, so
the SurveyLog is the same. The recording's images (downscaled JPEGs, encoded on the workers) and
keypoints come back only for the images the recording keeps (`replay.record.budget`).

Match. Candidate pairs are built on the driver from dead reckoning, exactly as locally
(`replay.vision.matching.search_candidates`); chunks of pairs go to the workers that hold (or
fetch) the two images' slices and come back as inliers and links only.

A log that is not indexed (an MCAP without summary) or shows damage while it is read is read on
the driver as a single process does (damage stops a local read at one point in log time, which
slices read apart cannot reproduce), and its matching then runs locally too.
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..analysis import stages as S
from ..analysis.config import AnalysisConfig
from ..analysis.implementations import StageImplementations
from ..analysis.observers import Observer
from ..analysis.results import Camera, LogData, NodeTexture
from ..analysis.stage_names import Stage
from ..logs.image_pipe import ImageTally
from ..logs.logfile import LogFile
from ..logs.samples import log_time_ns
from ..logs.source import LogSource
from ..navigation import FlownTrajectory
from ..record.budget import ImageBudget, ImageSelector
from ..vision import ImageFeatures, MeasuredLinks, cumulative_drift_variance
from ..vision.matching import FoundLinks, assemble_links, search_candidates
from ..vision.store import FeatureSequence
from .slices import (
    SliceSpec,
    SliceSummary,
    match_chunk,
    read_slice,
    slice_features,
    slice_summary,
    slice_thumbnails,
)

#: Images per slice (about 6 MB of features at 640x480): small enough to balance, large enough
#: that a task's overhead (a few ms) and the log's re-opening on the worker do not count.
IMAGES_PER_SLICE = 128
#: Candidate pairs per matching task (a pair costs about 1-3 ms).
PAIRS_PER_TASK = 256


class NotDistributable(Exception):
    """The log cannot be read in slices with the single-process result (read it locally)."""


class DistributedFeatures(FeatureSequence):
    """The features of a mission's images, held on the cluster's workers by slice: the per-image
    numbers (`ok`, `counts`, `density` as `FeatureStore` gives them) here, the arrays there.
    `store[i]` fetches one image's features from its worker (slow: for the odd consumer; the
    matching stage sends the pairs to the features instead)."""

    def __init__(self, client: Any, slices: list[Any], slice_of: np.ndarray, local_of: np.ndarray,
                 ok: np.ndarray, counts: np.ndarray, density: np.ndarray) -> None:
        self.client = client
        self.slices = slices
        self.slice_of = slice_of
        self.local_of = local_of
        self._ok, self._counts = ok, counts
        self._density = density.astype(np.float32).astype(float)       # as FeatureStore keeps it

    def __len__(self) -> int:
        return len(self._ok)

    def feature(self, k: int) -> ImageFeatures:
        if not self._ok[k] and self._counts[k] == 0:
            return ImageFeatures.empty()
        s = int(self.slice_of[k])
        return self.client.submit(slice_features, self.slices[s], int(self.local_of[k]), pure=False).result()

    @property
    def ok(self) -> np.ndarray:
        return self._ok.copy()

    @property
    def counts(self) -> np.ndarray:
        return self._counts.copy()

    @property
    def density(self) -> np.ndarray:
        return self._density.copy()

    def close(self) -> None:
        """Release the slices on the workers."""
        for f in self.slices:
            f.release()
        self.slices = []


class _SummaryImages(ImageTally):
    """The image pipe of the driver's read (`stream_survey`'s `image_pipe`): the images were
    decoded on the workers; here their results are taken in stream order and the decoded-size
    rule of the local reader applied (`ImageTally.record`)."""

    def __init__(self) -> None:
        super().__init__()
        self.errors_of: list[str | None] = []     # per image, from the workers
        self.shape_of: list[tuple[int, int]] = []
        self.t_s: list[float] = []
        self.dropped: set[int] = set()

    @staticmethod
    def payload(msg: Any) -> None:
        return None

    def submit(self, index: int, t: float, payload: object) -> None:
        self.t_s.append(t)
        err = self.errors_of[index]
        if not self.record(self.shape_of[index], err) and err is None:
            self.dropped.add(index)

    def finish(self) -> None:
        pass

    def abort(self) -> None:
        pass


def _stand_in(log_ns: int, stamp_ns: int, has_header: bool, frame_id: str) -> Any:
    """An image message as far as the reader looks at it (header stamp and frame_id)."""
    if not has_header:
        return SimpleNamespace(header=None)
    stamp = SimpleNamespace(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp, frame_id=frame_id))


class _MergedSource(LogSource):
    """The log's source with the image topic's messages replaced by stand-ins from the workers'
    summaries, merged in log-time order with the navigation topics read here."""

    def __init__(self, source: LogSource, topic: str, summaries: Iterator[SliceSummary],
                 pipe: _SummaryImages) -> None:
        super().__init__()
        self.source, self.topic, self.summaries, self.pipe = source, topic, summaries, pipe
        self.format, self.path = source.format, source.path
        self.start_ns, self.end_ns, self.size_bytes = source.start_ns, source.end_ns, source.size_bytes
        self.topics, self.warnings = source.topics, source.warnings
        self.damaged = False

    def _images(self) -> Iterator[tuple[str, int, Any]]:
        frame_id = ""
        first = True
        for s in self.summaries:
            if s.warnings:
                self.damaged = True
            if first and len(s):
                frame_id, first = s.frame_id or "", False
            for k in range(len(s)):
                self.pipe.errors_of.append(s.errors[k])
                self.pipe.shape_of.append((int(s.shapes[k, 0]), int(s.shapes[k, 1])))
                yield self.topic, int(s.log_ns[k]), _stand_in(int(s.log_ns[k]), int(s.stamp_ns[k]),
                                                              bool(s.has_header[k]), frame_id)

    def messages(self, names: set[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, Any]]:
        own = self.source.messages(names - {self.topic}, start_ns, end_ns)
        if self.topic not in names:
            yield from own
            return
        yield from heapq.merge(own, self._images(), key=lambda m: m[1])


def _indexed(source: LogSource) -> bool:
    """Can the source read a time range through an index, with nothing damaged so far?"""
    from ..logs.mcap import McapSource
    from ..logs.rosbag import RosbagSource

    if source.warnings:
        return False
    return isinstance(source, RosbagSource) or (isinstance(source, McapSource) and source.summary is not None)


def _mono16_shift(log: LogFile, topic: str, msgtype: str) -> int | None:
    """The 16-bit shift the local reader sets on the topic's first image that reaches it."""
    from ..logs import convert as C
    from ..logs import types as T
    from ..logs.image_pipe import decode_payload, image_payload

    if msgtype == T.COMPRESSED:
        return None
    saved = list(log.source.warnings)
    scaler = C.Mono16Scaler()
    try:
        for _, _, msg in log.source.messages({topic}):
            img, _ = decode_payload(image_payload(msg, msgtype), 1, scaler)
            if img is not None or scaler.shift is not None:
                break
    finally:
        log.source.warnings[:] = saved
    return scaler.shift


class ClusterStages:
    """The read and matching stages on a distributed.Client, for `run_analysis(stages=...)`
    (`stages()`). images: the recording's image budget; record: whether a recording is
    made (thumbnails are made on the workers only then)."""

    def __init__(self, client: Any, images: ImageBudget = ImageBudget(), record: bool = True) -> None:
        self.client = client
        self.images = images
        self.record = record and images.count != 0
        self.local_read = False

    def stages(self) -> StageImplementations:
        """The read and matching stages of this cluster, for `run_analysis` / `replay.analyse`."""
        return StageImplementations(read_log=self.read_log, match_images=self.match_images)

    # ------------------------------------------------------------------ read
    def read_log(self, log: LogFile, config: AnalysisConfig, observer: Observer) -> LogData:
        info = log.info(config.topics)
        topic = info.roles.images
        if config.navigation_only or topic is None or not _indexed(log.source):
            return self._read_locally(log, config, observer)
        saved = list(log.source.warnings)
        try:
            return self._read_on_cluster(log, config, observer, info, topic, len(saved))
        except NotDistributable:
            log.source.warnings[:] = saved
            return self._read_locally(log, config, observer)

    def _read_locally(self, log: LogFile, config: AnalysisConfig, observer: Observer) -> LogData:
        self.local_read = True
        return S.read_log(log, config, observer)

    def _slice_specs(self, log: LogFile, topic: str, msgtype: str, n_images: int) -> list[SliceSpec]:
        from .cluster import total_threads

        src = log.source
        count = max(1, min(n_images, max(2 * total_threads(self.client), math.ceil(n_images / IMAGES_PER_SLICE))))
        start, stop = int(src.start_ns), int(src.end_ns) + 1       # Python ints: a hostile stamp cannot overflow
        edges = [start + (stop - start) * k // count for k in range(count + 1)]
        shift = _mono16_shift(log, topic, msgtype)
        path = str(Path(log.path).resolve())      # the workers open it themselves (a shared filesystem)
        return [SliceSpec(path, topic, msgtype, None if k == 0 else int(edges[k]),
                          None if k == count - 1 else int(edges[k + 1]), shift, self.record)
                for k in range(count)]

    def _read_on_cluster(self, log: LogFile, config: AnalysisConfig, observer: Observer, info: Any,
                         topic: str, warnings_before: int) -> LogData:
        msgtype = next(t.msgtype for t in log.topics() if t.name == topic)
        n_images = next(t.count for t in log.topics() if t.name == topic)
        specs = self._slice_specs(log, topic, msgtype, n_images)
        client = self.client
        slices = [client.submit(read_slice, spec, pure=False) for spec in specs]
        summary_futures = [client.submit(slice_summary, s, pure=False) for s in slices]
        summaries: list[SliceSummary] = []

        def in_order() -> Iterator[SliceSummary]:
            for fut in summary_futures:
                summaries.append(fut.result())
                fut.release()
                yield summaries[-1]

        pipe = _SummaryImages()
        source = _MergedSource(log.source, topic, in_order(), pipe)
        progress = lambda done, total: observer.stage_progress(Stage.READ, done, total)
        try:
            survey = log.read(config.topics, progress=progress, source=source, image_pipe=pipe)
            if source.damaged or len(log.source.warnings) != warnings_before \
                    or len(pipe.t_s) != sum(len(s) for s in summaries):
                raise NotDistributable
        except BaseException:
            for f in slices:
                f.release()
            raise
        def joined(part: Any, empty: np.ndarray) -> np.ndarray:
            return np.concatenate([part(k, s) for k, s in enumerate(summaries)] or [empty])

        slice_of = joined(lambda k, s: np.full(len(s), k, np.int64), np.zeros(0, np.int64))
        local_of = joined(lambda k, s: np.arange(len(s), dtype=np.int64), np.zeros(0, np.int64))
        ok = joined(lambda k, s: s.ok, np.zeros(0, bool))
        counts = joined(lambda k, s: s.counts, np.zeros(0, np.int64))
        density = joined(lambda k, s: s.density, np.zeros(0))
        sizes = joined(lambda k, s: s.sizes, np.zeros((0, 4), np.int32))
        for i in pipe.dropped:        # locally these reached the extractor as None: empty features
            ok[i], counts[i], density[i], sizes[i] = False, 0, 0.0, 0
        features = DistributedFeatures(client, slices, slice_of, local_of, ok, counts, density)
        try:
            self._tell_observers(observer, info.t0_ns, pipe, features, sizes, density)
        except BaseException:
            features.close()
            raise
        return LogData(info, survey, features)

    def _tell_observers(self, observer: Observer, t0_ns: int, pipe: _SummaryImages, features: DistributedFeatures,
                        sizes: np.ndarray, density: np.ndarray) -> None:
        """image_read and image_features for every image in order, as a local read gives them;
        the recording's kept images carry their worker-made JPEG and keypoints, the others no
        pixels and no keypoints (their density, size and ok are all the observers use)."""
        n = len(features)
        ok = features.ok
        keep = np.zeros(n, bool)
        if self.record:
            selector = ImageSelector(self.images, n)
            keep = np.array([selector.keep(i, float(density[i]), bool(ok[i])) for i in range(n)], bool)
            keep[list(pipe.dropped)] = False
        kept_by_slice: dict[int, list[int]] = {}
        for i in np.flatnonzero(keep):
            kept_by_slice.setdefault(int(features.slice_of[i]), []).append(int(i))
        picks = {s: self.client.submit(slice_thumbnails, features.slices[s],
                                       [int(features.local_of[i]) for i in idx], pure=False)
                 for s, idx in kept_by_slice.items()}
        empty = np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        for s in range(len(features.slices)):
            got = dict(zip(kept_by_slice.get(s, []), picks[s].result())) if s in picks else {}
            if s in picks:
                picks[s].release()
            for i in np.flatnonzero(features.slice_of == s):
                t_ns = int(log_time_ns(t0_ns, pipe.t_s[i]))
                thumb, kps = got.get(int(i), (None, empty[0]))
                w, h, ow, oh = (int(v) for v in sizes[i])
                f = ImageFeatures(kps, np.zeros((len(kps), 32), np.uint8) if len(kps) else empty[1], (w, h), (ow, oh),
                                  float(density[i]), bool(ok[i]))
                observer.image_read(int(i), t_ns, thumb)
                observer.image_features(int(i), t_ns, f)

    # ------------------------------------------------------------------ match
    def match_images(self, texture: NodeTexture, trajectory: FlownTrajectory, cam: Camera,
                     config: AnalysisConfig, observer: Observer) -> MeasuredLinks:
        store = getattr(texture.features, "store", None)
        if config.navigation_only or not isinstance(store, DistributedFeatures):
            return S.match_images(texture, trajectory, cam, config, observer)
        graph = trajectory.graph
        drift = (cumulative_drift_variance(graph.odometry_cov)
                 if len(graph.odometry_cov) == graph.n_nodes - 1 else None)
        search = search_candidates(texture.features, graph.states, cam.model, drift_var=drift)
        cand = search.candidates
        image_of = np.asarray(trajectory.image_index, np.int64)
        states = search.states
        client = self.client
        futures = []
        for a in range(0, len(cand), PAIRS_PER_TASK):
            rows = cand[a:a + PAIRS_PER_TASK]
            nodes, inverse = np.unique(rows, return_inverse=True)
            images = image_of[nodes]
            slice_of, local_of = store.slice_of[images], store.local_of[images]
            needed = {int(s): store.slices[int(s)] for s in np.unique(slice_of)}
            futures.append(client.submit(match_chunk, needed, inverse.reshape(-1, 2),
                                         search.pair_margin[a:a + len(rows)],
                                         None if states is None else states[nodes], slice_of, local_of,
                                         search.footprint_m, cam.mount_yaw_rad, pure=False))
        candidate_inliers = np.zeros(len(cand), np.int64)
        found_links = FoundLinks()
        try:
            for k, fut in enumerate(futures):
                inl, in_chunk = fut.result()
                fut.release()
                a = k * PAIRS_PER_TASK
                candidate_inliers[a:a + len(inl)] = inl
                found = found_links.add(a, in_chunk)
                if len(found):
                    observer.links_matched(cand[found])
                observer.stage_progress(Stage.MATCH, a + len(inl), len(cand))
        finally:
            for fut in futures:
                fut.cancel()
        return assemble_links(search, candidate_inliers, found_links, cam.model)
