import json
import math

import cv2
import numpy as np
import pytest
from attitude_scenes import K_KITTI, SIZE_KITTI, draw_segments, manhattan_segments

from geomono.attitude import Attitude, AttitudeConfig, estimate_attitude
from geomono.camera import Intrinsics
from geomono.images import read_image
from geomono.metrics.attitude import horizon_auc, horizon_error, recovered_perturbation_error
from geomono.rectify import perturb_image
from geomono.rotation import (
    R_cam_level_from_angles,
    horizon_from_angles,
    pitch_yaw_from_vp_forward,
    vp_forward_from_angles,
)

INTR = Intrinsics.from_K(K_KITTI, *SIZE_KITTI)


@pytest.mark.parametrize("seed", range(3))
def test_drawn_scene_round_trip_through_lsd(seed):
    rng = np.random.default_rng(seed)
    p, r = np.radians(rng.normal(0, 3, 2))
    y = np.radians(rng.uniform(-20, 20))
    segs, _ = manhattan_segments(rng, p, r, y, per_axis=(40, 40, 40), noise_px=0.0, n_outliers=20)
    img = draw_segments(segs, SIZE_KITTI)
    att = estimate_attitude(img, INTR, AttitudeConfig(seed=seed))
    assert att.valid and att.reason is None and att.to_record("x", None)["roll_source"] == "vertical"
    # Stated tolerance: 0.3 degree for pitch and roll from a rendered (anti-aliased) scene.
    assert abs(math.degrees(att.pitch_rad - p)) < 0.3
    assert abs(math.degrees(att.roll_rad - r)) < 0.3
    assert abs(math.degrees(att.yaw_rad - y)) < 1.0
    assert 0 < att.pitch_std_rad < math.radians(1) and 0 < att.roll_std_rad < math.radians(1)
    np.testing.assert_allclose(att.horizon, horizon_from_angles(att.pitch_rad, att.roll_rad, K_KITTI))


def test_same_seed_same_result_and_record_is_strict():
    rng = np.random.default_rng(4)
    segs, _ = manhattan_segments(rng, 0.02, -0.01, 0.1)
    img = draw_segments(segs, SIZE_KITTI)
    a = estimate_attitude(img, INTR, AttitudeConfig(seed=3))
    b = estimate_attitude(img, INTR, AttitudeConfig(seed=3))
    assert (a.pitch_rad, a.roll_rad, a.yaw_rad) == (b.pitch_rad, b.roll_rad, b.yaw_rad)
    rec = a.to_record("x", None)
    assert set(rec) >= {"pitch_deg", "roll_deg", "yaw_deg", "pitch_std_deg", "roll_std_deg", "horizon", "vp_forward"}
    json.dumps(rec, allow_nan=False)  # strict: no NaN or infinity, here or in an invalid frame's record
    json.dumps(Attitude.invalid("no lines", time_ms=1.0).to_record("y", None), allow_nan=False)


def test_intrinsics_of_another_image_size_are_refused():
    # QA (session 30): the K of a half-size image, tagged with its size, gave a valid, confident -1.45 deg pitch for
    # a frame whose own K gives -2.38; untagged intrinsics are taken as the image's
    from geomono.images import resize

    img = draw_segments(manhattan_segments(np.random.default_rng(4), 0.02, -0.01, 0.1)[0], SIZE_KITTI)
    half = INTR.scaled(0.5)
    with pytest.raises(ValueError, match=r"intrinsics are for a 621x188 px image, this one is 1242x375"):
        estimate_attitude(img, half)
    with pytest.raises(ValueError, match="resize: the intrinsics are for a 621x188 px image"):
        resize(img, half, 0.5)
    untagged = Intrinsics(INTR.fx, INTR.fy, INTR.cx, INTR.cy)
    assert estimate_attitude(img, untagged).pitch_rad == estimate_attitude(img, INTR).pitch_rad


def test_forward_only_leaves_roll_unobserved_unless_prior():
    rng = np.random.default_rng(5)
    p, r, y = np.radians([2.0, 1.5, 3.0])
    segs, _ = manhattan_segments(rng, p, r, y, per_axis=(0, 0, 60), n_outliers=0)
    img = draw_segments(segs, SIZE_KITTI)
    att = estimate_attitude(img, INTR)
    assert not att.valid and att.roll_rad is None and "roll unobservable" in att.reason
    assert att.pitch_rad is not None and abs(math.degrees(att.pitch_rad - p)) < 0.5
    assert att.vp_forward is not None and att.to_record("f", None)["roll_deg"] is None
    with_prior = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=0.0, roll_prior_std_deg=1.0))
    assert with_prior.valid and with_prior.roll_rad == 0.0 and "prior" in with_prior.reason
    assert with_prior.roll_std_rad == pytest.approx(math.radians(1.0))


def test_vertical_only_leaves_yaw_unobserved():
    rng = np.random.default_rng(6)
    p, r = np.radians([8.0, -4.0])
    segs, _ = manhattan_segments(rng, p, r, 0.0, per_axis=(0, 60, 0), n_outliers=0)
    att = estimate_attitude(draw_segments(segs, SIZE_KITTI), INTR)
    assert att.valid and att.yaw_rad is None and "yaw unobservable" in att.reason
    assert abs(math.degrees(att.roll_rad - r)) < 0.5 and abs(math.degrees(att.pitch_rad - p)) < 1.0


def test_with_a_vertical_the_pitch_does_not_hang_on_the_roll():
    # QA (session 30): the roll's uncertainty added to the pitch's on frames with a vertical too passed every test;
    # there the pitch comes from the vertical, so a roll prior that narrows the roll leaves the pitch and its std
    rng = np.random.default_rng(5)
    segs, _ = manhattan_segments(rng, *np.radians([1.0, 2.0, 15.0]), per_axis=(30, 30, 30), n_outliers=5)
    img = draw_segments(segs, SIZE_KITTI)
    free = estimate_attitude(img, INTR)
    held = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=0.0, roll_prior_std_deg=0.05))
    assert free.extra["roll_source"] == "vertical" and held.roll_std_rad < 0.7 * free.roll_std_rad
    assert (held.pitch_rad, held.pitch_std_rad) == (free.pitch_rad, free.pitch_std_rad)


