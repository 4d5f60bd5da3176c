"""Dead reckoning of a survey log into the flown pose graph (docs/model.md).

Input: the typed streams of `replay.logs.samples.SurveyLog` (world ENU, body
FLU, seconds since the log start). Output: a `crlb.PoseGraph` whose nodes are
the image stamps, joined by DVL odometry edges with covariances, a compass
measurement on every node, and no camera links (the vision stage adds them).

Method
------
* Nodes: one per image stamp (after sorting and dropping duplicated stamps).
  Images that could not be decoded (`image_ok` False) stay nodes: the camera
  fired and the vehicle flew through, so dropping them would merge two legs
  and hide a camera problem; the vision stage gives them zero features (they
  then count as featureless) and `FlownTrajectory.image_ok` says which they are.
  A navigation-only analysis gives the node times instead (`node_t`): those
  nodes have no image (`image_index` -1).
  Node 0 is at (0, 0) with its own heading; the world frame is ENU.
* Integrand: world velocity w(t) = R(yaw(t)) v_body[:2](t). Pitch and roll are
  ignored (planar model): at 5 deg of pitch the horizontal speed is 0.4 % short.
  The body velocity is linearly interpolated between valid DVL samples (and held
  before the first / after the last valid one); yaw is unwrapped and linearly
  interpolated, so the rotation is evaluated on a time grid made of the valid DVL
  stamps, the node stamps, and extra points every DVL period inside gaps (so a
  turn during lost bottom lock follows the compass). The integral is the
  trapezoid rule on that grid (second order: error <= T h^2 max|w''| / 12).
  Across a gap the body velocity is interpolated between the pings that bound
  it rather than zeroed: the speed controller keeps the body velocity nearly
  constant and the heading is still measured; zero would shorten every gap.
* Odometry covariance: the estimator above is linear in the pings, D_i =
  sum_k M_ik v_k, so with independent pings of covariance C_k its covariance is
  exact. C_k is the driver's covariance where `DvlSeries.cov` holds a usable
  (finite, positive-diagonal) xy block, else the SensorModel's: white noise
  whose average over `model.dvl_period` (tau) has std `model.sigma_v`, that is a
  per-ping covariance sigma_v^2 tau / period * I. For uniform pings and nodes on
  ping stamps this gives exactly sigma_v^2 * dt * tau * I per leg (docs/model.md)
  and, with message covariances, sum over the leg's ping intervals of
  R C R^T dt_k^2. A ping that straddles a node is shared by two legs; since
  the PoseGraph holds independent edges, the shared part is attributed
  (cov_i = sym(sum_k M_ik C_k M_k^T), M_k = sum over legs), which keeps the
  sum of leg covariances equal to the exact covariance of the whole path.
* Gaps (valid pings further apart than 1.5 periods: lost bottom lock or no
  messages): the true velocity departs from the interpolation as a random walk
  of intensity q = gap_velocity_walk^2 (a Brownian bridge between the bounding
  pings, a random walk where held before the first / after the last ping). Its
  integral adds q G^3 / 12 (bridge) or q G^3 / 3 (hold) per axis over a gap of
  length G, attributed to the legs it overlaps as above. Gaps longer than
  `max_gap_s` are reported as warnings with their times.
* Heading noise is not folded into the odometry covariance: in the paper's model
  (world-frame odometry, compass on the nodes) positions and headings decouple.
  White compass noise, sampled at the pings (independent there when the compass
  runs at least twice as fast as the DVL), adds up to (v sigma_h)^2 * Delta * dt
  of cross-track variance per leg (Delta the ping period): at 0.2 m/s, 1 deg and
  5 Hz pings of 1.2 cm/s that is under 10 % of the DVL part (4 % of the trace
  measured on a simulated mission). A compass bias is not covered by any
  white-noise model: it bends the whole track.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from crlb.geometry import rotation, wrap_angle
from crlb.graph import PoseGraph
from crlb.sensors import SensorModel

from ..errors import MissingDataError
from ..logs.samples import SurveyLog

GAP_FACTOR = 1.5            # an interval between valid pings longer than this many periods is a gap
MAX_LISTED = 10             # individual warnings listed per kind before summarising


@dataclass(frozen=True)
class FlownTrajectory:
    """The flown trajectory as a pose graph plus per-node metadata.

    graph : nodes at image stamps, odometry edges (i, i+1) with covariances (m^2),
        compass sigma per node (rad); no camera links yet.
    t : (n,) node times, s since the log start.
    image_index : (n,) index of each node's image in `SurveyLog.image_t` (stream order), -1
        for nodes without an image (navigation-only analysis).
    altitude : (n,) m above the seabed at each node, NaN where unknown.
    image_ok : (n,) bool, the node's image was decoded (False: zero features downstream).
    warnings : human-readable problems found, with times in s since the log start.
    stats : counts (see `dead_reckon`).
    """

    graph: PoseGraph
    t: np.ndarray
    image_index: np.ndarray
    altitude: np.ndarray
    warnings: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    image_ok: np.ndarray | None = None


def _clean_stamps(t: np.ndarray, secondary: np.ndarray | None = None) -> tuple[np.ndarray, int, int, int]:
    """Order of a stream by time, without non-finite or duplicated stamps.

    Returns (indices into `t`, backwards, duplicates, non-finite): `backwards` counts
    stamps earlier than their predecessor in arrival order, `duplicates` stamps equal
    to an earlier one (the first, or the first with `secondary` True, is kept).
    """
    t = np.asarray(t, dtype=float)
    finite = np.flatnonzero(np.isfinite(t))
    tf = t[finite]
    backwards = int(np.count_nonzero(np.diff(tf) < 0))
    if secondary is None:
        order = np.argsort(tf, kind="stable")
    else:
        order = np.lexsort((~np.asarray(secondary, dtype=bool)[finite], tf))
    ts = tf[order]
    keep = np.ones(len(ts), dtype=bool)
    keep[1:] = ts[1:] != ts[:-1]
    return finite[order[keep]], backwards, int(np.count_nonzero(~keep)), int(len(t) - len(finite))


def _listed(items: list[str], kind: str) -> list[str]:
    if len(items) <= MAX_LISTED:
        return items
    return items[:MAX_LISTED] + [f"... and {len(items) - MAX_LISTED} more {kind}"]


def _usable_cov(cov: np.ndarray) -> np.ndarray:
    """(k,) bool: the message's xy covariance block can be used (finite, positive
    diagonal, not all zero: ROS drivers write zeros or -1 for 'unknown')."""
    c = cov[:, :2, :2]
    d0, d1 = c[:, 0, 0], c[:, 1, 1]
    ok = np.all(np.isfinite(c.reshape(len(c), -1)), axis=1) & (d0 > 0) & (d1 > 0)
    # Positive definite (a driver might write an inconsistent off-diagonal).
    return ok & (d0 * d1 - c[:, 0, 1] * c[:, 1, 0] > 0)


def dead_reckon(log: SurveyLog, model: SensorModel, *, max_gap_s: float = 2.0,
                heading_tolerance_s: float = 1.0, gap_velocity_walk: float = 0.01,
                use_message_covariance: bool = True, use_heading_sigma: bool = True,
                node_t: np.ndarray | None = None) -> FlownTrajectory:
    """Dead-reckon `log` into the flown pose graph.

    Parameters
    ----------
    log : typed streams (ENU world, FLU body, s since log start).
    model : noise model: sigma_v (m/s), dvl_period tau (s), sigma_h (rad).
    max_gap_s : DVL gaps (no valid ping) longer than this, s, are warned about;
        nodes further than this from any valid ping are dropped (no velocity).
    heading_tolerance_s : a node before the first / after the last heading sample
        takes the nearest one if within this many seconds, else it is dropped.
    gap_velocity_walk : random-walk intensity of the true velocity during a gap,
        (m/s)/sqrt(s); sets the covariance inflation over gaps (see module doc).
    use_message_covariance : use the DVL messages' covariance where usable.
    use_heading_sigma : take each node's compass sigma from the heading series' per-sample
        sigma (the messages' yaw covariance) where it is known, else model.sigma_h.
    node_t : node times, s since the log start, instead of the image stamps (a
        navigation-only analysis: the nodes have no image).

    Returns a FlownTrajectory. `stats` keys: nodes, images, dropped_images,
    undecodable_nodes, dvl_samples, dvl_invalid, dvl_period_s, dvl_gaps,
    dvl_gaps_long, dvl_gap_time_s, dvl_message_cov_used, dvl_message_sigma_mps (median
    per-axis std of the message covariances used, NaN if none), heading_samples,
    heading_sigma_nodes (nodes whose compass sigma came from the heading series),
    heading_gaps_long, backwards_time, duplicate_stamps (totals) and per stream
    backwards_time_{dvl,heading,images}, duplicate_stamps_{dvl,heading,images}.

    Raises MissingDataError (exit 4) without valid DVL velocity, heading, or
    with fewer than two nodes.
    """
    if max_gap_s <= 0 or heading_tolerance_s < 0 or gap_velocity_walk < 0:
        raise ValueError("max_gap_s must be > 0, heading_tolerance_s and gap_velocity_walk >= 0")
    names = _StreamNames.of(log, with_images=node_t is None)
    streams = _clean_streams(log, names, node_t)
    heading = _heading_samples(log, streams, names)
    pings = _valid_pings(log, model, streams, names, use_message_covariance)
    nodes = _select_nodes(log, streams, heading, pings, names, heading_tolerance_s, max_gap_s)
    stats = {**streams.stats, "heading_samples": int(len(heading.t)), **pings.stats, **nodes.stats}
    grid = _integration_grid(pings, heading, nodes.t)
    positions = _integrate(grid, pings, nodes.t)
    cov = _odometry_covariance(grid, pings, nodes.t)
    cov += _gap_inflation(grid, pings, nodes.t, gap_velocity_walk)[:, None, None] * np.eye(2)
    cov = _nearest_positive_definite(cov)
    gap_stats, gap_warnings = _gap_report(pings, heading, nodes.t, names, max_gap_s)
    stats.update(gap_stats)
    warnings = streams.warnings + nodes.warnings + gap_warnings
    if stats["undecodable_nodes"]:
        warnings.append(f"{names.images}: {stats['undecodable_nodes']} node image(s) could not be decoded; "
                        "kept as nodes without features")
    compass, stats["heading_sigma_nodes"] = _compass_sigma(log, model, heading, nodes.t, use_heading_sigma)
    n = len(nodes.t)
    states = np.column_stack([positions, wrap_angle(np.interp(nodes.t, heading.t, heading.yaw))])
    edges = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    graph = PoseGraph(states, edges, cov, compass)
    altitude = _node_altitude(log, streams.dvl, nodes.t, max_gap_s)
    image_index = nodes.image.astype(np.int64) if names.with_images else np.full(n, -1, np.int64)
    return FlownTrajectory(graph=graph, t=nodes.t, image_index=image_index, altitude=altitude,
                           warnings=warnings, stats=stats, image_ok=nodes.image_ok)


@dataclass(frozen=True)
class _StreamNames:
    """How warnings and errors name the three streams."""

    dvl: str
    heading: str
    images: str
    with_images: bool

    @staticmethod
    def of(log: SurveyLog, with_images: bool) -> _StreamNames:
        r = log.roles
        images = (f"image topic {r.images!r}" if r.images else "the image stream") if with_images \
            else "the navigation nodes"
        return _StreamNames(f"DVL topic {r.dvl!r}" if r.dvl else "the DVL stream",
                            f"heading topic {r.heading!r}" if r.heading else "the heading stream",
                            images, with_images)


@dataclass(frozen=True)
class _Streams:
    """Each stream's samples in time order without duplicated or non-finite stamps
    (indices into the log's arrays), with the warnings and counts of what was fixed."""

    dvl: np.ndarray
    heading: np.ndarray
    images: np.ndarray
    image_t: np.ndarray          # the node candidates' times: image stamps or the given node times
    dvl_valid: np.ndarray        # (len(log.dvl.t),) bottom lock and a finite horizontal velocity
    warnings: list[str]
    stats: dict


def _clean_streams(log: SurveyLog, names: _StreamNames, node_t: np.ndarray | None) -> _Streams:
    vel = np.asarray(log.dvl.velocity, dtype=float).reshape(len(log.dvl.t), 3)
    dvl_valid = np.asarray(log.dvl.valid, dtype=bool) & np.all(np.isfinite(vel[:, :2]), axis=1)
    h_yaw = np.asarray(log.heading.yaw, dtype=float)
    image_t = np.asarray(log.image_t if node_t is None else node_t, dtype=float)
    cleaned = (_clean_stamps(np.asarray(log.dvl.t, dtype=float), secondary=dvl_valid),
               _clean_stamps(np.asarray(log.heading.t, dtype=float), secondary=np.isfinite(h_yaw)),
               _clean_stamps(image_t))
    warnings: list[str] = []
    for name, (_, back, dup, nan) in zip((names.dvl, names.heading, names.images), cleaned):
        if back:
            warnings.append(f"{name}: time went backwards {back} time(s); samples sorted by stamp")
        if dup:
            warnings.append(f"{name}: {dup} duplicated stamp(s) dropped (first kept)")
        if nan:
            warnings.append(f"{name}: {nan} sample(s) with a non-finite stamp dropped")
    stats: dict = {}
    for key, col in (("backwards_time", 1), ("duplicate_stamps", 2)):
        stats[key] = int(sum(c[col] for c in cleaned))
        for stream, c in zip(("dvl", "heading", "images"), cleaned):
            stats[f"{key}_{stream}"] = int(c[col])
    return _Streams(cleaned[0][0], cleaned[1][0], cleaned[2][0], image_t, dvl_valid, warnings, stats)


@dataclass(frozen=True)
class _Heading:
    """Finite heading samples by time: t (s), yaw unwrapped (rad, so interpolation goes the
    short way round), index into the log's heading arrays."""

    t: np.ndarray
    yaw: np.ndarray
    index: np.ndarray


def _heading_samples(log: SurveyLog, streams: _Streams, names: _StreamNames) -> _Heading:
    yaw_in = np.asarray(log.heading.yaw, dtype=float)
    idx = streams.heading[np.isfinite(yaw_in[streams.heading])]
    if len(idx) == 0:
        raise MissingDataError(f"{log.path}: {names.heading} has no usable heading sample; "
                               "name another with --heading")
    return _Heading(np.asarray(log.heading.t, dtype=float)[idx], np.unwrap(yaw_in[idx]), idx)


@dataclass(frozen=True)
class _Pings:
    """Valid DVL pings by time: s (K,) stamps, s; v_body (K, 2) m/s; C (K, 2, 2) per-ping
    velocity covariance, (m/s)^2; period: median ping period of all pings, s."""

    s: np.ndarray
    v_body: np.ndarray
    C: np.ndarray
    period: float
    stats: dict


def _valid_pings(log: SurveyLog, model: SensorModel, streams: _Streams, names: _StreamNames,
                 use_message_covariance: bool) -> _Pings:
    dvl = log.dvl
    dvl_t = np.asarray(dvl.t, dtype=float)
    valid = streams.dvl_valid[streams.dvl]
    stats: dict = {"dvl_samples": int(len(dvl_t)), "dvl_invalid": int(np.count_nonzero(~streams.dvl_valid))}
    if not valid.any():
        raise MissingDataError(f"{log.path}: {names.dvl} has no valid velocity ({len(dvl_t)} message(s), "
                               "none with bottom lock and finite values); name another with --dvl")
    # The period from all stamps: invalid pings still mark the ping rate.
    steps = np.diff(dvl_t[streams.dvl])
    period = float(np.median(steps)) if len(steps) else float(model.dvl_period)
    stats["dvl_period_s"] = period
    k_idx = streams.dvl[valid]
    vel = np.asarray(dvl.velocity, dtype=float).reshape(len(dvl_t), 3)
    if dvl.cov is not None and use_message_covariance:
        cov_all = np.asarray(dvl.cov, dtype=float).reshape(len(dvl_t), 3, 3)[k_idx]
        msg_ok = _usable_cov(cov_all)
    else:
        cov_all = np.zeros((len(k_idx), 3, 3))
        msg_ok = np.zeros(len(k_idx), dtype=bool)
    stats["dvl_message_cov_used"] = int(np.count_nonzero(msg_ok))
    stats["dvl_message_sigma_mps"] = (float(np.median(np.sqrt(0.5 * (cov_all[msg_ok, 0, 0] + cov_all[msg_ok, 1, 1]))))
                                      if msg_ok.any() else float("nan"))
    C = np.empty((len(k_idx), 2, 2))
    C[:] = np.eye(2) * (model.sigma_v ** 2 * model.dvl_period / period)
    C[msg_ok] = cov_all[msg_ok, :2, :2]
    return _Pings(dvl_t[k_idx], vel[k_idx, :2], 0.5 * (C + np.swapaxes(C, 1, 2)), period, stats)


@dataclass(frozen=True)
class _Nodes:
    """The nodes: t (n,) s; image (n,) index of each node's candidate (image) in the log;
    image_ok (n,) the image was decoded."""

    t: np.ndarray
    image: np.ndarray
    image_ok: np.ndarray
    warnings: list[str]
    stats: dict


def _select_nodes(log: SurveyLog, streams: _Streams, heading: _Heading, pings: _Pings, names: _StreamNames,
                  heading_tolerance_s: float, max_gap_s: float) -> _Nodes:
    """The node candidates covered by heading and valid DVL; MissingDataError under two."""
    h_t, s = heading.t, pings.s
    cand = streams.images
    ct = streams.image_t[cand]
    n_images = len(streams.image_t)
    warnings: list[str] = []
    no_heading = (ct < h_t[0] - heading_tolerance_s) | (ct > h_t[-1] + heading_tolerance_s)
    if no_heading.any():
        warnings.append(f"{names.images}: {int(no_heading.sum())} image(s) outside the heading coverage "
                        f"[{h_t[0]:.3f}, {h_t[-1]:.3f}] s (+-{heading_tolerance_s:g} s) dropped")
    no_dvl = (ct < s[0] - max_gap_s) | (ct > s[-1] + max_gap_s)
    if (no_dvl & ~no_heading).any():
        warnings.append(f"{names.images}: {int((no_dvl & ~no_heading).sum())} image(s) more than {max_gap_s:g} s "
                        f"outside the valid DVL coverage [{s[0]:.3f}, {s[-1]:.3f}] s dropped")
    node_img = cand[~no_heading & ~no_dvl]
    tn = streams.image_t[node_img]
    n = len(tn)
    if n < 2:
        what = (f"{n_images} message(s) on {names.images}" if names.with_images
                else f"{n_images} node time(s) given")
        raise MissingDataError(
            f"{log.path}: only {n} node(s) with heading and DVL coverage ({what}, "
            f"DVL valid {s[0]:.1f}-{s[-1]:.1f} s, heading {h_t[0]:.1f}-{h_t[-1]:.1f} s); "
            + ("need at least 2 images during the survey" if names.with_images else "use a shorter node period"))
    stats = {"images": int(n_images), "nodes": int(n), "dropped_images": int(n_images - n)}
    if names.with_images:
        ok_in = np.asarray(log.image_ok, dtype=bool)
        node_ok = ok_in[node_img] if len(ok_in) == n_images else np.ones(n, dtype=bool)
        stats["undecodable_nodes"] = int(np.count_nonzero(~node_ok))
    else:
        node_ok = np.zeros(n, dtype=bool)
        stats.update(undecodable_nodes=0, images=0, dropped_images=0)
    return _Nodes(tn, node_img, node_ok, warnings, stats)


@dataclass(frozen=True)
class _Grid:
    """The integration grid g (G,) s and each point's linear interpolation on the valid pings:
    between pings kl_c and kr with weight lam on kr (held before the first / after the last:
    kl = -1 or K - 1, lam = 0); Rg (G, 2, 2) the body-to-world rotation at each point."""

    g: np.ndarray
    kl: np.ndarray
    kl_c: np.ndarray
    kr: np.ndarray
    lam: np.ndarray
    Rg: np.ndarray


def _integration_grid(pings: _Pings, heading: _Heading, tn: np.ndarray) -> _Grid:
    s, period = pings.s, pings.period
    T0, T1 = tn[0], tn[-1]
    G = np.diff(s)
    is_gap = GAP_FACTOR * period < G
    # Extra rotation points inside gaps (and before / after the valid pings), every DVL period,
    # but never more in all than a few per message: the grid is sized by the log's content,
    # not by its stamps (a stamp decades away must not allocate decades of points).
    spacing = float(np.clip(period, 1e-2, 1.0))
    span = float(G[is_gap].sum() + max(s[0] - T0, 0.0) + max(T1 - s[-1], 0.0))
    budget = 4 * (len(s) + len(heading.t) + len(tn)) + 10_000
    spacing = max(spacing, span / budget)
    extra = [s, tn]
    if is_gap.any():
        cnt = np.ceil(G[is_gap] / spacing).astype(np.int64) - 1
        start = np.repeat(s[:-1][is_gap], cnt)
        offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + 1
        extra.append(start + offs * spacing)
    if s[0] > T0:
        extra.append(s[0] - spacing * np.arange(1, int(np.ceil((s[0] - T0) / spacing))))
    if s[-1] < T1:
        extra.append(s[-1] + spacing * np.arange(1, int(np.ceil((T1 - s[-1]) / spacing))))
    g = np.unique(np.concatenate(extra))
    g = g[(g >= T0) & (g <= T1)]
    K = len(s)
    kl = np.searchsorted(s, g, side="right") - 1
    before, after = kl < 0, kl >= K - 1
    kl_c = np.clip(kl, 0, K - 1)
    kr = np.where(before | after, kl_c, kl_c + 1)
    lam = np.where(before | after, 0.0, (g - s[kl_c]) / np.where(kr > kl_c, s[kr] - s[kl_c], 1.0))
    return _Grid(g, kl, kl_c, kr, lam, rotation(np.interp(g, heading.t, heading.yaw)))


def _integrate(grid: _Grid, pings: _Pings, tn: np.ndarray) -> np.ndarray:
    """(n, 2) node positions, m ENU, node 0 at the origin: the trapezoid rule on the grid."""
    u = (1.0 - grid.lam)[:, None] * pings.v_body[grid.kl_c] + grid.lam[:, None] * pings.v_body[grid.kr]
    w = np.einsum("gab,gb->ga", grid.Rg, u)
    h = np.diff(grid.g)
    P = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * h[:, None] * (w[:-1] + w[1:]), axis=0)])
    node_g = np.searchsorted(grid.g, tn)
    return P[node_g] - P[node_g[0]]


