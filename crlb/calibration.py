"""The noise of a mission measured from the mission: variance-component estimation (Helmert,
Förstner) over the groups of a pose graph's measurements, at its SLAM solution.

Groups (`GROUPS`): "odometry" (the DVL velocity: every odometry edge, 2 rows), "compass" (every
node with a finite compass sigma), "bearing" and "heading" (the two rows of every camera link).
The graph's noise is the prior: the covariance of group g is f_g times the prior one (per-row
prior variances, e.g. each link's own registration sigma), and the factors f_g are estimated.

Method. Linearised at the maximum-likelihood solution x (`crlb.slam.solve`), with whitened rows
a_r (rows of W^1/2 dh/dx under the current noise) and whitened residuals u_r = W^1/2 (h(x) - z),
the normal matrix is N = J (`crlb.fisher`, the anchor included) and the residuals are
u = -(I - H) e with the hat matrix H = A N^-1 A^T. If the current noise is the true one, e has
unit covariance and

    E[u_g^T u_g] = tr((I - H)_gg) = n_g - sum_{r in g} h_rr = r_g,

the group's redundancy (its rows' redundancy numbers 1 - h_rr, which sum with the leverages to
the number of rows; the leverages of all rows sum to 3n). Förstner's iteration of Helmert's
estimator scales each group by what its residuals say,

    f_g <- f_g * (u_g^T u_g) / r_g,

and re-solves with the new weights, until every ratio is 1 within its tolerance (`calibrate`).
(With a gate, the ratio is the root of the truncated expectation below, not the plain quotient:
an estimate consistent at every iteration, not only at the fixed point, which cuts the
iterations from an optimistic prior from five to two or three.)
Its fixed point is Helmert's (for Gaussian noise, REML's) variance components. For Gaussian
rows u_g^T u_g has variance about 2 r_g, so a factor is known to sqrt(2 / r_g) relative
(`Calibration.factor_std`). A group with a redundancy below `MIN_REDUNDANCY` tells nothing
(its residuals are mostly absorbed by the solution) and keeps its prior.

Leverages without a dense inverse. h_rr = a_r^T N^-1 a_r, and a row of a factor between nodes
i and j touches only their states, so it needs S_ii, S_jj and S_ij of S = N^-1: for an odometry
edge the two rows' leverages sum to tr(Sigma^-1 Cov(x_j - x_i)), Cov(x_j - x_i) = S_ii + S_jj -
S_ij - S_ji (xy); a compass row has S_ii,thth / sigma^2; a relative heading (S_ii,thth +
S_jj,thth - 2 S_ij,thth) / sigma^2; a bearing g^T [[S_ii, S_ij], [S_ji, S_jj]] g / sigma^2 with
g its 6-vector of derivatives (`crlb.fisher.camera_jacobians`). The pairs are exactly J's
pattern, whose blocks of S the selected inversion forms (`crlb.linked_covariances`).

Robust scale. A false registration is many sigma off and would inflate its group's factor.
The camera rows are estimated from the links inside the SLAM's gate (g = 3 sigma under the
current noise, `crlb.slam.GATE_SIGMA`): a link beyond it is out of the solve and of the
statistics, and one inside it adds at most g^2 per row (a hard-rejection, skipped estimator:
bounded influence, and for Gaussian rows it uses 99.5 % of them at full efficiency, where the
MAD would use 37 %). The gate truncates the Gaussian rows too, and that is corrected exactly:
a row with residual variance 1 - h (current noise right) kept when |u| < g has
E[u^2 | kept] = (1 - h) c(g / sqrt(1 - h)) with c(t) = 1 - 2 t phi(t) / (2 Phi(t) - 1), the
variance of a standard normal truncated to [-t, t]. So the camera groups' redundancy is
r_g = sum (1 - h) c(g / sqrt(1 - h)) over their kept rows, and the estimator stays consistent.
Under a noise lambda times the current one the kept rows' expected quadratic is
sum lambda (1 - h) c(g / sqrt(lambda (1 - h))), increasing in lambda: its root at the observed
quadratic is the group's ratio (`GroupStatistics.ratio`). Under an optimistic prior the first
gate cuts deep into the good links; the root still estimates the noise, and the next
iterations widen the gate.

The camera law. `fit_camera_law` fits sigma0 and the exponent K of sigma = sigma0 gamma^K to the
calibrated sigmas of the links by least squares in log sigma against log gamma (both components
of each link, so the geometric mean of the two), for designs and re-plans, which know a link only
by its gamma.

Units: rad for angles, m for positions, factors dimensionless (ratios of variances).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .fisher import camera_jacobians, fisher_blocks
from .graph import PoseGraph
from .linked_covariances import linked_covariances
from .sensors import SensorModel
from .slam import GATE_SIGMA, GraphMeasurements, SlamProblem, SlamSolution, solve

#: The measurement groups, in the order of the rows of `crlb.slam.SlamProblem`.
GROUPS = ("odometry", "compass", "bearing", "heading")
#: A group whose redundancy is below this is not estimated (its factor would be known to
#: worse than sqrt(2 / 20) = 32 %); it keeps its prior.
MIN_REDUNDANCY = 20.0
#: Iterations stop when every estimated factor changed by less than max(TOLERANCE,
#: NOISE_FRACTION of its own relative uncertainty sqrt(2 / r_g)) in the last one: smaller
#: changes are noise.
TOLERANCE = 0.01
NOISE_FRACTION = 0.1
MAX_ITERATIONS = 12


@dataclass(frozen=True)
class GroupStatistics:
    """One group at a solution: `quadratic` u_g^T u_g of its whitened residuals (current noise),
    `redundancy` r_g (its expected value under the current noise; truncated by the gate for the
    camera groups), `rows` n_g used; `shares` (n_g,) the kept rows' redundancy numbers 1 - h_rr
    and `gate` the gate that kept them (inf: none)."""

    quadratic: float
    redundancy: float
    rows: int
    shares: np.ndarray | None = None
    gate: float = math.inf

    @property
    def ratio(self) -> float:
        """The factor lambda the group's noise should be scaled by (1 if it is right): the root of
        u_g^T u_g = sum lambda (1 - h) c(gate / sqrt(lambda (1 - h))) over the kept rows, the
        expected quadratic of rows of variance lambda (1 - h) truncated at the gate (module
        docstring); u_g^T u_g / r_g without a gate. Kept rows spread as evenly as a uniform
        within the gate say only that lambda is large: it is then capped at MAX_RATIO."""
        if not self.redundancy > 0:
            return math.nan
        if self.shares is None or not math.isfinite(self.gate):
            return self.quadratic / self.redundancy
        a = np.clip(self.shares, 1e-300, 1.0)
        g = self.gate

        def expected(lam: float) -> float:
            return float(np.sum(lam * a * truncated_variance(g / np.sqrt(lam * a))))

        lo, hi = 1.0 / MAX_RATIO, MAX_RATIO
        if expected(hi) <= self.quadratic:
            return hi
        if expected(lo) >= self.quadratic:
            return lo
        from scipy.optimize import brentq

        return float(math.exp(brentq(lambda v: expected(math.exp(v)) - self.quadratic, math.log(lo),
                                     math.log(hi), xtol=1e-6)))


#: Largest change of a factor in one iteration (and its inverse the smallest).
MAX_RATIO = 1e4


def truncated_variance(t: np.ndarray) -> np.ndarray:
    """c(t) = Var(u | |u| < t) for a standard normal u: 1 - 2 t phi(t) / (2 Phi(t) - 1); 1 at
    t = inf, t^2 / 3 as t -> 0."""
    from scipy.special import erf

    t = np.asarray(t, dtype=float)
    out = np.ones_like(t)
    fin = np.isfinite(t)
    tt = np.maximum(t[fin], 1e-12)
    mass = erf(tt / math.sqrt(2.0))
    out[fin] = 1.0 - 2.0 * tt * np.exp(-0.5 * tt * tt) / math.sqrt(2.0 * math.pi) / mass
    return np.where(fin & (t < 1e-3), t * t / 3.0, out)


def group_statistics(graph: PoseGraph, z: GraphMeasurements, model: SensorModel, states: np.ndarray,
                     used: np.ndarray | None = None, gate_sigma: float = math.inf) -> dict[str, GroupStatistics]:
    """`GroupStatistics` of every group of `graph` (its noise the current one) at `states` (n, 3),
    with the camera links `used` (k,) bool in the solution (default all): the camera groups
    count the used links whose rows are both within `gate_sigma` at `states`, with their
    redundancy truncated there (module docstring)."""
    k = len(graph.camera_links)
    used = np.ones(k, dtype=bool) if used is None else np.asarray(used, dtype=bool)
    x = np.asarray(states, dtype=float).reshape(-1, 3)
    problem = SlamProblem(graph, z, model, used)
    u = problem.residuals(x.ravel())
    ne, nc, kc = len(graph.odometry_edges), len(problem.compass_nodes), int(used.sum())
    u_odo, u_cmp = u[:2 * ne], u[2 * ne:2 * ne + nc]
    u_cam = u[2 * ne + nc:2 * ne + nc + 2 * kc].reshape(-1, 2)
    lev = leverages(graph, model, x, used)
    t = math.inf if not math.isfinite(gate_sigma) else float(gate_sigma)
    # The statistics keep the links inside the gate whatever the solve left in (a solve that
    # ran out of rounds, or one with a robust loss, may hold links beyond it).
    inside = np.max(np.abs(u_cam), axis=1) <= t if kc else np.zeros(0, dtype=bool)

    def kept(u_g: np.ndarray, h: np.ndarray) -> GroupStatistics:
        u_g, h = u_g[inside], h[inside]
        share = np.clip(1.0 - h, 0.0, 1.0)
        r = float(np.sum(share * truncated_variance(t / np.sqrt(np.maximum(share, 1e-300)))))
        return GroupStatistics(float(u_g @ u_g), r, len(u_g), share, t)

    return {"odometry": GroupStatistics(float(u_odo @ u_odo), float(2 * ne - lev["odometry"].sum()), 2 * ne),
            "compass": GroupStatistics(float(u_cmp @ u_cmp), float(nc - lev["compass"].sum()), nc),
            "bearing": kept(u_cam[:, 0], lev["bearing"]), "heading": kept(u_cam[:, 1], lev["heading"])}


def leverages(graph: PoseGraph, model: SensorModel, states: np.ndarray,
              used: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The leverages h_rr = a_r^T N^-1 a_r of the whitened rows at `states` (n, 3), N the
    Fisher information of the graph with the camera links `used` (default all), by group:
    "odometry" (m,) the sum over each edge's two rows, "compass" (nodes with a finite sigma),
    "bearing" and "heading" (used links), "anchor" (3,). They sum to 3n (the rank of N)."""
    used = np.ones(len(graph.camera_links), dtype=bool) if used is None else np.asarray(used, dtype=bool)
    x = np.asarray(states, dtype=float).reshape(-1, 3)
    g = PoseGraph(x, graph.odometry_edges, graph.odometry_cov, graph.compass_sigma,
                  graph.camera_links[used], graph.camera_sigma[used])
    e, c = g.odometry_edges, g.camera_links
    pattern, values = fisher_blocks(g, model)
    S, pair = linked_covariances(pattern, values, np.vstack([e, c]))
    S_e, S_c = pair[:len(e)], pair[len(e):]
    d = S[e[:, 0], :2, :2] + S[e[:, 1], :2, :2] - S_e[:, :2, :2] - np.swapaxes(S_e[:, :2, :2], 1, 2)
    odometry = np.einsum("kab,kba->k", np.linalg.inv(g.odometry_cov), d)
    has = np.isfinite(g.compass_sigma)
    compass = S[has, 2, 2] / g.compass_sigma[has] ** 2
    i, j = c[:, 0], c[:, 1]
    G = camera_jacobians(x, c, model.camera_frame)[:, 0]                      # (k, 6) the bearing row
    gi, gj = G[:, :3], G[:, 3:]
    quad = (np.einsum("ka,kab,kb->k", gi, S[i], gi) + np.einsum("ka,kab,kb->k", gj, S[j], gj)
            + 2.0 * np.einsum("ka,kab,kb->k", gi, S_c, gj))
    bearing = quad / g.bearing_sigma ** 2
    heading = (S[i, 2, 2] + S[j, 2, 2] - 2.0 * S_c[:, 2, 2]) / g.heading_sigma ** 2
    anchor = model.anchor_information * np.diagonal(S[0]).copy()
    return {"odometry": odometry, "compass": compass, "bearing": bearing, "heading": heading, "anchor": anchor}


