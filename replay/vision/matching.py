"""Pairwise registration of ORB features and measured camera links.

Geometry (camera convention, docs/camera.md). The camera looks down and is mounted at a yaw
psi (`camera_yaw`, rad, counter-clockwise about body +z): image +u lies along body forward
rotated by psi, image +v along body starboard rotated by psi (psi = 0: +u forward, +v
starboard). With F = diag(1, -1) (the reflection of the v axis), R(a) the 2-D rotation by a
and m metres per pixel, a pixel p of node i's image, centre c, sees the seabed point

    w = X_i + R(theta_i) R(psi) F (p - c) m = X_i + R(theta_i + psi) F (p - c) m.

A point seen in images a (node i) and b (node j) then satisfies (F F = I, F R(a) F = R(-a))

    p_a - c_a = R(-dtheta) (p_b - c_b) + F R(-psi) R(-theta_i) (X_j - X_i) / m,

with dtheta = theta_j - theta_i. So a fitted similarity `A` (pixels of b -> pixels of a) has
the rotation -dtheta whatever the mount: rel_heading = -atan2(A10, A00). The centre of b
lands at A c_b in a, and the body-frame offset of node j from node i (metres, FLU, in i's
frame: R(-theta_i) (X_j - X_i)) is R(psi) F (A c_b - c_a) m = R(psi) (du, -dv) m. In
footprint diameters it is R(psi) (du, -dv) / D. The footprint of the paper is the circle of
diameter = image width centred on the image centre, so gamma = |A c_b - c_a| / D (a rotation
keeps lengths) with D the mean of the two diameters in a's pixels (W_a and s * W_b: equal at
equal altitude), and overlap = crlb.overlap_ratio(gamma). The guided search
(`overlap_subsets`) runs the same relation forwards: the dead-reckoned body offset predicts
the pixel translation c_a + F R(-psi) offset / m - R(-dtheta) c_b.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal, TypeGuard

import cv2
import numpy as np

from crlb.geometry import world_to_body, wrap_angle
from crlb.graph import PoseGraph
from crlb.parallel import Fallback, Mode, ordered_map, start_method
from crlb.sensors import SensorModel, gamma_from_overlap, overlap_ratio

from . import process_matching
from .features import ImageFeatures
from .hamming import knn2, knn2_blocks
from .pairs import candidate_pairs, default_margin
from .store import feature_numbers

#: Pairs per task on threads, or in this thread (progress and on_links are told after each).
CHUNK_PAIRS = 32


@dataclass(frozen=True)
class MatchParams:
    """Registration settings.

    ratio : Lowe ratio test on Hamming distances (best < ratio * second best).
    ransac_px : RANSAC reprojection threshold, working pixels.
    max_iters, confidence : RANSAC iterations cap and confidence.
    min_matches : fewer ratio-test matches than this -> no fit.
    max_scale_change : reject fits whose scale (b -> a) is outside [1/x, x]: altitude
        does not change that much between overlapping images; wild scales are false fits.
    estimator : "similarity" (4 DOF, cv2.estimateAffinePartial2D; right for a
        downward camera over a locally flat seabed) or "homography" (8 DOF,
        cv2.findHomography; rotation and scale then come from its Jacobian at b's centre).
    min_inliers : a fit with fewer RANSAC inliers is not a link.
    min_overlap : a fit whose measured footprint overlap is below this is not a link
        (a thin shared strip registers translation but barely rotation; the paper's
        sigma law is near sigma_c0 there anyway).
    octave_window : match a keypoint only against keypoints of the other image within this
        many ORB pyramid levels (None: against all). At survey altitude the scale between
        overlapping images is near 1, so a corner is found at the same level +-1; the
        window cuts the brute-force cost about 2.5x and keeps (often adds) inliers, because
        the ratio test is not spoiled by look-alikes at unrelated scales. Use None or 2 if
        altitude changes by more than ~20% between overlapping images.
    max_rotation_sigma : a fit whose rotation standard error (PairMatch.rotation_sigma) is
        above this is not a link: its inliers are too few or too bunched (one rock) to fix
        the relative heading. 0.25 deg keeps 1 deg errors 4 sigma out.
    keypoint_sigma_px : floor of the keypoint position noise in that estimate, px.
    refit_rounds : after RANSAC, the similarity is refitted by least squares to the points
        within ransac_px of it, up to this many times (`refit_similarity`; 0: RANSAC's model as
        OpenCV refines it). The link sigmas of `registration_sigmas` are those of that fit.
    max_pair_keypoints, cap_max_gamma : measure_links policy for guided pairs whose
        dead-reckoned gamma is below cap_max_gamma (high overlap): match at most this many
        keypoints per image, the strongest by ORB response among those that can lie in the
        common area (None: all). Lower-overlap pairs, and unguided matching, use every
        keypoint, since there a cap would starve the small common area.
        A corner strong in one view is strong in the other, so the choice is consistent
        across the pair (random thinning to K of n would keep only (K/n)^2 of the true
        correspondences); it bounds the quadratic brute-force cost of high-overlap pairs
        (1000 -> 500 keypoints: 4x cheaper) while they keep well over 100 inliers.
    """

    ratio: float = 0.8
    ransac_px: float = 3.0
    max_iters: int = 2000
    confidence: float = 0.995
    min_matches: int = 8
    max_scale_change: float = 1.5
    estimator: Literal["similarity", "homography"] = "similarity"
    min_inliers: int = 20
    min_overlap: float = 0.05
    octave_window: int | None = 1
    max_rotation_sigma: float = math.radians(0.25)
    keypoint_sigma_px: float = 0.7
    max_pair_keypoints: int | None = 500
    cap_max_gamma: float = 0.5
    refit_rounds: int = 3


@dataclass(frozen=True)
class PairMatch:
    """Registration of image b (node j) onto image a (node i).

    matches : ratio-test survivors; inliers : RANSAC inliers.
    transform : (2, 3) similarity, or (3, 3) homography, mapping b working px -> a working px.
    scale : scale of the mapping (about 1 at equal altitude).
    rel_heading : theta_j - theta_i, rad in (-pi, pi] (positive: j yawed CCW of i).
    offset : (2,) body-frame offset (forward, left) of b's footprint centre from a's, in
        footprint diameters (multiply by C_thresh for metres).
    gamma : |offset| (centre distance over footprint diameter).
    overlap : crlb.overlap_ratio(gamma), circular footprints.
    rotation_sigma : standard error of the fitted rotation from the inliers' 2-D residual RMS
        (floored at keypoint_sigma_px) and spread, rad: the acceptance test (`is_link`).
    bearing_sigma, heading_sigma : the registration's own noise of the link's two measurements,
        rad: the standard errors of the bearing of b's image centre and of the relative heading
        from the Fisher information of the fitted similarity (`registration_sigmas`); NaN where
        it has none (a homography fit, a centre on top of a's).
    """

    matches: int
    inliers: int
    transform: np.ndarray
    scale: float
    rel_heading: float
    offset: np.ndarray
    gamma: float
    overlap: float
    rotation_sigma: float = 0.0
    bearing_sigma: float = math.nan
    heading_sigma: float = math.nan

    @property
    def bearing_body(self) -> float:
        """Direction of node j seen from node i in i's body frame, rad (CCW from forward)."""
        return float(math.atan2(self.offset[1], self.offset[0]))


def _centre(size: tuple[int, int]) -> np.ndarray:
    return np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])


