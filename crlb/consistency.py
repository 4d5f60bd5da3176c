"""Is the bound met? An estimate's errors against ground truth, normalised by its CRLB.

For node i with xy error e_i (metres) and CRLB xy block S_i (m^2), the normalised estimation
error squared NEES_i = e_i^T S_i^-1 e_i is chi-square with 2 degrees of freedom when the
estimator is efficient (unbiased with covariance S, Gaussian errors): its mean is 2, and
e_i lies inside the 95 % ellipse of S_i, {e : e^T S_i^-1 e <= -2 ln 0.05 = 5.991} (the
chi-square(2) quantile, P(chi2_2 > q) = exp(-q / 2)), for 95 % of the nodes. Per-node values
of one mission are correlated (one scale error of the odometry moves every far node), so a
mission's mean NEES scatters much more than 2 / sqrt(n) around 2.

The gauge. The CRLB anchors node 0 at its true position (crlb.fisher): the bound describes
positions relative to node 0 in a frame whose rotation is observed (compass, world-frame
odometry and azimuths), not fixed by a gauge. Ground truth g (any frame with the same axes,
ENU) is brought into it by a translation only, so that truth and estimate share node 0:

    e_i = (x_i - x_0) - (g_i - g_0)   (metres, ENU).

Rotating the truth onto the estimate, or fitting a best translation over all nodes, would
remove error that the bound counts and bias the NEES low. Node 0's error is zero by this
construction (it is the anchor), so it is left out of the statistics.

The size of the errors: the RMS error sqrt(mean |e_i|^2) against the RMS CRLB std
sqrt(mean trace S_i), the two sides of E|e_i|^2 = trace S_i; their ratio is about 1 for an
efficient estimator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: The 95 % quantile of chi-square with 2 degrees of freedom: -2 ln(0.05).
CHI2_2DOF_95 = -2.0 * math.log(0.05)


def chi2_2dof_quantile(p: float) -> float:
    """The p quantile of chi-square with 2 degrees of freedom, -2 ln(1 - p) (exact)."""
    if not 0.0 <= p < 1.0:
        raise ValueError(f"p must be in [0, 1), got {p!r}")
    return -2.0 * math.log1p(-p)


def errors_at_node0(estimate_xy: np.ndarray, truth_xy: np.ndarray) -> np.ndarray:
    """(n, 2) errors e_i = (x_i - x_0) - (g_i - g_0), metres: truth translated so that it shares
    node 0 with the estimate (see the module docstring). NaN where the truth is NaN."""
    x = np.asarray(estimate_xy, dtype=float)[:, :2]
    g = np.asarray(truth_xy, dtype=float)[:, :2]
    if x.shape != g.shape or not len(x):
        raise ValueError(f"estimate {x.shape} and truth {g.shape} must be the same (n, 2), n >= 1")
    if not np.all(np.isfinite(g[0])):
        raise ValueError("the truth of node 0 (the anchor) is needed to align the gauge")
    return (x - x[0]) - (g - g[0])


def nees(error_xy: np.ndarray, cov_xy: np.ndarray) -> np.ndarray:
    """(n,) e_i^T S_i^-1 e_i for errors (n, 2) metres and covariances (n, 2, 2) or (n, 3, 3)
    (their xy block) m^2. NaN where the error is NaN."""
    e = np.asarray(error_xy, dtype=float)[:, :2]
    S = np.asarray(cov_xy, dtype=float)[:, :2, :2]
    if len(S) != len(e):
        raise ValueError(f"{len(e)} errors but {len(S)} covariances")
    out = np.full(len(e), np.nan)
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(S.reshape(len(S), -1)), axis=1)
    if ok.any():
        sol = np.linalg.solve(S[ok], e[ok][:, :, None])[:, :, 0]
        out[ok] = np.einsum("ka,ka->k", e[ok], sol)
    return out


@dataclass(frozen=True)
class Consistency:
    """An estimate against ground truth and its CRLB (module docstring).

    error_m : (n, 2) errors (ENU m, node 0's is zero); error_norm_m : (n,) their lengths.
    nees : (n,) NEES (NaN at node 0 and where the truth is unknown).
    compared : (n,) bool, the nodes in the statistics (not node 0, truth known).
    mean_nees, fraction_inside_95 : over the compared nodes.
    rms_error_m, rms_std_m : sqrt(mean |e|^2), sqrt(mean trace S) over the compared nodes;
    rms_ratio : their ratio.
    """

    error_m: np.ndarray
    error_norm_m: np.ndarray
    nees: np.ndarray
    compared: np.ndarray
    mean_nees: float
    fraction_inside_95: float
    rms_error_m: float
    rms_std_m: float
    rms_ratio: float

    @property
    def nodes(self) -> int:
        return int(self.compared.sum())


def consistency(estimate_xy: np.ndarray, truth_xy: np.ndarray, cov_xy: np.ndarray) -> Consistency:
    """Errors (aligned at node 0), NEES and RMS figures of an estimate (n, 2+) against the truth
    (n, 2+; NaN rows where unknown) and the CRLB blocks (n, 2, 2) or (n, 3, 3). Metres."""
    e = errors_at_node0(estimate_xy, truth_xy)
    S = np.asarray(cov_xy, dtype=float)[:, :2, :2]
    q = nees(e, S)
    compared = np.isfinite(q)
    compared[0] = False
    q[~compared] = np.nan
    nan = float("nan")
    if compared.any():
        mean_nees = float(np.mean(q[compared]))
        inside = float(np.mean(q[compared] <= CHI2_2DOF_95))
        rms_e = float(np.sqrt(np.mean(np.sum(e[compared] ** 2, axis=1))))
        rms_s = float(np.sqrt(np.mean(np.trace(S[compared], axis1=1, axis2=2))))
    else:
        mean_nees = inside = rms_e = rms_s = nan
    ratio = rms_e / rms_s if rms_s > 0 else nan
    return Consistency(e, np.linalg.norm(e, axis=1), q, compared, mean_nees, inside, rms_e, rms_s, ratio)


def rms_error(error_xy: np.ndarray, mask: np.ndarray | None = None) -> float:
    """sqrt(mean |e_i|^2) over the rows of `mask` (default: the finite ones), metres."""
    e = np.asarray(error_xy, dtype=float)[:, :2]
    m = np.all(np.isfinite(e), axis=1) if mask is None else np.asarray(mask, dtype=bool)
    return float(np.sqrt(np.mean(np.sum(e[m] ** 2, axis=1)))) if m.any() else float("nan")