def scaled_graph(prior: PoseGraph, factors: dict[str, float]) -> PoseGraph:
    """`prior` with each group's covariance times its factor (variances; missing groups: 1)."""
    f = {name: float(factors.get(name, 1.0)) for name in GROUPS}
    sigma = prior.camera_sigma * np.sqrt([f["bearing"], f["heading"]])
    return PoseGraph(prior.states, prior.odometry_edges, prior.odometry_cov * f["odometry"],
                     prior.compass_sigma * math.sqrt(f["compass"]), prior.camera_links, sigma)


@dataclass(frozen=True)
class Calibration:
    """The variance components of a mission (module docstring).

    factors : group -> variance factor f_g relative to the prior (sigma_g = sqrt(f_g) x prior);
        1 for a group not estimated. factor_std : its 1-sigma uncertainty, f_g sqrt(2 / r_g)
        (NaN where not estimated). redundancy, rows : r_g and n_g of the last iteration.
    estimated : the groups whose factor was estimated; skipped : group -> why not.
    iterations : solves made; converged : the last changes were within tolerance.
    graph : the prior graph with the calibrated noise (all links). solution : the SLAM solution
        of the last iteration (its weights those of the factors before the last update, which
        moved each factor by less than the tolerance when converged).
    history : the factors after each iteration.
    """

    factors: dict[str, float]
    factor_std: dict[str, float]
    redundancy: dict[str, float]
    rows: dict[str, int]
    estimated: tuple[str, ...]
    skipped: dict[str, str]
    iterations: int
    converged: bool
    graph: PoseGraph
    solution: SlamSolution
    history: tuple[dict[str, float], ...] = field(default=())

    def sigma_scale(self, group: str) -> float:
        """sqrt(f_g): the factor on the group's standard deviations."""
        return math.sqrt(self.factors[group])


