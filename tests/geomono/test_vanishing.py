import math

import numpy as np
import pytest
from attitude_scenes import K_KITTI, manhattan_segments

from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level, rotation_angle_rad
from geomono.vanishing import (
    ManhattanModel,
    _inverse_sym3,
    assign,
    canonical_axes,
    chance_probability,
    direction_log10_nfa,
    direction_residuals,
    estimate_manhattan,
    exp_so3,
    lift_segments,
    refine_direction,
    refine_rotation,
    search_vertical,
)


def test_lift_and_residuals_vanish_for_exact_segments():
    rng = np.random.default_rng(0)
    p, r, y = np.radians([3.0, -2.0, 10.0])
    segs, axis = manhattan_segments(rng, p, r, y, noise_px=0.0, n_outliers=0)
    rays = lift_segments(segs, K_KITTI)
    R = R_cam_level_from_angles(p, r, y)
    res = direction_residuals(R.T, rays)  # (3, N)
    np.testing.assert_allclose(res[axis, np.arange(len(axis))], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rays.normals, axis=1), 1.0)


def test_minimal_solver_is_orthogonal():
    rng = np.random.default_rng(1)
    segs, _ = manhattan_segments(rng, 0.05, 0.02, 0.3)
    rays = lift_segments(segs, K_KITTI)
    params, ok = ManhattanModel().estimate_batch(rays, rng.integers(0, len(rays), (50, 3)))
    assert ok.sum() > 25  # the loop below checks something
    for R in params[ok]:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)


