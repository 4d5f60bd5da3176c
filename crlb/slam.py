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
when an outlier round changes the links. A call that lowers the cost by no more than rounding
ends the calls (`STALL_REDUCTION`): at the optimum the gradient's rounding noise can stay just
above GTOL and every step be rejected (tried: 173 evaluations spent so on a 1,000-node graph).

Outliers: the robust solve (`solve`, robust=True, the default). A false registration claims a
relative pose that may be anywhere at the sigma of a good one, so least squares bends around
it by tens of sigma, and a gate applied to that solution sees its neighbours beyond it too
(tried: 145 of 307 links out in the first round, and the false one at 1100 sigma). The passes:

1. the links whose relative heading the robust heading reference rejects are suspects
   (`robust_heading_reference`: a Cauchy loss on the relative headings, started from the
   compass alone; its docstring says why from there);
2. least squares with a Cauchy loss (crlb.robust.CauchyRows) on the camera rows at ROBUST_C0
   sigma, from the start: a good link still outweighs the odometry and compass hundreds of
   times, a false one far beyond ROBUST_C0 sigma of its dead-reckoned prediction hardly counts;
3. the Cauchy loss at ROBUST_C robust scales s of the residuals (crlb.robust.robust_scale: s = 1
   when they scatter as the model says), at most ROBUST_NFEV evaluations;
4. the gate: a link whose chi-square (r_azimuth / s_a)^2 + (r_heading / s_h)^2 exceeds
   crlb.robust.chi2_gate(gate_sigma) is left out, and the graph solved by least squares without
   the links left out; they are re-tested on each new solution and come back once if within
   the gate, the rounds ending when nothing changes (at most `max_rounds`). The links left out
   at the end are the outliers; the estimate is the maximum-likelihood estimate of the others.

The loss works in the solve's preconditioned variables as any residual function does (a row's
weight does not depend on the variables' parametrisation); the preconditioner of a Cauchy pass
is factorised from the Jacobian with its rows scaled by the square roots of their IRLS weights,
the normal matrix the pass's steps solve. Under the model a row's residual at the solution has
variance 1 - leverage <= 1, so a good link is flagged with probability below 1 - (1 -
0.0027)^2 = 0.54 % at 3 sigma (`expected_false_alarms`). robust=False keeps the gate alone,
on the larger |row| of each link in sigma and the worst links first (`_gate_changes`).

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
error (about 1 deg: 17 cm at 10 m). A part of the graph joined to node 0 by no odometry edge
and no camera link, or a group of linked nodes without any compass, has a gauge of its own
(`free_parts`): its lowest node held at its start with the anchor's information, reported.