def _odometry_covariance(grid: _Grid, pings: _Pings, tn: np.ndarray) -> np.ndarray:
    """(n-1, 2, 2) leg covariances, m^2: exact linear propagation of the ping noise, the
    pings shared by two legs attributed (module docstring)."""
    m = len(tn) - 1
    h = np.diff(grid.g)
    leg = np.searchsorted(tn, grid.g[:-1], side="right") - 1          # leg of each grid interval
    # Entries (ping k, leg, coefficient * R_g): 2 grid ends x 2 interpolation pings per interval.
    ends = np.concatenate([np.arange(len(h)), np.arange(1, len(h) + 1)])
    e_leg = np.concatenate([leg, leg])
    e_w = np.concatenate([0.5 * h, 0.5 * h])
    ping = np.concatenate([grid.kl_c[ends], grid.kr[ends]])
    coef = np.concatenate([e_w * (1.0 - grid.lam[ends]), e_w * grid.lam[ends]])
    e_leg = np.concatenate([e_leg, e_leg])
    Rm = grid.Rg[np.concatenate([ends, ends])]
    nz = coef != 0
    ping, e_leg, coef, Rm = ping[nz], e_leg[nz], coef[nz], Rm[nz]
    key, inv = np.unique(ping.astype(np.int64) * m + e_leg, return_inverse=True)
    M = np.zeros((len(key), 2, 2))
    np.add.at(M, inv, coef[:, None, None] * Rm)
    k_of, l_of = key // m, key % m
    Mtot = np.zeros((len(pings.s), 2, 2))
    np.add.at(Mtot, k_of, M)
    part = np.einsum("uab,ubc,udc->uad", M, pings.C[k_of], Mtot[k_of])
    cov = np.zeros((m, 2, 2))
    np.add.at(cov, l_of, 0.5 * (part + np.swapaxes(part, 1, 2)))
    return cov