def test_minimal_solver_puts_its_directions_on_the_sampled_planes():
    rng = np.random.default_rng(2)
    segs, _ = manhattan_segments(rng, 0.05, 0.02, 0.3)
    rays = lift_segments(segs, K_KITTI)
    samples = rng.integers(0, len(rays), (200, 3))
    params, ok = ManhattanModel().estimate_batch(rays, samples)
    assert params.shape == (200, 3, 3) and ok.sum() > 150
    n = rays.normals[samples[ok]]  # (B, 3 samples, 3)
    d = params[ok]  # (B, 3 components, 3 directions)
    # The first direction lies on the first two planes, the second on the third plane.
    np.testing.assert_allclose(np.einsum("bi,bi->b", n[:, 0], d[:, :, 0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("bi,bi->b", n[:, 1], d[:, :, 0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("bi,bi->b", n[:, 2], d[:, :, 1]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(d), 1.0, atol=1e-9)
    # A sample that repeats a segment is degenerate.
    _, ok_rep = ManhattanModel().estimate_batch(rays, np.array([[0, 0, 1], [2, 3, 4]]))
    assert ok_rep.tolist() == [False, True]


def test_canonical_axes_orders_and_signs():
    R = R_cam_level_from_angles(*np.radians([5.0, 3.0, 20.0]))
    shuffled = R[:, [2, 0, 1]] * np.array([-1.0, 1.0, -1.0])
    C = canonical_axes(shuffled)
    np.testing.assert_allclose(C, R, atol=1e-12)
    assert np.linalg.det(C) == pytest.approx(1.0)
    assert C.flags.c_contiguous


def test_canonical_axes_breaks_ties_towards_the_first_column():
    # Two columns equally close to the image's y axis: the first is the vertical, as np.argmax would pick it.
    s = math.sqrt(0.5)
    R = np.array([[s, -s, 0.0], [s, s, 0.0], [0.0, 0.0, 1.0]])
    C = canonical_axes(R)
    np.testing.assert_allclose(C[:, 1], [s, s, 0.0])
    np.testing.assert_allclose(C[:, 2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(C[:, 0], np.cross(C[:, 1], C[:, 2]))
    np.testing.assert_allclose(canonical_axes(np.eye(3)), np.eye(3))


def random_scene(scene_seed):
    """Pitch, roll (5 deg std), yaw (+-30 deg) and the segments of a Manhattan scene with 40 outliers."""
    rng = np.random.default_rng(scene_seed)
    p, r = rng.normal(0, np.radians(5), 2)
    y = rng.uniform(-np.radians(30), np.radians(30))
    segs, _ = manhattan_segments(rng, p, r, y, noise_px=0.5, n_outliers=40)
    return p, r, y, segs


@pytest.mark.parametrize("seed", range(6))
def test_round_trip_recovers_rotation(seed):
    p, r, y, segs = random_scene(100 + seed)
    vr = estimate_manhattan(lift_segments(segs, K_KITTI), np.random.default_rng(seed))
    assert vr.success and vr.supported.all()
    err = rotation_angle_rad(vr.R_cam_manhattan, R_cam_level_from_angles(p, r, y))
    # 120 segments of 25-80 px with 0.5 px end-point noise give about 0.1-0.2 degree from the noise alone
    # (refining from the true labels); a long outlier that passes near a vanishing point can add more to yaw.
    assert math.degrees(err) < 1.5
    est = np.degrees(angles_from_R_cam_level(vr.R_cam_manhattan))
    np.testing.assert_allclose(est[:2], np.degrees([p, r]), atol=0.5)
    # an int seed is the Generator it seeds (QA, session 30: AttributeError 'int' object has no attribute 'random')
    by_int = estimate_manhattan(lift_segments(segs, K_KITTI), seed)
    np.testing.assert_array_equal(by_int.R_cam_manhattan, vr.R_cam_manhattan)


@pytest.mark.parametrize("seed", range(4))
def test_preemptive_scoring_recovers_rotation(seed):
    # A 32-segment preview of each 512-hypothesis batch, 1/8 kept, finds the same frame as full scoring.
    p, r, y, segs = random_scene(200 + seed)
    rays = lift_segments(segs, K_KITTI)
    full = estimate_manhattan(rays, np.random.default_rng(seed), max_hypotheses=512, min_hypotheses=512)
    pre = estimate_manhattan(
        rays, np.random.default_rng(seed), max_hypotheses=512, min_hypotheses=512, preview_segments=32
    )
    assert pre.success and pre.supported.all() and pre.n_hypotheses == 512
    assert math.degrees(rotation_angle_rad(pre.R_cam_manhattan, R_cam_level_from_angles(p, r, y))) < 1.5
    assert math.degrees(rotation_angle_rad(pre.R_cam_manhattan, full.R_cam_manhattan)) < 0.2


def _pitch_sigma_and_spread(noise_px: float) -> tuple[float, float]:
    """Median propagated pitch sigma and the pitch estimates' spread over 12 seeded noise draws, rad."""
    p, r, y = np.radians([2.0, 1.0, 5.0])
    ests, sig = [], []
    for k in range(12):
        rng = np.random.default_rng(500 + k)
        segs, _ = manhattan_segments(rng, p, r, y, noise_px=noise_px, n_outliers=0)
        vr = estimate_manhattan(lift_segments(segs, K_KITTI), np.random.default_rng(k))
        ests.append(angles_from_R_cam_level(vr.R_cam_manhattan)[0])
        sig.append(math.sqrt(vr.cov_rot[0, 0]))  # body x ~ pitch axis for a near-level camera
    return float(np.median(sig)), float(np.std(ests))


def test_covariance_grows_with_the_noise_and_underestimates_the_scatter():
    # The first-order covariance from the inliers (refine_rotation) sees only the residuals the inlier test kept,
    # so it is smaller than the spread of the estimates over noise draws: measured ratios 0.57 at 0.5 px and 0.37
    # at 1 px of end-point noise. That is why geomono.uncertainty calibrates the reported stds (the classical
    # pitch's scale is about 3). What must hold: it grows with the noise and never claims more than the scatter.
    sig_lo, spread_lo = _pitch_sigma_and_spread(0.5)
    sig_hi, spread_hi = _pitch_sigma_and_spread(1.0)
    assert sig_hi > 1.3 * sig_lo  # measured 1.63
    for sig, spread in ((sig_lo, spread_lo), (sig_hi, spread_hi)):
        assert 0.25 < sig / spread < 1.0


def test_refine_direction_uses_all_inliers():
    rng = np.random.default_rng(7)
    p, r, y = np.radians([4.0, -3.0, 0.0])
    segs, axis = manhattan_segments(rng, p, r, y, noise_px=0.3, n_outliers=0)
    rays = lift_segments(segs, K_KITTI)
    d_true = R_cam_level_from_angles(p, r, y)[:, 1]
    d0 = exp_so3(np.radians([2.0, 0.0, 1.0])) @ d_true
    d, cov = refine_direction(d0, rays, axis == 1, rays.lengths_px**2)
    err = math.acos(min(1.0, d @ d_true))
    assert math.degrees(err) < 0.5  # from 2.2 degrees off, 40 segments with 0.3 px noise
    assert err < 4 * math.sqrt(np.trace(cov))
    assert cov.shape == (3, 3) and abs(d @ cov @ d) < 1e-12  # tangent to the sphere
    # audit (session 33): 3 or 5 of the 40 inliers passed the lines above too (0.42 / 0.18 deg). The result is the
    # smallest eigenvector of M = sum_i (w_i / s_i^2) n_i n_i^T over every inlier, s_i at the result, and fits them
    # better than the direction of the first five alone
    inl = axis == 1
    n, m, w = rays.normals[inl], rays.mids[inl], rays.lengths_px[inl] ** 2
    w = w / w.mean()

    def cost(u):
        return float(np.sum(w * (n @ u) ** 2 / np.maximum(1.0 - (m @ u) ** 2, 1e-12)))

    M = (n * (w / np.maximum(1.0 - (m @ d) ** 2, 1e-12))[:, None]).T @ n
    e0 = np.linalg.eigh(M)[1][:, 0]
    assert abs(abs(e0 @ d) - 1.0) < 1e-9
    first5 = inl & (np.cumsum(inl) <= 5)
    d5, _ = refine_direction(d0, rays, first5, rays.lengths_px**2)
    assert cost(d) < cost(d5)


def test_failures_carry_reasons():
    rays = lift_segments(np.array([[0.0, 0.0, 10.0, 10.0]]), K_KITTI)
    vr = estimate_manhattan(rays, np.random.default_rng(0))
    assert not vr.success and "too few" in vr.reason


@pytest.mark.parametrize("bad", [[np.nan, 1.0, 2.0, 3.0], [np.inf, 0.0, 1.0, 1.0], [5.0, 5.0, 5.0, 5.0]])
def test_segments_without_a_line_are_refused(bad):
    # one NaN segment made every weight NaN (no fit at all), a zero-length one an inlier of every direction
    segs, _ = manhattan_segments(np.random.default_rng(3), 0.05, -0.03, 0.2)
    with pytest.raises(ValueError, match=r"1 segments are non-finite or of zero length \(the first, row 2"):
        lift_segments(np.insert(segs, 2, bad, axis=0), K_KITTI)


def test_squared_scoring_matches_residuals():
    """The float32 scoring path gives the squared residuals of the float64 one."""
    rng = np.random.default_rng(2)
    segs, _ = manhattan_segments(rng, 0.05, -0.03, 0.2)
    rays = lift_segments(segs, K_KITTI)
    model = ManhattanModel()
    samples = rng.integers(0, len(rays), size=(64, 3))
    params, ok = model.estimate_batch(rays, samples)
    params = params[ok]
    r = model.residuals_batch(params, rays)
    r2 = model.squared_residuals_batch(params, rays)
    assert r2.shape == r.shape and r2.dtype == np.float32
    finite = np.isfinite(r) & (r < 1.0)
    np.testing.assert_allclose(r2[finite], r[finite] ** 2, rtol=2e-3, atol=1e-7)


def test_search_vertical_finds_the_vertical_orthogonal_to_the_forward_direction():
    rng = np.random.default_rng(7)
    p, r, y = np.radians([2.0, -1.5, 8.0])
    segs, axis = manhattan_segments(rng, p, r, y, per_axis=(40, 12, 40), n_outliers=20)
    rays = lift_segments(segs, K_KITTI)
    R_true = R_cam_level_from_angles(p, r, y)
    # A frame with the right forward direction, turned 6 degrees about it: its vertical misses the
    # vertical segments, as a frame pulled by a family of lateral lines does.
    R0 = R_true @ exp_so3(np.array([0.0, 0.0, np.radians(6.0)]))
    L = rays.lengths_px
    thresholds = np.clip(2.0 / L, np.sin(np.radians(0.5)), np.sin(np.radians(3.0)))
    labels, _ = assign(R0, rays, thresholds)
    assert np.sum((labels == 1) & (axis == 1)) < 6
    R_v = search_vertical(R0, rays, labels, thresholds, (L / L.max()) ** 2)
    np.testing.assert_allclose(R_v[:, 2], R0[:, 2], atol=1e-12)  # the forward direction is kept
    np.testing.assert_allclose(R_v.T @ R_v, np.eye(3), atol=1e-9)
    assert np.linalg.det(R_v) == pytest.approx(1.0)
    # One segment's proposal with 0.5 px noise: within half a degree of the true vertical.
    assert math.degrees(math.acos(min(R_v[:, 1] @ R_true[:, 1], 1.0))) < 0.5


@pytest.mark.parametrize(
    "w_deg", [(0.0, 0.0, 0.0), (1e-9, 0.0, 0.0), (2.0, -1.0, 0.5), (0.0, 120.0, 0.0), (30.0, 40.0, -50.0)]
)
def test_exp_so3_is_rodrigues(w_deg):
    from scipy.spatial.transform import Rotation

    w = np.radians(w_deg)
    R = exp_so3(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


def test_inverse_sym3_inverts_and_refuses_near_singular():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(40, 3))
    H = A.T @ A
    np.testing.assert_allclose(_inverse_sym3(H) @ H, np.eye(3), atol=1e-12)
    # Rank 2 (a rotation about one direction unobservable): the caller's pseudo-inverse takes over.
    d = np.array([0.0, 0.6, 0.8])
    P = np.eye(3) - np.outer(d, d)
    assert _inverse_sym3(P @ H @ P) is None
    assert _inverse_sym3(np.zeros((3, 3))) is None


def test_refine_rotation_with_one_direction_leaves_its_roll_free():
    # Segments of the forward direction only: the rotation about that direction is unobservable, so the
    # normal equations are singular; the refinement must still converge on the observed direction.
    rng = np.random.default_rng(8)
    p, r, y = np.radians([1.5, -0.5, 3.0])
    segs, labels_true = manhattan_segments(rng, p, r, y, noise_px=0.3, n_outliers=0)
    rays = lift_segments(segs, K_KITTI)
    R_true = R_cam_level_from_angles(p, r, y)  # columns: lateral, vertical, forward
    R0 = R_true @ exp_so3(np.radians([0.4, -0.3, 0.2]))
    labels = np.where(labels_true == 2, 2, -1)
    weights = np.ones(len(rays))
    R, cov, _ = refine_rotation(R0, rays, labels, weights, np.array([2]), huber=1.0)  # least squares
    d_alone, _ = refine_direction(R0[:, 2], rays, labels == 2, weights)

    def angle_deg(a, b):
        return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))

    assert angle_deg(R[:, 2], R_true[:, 2]) < 0.2  # from 0.5 deg off
    assert angle_deg(R[:, 2], d_alone) < 1e-4  # the same least-squares direction, found through R
    assert cov is not None and np.all(np.isfinite(cov))


def test_chance_probability_is_the_share_of_orientations_within_the_threshold():
    rng = np.random.default_rng(4)
    # A segment at a random orientation through a fixed point: its image angle to the line towards the
    # vanishing point is uniform on [0, pi), so |sin| < t holds for 2 asin(t) / pi of the orientations.
    angles = rng.uniform(0.0, np.pi, 200_000)
    for t in (0.01, 0.05, 0.3):
        assert np.mean(np.abs(np.sin(angles)) < t) == pytest.approx(
            float(chance_probability(np.array([t]))[0]), abs=3e-3
        )


def test_direction_nfa_separates_a_scene_from_random_segments():
    rng = np.random.default_rng(5)
    p, r, y = np.radians([2.0, -1.0, 5.0])
    segs, _ = manhattan_segments(rng, p, r, y, noise_px=0.3, n_outliers=40)
    fit = estimate_manhattan(lift_segments(segs, K_KITTI), np.random.default_rng(0))
    assert fit.success and np.all(fit.log10_nfa[fit.supported] < -10)
    # Segments of random orientation: no direction stands out from chance, however RANSAC fits them.
    worst = []
    for seed in range(10):
        rs = np.random.default_rng(100 + seed)
        mid = rs.uniform([0, 0], [1242, 375], (150, 2))
        ang = rs.uniform(0, np.pi, 150)
        half = rs.uniform(10, 25, 150)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        fit = estimate_manhattan(
            lift_segments(np.hstack([mid - half, mid + half]), K_KITTI), np.random.default_rng(seed)
        )
        # (no fit: two directions found, neither more than chance; the rule for two directions, session 32)
        worst.append(float(np.min(fit.log10_nfa)) if fit.success else math.inf)
    assert np.mean(np.array(worst) >= 0) >= 0.8, worst
    # Counting only some segments: the same labels, fewer inliers, a larger NFA.
    labels = np.array([0, 0, 0, 1, 1, -1])
    t = np.full(6, 0.05)
    all_ = direction_log10_nfa(labels, t, 300)
    some = direction_log10_nfa(labels, t, 300, use=np.array([True, True, False, True, True, True]))
    assert some[0] > all_[0] and some[1] == pytest.approx(all_[1], abs=0.2)


def test_a_weakly_observed_angle_keeps_its_variance_when_another_is_unobservable():
    # QA (session 23): with the vertical direction alone (the rotation about it unobservable) the covariance came
    # from an unscaled pseudo-inverse, whose cut-off zeroed the pitch's variance at long focal lengths (a 3.7 deg
    # std read 2e-10 deg at f = 1e7 px); the pitch's std grows as f, as the vanishing point's distance
    from geomono.attitude import angle_stds
    from geomono.vanishing import refine_rotation

    stds = {}
    for f in (1e5, 1e8):
        rng = np.random.default_rng(1)
        K = np.array([[f, 0.0, 500.0], [0.0, f, 300.0], [0.0, 0.0, 1.0]])
        R = R_cam_level_from_angles(math.radians(0.3), math.radians(0.5))
        px = np.column_stack([rng.uniform(0, 1000, 60), rng.uniform(0, 600, 60), np.ones(60)])
        X = 10.0 * px @ np.linalg.inv(K).T  # points of a 1000x600 px image, 10 m away
        ends = [X, X + (500.0 / f) * R[:, 1]]  # vertical segments of about 50 px at every f
        uv = [(K @ E.T).T for E in ends]
        segs = np.hstack([uv[0][:, :2] / uv[0][:, 2:], uv[1][:, :2] / uv[1][:, 2:]])
        segs += rng.normal(0, 1e-3, segs.shape)
        rays = lift_segments(segs, K)
        w = (rays.lengths_px / rays.lengths_px.max()) ** 2
        Rr, cov, _ = refine_rotation(R, rays, np.ones(60, int), w, np.array([1]), huber=0.01)
        stds[f] = angle_stds(Rr, cov)[0]
    assert 300.0 < stds[1e8] / stds[1e5] < 3000.0, stds  # 1000 for a std growing as f


def test_refine_rotation_stops_where_the_huber_objective_is_flat():
    # QA (session 30): IRLS weights (huber / |r|)^2 instead of huber / |r| passed every test (0.06 deg on KITTI);
    # at the returned rotation the gradient of sum w rho_huber(n . R e_j / s), s held there, vanishes (2e-9 here;
    # 4e-4 with the squared weights), with 8 segments given the wrong direction
    rng = np.random.default_rng(21)
    p, r, y = np.radians([2.0, -1.0, 3.0])
    segs, axis = manhattan_segments(rng, p, r, y, noise_px=0.3, n_outliers=0)
    rays = lift_segments(segs, K_KITTI)
    labels = axis.copy()
    labels[np.nonzero(axis == 0)[0][:8]] = 1
    w = (rays.lengths_px / rays.lengths_px.max()) ** 2
    h = 0.004
    R0 = exp_so3(np.radians([0.5, -0.3, 0.4])) @ R_cam_level_from_angles(p, r, y)
    R, _, _ = refine_rotation(R0, rays, labels, w, np.array([0, 1, 2]), h, iterations=60)
    use = labels >= 0
    n, m, j, w0 = rays.normals[use], rays.mids[use], labels[use], w[use]
    s = np.sqrt(1 - np.einsum("ij,ij->i", m, R[:, j].T) ** 2)

    def objective(dw):
        res = np.einsum("ij,ij->i", n, (R @ exp_so3(dw))[:, j].T) / s
        a = np.abs(res)
        return float(np.sum(w0 * np.where(a <= h, 0.5 * res * res, h * a - 0.5 * h * h)))

    assert (np.abs(np.einsum("ij,ij->i", n, R[:, j].T) / s) > h).sum() > 8  # the Huber tails are in play
    grad = [(objective(1e-7 * e) - objective(-1e-7 * e)) / 2e-7 for e in np.eye(3)]
    assert np.linalg.norm(grad) < 1e-7, grad


def test_a_completed_vertical_that_fits_worse_is_not_kept():
    # estimate_manhattan(complete_vertical=True) keeps the searched frame only where both its vertical and forward
    # directions are supported *and* its MSAC cost on all segments is lower. Here 10 short segments meet at a point
    # orthogonal to the forward direction but turned 8 deg about it from the lateral family's true vertical: a
    # frame with that vertical supports both (checked below), yet its lateral direction then misses the 40 lateral
    # segments, so it fits worse (2.1 times the cost) and the frame RANSAC found, without a vertical, stays.
    rng = np.random.default_rng(0)
    roll = math.radians(1.0)
    segs, _ = manhattan_segments(rng, 0.0, roll, 0.0, per_axis=(40, 0, 40), noise_px=0.3, n_outliers=10)
    tilted, _ = manhattan_segments(rng, 0.0, roll + math.radians(8.0), 0.0, per_axis=(0, 10, 0), noise_px=0.3)
    rays = lift_segments(np.vstack([segs, tilted]), K_KITTI)
    options = {"fit_lateral": False, "min_hypotheses": 512, "max_hypotheses": 512}
    fit = estimate_manhattan(rays, np.random.default_rng(0), complete_vertical=True, **options)
    assert list(fit.supported) == [True, False, True] and not fit.vertical_completed
    plain = estimate_manhattan(rays, np.random.default_rng(0), complete_vertical=False, **options)
    np.testing.assert_array_equal(fit.R_cam_manhattan, plain.R_cam_manhattan)
    # the frame with the tilted family's vertical: supported in both directions, and a higher MSAC cost
    tilted_frame = R_cam_level_from_angles(0.0, roll + math.radians(8.0))
    labels, cost = _labels_and_msac_cost(tilted_frame, rays)
    counts = np.bincount(labels[labels >= 0], minlength=3)
    assert counts[1] >= 10 and counts[2] >= 30
    assert cost > 1.5 * _labels_and_msac_cost(fit.R_cam_manhattan, rays)[1]


def _labels_and_msac_cost(R, rays):
    """A frame's segment labels and its MSAC cost, worked from estimate_manhattan's documented defaults.

    Thresholds ``inlier_px / L`` (2 px) clipped to [sin 0.5 deg, sin 3 deg], weights ``(L / L_max)^2``.
    """
    L = rays.lengths_px
    thresholds = np.clip(2.0 / L, np.sin(np.radians(0.5)), np.sin(np.radians(3.0)))
    labels, res = assign(R, rays, thresholds)
    return labels, float(np.minimum(res**2, thresholds**2) @ ((L / L.max()) ** 2))


def _rays_with_residuals(rng, R, labels, sigma):
    """Rays of segments of the directions ``R[:, labels]`` whose residual under their direction is ``sigma`` z.

    Each interpretation-plane normal is turned, towards its direction ``d``, off the exact one (through the
    midpoint ray ``m`` and ``d``) so that ``n . d / |m x d|`` (the residual of :func:`refine_rotation` and
    :func:`refine_direction`) is exactly ``sigma`` times a standard normal draw: the noise model those fits assume.
    """
    from geomono.vanishing import SegmentRays

    mids = np.column_stack([rng.normal(0, 0.3, (len(labels), 2)), np.ones(len(labels))])
    mids /= np.linalg.norm(mids, axis=1, keepdims=True)
    d = R[:, labels].T
    n = np.cross(mids, d)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sin_e = sigma * rng.normal(size=len(labels)) * np.sqrt(1 - np.einsum("ij,ij->i", mids, d) ** 2)
    normals = np.sqrt(1 - sin_e**2)[:, None] * n + sin_e[:, None] * d
    return SegmentRays(normals, mids, np.full(len(labels), 100.0))


def test_refine_rotations_residual_variance_counts_its_three_degrees_of_freedom():
    # A least-squares fit of 3 rotation parameters to n residuals of variance sigma^2 leaves a residual sum whose
    # mean is (n - 3) sigma^2: its variance estimate is unbiased only over n - 3 degrees of freedom. With 6 segments
    # of two directions, sigma^2 over 1000 draws is 1.04 of the truth (standard error 0.026); over n - 2 it would
    # be 0.75, over n 0.5.
    R = R_cam_level_from_angles(*np.radians([2.0, -3.0, 10.0]))
    rng = np.random.default_rng(0)
    labels = np.array([1, 1, 1, 2, 2, 2])
    sigma = 1e-3
    s2 = []
    for _ in range(1000):
        rays = _rays_with_residuals(rng, R, labels, sigma)
        _, _, s = refine_rotation(R, rays, labels, np.ones(6), np.array([1, 2]), huber=1.0)  # least squares
        s2.append(s * s)
    assert np.mean(s2) / sigma**2 == pytest.approx(1.0, abs=0.12)


def test_refine_directions_covariance_is_the_scatter_of_few_segments():
    # The covariance of a direction fitted to 5 segments (2 parameters, 3 degrees of freedom left) predicts the
    # scatter of the fitted direction over noise draws: mean trace of cov against the mean squared error, 1.06 here
    # over 1000 draws; a residual variance over n - 3 degrees of freedom would give 1.5, over n 0.6.
    R = R_cam_level_from_angles(*np.radians([2.0, -3.0, 10.0]))
    rng = np.random.default_rng(0)
    labels = np.ones(5, dtype=int)
    traces, errors = [], []
    for _ in range(1000):
        rays = _rays_with_residuals(rng, R, labels, 1e-3)
        d, cov = refine_direction(R[:, 1], rays, np.ones(5, dtype=bool), np.ones(5))
        traces.append(np.trace(cov))
        errors.append(np.sum((d - R[:, 1]) ** 2))
    assert np.mean(traces) / np.mean(errors) == pytest.approx(1.0, abs=0.2)


def _family(rng, roll, axis, count, length_px):
    """``count`` segments of one direction of the frame ``R_cam_level_from_angles(0, roll)``, ``length_px`` long."""
    per_axis = [0, 0, 0]
    per_axis[axis] = count
    segs, _ = manhattan_segments(rng, 0.0, roll, 0.0, per_axis=tuple(per_axis), noise_px=0.0, n_outliers=0)
    mid, d = (segs[:, :2] + segs[:, 2:]) / 2, segs[:, 2:] - segs[:, :2]
    half = d / np.linalg.norm(d, axis=1, keepdims=True) * length_px / 2  # on the same line: through the same point
    return np.hstack([mid - half, mid + half]) + rng.normal(0, 0.2, segs.shape)


def test_a_completed_frame_that_fits_better_without_a_supported_vertical_is_not_kept():
    # The other half of the completion's rule: both directions supported. RANSAC (its cost weighted by L) takes
    # 8 short segments 8 deg off the lateral for the lateral direction; the true frame fits all segments better by
    # the final MSAC cost (weights L^2: 0.66 of it), and its vertical has 6 segments, but they make 3.7 % of the
    # inlier length, under min_vp_support's 5 %: not supported, so that frame is not kept.
    rng = np.random.default_rng(0)
    roll = math.radians(1.0)
    forward, _ = manhattan_segments(rng, 0.0, roll, 0.0, per_axis=(0, 0, 40), noise_px=0.2, n_outliers=0)
    segs = [forward, _family(rng, roll, 0, 10, 150.0), _family(rng, roll, 1, 6, 25.0)]
    segs.append(_family(rng, roll + math.radians(8.0), 0, 8, 40.0))
    rays = lift_segments(np.vstack(segs), K_KITTI)
    options = {"fit_lateral": False, "min_hypotheses": 512, "max_hypotheses": 512}
    fit = estimate_manhattan(rays, np.random.default_rng(0), complete_vertical=True, **options)
    assert list(fit.supported) == [True, False, True] and not fit.vertical_completed
    plain = estimate_manhattan(rays, np.random.default_rng(0), complete_vertical=False, **options)
    np.testing.assert_array_equal(fit.R_cam_manhattan, plain.R_cam_manhattan)
    L = rays.lengths_px
    labels, cost = _labels_and_msac_cost(R_cam_level_from_angles(0.0, roll), rays)
    assert np.sum(labels == 1) == 6 and L[labels == 1].sum() < 0.05 * L[labels >= 0].sum()
    assert cost < 0.8 * _labels_and_msac_cost(fit.R_cam_manhattan, rays)[1]


def test_restarts_keep_the_start_of_lowest_refined_cost():
    """restarts=N runs N RANSACs on generators spawned from the seed and keeps the best fit after refinement."""
    from geomono.vanishing import assign

    rng = np.random.default_rng(11)
    segs, _ = manhattan_segments(rng, *np.radians([1.0, -2.0, 4.0]), per_axis=(8, 8, 30), n_outliers=120)
    rays = lift_segments(segs, K_KITTI)
    L = rays.lengths_px
    thresholds = np.clip(2.0 / L, np.sin(np.radians(0.5)), np.sin(np.radians(3.0)))  # the defaults' thresholds

    def cost(fit):  # the MSAC cost on every segment, weights (L / L_max)^2
        _, residuals = assign(fit.R_cam_manhattan, rays, thresholds)
        return float(np.minimum(residuals**2, thresholds**2) @ (L / L.max()) ** 2)

    starts = [
        estimate_manhattan(rays, g, max_hypotheses=32, min_hypotheses=32) for g in np.random.default_rng(3).spawn(4)
    ]
    costs = [cost(f) for f in starts]
    assert len({round(c, 9) for c in costs}) > 1  # the starts differ, so the choice is a real one
    kept = estimate_manhattan(rays, np.random.default_rng(3), max_hypotheses=32, min_hypotheses=32, restarts=4)
    np.testing.assert_array_equal(kept.R_cam_manhattan, starts[int(np.argmin(costs))].R_cam_manhattan)
    assert kept.n_hypotheses == sum(f.n_hypotheses for f in starts) == 128
    # one restart is the generator itself: the result of no restarts
    one = estimate_manhattan(rays, np.random.default_rng(3), max_hypotheses=32, min_hypotheses=32, restarts=1)
    plain = estimate_manhattan(rays, np.random.default_rng(3), max_hypotheses=32, min_hypotheses=32)
    np.testing.assert_array_equal(one.R_cam_manhattan, plain.R_cam_manhattan)
    with pytest.raises(ValueError, match="restarts must be an integer >= 1"):
        estimate_manhattan(rays, np.random.default_rng(3), restarts=0)


def test_restarts_report_the_other_starts_frames():
    """``other_frames``: the refined frame and supported directions of every start but the kept one."""
    rng = np.random.default_rng(11)
    segs, _ = manhattan_segments(rng, *np.radians([1.0, -2.0, 4.0]), per_axis=(8, 8, 30), n_outliers=120)
    rays = lift_segments(segs, K_KITTI)
    opts = {"max_hypotheses": 32, "min_hypotheses": 32}
    starts = [estimate_manhattan(rays, g, **opts) for g in np.random.default_rng(3).spawn(4)]
    kept = estimate_manhattan(rays, np.random.default_rng(3), restarts=4, **opts)
    assert len(kept.other_frames) == 3
    rest = [s for s in starts if not np.array_equal(s.R_cam_manhattan, kept.R_cam_manhattan)]
    assert len(rest) == 3  # the starts differ (test_restarts_keep_the_start_of_lowest_refined_cost)
    for (R, supported), start in zip(kept.other_frames, rest):
        np.testing.assert_array_equal(R, start.R_cam_manhattan)
        np.testing.assert_array_equal(supported, start.supported)
    assert estimate_manhattan(rays, np.random.default_rng(3), **opts).other_frames == ()
