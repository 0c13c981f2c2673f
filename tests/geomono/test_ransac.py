import numpy as np
import pytest

from geomono.ransac import draw_samples, ransac


class LineModel:
    """2D line through points (toy model for the generic RANSAC)."""

    min_samples = 2

    def estimate_batch(self, data, samples):
        p, q = data[samples[:, 0]], data[samples[:, 1]]
        d = q - p
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-9
        n = n / np.maximum(norm, 1e-12)[:, None]
        c = -np.sum(n * p, axis=1)
        return np.concatenate([n, c[:, None]], axis=1), ok

    def residuals_batch(self, params, data):
        return np.abs(params[:, :2] @ data.T + params[:, 2:3])


def make_data(seed):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-10, 10, 60)
    inl = np.stack([t, 0.5 * t + 2.0], axis=1) + rng.normal(0, 0.05, (60, 2))
    out = rng.uniform(-10, 10, (40, 2))
    return np.concatenate([inl, out]), np.r_[np.ones(60, bool), np.zeros(40, bool)]


def test_ransac_finds_line_and_inliers():
    data, truth = make_data(1)
    res = ransac(LineModel(), data, len(data), 0.2, np.random.default_rng(0))
    assert res.success and res.reason is None
    n = res.params[:2]
    assert abs(abs(n[1] / n[0]) - 2.0) < 0.05  # normal of y = 0.5 x + 2 is ~(0.5, -1)
    assert (res.inliers & truth).sum() >= 57 and (res.inliers & ~truth).sum() <= 3


def test_ransac_is_deterministic_given_seed():
    data, _ = make_data(2)
    a = ransac(LineModel(), data, len(data), 0.2, np.random.default_rng(5))
    b = ransac(LineModel(), data, len(data), 0.2, np.random.default_rng(5))
    np.testing.assert_array_equal(a.params, b.params)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_failure_carries_reason():
    res = ransac(LineModel(), np.zeros((1, 2)), 1, 0.1, np.random.default_rng(0))
    assert not res.success and "too few" in res.reason
    same = np.zeros((10, 2))  # every sample degenerate
    res = ransac(LineModel(), same, 10, 0.1, np.random.default_rng(0), max_hypotheses=50)
    assert not res.success and res.params is None and not res.inliers.any()
    rng = np.random.default_rng(3)
    noise = rng.uniform(-100, 100, (30, 2))
    res = ransac(LineModel(), noise, 30, 1e-6, np.random.default_rng(0), min_inliers=10)
    assert not res.success and "consensus" in res.reason


def test_draw_samples_distinct():
    s = draw_samples(np.random.default_rng(0), 30, 3, 1000)
    assert s.shape == (1000, 3) and s.min() >= 0 and s.max() < 30
    assert np.mean([len(set(r)) == 3 for r in s]) > 0.999
    p = np.r_[np.ones(10), np.zeros(20)]
    s = draw_samples(np.random.default_rng(0), 30, 2, 500, p=p / p.sum())
    assert s.max() < 10


def test_draw_samples_weighted_is_generator_choice():
    """Inverting the CDF draws exactly what ``Generator.choice(p=...)`` draws from the same stream."""
    p = np.random.default_rng(7).uniform(0.1, 3.0, 50)
    p /= p.sum()
    ours = draw_samples(np.random.default_rng(4), 50, 3, 400, p=p)
    theirs = np.random.default_rng(4).choice(50, size=(400, 3), replace=True, p=p)
    repeated = np.any(theirs[:, 1:] == theirs[:, :1], axis=1) | (theirs[:, 1] == theirs[:, 2])
    np.testing.assert_array_equal(ours[~repeated], theirs[~repeated])  # rows without a repeat are never redrawn
    assert repeated.any() and not np.array_equal(ours[repeated], theirs[repeated])