def test_roll_prior_is_fused():
    rng = np.random.default_rng(7)
    segs, _ = manhattan_segments(rng, 0.0, math.radians(2.0), 0.0)
    img = draw_segments(segs, SIZE_KITTI)
    free = estimate_attitude(img, INTR)
    tight = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=0.0, roll_prior_std_deg=1e-3))
    assert abs(tight.roll_rad) < 0.2 * abs(free.roll_rad)
    assert tight.roll_std_rad < free.roll_std_rad


def test_horizon_and_forward_vp_follow_the_reported_angles_when_a_prior_moves_them():
    # CONVENTIONS.md: the horizon and the forward vanishing point are those of (pitch, roll, yaw); a tight
    # pitch prior moves the pitch by 2 deg, so the fitted frame's own vanishing point would be ~25 px off.
    rng = np.random.default_rng(7)
    segs, _ = manhattan_segments(rng, math.radians(-1.0), math.radians(1.0), 0.1)
    img = draw_segments(segs, SIZE_KITTI)
    free = estimate_attitude(img, INTR)
    att = estimate_attitude(img, INTR, AttitudeConfig(pitch_prior_deg=1.0, pitch_prior_std_deg=1e-3))
    assert att.valid and math.degrees(att.pitch_rad) == pytest.approx(1.0, abs=0.01)
    np.testing.assert_allclose(att.horizon, horizon_from_angles(att.pitch_rad, att.roll_rad, K_KITTI), atol=1e-9)
    vp = vp_forward_from_angles(att.pitch_rad, att.roll_rad, att.yaw_rad, K_KITTI)
    np.testing.assert_allclose(att.vp_forward, vp, atol=1e-6)
    assert np.linalg.norm(att.vp_forward - free.vp_forward) > 20  # it moved with the prior
    # without a prior it is where the scene's forward lines meet (within 3 px, 0.25 deg, of the truth's)
    truth = vp_forward_from_angles(math.radians(-1.0), math.radians(1.0), 0.1, K_KITTI)
    assert np.linalg.norm(free.vp_forward - truth) < 3.0


def test_a_lateral_vanishing_point_alone_gives_no_forward_one_even_with_priors():
    # pitch and roll from the priors, yaw unobservable: no forward vanishing point to report (it would be a
    # frame that was never fitted, tens of px off the reported horizon)
    rng = np.random.default_rng(3)
    segs, _ = manhattan_segments(rng, 0.0, 0.0, 0.1, per_axis=(60, 0, 0), n_outliers=5)
    img = draw_segments(segs, SIZE_KITTI)
    priors = AttitudeConfig(pitch_prior_deg=2.0, pitch_prior_std_deg=0.5, roll_prior_deg=0.0)
    att = estimate_attitude(img, INTR, priors)
    assert att.extra["observed"] == ["lateral"]
    assert att.valid and att.yaw_rad is None and att.vp_forward is None


def test_roll_from_the_horizontal_directions_alone_is_weakly_observed():
    # forward and lateral lines, no vertical: roll rests on the lateral family alone
    rng = np.random.default_rng(11)
    p, r, y = np.radians([1.0, 1.5, 2.0])
    segs, _ = manhattan_segments(rng, p, r, y, per_axis=(40, 0, 40), n_outliers=5)
    att = estimate_attitude(draw_segments(segs, SIZE_KITTI), INTR)
    rec = att.to_record("h", None)
    assert att.valid and rec["observed_directions"] == ["lateral", "forward"] and rec["roll_source"] == "horizontal"
    assert "weakly observed" in att.reason and abs(math.degrees(att.roll_rad - r)) < 0.5  # lines truly lateral here
    cfg = AttitudeConfig()
    assert att.roll_std_rad >= math.radians(cfg.horizontal_roll_std_deg)  # the model error is in the std
    off = estimate_attitude(draw_segments(segs, SIZE_KITTI), INTR, AttitudeConfig(horizontal_roll_std_deg=0.0))
    assert 0 < off.roll_std_rad < math.radians(0.5) and off.roll_rad == att.roll_rad  # the fit's own std
    # the model error adds to the fit's std (QA, session 30: the larger of the two passed the bound above)
    assert att.roll_std_rad == pytest.approx(math.hypot(off.roll_std_rad, math.radians(2.0)), rel=1e-12)
    assert att.pitch_std_rad < math.radians(0.5)  # pitch rests on the forward direction, as before
    # a 5-deg roll from the horizontal directions, 0 +- 1 deg prior: within 3 std of the two (>= 6.7 deg), so fused,
    # not dropped (QA, session 30: a gate of the prior's std alone, 3 deg, passed every test)
    segs5, _ = manhattan_segments(
        np.random.default_rng(11), p, math.radians(5.0), y, per_axis=(40, 0, 40), n_outliers=5
    )
    fused = estimate_attitude(draw_segments(segs5, SIZE_KITTI), INTR, AttitudeConfig(roll_prior_deg=0.0))
    assert fused.extra["roll_source"] == "horizontal" and "roll_rejected_rad" not in fused.extra
    assert 0.0 < math.degrees(fused.roll_rad) < 5.0


