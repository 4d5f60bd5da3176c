"""Where each value of the camera and sensor model comes from: the configuration (the command
line), the log (CameraInfo, /tf_static, message covariances, altitude), or the default. Each
function returns the value and a text naming its source, for the report; problems with what
the log says come back as warnings (the default is then used).

Units: degrees where the name says `_deg`, else SI (m, m/s, rad).
"""
from __future__ import annotations

import math

import numpy as np

from crlb.calibration import Calibration, CameraLaw
from crlb.sensors import DEG, SensorModel

from ..logs.camera_meta import MAX_TILT_DEG, Intrinsics, camera_info_for, mount_from_transforms
from ..logs.samples import SurveyLog
from ..navigation import FlownTrajectory
from .config import DEFAULT_FOV_DEG, ModelConfig

#: Scene depth when neither the command line nor the log gives one, metres.
DEFAULT_SCENE_DEPTH_M = 1.5
#: An image whose aspect ratio differs from its CameraInfo's by more than this is warned about.
ASPECT_TOLERANCE = 0.01


def camera_info(survey: SurveyLog, image_topic: str | None) -> tuple[Intrinsics | None, str]:
    """The CameraInfo of the image topic (same namespace, else same frame_id), and how it was
    matched or why there is none."""
    if image_topic is None:
        return None, "no image topic"
    return camera_info_for(image_topic, survey.image_frame_id, survey.camera_infos)


def field_of_view(configured_deg: float | None, survey: SurveyLog,
                  info: Intrinsics | None, how: str) -> tuple[float, str, list[str]]:
    """(FOV across the image width in degrees, source, warnings): the configuration, else the
    matched CameraInfo (replay.logs.camera_meta), else DEFAULT_FOV_DEG."""
    if configured_deg is not None:
        return float(configured_deg), "option --fov", []
    default = (float(DEFAULT_FOV_DEG), f"default {DEFAULT_FOV_DEG:g} deg ({how})")
    if info is None:
        return (*default, [])
    problem = info.problem()
    fov = math.degrees(info.fov_rad()) if problem is None else math.nan
    if problem is None and not 0 < fov < 180:
        problem = f"its K gives a field of view of {fov:.3g} deg"
    if problem is not None:
        return (default[0], f"default {DEFAULT_FOV_DEG:g} deg (CameraInfo {info.topic} unusable)",
                [f"{info.topic}: CameraInfo {problem}; FOV {DEFAULT_FOV_DEG:g} deg assumed, set it with --fov"])
    warnings = []
    if survey.image_shape is not None:
        h, w = survey.image_shape
        a_img, a_info = w / h, info.image_width / info.height
        if abs(a_img / a_info - 1) > ASPECT_TOLERANCE:
            warnings.append(f"{info.topic}: CameraInfo is {info.image_width}x{info.height} px but the images are "
                            f"{w * survey.image_reduce}x{h * survey.image_reduce}: a different aspect ratio "
                            f"(cropped?); FOV {fov:.4g} deg from the CameraInfo, set it with --fov if wrong")
    fx = info.k[0]
    source = (f"CameraInfo {info.topic} ({how}): 2 atan(W / 2 f_x) with W = {info.image_width} px, "
              f"f_x = {fx:.6g} px; {info.distortion_note()}")
    return fov, source, warnings


def mount_yaw(configured_deg: float | None, survey: SurveyLog,
              info: Intrinsics | None) -> tuple[float, str, list[str]]:
    """(mount yaw in degrees, wrapped to (-180, 180], source, warnings): the configuration, else
    the static transform from the body frame to the images' frame_id (or the CameraInfo's),
    else 0 (image +u = body forward)."""
    if configured_deg is not None:
        return _wrap_deg(configured_deg), "option --camera-yaw", []
    frame = survey.image_frame_id or (info.frame_id if info is not None else "")
    default = "default 0 deg (image +u = body forward; docs/camera.md)"
    if not survey.static_transforms:
        return 0.0, f"{default}: the log has no /tf_static", []
    if not frame:
        return 0.0, f"{default}: the images have no frame_id", []
    mount, why = mount_from_transforms(survey.static_transforms, frame)
    if mount is None:
        return 0.0, f"{default}: {why}", []
    if mount.tilt_deg > MAX_TILT_DEG:
        return 0.0, f"{default}: /tf_static {frame!r} is not a downward optical frame", [
            f"/tf_static: the optical axis (z) of {frame!r} is {mount.tilt_deg:.0f} deg from straight down in "
            f"{mount.body_frame!r} (an optical frame has z out of the lens, REP 103): camera mount yaw 0 "
            "assumed; set it with --camera-yaw"]
    yaw = round(_wrap_deg(math.degrees(mount.yaw_rad)), 9)      # 90, not 89.99999999999999
    source = (f"/tf_static {' -> '.join(mount.chain)}: image +u at {yaw:.4g} deg from body forward "
              f"(optical axis {mount.tilt_deg:.2g} deg from straight down)")
    return yaw, source, []


def _wrap_deg(a: float) -> float:
    w = math.remainder(float(a), 360.0)
    return 180.0 if w == -180.0 else w


def scene_depth(configured_m: float | None, node_altitude: np.ndarray) -> tuple[float, str]:
    """(scene depth m, source): the configuration, else the median altitude of the nodes, else
    DEFAULT_SCENE_DEPTH_M."""
    if configured_m is not None:
        return float(configured_m), "option --scene-depth"
    a = np.asarray(node_altitude, dtype=float)
    a = a[np.isfinite(a) & (a > 0)]
    if len(a):
        return float(np.median(a)), f"median altitude at {len(a)} node(s) (DVL / altitude topic)"
    return DEFAULT_SCENE_DEPTH_M, f"default {DEFAULT_SCENE_DEPTH_M} m (no altitude in the log)"


