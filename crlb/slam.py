"""Maximum-likelihood estimate of a survey pose graph (SLAM): the track the measurements support.

The CRLB (`crlb.fisher`, `crlb.marginals`) says how well the node positions *can* be known;
this module computes the estimate that should attain it: the states X = [x_i, y_i, theta_i]
(local ENU metres from node 0, yaw in radians counter-clockwise from east) maximising the
likelihood of every measurement of a `PoseGraph` under the paper's Gaussian model
(docs/model.md). That is the nonlinear least-squares problem

    min_X  1/2 sum_f |r_f(X)|^2,   r_f = W_f^(1/2) (h_f(X) - z_f)   (whitened residuals)

over the factors f of the graph, each with measured value z_f and information W_f:

- odometry (edge i -> j): h = [x_j - x_i, y_j - y_i] (world frame, m), W = Sigma_ij^-1;
  r = U (h - z) with U the upper Cholesky factor of Sigma_ij^-1 (U^T U = Sigma_ij^-1);
- compass (node i, where sigma_h,i is finite): h = theta_i, r = wrap(h - z) / sigma_h,i;
- camera link (i, j), two independent rows, each with the link's sigma of that component
  (`PoseGraph.camera_sigma` [bearing, relative heading], rad):
  azimuth h = atan2(y_j - y_i, x_j - x_i) (model.camera_frame "world", the paper's) or that
  minus theta_i ("body"), relative heading h = theta_j - theta_i; r = wrap(h - z) / sigma;
- anchor (node 0): h = X_0, r = sqrt(model.anchor_information) (X_0 - a) (theta wrapped), the
  gauge of `crlb.fisher.fisher_information`, so the estimate's information is exactly the J
  of the bound.

The Jacobian is analytic and sparse (the rows of `crlb.fisher` scaled by the whitening), and
`scipy.optimize.least_squares` ('trf', its trust-region steps solved by LSMR) minimises the cost
from a start (dead reckoning). The information spans twelve orders of magnitude (a short camera
link against an odometry leg, and the scale of the whole graph held by odometry alone), where
LSMR on the plain Jacobian does not converge; the solve therefore runs in preconditioned
variables y, x = x_ref + M y with M M^T = (J^T J)^-1 from one sparse factorisation (see
`_Preconditioner`), in which the Jacobian is orthogonal at x_ref. The problem is nearly linear
(odometry, compass and relative heading are linear, the azimuth nearly so at survey scale), so
a handful of iterations converge. The factorisation is exact only where it was made: from a
long mission's dead reckoning (metres off) each step is taken with a factor made where it
starts, as long as each step still halves the cost (Gauss-Newton with a trust region),
then one call converges near the solution (`STEP_NFEV`, `REFRESH_NFEV`); the factor is remade
when an outlier round changes the links.

Outliers. A false registration gives a camera link whose residual is many sigma. A link's
normalised residual is the larger |r| of its two rows at the solution. Links above `gate_sigma`
are left out and the graph re-solved (from the last solution), but in each round only those
within a factor WORST_FRACTION of the worst: a false link drags its neighbours beyond the gate
as well, and removing them with it leaves the false link even freer to pull (tried: 145 of
307 links out in the first round, and the false one at 1100 sigma). Links left out are
re-tested on each new solution and come back once if they are within the gate; the rounds end
when nothing changes (at most `max_rounds`). The links left out at the end are the outliers.
Under the model a row's residual at the solution has variance 1 - leverage <= 1, so a good
link is flagged with probability below 1 - (1 - 0.0027)^2 = 0.54 % at 3 sigma
(`expected_false_alarms`).

Measured links (`camera_measurements_from_registration`). The vision stage measures, per link,
the relative heading dtheta = theta_j - theta_i (rad, CCW positive: the similarity fitted from
image j to image i rotates pixels by -dtheta, docs/camera.md) and the bearing b of node j's
image centre in node i's body frame (FLU, rad CCW from forward: atan2 of the body-frame
offset (du, -dv), image +u forward and +v starboard; replay.vision.matching). A body vector
at bearing b points, in the world, at b + theta_i (crlb.geometry.body_to_world rotates by the
yaw), so the model's world-frame azimuth of j from i is

    atan2(y_j - y_i, x_j - x_i) = wrap(b + theta_i)   (rad, ENU, CCW from east),

and the body-frame model's azimuth is b itself. The world-frame azimuth needs a heading
reference theta_i, whose error goes straight into it. One compass reading (1 deg, interpolated
at the image stamp) is a hundred times the camera noise of a short link (0.01 deg): built on
it, the azimuths contradict each other by tens of sigma (on the sample mission 70 % of the
links land beyond 3 sigma). `heading_reference` gives the heading the graph itself supports:
the maximum-likelihood headings of the compass and relative-heading factors alone, which in
the world-frame model are exactly the heading part of the solution (headings and positions
decouple). Between linked nodes its error is that of the relative headings; its common part
is the compass averaged over the nodes tied to node 0, sigma_h / sqrt(n). That error (about
0.1 deg on the sample mission) is what the world-frame model leaves out: its bound takes the
azimuth as world-referenced, so across the radial direction it is far tighter than any
registration-based estimate can be (docs/model.md). The body-frame model ("body") uses the
bearing as measured and counts the heading's uncertainty.

The gauge. The origin is node 0's position (the dead reckoning's start), anchored with the
model's information as in crlb.fisher. The model also anchors theta_0 (information 1e6, about
0.06 deg), which for an estimate is a prior on node 0's heading: the compass observes the
absolute heading, so there is no heading gauge. `solve_dead_reckoned` centres that prior on
node 0's reference heading, the compass averaged through the links, and not on its single
compass reading, which in the body frame would rotate the whole estimate by that reading's
error (about 1 deg: 17 cm at 10 m).
"""
from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import least_squares

