import json
import math

import numpy as np
import pytest

from calib.calibration import CalibrateConfig, calibrate
from calib.estimates import estimates_from_records, read_estimates_jsonl
from calib.fit import FitConfig, associate, fit_mount, held_out_residuals, robust_location
from calib.odometry import Poses
from calib.reference import R_batch_from_angles
from calib.report import residual_stats
from calib.simulate import DriveConfig, simulate_drive
from geomono.errors import InputError, PosesError
from geomono.rotation import rot_y

DEG = math.pi / 180


def _mount_error_deg(result, cfg):
    f = result.mount_fit
    return abs(math.degrees(f.pitch_rad) - cfg.mount_pitch_deg), abs(math.degrees(f.roll_rad) - cfg.mount_roll_deg)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("method", ["huber", "tukey", "median"])
def test_robust_fit_recovers_the_mount_within_0_05_deg(seed, method):
    # 600 frames, 0.2 deg noise, 10 % one-sided outliers (+2..6 deg pitch, -1..4 deg roll), 5 % invalid, heading
    # through 450 deg.
    drive = simulate_drive(DriveConfig(), seed=seed)
    result = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit=FitConfig(method=method)))
    dp, dr = _mount_error_deg(result, drive.config)
    assert dp < 0.05 and dr < 0.05, (dp, dr)


@pytest.mark.parametrize("method", ["huber", "tukey", "median"])
def test_the_reported_mount_std_is_honest_over_twenty_drives(method):
    # audit (session 33): "the error within 4 sigma + 0.01 deg" held for any std at these 0.003-0.013 deg errors (0
    # too). Over 20 simulated drives the median |error| / std of a calibrated std is 0.674 (half-normal); it read
    # 0.49-0.92 per method and angle when written, so a std 2x too small or too large leaves [0.4, 1.1]
    z = []
    for seed in range(20):
        drive = simulate_drive(DriveConfig(), seed=seed)
        f = calibrate(
            drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit=FitConfig(method=method))
        ).mount_fit
        c = drive.config
        z.append(
            [
                (f.pitch_rad - math.radians(c.mount_pitch_deg)) / f.pitch_std_rad,
                (f.roll_rad - math.radians(c.mount_roll_deg)) / f.roll_std_rad,
            ]
        )
    z = np.abs(np.array(z))
    assert np.all((np.median(z, axis=0) > 0.4) & (np.median(z, axis=0) < 1.1)), np.median(z, axis=0)
    assert z.max() < 4.0


def test_plain_mean_is_pulled_by_the_outliers():
    drive = simulate_drive(DriveConfig(), seed=0)
    robust = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit=FitConfig(method="huber")))
    mean = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit=FitConfig(method="mean")))
    assert _mount_error_deg(mean, drive.config)[0] > 2 * _mount_error_deg(robust, drive.config)[0]
    assert _mount_error_deg(mean, drive.config)[0] > 0.05


def test_residuals_shrink_after_the_fit_and_match_the_noise():
    drive = simulate_drive(DriveConfig(outlier_fraction=0.0, invalid_fraction=0.0, noise_deg=0.15), seed=5)
    r = calibrate(drive.estimates, drive.poses, drive.times_s)
    p_after, r_after = r.stats_after
    p_before, r_before = r.stats_before
    assert math.degrees(p_after.rmse_rad) == pytest.approx(0.15, rel=0.15)
    assert math.degrees(r_after.rmse_rad) == pytest.approx(0.15, rel=0.15)
    assert p_before.rmse_rad > 4 * p_after.rmse_rad
    # The estimates carry std = 0.15 deg: z RMS near 1.
    assert p_after.z_rms == pytest.approx(1.0, abs=0.15)
    d = r.to_dict()
    assert d["pitch_rmse_deg"] == pytest.approx(math.degrees(p_after.rmse_rad))
    assert d["roll_rmse_deg"] == pytest.approx(math.degrees(r_after.rmse_rad))
    assert d["target_met"] is True  # 0.15 deg noise < 0.2 deg target