def calibrate(prior: PoseGraph, measurements: Callable[[PoseGraph], GraphMeasurements], model: SensorModel,
              start: np.ndarray | None = None, *, gate_sigma: float = GATE_SIGMA,
              max_iterations: int = MAX_ITERATIONS, min_redundancy: float = MIN_REDUNDANCY,
              tolerance: float = TOLERANCE, noise_fraction: float = NOISE_FRACTION,
              **solve_options) -> Calibration:
    """Variance components of `prior`'s groups by Förstner's iteration (module docstring):
    solve (`crlb.slam.solve`, from `start`, then from the last solution), the groups' statistics
    at the solution, each estimable group's factor times u_g^T u_g / r_g, until converged.

    measurements(graph) gives the measured values under the graph's current noise (they may
    depend on it: the heading reference of a dead-reckoned graph does). Converged when every
    estimated factor changed by less than max(tolerance, noise_fraction sqrt(2 / r_g)) relative
    in the last iteration. solve_options go to
    `crlb.slam.solve` (max_rounds, xtol, ...). Raises what the solve raises (ValueError)."""
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations!r}")
    factors = {name: 1.0 for name in GROUPS}
    x = None if start is None else np.asarray(start, dtype=float)
    history: list[dict[str, float]] = []
    converged = False
    while not converged and len(history) < max_iterations:
        graph = scaled_graph(prior, factors)
        z = measurements(graph)
        sol = solve(graph, z, model, x, gate_sigma=gate_sigma, **solve_options)
        x = sol.states
        used = np.ones(len(graph.camera_links), dtype=bool)
        used[sol.outliers] = False
        stats = group_statistics(graph, z, model, x, used, gate_sigma)
        skipped = {g: why for g, s in stats.items() if (why := _why_not(s, min_redundancy))}
        estimated = tuple(g for g in GROUPS if g not in skipped)
        ratios = {g: stats[g].ratio for g in estimated}
        for g in estimated:
            factors[g] *= ratios[g]
        history.append(dict(factors))
        converged = all(abs(ratios[g] - 1.0) < max(tolerance, noise_fraction * math.sqrt(2.0 / stats[g].redundancy))
                        for g in estimated)
    std = {g: (factors[g] * math.sqrt(2.0 / stats[g].redundancy) if g in estimated else math.nan) for g in GROUPS}
    return Calibration(dict(factors), std, {g: s.redundancy for g, s in stats.items()},
                       {g: s.rows for g, s in stats.items()}, estimated, skipped, len(history), converged,
                       scaled_graph(prior, factors), sol, tuple(history))