def test_a_roll_prior_drops_a_lateral_family_that_is_not_lateral():
    # A diamond sign: its edges lie in a plane facing the camera, orthogonal to the forward direction but
    # at 30 deg to the horizontal, so a frame of forward + "lateral" reads a 30 deg roll.
    rng = np.random.default_rng(12)
    p, y = math.radians(1.0), 0.0
    fwd, _ = manhattan_segments(rng, p, 0.0, y, per_axis=(0, 0, 40), n_outliers=0)
    tilted, _ = manhattan_segments(rng, p, math.radians(30.0), y, per_axis=(40, 0, 0), n_outliers=0)
    img = draw_segments(np.concatenate([fwd, tilted]), SIZE_KITTI)
    free = estimate_attitude(img, INTR)
    assert free.extra["roll_source"] == "horizontal" and abs(math.degrees(free.roll_rad) - 30.0) < 1.0
    att = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=0.0, roll_prior_std_deg=1.0))
    assert att.valid and att.roll_rad == 0.0 and att.extra["roll_source"] == "prior"
    assert "roll from the prior" in att.reason and "weakly" not in att.reason
    # pitch and yaw again from the forward vanishing point with the prior's roll: the truth's
    assert abs(math.degrees(att.pitch_rad - p)) < 0.2 and abs(math.degrees(att.yaw_rad - y)) < 0.3
    np.testing.assert_allclose(att.vp_forward, free.vp_forward, atol=0.5)  # the observed vanishing point stays
    # a horizontal roll within 3 std of the prior is fused with it, not dropped; pitch and yaw follow the fused
    # roll through the observed forward vanishing point, which stays where it was seen
    near = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=25.0, roll_prior_std_deg=2.0))
    assert near.extra["roll_source"] == "horizontal" and 25.0 < math.degrees(near.roll_rad) < 30.0
    np.testing.assert_allclose(near.vp_forward, free.vp_forward, atol=1e-6)
    pitch_vp, yaw_vp = pitch_yaw_from_vp_forward(free.vp_forward, K_KITTI, near.roll_rad)
    assert near.pitch_rad == pytest.approx(pitch_vp, abs=1e-12) and near.yaw_rad == pytest.approx(yaw_vp, abs=1e-12)
    np.testing.assert_allclose(near.horizon, horizon_from_angles(near.pitch_rad, near.roll_rad, K_KITTI), atol=1e-12)


def test_priors_for_both_angles_of_a_lateral_only_frame_say_where_each_came_from():
    rng = np.random.default_rng(3)
    segs, _ = manhattan_segments(rng, 0.0, 0.0, 0.1, per_axis=(60, 0, 0), n_outliers=5)
    img = draw_segments(segs, SIZE_KITTI)
    att = estimate_attitude(img, INTR, AttitudeConfig(pitch_prior_deg=2.0, roll_prior_deg=0.0))
    assert att.valid and "unobservable" not in att.reason
    assert "pitch from the prior" in att.reason and "roll from the prior" in att.reason
    only_pitch = estimate_attitude(img, INTR, AttitudeConfig(pitch_prior_deg=2.0))
    assert not only_pitch.valid and only_pitch.reason.startswith("roll unobservable")
    assert "pitch from the prior" in only_pitch.reason


@pytest.mark.parametrize(
    "img, reason",
    [
        (np.zeros((8, 8, 3), np.uint8), "too small"),
        (np.full((200, 300, 3), 128, np.uint8), "too few segments"),
        (np.random.default_rng(0).integers(0, 255, (120, 160), dtype=np.uint8), "too few segments"),
    ],
)
def test_images_without_lines_are_invalid_with_reason(img, reason):
    intr = Intrinsics.from_fov(70.0, img.shape[1], img.shape[0])
    att = estimate_attitude(img, intr)
    rec = att.to_record("x", None)
    assert not att.valid and reason in att.reason
    assert all(v is None or not isinstance(v, float) or math.isfinite(v) for v in rec.values())


def test_yud_training_split_horizon_auc(yud_root):
    from geomono import yud

    errors = []
    for fr in yud.iter_frames(yud_root, "train"):
        assert fr.intr.fx == pytest.approx(674.9, abs=0.1) and fr.intr.cx == pytest.approx(306.55, abs=0.01)
        # The two ground-truth horizons (through the horizontal VPs / of the vertical) nearly agree.
        assert horizon_error(fr.horizon_vertical, fr.horizon, 640, 480) < 0.1
        att = estimate_attitude(read_image(fr.image_path), fr.intr)
        errors.append(horizon_error(att.horizon, fr.horizon, 640, 480))
    assert len(errors) == 51
    # Measured 0.9525 (BENCHMARKS.md, session 32's restarts; 0.953 over five RANSAC seeds; one run of 512: 0.952 and
    # 0.950); a level camera reads 0.515. The bound catches a broken estimator, a sign or a frame error, and a loss
    # of 0.75 points (it was 0.85: an estimator a fifth of the way to the level camera passed, the issue audit of
    # session 31).
    assert horizon_auc(errors) > 0.945


@pytest.mark.parametrize("config", [AttitudeConfig(), AttitudeConfig.fast()], ids=["default", "fast"])
def test_kitti_warp_recovers_known_rotation(kitti_object_root, config):
    from geomono.kitti import intrinsics_from_calib

    rng = np.random.default_rng(11)
    errs, applied = [], []
    for stem in ("000001", "000003", "000008"):
        img = read_image(kitti_object_root / "image_2" / f"{stem}.png")
        intr = intrinsics_from_calib(kitti_object_root / "calib" / f"{stem}.txt", img.shape[1], img.shape[0])
        base = estimate_attitude(img, intr, config)
        assert base.valid
        for _ in range(2):
            dp, dr = np.radians(rng.normal(0, 1.0, 2))
            warped = perturb_image(img, intr.K, R_cam_level_from_angles(dp, dr)).image
            att = estimate_attitude(warped, intr, config)
            assert att.valid
            e = recovered_perturbation_error((base.pitch_rad, base.roll_rad), (att.pitch_rad, att.roll_rad), (dp, dr))
            errs.append(np.degrees(np.abs(e)))
            applied.append(np.degrees(np.abs([dp, dr])))
    errs, applied = np.array(errs), np.array(applied)
    # (the benchmark reports the distribution over 150 warps). Measured on these 6: 0.161 / 0.037 deg default
    # (0.096 / 0.139 with one RANSAC run of 512), 0.339 / 0.217 fast, where an estimator that sees no change errs
    # by the applied angles, 0.658 / 0.519 (QA, session 30: the bound of 0.5 deg passed an estimator that recovered
    # a quarter of the rotation)
    med = np.median(errs, axis=0)
    assert np.all(med < 0.6 * np.median(applied, axis=0)), med
    assert np.all(med < (0.25 if config == AttitudeConfig() else 0.45)), med