def _gap_inflation(grid: _Grid, pings: _Pings, tn: np.ndarray, gap_velocity_walk: float) -> np.ndarray:
    """(n-1,) variance per axis, m^2, added to each leg by the DVL gaps it overlaps: the
    integrated random walk of the true velocity (module docstring), per grid interval
    (each lies within one ping interval and one leg)."""
    s, period = pings.s, pings.period
    K, m = len(s), len(tn) - 1
    T0, T1 = tn[0], tn[-1]
    q = gap_velocity_walk ** 2
    a, b = grid.g[:-1], grid.g[1:]
    kla = grid.kl[:-1]
    infl = np.zeros(len(a))
    inner = (kla >= 0) & (kla < K - 1)
    if inner.any():
        ki = kla[inner]
        Gi = s[ki + 1] - s[ki]
        xa, xb = a[inner] - s[ki], b[inner] - s[ki]
        # Brownian bridge over the gap, attributed: integral of q x (G - x) / 2
        bridge = 0.5 * q * (Gi * (xb * xb - xa * xa) / 2 - (xb ** 3 - xa ** 3) / 3)
        infl[inner] = np.where(Gi > GAP_FACTOR * period, bridge, 0.0)
    for mask, origin, length, sign in ((kla < 0, s[0], s[0] - T0, -1.0), (kla >= K - 1, s[-1], T1 - s[-1], 1.0)):
        if mask.any() and length > GAP_FACTOR * period:
            xa, xb = sign * (a[mask] - origin), sign * (b[mask] - origin)
            # random walk from the held ping, attributed: integral of q (length x - x^2 / 2)
            infl[mask] = np.abs(q * (length * (xb * xb - xa * xa) / 2 - (xb ** 3 - xa ** 3) / 6))
    leg = np.searchsorted(tn, a, side="right") - 1
    return np.bincount(leg, weights=infl, minlength=m)