def test_time_offset_is_recovered():
    cfg = DriveConfig(time_offset_s=0.07, body_pitch_amp_deg=2.0, noise_deg=0.1)
    drive = simulate_drive(cfg, seed=1)
    r = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit_time_offset_max_s=0.3))
    assert abs(r.time_offset.offset_s - 0.07) < 0.015
    dp, dr = _mount_error_deg(r, cfg)
    assert dp < 0.05 and dr < 0.05
    # Without the offset the residuals are larger.
    r0 = calibrate(drive.estimates, drive.poses, drive.times_s)
    assert r.stats_after[0].median_abs_rad < r0.stats_after[0].median_abs_rad


def test_the_offset_search_covers_its_whole_range_around_the_fixed_offset():
    from calib.fit import fit_time_offset

    # QA (session 23): a range under one grid step (20 ms at 10 Hz) searched nothing and returned 0; the part of a
    # range past its last whole step was never searched
    for true_s, max_s in ((0.012, 0.015), (0.048, 0.05)):
        cfg = DriveConfig(
            time_offset_s=true_s, body_pitch_amp_deg=3.0, noise_deg=0.02, outlier_fraction=0.0, invalid_fraction=0.0
        )
        drive = simulate_drive(cfg, seed=3)
        t = fit_time_offset(drive.estimates, drive.poses, drive.times_s, max_s)
        assert t.grid_s[0] == pytest.approx(-max_s) and t.grid_s[-1] == pytest.approx(max_s)
        assert abs(t.offset_s - true_s) < 0.004, (true_s, t.offset_s)
    # a fixed offset and a search: the search is around it (the fixed one was dropped, the search centred on 0)
    cfg = DriveConfig(time_offset_s=0.5, body_pitch_amp_deg=2.0, noise_deg=0.1, outlier_fraction=0.0)
    drive = simulate_drive(cfg, seed=1)
    r = calibrate(
        drive.estimates, drive.poses, drive.times_s, CalibrateConfig(time_offset_s=0.45, fit_time_offset_max_s=0.1)
    )
    assert abs(r.time_offset.offset_s - 0.5) < 0.015 and r.association.time_offset_s == r.time_offset.offset_s


def test_frames_past_the_poses_are_refused_only_where_their_pose_line_is_used():
    n = 10
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n)
    poses, times = Poses(T), np.arange(n) * 0.1
    # a `geomono run` over a video longer than the poses: frames 10-12 lie past the last pose's time (0.9 s)
    recs = [
        {"frame": f"{i:06d}", "index": i, "t_s": i * 0.1, "valid": True, "pitch_deg": 0.0, "roll_deg": 0.0}
        for i in range(13)
    ]
    a = associate(estimates_from_records(recs), poses, times, "time")  # raised a PosesError before (QA, session 23)
    assert len(a.rows) == 10 and a.n_out_of_range == 3
    with pytest.raises(PosesError, match="frame 000012 of the estimates needs line 13"):
        associate(estimates_from_records(recs), poses, times, "index")  # there, the pose line is the match
    del recs[11]["t_s"]  # matched by its pose line's time: refused in time mode too
    with pytest.raises(PosesError, match="frame 000011 of the estimates needs line 12"):
        associate(estimates_from_records(recs), poses, times, "time")
    for r in recs[10:]:
        r["valid"] = False  # frames that are not matched at all: nothing to refuse
    assert len(associate(estimates_from_records(recs), poses, None, "index").rows) == 10


def test_held_out_fits_weigh_as_the_fit_of_all_frames_does():
    # QA (session 23): one frame without a std makes the fit unweighted, but the fit without that frame (its
    # held-out residual) was weighted
    from calib.fit import residuals

    rng = np.random.default_rng(0)
    n = 40
    R = np.tile(np.eye(3), (n, 1, 1))
    std = np.where(np.arange(n) < 20, 0.05, 2.0) * DEG
    pitch = np.where(np.arange(n) < 20, 0.0, 1.5 * DEG) + rng.normal(0, 1e-4, n)
    roll = np.zeros(n)
    sp = std.copy()
    sp[0] = np.nan
    cfg = FitConfig(method="mean", use_std=True)
    assert not fit_mount(R, pitch, roll, cfg, sp, std).weighted
    held, _ = held_out_residuals(R, pitch, roll, cfg, pitch_std_rad=sp, roll_std_rad=std)
    keep = np.arange(n) != 0
    unweighted = fit_mount(R[keep], pitch[keep], roll[keep], FitConfig(method="mean"))
    assert held[0] == pytest.approx(residuals(R[:1], pitch[:1], roll[:1], unweighted.pitch_rad, 0.0)[0][0], abs=1e-9)
    assert fit_mount(R[keep], pitch[keep], roll[keep], cfg, sp[keep], std[keep]).weighted