def test_vertical_completion_repairs_a_kitti_frame_whose_ransac_winner_lost_the_vertical(kitti_object_root):
    from geomono.kitti import intrinsics_from_calib

    # Frame 000007 on the fast path with seed 0: RANSAC's winner takes the tree shadows across the road
    # for the lateral direction and leaves the poles without a vertical (BENCHMARKS.md).
    img = read_image(kitti_object_root / "image_2" / "000007.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000007.txt", img.shape[1], img.shape[0])
    base = estimate_attitude(img, intr, AttitudeConfig.fast(complete_vertical=False))
    fixed = estimate_attitude(img, intr, AttitudeConfig.fast())
    others = [estimate_attitude(img, intr, AttitudeConfig.fast(seed=s, complete_vertical=False)) for s in range(1, 6)]
    assert all("vertical" in a.extra["observed"] for a in others)
    consensus = np.median([a.roll_rad for a in others])
    assert "vertical" not in base.extra["observed"] and not base.extra["vertical_completed"]
    assert abs(math.degrees(base.roll_rad - consensus)) > 3.0  # measured 4.2 deg: the failure
    assert fixed.extra["vertical_completed"] and "vertical" in fixed.extra["observed"]
    assert abs(math.degrees(fixed.roll_rad - consensus)) < 1.0  # measured 0.8 deg


def test_presets_and_overrides():
    acc = AttitudeConfig.accurate(seed=5)
    assert (acc.detector, acc.downscale, acc.refine, acc.seed) == ("lsd", 1.0, False, 5)
    assert AttitudeConfig.accurate() == AttitudeConfig()
    fast = AttitudeConfig.fast(ransac_iterations=64)
    assert (fast.detector, fast.downscale, fast.refine, fast.ransac_iterations) == ("fld", 0.5, True, 64)
    fast = AttitudeConfig.fast()
    assert (fast.ransac_iterations, fast.ransac_min_iterations, fast.ransac_preview) == (1024, 1024, 64)
    assert (fast.ransac_restarts, AttitudeConfig().ransac_restarts, AttitudeConfig().ransac_iterations) == (1, 4, 256)
    assert AttitudeConfig().ransac_preview is None  # the default scores every hypothesis on every segment
    for bad in ({"ransac_preview": 2}, {"ransac_preview_keep": 0.0}, {"ransac_preview_keep": 1.5}):
        with pytest.raises(ValueError, match="ransac_preview"):
            AttitudeConfig(**bad)
    bad_priors = ({"roll_prior_deg": 360.0}, {"roll_prior_deg": 45.0}, {"pitch_prior_deg": float("nan")})
    for bad in (*bad_priors, {"pitch_prior_deg": 90.0}, {"pitch_prior_deg": -91.0}):
        with pytest.raises(ValueError, match=r"prior_deg must be in \(-"):
            AttitudeConfig(**bad)
    # values that gave wrong reasons or exceptions deep in the fit (Python callers; the CLI checks its flags)
    for name, value in (
        ("ransac_iterations", 0),
        ("ransac_min_iterations", -1),
        ("ransac_restarts", 0),
        ("ransac_restarts", 2.0),
        ("min_vp_inliers", 0),
        ("max_segments", 0),
        ("ransac_segments", 2),
        ("seed", -1),
        ("seed", 1.5),
        ("weight_power", float("nan")),
        ("inlier_px", -1.0),
    ):
        with pytest.raises(ValueError, match=f"AttitudeConfig: {name} must be"):
            AttitudeConfig(**{name: value})


def test_fast_path_yud_horizon_auc(yud_root):
    from geomono import yud

    errors = [
        horizon_error(
            estimate_attitude(read_image(fr.image_path), fr.intr, AttitudeConfig.fast()).horizon, fr.horizon, 640, 480
        )
        for fr in yud.iter_frames(yud_root, "train")
    ]
    # Measured 0.947 (BENCHMARKS.md); 0.85 catches a broken fast path.
    assert len(errors) == 51 and horizon_auc(errors) > 0.85


def test_stage_times_cover_the_pipeline_and_sum_to_at_most_the_total():
    rng = np.random.default_rng(5)
    segs, _ = manhattan_segments(rng, 0.01, 0.02, -0.1)
    img = draw_segments(segs, SIZE_KITTI)
    for config, names in (
        (AttitudeConfig(), ["detect", "filter", "lift", "manhattan", "angles"]),
        (AttitudeConfig.fast(), ["detect", "filter", "refine", "lift", "manhattan", "angles"]),
    ):
        att = estimate_attitude(img, INTR, config)
        stages = att.extra["stage_ms"]
        assert list(stages) == names
        assert all(v >= 0 for v in stages.values())
        assert sum(stages.values()) <= att.time_ms + 0.01
    blank = estimate_attitude(np.zeros((375, 1242, 3), np.uint8), INTR)
    assert not blank.valid and list(blank.extra["stage_ms"]) == ["detect", "filter"]


def test_tilt_from_vertical_reports_the_vertical_directions_own_tilt():
    rng = np.random.default_rng(8)
    p, r = np.radians([1.5, -2.0])
    segs, _ = manhattan_segments(rng, p, r, 0.15, per_axis=(40, 40, 40), noise_px=0.0, n_outliers=20)
    img = draw_segments(segs, SIZE_KITTI)
    plain = estimate_attitude(img, INTR)
    fused = estimate_attitude(img, INTR, AttitudeConfig(tilt_from_vertical=True))
    assert "tilt_vertical_rad" not in plain.extra
    assert fused.extra["tilt_source"] == "fused"
    pv, rv = fused.extra["tilt_vertical_rad"]
    # The vertical direction alone, from a rendered scene: within the round trip's 0.3 degree.
    assert abs(math.degrees(pv - p)) < 0.3 and abs(math.degrees(rv - r)) < 0.3