from .cholesky import CholeskyAnalysis, NotPositiveDefiniteError, SparseCholesky
from .fisher import camera_jacobians
from .geometry import wrap_angle
from .graph import PoseGraph
from .node_blocks import node_blocks
from .sensors import SensorModel

#: Camera links whose Jacobian blocks are formed at a time (about 100 bytes each).
JACOBIAN_CHUNK_LINKS = 65_536
#: Normalised camera residual (sigma units) above which a link is flagged as an outlier.
GATE_SIGMA = 3.0
#: Solves at most (the first, then one per change of the set of links left out).
MAX_ROUNDS = 30
#: In one round, links go out only if their residual is at least this fraction of the worst.
WORST_FRACTION = 0.5
#: Function evaluations of one least_squares call, with the preconditioner factorised where it
#: starts: STEP_NFEV (one step) while each step still cuts the cost FAR_REDUCTION-fold or more
#: (far from the solution, where the factor goes stale within a step), then REFRESH_NFEV.
#: MAX_NFEV: in all.
STEP_NFEV = 2
FAR_REDUCTION = 2.0
#: least_squares' gtol on the gradient (J M)^T r in the preconditioned variables: J M nearly
#: orthogonal makes it the Gauss-Newton step in units of the CRLB, so below 1e-6 no state would
#: move by a millionth of its std. (Each call starts at y = 0, where the relative xtol test
#: cannot fire: a call started at the optimum would otherwise spend its evaluations on
#: rejected steps.)
GTOL = 1e-6
REFRESH_NFEV = 8
MAX_NFEV = 200


@dataclass(frozen=True)
class GraphMeasurements:
    """The measured values z of a PoseGraph's factors (the graph holds structure and noise).

    odometry_m : (m, 2) world-frame displacement x_j - x_i of each odometry edge, metres.
    compass_rad : (n,) heading of each node, rad (ENU yaw); unused where the graph's
        compass_sigma is infinite.
    camera_rad : (k, 2) per camera link [azimuth, relative heading], rad; the azimuth in the
        frame of model.camera_frame (world: ENU direction of j from i; body: that minus theta_i).
    anchor : (3,) prior mean of node 0 [x, y, theta] (m, m, rad): the gauge.
    """

    odometry_m: np.ndarray
    compass_rad: np.ndarray
    camera_rad: np.ndarray
    anchor: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "odometry_m", np.asarray(self.odometry_m, dtype=float).reshape(-1, 2))
        object.__setattr__(self, "compass_rad", np.asarray(self.compass_rad, dtype=float).reshape(-1))
        object.__setattr__(self, "camera_rad", np.asarray(self.camera_rad, dtype=float).reshape(-1, 2))
        object.__setattr__(self, "anchor", np.asarray(self.anchor, dtype=float).reshape(3))

    def check(self, graph: PoseGraph) -> None:
        """ValueError unless the shapes match `graph` and the values are finite."""
        n = graph.n_nodes
        for name, value, shape in (("odometry_m", self.odometry_m, (len(graph.odometry_edges), 2)),
                                   ("compass_rad", self.compass_rad, (n,)),
                                   ("camera_rad", self.camera_rad, (len(graph.camera_links), 2)),
                                   ("anchor", self.anchor, (3,))):
            if value.shape != shape:
                raise ValueError(f"{name} has shape {value.shape}, the graph needs {shape}")
        used_compass = self.compass_rad[np.isfinite(graph.compass_sigma)]
        for name, value in (("odometry_m", self.odometry_m), ("compass_rad", used_compass),
                            ("camera_rad", self.camera_rad), ("anchor", self.anchor)):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} holds non-finite values")