def test_robust_location():
    rng = np.random.default_rng(0)
    x = rng.normal(0.5, 0.1, 2000)
    for method in ("huber", "tukey", "median", "mean"):
        loc = robust_location(x, method)
        assert loc.value_rad == pytest.approx(0.5, abs=0.01)
        assert loc.std_rad == pytest.approx(0.1 / math.sqrt(2000) * (1.25 if method == "median" else 1.0), rel=0.15)
    y = np.concatenate([x, np.full(200, 5.0)])  # 9 % gross outliers on one side
    assert robust_location(y, "mean").value_rad > 0.9
    assert robust_location(y, "huber").value_rad == pytest.approx(0.5, abs=0.03)
    assert robust_location(y, "tukey").value_rad == pytest.approx(0.5, abs=0.01)
    assert robust_location(y, "tukey").weights[-1] == 0.0
    with pytest.raises(ValueError):
        robust_location(x, "trimmed")


def test_the_huber_location_solves_its_estimating_equation():
    # QA (session 30): IRLS weights (c / |r|)^2 instead of c / |r| (0.09 deg off with 20 % outliers) and a stop at
    # 1e-3 rad passed every test; here the location is the root of sum psi((x - mu) / s) = 0, psi = clip(u, -k, k),
    # with s the samples' MAD scale (1.4826 median |x - median|), found by bisection
    # (k written out here: the code's own constant passed k = 1 and k = 2 too, a review, session 34)
    from scipy.optimize import brentq

    rng = np.random.default_rng(11)
    x = np.concatenate([rng.normal(0.5, 0.1, 200), rng.normal(2.0, 0.3, 50)])
    s = 1.4826 * np.median(np.abs(x - np.median(x)))
    mu = brentq(lambda m: np.sum(np.clip((x - m) / s, -1.345, 1.345)), -1.0, 3.0, xtol=1e-14)
    assert robust_location(x, "huber").value_rad == pytest.approx(mu, abs=1e-9)


def test_the_tukey_location_solves_its_estimating_equation():
    # Tukey's biweight psi(u) = u (1 - (u / c)^2)^2 for |u| <= c, else 0, c = 4.685 (Beaton and Tukey 1974), u in
    # units of the MAD scale; its root next to the bulk of the samples (a review, session 34: c = 6, 8 or 20 and the
    # weight (1 - q) instead of (1 - q)^2 passed every test)
    from scipy.optimize import brentq

    rng = np.random.default_rng(11)
    x = np.concatenate([rng.normal(0.5, 0.1, 200), rng.normal(1.2, 0.3, 50)])
    s = 1.4826 * np.median(np.abs(x - np.median(x)))

    def psi_sum(m):
        u = (x - m) / s
        return np.sum(np.where(np.abs(u) <= 4.685, u * (1 - (u / 4.685) ** 2) ** 2, 0.0))

    mu = brentq(psi_sum, 0.3, 0.8, xtol=1e-14)
    assert robust_location(x, "tukey").value_rad == pytest.approx(mu, abs=1e-9)
    assert abs(mu - robust_location(x, "huber").value_rad) > 1e-3  # the two estimating equations differ here


@pytest.mark.parametrize("method", ["huber", "tukey"])
def test_robust_standard_errors_are_the_m_estimators_asymptotic_ones(method):
    # QA (session 30): a wrong derivative of Tukey's psi (0.85 of the std) passed the 15 % tolerance above. Huber's
    # k = 1.345 and Tukey's c = 4.685 are the constants of 95 % asymptotic efficiency at the normal (Huber 1981;
    # Beaton and Tukey 1974): the standard error is sigma / sqrt(0.95 n)
    rng = np.random.default_rng(3)
    n, sigma = 20000, 0.1
    loc = robust_location(rng.normal(0.5, sigma, n), method)
    assert loc.std_rad == pytest.approx(sigma / math.sqrt(0.95 * n), rel=0.03)