@pytest.mark.parametrize("fast", [False, True], ids=["default", "fast"])
def test_absolute_roll_on_a_rolled_real_frame_matches_the_labelled_vehicles(kitti_tracking_root, fast):
    # KITTI tracking 0001 was driven with the camera rolled about 3 deg to the road: the plane through the
    # labelled vehicles' bottom centres says so (bench/label_plane.py). A warp test cannot see an absolute
    # error like this one; a level reading (the learned regressor's, trained on frames taken as level) fails.
    from geomono.kitti import intrinsics_from_calib, read_labels
    from geomono.metrics.attitude import ground_plane_attitude

    intr = intrinsics_from_calib(kitti_tracking_root / "calib" / "0001.txt")
    cfg = AttitudeConfig.fast() if fast else AttitudeConfig()
    for frame in ("000010", "000015", "000020"):
        labels = read_labels(kitti_tracking_root / "label_2_per_frame" / f"0001_{frame}.txt")
        bottoms = np.array([o.location for o in labels if o.type in ("Car", "Van", "Truck")])
        plane = ground_plane_attitude(bottoms)
        plane_roll = plane.roll_rad
        assert math.degrees(plane_roll) < -2.5 and math.degrees(plane.roll_std_rad) < 0.3
        a = estimate_attitude(read_image(kitti_tracking_root / "image_02" / "0001" / f"{frame}.png"), intr, cfg)
        assert a.valid
        # measured 0.08-0.48 deg (default) and 0.18-0.58 (fast) off the plane
        assert abs(math.degrees(a.roll_rad - plane_roll)) < 0.8


@pytest.mark.parametrize("blur", [0.0, 1.5, 3.0])
def test_noise_images_give_no_attitude(blur):
    import cv2

    # FastLineDetector finds segments in noise, and RANSAC fits a frame to any segments: the a-contrario
    # tests (the segments' alignment, then each direction's inlier count) refuse it on both paths.
    rng = np.random.default_rng(int(blur * 10))
    noise = rng.random((375, 1242)) * 255
    if blur:
        noise = cv2.normalize(cv2.GaussianBlur(noise, (0, 0), blur), None, 0, 255, cv2.NORM_MINMAX)
    img = np.dstack([noise.astype(np.uint8)] * 3)
    for config in (AttitudeConfig(), AttitudeConfig.fast(), AttitudeConfig.fast(seed=1)):
        att = estimate_attitude(img, INTR, config)
        assert not att.valid, (config.detector, att.extra.get("log10_nfa"), att.extra.get("n_meaningful"))
        assert att.pitch_rad is None and att.reason


def test_a_scene_passes_the_a_contrario_tests():
    rng = np.random.default_rng(6)
    segs, _ = manhattan_segments(rng, 0.01, -0.02, 0.1)
    img = draw_segments(segs, SIZE_KITTI)
    for config in (AttitudeConfig(), AttitudeConfig.fast()):
        att = estimate_attitude(img, INTR, config)
        assert att.valid
        assert att.extra["n_meaningful"] >= 0.8 * att.extra["n_used"]
        assert min(att.extra["log10_nfa"]) < -10


def test_a_pitch_from_the_forward_point_carries_the_rolls_uncertainty():
    # Without a vertical, pitch comes from the forward vanishing point given a roll (here the prior's): it moves
    # by about tan(yaw) per unit of roll error. Its std ignored that, and a 0 +- 3 deg prior on a true roll of
    # 3 deg put pitch 0.41 deg off at a reported 0.016 deg (27 sigma).
    p, r, y = np.radians([1.0, 3.0, 8.0])
    segs, _ = manhattan_segments(np.random.default_rng(1), p, r, y, per_axis=(0, 0, 60), n_outliers=0)
    img = draw_segments(segs, SIZE_KITTI)
    for prior_std in (3.0, 10.0):
        att = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=0.0, roll_prior_std_deg=prior_std))
        assert att.valid and att.extra["observed"] == ["forward"] and att.extra["roll_source"] == "prior"
        err = abs(math.degrees(att.pitch_rad - p))
        assert 0.2 < err < 2.0 * math.degrees(att.pitch_std_rad)  # the error is real, and within its std
        assert math.degrees(att.pitch_std_rad) == pytest.approx(math.tan(y) * prior_std, rel=0.15)


def test_a_long_focal_length_keeps_the_roll_uncertainty(kitti_object_root, monkeypatch):
    # QA (session 22): at f = 1e8 px the roll's std read 1e-12 deg, the normal equations' diagonal spanning f^2
    # (a pitch moves the vanishing points by f px, a roll turns the lines by itself) and the plain inverse lost it.
    # Intrinsics refuse 1e8 px for an image this size (1e4 times a side at most); the numerics are tested past it.
    import geomono.camera

    monkeypatch.setattr(geomono.camera, "FOCAL_RANGE_SIDES", (1e-3, 1e6))
    img = read_image(kitti_object_root / "image_2" / "000000.png")
    stds = {}
    for f in (1e4, 1e8):
        # the inlier geometry's std alone (the restarts' frames also differ by more at f = 1e8: 0.31 deg with them)
        cfg = AttitudeConfig(restart_spread=False)
        a = estimate_attitude(img, Intrinsics(f, f, 621.0, 187.0, img.shape[1], img.shape[0]), cfg)
        assert a.valid
        stds[f] = math.degrees(a.roll_std_rad)
    assert 0.05 < stds[1e4] < 0.5 and stds[1e8] == pytest.approx(stds[1e4], rel=0.5)


