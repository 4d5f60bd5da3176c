"""Vision (docs/architecture.md): ORB features, feature density, candidate pairs, matching,
measured links and featureless regions. Numpy images and positions in, arrays out.

Typical use by the main job::

    from replay.vision import (FeatureExtractor, StreamingExtractor, measure_links,
                               featureless_nodes, featureless_regions)
    ext = FeatureExtractor(working_width=640, n_features=1000)
    with StreamingExtractor(ext, workers=2) as sink:       # images stream from the log
        read_log(..., image_sink=lambda i, t, img: sink.submit(i, img))
        feats = sink.results(n_nodes)                       # list[ImageFeatures], node order
    links = measure_links(feats, states, model)             # states (n, 3) ENU [x, y, yaw]
    flown = links.apply(flown_graph)                        # PoseGraph with measured links
    mask, thr = featureless_nodes(densities(feats), threshold=args.featureless_threshold,
                                  valid=[f.ok for f in feats])
    regions = featureless_regions(states, mask, link_radius_m=model.c_thresh)

Conventions (docs/camera.md): image +u = body forward, +v = body starboard, both rotated by
the camera's mount yaw (`camera_yaw`, rad; offsets are returned in the body frame); the footprint
is the circle of diameter C_thresh (= image width) centred on the image centre
((W-1)/2, (H-1)/2). Keypoints are in working pixels (after the single downscale to
`working_width`), so one footprint diameter = the working width in pixels.

Public API
----------
FeatureExtractor(working_width=640, n_features=1000, fast_threshold=20, clahe_clip=2.0, ...)
    .extract(image | bytes | None) -> ImageFeatures (keypoints (k,2) float32 working px,
    descriptors (k,32) uint8, octaves (k,) int8, responses (k,) float32, size, original_size,
    density in [0,1], ok); about 45 KiB per image, no pixels kept. Never raises on a
    bad image: blank, tiny (< 64 px), None, undecodable or corrupt arrays give zero features.
    .extract_many(images, workers=2) -> list[ImageFeatures].
    Density = mean over an ~8x6 grid (inside ORB's detection border) of
    min(count, cap)/cap, cap = 0.5 * n_features / cells: the fraction of the image area with
    texture (one textured corner scores ~1/48 however many keypoints it holds).
StreamingExtractor(extractor, workers=2): .submit(index, image), .results(n).
candidate_pairs(positions (n,2) m, radius_m) -> (k,2) int64, i < j, closer than radius_m
    (cKDTree; sequential, non-sequential, cross-trackline). radius = C_thresh + margin.
drift_margin(model, dt_s, k=3) -> m; default_margin(model) = 0.25 * C_thresh.
match_pair(fa, fb, params=MatchParams()) -> PairMatch | None (None unless it is a link:
    >= min_inliers (20) RANSAC inliers, measured overlap >= min_overlap (0.05), and a rotation
    standard error <= max_rotation_sigma (0.25 deg; inliers bunched on one rock fail)).
    fit_pair(...) is the same without the acceptance thresholds. PairMatch: matches, inliers,
    transform (b px -> a px), scale, rel_heading = theta_j - theta_i (rad, CCW positive),
    offset (body frame of i, footprint diameters), gamma = |offset|,
    overlap = crlb.overlap_ratio(gamma), rotation_sigma (rad), bearing_body.
measure_links(features, positions_or_states, model, margin_m=None, min_inliers=None,
    params=MatchParams(), headings=None, guided=True, workers=2, progress=None, camera_yaw=0.0):
    candidates within C_thresh + margin; with headings (states (n, 3)) matching is guided by
    the dead-reckoned relative pose (only keypoints that can be in the common area; the 500
    strongest for high-overlap pairs) and fits far from the prior are rejected. Matching is
    restricted to ORB levels +-1 (MatchParams.octave_window) and the exact Hamming 2-NN search
    runs through faiss (replay.vision.hamming; OpenCV's batchDistance, the kernel of
    BFMatcher.knnMatch, without faiss: the same neighbours).
    Returns MeasuredLinks(links (k,2), inliers, matches, overlap, gamma, rel_heading, bearing_body,
    offset_m, scale, rotation_sigma, sigma (rad) = model.camera_sigma_from_gamma(gamma_from_overlap(overlap)),
    candidates, candidate_inliers, n_candidates, margin_m, radius_m); .apply(graph).
featureless_nodes(density, threshold=None, relative=0.5, quantile=0.9, floor=0.05, valid=None)
    -> (mask, threshold_used): absolute if threshold is given, else
    max(relative * quantile_0.9(valid densities), floor).
featureless_regions(positions, mask, link_radius_m, min_nodes=2, pad_m=0.0, axis=None,
    cell_m=(0, 0)) -> list[Region] (nodes, bbox_m (x0, y0, x1, y1) ENU m, outline_m (4, 2) box
    aligned with `axis`, e.g. the survey's tracklines): connected components of featureless
    nodes closer than link_radius_m.

Assumptions about field imagery: images may be vignetted, unevenly lit (strobes), turbid or
motion-blurred, grey or colour, 8 or 12/16 bit. CLAHE (clip 2) before ORB evens out the
lighting so density measures texture, not illumination; deep images are stretched between
their 0.5/99.5 percentiles; the density saturates per cell so moderate blur does not flag a
textured image; the relative threshold adapts to the mission's own texture level.

Measured versus predicted links: the paper's footprint is a circle of diameter = image width,
but a 4:3 image is only 0.75 C_thresh tall, so two images side by side (across track) share
nothing once they are more than ~0.75 C_thresh apart, although the circles still overlap
(14 % at gamma 0.75). Such predicted links are never measured: with simulate's default
h = 0.8 m at C_thresh 1.09 m there are no cross-track measured links.
"""
from .featureless import Region, featureless_nodes, featureless_regions
from .features import FeatureExtractor, ImageFeatures, StreamingExtractor, decode_image, densities, to_gray8
from .matching import (
                       MatchParams,
                       MeasuredLinks,
                       PairMatch,
                       fit_pair,
                       is_link,
                       match_pair,
                       measure_links,
                       overlap_subsets,
                       ratio_matches,
                       strongest,
)
from .pairs import candidate_pairs, cumulative_drift_variance, default_margin, drift_margin

__all__ = [
    "FeatureExtractor", "ImageFeatures", "MatchParams", "MeasuredLinks", "PairMatch", "Region",
    "StreamingExtractor", "candidate_pairs", "cumulative_drift_variance", "decode_image", "default_margin",
    "densities", "drift_margin",
    "featureless_nodes", "featureless_regions", "fit_pair", "is_link", "match_pair", "measure_links",
    "overlap_subsets", "ratio_matches", "strongest", "to_gray8",
]