def _nearest_positive_definite(cov: np.ndarray) -> np.ndarray:
    """Leg covariances with eigenvalues floored (the attribution of shared pings is
    symmetric, not always positive semi-definite)."""
    ev, evec = np.linalg.eigh(cov)
    ev = np.maximum(ev, np.maximum(ev.max(axis=1, keepdims=True) * 1e-9, 1e-18))
    return np.einsum("lab,lb,lcb->lac", evec, ev, evec)


def _gap_report(pings: _Pings, heading: _Heading, tn: np.ndarray, names: _StreamNames,
                max_gap_s: float) -> tuple[dict, list[str]]:
    """Counts and warnings of the DVL and heading gaps within the nodes' time span."""
    s, period = pings.s, pings.period
    T0, T1 = tn[0], tn[-1]
    G = np.diff(s)
    gaps = (GAP_FACTOR * period < G) & (s[1:] > T0) & (s[:-1] < T1)
    gap_time = float(np.sum(np.minimum(s[1:], T1)[gaps] - np.maximum(s[:-1], T0)[gaps]))
    gap_list = [(s[k], s[k + 1]) for k in np.flatnonzero(gaps & (max_gap_s < G))]
    if s[0] - GAP_FACTOR * period > T0:
        gap_time += s[0] - T0
        if s[0] - T0 > max_gap_s:
            gap_list.insert(0, (T0, s[0]))
    if s[-1] + GAP_FACTOR * period < T1:
        gap_time += T1 - s[-1]
        if T1 - s[-1] > max_gap_s:
            gap_list.append((s[-1], T1))
    h_t = heading.t
    hg = np.diff(h_t)
    h_long = np.flatnonzero((hg > max_gap_s) & (h_t[1:] > T0) & (h_t[:-1] < T1))
    stats = {"dvl_gaps": int(np.count_nonzero(gaps)), "dvl_gaps_long": len(gap_list), "dvl_gap_time_s": gap_time,
             "heading_gaps_long": int(len(h_long))}
    warnings = _listed([f"{names.dvl}: no valid velocity for {t1 - t0:.2f} s (t = {t0:.3f} to {t1:.3f} s): "
                        "velocity interpolated/held, odometry covariance inflated"
                        for t0, t1 in gap_list], "DVL gaps")
    warnings += _listed([f"{names.heading}: no heading for {h_t[k + 1] - h_t[k]:.2f} s (t = {h_t[k]:.3f} to "
                         f"{h_t[k + 1]:.3f} s): interpolated" for k in h_long], "heading gaps")
    return stats, warnings