def dead_reckoning_measurements(graph: PoseGraph, camera_rad: np.ndarray,
                                anchor_heading_rad: float | None = None) -> GraphMeasurements:
    """The measurements of a dead-reckoned graph: its states are the integrated odometry and
    the compass, so z_odometry = x_j - x_i and z_compass = theta_i of its own states, and the
    anchor is node 0's state (the origin of the dead reckoning), with its heading replaced by
    anchor_heading_rad when given. camera_rad: (k, 2) rad."""
    s = graph.states
    e = graph.odometry_edges
    anchor = s[0].copy()
    if anchor_heading_rad is not None:
        anchor[2] = float(anchor_heading_rad)
    return GraphMeasurements(s[e[:, 1], :2] - s[e[:, 0], :2], s[:, 2], camera_rad, anchor)


def heading_reference(graph: PoseGraph, compass_rad: np.ndarray, relative_heading_rad: np.ndarray,
                      sigma_rad: np.ndarray | None = None) -> np.ndarray:
    """(n,) maximum-likelihood headings (rad, ENU yaw, wrapped) from the compass and the relative
    headings of the graph's camera links alone: min sum ((theta_i - c_i) / sigma_h,i)^2 +
    sum ((theta_j - theta_i - dtheta_ij) / sigma_ij)^2, a linear problem on the unwrapped
    differences, solved by one sparse factorisation. No anchor: the compass observes the
    absolute heading. sigma_rad: (k,) relative-heading noise of the links (default the graph's
    heading_sigma).

    Nodes without a finite compass sigma take their heading through the links; a node with
    neither keeps its compass value (or 0); ValueError if linked nodes have no compass at all."""
    n = graph.n_nodes
    c = np.asarray(compass_rad, dtype=float).reshape(n)
    links = graph.camera_links
    sig = graph.heading_sigma if sigma_rad is None else np.asarray(sigma_rad, dtype=float)
    has = np.isfinite(graph.compass_sigma) & np.isfinite(c)
    w_c = np.where(has, 1.0 / np.where(has, graph.compass_sigma, 1.0) ** 2, 0.0)
    # Linearise about the compass: theta = c + delta, so every residual is a wrapped constant
    # plus a linear term (the problem is then exactly linear in delta).
    base = np.where(has, c, 0.0)
    i, j = links[:, 0], links[:, 1]
    z = wrap_angle(np.asarray(relative_heading_rad, dtype=float) - (base[j] - base[i]))
    w = 1.0 / sig ** 2
    L = sp.coo_matrix((np.concatenate([-w, -w, w, w]),
                       (np.concatenate([i, j, i, j]), np.concatenate([j, i, i, j]))), shape=(n, n))
    A = (L + sp.diags(w_c)).tocsc()
    b = np.bincount(j, weights=w * z, minlength=n) - np.bincount(i, weights=w * z, minlength=n)
    isolated = np.asarray(A.diagonal() == 0)
    A = A + sp.diags(isolated.astype(float))          # nodes with nothing: delta = 0
    from scipy.sparse.linalg import splu

    try:
        delta = splu(A).solve(b)
    except RuntimeError:            # a linked group of nodes without any compass
        raise ValueError("the headings are not determined: some nodes joined by camera links have "
                         "no compass measurement") from None
    return np.asarray(wrap_angle(base + delta))


def camera_measurements_from_registration(bearing_body_rad: np.ndarray, relative_heading_rad: np.ndarray,
                                          heading_i_rad: np.ndarray, frame: str = "world") -> np.ndarray:
    """(k, 2) camera measurements [azimuth, relative heading] (rad) of registered links.

    bearing_body_rad : (k,) direction of node j's image centre in node i's body frame (FLU,
        CCW from forward), rad. relative_heading_rad : (k,) theta_j - theta_i, rad.
    heading_i_rad : (k,) heading reference of node i (ENU yaw), rad; used in the world frame:
        azimuth = wrap(bearing + theta_i) (see the module docstring). frame "body": the
        azimuth is the bearing itself.
    """
    b = np.asarray(bearing_body_rad, dtype=float).reshape(-1)
    rel = np.asarray(relative_heading_rad, dtype=float).reshape(-1)
    if frame == "world":
        az = wrap_angle(b + np.asarray(heading_i_rad, dtype=float).reshape(-1))
    elif frame == "body":
        az = wrap_angle(b)
    else:
        raise ValueError(f"camera frame must be 'world' or 'body', got {frame!r}")
    return np.column_stack([az, wrap_angle(rel)])


