"""Photometric agreement of linked images in the mosaic frame (per-link NCC).

For a measured camera link (i, j), the two images are resampled (bilinear) onto one local
grid in the mosaic frame: north-up, the mosaic's resolution, on the mosaic's pixel lattice,
over the intersection of their footprints' bounding boxes; a grid pixel is compared when both
images cover it with full bilinear support. If the poses are right, the two resampled images
show the same seabed and agree; a wrong pose or a false registration places different seabed
on the same grid, and they do not.

Illumination. Real survey images are strobe-lit and seen through water: vignetting and the
strobe's fall-off give a gain that varies across each image (and the overlap lies on opposite
sides of the two images), backscatter adds a veil, turbidity lowers contrast. Each image is
therefore normalised locally, once, in its own pixels, before it is resampled: with B a box
filter with the standard deviation of a Gaussian of `normalise_sigma_m` (side sqrt(12) sigma;
a box costs the same at any width),

    d = I - B(I),   n = d / sqrt(B(d^2) + eps^2),

which removes any smooth gain and offset; eps (= min_texture_grey / 2) keeps locally flat
parts (sand, noise) from being blown up into texture. The scale, 5 cm, is a compromise: the
gain must be nearly constant over the box, or the texture's coarser parts come through
modulated by it differently in the two images (with a strobe falling to 35 % at the image
corners and half the contrast, right poses score a median 0.79 with 10 cm, 0.88 with 5 cm,
0.95 with 3 cm on the simulated seabed), while the box must keep enough of the texture above
the noise at the mosaic's resolution (with 3 cm, more dim low-contrast overlaps fall below
`min_texture_grey`). (n, d) are resampled together; the score
is the zero-mean normalised cross-correlation of n_i and n_j over the compared pixels, in [-1, 1].

Not scored (NaN, with a reason): a node without an image, fewer than `min_pixels`
compared pixels, or a flat overlap (rms of d below `min_texture_grey` grey levels in either
image: 8-bit quantisation and JPEG already give about 1 grey level of noise, so there the
score would measure noise; featureless sand is here).

Significance. Even unrelated images correlate by chance: for independent stationary fields
the sample correlation over N pixels has variance (Bartlett) Var(r) = (1/N) sum_k rho_i(k)
rho_j(k), the sum over lags of the product of the two autocorrelations. By Cauchy-Schwarz it is
at most (1/N) sqrt(E_i E_j) with E = sum_k rho(k)^2, which is a property of each image alone
(invariant to the rotation between them), so it is computed once per image (one DFT) and the
bound is used: `null_sigma` = sqrt(sqrt(E_i E_j) / N), the spread of the score of a link whose
images are unrelated (equality when the two textures have the same autocorrelation; the sum
runs over lags |k| <= ceil(normalise_sigma) pixels, beyond which the normalisation leaves
little correlation).

Flag. A link is flagged (`disagree`) when its score is below `ncc_min` = 0.3. The threshold is
derived from what a correct and a wrong placement give, not tuned to synthetic images: with
correct poses, the normalised images differ by independent noise, so r = SNR / (1 + SNR)
(SNR = texture-to-noise variance ratio); r < 0.3 needs noise variance above 2.3 times the
texture's, images ORB could not have registered. Differences that real imagery adds
(shadows turning with the heading, parallax over relief, turbidity) lower r but leave most of
the seabed shared, while a placement off by more than the texture's correlation length (a few
centimetres here) gives r = 0 +- null_sigma, below 0.3 with probability Phi(0.3 / null_sigma)
(99.9 % for null_sigma = 0.1). A score of at least ncc_min that is not z = 3 null_sigma above
chance is `uncertain`: the overlap holds too few independent samples to tell a wrong
placement that scored high by chance from a right one (thin overlaps).
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from .placement import footprint_corners, world_to_image

#: Reasons a link was not scored (LinkQuality.reason codes).
OK, NO_IMAGE, SMALL_OVERLAP, FLAT = 0, 1, 2, 3
REASONS = ("ok", "no image", "small overlap", "flat (featureless)")


@dataclass(frozen=True)
class QualityParams:
    """normalise_sigma_m : local normalisation scale, metres. min_texture_grey : rms grey
    levels of local texture below which an overlap is flat. min_pixels : fewest compared
    pixels. ncc_min : flag links scoring below this. z : how many null_sigma above chance a
    score must be to count as certain agreement."""

    normalise_sigma_m: float = 0.05
    min_texture_grey: float = 2.0
    min_pixels: int = 64
    ncc_min: float = 0.3
    z: float = 3.0


@dataclass(frozen=True)
class LinkScore:
    """Score of one link: ncc (NaN unless reason == OK), null_sigma, compared pixels, reason."""

    ncc: float
    null_sigma: float
    pixels: int
    reason: int


@dataclass
class LinkQuality:
    """Per-link photometric agreement.

    links : (k, 2) node pairs. ncc : (k,) zero-mean NCC of the normalised overlap, NaN where
    not scored. null_sigma : (k,) spread of the score for unrelated images (NaN if not
    computed). pixels : (k,) compared pixels. reason : (k,) int8 code into REASONS.
    disagree : (k,) scored links below params.ncc_min (a wrong pose or a false registration).
    uncertain : (k,) scored links at or above ncc_min but less than z null_sigma above chance.
    """

    links: np.ndarray
    ncc: np.ndarray
    null_sigma: np.ndarray
    pixels: np.ndarray
    reason: np.ndarray
    params: QualityParams = field(default_factory=QualityParams)

    @property
    def disagree(self) -> np.ndarray:
        return np.isfinite(self.ncc) & (self.ncc < self.params.ncc_min)

    @property
    def uncertain(self) -> np.ndarray:
        p = self.params
        with np.errstate(invalid="ignore"):
            return np.isfinite(self.ncc) & (self.ncc >= p.ncc_min) & (self.ncc < p.z * self.null_sigma)

    @property
    def median(self) -> float:
        """Median score over scored links (NaN if none)."""
        ok = np.isfinite(self.ncc)
        return float(np.median(self.ncc[ok])) if ok.any() else math.nan

    @property
    def n_scored(self) -> int:
        return int(np.count_nonzero(np.isfinite(self.ncc)))

    def counts(self) -> dict[str, int]:
        """Links per reason name."""
        return {name: int(np.count_nonzero(self.reason == code)) for code, name in enumerate(REASONS)}


@dataclass(frozen=True)
class PreparedImage:
    """An image ready for scoring: (h, w, 2) float32 planes (n, d) of the local normalisation,
    its affine (pixel -> ENU metres) and inverse, its footprint's bounding box (x0, y0, x1, y1),
    metres, and the acf_energy of n
    (sum of its squared autocorrelation over the lag window, see `acf_energy`)."""

    planes: np.ndarray
    affine: np.ndarray
    world_to_image: np.ndarray
    bbox: tuple[float, float, float, float]
    acf_energy: float


def prepare(image: np.ndarray, affine: np.ndarray, resolution_m: float,
            params: QualityParams = QualityParams()) -> PreparedImage:
    """Locally normalised planes of a uint8 grey image at about the mosaic resolution."""
    img = np.asarray(image, np.float32)
    a = np.asarray(affine, float)
    mpp = math.sqrt(abs(np.linalg.det(a[:, :2])))
    side = max(3, 2 * int(round(math.sqrt(12.0) * params.normalise_sigma_m / mpp / 2.0)) + 1)
    box = lambda x: cv2.blur(x, (side, side), borderType=cv2.BORDER_REFLECT)
    d = img - box(img)
    eps = 0.5 * params.min_texture_grey
    n = d / np.sqrt(box(d * d) + eps * eps)
    lag = int(math.ceil(params.normalise_sigma_m / mpp))
    corners = footprint_corners(a, (img.shape[1], img.shape[0]))
    (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
    return PreparedImage(np.dstack([n, d]), a, world_to_image(a), (float(x0), float(y0), float(x1), float(y1)),
                         acf_energy(n, lag))


def _grid_box(a: tuple[float, float, float, float], b: tuple[float, float, float, float],
              res: float) -> tuple[int, int, int, int] | None:
    """Global mosaic pixel box (c0, r0, c1, r1), half-open, of pixel centres inside the
    intersection of two footprint bounding boxes (x0, y0, x1, y1), metres."""
    x0, y0, x1, y1 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    if x1 <= x0 or y1 <= y0:
        return None
    # Pixel centres x = (c + 0.5) res, y = -(r + 0.5) res inside [x0, x1] x [y0, y1].
    c0, c1 = math.ceil(x0 / res - 0.5), math.floor(x1 / res - 0.5) + 1
    r0, r1 = math.ceil(-y1 / res - 0.5), math.floor(-y0 / res - 0.5) + 1
    if c1 <= c0 or r1 <= r0:
        return None
    return c0, r0, c1, r1


def _resample(p: PreparedImage, box: tuple[int, int, int, int], res: float) -> tuple[np.ndarray, np.ndarray]:
    """Planes on the grid box (h, w, 2) and where they have full bilinear support (bool):
    outside the image the warp reads NaN, so any pixel touching it is NaN."""
    c0, r0, c1, r1 = box
    # Grid pixel (col, row) -> world (res (c0 + col + 0.5), -res (r0 + row + 0.5)) -> image pixel.
    g = np.array([[res, 0.0, res * (c0 + 0.5)], [0.0, -res, -res * (r0 + 0.5)], [0.0, 0.0, 1.0]])
    m = p.world_to_image @ g
    out = cv2.warpAffine(p.planes, m, (c1 - c0, r1 - r0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=(math.nan, math.nan, math.nan, math.nan))
    return out, ~np.isnan(out[:, :, 0])


def acf_energy(z: np.ndarray, lag: int) -> float:
    """sum over lags |k| <= lag (each axis) of rho(k)^2, rho the autocorrelation of the
    zero-mean field z (biased estimate, from one zero-padded DFT)."""
    h, w = z.shape
    lag = max(0, min(lag, h - 1, w - 1))
    shape = (cv2.getOptimalDFTSize(h + lag), cv2.getOptimalDFTSize(w + lag))
    pad = np.zeros(shape, np.float32)
    pad[:h, :w] = z - z.mean()
    f = cv2.dft(pad, flags=cv2.DFT_COMPLEX_OUTPUT)
    s = cv2.idft(cv2.mulSpectrums(f, f, 0, conjB=True), flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
    rows = np.r_[shape[0] - lag:shape[0], 0:lag + 1]
    cols = np.r_[shape[1] - lag:shape[1], 0:lag + 1]
    acf = s[np.ix_(rows, cols)].astype(np.float64)
    if not acf[lag, lag] > 0:
        return math.nan
    return float(np.sum((acf / acf[lag, lag]) ** 2))


def score_prepared(pa: PreparedImage, pb: PreparedImage, resolution_m: float,
                   params: QualityParams = QualityParams()) -> LinkScore:
    """Photometric agreement of two prepared images on a common grid of `resolution_m`."""
    res = float(resolution_m)
    box = _grid_box(pa.bbox, pb.bbox, res)
    if box is None:
        return LinkScore(math.nan, math.nan, 0, SMALL_OVERLAP)
    ga, va = _resample(pa, box, res)
    gb, vb = _resample(pb, box, res)
    mask = va & vb
    n = int(np.count_nonzero(mask))
    if n < params.min_pixels:
        return LinkScore(math.nan, math.nan, n, SMALL_OVERLAP)
    da, db = ga[:, :, 1][mask], gb[:, :, 1][mask]
    texture = math.sqrt(min(float(np.dot(da, da)), float(np.dot(db, db))) / n)
    if texture < params.min_texture_grey:
        return LinkScore(math.nan, math.nan, n, FLAT)
    na, nb = ga[:, :, 0][mask], gb[:, :, 0][mask]
    na = na - na.mean()
    nb = nb - nb.mean()
    den = math.sqrt(float(np.dot(na, na)) * float(np.dot(nb, nb)))
    if not den > 0:
        return LinkScore(math.nan, math.nan, n, FLAT)
    r = float(np.dot(na, nb)) / den
    sig = math.sqrt(math.sqrt(pa.acf_energy * pb.acf_energy) / n)
    return LinkScore(r, sig, n, OK)


def score_link(img_a: np.ndarray, affine_a: np.ndarray, img_b: np.ndarray, affine_b: np.ndarray,
               resolution_m: float, params: QualityParams = QualityParams()) -> LinkScore:
    """Photometric agreement of two placed images (uint8 grey, image pixel -> ENU metres affines)
    on a common grid of `resolution_m` metres per pixel (the mosaic's)."""
    return score_prepared(prepare(img_a, affine_a, resolution_m, params),
                          prepare(img_b, affine_b, resolution_m, params), resolution_m, params)


class LinkSchedule:
    """Which links each image completes as the images stream past, and which earlier images
    are no longer needed: the bookkeeping of a meter that holds an image only until its last
    link has met its other image.

    links : (k, 2) node pairs.
    """

    def __init__(self, links: np.ndarray) -> None:
        self.links = np.asarray(links, np.int64).reshape(-1, 2)
        self._by_node: dict[int, list[int]] = {}
        for idx, (i, j) in enumerate(self.links.tolist()):
            self._by_node.setdefault(i, []).append(idx)
            self._by_node.setdefault(j, []).append(idx)
        self._pending = {n: len(v) for n, v in self._by_node.items()}   # links whose other image is to come
        self._seen: set[int] = set()

    def arrive(self, node: int) -> tuple[list[tuple[int, int]], list[int]] | None:
        """Node `node`'s image is here: ([(link row, other node)] the links whose other node
        came before, [earlier nodes with no link left to complete]); None when the node has no
        link or came before."""
        if node not in self._by_node or node in self._seen:
            return None
        self._seen.add(node)
        completed, released = [], []
        for idx in self._by_node[node]:
            i, j = self.links[idx]
            other = int(j if i == node else i)
            if other not in self._seen:
                continue
            completed.append((idx, other))
            self._pending[other] -= 1
            self._pending[node] -= 1
            if self._pending[other] == 0:
                released.append(other)
        return completed, released

    def waiting(self, node: int) -> bool:
        """Whether a link of `node` still waits for its other image."""
        return self._pending.get(node, 0) > 0


class LinkQualityMeter:
    """Scores links while images stream past in mission order, holding only the images that
    a later link still needs (in a lawnmower survey: about one trackline's worth, at the
    mosaic's resolution, a few kB each).

    links : (k, 2) node pairs. resolution_m : the mosaic's metres per pixel.
    """

    def __init__(self, links: np.ndarray, resolution_m: float, params: QualityParams = QualityParams()) -> None:
        self.schedule = LinkSchedule(links)
        self.links = self.schedule.links
        self.resolution_m = float(resolution_m)
        self.params = params
        k = len(self.links)
        self._ncc = np.full(k, math.nan)
        self._sig = np.full(k, math.nan)
        self._px = np.zeros(k, np.int64)
        self._reason = np.full(k, NO_IMAGE, np.int8)
        self._held: dict[int, PreparedImage] = {}
        self.peak_held = 0

    def add(self, node: int, image: np.ndarray | None, affine: np.ndarray | None) -> list[tuple[int, LinkScore]]:
        """Image of `node` (uint8 grey at about the mosaic resolution, or None) and its affine.
        Returns the links (row of `links`, score) this image completed with a score."""
        node = int(node)
        scored: list[tuple[int, LinkScore]] = []
        arrived = self.schedule.arrive(node)
        if arrived is None:
            return scored
        completed, released = arrived
        mine: PreparedImage | None = None
        for idx, other in completed:
            held = self._held.get(other)
            if image is not None and affine is not None and held is not None:
                if mine is None:
                    mine = prepare(image, affine, self.resolution_m, self.params)
                a, b = (held, mine) if other == self.links[idx, 0] else (mine, held)
                s = score_prepared(a, b, self.resolution_m, self.params)
                self.record(idx, s)
                scored.append((idx, s))
        for other in released:
            self._held.pop(other, None)
        if image is not None and affine is not None and self.schedule.waiting(node):
            self._held[node] = mine or prepare(image, affine, self.resolution_m, self.params)
            self.peak_held = max(self.peak_held, len(self._held))
        return scored

    def record(self, idx: int, s: LinkScore) -> None:
        """Set link `idx`'s score (one computed by another meter of the same links)."""
        self._ncc[idx], self._sig[idx] = s.ncc, s.null_sigma
        self._px[idx], self._reason[idx] = s.pixels, s.reason

    def result(self) -> LinkQuality:
        return LinkQuality(self.links.copy(), self._ncc.copy(), self._sig.copy(), self._px.copy(),
                           self._reason.copy(), self.params)


def score_links(frames: Iterable[tuple[int, np.ndarray | None, np.ndarray | None]], links: np.ndarray,
                resolution_m: float, params: QualityParams = QualityParams()) -> LinkQuality:
    """LinkQuality of `links` from (node, image, affine) triples (see LinkQualityMeter)."""
    meter = LinkQualityMeter(links, resolution_m, params)
    for node, image, affine in frames:
        meter.add(node, image, affine)
    return meter.result()