def noise_sources(config: ModelConfig, trajectory: FlownTrajectory, survey: SurveyLog,
                  model: SensorModel) -> dict[str, str]:
    """Where sigma_v, sigma_h, sigma_c0 and gamma_exponent of the analysis came from."""
    st = trajectory.stats
    dvl, hdg = survey.roles.dvl, survey.roles.heading
    out = {}
    if config.sigma_v_mps is not None:
        out["sigma_v"] = "option --sigma-v (message covariances not used)"
    else:
        used, valid = st.get("dvl_message_cov_used", 0), st.get("dvl_samples", 0) - st.get("dvl_invalid", 0)
        if used:
            out["sigma_v"] = (f"velocity covariance of {dvl} on {used} of {valid} valid pings (median "
                              f"{st['dvl_message_sigma_mps'] * 100:.3g} cm/s per axis)"
                              + (f"; the model's {model.sigma_v:g} m/s on the others" if used < valid else ""))
        else:
            out["sigma_v"] = f"default {model.sigma_v:g} m/s (the messages of {dvl} carry no velocity covariance)"
    n = trajectory.graph.n_nodes
    if config.sigma_h_deg is not None:
        out["sigma_h"] = "option --sigma-h (message covariances not used)"
    else:
        used = st.get("heading_sigma_nodes", 0)
        if used:
            sig = np.degrees(trajectory.graph.compass_sigma)
            spread = f", {sig.min():.3g}..{sig.max():.3g}" if sig.max() > 1.001 * sig.min() else ""
            out["sigma_h"] = f"yaw covariance of {hdg} at {used} of {n} nodes (median {np.median(sig):.3g} deg{spread})"
        else:
            out["sigma_h"] = (f"default {model.sigma_h / DEG:g} deg (the messages of {hdg} carry no yaw "
                              "covariance)")
    out["sigma_c0"] = ("option --camera-sigma0" if config.camera_sigma0_deg is not None
                       else f"default {model.sigma_c0 / DEG:g} deg (the paper's)")
    out["gamma_exponent"] = ("option --gamma-exponent" if config.gamma_exponent is not None
                             else f"default {model.gamma_exponent:g} (the paper's)")
    return out


def model_from_config(config: ModelConfig, fov_deg: float | None = None) -> SensorModel:
    """The sensor model with the configured values, the defaults elsewhere."""
    d = SensorModel()
    pick = lambda given, default: default if given is None else given
    return d.with_(fov=math.radians(pick(fov_deg, DEFAULT_FOV_DEG)),
                   sigma_v=pick(config.sigma_v_mps, d.sigma_v),
                   sigma_h=d.sigma_h if config.sigma_h_deg is None else config.sigma_h_deg * DEG,
                   sigma_c0=d.sigma_c0 if config.camera_sigma0_deg is None else config.camera_sigma0_deg * DEG,
                   gamma_exponent=pick(config.gamma_exponent, d.gamma_exponent))


def calibrated_sources(sources: dict[str, str], paper: SensorModel, model: SensorModel, cal: Calibration,
                       law: CameraLaw | None, registered: int, links: int) -> dict[str, str]:
    """`sources` (of the model before calibration, `paper`) with the calibrated values' sources:
    each group's factor with its uncertainty (crlb.calibration), the camera law's fit."""
    def factor(group: str) -> str:
        if group not in cal.estimated:
            return f"not calibrated ({cal.skipped.get(group, '')}): the prior kept"
        f, s = cal.factors[group], cal.factor_std[group]
        return (f"sigma x {math.sqrt(f):.4g} (variance factor {f:.4g} +- {s:.2g}, redundancy "
                f"{cal.redundancy[group]:.0f})")

    out = dict(sources)
    out["sigma_v"] = (f"calibrated from the mission, {factor('odometry')} on the flown odometry "
                      f"({sources.get('sigma_v', '')}); {model.sigma_v:.4g} m/s gives a planned leg that variance")
    out["sigma_h"] = f"calibrated from the mission, {factor('compass')} on {paper.sigma_h / DEG:.4g} deg"
    fitted = law is not None and math.isclose(model.sigma_c0, law.sigma0) and math.isclose(model.gamma_exponent,
                                                                                          law.exponent)
    if law is not None and fitted:
        fit = (f"fitted to the calibrated sigmas of {law.links} registered links: sigma0 {law.sigma0 / DEG:.4g} deg, "
               f"exponent {law.exponent:.3g} +- {law.exponent_std:.2g} (log scatter {law.log_scatter:.2g}; the "
               f"paper's {paper.sigma_c0 / DEG:g} deg, {paper.gamma_exponent:g})")
        out["sigma_c0"] = out["gamma_exponent"] = fit
    else:
        out["sigma_c0"] = (f"the paper's law scaled by the calibrated camera groups ({model.sigma_c0 / DEG:.4g} deg): "
                           "too few registered links to fit a law")
        out["gamma_exponent"] = f"the paper's {paper.gamma_exponent:g} (no fit)"
    out["camera_links"] = (f"{registered} of {links} measured links with their registration's own sigma, the others "
                           f"the paper's law; bearing {factor('bearing')}, relative heading {factor('heading')}")
    return out