@dataclass(frozen=True)
class SlamSolution:
    """The maximum-likelihood states of a pose graph and how the solve went.

    states : (n, 3) [x, y, theta] (ENU m, m, rad wrapped to (-pi, pi]).
    success, status, message : of the last `least_squares` call (status > 0: converged; 0:
        out of function evaluations).
    iterations : Jacobian evaluations (one per 'trf' iteration), summed over the rounds;
        function_evaluations likewise.
    cost : 1/2 sum r^2 of the whitened residuals at the solution (dimensionless), last round.
    dof : residual rows minus states of the last round; chi2_per_dof = 2 cost / dof (about 1
        when the measurements fit the noise model).
    time_s, cpu_s : wall and process CPU seconds of all the rounds.
    rounds : solves made (1 + changes of the set of links left out); factorisations : of the
        preconditioner (see `_Preconditioner`).
    camera_residual : (k, 2) normalised residuals [azimuth, relative heading] of every camera
        link of the graph (used or not) at the solution, sigma units.
    outliers : (q,) indices into graph.camera_links of the links left out of the final solve
        (beyond the gate; see the module docstring).
    gate_sigma : the gate.
    """

    states: np.ndarray
    success: bool
    status: int
    message: str
    iterations: int
    function_evaluations: int
    cost: float
    dof: int
    time_s: float
    cpu_s: float
    rounds: int
    factorisations: int
    camera_residual: np.ndarray
    outliers: np.ndarray
    gate_sigma: float

    @property
    def link_residual(self) -> np.ndarray:
        """(k,) normalised residual of each camera link: the larger |row| of its two, sigma."""
        if not len(self.camera_residual):
            return np.zeros(0)
        return np.max(np.abs(self.camera_residual), axis=1)

    @property
    def chi2_per_dof(self) -> float:
        return 2.0 * self.cost / self.dof if self.dof > 0 else float("nan")


def expected_false_alarms(links: int, gate_sigma: float = GATE_SIGMA) -> float:
    """Good links expected above the gate under the model, at most: each of a link's two
    rows exceeds it with probability erfc(gate / sqrt(2)) (residual variance <= 1)."""
    from scipy.special import erfc

    p = float(erfc(gate_sigma / np.sqrt(2.0)))
    return links * (1.0 - (1.0 - p) ** 2)


