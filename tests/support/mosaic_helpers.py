"""Helpers for the mosaic tests: the seabed rendered directly on a mosaic picture's pixels and
the derived comparison of the two; a small simulated mission placed as the stage feeds the
link-quality meter."""
from __future__ import annotations

import math

import cv2
import numpy as np

from replay.mosaic.canvas import MosaicCanvas
from replay.mosaic.export import MosaicPicture
from replay.mosaic.grid import MosaicGrid
from replay.mosaic.placement import image_to_world
from replay.sim.mission import MissionConfig, make_seabed, plan_mission, render_image
from replay.sim.seabed import Seabed, render_view
from replay.vision.pairs import candidate_pairs

NOISE_SIGMA = 1.5          # replay.simulate.render_image's sensor noise, grey levels
RES = 0.015                # mosaic resolution of the quality tests, m per pixel
CANVAS = MosaicCanvas(MosaicGrid(RES))     # only its reduce() is used


def small_mission(nodes: int = 60, seed: int = 8):
    """(config, plan, JPEG-decoded grey images, every pair closer than C_thresh) of a simulated
    lawnmower survey, 320 x 240 images."""
    cfg = MissionConfig(nodes=nodes, d=0.3, h=0.5, line_length=4.0, image_size=(320, 240), seed=seed)
    plan = plan_mission(cfg)
    seabed = make_seabed(plan)
    images = []
    for i in range(cfg.nodes):
        ok, buf = cv2.imencode(".jpg", render_image(plan, seabed, i), [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        images.append(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE))
    links = candidate_pairs(plan.img_pose[:, :2], cfg.c_thresh)
    return cfg, plan, images, links


def placed(images, poses, cfg):
    """(node, reduced image, affine) triples, as the mosaic stage feeds the meter."""
    for i, (img, pose) in enumerate(zip(images, poses)):
        if img is None:
            yield i, None, None
            continue
        small, a = CANVAS.reduce(img, image_to_world(pose, cfg.scene_depth, cfg.fov, img.shape[::-1]))
        yield i, small, a


def direct_render(seabed: Seabed, pic: MosaicPicture, depth: float) -> np.ndarray:
    """The seabed rendered by replay.sim.seabed.render_view on the picture's own pixels: yaw 0 puts
    image +u east and +v south (north up), and an FOV of 2 atan(r W / 2 z) makes its pixels r
    metres; its centre is the picture's centre pixel."""
    h, w = pic.gray.shape
    r = pic.metres_per_pixel
    xc = pic.world.x_top_left_m + (w - 1) / 2 * r
    yc = pic.world.y_top_left_m - (h - 1) / 2 * r
    return render_view(seabed, xc, yc, 0.0, depth, 2 * math.atan(r * w / (2 * depth)), w, h).astype(float)


def compare(pic: MosaicPicture, ref: np.ndarray, seabed: Seabed, image_mpp: float, jpeg_err: float,
            sigma_l: float = 1.5) -> tuple[float, float]:
    """(measured, predicted) rms of the difference mosaic - reference after both are low-passed
    by a Gaussian of sigma_l mosaic pixels, over pixels fully covered (alpha 255) and at least
    3 sigma_l from the coverage's edge.

    Prediction (independent of the mosaic code):
    - interpolation: the two are the same seabed through different low-pass chains. Per axis, the
      mosaic's has variance (mosaic px^2) (1/6) s^2 (render_view's bilinear raster sampling,
      s = raster cell / mosaic px) + 1/12 (INTER_AREA box of one mosaic px) + t (1 - t)
      (bilinear warp at sub-pixel phase t; mean 1/6, variance 1/180 over uniform t); the
      reference's has 0.45^2 (render_view's pre-blur at mosaic resolution) + (1/6) s^2. To
      second order a chain with extra variance D changes an image by (D / 2) d^2/dx^2 per axis,
      so the rms is (1/2) sqrt(E[D^2]) sqrt(rms(I_xx)^2 + rms(I_yy)^2) on the low-passed
      reference (the low-pass keeps frequencies where the expansion holds);
    - sensor noise sigma and JPEG error e (measured on the images), white at image pixels:
      averaged over the k^2 image pixels of a mosaic pixel (k = mosaic / image metres per
      pixel) and by the bilinear weights (rms 2/3), so sigma / k x 2/3;
    - uint8 rounding of mosaic and reference, 1/sqrt(12) each;
    all white terms then reduced by the low-pass, 1 / (2 sqrt(pi) sigma_l).
    """
    low = lambda a: cv2.GaussianBlur(np.asarray(a, np.float64), (0, 0), sigma_l)
    keep = cv2.erode((pic.alpha == 255).astype(np.uint8), np.ones((2 * int(3 * sigma_l) + 3,) * 2)).astype(bool)
    ref_l = low(ref)
    diff = low(pic.gray) - ref_l
    measured = float(np.sqrt(np.mean(diff[keep] ** 2)))
    s2 = (seabed.resolution_m / pic.metres_per_pixel) ** 2 / 6
    d_mean = (s2 + 1 / 12 + 1 / 6) - (0.45 ** 2 + s2)
    rms_d = math.sqrt(d_mean ** 2 + 1 / 180)
    ixx = ref_l[1:-1, 2:] - 2 * ref_l[1:-1, 1:-1] + ref_l[1:-1, :-2]
    iyy = ref_l[2:, 1:-1] - 2 * ref_l[1:-1, 1:-1] + ref_l[:-2, 1:-1]
    k2 = keep[1:-1, 1:-1]
    interp = 0.5 * rms_d * math.sqrt(np.mean(ixx[k2] ** 2) + np.mean(iyy[k2] ** 2))
    k = pic.metres_per_pixel / image_mpp
    white = math.hypot(NOISE_SIGMA / k * 2 / 3, jpeg_err / k * 2 / 3, math.sqrt(2 / 12))
    predicted = math.hypot(interp, white / (2 * math.sqrt(math.pi) * sigma_l))
    return measured, predicted
