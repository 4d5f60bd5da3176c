"""Vision stage: pair registration (overlap, relative heading) and measured links.

Truths come from the rendering poses: gamma = |t_j - t_i| / C_thresh, the overlap of the
two circular footprints by Monte Carlo (not crlb.overlap_ratio), the relative heading
theta_j - theta_i. Images come from two independent renderers: tests/vision_helpers.py
(cv2 noise texture through cv2.warpAffine) and replay.sim.seabed.render_view.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from crlb.sensors import SensorModel
from replay.vision import FeatureExtractor, ImageFeatures, MatchParams, fit_pair, is_link, match_pair, measure_links
from replay.vision.matching import ratio_matches, strongest

from vision_world import NoiseWorld

MODEL = SensorModel()                     # 1.5 m, 40 deg: C_thresh = 1.0919 m
C = MODEL.c_thresh
FOV = MODEL.fov
Z = MODEL.scene_depth


def mc_overlap(gamma: float, n: int = 200_000, seed: int = 0) -> float:
    """Monte Carlo area overlap of two unit-diameter discs gamma apart."""
    rng = np.random.default_rng(seed)
    r = 0.5 * np.sqrt(rng.random(n))
    a = rng.random(n) * 2 * np.pi
    x, y = r * np.cos(a), r * np.sin(a)
    return float(np.mean((x - gamma) ** 2 + y ** 2 <= 0.25))


def wrap_deg(a: float) -> float:
    return math.degrees(math.atan2(math.sin(a), math.cos(a)))


@pytest.fixture(scope="module")
def noise_world() -> NoiseWorld:
    return NoiseWorld(seed=5, bounds=(-1.5, -1.5, 3.5, 3.5), res=0.0025)


@pytest.fixture(scope="module")
def seabed_render():
    from replay.sim import seabed
    sb = seabed.Seabed(seed=9, bounds=(-1.5, -1.5, 3.5, 3.5))
    return lambda x, y, yaw, rng: seabed.render_view(sb, x, y, yaw, Z, FOV, rng=rng)


@pytest.fixture(scope="module")
def ext() -> FeatureExtractor:
    return FeatureExtractor()


def _cases(seed: int, n: int, gmax: float) -> list[tuple[float, float, float]]:
    """(gamma, direction in i's body frame, relative heading), incl. 180 deg turns."""
    rng = np.random.default_rng(seed)
    out = [(0.404, 0.0, 0.0), (0.404, 0.3, math.pi), (0.0, 0.0, math.radians(30))]   # 50 % overlap
    for _ in range(n):
        dth = rng.uniform(-math.pi, math.pi) if rng.random() < 0.5 else rng.uniform(-0.3, 0.3)
        out.append((float(rng.uniform(0, gmax)), float(rng.uniform(-math.pi, math.pi)), float(dth)))
    return out


def _render_pair(render, case, k: int):
    gamma, direction, dth = case
    rng = np.random.default_rng(100 + k)
    x, y, th = 0.8 + 0.3 * rng.random(), 0.8 + 0.3 * rng.random(), rng.uniform(-math.pi, math.pi)
    bx, by = gamma * C * math.cos(direction), gamma * C * math.sin(direction)     # body frame of i
    xj, yj = x + math.cos(th) * bx - math.sin(th) * by, y + math.sin(th) * bx + math.cos(th) * by
    return render(x, y, th, rng), render(xj, yj, th + dth, rng)


@pytest.mark.e2e
@pytest.mark.parametrize("renderer", ["noise", "seabed"])
def test_registered_overlap_and_heading_match_truth(renderer: str, noise_world, seabed_render,
                                                    ext: FeatureExtractor) -> None:
    """Overlapping pairs (gamma <= 0.5, any direction, any relative heading) all link, with
    measured overlap within 0.05 and relative heading within 1 deg of the truth."""
    render = (lambda x, y, t, rng: noise_world.view(x, y, t, C, rng=rng)) if renderer == "noise" \
        else seabed_render
    for k, case in enumerate(_cases(seed=1, n=22, gmax=0.5)):
        a, b = _render_pair(render, case, k)
        m = match_pair(ext.extract(a), ext.extract(b))
        assert m is not None, f"case {case} did not link"
        gamma, direction, dth = case
        assert abs(m.overlap - mc_overlap(gamma)) < 0.05, case
        assert abs(m.gamma - gamma) < 0.01, case
        assert abs(wrap_deg(m.rel_heading - dth)) < 1.0, case
        if gamma > 0.1:
            assert abs(wrap_deg(m.bearing_body - direction)) < 2.0, case
        assert abs(m.scale - 1.0) < 0.01


@pytest.mark.e2e
def test_wide_sweep_links_are_right_and_no_overlap_never_links(noise_world, seabed_render,
                                                               ext: FeatureExtractor) -> None:
    """gamma from 0 to 1.15: whatever links is accurate; pairs at gamma >= 0.97 (overlap
    <= 0.02, or none at all) never link."""
    n_links = 0
    cases = _cases(seed=2, n=40, gmax=1.15)
    for k, case in enumerate(cases):
        render = seabed_render if k % 2 else (lambda x, y, t, rng: noise_world.view(x, y, t, C, rng=rng))
        a, b = _render_pair(render, case, 1000 + k)
        m = match_pair(ext.extract(a), ext.extract(b))
        gamma, _, dth = case
        if gamma >= 0.97:
            assert m is None, f"near-zero overlap case {case} linked: {m}"
        if m is not None:
            n_links += 1
            assert abs(m.overlap - mc_overlap(gamma)) < 0.05, case
            assert abs(wrap_deg(m.rel_heading - dth)) < 1.0, case
        elif gamma <= 0.5:
            raise AssertionError(f"overlapping case {case} did not link")
    assert n_links >= sum(1 for g, _, _ in cases if g <= 0.5) >= 10


def test_near_zero_overlap_along_track_fails(noise_world, ext: FeatureExtractor) -> None:
    a = ext.extract(noise_world.view(0.0, 1.0, 0.0, C))
    for gamma in (0.97, 0.99, 1.02, 1.2, 2.0):
        b = ext.extract(noise_world.view(gamma * C, 1.0, 0.0, C))
        assert match_pair(a, b) is None
    # The same pair geometry at 50 % overlap links (the failure above is the overlap).
    assert match_pair(a, ext.extract(noise_world.view(0.404 * C, 1.0, 0.0, C))) is not None


def test_heading_sign_from_pixel_rotation(noise_world, ext: FeatureExtractor) -> None:
    """Hand-derived: the displayed image is a top-down view with body x right and body y up,
    so a vehicle yawing +10 deg (CCW from above) sees the seabed turn 10 deg clockwise on
    screen: cv2.getRotationMatrix2D(angle=-10) (OpenCV: positive = counter-clockwise)."""
    img = noise_world.view(1.0, 1.0, 0.0, C, width=900, height=900)
    rot = cv2.getRotationMatrix2D(((900 - 1) / 2, (900 - 1) / 2), -10.0, 1.0)
    turned = cv2.warpAffine(img, rot, (900, 900))
    a = ext.extract(img[210:690, 130:770])         # 640 x 480 crops about the same centre
    b = ext.extract(turned[210:690, 130:770])
    m = match_pair(a, b)
    assert m is not None
    assert wrap_deg(m.rel_heading) == pytest.approx(10.0, abs=0.3)
    assert m.gamma < 0.01


def test_batch_distance_equals_bfmatcher_knn(noise_world, ext: FeatureExtractor) -> None:
    a = ext.extract(noise_world.view(0.0, 1.0, 0.0, C))
    b = ext.extract(noise_world.view(0.3, 1.1, 0.4, C))
    q, t = ratio_matches(a.descriptors, b.descriptors, 0.8)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(a.descriptors, b.descriptors, k=2)
    ref = {(m.queryIdx, m.trainIdx) for m, n in knn if m.distance < 0.8 * n.distance}
    assert set(zip(q.tolist(), t.tolist())) == ref and len(ref) > 100


def test_estimators_and_octave_window_agree(noise_world, ext: FeatureExtractor) -> None:
    a = ext.extract(noise_world.view(0.0, 1.0, 0.3, C))
    b = ext.extract(noise_world.view(0.35, 1.2, 0.3 + math.radians(25), C))
    ms = [fit_pair(a, b, MatchParams(estimator=e, octave_window=w))
          for e in ("similarity", "homography") for w in (None, 1)]
    assert all(is_link(m) for m in ms)
    for m in ms:
        assert m is not None
        assert wrap_deg(m.rel_heading) == pytest.approx(25.0, abs=0.5)
        assert m.gamma == pytest.approx(math.hypot(0.35, 0.2) / C, abs=0.01)


def test_bad_features_do_not_link(noise_world, ext: FeatureExtractor) -> None:
    good = ext.extract(noise_world.view(0.0, 1.0, 0.0, C))
    for bad in (ImageFeatures.empty(), ext.extract(None), ext.extract(np.zeros((5, 5), np.uint8)),
                ext.extract(np.zeros((480, 640), np.uint8))):
        assert match_pair(good, bad) is None and match_pair(bad, good) is None and fit_pair(bad, bad) is None


def _mission(world: NoiseWorld, ext: FeatureExtractor):
    """Two tracklines (0 and pi headings), nodes 0.3 m apart, 0.5 m between lines."""
    xs = np.arange(0.0, 2.41, 0.3)
    states = np.concatenate([np.column_stack([xs, 0.6 + 0 * xs, 0 * xs]),
                             np.column_stack([xs[::-1], 1.1 + 0 * xs, np.pi + 0 * xs])])
    rng = np.random.default_rng(7)
    feats = [ext.extract(world.view(x, y, t, C, rng=rng)) for x, y, t in states]
    return states, feats


@pytest.mark.e2e
def test_measure_links_on_a_mission(noise_world, ext: FeatureExtractor) -> None:
    states, feats = _mission(noise_world, ext)
    n = len(states)
    feats[3] = ext.extract(None)                  # an unreadable image
    rng = np.random.default_rng(1)
    dr = states.copy()
    dr[:, :2] += rng.normal(0, 0.03, (n, 2))      # dead-reckoning error, well inside the margin
    dr[:, 2] += np.radians(rng.normal(0, 1.0, n))
    res1 = measure_links(feats, dr, MODEL, workers=1)
    res2 = measure_links(feats, dr, MODEL, workers=2)
    for name in ("links", "inliers", "overlap", "gamma", "rel_heading", "sigma", "candidates"):
        assert np.array_equal(getattr(res1, name), getattr(res2, name)), name
    res = res1
    assert res.n_candidates == len(res.candidates) > res.n_links > 0
    assert not np.any(res.links == 3)
    rows = {tuple(p): k for k, p in enumerate(res.candidates.tolist())}
    assert [res.candidate_inliers[rows[tuple(p)]] for p in res.links.tolist()] == res.inliers.tolist()
    i, j = res.links[:, 0], res.links[:, 1]
    g_true = np.linalg.norm(states[j, :2] - states[i, :2], axis=1) / C
    assert np.all(g_true < 1.0)
    assert np.max(np.abs(res.gamma - g_true)) < 0.01
    dth = np.degrees(np.angle(np.exp(1j * (res.rel_heading - (states[j, 2] - states[i, 2])))))
    assert np.max(np.abs(dth)) < 1.0
    # sigma = max(1 deg * gamma^5, 0.01 deg) from the measured overlap (hand formula).
    ref = np.maximum(np.radians(1.0) * res.gamma ** 5, np.radians(0.01))
    assert np.allclose(res.sigma, ref, rtol=1e-6)
    assert np.all(res.sigma >= MODEL.sigma_floor)
    # Offsets in metres and world bearings agree with the true geometry.
    world_bearing = states[i, 2] + res.bearing_body
    true_bearing = np.arctan2(*(states[j, 1::-1] - states[i, 1::-1]).T)
    far = g_true > 0.1
    assert np.max(np.abs(np.degrees(np.angle(np.exp(1j * (world_bearing - true_bearing)))))[far]) < 2.0
    assert np.allclose(np.linalg.norm(res.offset_m, axis=1), g_true * C, atol=0.01)
    # Every well-overlapping pair (gamma < 0.45) of readable images is measured.
    ok = np.array([f.ok for f in feats])
    ii, jj = np.triu_indices(n, 1)
    g_all = np.linalg.norm(states[jj, :2] - states[ii, :2], axis=1) / C
    want = {(a, b) for a, b, g in zip(ii, jj, g_all) if g < 0.45 and ok[a] and ok[b]}
    assert want <= set(map(tuple, res.links.tolist()))
    # Links become the flown graph's camera measurements.
    from crlb.graph import PoseGraph
    g = PoseGraph(states, np.column_stack([np.arange(n - 1), np.arange(1, n)]),
                  np.tile(np.eye(2) * 1e-4, (n - 1, 1, 1)), np.full(n, MODEL.sigma_h))
    flown = res.apply(g)
    assert np.array_equal(flown.camera_links, res.links)
    assert np.array_equal(flown.bearing_sigma, res.sigma) and np.array_equal(flown.heading_sigma, res.sigma)


@pytest.mark.e2e
def test_measure_links_without_headings_and_bad_input(noise_world, ext: FeatureExtractor) -> None:
    states, feats = _mission(noise_world, ext)
    guided = measure_links(feats, states, MODEL)
    plain = measure_links(feats, states[:, :2], MODEL)          # no headings: unguided matching
    g_set, p_set = set(map(tuple, guided.links.tolist())), set(map(tuple, plain.links.tolist()))
    # Guidance only removes keypoints that cannot be in the common area: it may rescue a
    # marginal pair (fewer look-alikes for the ratio test), never lose one.
    assert p_set <= g_set and len(g_set - p_set) <= 2
    assert measure_links([ImageFeatures.empty()] * 4, np.zeros((4, 2)), MODEL).n_links == 0
    assert measure_links([], np.zeros((0, 2)), MODEL).n_links == 0
    holes = list(feats)
    holes[2] = None                                             # a node without an image
    assert not np.any(measure_links(holes, states, MODEL).links == 2)
    with pytest.raises(ValueError):
        measure_links(feats, states[:3], MODEL)
    with pytest.raises(ValueError):
        measure_links(feats, states, MODEL, margin_m=-0.1)


def test_strongest_keeps_level_order(noise_world, ext: FeatureExtractor) -> None:
    f = ext.extract(noise_world.view(0.0, 1.0, 0.0, C))
    assert f.responses is not None and f.octaves is not None
    sub = np.arange(0, f.n, 2)
    top = strongest(f, sub, 100)
    assert len(top) == 100 and np.all(np.diff(top) > 0) and set(top) <= set(sub)
    assert f.responses[top].min() >= np.sort(f.responses[sub])[-100]
    assert np.all(np.diff(f.octaves[top]) >= 0)
    assert np.array_equal(strongest(f, sub, None), sub) and np.array_equal(strongest(f, sub[:50], 100), sub[:50])


def test_single_cluster_of_inliers_is_not_a_link(noise_world, ext: FeatureExtractor) -> None:
    """One small textured rock in flat sand: inliers, but all within a few pixels, so the
    rotation is not determined (standard error ~ sigma_px / (spread * sqrt(N))): no link.
    A bigger rock gives many more inliers over a wider spread: a good rotation, a link."""
    tex = noise_world.view(0.0, 1.0, 0.0, C)

    def rock(size: int) -> tuple[ImageFeatures, ImageFeatures]:
        a = np.full((480, 640), 128, np.uint8)
        a[200:200 + size, 250:250 + size] = tex[200:200 + size, 250:250 + size]
        b = np.full((480, 640), 128, np.uint8)
        b[220:220 + size, 150:150 + size] = tex[200:200 + size, 250:250 + size]   # 100 px left, 20 down
        return ext.extract(a), ext.extract(b)

    loose = MatchParams(min_inliers=6, min_matches=6)
    small = fit_pair(*rock(26), loose)
    assert small is not None and small.inliers >= 6
    assert small.rotation_sigma > loose.max_rotation_sigma, (small.inliers, np.degrees(small.rotation_sigma))
    assert not is_link(small, loose)
    big = fit_pair(*rock(60), loose)
    assert big is not None and is_link(big, loose) and abs(wrap_deg(big.rel_heading)) < 0.25


def test_drift_variance_widens_the_search_only_where_odometry_allows(noise_world, ext: FeatureExtractor) -> None:
    """Two overlapping images (truly 0.35 C_thresh apart) whose dead-reckoned positions
    drifted 1.1 m further apart: beyond the fixed margin, so no candidate without drift
    information; with the accumulated odometry variance of a long leg between them
    (3 sigma = 1.0 m) the pair is searched and linked, with the true gamma; with the
    variance of a short leg (3 sigma = 0.3 m) it is not."""
    truth = np.array([[0.5, 0.5, 0.2], [0.5 + 0.35 * C * math.cos(0.2), 0.5 + 0.35 * C * math.sin(0.2), 0.2]])
    rng = np.random.default_rng(3)
    feats = [ext.extract(noise_world.view(x, y, th, C, rng=rng)) for x, y, th in truth]
    dr = truth.copy()
    dr[1, :2] += 1.1 * np.array([math.cos(0.2), math.sin(0.2)])     # dead-reckoning drift along the line
    gap = np.linalg.norm(dr[1, :2] - dr[0, :2])
    assert C + 0.3 < gap < C + 1.0
    assert measure_links(feats, dr, MODEL).n_candidates == 0
    long_leg = measure_links(feats, dr, MODEL, drift_var=np.array([0.0, (1.0 / 3) ** 2]))
    assert long_leg.n_links == 1
    assert abs(long_leg.gamma[0] - 0.35) < 0.01
    short_leg = measure_links(feats, dr, MODEL, drift_var=np.array([0.0, (0.3 / 3) ** 2]))
    assert short_leg.n_candidates == 0


def test_cumulative_drift_variance_is_the_sum_of_leg_variances() -> None:
    from replay.vision import cumulative_drift_variance

    cov = np.array([np.diag([1e-4, 3e-4]), np.diag([2e-4, 2e-4]), [[5e-4, 1e-4], [1e-4, 1e-4]]])
    np.testing.assert_allclose(cumulative_drift_variance(cov), [0.0, 2e-4, 4e-4, 7e-4])


@pytest.mark.e2e
@pytest.mark.parametrize("workers", [1, 2])
def test_on_links_streams_exactly_the_final_links_in_order(noise_world, ext: FeatureExtractor, workers: int) -> None:
    states, feats = _mission(noise_world, ext)
    got: list[np.ndarray] = []
    res = measure_links(feats, states, MODEL, workers=workers, on_links=got.append)
    assert res.n_links > 0 and all(len(c) for c in got)
    np.testing.assert_array_equal(np.concatenate(got), res.links)


def test_found_links_keep_every_number_of_each_pair_match() -> None:
    """FoundLinks rows carry each PairMatch's numbers unchanged, at its candidate row."""
    from replay.vision.matching import FoundLinks, PairMatch

    rng = np.random.default_rng(4)

    def match(k: int) -> PairMatch:
        off = rng.normal(size=2)
        return PairMatch(matches=100 + k, inliers=50 + k, transform=np.eye(2, 3), scale=1.0 + k / 100,
                         rel_heading=rng.normal(), offset=off, gamma=float(np.hypot(*off)),
                         overlap=rng.random(), rotation_sigma=rng.random() * 1e-3,
                         bearing_sigma=rng.random() * 1e-3, heading_sigma=rng.random() * 1e-3)

    chunks = [(0, [(1, match(0)), (5, match(1))]), (32, []), (64, [(0, match(2))])]
    found = FoundLinks()
    rows = [found.add(first, part) for first, part in chunks]
    assert [r.tolist() for r in rows] == [[1, 5], [], [64]]
    got = found.rows()
    want = [m for _, part in chunks for _, m in part]
    assert got["row"].tolist() == [1, 5, 64]
    for name in ("matches", "inliers", "overlap", "gamma", "rel_heading", "bearing_body", "scale", "rotation_sigma",
                 "bearing_sigma", "heading_sigma"):
        assert got[name].tolist() == [getattr(m, name) for m in want], name
    np.testing.assert_array_equal(got["offset"], np.array([m.offset for m in want]))
    assert len(FoundLinks().rows()) == 0


def test_registration_sigmas_against_a_monte_carlo_of_keypoint_noise() -> None:
    """The bearing and relative-heading sigmas a registration claims (from its own residuals and
    inliers) against the spread of those two measurements over repeated keypoint noise: a
    similarity b -> a known here, 150 exact correspondences (unique descriptors) whose a-side
    pixels get N(0, 0.9 px) per coordinate, bunched off b's centre (so that the centre's
    uncertainty has its rotation part as well as its translation part)."""
    import math

    from replay.vision.features import ImageFeatures
    from replay.vision.matching import MatchParams, fit_pair

    rng = np.random.default_rng(21)
    w, h, n, noise = 640, 480, 150, 0.9
    pb = np.column_stack([rng.uniform(10, 0.45 * w, n), rng.uniform(0.25 * h, 0.9 * h, n)])
    phi, s = 0.12, 1.03
    R = s * np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    cb = np.array([(w - 1) / 2, (h - 1) / 2])
    t = cb + np.array([-0.38 * w, 0.06 * h]) - R @ cb           # b's centre lands left of a's
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    zeros, ones = np.zeros(n, np.int8), np.ones(n, np.float32)
    fb = ImageFeatures(pb.astype(np.float32), desc, (w, h), (w, h), 1.0, True, zeros, ones)
    params = MatchParams(min_inliers=20)
    heading, bearing, claimed = [], [], []
    for _ in range(800):
        pa = pb @ R.T + t + rng.normal(0.0, noise, (n, 2))
        fa = ImageFeatures(pa.astype(np.float32), desc, (w, h), (w, h), 1.0, True, zeros, ones)
        m = fit_pair(fa, fb, params)
        assert m is not None
        heading.append(m.rel_heading)
        bearing.append(m.bearing_body)
        claimed.append((m.bearing_sigma, m.heading_sigma))
    claimed_rms = np.sqrt(np.mean(np.square(claimed), axis=0))
    # the spread over 800 draws is known to 2.5 % (1 / sqrt(2 * 800))
    assert np.std(bearing) / claimed_rms[0] == pytest.approx(1.0, abs=0.1)
    assert np.std(heading) / claimed_rms[1] == pytest.approx(1.0, abs=0.1)
    # and the claim is the least-squares fit's, computed here from the true noise
    S = np.sum((pb - pb.mean(axis=0)) ** 2)
    offset = np.hypot(*(R @ cb + t - cb))
    d2 = np.sum((cb - pb.mean(axis=0)) ** 2)
    np.testing.assert_allclose(claimed_rms, [noise * np.sqrt(1 / n + d2 / S) / offset, noise / (s * np.sqrt(S))],
                               rtol=0.05)
    assert np.mean(heading) == pytest.approx(-phi, abs=3 * np.std(heading) / 20)


def test_own_sigma_is_the_registration_s_where_usable_else_the_law() -> None:
    import math

    from crlb.sensors import SensorModel
    from replay.vision.matching import MeasuredLinks

    model = SensorModel()
    links = MeasuredLinks.empty()
    z = np.array([0.5, 0.3, 0.2, 0.4, 1e-4])
    reg = np.array([[1e-3, 2e-3],                     # usable
                    [np.nan, 1e-3],                   # no bearing sigma: the law
                    [1e-3, 1e-5 * math.pi / 180],     # heading below the 0.01 deg floor: the law
                    [3e-4, 3e-4],                     # usable (0.017 deg)
                    [1e-3, 1e-3]])                    # 0.1 mm link: bearing below lateral_floor / r
    offset = np.column_stack([z * model.c_thresh, np.zeros(5)])
    law = np.array([1.0, 2.0, 3.0, 4.0, 5.0]) * 1e-3
    links = MeasuredLinks(links=np.array([[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]), inliers=np.full(5, 50),
                          matches=np.full(5, 60), overlap=np.full(5, 0.5), gamma=z, rel_heading=np.zeros(5),
                          bearing_body=np.zeros(5), offset_m=offset, scale=np.ones(5), sigma=law,
                          rotation_sigma=np.full(5, 1e-4), candidates=np.zeros((0, 2), np.int64),
                          candidate_inliers=np.zeros(0, np.int64), margin_m=0.1, radius_m=1.0,
                          registration_sigma=reg)
    sigma, registered = links.own_sigma(model)
    assert registered.tolist() == [True, False, False, True, False]
    np.testing.assert_array_equal(sigma[registered], reg[registered])
    np.testing.assert_array_equal(sigma[~registered], np.repeat(law[~registered, None], 2, axis=1))