class SlamProblem:
    """Whitened residuals r(x) and their sparse Jacobian dr/dx of a pose graph's measurements
    (the module docstring lists the rows), x the flattened states [x_0, y_0, theta_0, x_1, ...]
    (m, m, rad). `use` (k,) bool keeps a subset of the camera links (default all).

    Row order: odometry (2 per edge), compass (nodes with a finite sigma), camera (azimuth,
    relative heading per used link), anchor (x_0, y_0, theta_0). `m` rows, `shape` (m, 3n).
    """

    def __init__(self, graph: PoseGraph, z: GraphMeasurements, model: SensorModel,
                 use: np.ndarray | None = None):
        z.check(graph)
        if use is None:
            use = np.ones(len(graph.camera_links), dtype=bool)
        self.n = graph.n_nodes
        self.frame = model.camera_frame
        e = graph.odometry_edges
        self.e = e
        self.z_odo = z.odometry_m
        info = np.linalg.inv(graph.odometry_cov)
        info = 0.5 * (info + np.swapaxes(info, 1, 2))
        self.U = np.swapaxes(np.linalg.cholesky(info), 1, 2)       # U^T U = Sigma^-1
        has = np.flatnonzero(np.isfinite(graph.compass_sigma))
        self.compass_nodes = has
        self.z_compass = z.compass_rad[has]
        self.w_compass = 1.0 / graph.compass_sigma[has]
        self.links = graph.camera_links[use]
        self.z_cam = z.camera_rad[use]
        self.w_cam = 1.0 / graph.camera_sigma[use]                 # (k, 2): [azimuth, relative heading]
        self.anchor = z.anchor
        self.w_anchor = float(np.sqrt(model.anchor_information))
        self.m = 2 * len(e) + len(has) + 2 * len(self.links) + 3
        self._structure()

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """(m,) whitened residuals at the flattened states x (dimensionless)."""
        X = x.reshape(-1, 3)
        e, c = self.e, self.links
        d = X[e[:, 1], :2] - X[e[:, 0], :2] - self.z_odo
        r_odo = np.einsum("kab,kb->ka", self.U, d).ravel()
        r_compass = wrap_angle(X[self.compass_nodes, 2] - self.z_compass) * self.w_compass
        az = np.arctan2(X[c[:, 1], 1] - X[c[:, 0], 1], X[c[:, 1], 0] - X[c[:, 0], 0])
        if self.frame == "body":
            az = az - X[c[:, 0], 2]
        r_az = wrap_angle(az - self.z_cam[:, 0]) * self.w_cam[:, 0]
        r_rel = wrap_angle(X[c[:, 1], 2] - X[c[:, 0], 2] - self.z_cam[:, 1]) * self.w_cam[:, 1]
        r_cam = np.column_stack([r_az, r_rel]).ravel()
        a = X[0] - self.anchor
        a[2] = wrap_angle(a[2])
        return np.concatenate([r_odo, r_compass, r_cam, self.w_anchor * a])

    def _structure(self) -> None:
        """Row and column of every Jacobian entry, in the order `jacobian` fills them."""
        e, c = self.e, self.links
        ne, nc, kc = len(e), len(self.compass_nodes), len(c)
        # odometry: row 2k+a, columns x_i, y_i, x_j, y_j
        odo_r = np.repeat(2 * np.arange(ne)[:, None] + np.arange(2), 4, axis=1)        # (ne, 8)
        cols = np.stack([3 * e[:, 0], 3 * e[:, 0] + 1, 3 * e[:, 1], 3 * e[:, 1] + 1], axis=1)
        odo_c = np.concatenate([cols, cols], axis=1)
        o = 2 * ne
        cmp_r = o + np.arange(nc)
        cmp_c = 3 * self.compass_nodes + 2
        o += nc
        ra = o + 2 * np.arange(kc)
        i, j = c[:, 0], c[:, 1]
        az_c = [3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1] if self.frame == "body" else \
            [3 * i, 3 * i + 1, 3 * j, 3 * j + 1]
        az_r = np.repeat(ra[:, None], len(az_c), axis=1)
        rel_r = np.repeat((ra + 1)[:, None], 2, axis=1)
        rel_c = np.stack([3 * i + 2, 3 * j + 2], axis=1)
        o += 2 * kc
        rows = np.concatenate([odo_r.ravel(), cmp_r, az_r.ravel(), rel_r.ravel(), o + np.arange(3)])
        cols = np.concatenate([odo_c.ravel(), cmp_c, np.stack(az_c, axis=1).ravel(), rel_c.ravel(),
                               np.arange(3)])
        self.shape = (self.m, 3 * self.n)
        # The CSR layout, made once: `jacobian` writes each value straight to its CSR position
        # (`_slot`, in the triplet order above) and shares these index arrays, read-only, between
        # its matrices. Converting triplets instead took about 100 MB of transient per call at
        # 100,000 nodes.
        order = np.lexsort((cols, rows))
        itype = np.int32 if max(self.shape[0], self.shape[1], len(rows)) < 2 ** 31 else np.int64
        self._slot: npt.NDArray[np.integer] = np.empty(len(rows), itype)
        self._slot[order] = np.arange(len(rows), dtype=itype)
        self._indices = cols[order].astype(itype)
        self._indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=self.m))].astype(itype)
        r, c = rows[order], self._indices
        self._canonical = not np.any((r[1:] == r[:-1]) & (c[1:] == c[:-1]))   # no repeated entry
        for a in (self._slot, self._indices, self._indptr):
            a.flags.writeable = False
        self._segments = (odo_r.size, nc, az_r.size)     # entries of odometry, compass, azimuth

    def jacobian(self, x: np.ndarray) -> sp.csr_matrix:
        """(m, 3n) sparse Jacobian of `residuals` at x (per m or per rad)."""
        X = x.reshape(-1, 3)
        U = self.U
        data = np.empty(len(self._slot))
        n_odo, n_cmp, n_az = self._segments
        at = self._slot
        # d r_a / d [x_i, y_i, x_j, y_j] = [-U_a0, -U_a1, U_a0, U_a1] for row a
        data[at[:n_odo]] = np.concatenate([-U, U], axis=2).reshape(-1)                   # (ne*2*4)
        data[at[n_odo:n_odo + n_cmp]] = self.w_compass
        c = self.links
        az_cols = [0, 1, 2, 3, 4] if self.frame == "body" else [0, 1, 3, 4]
        o_az, o_rel = n_odo + n_cmp, n_odo + n_cmp + n_az
        for a in range(0, len(c), JACOBIAN_CHUNK_LINKS):       # bounded transient (k, 2, 6) blocks
            b = min(a + JACOBIAN_CHUNK_LINKS, len(c))
            G = camera_jacobians(X, c[a:b], self.frame) * self.w_cam[a:b, :, None]
            data[at[o_az + a * len(az_cols):o_az + b * len(az_cols)]] = G[:, 0, az_cols].ravel()
            data[at[o_rel + 2 * a:o_rel + 2 * b]] = G[:, 1, [2, 5]].ravel()
        data[at[-3:]] = self.w_anchor
        J = sp.csr_matrix((data, self._indices, self._indptr), shape=self.shape, copy=False)
        if self._canonical:
            J.has_canonical_format = True
        return J