@pytest.mark.parametrize("method", ["huber", "tukey", "mean"])
def test_weighted_location_reports_the_spread_it_has(method):
    # QA (session 13): with inverse-variance weights the standard error ignored them (the unweighted one,
    # 2.5x the weighted estimate's spread). Half the samples 10x more precise than the others.
    rng = np.random.default_rng(7)
    sd = np.where(np.arange(200) % 2 == 0, 0.05, 0.5)
    draws = [robust_location(rng.normal(0.3, sd), method, 1.0 / sd**2) for _ in range(400)]
    spread = np.std([d.value_rad for d in draws])
    assert spread == pytest.approx(1.0 / math.sqrt(np.sum(1.0 / sd**2)), rel=0.15)
    assert np.median([d.std_rad for d in draws]) == pytest.approx(spread, rel=0.2)
    # relative weights (scaled by 100) give the same standard error
    x = rng.normal(0.3, sd)
    a, b = robust_location(x, method, 1.0 / sd**2), robust_location(x, method, 100.0 / sd**2)
    assert a.std_rad == pytest.approx(b.std_rad, rel=1e-6) and a.value_rad == pytest.approx(b.value_rad, abs=1e-12)


def test_weights_follow_the_errors_through_the_turns_of_the_drive():
    # QA (session 23): the implied mount's pitch was weighted by the estimate's pitch std, but after a 90 degree
    # turn it carries the estimate's roll error: with a precise pitch and a poor roll on half the frames, the
    # weighted fit was worse than no weights (0.075 against 0.055 deg rms over 30 seeds)
    from calib.fit import implied_mount_variances
    from calib.reference import implied_mount, reference_attitude

    cfg = DriveConfig(n_frames=600, outlier_fraction=0.0, invalid_fraction=0.0)
    d = simulate_drive(cfg, seed=0)
    R, n = d.poses.R_0_i, len(d.poses.R_0_i)
    heading = reference_attitude(R, 0.0, 0.0).yaw_rad
    assert np.ptp(np.unwrap(heading)) > math.radians(360)  # the drive turns all the way round
    sp = np.where(np.arange(n) % 2 == 0, 0.05, 1.0) * DEG
    sr = np.where(np.arange(n) % 2 == 0, 2.0, 1.0) * DEG
    # the variances are the first-order ones: against the spread of the implied mount over many draws
    rng = np.random.default_rng(1)
    draws = [
        implied_mount(R, d.true_pitch_rad + rng.normal(0, sp), d.true_roll_rad + rng.normal(0, sr)) for _ in range(400)
    ]
    var_p, var_r = implied_mount_variances(R, d.true_pitch_rad, d.true_roll_rad, sp, sr)
    assert np.var([x[0] for x in draws], axis=0) == pytest.approx(var_p, rel=0.25)
    assert np.var([x[1] for x in draws], axis=0) == pytest.approx(var_r, rel=0.25)
    errors = {True: [], False: []}
    for seed in range(30):
        rng = np.random.default_rng(seed)
        p, r = d.true_pitch_rad + rng.normal(0, sp), d.true_roll_rad + rng.normal(0, sr)
        for use_std in errors:
            f = fit_mount(R, p, r, FitConfig("huber", use_std=use_std), sp, sr)
            errors[use_std].append(
                math.hypot(f.pitch_rad - cfg.mount_pitch_deg * DEG, f.roll_rad - cfg.mount_roll_deg * DEG)
            )
    rms = {k: math.sqrt(np.mean(np.square(v))) for k, v in errors.items()}
    assert rms[True] < 0.6 * rms[False], rms


