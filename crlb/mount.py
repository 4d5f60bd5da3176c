"""The camera's mount yaw measured by the camera links themselves, against the odometry.

A registration measures the bearing b_k of node j's image centre in node i's body frame, turned
from image to body coordinates by the mount yaw the analysis assumes, psi_0 (image +u at psi_0
from body forward, docs/camera.md). Were the camera mounted at psi instead, every measured
bearing would be off by the same psi - psi_0, and the relative headings not at all (a rotation
of the camera on the vehicle turns both images alike). The dead reckoning predicts each bearing
independently of the images:

    beta_k = atan2(y_j - y_i, x_j - x_i) - theta_i      (rad, CCW from body forward)

with the dead-reckoned positions and the heading reference theta (compass and relative
headings, crlb.slam.heading_reference: no bearing enters either). So each link gives one
measurement of the mount offset, delta_k = wrap(beta_k - b_k), with variance

    v_k = sigma_k^2 + sigma_perp,k^2 / d_k^2,

sigma_k the link's bearing noise, d_k the predicted distance, and sigma_perp,k^2 the variance
of the dead-reckoned offset p_j - p_i across the line of sight: u^T (sum of the odometry
covariances of the legs between i and j) u, u the unit normal to p_j - p_i. A weighted circular
mean, with w_k = 1 / v_k,

    offset = atan2(sum w_k sin delta_k, sum w_k cos delta_k),

is the estimate; links whose normalised deviation wrap(delta_k - offset) / sqrt(v_k) is beyond
TRIM_SIGMA times the deviations' robust scale (false registrations) are left out and it is
recomputed once.

Its variance. To first order offset = sum a_k delta_k with a_k = w_k / sum w. The links'
bearing noise is independent; their dead-reckoning errors are not: links whose spans i..j
share legs of the chain share those legs' errors (all the links across two tracklines share
the turn between them), so the variance of sum a_k (n_k / d_k) . e_k is summed over the legs
(`_shared_legs_variance`; assuming independence understated it six-fold on a simulated
boustrophedon). sigma^2 is the larger of that and the scatter's own sum a_k^2 wrap(delta_k -
offset)^2 (registrations noisier than their sigma show there), plus sigma_common^2: the error
common to every heading of the reference, about the compass sigma over the square root of the
nodes it averages, which no number of links averages away.

Units: radians throughout (degrees only in the caller's report).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import wrap_angle
from .robust import robust_scale

#: Links deviating more than this many robust scales of the normalised deviations are left out.
TRIM_SIGMA = 3.0
#: Fewer usable links than this give no estimate.
MIN_LINKS = 3


@dataclass(frozen=True)
class MountEstimate:
    """The mount offset the links measure (module docstring).

    offset_rad : true mount yaw minus the one assumed when the bearings were measured, rad
        (wrapped to (-pi, pi]). sigma_rad : its standard deviation. links : links used, of
        links_given. scatter : RMS of the used links' normalised deviations (about 1 when the
        links scatter as their variances say). sigma_common_rad : the heading reference's
        common error included in sigma_rad.
    """

    offset_rad: float
    sigma_rad: float
    links: int
    links_given: int
    scatter: float
    sigma_common_rad: float

    def disagrees(self, n_sigma: float = 3.0) -> bool:
        """The assumed mount is more than n_sigma sigma from the measured one."""
        return abs(self.offset_rad) > n_sigma * self.sigma_rad


def cumulative_odometry_cov(odometry_edges: np.ndarray, odometry_cov: np.ndarray, n: int) -> np.ndarray:
    """(n, 2, 2) C_t = sum of the covariances of the legs before node t along the chain 0-1-2...
    (m^2), so that the dead-reckoned offset of j from i (i < j) has covariance C_j - C_i.
    ValueError unless the edges are that chain."""
    e = np.asarray(odometry_edges, dtype=np.int64).reshape(-1, 2)
    chain = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    if e.shape != chain.shape or not np.array_equal(e, chain):
        raise ValueError("the odometry edges are not the chain of consecutive nodes")
    C = np.zeros((n, 2, 2))
    C[1:] = np.cumsum(np.asarray(odometry_cov, dtype=float).reshape(-1, 2, 2), axis=0)
    return C


def mount_offset(bearing_body_rad: np.ndarray, links: np.ndarray, positions_m: np.ndarray,
                 headings_rad: np.ndarray, bearing_sigma_rad: np.ndarray, odometry_cov_m2: np.ndarray,
                 sigma_common_rad: float = 0.0, use: np.ndarray | None = None) -> MountEstimate | None:
    """The mount offset measured by (k,) body bearings of links (k, 2) against the dead-reckoned
    positions (n, 2) m and reference headings (n,) rad (module docstring). bearing_sigma_rad:
    (k,) the links' bearing noise; odometry_cov_m2: (n - 1, 2, 2) covariance of each leg of the
    chain 0-1-2... (m^2); use: (k,) bool, the links to consider (e.g. not SLAM's outliers).
    None with fewer than MIN_LINKS usable links."""
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    k = len(links)
    p = np.asarray(positions_m, dtype=float)[:, :2]
    legs = np.asarray(odometry_cov_m2, dtype=float).reshape(-1, 2, 2)
    C = cumulative_odometry_cov(np.column_stack([np.arange(len(p) - 1), np.arange(1, len(p))]), legs, len(p))
    i, j = links[:, 0], links[:, 1]
    d = p[j] - p[i]
    dist = np.hypot(d[:, 0], d[:, 1])
    delta = np.asarray(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - np.asarray(headings_rad, dtype=float)[i]
                                  - np.asarray(bearing_body_rad, dtype=float)))
    # d delta / d (p_j - p_i) = normal / dist: the line of sight's unit normal over the distance
    grad = np.column_stack([-d[:, 1], d[:, 0]]) / np.where(dist > 0, dist, np.inf)[:, None] ** 2
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    var = np.asarray(bearing_sigma_rad, dtype=float) ** 2 + np.einsum("ka,kab,kb->k", grad, C[hi] - C[lo], grad)
    use = (np.ones(k, dtype=bool) if use is None else np.asarray(use, dtype=bool)) & (dist > 0) \
        & np.isfinite(delta) & np.isfinite(var) & (var > 0)
    est = _circular_mean(delta, var, use)
    if est is None:
        return None
    u = np.asarray(wrap_angle(delta - est)) / np.sqrt(np.where(var > 0, var, 1.0))
    use &= np.abs(u) <= TRIM_SIGMA * robust_scale(u[use])
    est = _circular_mean(delta, var, use)
    if est is None:
        return None
    a = np.where(use, 1.0 / np.where(use, var, 1.0), 0.0)
    a /= a.sum()                                   # the mean's weights: offset = sum a_k delta_k
    dev = np.asarray(wrap_angle(delta - est))
    noise = float(np.sum(a ** 2 * np.asarray(bearing_sigma_rad, dtype=float) ** 2))
    scatter = float(np.sum(a[use] ** 2 * dev[use] ** 2))
    sigma = math.sqrt(max(noise + _shared_legs_variance(a, grad * np.sign(j - i)[:, None], lo, hi, legs), scatter)
                      + sigma_common_rad ** 2)
    rms = float(np.sqrt(np.mean(dev[use] ** 2 / var[use])))
    return MountEstimate(float(wrap_angle(est)), sigma, int(use.sum()), k, rms, float(sigma_common_rad))


def _shared_legs_variance(a: np.ndarray, grad: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          legs: np.ndarray) -> float:
    """Variance of sum_k a_k n_k . e_k, e_k the dead-reckoning error of link k's offset (the sum
    of the errors of the legs lo_k .. hi_k - 1, independent with covariances `legs`): links
    sharing legs share their errors, so it is sum over legs t of g_t^T Sigma_t g_t with
    g_t = sum of a_k grad_k over the links whose span holds leg t (a range sum, one cumsum)."""
    n_legs = len(legs)
    diff = np.zeros((n_legs + 1, 2))
    g = a[:, None] * grad
    np.add.at(diff, lo, g)
    np.add.at(diff, hi, -g)
    G = np.cumsum(diff, axis=0)[:n_legs]
    return float(np.einsum("ta,tab,tb->", G, legs, G))


def _circular_mean(delta: np.ndarray, var: np.ndarray, use: np.ndarray) -> float | None:
    if use.sum() < MIN_LINKS:
        return None
    w = 1.0 / var[use]
    return math.atan2(float(np.sum(w * np.sin(delta[use]))), float(np.sum(w * np.cos(delta[use]))))