def test_a_forward_only_frames_pitch_std_is_that_of_the_pitch_it_reports():
    # QA (session 25): with one vanishing point the pitch comes from that point at roll 0, but its std came from
    # the fitted frame, which turns freely about the forward axis: 0.57 of the right value at a VP (1100, 20)
    from geomono.attitude import manhattan_options, select_segments
    from geomono.rotation import pitch_yaw_from_vp_forward
    from geomono.segments import gray8
    from geomono.vanishing import estimate_manhattan, exp_so3, lift_segments

    K = INTR.K
    rng = np.random.default_rng(1)
    img = np.full((375, 1242), 80, np.uint8)
    for x in np.linspace(-1200, 2400, 25):
        cv2.line(img, (1100, 20), (int(x), 675), 220, 3, cv2.LINE_AA)
    img[:28] = 80
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    cfg = AttitudeConfig()
    att = estimate_attitude(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), INTR, cfg)
    assert att.roll_rad is None and att.pitch_rad is not None
    segs, _, meaningful = select_segments(gray8(img), cfg, meaningful=True)
    fit = estimate_manhattan(
        lift_segments(segs, K), np.random.default_rng(cfg.seed), meaningful=meaningful, **manhattan_options(cfg)
    )

    def pitch_of(R):
        p = K @ R[:, 2]
        return pitch_yaw_from_vp_forward(p[:2] / p[2], K, 0.0)[0]

    R, h = fit.R_cam_manhattan, 1e-5
    J = np.array([(pitch_of(R @ exp_so3(h * e)) - pitch_of(R @ exp_so3(-h * e))) / (2 * h) for e in np.eye(3)])
    assert att.pitch_std_rad == pytest.approx(math.sqrt(J @ fit.cov_rot @ J), rel=1e-3)


def test_a_noise_free_fit_has_a_std_floor_and_a_prior_then_counts():
    # QA (session 25): exact vertical bars gave stds of exactly 0, and a roll prior of 3 +- 0.001 deg was ignored
    from geomono.attitude import STD_FLOOR_PX

    bars = np.full((375, 1242), 80, np.uint8)
    for u in range(10, 1242, 50):
        bars[:, u : u + 20] = 200
    img = cv2.cvtColor(bars, cv2.COLOR_GRAY2BGR)
    att = estimate_attitude(img, INTR)
    assert att.valid and att.roll_std_rad == pytest.approx(STD_FLOOR_PX / INTR.fx)
    prior = estimate_attitude(img, INTR, AttitudeConfig(roll_prior_deg=3.0, roll_prior_std_deg=0.001))
    assert math.degrees(prior.roll_rad) == pytest.approx(3.0 * 0.004**2 / (0.004**2 + 0.001**2), abs=0.05)


def test_an_estimate_outside_the_upright_domain_is_no_estimate(yud_root):
    # QA (session 25): a YUD frame warped to a pitch of -43 deg read roll -48 deg, valid, outside the +-45 deg the
    # estimator can tell apart (README: the vertical is the direction closest to the image's y axis)
    from geomono.rotation import H_cam_level
    from geomono.yud import load_frame

    fr = load_frame(yud_root, "P1020177")
    img = read_image(fr.image_path)
    h, w = img.shape[:2]
    warped = cv2.warpPerspective(img, H_cam_level(fr.intr.K, R_cam_level_from_angles(math.radians(-30), 0.0)), (w, h))
    att = estimate_attitude(warped, fr.intr)
    # (since session 32 its 6 vertical segments are no more than chance alignments: the roll is unobservable)
    assert not att.valid and att.roll_rad is None
    # a camera rolled past the domain: no estimate, and the reason says why (a roll of 46 deg at a pitch of
    # -30 reads -49.7, the lateral direction taken for the vertical)
    segs, _ = manhattan_segments(np.random.default_rng(3), math.radians(-30), math.radians(46), 0.2)
    att = estimate_attitude(draw_segments(segs, SIZE_KITTI), INTR)
    assert not att.valid and att.pitch_rad is None and att.roll_rad is None
    assert "outside the upright camera's +-45 deg" in att.reason and att.extra["outside_domain_deg"]["roll"] < -45


def test_a_std_wider_than_the_domain_makes_the_angle_unobservable(kitti_object_root, monkeypatch):
    # QA (session 25): at a 1e-4-deg field of view the pitch came with a std of 231 419 deg, valid. Such a
    # camera is refused now (Intrinsics), so the lines' std is widened here to reach the rule.
    import geomono.attitude as attitude_module

    img = read_image(kitti_object_root / "image_2" / "000002.png")
    intr = Intrinsics.from_fov(60.0, img.shape[1], img.shape[0])
    assert estimate_attitude(img, intr).valid
    real = attitude_module.angle_stds

    def widened(R, cov):
        stds = real(R, cov)
        return None if stds is None else (math.radians(50.0), *stds[1:])

    monkeypatch.setattr(attitude_module, "angle_stds", widened)
    att = estimate_attitude(img, intr)
    assert not att.valid and att.pitch_rad is None and att.pitch_std_rad is None
    assert "pitch unobservable: its std 50 deg exceeds" in att.reason


def test_the_tilt_of_a_down_direction_inverts_it_and_carries_its_covariance_back_to_the_angles():
    # _tilt_from_direction reads pitch and roll off the down direction n = R_cam_level e_y and propagates the
    # direction's covariance through its Jacobian. A covariance pushed forward from known angle stds and
    # correlation (through the Jacobian of the forward map, by central differences) must come back to those stds:
    # the two Jacobians are inverses on the sphere's tangent plane. Large angles and correlated stds, so that 1/cos(p)
    # and each sign of the roll's row change the result.
    from geomono.attitude import _tilt_from_direction

    p, r = math.radians(20.0), math.radians(-25.0)
    n = R_cam_level_from_angles(p, r)[:, 1]
    h = 1e-6
    J = np.column_stack(
        [
            (R_cam_level_from_angles(p + h, r)[:, 1] - R_cam_level_from_angles(p - h, r)[:, 1]) / (2 * h),
            (R_cam_level_from_angles(p, r + h)[:, 1] - R_cam_level_from_angles(p, r - h)[:, 1]) / (2 * h),
        ]
    )
    sp, sr, rho = 0.004, 0.007, 0.6
    cov_angles = np.array([[sp * sp, rho * sp * sr], [rho * sp * sr, sr * sr]])
    cov_d = J @ cov_angles @ J.T
    for d in (n, -n):  # the direction's sign is free: the down one is taken
        pitch, roll, pitch_std, roll_std = _tilt_from_direction(d, cov_d)
        assert pitch == pytest.approx(p, abs=1e-12) and roll == pytest.approx(r, abs=1e-12)
        assert pitch_std == pytest.approx(sp, rel=1e-6) and roll_std == pytest.approx(sr, rel=1e-6)
    assert _tilt_from_direction(3.0 * n, None) == pytest.approx((p, r, None, None))