def test_held_out_residuals_use_the_same_stds_as_the_fit():
    drive = simulate_drive(DriveConfig(n_frames=12, invalid_fraction=0.0, outlier_fraction=0.0), seed=4)
    a = associate(drive.estimates, drive.poses)
    P, R = drive.estimates.pitch_rad[a.rows], drive.estimates.roll_rad[a.rows]
    sp = np.where(np.arange(len(P)) % 2 == 0, 0.05, 0.5) * DEG
    cfg = FitConfig(use_std=True)
    rp, _ = held_out_residuals(a.R_0_i, P, R, cfg, pitch_std_rad=sp, roll_std_rad=sp)
    from calib.fit import residuals

    keep = np.arange(len(P)) != 3
    f = fit_mount(a.R_0_i[keep], P[keep], R[keep], cfg, sp[keep], sp[keep])
    assert rp[3] == pytest.approx(residuals(a.R_0_i[3:4], P[3:4], R[3:4], f.pitch_rad, f.roll_rad)[0][0], abs=1e-15)
    unweighted, _ = held_out_residuals(a.R_0_i, P, R, cfg)
    assert not np.allclose(rp, unweighted)


def test_fit_is_exact_on_noiseless_estimates_with_any_heading():
    rng = np.random.default_rng(3)
    heading = rng.uniform(-math.pi, math.pi, 30)
    R_0_i = np.stack([rot_y(h) for h in heading])
    R_m = R_batch_from_angles(np.array([0.9 * DEG]), np.array([-0.4 * DEG]))[0]
    from calib.reference import angles_from_R_batch

    p, r, _ = angles_from_R_batch(np.transpose(R_0_i, (0, 2, 1)) @ R_m)
    for method in ("huber", "tukey", "median", "mean"):
        f = fit_mount(R_0_i, p, r, FitConfig(method=method))
        assert f.pitch_rad == pytest.approx(0.9 * DEG, abs=1e-12)
        assert f.roll_rad == pytest.approx(-0.4 * DEG, abs=1e-12)


def test_held_out_residuals_are_not_flattering():
    drive = simulate_drive(DriveConfig(n_frames=12, invalid_fraction=0.0, outlier_fraction=0.0), seed=2)
    a = associate(drive.estimates, drive.poses)
    P, R = drive.estimates.pitch_rad[a.rows], drive.estimates.roll_rad[a.rows]
    f = fit_mount(a.R_0_i, P, R)
    from calib.fit import residuals

    rp_in, _ = residuals(a.R_0_i, P, R, f.pitch_rad, f.roll_rad)
    rp_out, _ = held_out_residuals(a.R_0_i, P, R)
    assert np.sqrt(np.mean(rp_out**2)) > np.sqrt(np.mean(rp_in**2))


def test_held_out_residuals_in_folds_are_those_of_fits_without_each_block():
    # more frames than max_leave_one_out: contiguous blocks held out in turn (the drives of 600 frames take this
    # branch; only leave-one-out was tested, a review, session 34)
    from calib.fit import residuals

    drive = simulate_drive(DriveConfig(n_frames=12, invalid_fraction=0.0, outlier_fraction=0.0), seed=2)
    a = associate(drive.estimates, drive.poses)
    P, R = drive.estimates.pitch_rad[a.rows], drive.estimates.roll_rad[a.rows]
    rp, rr = held_out_residuals(a.R_0_i, P, R, max_leave_one_out=5, folds=3)
    n = len(P)
    for block in np.array_split(np.arange(n), 3):
        keep = ~np.isin(np.arange(n), block)
        f = fit_mount(a.R_0_i[keep], P[keep], R[keep])
        p, r = residuals(a.R_0_i[block], P[block], R[block], f.pitch_rad, f.roll_rad)
        np.testing.assert_allclose(rp[block], p, atol=1e-15)
        np.testing.assert_allclose(rr[block], r, atol=1e-15)
    assert not np.allclose(rp, held_out_residuals(a.R_0_i, P, R)[0])  # the blocks are not leave-one-out


# ------------------------------------------------------------------------------------------ association
def _records(frames, **kw):
    return [{"frame": f, "valid": True, "pitch_deg": 1.0, "roll_deg": 0.0, **kw} for f in frames]


def _poses(n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n) * 1.0
    return Poses(T, None)