def ratio_matches(da: np.ndarray, db: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (qa, tb) of a's descriptors whose Hamming nearest neighbour in b passes the
    ratio test: the matches of BFMatcher(NORM_HAMMING).knnMatch(k=2) + Lowe's test, from an
    exact two-nearest-neighbour search (`hamming.knn2`) returned as arrays."""
    if len(da) == 0 or len(db) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    dist, idx = knn2(da, db)
    ok = dist[:, 0] < ratio * dist[:, 1]
    q = np.flatnonzero(ok)
    return q, idx[q, 0]


def _octave_matches(da: np.ndarray, oa: np.ndarray, db: np.ndarray, ob: np.ndarray, ratio: float,
                    window: int) -> tuple[np.ndarray, np.ndarray]:
    """`ratio_matches` restricted to pyramid levels within +-window; oa, ob ascending."""
    levels = np.unique(oa)
    a_lo, a_hi = np.searchsorted(oa, levels), np.searchsorted(oa, levels + 1)
    b_lo, b_hi = np.searchsorted(ob, levels - window), np.searchsorted(ob, levels + window + 1)
    blocks = list(zip(a_lo.tolist(), a_hi.tolist(), b_lo.tolist(), b_hi.tolist()))
    dist, idx = knn2_blocks(np.ascontiguousarray(da), np.ascontiguousarray(db), blocks)
    q = np.flatnonzero(dist[:, 0] < ratio * dist[:, 1])
    return q, idx[q, 0]


def _mount(camera_yaw: float) -> np.ndarray:
    """R(psi): image axes (u, -v) -> body axes (x forward, y left)."""
    c, s = math.cos(camera_yaw), math.sin(camera_yaw)
    return np.array([[c, -s], [s, c]])


def fit_pair(fa: ImageFeatures, fb: ImageFeatures, params: MatchParams = MatchParams(),
             subset_a: np.ndarray | None = None, subset_b: np.ndarray | None = None,
             camera_yaw: float = 0.0) -> PairMatch | None:
    """Register b onto a without acceptance thresholds (min_inliers / min_overlap).

    subset_a / subset_b : optional keypoint indices to match (e.g. those that can lie in
    the predicted overlap). camera_yaw : the mount yaw psi, rad (module docstring): the
    offset is returned in the body frame, R(psi) (du, -dv) / D. None when there are too few
    matches, RANSAC finds no model, or the scale is implausible.
    """
    ia = np.arange(fa.n) if subset_a is None else np.asarray(subset_a, np.int64)
    ib = np.arange(fb.n) if subset_b is None else np.asarray(subset_b, np.int64)
    if len(ia) < params.min_matches or len(ib) < max(2, params.min_matches):
        return None
    if params.octave_window is not None and fa.octaves is not None and fb.octaves is not None:
        q, t = _octave_matches(fa.descriptors[ia], fa.octaves[ia], fb.descriptors[ib], fb.octaves[ib],
                               params.ratio, int(params.octave_window))
    else:
        q, t = ratio_matches(fa.descriptors[ia], fb.descriptors[ib], params.ratio)
    if len(q) < params.min_matches:
        return None
    pa = fa.keypoints[ia[q]].astype(np.float64)
    pb = fb.keypoints[ib[t]].astype(np.float64)
    ca, cb = _centre(fa.size), _centre(fb.size)
    if params.estimator == "homography":
        H, mask = cv2.findHomography(pb, pa, cv2.RANSAC, params.ransac_px, maxIters=params.max_iters,
                                     confidence=params.confidence)
        if H is None or mask is None or not np.all(np.isfinite(H)):
            return None
        pts = np.array([cb, cb + (1.0, 0.0), cb + (0.0, 1.0)]).reshape(-1, 1, 2)
        m = cv2.perspectiveTransform(pts, H).reshape(-1, 2)
        jac = np.stack([m[1] - m[0], m[2] - m[0]], axis=1)          # columns: d/du, d/dv
        phi = math.atan2(jac[1, 0] - jac[0, 1], jac[0, 0] + jac[1, 1])  # closest rotation
        scale = math.sqrt(abs(np.linalg.det(jac)))
        centre_b_in_a = m[0]
        transform = H
        mapped = cv2.perspectiveTransform(pb.reshape(-1, 1, 2), H).reshape(-1, 2)
    else:
        A, mask = cv2.estimateAffinePartial2D(pb, pa, method=cv2.RANSAC,
                                              ransacReprojThreshold=params.ransac_px,
                                              maxIters=params.max_iters, confidence=params.confidence,
                                              refineIters=10)
        if A is None or mask is None or not np.all(np.isfinite(A)):
            return None
        A, mask = refit_similarity(pb, pa, A, mask, params.ransac_px, params.refit_rounds)
        phi = math.atan2(A[1, 0], A[0, 0])
        scale = math.hypot(A[0, 0], A[1, 0])
        centre_b_in_a = A[:, :2] @ cb + A[:, 2]
        transform = A
        mapped = pb @ A[:, :2].T + A[:, 2]
    if not (1.0 / params.max_scale_change <= scale <= params.max_scale_change):
        return None
    inl = mask.ravel().astype(bool)
    # Standard error of the fitted rotation, sigma_px / sqrt(sum |p - mean|^2) over the inliers
    # (least squares of a similarity): large when the inliers sit in one small cluster (a single
    # rock in sand), where the translation is fine but the rotation is not determined.
    pin = pa[inl]
    resid = np.sqrt(np.mean(np.sum((mapped[inl] - pin) ** 2, axis=1))) if inl.any() else np.inf
    spread = math.sqrt(float(np.sum((pin - pin.mean(axis=0)) ** 2))) if len(pin) > 1 else 0.0
    rot_sigma = max(float(resid), params.keypoint_sigma_px) / spread if spread > 0 else math.inf
    diameter = 0.5 * (fa.size[0] + scale * fb.size[0])
    du, dv = centre_b_in_a - ca
    offset = _mount(camera_yaw) @ np.array([du, -dv]) / diameter
    gamma = float(np.hypot(*offset))
    b_sigma, h_sigma = (registration_sigmas(pb[inl], mapped[inl] - pin, cb, float(np.hypot(du, dv)), scale,
                                            params.keypoint_sigma_px)
                        if params.estimator == "similarity" else (math.nan, math.nan))
    return PairMatch(matches=int(len(q)), inliers=int(np.count_nonzero(inl)), transform=transform,
                     scale=float(scale), rel_heading=float(wrap_angle(-phi)), offset=offset, gamma=gamma,
                     overlap=float(overlap_ratio(gamma)), rotation_sigma=float(rot_sigma),
                     bearing_sigma=b_sigma, heading_sigma=h_sigma)


def refit_similarity(pb: np.ndarray, pa: np.ndarray, A: np.ndarray, mask: np.ndarray, threshold_px: float,
                     rounds: int) -> tuple[np.ndarray, np.ndarray]:
    """The similarity A (2, 3) (b px -> a px) refitted by least squares to the correspondences
    (pb, pa) (n, 2) within threshold_px of it, `rounds` times at most (until the inliers stop
    changing); returns (A, inlier mask (n, 1) uint8). RANSAC's inliers are those of a model
    fitted to two noisy points, and OpenCV refines the model on them alone: a subset cut by
    a wrong model, which on keypoint noise alone left the rotation 1.6 times more scattered than
    the least-squares fit of the same points (a Monte Carlo, tests/replay/vision). Classified
    again against the refined model, the inliers are the points within the threshold of the
    fit, and the fit is the least-squares one whose Fisher information `registration_sigmas`
    gives. rounds = 0: A and mask unchanged."""
    keep = mask.ravel().astype(bool)
    for _ in range(rounds):
        inside = np.linalg.norm(pb @ A[:, :2].T + A[:, 2] - pa, axis=1) < threshold_px
        if inside.sum() < 3 or (np.array_equal(inside, keep) and _ > 0):
            break
        keep = inside
        mb, ma = pb[keep].mean(axis=0), pa[keep].mean(axis=0)
        qb, qa = pb[keep] - mb, pa[keep] - ma
        S = float(np.sum(qb * qb))
        if not S > 0:
            break
        a = float(np.sum(qb * qa)) / S                                    # s cos(phi)
        b = float(np.sum(qb[:, 0] * qa[:, 1] - qb[:, 1] * qa[:, 0])) / S  # s sin(phi)
        M = np.array([[a, -b], [b, a]])
        A = np.column_stack([M, ma - M @ mb])
    return A, keep.astype(np.uint8).reshape(-1, 1)


def registration_sigmas(points_b: np.ndarray, residuals: np.ndarray, centre_b: np.ndarray, offset_px: float,
                        scale: float, floor_px: float) -> tuple[float, float]:
    """(bearing sigma, relative-heading sigma), rad, of a similarity fitted by least squares to
    the inliers: points_b (n, 2) their pixels in b, residuals (n, 2) of the fit in a's pixels,
    centre_b b's image centre (px), offset_px |A c_b - c_a| (a's px), scale the fit's scale.

    The fit p_a = M (p_b - m_b) + t', M = [[a, -b], [b, a]] (m_b the inliers' centroid in b), is
    linear in (a, b, t'); with independent keypoint noise sigma per coordinate its normal matrix
    is diag(S, S, n, n) / sigma^2, S = sum |p_b - m_b|^2, so Cov(a, b) = sigma^2 / S I and
    Cov(t') = sigma^2 / n I, independent. Then
    - the rotation phi = atan2(b, a) has Var = sigma^2 / (s^2 S) (s^2 = a^2 + b^2);
    - b's centre lands at c = M d + t', d = c_b - m_b, and M d = [[d_u, -d_v], [d_v, d_u]] (a, b)^T,
      so Cov(c) = sigma^2 (1/n + |d|^2 / S) I: isotropic, in a's pixels. The bearing is the
      direction of c - c_a, so its std is the lateral std over the distance, sqrt(that) / |c - c_a|
      (the mount rotation and the reflection keep it; the scale's uncertainty is the along-range
      part of the same covariance and leaves the bearing).
    sigma is estimated from the residuals, sqrt(sum |r|^2 / (2n - 4)) (4 parameters), floored at
    floor_px. The two are correlated (both move with (a, b)) where the inliers' centroid is far
    from b's centre; the pose graph takes them as independent. NaN where undefined (fewer than 3
    inliers, no spread, c on top of c_a)."""
    n = len(points_b)
    if n < 3 or not offset_px > 0:
        return math.nan, math.nan
    centred = points_b - points_b.mean(axis=0)
    S = float(np.sum(centred * centred))
    if not S > 0:
        return math.nan, math.nan
    sigma = max(math.sqrt(float(np.sum(residuals * residuals)) / (2 * n - 4)), floor_px)
    d2 = float(np.sum((np.asarray(centre_b, dtype=float) - points_b.mean(axis=0)) ** 2))
    return sigma * math.sqrt(1.0 / n + d2 / S) / offset_px, sigma / (scale * math.sqrt(S))


def is_link(m: PairMatch | None, params: MatchParams = MatchParams()) -> TypeGuard[PairMatch]:
    """True when a registration is good enough to be a measured camera link."""
    return m is not None and m.inliers >= params.min_inliers and m.overlap >= params.min_overlap \
        and m.gamma < 1.0 and m.rotation_sigma <= params.max_rotation_sigma


def match_pair(fa: ImageFeatures, fb: ImageFeatures, params: MatchParams = MatchParams(),
               subset_a: np.ndarray | None = None, subset_b: np.ndarray | None = None,
               camera_yaw: float = 0.0) -> PairMatch | None:
    """Register b (node j) onto a (node i): Hamming kNN + ratio test, RANSAC similarity
    (or homography). The PairMatch if it is a link (>= min_inliers, overlap >= min_overlap),
    else None. camera_yaw: the mount yaw, rad (see fit_pair)."""
    m = fit_pair(fa, fb, params, subset_a, subset_b, camera_yaw)
    return m if is_link(m, params) else None


def overlap_subsets(fa: ImageFeatures, fb: ImageFeatures, state_a: np.ndarray, state_b: np.ndarray,
                    footprint_m: float, margin_m: float,
                    heading_tol: float = math.radians(5.0), camera_yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints of a and of b that can lie in the two images' common area, given the
    dead-reckoned states [x, y, theta] (ENU m, rad) of both nodes, the footprint width
    footprint_m (= C_thresh), the position uncertainty margin_m and the mount yaw camera_yaw
    (rad): the predicted translation from b's pixels to a's is c_a + F R(-psi) offset / m -
    R(-dtheta) c_b (module docstring). Guided matching: only these can match, and brute-force
    cost falls with the product of the subset sizes.
    """
    (wa, ha), (wb, hb) = fa.size, fb.size
    mpp = footprint_m / wa                       # metres per working pixel of a
    # Scalar arithmetic on purpose: this runs for every candidate pair, on 2-vectors.
    k = wa / wb                                  # b px -> a px (each width is one footprint)
    dth = float(state_b[2] - state_a[2])
    c, s = math.cos(-dth), math.sin(-dth)
    r00, r01, r10, r11 = k * c, -k * s, k * s, k * c           # rot = k R(-dtheta)
    dx, dy = float(state_b[0] - state_a[0]), float(state_b[1] - state_a[1])
    ct, st = math.cos(float(state_a[2])), math.sin(float(state_a[2]))
    bx, by = (ct * dx + st * dy) / mpp, (-st * dx + ct * dy) / mpp      # body offset, a px
    cp, sp = math.cos(camera_yaw), math.sin(camera_yaw)
    u, v = cp * bx + sp * by, -(-sp * bx + cp * by)            # R(psi)^T body on the (u, -v) axes
    cbx, cby = (wb - 1) / 2.0, (hb - 1) / 2.0
    tx = (wa - 1) / 2.0 + u - (r00 * cbx + r01 * cby)          # t = c_a + cam - rot c_b
    ty = (ha - 1) / 2.0 + v - (r10 * cbx + r11 * cby)
    tol = margin_m / mpp + 0.5 * math.hypot(wa, ha) * math.sin(heading_tol)
    k2 = k * k
    i00, i01, i10, i11 = r00 / k2, r10 / k2, r01 / k2, r11 / k2    # rot^-1 = rot^T / k^2
    b_to_a = np.array([[r00, r01, tx], [r10, r11, ty]])
    a_to_b = np.array([[i00, i01, -(i00 * tx + i01 * ty)], [i10, i11, -(i10 * tx + i11 * ty)]])
    sel_b = _inside(fb.keypoints, b_to_a, wa, ha, tol)
    sel_a = _inside(fa.keypoints, a_to_b, wb, hb, tol * wb / wa)
    return sel_a, sel_b


def _inside(points: np.ndarray, affine: np.ndarray, w: float, h: float, tol: float) -> np.ndarray:
    """Indices of the (n, 2) `points` that `affine` (2, 3) maps strictly inside the box
    (-tol, w + tol) x (-tol, h + tol). Two OpenCV calls in float64 instead of a dozen numpy
    ones: this runs twice per candidate pair. inRange's bounds are inclusive, so the strict
    ones are moved to the next double inwards."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    mapped = cv2.transform(np.asarray(points, np.float64).reshape(-1, 1, 2), affine)
    lo = float(np.nextafter(-tol, math.inf))
    hi = (float(np.nextafter(w + tol, -math.inf)), float(np.nextafter(h + tol, -math.inf)))
    return np.flatnonzero(cv2.inRange(mapped, (lo, lo), hi))


def strongest(f: ImageFeatures, subset: np.ndarray, k: int | None) -> np.ndarray:
    """The at most k keypoints of `subset` with the largest ORB response, in index order
    (so the pyramid-level grouping is kept)."""
    subset = np.asarray(subset, np.int64)
    if k is None or len(subset) <= k or f.responses is None:
        return subset
    return np.sort(subset[np.argsort(-f.responses[subset], kind="stable")[:k]])


@dataclass
class MeasuredLinks:
    """Camera links measured between the images of a mission.

    links : (k, 2) int64 node pairs i < j that registered (feature a = node i).
    inliers, matches : (k,) RANSAC inliers and ratio-test matches.
    overlap, gamma : (k,) measured footprint overlap and centre distance / diameter.
    rel_heading : (k,) theta_j - theta_i measured, rad.
    bearing_body : (k,) direction of j from i in i's body frame, rad (add theta_i for ENU).
    offset_m : (k, 2) body-frame offset of j's footprint centre from i's, metres
        (offset in diameters times the footprint width used).
    scale : (k,) fitted scale b -> a.
    rotation_sigma : (k,) standard error of the fitted rotation, rad (PairMatch).
    sigma : (k,) camera noise, rad, of the paper's law: model.camera_sigma_from_gamma(
        gamma_from_overlap(overlap)), floored by the model.
    registration_sigma : (k, 2) [bearing, relative heading] noise of each registration, rad
        (PairMatch.bearing_sigma, heading_sigma; NaN where it has none). `own_sigma` chooses
        between the two per link.
    candidates : (c, 2) pairs tried; candidate_inliers : (c,) inliers of their best fit
        (0 if none, or if too few keypoints or ratio-test matches for a link: not fitted).
    n_candidates : c; margin_m, radius_m : the search margin and radius used.
    warnings : what went wrong while matching that the results survived (one line each).
    """

    links: np.ndarray
    inliers: np.ndarray
    matches: np.ndarray
    overlap: np.ndarray
    gamma: np.ndarray
    rel_heading: np.ndarray
    bearing_body: np.ndarray
    offset_m: np.ndarray
    scale: np.ndarray
    sigma: np.ndarray
    rotation_sigma: np.ndarray
    candidates: np.ndarray
    candidate_inliers: np.ndarray
    margin_m: float
    radius_m: float
    warnings: tuple[str, ...] = ()
    registration_sigma: np.ndarray | None = None
    n_candidates: int = field(init=False)

    def __post_init__(self) -> None:
        self.n_candidates = int(len(self.candidates))
        if self.registration_sigma is None:
            self.registration_sigma = np.full((len(self.links), 2), np.nan)

    def own_sigma(self, model: SensorModel) -> tuple[np.ndarray, np.ndarray]:
        """(sigma (k, 2) [bearing, relative heading] rad, registered (k,) bool): each link's own
        noise, its registration's (`registration_sigma`) where that is usable, else the paper's
        law (`sigma`, both components) as prior and fallback. The rule: a link uses its
        registration's two sigmas when both are finite and neither is implausibly small, that is
        below what the model says no registration does better than: the camera floor
        model.sigma_floor, and for the bearing also the lateral floor model.lateral_floor / r
        (r = |offset_m|, the link's length); otherwise the law for both."""
        reg = np.asarray(self.registration_sigma, dtype=float).reshape(-1, 2)
        r = np.linalg.norm(self.offset_m, axis=1) if len(reg) else np.zeros(0)
        with np.errstate(divide="ignore"):
            lateral = np.where(r > 0, model.lateral_floor / np.where(r > 0, r, 1.0), np.inf)
        floor = np.column_stack([np.maximum(model.sigma_floor, lateral), np.full(len(reg), model.sigma_floor)])
        ok = np.all(np.isfinite(reg) & (reg >= floor), axis=1)
        law = np.repeat(np.asarray(self.sigma, dtype=float).reshape(-1, 1), 2, axis=1)
        return np.where(ok[:, None], reg, law), ok

    @property
    def n_links(self) -> int:
        return int(len(self.links))

    def apply(self, graph: PoseGraph) -> PoseGraph:
        """A copy of `graph` whose camera links are these measured ones."""
        return graph.with_camera_links(self.links, self.sigma)

    @staticmethod
    def empty() -> MeasuredLinks:
        """No links, no candidates (nothing was matched: a log without images)."""
        z, i2 = np.zeros(0), np.zeros((0, 2), np.int64)
        return MeasuredLinks(links=i2, inliers=np.zeros(0, np.int64), matches=np.zeros(0, np.int64),
                             overlap=z, gamma=z, rel_heading=z, bearing_body=z, offset_m=np.zeros((0, 2)),
                             scale=z, sigma=z, rotation_sigma=z, candidates=i2,
                             candidate_inliers=np.zeros(0, np.int64), margin_m=0.0, radius_m=0.0)


def measure_links(features: Sequence[ImageFeatures], positions: np.ndarray, model: SensorModel,
                  margin_m: float | None = None, min_inliers: int | None = None,
                  params: MatchParams = MatchParams(), headings: np.ndarray | None = None,
                  guided: bool = True, footprint_m: float | None = None, workers: int = 2,
                  progress: Callable[[int, int], None] | None = None,
                  drift_var: np.ndarray | None = None, drift_k: float = 3.0,
                  max_margin_m: float | None = None,
                  on_links: Callable[[np.ndarray], None] | None = None,
                  camera_yaw: float = 0.0, processes: int = 1) -> MeasuredLinks:
    """Measured camera links of a mission.

    features : per node (same order as positions).
    positions : (n, 2) dead-reckoned ENU positions, m, or (n, 3) states [x, y, theta].
    model : gives C_thresh and the sigma(gamma) law.
    margin_m : drift margin added to C_thresh for the candidate search (default
        `default_margin(model)`; see `drift_margin`).
    min_inliers : overrides params.min_inliers.
    headings : (n,) ENU yaw, rad (taken from positions[:, 2] if absent). With headings and
        guided=True only keypoints that can lie in the predicted common area are matched
        (`overlap_subsets`; for predicted gamma < params.cap_max_gamma at most
        params.max_pair_keypoints of them, the strongest), and fits are checked against the
        prior: the offset must be within 2 * margin + 0.1 footprint of the dead-reckoned one.
    footprint_m : footprint width for the prior, m (default model.c_thresh).
    workers : threads over pairs. Results do not depend on it; registration is mostly
        GIL-bound, so more threads seldom help.
    processes : worker processes over pairs (`process_matching`), used when above 1, when
        `features` is a FeatureView of a FeatureStore that other processes can open, from
        process_matching.MIN_PAIRS candidates up, and when the main module is safe to spawn
        from (else `workers` threads). Results do not depend on it; if the processes break,
        the remaining pairs are matched here, with a line in the result's warnings.
    progress : called as progress(done, total) after each chunk of pairs.
    drift_var : (n,) cumulative dead-reckoning variance along the path, m^2 per axis
        (e.g. `cumulative_drift_variance(graph)`). When given, each pair gets its own
        margin max(margin_m, drift_k * sqrt(|drift_var[j] - drift_var[i]|)), capped at
        max_margin_m (default one C_thresh): neighbouring tracklines of a long survey are
        minutes of odometry apart and drift further than consecutive images.
    on_links : called with the (k, 2) links of each chunk of pairs as soon as it is matched
        (in candidate order), for live display.
    camera_yaw : the camera's mount yaw psi, rad: image +u is body forward rotated by psi
        (module docstring). It turns the guided search's predicted pixel translation and the
        measured offsets into body-frame offsets; rel_heading does not depend on it.
    """
    if min_inliers is not None:
        params = MatchParams(**{**params.__dict__, "min_inliers": int(min_inliers)})
    search = search_candidates(features, positions, model, margin_m=margin_m, params=params,
                               headings=headings, guided=guided, footprint_m=footprint_m,
                               drift_var=drift_var, drift_k=drift_k, max_margin_m=max_margin_m)
    cand = search.candidates
    candidate_inliers = np.zeros(len(cand), np.int64)
    found_links = FoundLinks()
    warnings: list[str] = []
    for rows, (inl, in_chunk) in _matched_chunks(features, search, params, camera_yaw, workers, processes,
                                                 warnings):
        candidate_inliers[rows] = inl
        found = found_links.add(rows.start, in_chunk)
        if on_links is not None and len(found):
            on_links(cand[found])
        if progress is not None:
            progress(rows.stop, len(cand))
    return assemble_links(search, candidate_inliers, found_links, model, tuple(warnings))


def _matched_chunks(features: Sequence[ImageFeatures], search: CandidateSearch, params: MatchParams,
                    camera_yaw: float, workers: int, processes: int,
                    warnings: list[str]) -> Iterator[tuple[slice, tuple[np.ndarray, list[tuple[int, PairMatch]]]]]:
    """(rows, `match_candidates` of those candidates) for consecutive chunks of the search's
    candidates, in candidate order: in `processes` worker processes where they can run
    (`process_matching`), else on `workers` threads (in this thread for one). A chunk's result
    depends on its pairs alone, so the split and the mode do not change it. What made the
    workers stop is appended to `warnings`."""
    cand, margin = search.candidates, search.pair_margin

    def features_of(i: int) -> ImageFeatures:
        f = features[i]
        return ImageFeatures.empty() if f is None else f

    def here(task: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, list[tuple[int, PairMatch]]]:
        return match_candidates(features_of, task[0], task[1], search.states, search.footprint_m, params,
                                camera_yaw)

    shared = (process_matching.snapshot_of(features)
              if processes > 1 and len(cand) >= process_matching.MIN_PAIRS and start_method(fork_safe=False)
              else None)
    size = process_matching.CHUNK_PAIRS if shared is not None else CHUNK_PAIRS
    chunks = [slice(k, min(k + size, len(cand))) for k in range(0, len(cand), size)]

    def stopped(f: Fallback) -> None:
        what = f"{processes} worker processes" if shared is not None else f"{workers} worker threads"
        warnings.append(f"matching: the {what} stopped after {min(f.done * size, len(cand))} of {len(cand)} "
                        f"pairs ({f.detail}); the rest was matched in this process")

    tasks = ((cand[c], margin[c]) for c in chunks)
    if shared is not None:
        results = ordered_map(process_matching.match_chunk, tasks, "spawn", processes, window=4 * processes,
                              timeout_s=process_matching.CHUNK_TIMEOUT_S, local=here,
                              initializer=process_matching.start_worker,
                              initargs=(*shared, match_candidates, search.states, search.footprint_m, params,
                                        camera_yaw),
                              on_fallback=stopped, label="matching")
    else:
        # A bounded window of chunks in flight, in candidate order: deterministic, and the
        # features of the images being matched stay in the store's cache.
        mode: Mode = "thread" if workers > 1 and len(chunks) > 1 else "inline"
        results = ordered_map(here, tasks, mode, max(1, workers), window=4 * max(1, workers),
                              on_fallback=stopped, label="matching")
    for k, res in enumerate(results):
        yield chunks[k], res


@dataclass(frozen=True)
class CandidateSearch:
    """The pairs `measure_links` tries and how: candidates (c, 2) node pairs i < j sorted by
    (i, j), each with its own search margin pair_margin (c,) m; states (n, 3) [x, y, theta]
    (ENU m, rad) for guided matching, or None; footprint_m the footprint width of the prior, m;
    margin_m and radius_m the base margin and the search radius, m."""

    candidates: np.ndarray
    pair_margin: np.ndarray
    states: np.ndarray | None
    footprint_m: float
    margin_m: float
    radius_m: float


def search_candidates(features: Sequence[ImageFeatures], positions: np.ndarray, model: SensorModel,
                      margin_m: float | None = None, params: MatchParams = MatchParams(),
                      headings: np.ndarray | None = None, guided: bool = True,
                      footprint_m: float | None = None, drift_var: np.ndarray | None = None,
                      drift_k: float = 3.0, max_margin_m: float | None = None) -> CandidateSearch:
    """The candidate pairs of `measure_links` (same arguments): pairs of usable images (read, at
    least params.min_matches keypoints) closer than C_thresh + their margin. Reads only the
    per-image numbers of `features` (ok, keypoint counts), never the features themselves."""
    ok, counts, _ = feature_numbers(features)
    pos = np.asarray(positions, dtype=float)
    n = len(ok)
    if pos.ndim != 2 or pos.shape[0] != n or pos.shape[1] < 2:
        raise ValueError(f"positions must be ({n}, 2) or ({n}, 3), got {pos.shape}")
    if headings is None and pos.shape[1] >= 3:
        headings = pos[:, 2]
    states = None
    if headings is not None and guided:
        states = np.column_stack([pos[:, :2], np.asarray(headings, dtype=float).reshape(n)])
    margin = default_margin(model) if margin_m is None else float(margin_m)
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"drift margin must be finite and >= 0 m, got {margin_m!r}")
    foot = model.c_thresh if footprint_m is None else float(footprint_m)
    cap = model.c_thresh if max_margin_m is None else float(max_margin_m)
    dv = None
    if drift_var is not None:
        dv = np.asarray(drift_var, dtype=float).reshape(-1)
        if dv.shape != (n,) or not np.all(np.isfinite(dv)):
            raise ValueError(f"drift_var must be ({n},) finite, got shape {dv.shape}")
        span = float(np.sqrt(max(dv.max() - dv.min(), 0.0)))
        radius = model.c_thresh + max(margin, min(cap, drift_k * span))
    else:
        radius = model.c_thresh + margin
    cand = candidate_pairs(pos[:, :2], radius)
    usable = ok & (counts >= params.min_matches)
    if len(cand):
        cand = cand[usable[cand[:, 0]] & usable[cand[:, 1]]]
    pair_margin = np.full(len(cand), margin)
    if dv is not None and len(cand):
        pair_margin = np.clip(drift_k * np.sqrt(np.abs(dv[cand[:, 1]] - dv[cand[:, 0]])), margin, max(cap, margin))
        dist = np.linalg.norm(pos[cand[:, 1], :2] - pos[cand[:, 0], :2], axis=1)
        keep = dist < model.c_thresh + pair_margin
        cand, pair_margin = cand[keep], pair_margin[keep]
    return CandidateSearch(np.asarray(cand, np.int64).reshape(-1, 2), np.asarray(pair_margin, float), states,
                           foot, margin, radius)


