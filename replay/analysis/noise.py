"""The noise stage of `survey-replay LOG`: the measurement noise the bounds and the estimate use,
measured from the mission (`--noise calibrated`, the default) or the paper's (`--noise paper`).

Calibrated: every measured link's prior is its registration's own bearing and relative-heading
sigma (`MeasuredLinks.own_sigma`; the paper's law where a registration has none), then the
variance factors of the odometry (DVL velocity), compass, bearing and relative-heading groups
are estimated at the SLAM solution and iterated to convergence (`crlb.calibration.calibrate`,
each iteration a SLAM solve with the new weights, from the last solution). The flown bound,
the re-plan and the design sweep then use the calibrated noise; the paper-law bound is kept
beside the flown one. The camera law sigma0 gamma^K is fitted to the calibrated sigmas of the
registered links (for the predicted links of re-plans and designs, which have no registration).

The paper's law is used instead, with a warning that says why, when the camera groups cannot
be estimated (too few links, or a redundancy too small) or the solve fails.

Units: rad, m, m/s; the model's fields as crlb.sensors.SensorModel.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from crlb.calibration import Calibration, CameraLaw, calibrate, fit_camera_law
from crlb.graph import PoseGraph, separated
from crlb.sensors import SensorModel
from crlb.slam import camera_measurements_from_registration, dead_reckoning_measurements, heading_reference

from ..navigation import FlownTrajectory
from ..vision import MeasuredLinks
from .config import AnalysisConfig
from .model_sources import calibrated_sources
from .results import Camera, NoiseCalibration

#: Fewest measured links the camera noise is calibrated from.
MIN_CALIBRATION_LINKS = 30


def calibrate_noise(trajectory: FlownTrajectory, links: MeasuredLinks, cam: Camera,
                    config: AnalysisConfig) -> NoiseCalibration:
    """The noise of the analysis (module docstring): `config.noise` "paper" keeps the camera's
    model and the paper's law for every link; "calibrated" measures it, or falls back to the
    paper's law with a warning."""
    law = np.repeat(np.asarray(links.sigma, dtype=float).reshape(-1, 1), 2, axis=1)
    paper = NoiseCalibration(config.noise, "paper", None, cam, cam.model, law, np.zeros(links.n_links, bool),
                             odometry_rate=odometry_variance_rate(trajectory))
    if config.noise == "paper":
        return paper
    if config.navigation_only:
        return replace(paper, status="fallback", reason="no images were measured (navigation-only analysis): the "
                       "camera noise cannot be calibrated, the model's noise is used")
    ok = separated(trajectory.graph.positions, links.links)
    if int(ok.sum()) < MIN_CALIBRATION_LINKS:
        return _fallback(paper, f"only {int(ok.sum())} measured links (at least {MIN_CALIBRATION_LINKS} are needed "
                                "to calibrate the camera noise)")
    prior_sigma, registered = links.own_sigma(cam.model)
    base = trajectory.graph
    prior = PoseGraph(base.states, base.odometry_edges, base.odometry_cov, base.compass_sigma,
                      links.links[ok], prior_sigma[ok])
    bearing, rel = links.bearing_body[ok], links.rel_heading[ok]
    last: dict[str, np.ndarray] = {}

    def measurements(graph: PoseGraph):
        ref = last["ref"] = heading_reference(graph, graph.states[:, 2], rel)
        cam_rad = camera_measurements_from_registration(bearing, rel, ref[graph.camera_links[:, 0]],
                                                        cam.model.camera_frame)
        return dead_reckoning_measurements(graph, cam_rad, anchor_heading_rad=float(ref[0]))

    start = np.column_stack([base.positions, heading_reference(prior, base.states[:, 2], rel)])
    try:
        cal = calibrate(prior, measurements, cam.model, start)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        # (ValueError includes crlb.marginals' SingularInformationError: a graph the leverages cannot invert)
        return _fallback(paper, f"the calibration's SLAM solve failed ({' '.join(str(exc).split())})")
    missing = [g for g in ("bearing", "heading") if g not in cal.estimated]
    if missing:
        return _fallback(paper, "; ".join(f"the camera {g} group cannot be calibrated: {cal.skipped[g]}"
                                          for g in missing))
    return _calibrated(trajectory, links, cam, cal, prior_sigma, registered, last["ref"])