def test_association_by_index_and_its_errors():
    est = estimates_from_records(_records(["000002", "000005", "000007"]))
    a = associate(est, _poses(10))
    assert a.x.tolist() == [2.0, 5.0, 7.0] and a.distance_m.tolist() == [2.0, 5.0, 7.0]
    with pytest.raises(PosesError, match="000012.*line 13"):
        associate(estimates_from_records(_records(["000001", "000012"])), _poses(10))
    with pytest.raises(InputError, match="names no pose index"):
        associate(estimates_from_records(_records(["left"])), _poses(10))
    with pytest.raises(InputError, match="times"):
        associate(est, _poses(10), None, "time")
    with pytest.raises(PosesError, match="has 9 lines"):
        associate(est, _poses(10), np.arange(9) * 0.1)
    # by time, a record with neither t_s nor a pose index has no time at all (it counted as out of the range)
    timeless = estimates_from_records(_records(["000002"], t_s=0.2) + _records(["snapshot"]))
    with pytest.raises(InputError, match="'snapshot' has no time"):
        associate(timeless, _poses(10), np.arange(10) * 0.1, "time")


def test_association_by_time_uses_t_s_and_drops_frames_outside():
    recs = _records(["a", "b", "c"])
    for rec, t in zip(recs, [0.25, 0.55, 3.0]):
        rec["t_s"] = t
    est = estimates_from_records(recs)
    a = associate(est, _poses(10), np.arange(10) * 0.1, "time", time_offset_s=0.05)
    assert a.rows.tolist() == [0, 1] and a.n_out_of_range == 1
    np.testing.assert_allclose(a.distance_m, [3.0, 6.0])


def test_association_by_time_refuses_times_that_do_not_increase_and_a_range_as_long_as_the_drive():
    # QA (session 27): all-equal times matched every estimate to the first pose without a word; a search range
    # wider than the drive said "got 0" valid frames inside the poses' times, where all were inside
    recs = _records(["000001", "000002", "000003"])
    est = estimates_from_records(recs)
    with pytest.raises(
        InputError, match=r"t.txt: association .* increasing times; line 2 reads 5 s after 5 s on line 1"
    ):
        associate(est, _poses(10), np.full(10, 5.0), "time", times_name="t.txt")
    assert associate(est, _poses(10), np.full(10, 5.0), "index").rows.tolist() == [0, 1, 2]  # times unused
    drive = simulate_drive(DriveConfig(), seed=1)
    with pytest.raises(InputError, match=r"at every offset within \+-1e\+06 s, got 0 \(the range is as long as"):
        calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit_time_offset_max_s=1e6))


def test_estimates_jsonl_errors(tmp_path):
    p = tmp_path / "e.jsonl"
    p.write_text('{"frame": "000001", "pitch_deg": 1, "roll_deg": 0}\nnot json\n')
    with pytest.raises(InputError, match=r"e.jsonl:2:"):
        read_estimates_jsonl(p)
    p.write_text('{"frame": "000001", "pitch_deg": 1, "roll_deg": 0}\n\n{"frame": "000001", "pitch_deg": 2}\n')
    with pytest.raises(InputError, match=r"e.jsonl:3: frame '000001' appears twice"):
        read_estimates_jsonl(p)
    p.write_text('{"frame": "000001", "pitch_deg": "high", "roll_deg": 0}\n')
    with pytest.raises(InputError, match=r"e.jsonl:1: 'pitch_deg'"):
        read_estimates_jsonl(p)
    # QA (session 36): a 400-digit integer (OverflowError), 5000 digits (ValueError) and arrays nested 100 000 deep
    # (RecursionError) were tracebacks; the last of a key given twice was taken; a null frame was one named 'None'
    for line, needle in [
        ('{"frame": "000001", "pitch_deg": 1' + "0" * 400 + ', "roll_deg": 0}', "'pitch_deg' must be a finite"),
        ('{"frame": "000001", "pitch_deg": 1' + "0" * 5000 + ', "roll_deg": 0}', "not JSON that can be read"),
        ('{"frame": "000001", "pitch_deg": ' + "[" * 100000 + "]" * 100000 + "}", "not JSON that can be read"),
        ('{"frame": "000001", "pitch_deg": 1, "roll_deg": 0, "pitch_deg": 50}', 'the key "pitch_deg" is given twice'),
        ('{"frame": "000001", "pitch_deg": 1,', "not valid JSON \\(column 36: "),  # the line is the file's
        ('{"frame": null, "pitch_deg": 1, "roll_deg": 0}', "'frame' must be a name or an integer, got null"),
    ]:
        p.write_text('{"frame": "000000", "pitch_deg": 1, "roll_deg": 0}\n' + line + "\n")
        with pytest.raises(InputError, match=rf"e.jsonl:2: {needle}"):
            read_estimates_jsonl(p)
    p.write_text('{"frame": "000001", "valid": false, "pitch_deg": null, "roll_deg": null}\n')
    est = read_estimates_jsonl(p)
    assert est.valid.tolist() == [False]
    with pytest.raises(InputError, match="no valid estimate"):
        calibrate(est, _poses(5))