Steps always factorise. Where the preconditioner's factorisation breaks down (a direction the
graph barely observes: links between nodes a step brought within millimetres of each other, the
scale of a part held by camera links only) it is damped as Levenberg-Marquardt does
(`damped_cholesky`); as a preconditioner that changes how fast LSMR converges, not the problem.
"""
from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from .node_blocks import NodePattern, node_blocks
from .robust import CauchyRows, cauchy_weights, chi2_gate, false_alarm_probability, link_chi2, robust_scale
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
#: A call that lowers the cost by less than this fraction ends the calls (`_converge`).
STALL_REDUCTION = 1e-12
#: Cauchy scale of the robust pass, in robust-scale units of the normalised residuals
#: (crlb.robust): residuals well inside it count as squares, far beyond it hardly at all.
ROBUST_C = 3.0
#: Function evaluations of the Cauchy pass at most: it only has to free the good links from
#: the false ones' pull before the gate; the gate's least-squares rounds then converge.
ROBUST_NFEV = REFRESH_NFEV
#: The first Cauchy scale of a robust pass started from dead reckoning and the compass (in
#: sigma units): a good link, its innovation against them some tens of its sigma, still
#: outweighs them hundreds of times (`robust_heading_reference`); it halves down to ROBUST_C.
ROBUST_C0 = 30.0
#: Iterations of the robust heading reference at its final scale, at most.
HEADING_FINAL = 8
#: Levenberg-Marquardt damping of a factorisation that breaks down (`damped_cholesky`): the
#: first lambda, its growth per failure, and the last (which always factorises).
DAMPING_START = 1e-10
DAMPING_GROWTH = 100.0
DAMPING_MAX = 1.0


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
                      sigma_rad: np.ndarray | None = None, weights: np.ndarray | None = None) -> np.ndarray:
    """(n,) maximum-likelihood headings (rad, ENU yaw, wrapped) from the compass and the relative
    headings of the graph's camera links alone: min sum ((theta_i - c_i) / sigma_h,i)^2 +
    sum ((theta_j - theta_i - dtheta_ij) / sigma_ij)^2, a linear problem on the unwrapped
    differences, solved by one sparse factorisation (`HeadingSolver`). No anchor: the compass
    observes the absolute heading. sigma_rad: (k,) link noise (default the graph's
    heading_sigma); weights: (k,) factors on the
    links' information (default 1; the robust reference's IRLS weights).

    Nodes without a finite compass sigma take their heading through the links; a group of
    nodes joined by links without any compass keeps its lowest node's given value (or 0) and
    the links' differences from it (its own gauge, as `free_parts`); a node with neither keeps
    its value (or 0)."""
    return HeadingSolver(graph, compass_rad, relative_heading_rad, sigma_rad).solve(weights)


class HeadingSolver:
    """The heading reference's linear problem (`heading_reference`), solved for any link
    weights on one symbolic analysis of its pattern (crlb.cholesky): the robust reference
    solves it a dozen times with new weights (on 10,000 nodes and 120,000 links, 0.12 s a
    solve against 0.4 s for SuperLU's).

    Linearised about the compass, theta = c + delta: every residual is a wrapped constant plus
    a linear term, so the problem is exactly linear in delta."""

    def __init__(self, graph: PoseGraph, compass_rad: np.ndarray, relative_heading_rad: np.ndarray,
                 sigma_rad: np.ndarray | None = None):
        n = self.n = graph.n_nodes
        c = np.asarray(compass_rad, dtype=float).reshape(n)
        self.links = graph.camera_links
        sig = graph.heading_sigma if sigma_rad is None else np.asarray(sigma_rad, dtype=float)
        has = np.isfinite(graph.compass_sigma) & np.isfinite(c)
        self.w_compass = np.where(has, 1.0 / np.where(has, graph.compass_sigma, 1.0) ** 2, 0.0)
        self.base = np.where(np.isfinite(c), c, 0.0)
        i, j = self.links[:, 0], self.links[:, 1]
        self.z = np.asarray(wrap_angle(np.asarray(relative_heading_rad, dtype=float) - (self.base[j] - self.base[i])))
        self.w_links = 1.0 / sig ** 2
        self.held = np.zeros(n)
        self.held[_untied_roots(n, self.links, has)] = 1.0     # a linked group without compass: delta = 0 at its root
        self._analysis: CholeskyAnalysis | None = None

    def solve(self, weights: np.ndarray | None = None) -> np.ndarray:
        """(n,) headings (rad, wrapped) with the links' information times `weights` (k,) > 0."""
        n, (i, j) = self.n, self.links.T
        w = self.w_links if weights is None else self.w_links * np.asarray(weights, dtype=float)
        d = self.w_compass + self.held + np.bincount(i, w, minlength=n) + np.bincount(j, w, minlength=n)
        d[d == 0] = 1.0                                     # nodes with nothing: delta = 0
        ar = np.arange(n)
        A = sp.coo_matrix((np.concatenate([-w, -w, d]), (np.concatenate([i, j, ar]), np.concatenate([j, i, ar]))),
                          shape=(n, n)).tocsr()
        A.sum_duplicates()
        A.sort_indices()
        wz = w * self.z
        b = np.bincount(j, weights=wz, minlength=n) - np.bincount(i, weights=wz, minlength=n)
        if self._analysis is None:
            self._analysis = CholeskyAnalysis(NodePattern(A.indptr, A.indices, n), 1)
        try:
            delta = SparseCholesky(self._analysis, A.data.reshape(-1, 1, 1)).solve(b)
        except NotPositiveDefiniteError:    # weights spanning beyond the factor's pivot tolerance
            from scipy.sparse.linalg import splu

            delta = splu(A.tocsc()).solve(b)
        return np.asarray(wrap_angle(self.base + delta))


def robust_heading_reference(graph: PoseGraph, compass_rad: np.ndarray, relative_heading_rad: np.ndarray,
                             sigma_rad: np.ndarray | None = None,
                             gate_sigma: float = GATE_SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """`heading_reference` with a Cauchy loss on the relative headings, and the links it
    rejects: ((n,) headings rad, (k,) bool suspects).

    Iteratively reweighted least squares, weights 1 / (1 + (r / c)^2) of each link's
    normalised residual r = wrap(theta_j - theta_i - dtheta_ij) / sigma_ij, started from the
    compass alone (the plain solution where a node has none) at c = ROBUST_C0, then c halved
    each iteration down to ROBUST_C x the residuals' robust scale s (crlb.robust), and at most
    HEADING_FINAL iterations there (until no weight moves by 1e-3).

    Why from the compass. A link whose innovation against the compass is nu sigma keeps the
    weight c^2 / nu^2 of its information 1 / sigma^2; nu sigma is about the compass's own
    error, so a good link weighs about c^2 / 2 times the compass (450 times at c = 30) and is
    fitted in one iteration, while a false one, its error e far beyond c sigma_h, weighs
    (c sigma_h / e)^2 of the compass and stays out. From the plain solution instead, a false
    link that is the only one between two groups of nodes (a featureless patch) is fitted
    exactly, its residual 0: no reweighting would see it. Suspects: |r| beyond gate_sigma x s
    at the end (s recomputed there)."""
    sig = graph.heading_sigma if sigma_rad is None else np.asarray(sigma_rad, dtype=float)
    links = graph.camera_links
    rel = np.asarray(relative_heading_rad, dtype=float)
    c_in = np.asarray(compass_rad, dtype=float).reshape(-1)
    solver = HeadingSolver(graph, c_in, rel, sig)
    ref = solver.solve()
    if not len(links):
        return ref, np.zeros(0, dtype=bool)

    def normalised(h: np.ndarray) -> np.ndarray:
        return np.asarray(wrap_angle(h[links[:, 1]] - h[links[:, 0]] - rel)) / sig

    has = np.isfinite(graph.compass_sigma) & np.isfinite(c_in)
    r = normalised(np.where(has, c_in, ref))
    c, floor = ROBUST_C0, None
    w = np.zeros(len(links))
    final = 0
    while final < HEADING_FINAL:
        w_new = cauchy_weights(r, c)
        settled = floor is not None and c <= floor and np.max(np.abs(w_new - w)) < 1e-3
        w = w_new
        ref = solver.solve(np.maximum(w, 1e-12))
        r = normalised(ref)
        if settled:
            break
        if floor is None:                   # the scale of the residuals once the good links fit
            floor = ROBUST_C * robust_scale(r)
        final += c <= floor
        c = max(floor, 0.5 * c)
    return ref, np.abs(r) > gate_sigma * robust_scale(r)


def free_parts(graph: PoseGraph) -> np.ndarray:
    """(g,) flat state indices 3 i + c (c: 0 x, 1 y, 2 theta) that need a gauge of their own
    besides node 0's anchor: the parts of the graph its measurements do not tie to node 0.

    Positions: each connected component of the nodes joined by odometry edges or camera links
    that does not hold node 0 floats as a whole; its lowest node's x and y are held. (A part
    joined only by camera links is tied in direction, not in scale: that freedom is left to
    the damped steps, `_Preconditioner`.) Headings: each component of the nodes joined by
    camera links (relative headings) that holds neither node 0 nor a node with a compass
    turns freely; its lowest node's theta is held. Empty for every graph the CRLB bounds."""
    n = graph.n_nodes
    node0 = np.arange(n) == 0
    xy = _untied_roots(n, np.vstack([graph.odometry_edges, graph.camera_links]), node0)
    theta = _untied_roots(n, graph.camera_links, node0 | np.isfinite(graph.compass_sigma))
    return np.sort(np.concatenate([3 * xy, 3 * xy + 1, 3 * theta + 2])).astype(np.int64)


def _untied_roots(n: int, pairs: np.ndarray, tied: np.ndarray) -> np.ndarray:
    """The lowest node of every connected component of the n nodes joined by `pairs` (k, 2)
    that holds no node where `tied` (n,) is True."""
    from scipy.sparse.csgraph import connected_components

    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    A = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(A, directed=False)
    held = np.zeros(label.max() + 1 if n else 0, dtype=bool)
    held[label[tied]] = True
    roots = np.unique(label, return_index=True)[1]          # lowest node of each component
    return roots[~held[label[roots]]].astype(np.int64)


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
    robust : whether the Cauchy pass ran (`solve`); residual_scale : (2,) robust scale
        [azimuth, relative heading] of the normalised camera residuals the gate divides by
        (crlb.robust; 1 when they scatter as the model says, or without the robust pass);
        chi2_gate : the gate on link_chi2 (crlb.robust.chi2_gate).
    gauges : (g,) flat state indices 3 i + c held at their start besides node 0's anchor
        (`free_parts`: parts of the graph nothing ties to node 0).
    damping : the largest Levenberg-Marquardt lambda a factorisation needed (0: none).
    odometry_chi2, odometry_rows : sum of the squared whitened odometry residuals at the
        solution, and their number: under the model its mean is the odometry's redundancy,
        at most odometry_rows (far more: the camera links pull against the DVL).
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
    robust: bool = False
    residual_scale: np.ndarray = field(default_factory=lambda: np.ones(2))
    chi2_gate: float = math.inf
    gauges: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    damping: float = 0.0
    odometry_chi2: float = math.nan
    odometry_rows: int = 0

    @property
    def link_chi2(self) -> np.ndarray:
        """(k,) the gate's statistic of each camera link, (r_a / s_a)^2 + (r_h / s_h)^2 with
        s = residual_scale (crlb.robust)."""
        return link_chi2(self.camera_residual, self.residual_scale)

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
    rows exceeds it with probability erfc(gate / sqrt(2)) (residual variance <= 1); the
    chi-square gate has the same rate (crlb.robust.chi2_gate)."""
    return 0.0 if math.isinf(gate_sigma) else links * false_alarm_probability(gate_sigma)


class SlamProblem:
    """Whitened residuals r(x) and their sparse Jacobian dr/dx of a pose graph's measurements
    (the module docstring lists the rows), x the flattened states [x_0, y_0, theta_0, x_1, ...]
    (m, m, rad). `use` (k,) bool keeps a subset of the camera links (default all).

    Row order: odometry (2 per edge), compass (nodes with a finite sigma), camera (azimuth,
    relative heading per used link), anchor (x_0, y_0, theta_0), then one row per extra gauge
    (`gauges`: flat state indices 3 i + c, held at `gauge_values` with the anchor's weight;
    `free_parts`). `m` rows, `shape` (m, 3n).
    """

    def __init__(self, graph: PoseGraph, z: GraphMeasurements, model: SensorModel,
                 use: np.ndarray | None = None, gauges: np.ndarray | None = None,
                 gauge_values: np.ndarray | None = None):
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
        self.gauges = np.zeros(0, dtype=np.int64) if gauges is None else np.asarray(gauges, dtype=np.int64)
        self.gauge_values = np.asarray(np.zeros(0) if gauge_values is None else gauge_values, dtype=float)
        if self.gauge_values.shape != self.gauges.shape:
            raise ValueError(f"{len(self.gauges)} gauges but {self.gauge_values.size} gauge values")
        self.m = 2 * len(e) + len(has) + 2 * len(self.links) + 3 + len(self.gauges)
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
        return np.concatenate([r_odo, r_compass, r_cam, self.w_anchor * a, self._gauge_residuals(x)])

    def _gauge_residuals(self, x: np.ndarray) -> np.ndarray:
        """The extra gauges' rows: anchor weight x (state - held value), headings wrapped."""
        d = x[self.gauges] - self.gauge_values
        heading = self.gauges % 3 == 2
        d[heading] = wrap_angle(d[heading])
        return self.w_anchor * d

    @property
    def camera_rows(self) -> slice:
        """The rows of the camera links (azimuth, relative heading per used link, interleaved)."""
        start = 2 * len(self.e) + len(self.compass_nodes)
        return slice(start, start + 2 * len(self.links))

    @property
    def odometry_rows(self) -> slice:
        """The rows of the odometry edges (2 per edge)."""
        return slice(0, 2 * len(self.e))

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
        rows = np.concatenate([odo_r.ravel(), cmp_r, az_r.ravel(), rel_r.ravel(), o + np.arange(3),
                               o + 3 + np.arange(len(self.gauges))])
        cols = np.concatenate([odo_c.ravel(), cmp_c, np.stack(az_c, axis=1).ravel(), rel_c.ravel(),
                               np.arange(3), self.gauges])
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
        data[at[len(at) - 3 - len(self.gauges):]] = self.w_anchor       # anchor and extra gauges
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
        self.damping = 0.0          # the largest lambda of `damped_cholesky` (0: none needed)
        for name, comps in parts.items():
            part = held.pop(name)
            factor, lam = damped_cholesky(analysis, part)
            self.damping = max(self.damping, lam)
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


def damped_cholesky(analysis: CholeskyAnalysis, values: np.ndarray) -> tuple[SparseCholesky, float]:
    """The factor of A (node blocks `values` on analysis.pattern), or, where A is not
    numerically positive definite, of A + lambda diag(A) with the smallest lambda of
    DAMPING_START x DAMPING_GROWTH^k that factorises (Levenberg-Marquardt's damping: on the
    equilibrated matrix D A D, unit diagonal, it adds lambda I, so lambda = 1 always
    factorises). Returns (factor, lambda; 0 when A itself factorised).

    As a preconditioner the damped factor changes only how fast LSMR converges, not the
    problem least_squares solves: a direction the graph barely observes (a pivot below
    1e-13 of the diagonal, e.g. links between nodes a step brought within millimetres, or
    the scale of a part tied by camera links only) keeps its start value instead of ending
    the solve. ValueError when even lambda = 1 fails (non-finite information)."""
    lam = 0.0
    while True:
        try:
            return SparseCholesky(analysis, _marquardt(values, analysis.pattern.diag, lam) if lam else values), lam
        except NotPositiveDefiniteError:
            if lam >= DAMPING_MAX:
                raise ValueError("the pose graph's information is not finite: no damping makes it positive "
                                 "definite") from None
            lam = DAMPING_START if lam == 0 else min(lam * DAMPING_GROWTH, DAMPING_MAX)


def _marquardt(values: np.ndarray, diag: np.ndarray, lam: float) -> np.ndarray:
    """A copy of the node blocks with each diagonal entry of A scaled by 1 + lam."""
    out = np.array(values, dtype=float, copy=True)
    d = diag[diag >= 0]
    ar = np.arange(out.shape[1])
    out[d[:, None], ar[None, :], ar[None, :]] *= 1.0 + lam
    return out


def solve(graph: PoseGraph, z: GraphMeasurements, model: SensorModel, start: np.ndarray | None = None,
          *, gate_sigma: float = GATE_SIGMA, max_rounds: int = MAX_ROUNDS, robust: bool = True,
          suspect: np.ndarray | None = None, xtol: float = 1e-10, ftol: float = 1e-10,
          max_nfev: int | None = None) -> SlamSolution:
    """Maximum-likelihood states of `graph` given its measurements `z` (see the module docstring).

    start : (n, 3) initial states (default graph.states, e.g. the dead reckoning).
    gate_sigma : leave out camera links beyond the gate, and re-solve (math.inf: no gate, one
        solve of every link); see the module docstring. max_rounds : solves at most.
    robust : a Cauchy pass before the gate, which then tests each link's chi-square at the
        residuals' robust scale (crlb.robust); False: the gate alone, on the larger |row| of
        each link in sigma, the worst links first. No effect without a gate.
    suspect : (k,) bool, links left out of the first least-squares pass; the gate re-tests
        them. Default (robust): the links whose relative heading the robust heading reference
        of z's compass and relative headings rejects (`robust_heading_reference`).
    xtol, ftol : passed to scipy.optimize.least_squares (a call usually ends first on GTOL).
        max_nfev : function evaluations in all (default MAX_NFEV).

    Parts of the graph nothing ties to node 0 get a gauge of their own (`free_parts`), and a
    factorisation that breaks down is damped (`damped_cholesky`); both are reported. Raises
    ValueError for measurements that do not fit the graph, or states no measurement touches.
    """
    z.check(graph)
    if max_rounds < 1:
        raise ValueError(f"max_rounds must be at least 1, got {max_rounds!r}")
    x = np.array(graph.states if start is None else start, dtype=float).reshape(graph.n_nodes, 3)
    if not np.all(np.isfinite(x)):
        raise ValueError("the start states hold non-finite values")
    k = len(graph.camera_links)
    opts = _Options(gate_sigma, max_rounds, robust and math.isfinite(gate_sigma) and k > 0, xtol, ftol,
                    MAX_NFEV if max_nfev is None else max_nfev)
    if suspect is None and opts.robust:
        suspect = robust_heading_reference(graph, z.compass_rad, z.camera_rad[:, 1], gate_sigma=gate_sigma)[1]
    first_out = np.zeros(k, dtype=bool) if suspect is None else np.asarray(suspect, dtype=bool).reshape(k).copy()
    t0, c0 = time.perf_counter(), time.process_time()
    with _single_threaded_blas():
        return _solve(graph, z, model, x, first_out, opts, t0, c0)


def _single_threaded_blas() -> Any:
    """BLAS on one thread (threadpoolctl, if installed): the solve's BLAS work is vector dot
    products inside LSMR, which threaded OpenBLAS made ten times slower on a shared machine."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


@dataclass(frozen=True)
class _Options:
    gate_sigma: float
    max_rounds: int
    robust: bool
    xtol: float
    ftol: float
    max_nfev: int


@dataclass
class _Tally:
    """What a solve has spent so far, over its least_squares calls."""

    budget: int
    iterations: int = 0
    nfev: int = 0
    factorisations: int = 0
    damping: float = 0.0

    @property
    def spent(self) -> bool:
        return self.nfev >= self.budget


def _solve(graph: PoseGraph, z: GraphMeasurements, model: SensorModel, x: np.ndarray, removed: np.ndarray,
           opts: _Options, t0: float, c0: float) -> SlamSolution:
    """The passes of `solve`: least squares without the suspects; the Cauchy pass (robust);
    then the gate's rounds, each a least-squares solve of the links it keeps."""
    gauges = free_parts(graph)
    held = x.ravel()[gauges]
    tally = _Tally(opts.max_nfev)
    analyses: dict[str, CholeskyAnalysis] = {}  # the factor's symbolic analysis, made once (_Preconditioner)
    make = partial(SlamProblem, graph, z, model, gauges=gauges, gauge_values=held)
    problem = make(~removed) if not opts.robust else make(None)
    # From dead reckoning the first calls are short: M is exact only where it was factorised,
    # and the strong camera rows' change over a long step leaks into the weak directions (the
    # graph's scale) it amplifies; refactorised near the solution, a call converges in a few
    # evaluations.
    first = CauchyRows(problem.m, problem.camera_rows, ROBUST_C0) if opts.robust else None
    last, x = _converge(problem, x, tally, analyses, opts, far=True, loss=first)
    rounds, scale = 1, np.ones(2)
    if opts.robust and not tally.spent:
        scale = _residual_scales(camera_residuals(graph, z, model, x)[~removed])
        everything = problem
        loss = CauchyRows(everything.m, everything.camera_rows, np.tile(ROBUST_C * scale, len(removed)))
        last, x = _converge(everything, x, tally, analyses, opts, far=False, loss=loss, cap=ROBUST_NFEV)
        rounds += 1
        scale = _residual_scales(camera_residuals(graph, z, model, x))
    gate = chi2_gate(opts.gate_sigma)
    readmitted = np.zeros(len(removed), dtype=bool)   # links that came back once (no second return)
    plain = not opts.robust           # the last solve was least squares of the links kept
    while True:                                         # outlier rounds
        residual = camera_residuals(graph, z, model, x)
        back, new = _gate_changes(residual, scale, removed, readmitted, gate, opts)
        if (not (back.any() or new.any()) and plain) or rounds >= opts.max_rounds or tally.spent:
            break
        readmitted |= back
        removed = (removed & ~back) | new
        # A new set of links: M of the old set would leave about 2 x (links changed) slow
        # LSMR iterations; the factor is remade (on the first symbolic analysis).
        problem = make(~removed)
        last, x = _converge(problem, x, tally, analyses, opts, far=False)
        rounds, plain = rounds + 1, True
    return _solution(problem, x, last, tally, rounds, residual, removed, opts, scale, gate, t0, c0)


def _gate_changes(residual: np.ndarray, scale: np.ndarray, removed: np.ndarray, readmitted: np.ndarray,
                  gate: float, opts: _Options) -> tuple[np.ndarray, np.ndarray]:
    """(links to take back, links to leave out) at the residuals (k, 2) of a solution.

    Robust: the chi-square of each link at the robust scale against the gate, every link
    beyond it out at once (the Cauchy pass has already freed the good links from the false
    ones' pull). Not robust: the larger |row| in sigma against gate_sigma, and in one round
    only the links within WORST_FRACTION of the worst: a false link drags its neighbours
    beyond the gate too, and they recover once it is out (tried: 145 of 307 links out in
    the first round, and the false one at 1100 sigma)."""
    if opts.robust:
        q = link_chi2(residual, scale)
        return removed & ~readmitted & (q <= gate), ~removed & (q > gate)
    worst = np.max(np.abs(residual), axis=1) if len(residual) else np.zeros(0)
    back = removed & ~readmitted & (worst <= opts.gate_sigma)
    over = ~removed & (worst > opts.gate_sigma)
    new = over & (worst >= WORST_FRACTION * worst[over].max()) if over.any() else over
    return back, new


def _residual_scales(residual: np.ndarray) -> np.ndarray:
    """(2,) robust scales [azimuth, relative heading] of (k, 2) normalised residuals."""
    r = np.asarray(residual, dtype=float).reshape(-1, 2)
    return np.array([robust_scale(r[:, 0]), robust_scale(r[:, 1])])


def _solution(problem: SlamProblem, x: np.ndarray, last: _Call, tally: _Tally, rounds: int, residual: np.ndarray,
              removed: np.ndarray, opts: _Options, scale: np.ndarray, gate: float, t0: float,
              c0: float) -> SlamSolution:
    odometry = problem.residuals(x.ravel())[problem.odometry_rows]
    x = x.copy()
    x[:, 2] = wrap_angle(x[:, 2])
    return SlamSolution(states=x, success=last.status > 0, status=last.status, message=last.message,
                        iterations=tally.iterations, function_evaluations=tally.nfev, cost=last.cost,
                        dof=int(problem.m - x.size), time_s=time.perf_counter() - t0,
                        cpu_s=time.process_time() - c0, rounds=rounds, factorisations=tally.factorisations,
                        camera_residual=residual, outliers=np.flatnonzero(removed),
                        gate_sigma=float(opts.gate_sigma), robust=opts.robust, residual_scale=scale,
                        chi2_gate=gate, gauges=problem.gauges.copy(), damping=tally.damping,
                        odometry_chi2=float(odometry @ odometry), odometry_rows=int(odometry.size))


def _converge(problem: SlamProblem, x: np.ndarray, tally: _Tally, analyses: dict[str, CholeskyAnalysis],
              opts: _Options, far: bool, loss: CauchyRows | None = None,
              cap: int | None = None) -> tuple[_Call, np.ndarray]:
    """least_squares calls, each in variables preconditioned where it starts, until one
    converges or the budget (or `cap` more evaluations) is spent. far: one step per
    factorisation while each step still cuts the cost FAR_REDUCTION-fold (from dead
    reckoning). loss: the Cauchy pass's."""
    short = far
    limit = tally.budget if cap is None else min(tally.budget, tally.nfev + cap)
    while True:
        pre = None                                  # one factor in memory at a time
        pre = _Preconditioner(partial(_weighted_jacobian, problem, x.ravel(), loss), analyses)
        tally.factorisations += 1
        tally.damping = max(tally.damping, pre.damping)
        r = problem.residuals(x.ravel())
        before = loss.cost(r) if loss is not None else float(0.5 * r @ r)
        last, x = _least_squares(problem, pre, x, opts.xtol, opts.ftol,
                                 min(STEP_NFEV if short else REFRESH_NFEV, limit - tally.nfev), loss)
        tally.iterations += last.njev
        tally.nfev += last.nfev
        short = short and last.cost < before / FAR_REDUCTION
        # A call that lowers the cost by no more than rounding is at the optimum, even when
        # the gradient's rounding noise keeps it above GTOL (its steps are all rejected).
        stalled = last.cost >= before * (1.0 - STALL_REDUCTION)
        if last.status != 0 or tally.nfev >= limit or stalled:
            return last, x


def _weighted_jacobian(problem: SlamProblem, x: np.ndarray, loss: CauchyRows | None) -> sp.csr_matrix:
    """The Jacobian at x, its rows scaled by the square root of the loss's IRLS weights (the
    Cauchy pass's normal matrix, which its preconditioner should invert)."""
    J = problem.jacobian(x)
    if loss is None:
        return J
    return sp.csr_matrix(sp.diags(np.sqrt(loss.weights(problem.residuals(x)))) @ J)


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
                   max_nfev: int, loss: CauchyRows | None = None) -> tuple[_Call, np.ndarray]:
    """One scipy.optimize.least_squares ('trf', LSMR) call in the preconditioned variables
    y, x = x_ref + M y, from y = 0, with the loss (default plain squares); returns its figures
    and the states (n, 3)."""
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
    r0 = problem.residuals(x_ref)
    g = problem.jacobian(x_ref).T @ (r0 if loss is None else loss.weights(r0) * r0)
    step = float(np.linalg.norm(pre.apply_t(g)))
    sol = least_squares(residuals, np.zeros(x_ref.size), jac=jacobian, method="trf", tr_solver="lsmr",
                        x_scale=max(step, 1e-9), xtol=xtol, ftol=ftol, gtol=GTOL, max_nfev=max(1, max_nfev),
                        loss="linear" if loss is None else loss)
    call = _Call(int(sol.status), str(sol.message), float(sol.cost), int(sol.njev or 0), int(sol.nfev))
    return call, (x_ref + pre.apply(sol.x)).reshape(-1, 3)


def solve_dead_reckoned(graph: PoseGraph, bearing_body_rad: np.ndarray, relative_heading_rad: np.ndarray,
                        model: SensorModel, **options: Any) -> tuple[SlamSolution, np.ndarray]:
    """The maximum-likelihood estimate of a dead-reckoned graph whose camera links were measured
    by registration (the module docstring derives each step):

    1. heading reference: compass (the graph's headings) and relative headings, no anchor;
       robust (`robust_heading_reference`) unless options say robust=False or there is no
       gate, and the links whose relative heading it rejects are the solve's suspects;
    2. camera measurements: azimuth = wrap(bearing + reference heading of node i) in the world
       frame (the bearing itself in the body frame), relative heading as measured;
    3. the anchor's heading prior at node 0's reference heading; start: dead-reckoned
       positions with the reference headings;
    4. `solve` (options: gate_sigma, max_rounds, robust, xtol, ftol, max_nfev).

    graph : the flown graph (states = dead reckoning, camera links with their sigma).
    bearing_body_rad, relative_heading_rad : (k,) per camera link of graph, rad.
    Returns (solution, reference headings (n,) rad)."""
    links = graph.camera_links
    gate_sigma = float(options.get("gate_sigma", GATE_SIGMA))
    suspect = None
    if options.get("robust", True) and math.isfinite(gate_sigma):
        ref, suspect = robust_heading_reference(graph, graph.states[:, 2], relative_heading_rad,
                                                gate_sigma=gate_sigma)
    else:
        ref = heading_reference(graph, graph.states[:, 2], relative_heading_rad)
    cam = camera_measurements_from_registration(bearing_body_rad, relative_heading_rad, ref[links[:, 0]],
                                                model.camera_frame)
    z = dead_reckoning_measurements(graph, cam, anchor_heading_rad=float(ref[0]))
    start = np.column_stack([graph.positions, ref])
    return solve(graph, z, model, start, suspect=suspect, **options), ref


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
