"""ORB features and the feature-density score of one image.

Units: keypoints are in WORKING pixels (the image after the one downscale to
`working_width`), u to the right, v down, origin at the centre of the top-left
pixel. Because the camera's horizontal footprint spans the image width
(C_thresh, docs/camera.md), one footprint diameter is `size[0]` working pixels
whatever the camera's native resolution.
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence

import cv2
import numpy as np

from crlb.parallel import TaskMap

from .image_features import ImageFeatures
from .store import FeatureStore


def to_gray8(image: np.ndarray) -> np.ndarray:
    """Grey uint8 (H, W) from grey/BGR/BGRA uint8, uint16 or float images.

    uint8 passes unchanged. Deeper images (12/16-bit machine-vision cameras, float)
    are stretched between their 0.5 and 99.5 percentiles, so a 12-bit image stored in
    16 bits is not left nearly black by a fixed /256. Raises ValueError if the array
    cannot be an image.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise ValueError(f"not an image: shape {img.shape}")
    if img.dtype == np.bool_ or img.dtype.kind not in "uif":
        raise ValueError(f"not an image: dtype {img.dtype}")
    if img.dtype.kind == "f" or img.dtype.itemsize > 2 or img.dtype.kind == "i":
        img = np.nan_to_num(img.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    img = np.ascontiguousarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype == np.uint8:
        return img
    sample = img[::4, ::4] if img.size > 65536 else img
    lo, hi = np.percentile(sample, (0.5, 99.5))
    if not hi > lo:
        return np.zeros(img.shape, np.uint8)
    return cv2.convertScaleAbs(img.astype(np.float32), alpha=255.0 / (hi - lo), beta=-lo * 255.0 / (hi - lo))


def decode_image(buf: bytes | bytearray | memoryview | np.ndarray) -> np.ndarray | None:
    """Decode an encoded image (JPEG, PNG, ...) to grey, keeping its bit depth; None if undecodable."""
    arr = np.frombuffer(buf, np.uint8) if not isinstance(buf, np.ndarray) else buf.reshape(-1)
    if arr.size == 0:
        return None
    try:
        out = cv2.imdecode(arr, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    except cv2.error:
        return None
    return out


class FeatureExtractor:
    """ORB keypoints, descriptors and a density score per image (thread-safe).

    Parameters
    ----------
    working_width : images wider than this are downscaled once (INTER_AREA) to this
        width, aspect kept; narrower images are used as they are (never upscaled).
    n_features : ORB keypoint budget per image (an upper bound on k).
    fast_threshold : FAST intensity threshold (grey levels, after CLAHE).
    clahe_clip : CLAHE clip limit (0 disables CLAHE). CLAHE is applied before ORB
        because field imagery has vignetting, strobe hot spots and turbid low contrast:
        without it FAST's absolute threshold finds texture only where it is lit. The
        clip limit bounds the gain, so sensor noise on flat sand (a few grey levels) stays
        well below `fast_threshold`.
    clahe_tiles : CLAHE tile grid (columns, rows).
    grid_cols : columns of the density grid; rows follow the aspect ratio.
    cell_share : fraction of a cell's fair share of the budget (n_features / cells)
        at which a cell counts as fully textured.
    min_size : images whose working width or height is below this (pixels) give
        zero features.

    Density score: the ORB keypoints are binned into a grid of about square cells
    over the area where ORB can detect (the image inset by the ORB edge threshold);
    each cell scores min(count, cap) / cap with cap = cell_share * n_features / cells;
    the density is the mean over cells, in [0, 1]. It is the fraction of the image area
    holding a useful amount of texture: about 1 for a textured image (even when blur
    halves its keypoints), about 0 for a featureless one, about 1/cells (0.02 with the
    default 8 x 6 grid) for an image with a single textured corner however many
    keypoints that corner holds, and about 0.5 for an image half over featureless sand
    (ORB keeps the strongest corners, so they all fall in the textured half).
    """

    def __init__(self, working_width: int = 640, n_features: int = 1000, fast_threshold: int = 20,
                 clahe_clip: float = 2.0, clahe_tiles: tuple[int, int] = (8, 8), grid_cols: int = 8,
                 cell_share: float = 0.5, min_size: int = 64, edge_threshold: int = 31) -> None:
        if working_width < 16 or n_features < 1 or grid_cols < 1 or not 0 < cell_share <= 1:
            raise ValueError("FeatureExtractor: working_width >= 16, n_features >= 1, grid_cols >= 1, "
                             "0 < cell_share <= 1 required")
        self.working_width = int(working_width)
        self.n_features = int(n_features)
        self.fast_threshold = int(fast_threshold)
        self.clahe_clip = float(clahe_clip)
        self.clahe_tiles = (int(clahe_tiles[0]), int(clahe_tiles[1]))
        self.grid_cols = int(grid_cols)
        self.cell_share = float(cell_share)
        self.min_size = max(int(min_size), 2 * int(edge_threshold) + 2)
        self.edge_threshold = int(edge_threshold)
        self._local = threading.local()   # OpenCV algorithm objects hold buffers: one per thread

    def _tools(self) -> tuple[cv2.ORB, cv2.CLAHE | None]:
        t = self._local
        if not hasattr(t, "orb"):
            t.orb = cv2.ORB.create(nfeatures=self.n_features, edgeThreshold=self.edge_threshold,
                                   patchSize=self.edge_threshold, fastThreshold=self.fast_threshold)
            t.clahe = (cv2.createCLAHE(clipLimit=self.clahe_clip, tileGridSize=self.clahe_tiles)
                       if self.clahe_clip > 0 else None)
        return t.orb, t.clahe

    def prepare(self, image: np.ndarray) -> np.ndarray:
        """The working image: grey uint8, downscaled to working_width, CLAHE applied."""
        g = to_gray8(image)
        h, w = g.shape
        if w > self.working_width:
            wh = (self.working_width, max(1, int(round(h * self.working_width / w))))
            g = cv2.resize(g, wh, interpolation=cv2.INTER_AREA)
        _, clahe = self._tools()
        return clahe.apply(g) if clahe is not None else g

    def extract(self, image: np.ndarray | bytes | bytearray | memoryview | None) -> ImageFeatures:
        """Features of one image: an array (grey/colour, uint8/uint16/float, any size), encoded
        bytes (JPEG, PNG, ...), or None. Never raises on bad images: they give zero features
        with ok=False."""
        if isinstance(image, (bytes, bytearray, memoryview)):
            image = decode_image(image)
        if image is None:
            return ImageFeatures.empty()
        try:
            arr = np.asarray(image)
            if arr.ndim < 2 or arr.size == 0:
                return ImageFeatures.empty()
            orig = (int(arr.shape[1]), int(arr.shape[0]))
            work = self.prepare(arr)
            size = (int(work.shape[1]), int(work.shape[0]))
            if min(size) < self.min_size:
                return ImageFeatures.empty(orig, size, ok=False)
            orb, _ = self._tools()
            kps, desc = orb.detectAndCompute(work, None)
        except (cv2.error, ValueError, TypeError):
            return ImageFeatures.empty()
        if desc is None or len(kps) == 0:
            return ImageFeatures.empty(orig, size, ok=True)
        # numpy, not cv2.KeyPoint objects: ~100 bytes of Python object each would dominate memory.
        pts = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float32).reshape(-1, 2)
        octv = np.fromiter((k.octave for k in kps), np.int8, len(kps))
        resp = np.fromiter((k.response for k in kps), np.float32, len(kps))
        order = np.argsort(octv, kind="stable")     # grouped by level: see matching.octave_window
        pts, octv, resp = pts[order], octv[order], resp[order]
        desc = np.ascontiguousarray(desc[order], dtype=np.uint8)
        return ImageFeatures(pts, desc, size, orig, self.density(pts, size), True, octv, resp)

    def grid_shape(self, size: tuple[int, int]) -> tuple[int, int]:
        """(columns, rows) of the density grid for a working image of `size` (w, h)."""
        w, h = size
        iw, ih = max(1, w - 2 * self.edge_threshold), max(1, h - 2 * self.edge_threshold)
        rows = max(1, int(round(self.grid_cols * ih / iw)))
        return self.grid_cols, rows

    def density(self, keypoints: np.ndarray, size: tuple[int, int]) -> float:
        """Density score of keypoints (k, 2) in a working image of `size` (w, h); see the class doc."""
        cols, rows = self.grid_shape(size)
        if len(keypoints) == 0:
            return 0.0
        e = self.edge_threshold
        iw, ih = max(1, size[0] - 2 * e), max(1, size[1] - 2 * e)
        cu = np.clip(((keypoints[:, 0] - e) * cols / iw).astype(np.int64), 0, cols - 1)
        cv = np.clip(((keypoints[:, 1] - e) * rows / ih).astype(np.int64), 0, rows - 1)
        counts = np.bincount(cv * cols + cu, minlength=rows * cols)
        cap = max(1.0, self.cell_share * self.n_features / (rows * cols))
        return float(np.mean(np.minimum(counts, cap) / cap))

    def extract_many(self, images: Iterable, workers: int = 2,
                     progress: Callable[[int], None] | None = None) -> list[ImageFeatures]:
        """Features of every image of an iterable (arrays, encoded bytes or None), in order.

        Runs `workers` threads (OpenCV releases the GIL) with at most 2 * workers images in
        flight, so memory holds features, not images. Deterministic: results are per image.
        """
        with StreamingExtractor(self, workers=workers, progress=progress) as sink:
            for i, img in enumerate(images):
                sink.submit(i, img)
            with sink.results() as store:
                return list(store)


class StreamingExtractor:
    """Feed images as a log streams (e.g. from `SurveyLog`'s image_sink callback) and
    collect their features, extracting on `workers` threads with bounded look-ahead.

    >>> with StreamingExtractor(FeatureExtractor()) as sink:
    ...     reader(image_sink=lambda i, t, img: sink.submit(i, img))
    ...     features = sink.results(n_images)

    Results go into a FeatureStore (compact, on disk: memory does not grow with the mission);
    `on_features(index, features)` is called for each image, in order, when its features are in.
    """

    def __init__(self, extractor: FeatureExtractor, workers: int = 2,
                 progress: Callable[[int], None] | None = None, store: FeatureStore | None = None,
                 on_features: Callable[[int, ImageFeatures], None] | None = None) -> None:
        self.extractor = extractor
        self.workers = max(1, int(workers))
        self.progress = progress
        self.on_features = on_features
        # At most 2 * workers images in flight, handed back in submission order.
        self._map: TaskMap[tuple[int, object], tuple[int, ImageFeatures]] = TaskMap(
            self._extract, "thread" if self.workers > 1 else "inline", self.workers, window=2 * self.workers,
            label="feature extraction")
        self.store = store if store is not None else FeatureStore()
        self._count = 0

    def __enter__(self) -> StreamingExtractor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._map.close()

    def _extract(self, task: tuple[int, object]) -> tuple[int, ImageFeatures]:
        index, image = task
        return index, self.extractor.extract(image)  # type: ignore[arg-type]

    def _done(self, index: int, features: ImageFeatures) -> None:
        self.store.put(index, features)
        self._count += 1
        if self.on_features is not None:
            self.on_features(index, features)
        if self.progress is not None:
            self.progress(self._count)

    def submit(self, index: int, image: np.ndarray | bytes | bytearray | memoryview | None) -> None:
        """Queue image number `index` (array, encoded bytes or None); blocks when enough
        images are in flight."""
        for i, features in self._map.submit((int(index), image)):
            self._done(i, features)

    def results(self, n: int | None = None) -> FeatureStore:
        """The store of the features of images 0..n-1 (n defaults to 1 + the largest index
        seen); indices never submitted read as empty features (ok=False)."""
        for i, features in self._map.drain():
            self._done(i, features)
        if n is not None:
            self.store.reserve(n)
        return self.store


def densities(features: Sequence[ImageFeatures]) -> np.ndarray:
    """(n,) density scores of a feature list (a store's without reading its file)."""
    stored = getattr(features, "density", None)
    if stored is not None:
        return np.asarray(stored, dtype=float)
    return np.array([f.density for f in features], dtype=float)