def test_a_frame_number_too_long_for_a_pose_line_is_none():
    from calib.estimates import pose_index_of

    # QA (session 23): a 30-digit stem overflowed int64 (a traceback) in estimates_from_records
    assert pose_index_of("9" * 30) == -1 and pose_index_of("9" * 30, 7) == 7 and pose_index_of("000123") == 123
    est = estimates_from_records([{"frame": "9" * 30, "valid": True, "pitch_deg": 0.0, "roll_deg": 0.0}])
    assert est.pose_index[0] == -1


def test_run_records_raw_or_smoothed(tmp_path):
    p = tmp_path / "frames.jsonl"
    rec = {"frame": "000003", "index": 3, "t_s": 0.3, "valid": True, "pitch_deg": 1.0, "roll_deg": 0.5}
    rec.update({"pitch_raw_deg": 1.4, "roll_raw_deg": 0.1})
    rec.update({"pitch_std_deg": 1.0, "roll_std_deg": 2.0, "pitch_smooth_std_deg": 0.1, "roll_smooth_std_deg": 0.2})
    p.write_text(json.dumps(rec) + "\n")
    est = read_estimates_jsonl(p)
    assert math.degrees(est.pitch_rad[0]) == pytest.approx(1.0)
    # each angle with its own std (the smoothed angles carried the single-frame stds: QA, session 23)
    assert np.degrees([est.pitch_std_rad[0], est.roll_std_rad[0]]) == pytest.approx([0.1, 0.2])
    est = read_estimates_jsonl(p, raw=True)
    assert math.degrees(est.pitch_rad[0]) == pytest.approx(1.4) and math.degrees(est.roll_rad[0]) == pytest.approx(0.1)
    assert np.degrees([est.pitch_std_rad[0], est.roll_std_rad[0]]) == pytest.approx([1.0, 2.0])
    assert est.pose_index[0] == 3 and est.t_s[0] == 0.3


# ------------------------------------------------------------------------------------------ report
def test_residual_stats():
    r = np.radians([0.1, -0.2, 0.3, np.nan, -0.4])
    s = residual_stats(r, np.radians([0.1, 0.1, 0.1, 0.1, 0.1]))
    assert s.n == 4
    assert math.degrees(s.rmse_rad) == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09 + 0.16) / 4))
    assert math.degrees(s.median_abs_rad) == pytest.approx(0.25)
    assert math.degrees(s.max_abs_rad) == pytest.approx(0.4)
    assert math.degrees(s.mean_rad) == pytest.approx(-0.05)
    assert s.z_rms == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4))
    assert residual_stats(np.array([np.nan])).n == 0


def test_mount_from_poses_only():
    from calib.fit import mount_from_poses_only

    drive = simulate_drive(DriveConfig(), seed=0)
    m = mount_from_poses_only(drive.poses.R_0_i)
    assert m.reason is None and m.heading_resultant < 0.5
    assert abs(math.degrees(m.pitch_rad) - drive.config.mount_pitch_deg) < 0.05
    assert abs(math.degrees(m.roll_rad) - drive.config.mount_roll_deg) < 0.05
    straight = simulate_drive(DriveConfig(turns=0.0), seed=0)
    m = mount_from_poses_only(straight.poses.R_0_i)
    assert m.pitch_rad is None and "heading" in m.reason