def test_the_shared_fusion_weighs_by_inverse_variance_and_keeps_the_better_std():
    # The orthogonal frame's tilt and the vertical direction's own share the vertical segments: their inverse-variance
    # mean (worked by hand: weights 1 and 1/4) with the better one's std, never a smaller one
    from geomono.attitude import _fuse_shared

    assert _fuse_shared(1.0, 1.0, 2.0, 2.0) == pytest.approx((1.2, 1.0))
    assert _fuse_shared(2.0, 2.0, 1.0, 1.0) == pytest.approx((1.2, 1.0))
    assert _fuse_shared(0.3, 0.1, 0.3 + 1e-3, 0.1) == pytest.approx((0.3005, 0.1))
    assert _fuse_shared(1.0, 0.0, 2.0, 1.0) == (1.0, 0.0)  # an exact estimate is taken as it is


def test_tilt_from_vertical_fuses_the_two_tilts_by_inverse_variance(monkeypatch):
    # With tilt_from_vertical the reported pitch and roll are the inverse-variance mean of the orthogonal frame's
    # (the default estimate of the same image: the same segments, fit and stds) and the vertical direction's own,
    # with the better std (AttitudeConfig's docstring); with manhattan_model_error their disagreement widens the
    # orthogonal one's std first. The vertical direction's stds are not reported: they are read where they are made.
    import geomono.attitude as attitude_module
    from geomono.attitude import STD_FLOOR_PX

    made = []
    real = attitude_module._tilt_from_direction

    def recorded(d, cov):
        made.append(real(d, cov))
        return made[-1]

    monkeypatch.setattr(attitude_module, "_tilt_from_direction", recorded)
    rng = np.random.default_rng(8)
    segs, _ = manhattan_segments(rng, *np.radians([1.5, -2.0]), 0.15, per_axis=(40, 40, 40), n_outliers=20)
    img = draw_segments(segs, SIZE_KITTI)
    # (the restarts' spread widens the stds after this fusion: test_the_restarts_spread_widens_the_std_...)
    plain = estimate_attitude(img, INTR, AttitudeConfig(restart_spread=False))
    assert not made  # the default does not fit the vertical direction on its own
    for model_error in (False, True):
        cfg = AttitudeConfig(tilt_from_vertical=True, manhattan_model_error=model_error, restart_spread=False)
        att = estimate_attitude(img, INTR, cfg)
        pv, rv, pv_std, rv_std = made.pop()
        assert att.extra["tilt_source"] == "fused" and att.extra["tilt_vertical_rad"] == [pv, rv]
        for angle, own, own_std in (("pitch", pv, pv_std), ("roll", rv, rv_std)):
            frame, frame_std = getattr(plain, f"{angle}_rad"), getattr(plain, f"{angle}_std_rad")
            assert frame_std > 3 * STD_FLOOR_PX / INTR.fx  # the reported std is the fit's, not the floor
            if model_error:
                frame_std = math.hypot(frame_std, frame - own)
            w_frame, w_own = frame_std**-2, own_std**-2
            assert getattr(att, f"{angle}_rad") == pytest.approx(
                (w_frame * frame + w_own * own) / (w_frame + w_own), rel=1e-9
            )
            assert getattr(att, f"{angle}_std_rad") == pytest.approx(min(frame_std, own_std), rel=1e-9)
        # the two estimates differ (by 0.07 deg in pitch here), so the fusion is seen
        assert abs(math.degrees(plain.pitch_rad - pv)) > 0.03


def _segments_with_meaningful(monkeypatch, n_meaningful, n_segments=60):
    """A Manhattan scene's segments as the estimator's selection, the first ``n_meaningful`` of them meaningful."""
    import geomono.attitude as attitude_module

    segs, _ = manhattan_segments(np.random.default_rng(3), 0.02, -0.01, 0.1, per_axis=(20, 20, 20), n_outliers=0)
    segs = segs[np.random.default_rng(4).permutation(len(segs))[:n_segments]]
    ok = np.arange(len(segs)) < n_meaningful

    def selected(gray, cfg, stage=None, meaningful=False):
        return (segs, len(segs), ok) if meaningful else (segs, len(segs))

    monkeypatch.setattr(attitude_module, "select_segments", selected)
    return np.zeros((SIZE_KITTI[1], SIZE_KITTI[0], 3), np.uint8)


@pytest.mark.parametrize("min_vp_inliers", [6, 4])
def test_the_straight_edge_gate_needs_twice_min_vp_inliers_meaningful_segments(monkeypatch, min_vp_inliers):
    # estimate_attitude's docstring: an image with fewer than 2 min_vp_inliers segments that pass the a-contrario
    # alignment test is invalid (two directions' worth); at exactly that many the gate lets the frame through. The
    # same count of segments at all comes first, with its own reason.
    cfg = AttitudeConfig(min_vp_inliers=min_vp_inliers)
    least = 2 * min_vp_inliers
    att = estimate_attitude(_segments_with_meaningful(monkeypatch, least - 1), INTR, cfg)
    assert not att.valid and att.reason.startswith(f"too few straight edges: {least - 1} of 60 segments")
    att = estimate_attitude(_segments_with_meaningful(monkeypatch, least), INTR, cfg)
    assert att.extra["n_meaningful"] == least and "n_hypotheses" in att.extra  # the fit ran
    assert "straight edges" not in (att.reason or "")
    att = estimate_attitude(_segments_with_meaningful(monkeypatch, least, n_segments=least - 1), INTR, cfg)
    assert not att.valid and att.reason == f"too few segments ({least - 1})"
    att = estimate_attitude(_segments_with_meaningful(monkeypatch, least, n_segments=least), INTR, cfg)
    assert "n_hypotheses" in att.extra and "too few" not in (att.reason or "")