def _compass_sigma(log: SurveyLog, model: SensorModel, heading: _Heading, tn: np.ndarray,
                   use_heading_sigma: bool) -> tuple[np.ndarray, int]:
    """(n,) compass sigma per node, rad: the nearest heading sample's own sigma (the message's
    yaw covariance) where known and use_heading_sigma, else model.sigma_h; and how many
    nodes took their own."""
    compass = np.full(len(tn), model.sigma_h)
    h_sigma = log.heading.sigma if use_heading_sigma else None
    if h_sigma is None or len(h_sigma) != len(log.heading.t):
        return compass, 0
    hs = np.asarray(h_sigma, dtype=float)[heading.index]
    near = _nearest(heading.t, tn)
    ok = np.isfinite(hs[near]) & (hs[near] > 0)
    compass[ok] = hs[near][ok]
    return compass, int(np.count_nonzero(ok))


def _nearest(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Index of the sample of sorted `t` nearest to each `x`."""
    j = np.clip(np.searchsorted(t, x), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(x), dtype=np.int64)
    if len(t) > 1:
        j = np.where(np.abs(x - t[j - 1]) <= np.abs(t[j] - x), j - 1, j)
    return j


def _node_altitude(log: SurveyLog, d_idx: np.ndarray, tn: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Altitude (m) at node times: the altitude topic if it has data, else the DVL's.
    Linear interpolation; NaN where the nearest sample is more than max_gap_s away."""
    t: np.ndarray | None = None
    alt: np.ndarray | None = None
    if log.altitude is not None and len(log.altitude.t):
        at, aa = np.asarray(log.altitude.t, dtype=float), np.asarray(log.altitude.altitude, dtype=float)
        ok = np.isfinite(at) & np.isfinite(aa) & (aa > 0)
        if ok.any():
            t, alt = at[ok], aa[ok]
    if t is None:
        da = np.asarray(log.dvl.altitude, dtype=float)
        if len(da) == len(log.dvl.t):
            at, aa = np.asarray(log.dvl.t, dtype=float)[d_idx], da[d_idx]
            ok = np.isfinite(aa) & (aa > 0)
            if ok.any():
                t, alt = at[ok], aa[ok]
    if t is None or alt is None:
        return np.full(len(tn), np.nan)
    order = np.argsort(t, kind="stable")
    t, alt = t[order], alt[order]
    out = np.interp(tn, t, alt)
    far = np.abs(t[_nearest(t, tn)] - tn) > max_gap_s
    out[far] = np.nan
    return out