def fit_line(data, seed, model=None, **kw):
    """RANSAC of a line to ``data`` with a 0.2 threshold."""
    return ransac(model or LineModel(), data, len(data), 0.2, np.random.default_rng(seed), **kw)


def test_preview_with_everything_kept_changes_nothing():
    data, _ = make_data(3)
    idx = np.arange(0, len(data), 2)
    plain = fit_line(data, 1, max_hypotheses=200)
    kept = fit_line(data, 1, max_hypotheses=200, preview=(data[idx], idx), preview_keep=1.0)
    np.testing.assert_array_equal(plain.params, kept.params)
    assert plain.cost == kept.cost and plain.n_hypotheses == kept.n_hypotheses


def test_preview_scores_few_hypotheses_fully_and_still_finds_the_line():
    data, truth = make_data(4)
    idx = np.arange(0, len(data), 4)  # a quarter of the data for the preview
    calls = []

    class Counting(LineModel):
        def residuals_batch(self, params, d):
            calls.append((len(params), len(d)))
            return super().residuals_batch(params, d)

    res = fit_line(
        data, 0, Counting(), max_hypotheses=256, min_hypotheses=256, batch_size=128, preview=(data[idx], idx)
    )
    assert res.success and (res.inliers & truth).sum() >= 57 and (res.inliers & ~truth).sum() <= 3
    full = [b for b, n in calls if n == len(data)]
    assert full and max(full) <= 16  # 1/8 (the default preview_keep) of each 128-hypothesis batch on all the data
    assert sum(b for b, n in calls if n == len(idx)) > 200  # the rest only on the preview


def test_the_adaptive_stop_draws_what_the_inlier_ratio_needs():
    # QA (session 30): the stop with ratio^(m - 1) for ratio^m passed every test (both presets fix the count). 60 of
    # 100 points exactly on a line: the first all-inlier pair is the winner, and RANSAC then needs
    # ceil(log(1 - 0.99) / log(1 - 0.6^2)) = 11 draws in all (6 with the exponent m - 1)
    rng = np.random.default_rng(3)
    t = rng.uniform(-10, 10, 60)
    data = np.concatenate([np.stack([t, 0.5 * t + 2.0], axis=1), rng.uniform(-10, 10, (40, 2))])
    res = ransac(
        LineModel(), data, len(data), 1e-6, np.random.default_rng(0), max_hypotheses=1000, min_hypotheses=1,
        batch_size=1, confidence=0.99,
    )  # fmt: skip
    assert res.success and res.inliers[:60].all() and res.inliers.sum() == 60
    assert res.n_hypotheses == int(np.ceil(np.log(0.01) / np.log(1 - 0.6**2))) == 11


def test_weights_decide_between_two_lines_and_enter_the_msac_cost():
    # the MSAC cost is sum_i w_i min(r_i^2, t^2) (Torr & Zisserman 2000): 30 points on one line and 20 on another;
    # unweighted the first wins, with the second's points weighted 3 (60 against 30) the second does
    rng = np.random.default_rng(7)
    t = rng.uniform(-10, 10, 50)
    a = np.stack([t[:30], 0.5 * t[:30] + 2.0], axis=1)
    b = np.stack([t[30:], -1.5 * t[30:] - 4.0], axis=1)
    data = np.concatenate([a, b]) + rng.normal(0, 0.02, (50, 2))
    w = np.r_[np.ones(30), np.full(20, 3.0)]
    plain = fit_line(data, 0, max_hypotheses=500, min_hypotheses=500)
    weighted = fit_line(data, 0, max_hypotheses=500, min_hypotheses=500, weights=w)
    assert plain.inliers[:30].all() and not plain.inliers[30:].any()
    assert weighted.inliers[30:].all() and not weighted.inliers[:30].any()
    r2 = np.minimum(LineModel().residuals_batch(weighted.params[None], data)[0] ** 2, 0.2**2)
    assert weighted.cost == pytest.approx(float(r2 @ w), rel=1e-12)