def match_candidates(features_of: Callable[[int], ImageFeatures], pairs: np.ndarray, pair_margin: np.ndarray,
                     states: np.ndarray | None, footprint_m: float, params: MatchParams = MatchParams(),
                     camera_yaw: float = 0.0) -> tuple[np.ndarray, list[tuple[int, PairMatch]]]:
    """Register each pair (i, j) of `pairs` (k, 2), features_of(node) giving a node's features:
    ((k,) int32 inliers of each pair's best fit, 0 if none or if the pair had fewer ratio-test
    matches than params.min_inliers, so could not be a link; [(row, PairMatch)] of the rows
    that are links). Guided by `states` (`CandidateSearch`) when given. Only links keep their
    PairMatch, so memory stays O(links), not O(candidates). Each pair depends on its two
    images alone: any split of the pairs gives the same result."""
    foot = float(footprint_m)
    # A link's inliers are among its ratio-test matches: with fewer matches than min_inliers
    # the pair cannot become one, so its RANSAC fit is not tried (about a quarter of fits).
    params = replace(params, min_matches=max(params.min_matches, params.min_inliers))

    def one(i: int, j: int, m_ij: float, guided: bool) -> PairMatch | None:
        fa, fb = features_of(i), features_of(j)
        gate = 2.0 * m_ij + 0.1 * foot
        if guided and states is not None:        # guided only where the states are given
            sa, sb = overlap_subsets(fa, fb, states[i], states[j], foot, m_ij, camera_yaw=camera_yaw)
            # Every inlier lies in both subsets: a pair with fewer candidates there than a link
            # needs inliers cannot be one (no predicted common area, or a featureless image).
            if min(len(sa), len(sb)) < params.min_inliers:
                return None
            pred = world_to_body(states[j, :2] - states[i, :2], states[i, 2])    # body frame of i, m
            if np.hypot(*pred) < params.cap_max_gamma * foot:
                sa, sb = strongest(fa, sa, params.max_pair_keypoints), strongest(fb, sb, params.max_pair_keypoints)
            m = fit_pair(fa, fb, params, sa, sb, camera_yaw)
            if m is not None and np.hypot(*(m.offset * foot - pred)) > gate:
                return None
            return m
        return fit_pair(fa, fb, params, camera_yaw=camera_yaw)

    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    # Guided only where both states are finite; tested once per pair, not per node of the mission.
    guided = (np.all(np.isfinite(states[pairs]), axis=(1, 2)) if states is not None
              else np.zeros(len(pairs), bool))
    inl = np.zeros(len(pairs), np.int32)
    found = []
    for k in range(len(pairs)):
        m = one(int(pairs[k, 0]), int(pairs[k, 1]), float(pair_margin[k]), bool(guided[k]))
        inl[k] = 0 if m is None else m.inliers
        if is_link(m, params):
            found.append((k, m))
    return inl, found