def test_restart_spread_is_the_rms_deviation_of_the_restarts_frames_that_observe_the_tilt():
    from geomono.attitude import restart_spread

    p0, r0 = math.radians(1.0), math.radians(-2.0)
    kept = R_cam_level_from_angles(p0, r0, 0.3)
    vertical, lat_fwd, fwd_only = [False, True, False], [True, False, True], [False, False, True]
    others = [
        (R_cam_level_from_angles(p0 + 0.02, r0, -0.4), vertical),  # yaw does not count
        (R_cam_level_from_angles(p0, r0 - 0.01, 0.3), lat_fwd),
        (R_cam_level_from_angles(p0 + 0.5, r0 + 0.5, 0.0), fwd_only),  # its tilt is not observed: left out
        (R_cam_level_from_angles(p0 - 0.5, r0 - 0.5, 0.0), [True, False, False]),  # nor this one's
    ]
    sp, sr = restart_spread(kept, others)
    assert sp == pytest.approx(0.02 / math.sqrt(3), rel=1e-9) and sr == pytest.approx(0.01 / math.sqrt(3), rel=1e-9)
    assert restart_spread(kept, []) is None and restart_spread(kept, others[2:]) is None  # none observes the tilt
    # a roll across +-pi is the short way round
    near = R_cam_level_from_angles(p0, math.pi - 0.001, 0.0)
    assert restart_spread(near, [(R_cam_level_from_angles(p0, -math.pi + 0.001, 0.0), vertical)])[1] == pytest.approx(
        0.002 / math.sqrt(2), rel=1e-6
    )


def test_the_restarts_spread_widens_the_std_where_the_kept_frames_inliers_overstate_the_precision(kitti_object_root):
    """KITTI 000012: the restarts' frames lie up to 0.9 deg apart in pitch and a warp moves the estimate by 0.1-0.6 deg,
    where the kept frame's inliers report 0.04 deg (BENCHMARKS.md). With the spread the recovered pitch error is within
    2.5 combined stds on each of four warps; without it, it is not (the estimates are the same)."""
    from geomono.kitti import intrinsics_from_calib

    img = read_image(kitti_object_root / "image_2" / "000012.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000012.txt", img.shape[1], img.shape[0])
    rng = np.random.default_rng(5)
    warps = [np.radians(rng.normal(0.0, 1.0, 2)) for _ in range(4)]
    z = {}
    for spread in (True, False):
        cfg = AttitudeConfig() if spread else AttitudeConfig(restart_spread=False)  # on by default
        base = estimate_attitude(img, intr, cfg)
        z[spread] = []
        for dp, dr in warps:
            warped = perturb_image(img, intr.K, R_cam_level_from_angles(dp, dr)).image
            att = estimate_attitude(warped, intr, cfg)
            e = recovered_perturbation_error((base.pitch_rad, base.roll_rad), (att.pitch_rad, att.roll_rad), (dp, dr))
            z[spread].append(abs(e[0]) / math.hypot(base.pitch_std_rad, att.pitch_std_rad))
            if spread:  # the same estimate, its stds widened by the spread (rounded to 1e-7 rad in the record)
                sp, sr = att.extra["restart_spread_rad"]
                plain = estimate_attitude(warped, intr, AttitudeConfig(restart_spread=False))
                assert (att.pitch_rad, att.roll_rad) == (plain.pitch_rad, plain.roll_rad)
                assert att.pitch_std_rad == pytest.approx(math.hypot(plain.pitch_std_rad, sp), abs=1e-7)
                assert att.roll_std_rad == pytest.approx(math.hypot(plain.roll_std_rad, sr), abs=1e-7)
    # measured |z| 0.27 / 1.22 / 1.61 / 1.62 with the spread, 1.64 / 5.37 / 3.62 / 10.73 without
    assert max(z[True]) < 2.5, z
    assert np.median(z[False]) > 3.0, z
    assert "restart_spread_rad" not in estimate_attitude(img, intr, AttitudeConfig.fast()).extra  # one start: no spread


def test_the_restarts_spread_stays_in_a_pitch_read_again_from_the_forward_point_for_a_roll_prior(monkeypatch):
    """Without a vertical, a roll prior reads pitch again from the forward vanishing point, with that point's std:
    the restarts' pitch spread stays in it (a review, session 34: it was dropped there)."""
    import geomono.attitude as attitude_module

    rng = np.random.default_rng(11)
    segs, _ = manhattan_segments(rng, *np.radians([1.0, 1.5, 2.0]), per_axis=(40, 0, 40), n_outliers=5)
    img = draw_segments(segs, SIZE_KITTI)
    monkeypatch.setattr(attitude_module, "restart_spread", lambda R, others: (0.02, 0.0))
    for cfg in (AttitudeConfig(), AttitudeConfig(roll_prior_deg=0.0)):
        att = estimate_attitude(img, INTR, cfg)
        assert att.extra["roll_source"] == "horizontal" and att.extra["restart_spread_rad"] == [0.02, 0.0]
        assert 0.02 <= att.pitch_std_rad < 0.03, cfg  # the spread, and the rest of a well observed pitch


def test_wrong_argument_types_are_a_type_error_saying_what_is_needed():
    # QA (session 35): a path as the image read valid: false, "image too small ( px)"; a tuple as the intrinsics
    # an AttributeError from deep inside; the learned estimator a numpy ufunc error
    from detector.attitude_net import load_default_estimator

    intr = Intrinsics(721.5, 721.5, 609.5, 172.8, 1242, 375)
    image = np.zeros((375, 1242, 3), np.uint8)
    learned = load_default_estimator().estimate
    for estimate in (estimate_attitude, learned):
        with pytest.raises(TypeError, match=r"the image must be a numpy array, got str \(read it first"):
            estimate("frame.png", intr)
        with pytest.raises(TypeError, match="the image must be a numpy array, got NoneType"):
            estimate(None, intr)
        with pytest.raises(TypeError, match="the intrinsics must be a geomono.camera.Intrinsics .* got tuple"):
            estimate(image, (721.5, 721.5, 609.5, 172.8))
