"""Robust estimation helpers of the SLAM solve (`crlb.slam`): the Cauchy loss on chosen rows of
a least-squares problem, the robust scale of normalised residuals, and the chi-square gate
that names false camera links.

Residuals here are normalised (whitened): r = (h - z) / sigma, dimensionless, N(0, 1 - h_ii)
under the model (h_ii the row's leverage, 0 <= h_ii < 1).

The Cauchy loss of a row with residual r and scale c is rho(r^2) = c^2 ln(1 + r^2 / c^2): it
is r^2 for |r| << c, and grows only logarithmically beyond, so a false registration thousands
of sigma off pulls with a bounded force (its influence rho' r = r / (1 + r^2 / c^2) is at most
c / 2, at |r| = c) instead of a force proportional to its error. Its iteratively reweighted
least-squares weight is rho'(r^2) = 1 / (1 + r^2 / c^2).

The robust scale s of a set of normalised residuals is 1.4826 x their median |r| (the median
absolute deviation, consistent for N(0, s^2)), never below 1: residuals at a solution scatter
less than the noise (variance 1 - h_ii), so a scale below 1 says nothing against the model,
while one above it says the measurements scatter more than the model's sigma (a few per cent
of false links move the median by a few per cent only).

The gate. A link's statistic is q = (r_azimuth / s_a)^2 + (r_heading / s_h)^2, chi-square with
2 degrees of freedom when the two rows are N(0, 1) (stochastically smaller at a solution). It
is flagged when q exceeds the chi-square quantile T whose tail exp(-T / 2) is the probability
that at least one of two independent N(0, 1) rows is beyond gate_sigma, 1 - (1 - erfc(g /
sqrt 2))^2: the false-alarm rate the slam module has always quoted for its gate (0.54 % at
3 sigma, T = 10.44).
"""
from __future__ import annotations

import math

import numpy as np

#: 1 / Phi^-1(3/4): the median absolute deviation of N(0, 1) is 1 / MAD_TO_SIGMA.
MAD_TO_SIGMA = 1.482602218505602
#: Fewer residuals than this give no robust scale (it is 1).
MIN_SCALE_ROWS = 10


def robust_scale(residuals: np.ndarray, floor: float = 1.0) -> float:
    """1.4826 median |r| of the finite normalised residuals, at least `floor` (module
    docstring); `floor` when there are fewer than MIN_SCALE_ROWS of them."""
    r = np.abs(np.asarray(residuals, dtype=float).reshape(-1))
    r = r[np.isfinite(r)]
    if len(r) < MIN_SCALE_ROWS:
        return float(floor)
    return float(max(floor, MAD_TO_SIGMA * np.median(r)))


def false_alarm_probability(gate_sigma: float) -> float:
    """P(at least one of two independent N(0, 1) rows is beyond gate_sigma)."""
    if not gate_sigma > 0:
        raise ValueError(f"gate_sigma must be positive, got {gate_sigma!r}")
    p = math.erfc(gate_sigma / math.sqrt(2.0))
    return 1.0 - (1.0 - p) ** 2


def chi2_gate(gate_sigma: float) -> float:
    """The 2-dof chi-square threshold T with the same false-alarm rate as gate_sigma on the
    larger of two rows: exp(-T / 2) = false_alarm_probability(gate_sigma) (inf for an infinite
    gate)."""
    if math.isinf(gate_sigma):
        return math.inf
    return -2.0 * math.log(false_alarm_probability(gate_sigma))


def link_chi2(residual: np.ndarray, scale: np.ndarray | float = 1.0) -> np.ndarray:
    """(k,) q = sum over the two rows of (r / s)^2 of (k, 2) normalised residuals, s (2,) or
    a number."""
    r = np.asarray(residual, dtype=float).reshape(-1, 2) / np.broadcast_to(np.asarray(scale, dtype=float), (2,))
    return np.sum(r * r, axis=1)


def cauchy_weights(residual: np.ndarray, c: np.ndarray | float) -> np.ndarray:
    """IRLS weights rho'(r^2) = 1 / (1 + (r / c)^2) of residuals r at Cauchy scales c."""
    u = np.asarray(residual, dtype=float) / np.asarray(c, dtype=float)
    return 1.0 / (1.0 + u * u)


class CauchyRows:
    """A `scipy.optimize.least_squares` loss (callable form, f_scale = 1): Cauchy at scale
    c[a] on the rows `rows` (a slice of the m rows), plain squares (rho(z) = z) on the others.

    c : (len(rows),) scales in the rows' normalised units, or a number.
    """

    def __init__(self, m: int, rows: slice, c: np.ndarray | float):
        self.m, self.rows = int(m), rows
        n = len(range(*rows.indices(self.m)))
        self.c2 = np.broadcast_to(np.asarray(c, dtype=float) ** 2, (n,)).copy()
        if not np.all(self.c2 > 0):
            raise ValueError("Cauchy scales must be positive")

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """(3, m) rho(z), rho'(z), rho''(z) at z = r^2."""
        rho = np.empty((3, len(z)))
        rho[0] = z
        rho[1] = 1.0
        rho[2] = 0.0
        zc = z[self.rows]
        u = 1.0 + zc / self.c2
        rho[0, self.rows] = self.c2 * np.log(u)
        rho[1, self.rows] = 1.0 / u
        rho[2, self.rows] = -1.0 / (self.c2 * u * u)
        return rho

    def weights(self, r: np.ndarray) -> np.ndarray:
        """(m,) IRLS weight rho'(r^2) of each row at residuals r (1 off the Cauchy rows)."""
        w = np.ones(len(r))
        w[self.rows] = 1.0 / (1.0 + r[self.rows] ** 2 / self.c2)
        return w

    def cost(self, r: np.ndarray) -> float:
        """1/2 sum rho(r^2), the least_squares cost."""
        return float(0.5 * np.sum(self(np.asarray(r, dtype=float) ** 2)[0]))