#: One link's numbers as FoundLinks keeps them (80 bytes, where a PairMatch object is about 1 kB).
LINK_ROW = np.dtype([("row", np.int64), ("matches", np.int32), ("inliers", np.int32), ("overlap", np.float64),
                     ("gamma", np.float64), ("rel_heading", np.float64), ("bearing_body", np.float64),
                     ("offset", np.float64, (2,)), ("scale", np.float64), ("rotation_sigma", np.float64),
                     ("bearing_sigma", np.float64), ("heading_sigma", np.float64)])


class FoundLinks:
    """The links matched so far, in candidate order, as compact rows (LINK_ROW): what
    MeasuredLinks needs of each PairMatch. A day-long mission has about 500,000 links: as
    PairMatch objects they would hold about half a gigabyte until the end of matching."""

    def __init__(self) -> None:
        self._chunks: list[np.ndarray] = []

    def add(self, first_row: int, found: Sequence[tuple[int, PairMatch]]) -> np.ndarray:
        """Keep a chunk's links ((row within the chunk, PairMatch), as `match_candidates`
        returns them; the chunk starts at candidate first_row). Returns their candidate rows."""
        rows = np.empty(len(found), LINK_ROW)
        for k, (r, m) in enumerate(found):
            rows[k] = (first_row + r, m.matches, m.inliers, m.overlap, m.gamma, m.rel_heading, m.bearing_body,
                       m.offset, m.scale, m.rotation_sigma, m.bearing_sigma, m.heading_sigma)
        if len(rows):
            self._chunks.append(rows)
        return rows["row"]

    def rows(self) -> np.ndarray:
        return np.concatenate(self._chunks) if self._chunks else np.zeros(0, LINK_ROW)