def test_mount_from_poses_only_says_too_few_poses():
    from calib.fit import mount_from_poses_only

    # Two poses in opposite headings: the heading is not uniform, the reason is the count.
    R = np.stack([np.eye(3), rot_y(math.pi)])
    m = mount_from_poses_only(R)
    assert m.pitch_rad is None and m.heading_resultant < 0.8
    assert m.reason == "too few poses (2 < 3)"


def test_mount_from_real_poses_agrees_with_itself(odometry_root):
    # Sequence 06 drives the same loop both ways: the poses alone pin the mount; the first and second
    # halves of the sequence (each with a U-turn) must agree to a fraction of a degree.
    from calib.fit import mount_from_poses_only
    from calib.odometry import read_poses

    poses = read_poses(odometry_root / "poses" / "06.txt")
    full = mount_from_poses_only(poses.R_0_i)
    assert full.reason is None
    assert 0.5 < math.degrees(full.pitch_rad) < 2.0 and -3.0 < math.degrees(full.roll_rad) < -1.5
    first, second = mount_from_poses_only(poses.R_0_i[:550]), mount_from_poses_only(poses.R_0_i[550:])
    assert abs(math.degrees(first.pitch_rad - second.pitch_rad)) < 0.2
    assert abs(math.degrees(first.roll_rad - second.roll_rad)) < 0.2


@pytest.mark.parametrize(
    "records, message",
    [
        ([{"frame": "000012", "valid": "false", "pitch_deg": 50.0, "roll_deg": 0.0}],
         "'valid' must be true, false or null"),
        ([{"frame": "000012", "pitch_deg": 1.0, "roll_deg": 0.0}, {"frame": "12", "pitch_deg": 1.0, "roll_deg": 0.0}],
         "names pose line 13, as frame '000012' does"),
        ([{"frame": 12.5, "pitch_deg": 1.0, "roll_deg": 0.0}], "'frame' must be a name or an integer"),
        ([{"frame": "000012", "pitch_deg": 1.0, "roll_deg": 120.0}], "roll_deg 120 is not a camera attitude"),
        ([{"frame": "000012", "pitch_deg": 400.0, "roll_deg": 0.0}], "pitch_deg 400 is not a camera attitude"),
        ([{"frame": "000012", "pitch_deg": 1.0, "roll_deg": 0.0, "pitch_std_deg": 1e300}],
         "pitch_std_deg 1e\\+300 is not a standard deviation in degrees"),  # overflowed in the fit (s27)
        ([{"frame": "000012", "pitch_deg": 1.0, "roll_deg": 0.0, "roll_std_deg": -0.1}],
         "roll_std_deg -0.1 is not a standard deviation"),
    ],
)  # fmt: skip
def test_records_that_would_enter_the_fit_wrongly_are_refused(records, message):
    # QA (session 25): "false" (a string) counted as valid, "12" and "000012" were two frames of one pose, 12.5 named
    # pose 5, a roll of 120 deg gave a mounting file --mount refuses and 400 deg wrapped into a residual
    with pytest.raises(InputError, match=message):
        estimates_from_records(records, "e.jsonl")


def test_a_large_std_is_an_estimate_that_knows_little_not_an_error():
    # the regression audit (session 27): the learned net writes valid records with stds up to 1e8 deg
    est = estimates_from_records([{"frame": "000012", "pitch_deg": 1.0, "roll_deg": 0.0, "pitch_std_deg": 7e8}])
    assert est.valid.tolist() == [True] and math.degrees(est.pitch_std_rad[0]) == pytest.approx(7e8)


def test_a_null_valid_is_not_valid():
    # QA (session 25, the regression audit): `"valid": null` counted as invalid before the check of session 25 and
    # as valid after it
    recs = [
        {"frame": f"{i:06d}", "valid": None if i == 1 else True, "pitch_deg": 1.0, "roll_deg": 0.0} for i in range(3)
    ]
    assert estimates_from_records(recs).valid.tolist() == [True, False, True]


def test_signed_or_decimal_names_name_no_pose_line():
    from calib.estimates import pose_index_of

    assert [pose_index_of(n) for n in ("000012", "12", "frame-12", "-5", "+3", "12.5")] == [12, 12, 12, -1, -1, -1]