class _Preconditioner:
    """The change of variables x = x_ref + M y with M M^T = (J0^T J0)^-1, J0 the whitened
    Jacobian at x_ref: in y the Jacobian J M is orthogonal at x_ref and nearly so near it, so
    the LSMR solves inside 'trf' converge in a few iterations. (Column scaling alone leaves the
    information's 1e12 span of scales, short camera links against odometry and the scale of
    the whole graph held by odometry only: LSMR then needed thousands of iterations per step.)

    A = J0^T J0 is read as node blocks and factorised by `crlb.cholesky`: A = R^T R (the
    equilibrated A in nested-dissection order, supernodal Cholesky), so M = R^-1, and M and
    M^T are one triangular solve each. When no entry of A couples a position to a heading
    (the world-frame camera model) the xy and theta blocks are factorised apart: less fill,
    and M is block diagonal.

    Why not a general sparse LU (SuperLU) in the same order: on bench_slam's 100,000-node
    graph its factorisation takes 16.3 s and its L, U and exported U would be the analysis's
    peak memory; the supernodal factor takes 2.3 s and keeps 387 MB.
    """

    def __init__(self, jacobian: Callable[[], sp.spmatrix], analyses: dict[str, CholeskyAnalysis] | None = None):
        """jacobian : makes J0 (called once; J0 and A are dropped as soon as they are read, so that
        they do not add to the factorisation's peak memory).
        analyses : symbolic analyses of the blocks ("all", or "xy" and "theta" sharing one), reused
        when their pattern holds the new one and made (then stored) when not. A solve passes one
        dict to all its factorisations: the later ones factorise graphs with a subset of the
        first one's links (outliers left out), whose blocks lie in the first pattern."""
        J0 = jacobian()
        A = (J0.T @ J0).tocsc()
        del J0
        diag = A.diagonal()
        free = np.flatnonzero(diag <= 0)
        if len(free):
            nodes = np.unique(free // 3)
            raise ValueError(f"{len(free)} state(s) have no measurement (nodes {nodes[:10].tolist()}"
                             f"{' ...' if len(nodes) > 10 else ''}): the pose graph does not determine them")
        pattern, values = node_blocks(A)
        del A
        coupled = bool(np.any(values[:, :2, 2]) or np.any(values[:, 2, :2]))
        parts = {"all": (0, 1, 2)} if coupled else {"xy": (0, 1), "theta": (2,)}
        analyses = {} if analyses is None else analyses
        analysis = analyses.get("all" if coupled else "xy")
        slots = None if analysis is None else analysis.slots(pattern)
        if analysis is None or slots is None:
            # one analysis for both parts (the theta part on the position part's tree: one METIS
            # call and one set of maps; any supernode tree of the pattern gives the exact factor)
            analysis = CholeskyAnalysis(pattern, 3 if coupled else 2, None if analysis is None else analysis.order)
            slots = np.arange(len(pattern.indices))
        for name in parts:
            analyses[name] = analysis
        held = {}
        for name, comps in parts.items():
            c = np.asarray(comps)
            held[name] = np.zeros((len(analysis.pattern.indices), len(c), len(c)))
            held[name][slots] = values[:, c[:, None], c[None, :]]
        del values, slots
        dof = np.arange(3 * pattern.n)
        self.blocks = []
        for name, comps in parts.items():
            part = held.pop(name)
            try:
                factor = SparseCholesky(analysis, part)
            except NotPositiveDefiniteError:
                raise ValueError("the pose graph's information is not positive definite: some direction "
                                 "of the graph is not observed") from None
            del part
            self.blocks.append((dof[np.isin(dof % 3, comps)], factor))

    def apply(self, y: np.ndarray) -> np.ndarray:
        """M y."""
        out = np.empty_like(y)
        for idx, f in self.blocks:
            out[idx] = f.r_inverse(y[idx])
        return out

    def apply_t(self, u: np.ndarray) -> np.ndarray:
        """M^T u."""
        out = np.empty_like(u)
        for idx, f in self.blocks:
            out[idx] = f.r_inverse_t(u[idx])
        return out


def solve(graph: PoseGraph, z: GraphMeasurements, model: SensorModel, start: np.ndarray | None = None,
          *, gate_sigma: float = GATE_SIGMA, max_rounds: int = MAX_ROUNDS,
          xtol: float = 1e-10, ftol: float = 1e-10, max_nfev: int | None = None) -> SlamSolution:
    """Maximum-likelihood states of `graph` given its measurements `z` (see the module docstring).

    start : (n, 3) initial states (default graph.states, e.g. the dead reckoning).
    gate_sigma : leave out camera links whose normalised residual exceeds it, and re-solve
        (math.inf: no gate, one solve); see the module docstring. max_rounds : solves at most.
    xtol, ftol : passed to scipy.optimize.least_squares (a call usually ends first on GTOL).
        max_nfev : function evaluations in all (default MAX_NFEV).

    Raises ValueError for measurements that do not fit the graph, or a graph that does not
    determine every state.
    """
    z.check(graph)
    if max_rounds < 1:
        raise ValueError(f"max_rounds must be at least 1, got {max_rounds!r}")
    x = np.array(graph.states if start is None else start, dtype=float).reshape(graph.n_nodes, 3)
    if not np.all(np.isfinite(x)):
        raise ValueError("the start states hold non-finite values")
    t0, c0 = time.perf_counter(), time.process_time()
    with _single_threaded_blas():
        return _solve(graph, z, model, x, gate_sigma, max_rounds, xtol, ftol, max_nfev, t0, c0)


def _single_threaded_blas() -> Any:
    """BLAS on one thread (threadpoolctl, if installed): the solve's BLAS work is vector dot
    products inside LSMR, which threaded OpenBLAS made ten times slower on a shared machine."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _solve(graph: PoseGraph, z: GraphMeasurements, model: SensorModel, x: np.ndarray, gate_sigma: float,
           max_rounds: int, xtol: float, ftol: float, max_nfev: int | None, t0: float,
           c0: float) -> SlamSolution:
    k = len(graph.camera_links)
    removed = np.zeros(k, dtype=bool)          # links left out of the current solve
    analyses: dict[str, CholeskyAnalysis] = {}  # the factor's symbolic analysis, made once (_Preconditioner)
    readmitted = np.zeros(k, dtype=bool)       # links that came back once (no second return)
    budget = max_nfev if max_nfev is not None else MAX_NFEV
    iterations = nfev = rounds = factorisations = 0
    while True:                                         # outlier rounds
        problem = SlamProblem(graph, z, model, ~removed)
        # A new set of links: M of the old set would leave about 2 x (links changed) slow
        # LSMR iterations. From dead reckoning the first calls are short: M is exact only
        # where it was factorised, and the strong camera rows' change over a long step leaks
        # into the weak directions (the graph's scale) it amplifies; refactorised near the
        # solution, a call converges in a few evaluations.
        short = rounds == 0          # one step per factorisation while far (from dead reckoning)
        while True:                                     # least_squares calls, each re-preconditioned
            pre = None                                  # one factor in memory at a time
            pre = _Preconditioner(partial(problem.jacobian, x.ravel()), analyses)
            factorisations += 1
            before = float(0.5 * np.sum(problem.residuals(x.ravel()) ** 2))
            last, x = _least_squares(problem, pre, x, xtol, ftol,
                                     min(STEP_NFEV if short else REFRESH_NFEV, budget - nfev))
            iterations += last.njev
            nfev += last.nfev
            short = short and last.cost < before / FAR_REDUCTION
            if last.status != 0 or nfev >= budget:
                break
        pre = None
        rounds += 1
        residual = camera_residuals(graph, z, model, x)
        worst = np.max(np.abs(residual), axis=1) if k else np.zeros(0)
        back = removed & ~readmitted & (worst <= gate_sigma)
        over = ~removed & (worst > gate_sigma)
        # Only the links near the worst go out in one round: a false link drags its
        # neighbours beyond the gate too, and they recover once it is out.
        new = over & (worst >= WORST_FRACTION * worst[over].max()) if over.any() else over
        if not (back.any() or new.any()) or rounds >= max_rounds or nfev >= budget:
            break
        readmitted |= back
        removed = (removed & ~back) | new
    x = x.copy()
    x[:, 2] = wrap_angle(x[:, 2])
    return SlamSolution(states=x, success=last.status > 0, status=last.status, message=last.message,
                        iterations=iterations, function_evaluations=nfev, cost=last.cost,
                        dof=int(problem.m - x.size), time_s=time.perf_counter() - t0,
                        cpu_s=time.process_time() - c0, rounds=rounds, factorisations=factorisations,
                        camera_residual=residual, outliers=np.flatnonzero(removed), gate_sigma=float(gate_sigma))


@dataclass(frozen=True)
class _Call:
    """What the solve keeps of one least_squares call (not its Jacobian operator, which holds
    the factor)."""

    status: int
    message: str
    cost: float
    njev: int
    nfev: int


def _least_squares(problem: SlamProblem, pre: _Preconditioner, x: np.ndarray, xtol: float, ftol: float,
                   max_nfev: int) -> tuple[_Call, np.ndarray]:
    """One scipy.optimize.least_squares ('trf', LSMR) call in the preconditioned variables
    y, x = x_ref + M y, from y = 0; returns its figures and the states (n, 3)."""
    from scipy.sparse.linalg import LinearOperator

    x_ref = x.ravel().copy()

    def residuals(y: np.ndarray) -> np.ndarray:
        return problem.residuals(x_ref + pre.apply(y))

    def jacobian(y: np.ndarray) -> LinearOperator:
        J = problem.jacobian(x_ref + pre.apply(y))
        JT = J.T                    # a CSC view (no copy); its products sum in the order of J.T's CSR
        return LinearOperator(J.shape, matvec=lambda v: J @ pre.apply(np.ravel(v)),
                              rmatvec=lambda u: pre.apply_t(JT @ np.ravel(u)), dtype=float)

    # The Gauss-Newton step in y is about -(J M)^T r (J M nearly orthogonal): its length sets
    # the variables' scale, so that the first trust region can hold it.
    step = float(np.linalg.norm(pre.apply_t(problem.jacobian(x_ref).T @ problem.residuals(x_ref))))
    sol = least_squares(residuals, np.zeros(x_ref.size), jac=jacobian, method="trf", tr_solver="lsmr",
                        x_scale=max(step, 1e-9), xtol=xtol, ftol=ftol, gtol=GTOL, max_nfev=max(1, max_nfev))
    call = _Call(int(sol.status), str(sol.message), float(sol.cost), int(sol.njev or 0), int(sol.nfev))
    return call, (x_ref + pre.apply(sol.x)).reshape(-1, 3)


def solve_dead_reckoned(graph: PoseGraph, bearing_body_rad: np.ndarray, relative_heading_rad: np.ndarray,
                        model: SensorModel, **options: Any) -> tuple[SlamSolution, np.ndarray]:
    """The maximum-likelihood estimate of a dead-reckoned graph whose camera links were measured
    by registration (the module docstring derives each step):

    1. heading reference: compass (the graph's headings) and relative headings, no anchor;
    2. camera measurements: azimuth = wrap(bearing + reference heading of node i) in the world
       frame (the bearing itself in the body frame), relative heading as measured;
    3. the anchor's heading prior at node 0's reference heading; start: dead-reckoned
       positions with the reference headings;
    4. `solve` (options: gate_sigma, max_rounds, xtol, ftol, max_nfev).

    graph : the flown graph (states = dead reckoning, camera links with their sigma).
    bearing_body_rad, relative_heading_rad : (k,) per camera link of graph, rad.
    Returns (solution, reference headings (n,) rad)."""
    links = graph.camera_links
    ref = heading_reference(graph, graph.states[:, 2], relative_heading_rad)
    cam = camera_measurements_from_registration(bearing_body_rad, relative_heading_rad, ref[links[:, 0]],
                                                model.camera_frame)
    z = dead_reckoning_measurements(graph, cam, anchor_heading_rad=float(ref[0]))
    start = np.column_stack([graph.positions, ref])
    return solve(graph, z, model, start, **options), ref


def camera_residuals(graph: PoseGraph, z: GraphMeasurements, model: SensorModel,
                     states: np.ndarray) -> np.ndarray:
    """(k, 2) normalised residuals wrap(h - z) / sigma [azimuth, relative heading] of every
    camera link of `graph` at `states` (sigma units)."""
    X = np.asarray(states, dtype=float).reshape(-1, 3)
    c = graph.camera_links
    az = np.arctan2(X[c[:, 1], 1] - X[c[:, 0], 1], X[c[:, 1], 0] - X[c[:, 0], 0])
    if model.camera_frame == "body":
        az = az - X[c[:, 0], 2]
    rel = X[c[:, 1], 2] - X[c[:, 0], 2]
    h = np.column_stack([az, rel])
    return np.asarray(wrap_angle(h - z.camera_rad)) / graph.camera_sigma