def assemble_links(search: CandidateSearch, candidate_inliers: np.ndarray, found: FoundLinks,
                   model: SensorModel, warnings: tuple[str, ...] = ()) -> MeasuredLinks:
    """MeasuredLinks from the search and the matches of its candidates: candidate_inliers (c,)
    per candidate, found the links (in candidate order); warnings of the matching itself."""
    cand, foot, rows = search.candidates, search.footprint_m, found.rows()
    overlap = rows["overlap"].copy()
    sigma = model.camera_sigma_from_gamma(gamma_from_overlap(overlap)) if len(rows) else np.zeros(0)
    return MeasuredLinks(
        links=np.asarray(cand[rows["row"]], np.int64).reshape(-1, 2),
        inliers=rows["inliers"].astype(np.int64),
        matches=rows["matches"].astype(np.int64),
        overlap=overlap, gamma=rows["gamma"].copy(),
        rel_heading=rows["rel_heading"].copy(),
        bearing_body=rows["bearing_body"].copy(),
        offset_m=(rows["offset"] * foot).reshape(-1, 2),
        scale=rows["scale"].copy(),
        sigma=np.asarray(sigma, dtype=float),
        rotation_sigma=rows["rotation_sigma"].copy(),
        registration_sigma=np.column_stack([rows["bearing_sigma"], rows["heading_sigma"]]),
        candidates=np.asarray(cand, np.int64).reshape(-1, 2),
        candidate_inliers=np.asarray(candidate_inliers, np.int64),
        margin_m=search.margin_m, radius_m=search.radius_m, warnings=warnings)