def _why_not(s: GroupStatistics, min_redundancy: float) -> str:
    """Why a group's factor cannot be estimated ('' if it can)."""
    if s.rows == 0:
        return "no measurements"
    if not s.redundancy >= min_redundancy:
        return (f"redundancy {s.redundancy:.3g} of {s.rows} rows, below {min_redundancy:g}: the solution absorbs "
                "its residuals")
    if not (math.isfinite(s.quadratic) and s.quadratic > 0):
        return "its residuals are all zero"
    return ""


@dataclass(frozen=True)
class CameraLaw:
    """sigma = sigma0 gamma^exponent fitted to links (rad; `fit_camera_law`), with the 1-sigma
    uncertainty of the exponent and of log(sigma0) (least squares), the links used and the RMS
    scatter of log sigma about the law (the law's own misfit, dimensionless)."""

    sigma0: float
    exponent: float
    exponent_std: float
    log_sigma0_std: float
    links: int
    log_scatter: float


def fit_camera_law(gamma: np.ndarray, sigma: np.ndarray, min_links: int = 10) -> CameraLaw | None:
    """Least squares of log sigma = log sigma0 + K log gamma over links with gamma in (0, 1]
    and finite positive sigma (both columns of sigma (k, 2), or (k,)); None with fewer than
    min_links such links or no spread in gamma."""
    g = np.asarray(gamma, dtype=float).reshape(-1)
    s = np.asarray(sigma, dtype=float).reshape(len(g), -1)
    ok = (g > 0) & (g <= 1) & np.all(np.isfinite(s) & (s > 0), axis=1)
    if ok.sum() < min_links:
        return None
    xg = np.repeat(np.log(g[ok]), s.shape[1])
    y = np.log(s[ok]).ravel()
    xm = xg.mean()
    sxx = float(np.sum((xg - xm) ** 2))
    if sxx <= 1e-12 * len(xg):
        return None
    K = float(np.sum((xg - xm) * (y - y.mean())) / sxx)
    a = float(y.mean() - K * xm)
    resid = y - (a + K * xg)
    dof = max(len(y) - 2, 1)
    s2 = float(resid @ resid) / dof
    # the two components of a link share its gamma, so the effective sample is the links
    eff = s.shape[1]
    k_std = math.sqrt(s2 / sxx * eff)
    a_std = math.sqrt(s2 * eff * (1.0 / len(y) + xm * xm / sxx))
    return CameraLaw(math.exp(a), K, k_std, a_std, int(ok.sum()), math.sqrt(s2))
