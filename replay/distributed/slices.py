"""The worker's half of one huge mission: a time slice of the log's images read, decoded and
turned into ORB features where it runs; its features stay there (`SliceImages`), only their
per-image numbers travel (`SliceSummary`).

Each worker opens the log itself and reads the image topic over [start_ns, end_ns) through the
file's index (MCAP chunk indexes; rosbags' start/stop for bags), decoding each image exactly as
the single-process reader does (`replay.logs.image_pipe.decode_payload`, the 16-bit shift of the
whole topic given by the driver) and extracting its features with the same `FeatureExtractor`.
Feature arrays are kept in the dtypes `FeatureStore` keeps, so a pair matched here sees the
same numbers as a pair matched from the store.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vision.features import ImageFeatures


@dataclass(frozen=True)
class SliceSpec:
    """One slice: the log, its image topic and type, the log-time range [start_ns, end_ns) (None:
    open), the topic's 16-bit shift (None: set by the slice's first 16-bit image), and whether to
    make the recording's thumbnails."""

    path: str
    topic: str
    msgtype: str
    start_ns: int | None
    end_ns: int | None
    mono16_shift: int | None
    thumbnails: bool


class PackedFeatures:
    """The features of a slice's images in a few flat arrays (what `FeatureStore` holds per
    image, without the file): picklable, so dask can move it to the worker that matches a pair."""

    def __init__(self, features: list[ImageFeatures]) -> None:
        counts = np.array([f.n for f in features], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        k = int(self.offsets[-1])
        self.keypoints = np.zeros((k, 2), np.float32)
        self.responses = np.zeros(k, np.float32)
        self.descriptors = np.zeros((k, 32), np.uint8)
        self.octaves = np.zeros(k, np.int8)
        self.sizes = np.zeros((len(features), 4), np.int32)        # working w, h, original w, h
        self.density = np.array([f.density for f in features], float)
        self.ok = np.array([f.ok for f in features], bool)
        self.extras = np.array([f.octaves is not None and f.responses is not None for f in features], bool)
        for i, f in enumerate(features):
            a, b = self.offsets[i], self.offsets[i + 1]
            self.keypoints[a:b] = np.asarray(f.keypoints, np.float32).reshape(-1, 2)
            self.descriptors[a:b] = np.asarray(f.descriptors, np.uint8).reshape(-1, 32)
            if f.responses is not None:
                self.responses[a:b] = np.asarray(f.responses, np.float32).reshape(-1)
            if f.octaves is not None:
                self.octaves[a:b] = np.asarray(f.octaves, np.int8).reshape(-1)
            self.sizes[i] = (*f.size, *f.original_size)

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def __len__(self) -> int:
        return len(self.ok)

    def __getitem__(self, i: int) -> ImageFeatures:
        """Image i's features as `FeatureStore` returns them (density rounded to float32)."""
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        w, h, ow, oh = (int(v) for v in self.sizes[i])
        extras = bool(self.extras[i])
        return ImageFeatures(self.keypoints[a:b], self.descriptors[a:b], (w, h), (ow, oh),
                             float(np.float32(self.density[i])), bool(self.ok[i]),
                             self.octaves[a:b] if extras else None, self.responses[a:b] if extras else None)


@dataclass
class SliceImages:
    """A slice as read on its worker: per image its log time and header stamp (ns; 0 when the
    header has none or a zero one), whether it has a header, the decoding error (None when it
    decoded), the decoded (height, width) (0, 0 when not), the features, and the recording's
    JPEG thumbnail; the first image's frame_id; the reader's warnings (damage, undecodable
    messages) of this slice."""

    log_ns: np.ndarray
    stamp_ns: np.ndarray
    has_header: np.ndarray
    errors: list[str | None]
    shapes: np.ndarray
    features: PackedFeatures
    thumbnails: list[bytes | None]
    frame_id: str | None
    warnings: list[str]


@dataclass(frozen=True)
class SliceSummary:
    """What of a slice the driver needs: everything of `SliceImages` but the feature arrays and
    the thumbnails (density at full precision, as the observers see it)."""

    log_ns: np.ndarray
    stamp_ns: np.ndarray
    has_header: np.ndarray
    errors: list[str | None]
    shapes: np.ndarray
    ok: np.ndarray
    counts: np.ndarray
    density: np.ndarray
    sizes: np.ndarray
    frame_id: str | None
    warnings: list[str]

    def __len__(self) -> int:
        return len(self.log_ns)


def read_slice(spec: SliceSpec) -> SliceImages:
    """Read, decode and extract the features of the slice's images (runs on a worker)."""
    from ..logs import convert as C
    from ..logs.image_pipe import decode_payload, image_payload
    from ..logs.logfile import open_log
    from ..record.recorder import encode_image
    from ..vision.features import FeatureExtractor

    scaler = C.Mono16Scaler()
    scaler.shift = spec.mono16_shift
    extractor = FeatureExtractor()
    log_ns: list[int] = []
    stamp_ns, has_header, errors, shapes, feats, thumbs = [], [], [], [], [], []
    frame_id = None
    with open_log(spec.path) as log:
        src = log.source
        before = len(src.warnings)
        for _, t_ns, msg in src.messages({spec.topic}, spec.start_ns, spec.end_ns):
            header = getattr(msg, "header", None)
            if not log_ns:
                frame_id = str(header.frame_id) if header is not None else ""
            log_ns.append(int(t_ns))
            stamp_ns.append(C.stamp_ns(msg) or 0)
            has_header.append(header is not None)
            img, err = decode_payload(image_payload(msg, spec.msgtype), 1, scaler)
            errors.append(err)
            shapes.append((0, 0) if img is None else img.shape[:2])
            feats.append(extractor.extract(img))
            thumbs.append(encode_image(img) if spec.thumbnails and img is not None else None)
        warnings = src.warnings[before:]
    return SliceImages(np.array(log_ns, np.int64), np.array(stamp_ns, np.int64), np.array(has_header, bool),
                       errors, np.array(shapes, np.int64).reshape(-1, 2), PackedFeatures(feats), thumbs,
                       frame_id, list(warnings))


def slice_summary(s: SliceImages) -> SliceSummary:
    """The slice's per-image numbers (runs where the slice is)."""
    f = s.features
    return SliceSummary(s.log_ns, s.stamp_ns, s.has_header, s.errors, s.shapes, f.ok.copy(), f.counts,
                        f.density.copy(), f.sizes.copy(), s.frame_id, s.warnings)


def slice_thumbnails(s: SliceImages, local: list[int]) -> list[tuple[bytes | None, np.ndarray]]:
    """(thumbnail, keypoints) of the given images of the slice, for the recording."""
    return [(s.thumbnails[i] if i < len(s.thumbnails) else None, s.features[i].keypoints.copy()) for i in local]


def slice_features(s: SliceImages, i: int) -> ImageFeatures:
    """One image's features (for a consumer on the driver that needs them)."""
    return s.features[i]


def match_chunk(slices: dict[int, SliceImages], pairs: np.ndarray, margins: np.ndarray,
                states: np.ndarray | None, slice_of: np.ndarray, local_of: np.ndarray, footprint_m: float,
                camera_yaw: float) -> tuple[np.ndarray, list]:
    """`replay.vision.matching.match_candidates` on a worker: pairs (k, 2) index the chunk's
    nodes 0..u-1, whose image lies at slices[slice_of[u]][local_of[u]]; states (u, 3)."""
    from ..vision.matching import MatchParams, match_candidates

    def features_of(u: int) -> ImageFeatures:
        return slices[int(slice_of[u])].features[int(local_of[u])]

    return match_candidates(features_of, pairs, margins, states, footprint_m, MatchParams(), camera_yaw)