def _fallback(paper: NoiseCalibration, reason: str) -> NoiseCalibration:
    return replace(paper, status="fallback", reason=reason,
                   warnings=(f"noise: the paper's law is used, not the mission's calibrated noise: {reason}",))


def _calibrated(trajectory: FlownTrajectory, links: MeasuredLinks, cam: Camera, cal: Calibration,
                prior_sigma: np.ndarray, registered: np.ndarray, ref: np.ndarray) -> NoiseCalibration:
    """The calibrated noise: per-link sigmas, the calibrated model and camera, warnings; ref the
    heading reference of the last solve."""
    scale = np.array([cal.sigma_scale("bearing"), cal.sigma_scale("heading")])
    link_sigma = prior_sigma * scale
    law = fit_camera_law(links.gamma[registered], link_sigma[registered])
    rate = odometry_variance_rate(trajectory)
    model = calibrated_model(cam.model, cal, law, rate)
    sources = calibrated_sources(dict(cam.model_sources), cam.model, model, cal, law, int(registered.sum()),
                                 links.n_links)
    camera = replace(cam, model=model, model_sources=sources)
    warnings = []
    if not cal.converged:
        warnings.append(f"noise: the calibration did not converge in {cal.iterations} iterations (factors "
                        + ", ".join(f"{g} {cal.factors[g]:.3g}" for g in cal.estimated)
                        + "); the last factors are used")
    for g, why in cal.skipped.items():
        warnings.append(f"noise: the {g} group keeps its prior noise: {why}")
    return NoiseCalibration("calibrated", "calibrated", None, camera, cam.model, link_sigma, registered, cal,
                            law, ref, rate, tuple(warnings))


def odometry_variance_rate(trajectory: FlownTrajectory) -> float:
    """Median over the flown legs of the odometry variance per second per axis (m^2/s), the
    sigma_v^2 tau of the model that gives each leg its covariance; NaN without legs."""
    g = trajectory.graph
    e = g.odometry_edges
    if not len(e):
        return math.nan
    dt = np.asarray(trajectory.t, dtype=float)[e[:, 1]] - np.asarray(trajectory.t, dtype=float)[e[:, 0]]
    var = 0.5 * np.trace(g.odometry_cov, axis1=1, axis2=2)
    ok = (dt > 0) & np.isfinite(var)
    return float(np.median(var[ok] / dt[ok])) if ok.any() else math.nan


def calibrated_model(model: SensorModel, cal: Calibration, law: CameraLaw | None, rate: float) -> SensorModel:
    """The sensor model with the calibrated noise, for the predicted links, re-plans and designs:
    sigma_v^2 tau = f_odometry x the flown odometry variance rate (`odometry_variance_rate`), so
    that a planned leg gets the calibrated variance of a flown one; sigma_h = sqrt(f_compass) x
    the model's (the median of the nodes' compass sigma); the camera law fitted to the links, or,
    without a fit, the paper's law times the geometric mean of the two camera groups' sigma
    factors (exponent kept)."""
    sigma_v = (math.sqrt(cal.factors["odometry"] * rate / model.dvl_period) if math.isfinite(rate) and rate > 0
               else model.sigma_v * cal.sigma_scale("odometry"))
    if law is not None and math.isfinite(law.sigma0) and law.sigma0 > 0 and math.isfinite(law.exponent):
        sigma0, exponent = law.sigma0, law.exponent
    else:
        sigma0 = model.sigma_c0 * math.sqrt(cal.sigma_scale("bearing") * cal.sigma_scale("heading"))
        exponent = model.gamma_exponent
    return model.with_(sigma_v=sigma_v, sigma_h=model.sigma_h * cal.sigma_scale("compass"), sigma_c0=sigma0,
                       gamma_exponent=exponent)
