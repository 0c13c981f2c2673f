import math
import pickle
import warnings

import cv2
import numpy as np
import pytest
import torch

from detector.attitude_net import (
    DEFAULT_WEIGHTS,
    AttitudeNet,
    AttitudeNetConfig,
    LearnedAttitudeEstimator,
    attitude_from_heads,
    canonical_view,
    g_torch,
    load_default_estimator,
    load_model,
    prefilter,
    save_checkpoint,
    targets_from_angles,
    to_gray_float,
)
from detector.attitude_train import TrainFrame, make_sample
from geomono.camera import Intrinsics
from geomono.errors import DetectorError
from geomono.images import read_image
from geomono.kitti import intrinsics_from_calib
from geomono.rectify import perturb_image
from geomono.rotation import (
    R_cam_level_from_angles,
    angles_from_horizon,
    horizon_from_angles,
    horizon_v_at,
    pitch_yaw_from_vp_forward,
    vp_forward_from_angles,
)

CFG = AttitudeNetConfig()
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])


def random_angles(rng, n, max_deg=6.0):
    return np.radians(rng.uniform(-max_deg, max_deg, (n, 3)))


def test_g_torch_matches_the_numpy_geometry():
    rng = np.random.default_rng(1)
    K_net = CFG.K_net
    for p, r, y in random_angles(rng, 20):
        t = targets_from_angles(p, r, y)
        out = g_torch({k: torch.tensor([v], dtype=torch.float64) for k, v in t.items()})
        # numpy path: the same horizon and VP in canonical pixels through geomono.rotation
        p_h, r_h = angles_from_horizon(horizon_from_angles(p, r, K_net), K_net)
        p_vp, y_vp = pitch_yaw_from_vp_forward(vp_forward_from_angles(p, r, y, K_net), K_net, r)
        assert float(out["pitch_h_rad"]) == pytest.approx(p_h, abs=1e-12)
        assert float(out["pitch_vp_rad"]) == pytest.approx(p_vp, abs=1e-12)
        assert float(out["roll_rad"]) == pytest.approx(r_h, abs=1e-12)
        assert float(out["yaw_rad"]) == pytest.approx(y_vp, abs=1e-12)
        assert float(out["pitch_rad"]) == pytest.approx(p, abs=1e-12)


@pytest.mark.parametrize("K", [KITTI_K, np.array([[674.9, 0, 306.55], [0, 674.9, 250.45], [0, 0, 1.0]])])
def test_decoded_heads_give_the_input_images_horizon_and_vp(K):
    rng = np.random.default_rng(2)
    for p, r, y in random_angles(rng, 10):
        heads = dict(targets_from_angles(p, r, y), log_b_pitch=math.log(0.2), log_b_roll=math.log(0.1))
        att = attitude_from_heads(heads, K, CFG, min_std_deg=0.05)
        assert att.pitch_rad == pytest.approx(p, abs=1e-9)
        assert att.roll_rad == pytest.approx(r, abs=1e-9)
        assert att.yaw_rad == pytest.approx(y, abs=1e-9)
        np.testing.assert_allclose(att.horizon, horizon_from_angles(p, r, K), atol=1e-9)
        np.testing.assert_allclose(att.vp_forward, vp_forward_from_angles(p, r, y, K), atol=1e-6)
        assert math.degrees(att.pitch_std_rad) == pytest.approx(math.sqrt(2) * 0.2)


def test_horizon_and_vp_are_those_of_the_reported_angles_when_the_heads_disagree():
    # pitch is the mean of the horizon's and the vanishing point's readings; the record's horizon and
    # vanishing point follow the reported angles, the network's own go to extra
    heads = dict(targets_from_angles(0.02, 0.01, 0.05), log_b_pitch=0.0, log_b_roll=0.0)
    heads["vp_y"] += 0.01  # the vanishing point reads a pitch ~0.57 deg smaller than the horizon does
    att = attitude_from_heads(heads, KITTI_K, CFG, min_std_deg=0.05)
    assert abs(att.extra["pitch_horizon_deg"] - att.extra["pitch_vp_deg"]) > 0.4
    np.testing.assert_allclose(att.horizon, horizon_from_angles(att.pitch_rad, att.roll_rad, KITTI_K), atol=1e-9)
    vp = vp_forward_from_angles(att.pitch_rad, att.roll_rad, att.yaw_rad, KITTI_K)
    np.testing.assert_allclose(att.vp_forward, vp, atol=1e-6)
    assert np.linalg.norm(np.array(att.extra["vp_forward_net"]) - vp) > 2  # the raw reading is kept apart


def _level_edge_image(K, w=1242, h=375):
    """A level camera's view of an ideal horizon: bright above the row v = cy, dark below."""
    img = np.full((h, w, 3), 60, np.uint8)
    img[: int(round(K[1, 2])) + 1] = 200
    return img


def _edge_rows(view):
    """Sub-pixel row of the bright-to-dark edge in each column of a (H, W) view."""
    grad = -np.diff(view.astype(np.float64), axis=0)
    grad = np.clip(grad, 0, None)
    rows = np.arange(grad.shape[0]) + 0.5
    return (grad * rows[:, None]).sum(0) / np.maximum(grad.sum(0), 1e-9)


@pytest.mark.parametrize("pitch_deg,roll_deg", [(2.0, 0.0), (-1.5, 1.0), (0.5, -2.5)])
def test_canonical_view_of_a_perturbed_image_shows_the_labelled_horizon(pitch_deg, roll_deg):
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    perturbed = perturb_image(_level_edge_image(KITTI_K), KITTI_K, R_cam_level_from_angles(p, r)).image
    small, K_small = prefilter(perturbed, KITTI_K, CFG)
    view, border = canonical_view(to_gray_float(small), K_small, CFG)
    assert border < 0.01
    t = targets_from_angles(p, r)
    K_net = CFG.K_net
    line = np.array([-math.sin(t["horizon_slope_rad"]), math.cos(t["horizon_slope_rad"]), 0.0])
    line[2] = -(line[0] * K_net[0, 2] + line[1] * (K_net[1, 2] + K_net[0, 0] * t["horizon_offset"]))
    cols = np.arange(20, CFG.width_px - 20)
    measured = _edge_rows(view)[cols]
    expected = horizon_v_at(line, cols)
    assert np.median(np.abs(measured - expected)) < 0.3  # px of the canonical view


def test_training_sample_matches_the_inference_path():
    # Training warps the (prefiltered) level image once; inference sees a full-size perturbed image.
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (375, 1242), np.uint8)
    img = np.repeat(np.asarray(__import__("cv2").GaussianBlur(img, (0, 0), 4.0))[:, :, None], 3, axis=2)
    R = R_cam_level_from_angles(math.radians(1.0), math.radians(-0.7), math.radians(2.0))
    small, K_small = prefilter(img, KITTI_K, CFG)
    view_train, tgt = make_sample(TrainFrame("x", to_gray_float(small), K_small, np.eye(3)), R, CFG)
    est = LearnedAttitudeEstimator(AttitudeNet(CFG))
    view_inf, _ = est.views(perturb_image(img, KITTI_K, R).image, Intrinsics.from_K(KITTI_K, 1242, 375))
    diff = np.mean(np.abs(view_train - view_inf))
    assert diff < 0.01
    # each angle of the warp is in the training sample: with one of them left out the views differ several times
    # more (a review, session 34: a warp that ignored the 0.7-deg roll read 0.0066, within the 0.01 above)
    frame = TrainFrame("x", to_gray_float(small), K_small, np.eye(3))
    for angles in ((0.0, -0.7, 2.0), (1.0, 0.0, 2.0), (1.0, -0.7, 0.0)):
        wrong, _ = make_sample(frame, R_cam_level_from_angles(*np.radians(angles)), CFG)
        assert np.mean(np.abs(wrong - view_inf)) > 4.0 * diff, angles
    assert tgt["pitch_rad"] == pytest.approx(math.radians(1.0))
    assert tgt["roll_rad"] == pytest.approx(math.radians(-0.7))


def test_mirrored_frame_has_mirrored_label():
    rng = np.random.default_rng(4)
    frame = TrainFrame(
        "x",
        rng.random((100, 300), dtype=np.float32),
        KITTI_K * [[0.4], [0.4], [1]],
        R_cam_level_from_angles(0.01, 0.02, 0.03),
    )
    p, r, y = __import__("geomono.rotation", fromlist=["x"]).angles_from_R_cam_level(frame.flipped().R_cam_level)
    assert (p, r, y) == pytest.approx((0.01, -0.02, -0.03))
    assert frame.flipped().K[0, 2] == pytest.approx(299 - frame.K[0, 2])


def test_flip_averaged_heads_are_exactly_mirror_symmetric():
    torch.manual_seed(0)
    model = AttitudeNet(CFG).eval()
    with torch.no_grad():
        model.head[-1].weight.mul_(50.0)  # make the untrained outputs large enough to compare
    est = LearnedAttitudeEstimator(model)
    rng = np.random.default_rng(5)
    view = rng.random((1, CFG.height_px, CFG.width_px), dtype=np.float32)
    a = est.predict_heads(view)
    b = est.predict_heads(np.ascontiguousarray(view[:, :, ::-1]))
    assert abs(a["horizon_slope_rad"][0]) > 1e-4
    for k, sign in [("horizon_offset", 1), ("horizon_slope_rad", -1), ("vp_x", -1), ("vp_y", 1), ("log_b_roll", 1)]:
        assert b[k][0] == pytest.approx(sign * a[k][0], abs=1e-6)


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    torch.manual_seed(0)
    model = AttitudeNet(CFG).eval()
    path = tmp_path / "w.pt"
    save_checkpoint(path, model, {"note": "test"})
    loaded = load_model(path)
    x = torch.rand(2, 1, CFG.height_px, CFG.width_px)
    with torch.no_grad():
        for k, v in model(x).items():
            torch.testing.assert_close(loaded(x)[k], v)
    with pytest.raises(DetectorError):
        load_model(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DetectorError):
        load_model(tmp_path / "junk.pt")


def test_a_checkpoint_with_a_bad_config_or_weights_is_one_error_at_load(tmp_path):
    # the audit of session 28: a focal of "250" loaded and raised a traceback at the first image, a negative or
    # NaN one and NaN weights loaded and read every image as a failure with a misleading reason, and torch's
    # refusal of a pickle was a five-line message advising weights_only=False
    torch.manual_seed(0)
    path = tmp_path / "w.pt"
    save_checkpoint(path, AttitudeNet(CFG).eval(), {})
    good = torch.load(path, weights_only=True)

    def variant(name, **config):
        ckpt = {**good, "config": {**good["config"], **config}}
        torch.save(ckpt, tmp_path / name)
        return tmp_path / name

    cases = {
        variant("str.pt", focal_px="250"): "focal_px must be a positive finite number",
        variant("neg.pt", focal_px=-5.0): "focal_px must be a positive finite number",
        variant("nan.pt", focal_px=math.nan): "focal_px must be a positive finite number",
        variant("h0.pt", height_px=0): "height_px must be a positive integer",
        variant("ch.pt", channels=[8, "16"]): "channels must be a positive integer",
    }
    nan_weights = {**good, "state_dict": {k: v.clone() for k, v in good["state_dict"].items()}}
    next(v for v in nan_weights["state_dict"].values() if v.is_floating_point()).fill_(math.nan)
    torch.save(nan_weights, tmp_path / "nanw.pt")
    cases[tmp_path / "nanw.pt"] = "weights are not finite"

    torch.save({"config": tmp_path}, tmp_path / "foreign.pt")  # a class weights_only does not unpickle
    cases[tmp_path / "foreign.pt"] = "torch refuses to unpickle it"
    for bad, says in cases.items():
        with pytest.raises(DetectorError, match=says) as err:
            load_model(bad)
        assert len(str(err.value).splitlines()) == 1 and "weights_only" not in str(err.value), bad


def test_a_foreign_pickle_is_one_error_without_torch_warnings(tmp_path):
    path = tmp_path / "plain.pkl"
    path.write_bytes(pickle.dumps({"x": 1}, protocol=4))  # torch warned about the protocol first
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(DetectorError, match="not an attitude-net checkpoint"):
            load_model(path)
    assert [str(w.message) for w in caught] == []


def test_image_that_misses_the_view_is_a_failed_estimate():
    est = LearnedAttitudeEstimator(AttitudeNet(CFG).eval())
    img = np.full((40, 60, 3), 128, np.uint8)
    att = est.estimate(img, Intrinsics(2000.0, 2000.0, 30.0, 20.0, 60, 40))
    assert not att.valid and "too little" in att.reason
    black = est.estimate(np.zeros((40, 60, 3), np.uint8), Intrinsics(2000.0, 2000.0, 30.0, 20.0, 60, 40))
    assert not black.valid and "uniformly black" in black.reason
    with pytest.raises(ValueError, match="intrinsics are for a 120x80 px image, this one is 60x40"):
        est.estimate(img, Intrinsics(2000.0, 2000.0, 30.0, 20.0, 120, 80))  # QA (session 30): taken as this one's


def test_image_without_line_structure_is_a_failed_estimate():
    # Blank, white, gradient and noise images: the network would return its prior as a valid estimate.
    # Grey noise gives FastLineDetector 2-10 segments in the view, none of which passes the a-contrario test;
    # 8-px random blocks have straight edges, but too short and too few to stand out from chance.
    est = LearnedAttitudeEstimator(AttitudeNet(CFG).eval())
    intr = Intrinsics.from_fov(70.0, 1242, 375)
    rng = np.random.default_rng(0)
    ramp = np.tile(np.linspace(0, 255, 1242).astype(np.uint8)[None, :, None], (375, 1, 3))
    grey_noise = rng.integers(0, 256, (375, 1242), dtype=np.uint8)
    blocks = cv2.resize(rng.integers(0, 256, (47, 156), dtype=np.uint8), (1242, 375), interpolation=cv2.INTER_NEAREST)
    for img in (
        np.zeros((375, 1242, 3), np.uint8),
        np.full((375, 1242, 3), 255, np.uint8),
        ramp,
        rng.integers(0, 256, (375, 1242, 3), dtype=np.uint8),
        cv2.cvtColor(grey_noise, cv2.COLOR_GRAY2BGR),
        cv2.cvtColor(blocks, cv2.COLOR_GRAY2BGR),
    ):
        att = est.estimate(img, intr)
        assert not att.valid and "no line structure" in att.reason
        assert att.pitch_rad is None and att.extra["view_segments"] < est.config.min_view_segments
    # A small image the view enlarges 3.5 times: bilinear resampling makes neighbouring samples' gradients alike,
    # so the test spaces its samples one source pixel apart (view_magnification) and noise stays noise.
    tiny = cv2.cvtColor(rng.integers(0, 256, (100, 100), dtype=np.uint8), cv2.COLOR_GRAY2BGR)
    att = est.estimate(tiny, Intrinsics.from_fov(70.0, 100, 100))
    assert not att.valid and "no line structure" in att.reason


def test_real_frames_have_line_structure_in_the_view(kitti_object_root):

    est = LearnedAttitudeEstimator(AttitudeNet(CFG).eval())
    for stem in ("000001", "000007", "000014"):
        img = read_image(kitti_object_root / "image_2" / f"{stem}.png")
        intr = intrinsics_from_calib(kitti_object_root / "calib" / f"{stem}.txt", img.shape[1], img.shape[0])
        att = est.estimate(img, intr)
        # meaningful segments, measured 5-19 on the KITTI frames (attitude_net.py); the check needs 1
        assert att.valid and att.extra["view_segments"] >= 4
        # and at 15 % of the size (184 px wide: the view enlarges it 1.4 times), 6-12 measured
        small = cv2.resize(img, None, fx=0.15, fy=0.15, interpolation=cv2.INTER_AREA)
        att = est.estimate(small, intr.scaled(0.15))
        assert att.valid and att.extra["view_segments"] >= 3


def test_shipped_weights_are_small_and_load_with_weights_only():
    # tracked in git and shipped as package data (pyproject.toml): a missing file is a failure, not a skip
    assert DEFAULT_WEIGHTS.is_file(), DEFAULT_WEIGHTS
    assert DEFAULT_WEIGHTS.stat().st_size <= 10 * 2**20
    ckpt = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert {"state_dict", "config", "meta"} <= set(ckpt)


def test_shipped_weights_recover_rotations_of_the_held_out_kitti_frames(kitti_object_root):
    # 000012-000014 are held out of training. A frame's own attitude is unknown (about level), so the rotation
    # is scored as recovered relative to the estimate on the unwarped frame (geomono.metrics.attitude);
    # ATTITUDE.md: median 0.068 deg pitch, 0.283 deg roll over compare's 60 warps of the three, 0.276 deg roll over
    # ten such draws (bench/heldout_draws.py); 000013's and 000014's roll are the worst. The bounds are looser than
    # that: 15 warps, another draw.
    from geomono.metrics.attitude import recovered_perturbation_error

    est = load_default_estimator()
    rng = np.random.default_rng(7)
    errs, abs_errs, applied = [], [], []
    for stem in ("000012", "000013", "000014"):
        image = read_image(kitti_object_root / "image_2" / f"{stem}.png")
        intr = intrinsics_from_calib(kitti_object_root / "calib" / f"{stem}.txt", image.shape[1], image.shape[0])
        base = est.estimate(image, intr)
        for p, r in np.radians(rng.normal(0.0, 1.0, (5, 2))):
            att = est.estimate(perturb_image(image, intr.K, R_cam_level_from_angles(p, r)).image, intr)
            assert att.valid
            errs.append(
                recovered_perturbation_error((base.pitch_rad, base.roll_rad), (att.pitch_rad, att.roll_rad), (p, r))
            )
            abs_errs.append([att.pitch_rad - p, att.roll_rad - r])
            applied.append([p, r])
    med = np.degrees(np.median(np.abs(errs), axis=0))
    # measured 0.060 / 0.222 deg, where an estimator that sees no change errs by the applied angles, 0.455 / 0.539
    # (QA, session 30: the roll bound of 0.5 deg passed one that recovered a tenth of the roll); the roll bound is
    # issue 7's target, 0.3 deg (it was 0.35, the issue audit of session 31)
    assert med[0] < 0.15 and med[1] < 0.3, med
    assert np.all(med < 0.6 * np.degrees(np.median(np.abs(applied), axis=0))), med
    # absolute errors include the frame's own attitude and the net's bias on an unseen scene
    assert np.all(np.degrees(np.median(np.abs(abs_errs), axis=0)) < 2.5)


def test_cli_attitude_method_learned(cli, kitti_object_root, tmp_path):
    out = tmp_path / "a.jsonl"
    res = cli(
        "attitude",
        kitti_object_root / "image_2" / "000012.png",
        "--calib",
        kitti_object_root / "calib" / "000012.txt",
        "--method",
        "learned",
        "--out",
        out,
    )
    assert res.returncode == 0, res.stderr
    rec = __import__("json").loads(out.read_text().splitlines()[0])
    assert rec["frame"] == "000012" and rec["valid"] is True
    assert abs(rec["pitch_deg"]) < 3.0 and abs(rec["roll_deg"]) < 3.0 and rec["pitch_std_deg"] > 0
    # the command's angles are the shipped estimator's (a plumbing test; its accuracy is the held-out test's)
    img = read_image(kitti_object_root / "image_2" / "000012.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000012.txt", img.shape[1], img.shape[0])
    att = load_default_estimator().estimate(img, intr)
    assert rec["pitch_deg"] == pytest.approx(math.degrees(att.pitch_rad), abs=1e-6)
    assert rec["roll_deg"] == pytest.approx(math.degrees(att.roll_rad), abs=1e-6)


def test_batches_mix_real_and_extra_frames_by_the_real_fraction():
    from types import SimpleNamespace

    from detector.attitude_train import make_batch

    rng = np.random.default_rng(5)
    K = KITTI_K * [[0.4], [0.4], [1]]
    real = [TrainFrame("real", np.zeros((150, 500), np.float32), K, np.eye(3))]
    # the extra frame's base attitude is part of its label: 2 deg pitch on top of the applied rotation
    extra = [TrainFrame("extra", np.ones((150, 500), np.float32), K, R_cam_level_from_angles(math.radians(2.0), 0.0))]
    args = SimpleNamespace(sigma_deg=0.0, max_deg=0.0, yaw_max_deg=0.0, real_fraction=0.25)
    x, y = make_batch(real, rng, 400, CFG, args, augment=False, extra=extra)
    from_extra = x.reshape(400, -1).amax(dim=1) > 0.5
    assert 0.68 < float(from_extra.float().mean()) < 0.82  # 75 % expected
    pitch_deg = np.degrees(y["pitch_rad"].numpy())
    assert np.allclose(pitch_deg[from_extra.numpy()], 2.0, atol=1e-4)
    assert np.allclose(pitch_deg[~from_extra.numpy()], 0.0, atol=1e-4)
    x_real, _ = make_batch(real, rng, 20, CFG, args, augment=False)  # no extra: every sample is real
    assert float(x_real.max()) == 0.0


def test_pair_batches_keep_the_real_fraction_and_pair_two_rotations_of_one_real_frame():
    from types import SimpleNamespace

    from detector.attitude_train import make_batch

    rng = np.random.default_rng(6)
    K = KITTI_K * [[0.4], [0.4], [1]]
    real = [TrainFrame(f"real{i}", np.full((150, 500), 0.1 * i, np.float32), K, np.eye(3)) for i in range(3)]
    extra = [TrainFrame("extra", np.ones((150, 500), np.float32), K, np.eye(3))]
    args = SimpleNamespace(sigma_deg=1.0, max_deg=5.0, yaw_max_deg=0.0, real_fraction=0.5, pair_weight=1.0)
    x, y = make_batch(real, rng, 400, CFG, args, augment=False, extra=extra)
    from_extra = (x.reshape(400, -1).amax(dim=1) > 0.5).numpy()
    assert 0.42 < float(from_extra.mean()) < 0.58  # half the samples real, as without pairs
    pairs = y["pairs"].numpy()
    assert len(pairs) > 60 and np.all(pairs[:, 1] == pairs[:, 0] + 1)
    assert not from_extra[pairs].any()  # only real frames are paired
    # both members show the same frame (its grey level) under different rotations
    level = x.reshape(400, -1).amax(dim=1).numpy()
    assert np.allclose(level[pairs[:, 0]], level[pairs[:, 1]])
    assert np.all(y["roll_rad"].numpy()[pairs[:, 0]] != y["roll_rad"].numpy()[pairs[:, 1]])
    # no pairs without the pair loss
    args.pair_weight = 0.0
    assert "pairs" not in make_batch(real, rng, 32, CFG, args, augment=False, extra=extra)[1]


def test_the_pair_loss_is_blind_to_an_offset_shared_by_a_pair_and_sees_a_wrong_difference():
    from detector.attitude_train import loss_fn

    y = {
        "pitch_rad": torch.tensor([0.01, 0.03]),
        "roll_rad": torch.tensor([-0.02, 0.01]),
        "pairs": torch.tensor([[0, 1]]),
    }
    y.update({k: torch.zeros(2) for k in ("horizon_offset", "horizon_slope_rad", "vp_x", "vp_y")})

    def heads_for(pitch, roll):
        # heads whose angles through g are (pitch, roll): the true heads of that attitude
        t = [targets_from_angles(p, r, 0.0) for p, r in zip(pitch, roll)]
        h = {k: torch.tensor([ti[k] for ti in t], dtype=torch.float32) for k in t[0]}
        h.update(log_b_pitch=torch.zeros(2), log_b_roll=torch.zeros(2))
        return h

    shifted = heads_for([0.01 + 0.02, 0.03 + 0.02], [-0.02 - 0.01, 0.01 - 0.01])  # both off by the same angles
    _, parts = loss_fn(shifted, y, 0.3, pair_weight=1.0)
    assert parts["pair_deg"] < 1e-3
    wrong = heads_for([0.01, 0.03 + 0.02], [-0.02, 0.01])  # the second off by 0.02 rad of pitch alone
    loss_w, parts = loss_fn(wrong, y, 0.3, pair_weight=1.0)
    assert abs(parts["pair_deg"] - math.degrees(0.02)) < 1e-2
    loss_0, parts_0 = loss_fn(wrong, y, 0.3, pair_weight=0.0)
    assert "pair_deg" not in parts_0 and abs(float(loss_w - loss_0) - math.degrees(0.02)) < 1e-2


def test_cutout_sets_one_rectangle_to_one_grey_and_leaves_the_rest():
    from detector.attitude_train import cutout

    view = np.random.default_rng(0).uniform(0.0, 1.0, (CFG.height_px, CFG.width_px)).astype(np.float32)
    out = cutout(view, np.random.default_rng(1))
    changed = out != view
    rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
    assert len(rows) >= 0.1 * CFG.height_px - 1 and len(cols) >= 0.1 * CFG.width_px - 1
    assert len(rows) <= 0.35 * CFG.height_px and len(cols) <= 0.35 * CFG.width_px
    box = out[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    assert np.all(box == box.flat[0]) and 0.05 <= box.flat[0] <= 0.95  # one grey over the whole rectangle
    assert np.array_equal(out[~changed], view[~changed]) and view.max() <= 1.0  # the input is not modified
    assert np.array_equal(cutout(view, np.random.default_rng(1)), out)  # seeded


def test_batches_without_cutout_are_those_of_the_training_before_the_option():
    # --cutout 0 (the default) draws nothing more from the generator: the documented command trains as before
    from types import SimpleNamespace

    from detector.attitude_train import make_batch

    K = KITTI_K * [[0.4], [0.4], [1]]
    frames = [TrainFrame("f", np.random.default_rng(2).uniform(0, 1, (150, 500)).astype(np.float32), K, np.eye(3))]
    base = {"sigma_deg": 1.0, "max_deg": 5.0, "yaw_max_deg": 2.0, "real_fraction": 1.0}
    x0, _ = make_batch(frames, np.random.default_rng(3), 8, CFG, SimpleNamespace(**base))
    x1, _ = make_batch(frames, np.random.default_rng(3), 8, CFG, SimpleNamespace(**base, cutout=0.0))
    x2, _ = make_batch(frames, np.random.default_rng(3), 8, CFG, SimpleNamespace(**base, cutout=1.0))
    assert torch.equal(x0, x1)
    assert not torch.equal(x0, x2)


def test_the_batch_stream_gives_the_batches_and_resume_states_of_a_plain_loop():
    # batches made ahead on a second thread are those of calling make_batch in turn, and rng_state is the
    # state after the batch handed out (what a checkpoint saves), not after the one being made ahead
    from types import SimpleNamespace

    from detector.attitude_train import BatchStream, make_batch

    K = KITTI_K * [[0.4], [0.4], [1]]
    frames = [TrainFrame("f", np.random.default_rng(2).uniform(0, 1, (150, 500)).astype(np.float32), K, np.eye(3))]
    args = SimpleNamespace(sigma_deg=1.0, max_deg=5.0, yaw_max_deg=2.0, real_fraction=1.0)
    plain = np.random.default_rng(4)
    stream = BatchStream(lambda g: make_batch(frames, g, 4, CFG, args), np.random.default_rng(4))
    try:
        assert stream.rng_state == np.random.default_rng(4).bit_generator.state  # before any batch is handed out
        for _ in range(3):
            x_plain, y_plain = make_batch(frames, plain, 4, CFG, args)
            x, y = stream.next()
            assert torch.equal(x, x_plain)
            assert all(torch.equal(y[k], y_plain[k]) for k in y_plain)
            assert stream.rng_state == plain.bit_generator.state
    finally:
        stream.close()
    resumed = np.random.default_rng(0)
    resumed.bit_generator.state = stream.rng_state  # a resume from that state goes on with the next batch
    assert torch.equal(make_batch(frames, resumed, 4, CFG, args)[0], make_batch(frames, plain, 4, CFG, args)[0])


def test_dashcam_frames_come_with_the_chessboard_intrinsics(dashcam_root):
    from detector.attitude_train import DASHCAM_K, load_dashcam_frames

    frames = load_dashcam_frames(dashcam_root.parent, CFG)
    assert len(frames) == 8 and all(f.name.startswith("dashcam_") for f in frames)
    for f in frames:
        s = 2.0 * CFG.focal_px / 1156.0  # prefiltered to about twice the canonical focal length
        assert f.image.shape == (round(720 * s), round(1280 * s))
        assert np.allclose(f.K[:2], DASHCAM_K[:2] * s) and np.array_equal(f.R_cam_level, np.eye(3))


class _BorderReader(torch.nn.Module):
    """A 'network' that reads roll from nothing but the black border: the difference between the top-left and
    the top-right corner's share of black pixels."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg

    def forward(self, x):
        h, w = x.shape[2] // 2, x.shape[3] // 4
        black = (x <= 0.0).float()
        slope = black[:, 0, :h, :w].mean(dim=(1, 2)) - black[:, 0, :h, -w:].mean(dim=(1, 2))
        zero = torch.zeros(len(x))
        return {"horizon_offset": zero, "horizon_slope_rad": slope, "vp_x": zero, "vp_y": zero}


def test_the_border_probe_tells_a_net_that_reads_the_border_from_one_that_reads_the_scene():
    from detector.attitude_net import border_probe

    rng = np.random.default_rng(7)
    image = (rng.uniform(0.2, 1.0, (375, 1242)) * 255).astype(np.uint8)  # no black pixel of its own
    wide = AttitudeNetConfig(focal_px=160.0)  # a view that shows the image's edges
    own, shared = border_probe(_BorderReader(wide), image, KITTI_K)["roll"]
    assert abs(own) > 0.5 and abs(shared) < 1e-9  # it reads the warp from the border, and nothing without it
    probe = border_probe(_BorderReader(CFG), image, KITTI_K)
    assert probe["border_fraction"] == 0.0 and probe["roll"] == (0.0, 0.0)  # the shipped view shows no border
    # where the view shows no border the probe's two inputs are the same, whatever the net
    net = AttitudeNet(CFG).eval()
    p = border_probe(net, image, KITTI_K)
    assert p["pitch"][0] == p["pitch"][1] and p["roll"][0] == p["roll"][1]
    p = border_probe(AttitudeNet(wide).eval(), image, KITTI_K)  # and where it does, they differ
    assert p["border_fraction"] > 0.0 and p["pitch"][0] != p["pitch"][1]


def test_the_shipped_net_does_not_read_warps_from_their_border(kitti_object_root):
    # With a view wider than a KITTI frame, a net trained on warped frames reads the warp from the slope of the
    # image's black edge (ATTITUDE.md, session 20). The shipped view stays inside the frame for +-2 deg warps,
    # so there is no border to read: the probe's two differences agree.
    from detector.attitude_net import border_probe

    model = load_model(DEFAULT_WEIGHTS)
    for stem in ("000012", "000013", "000014"):
        img = read_image(kitti_object_root / "image_2" / f"{stem}.png")
        K = intrinsics_from_calib(kitti_object_root / "calib" / f"{stem}.txt", img.shape[1], img.shape[0]).K
        probe = border_probe(model, img, K)
        assert probe["border_fraction"] == 0.0
        for angle in ("pitch", "roll"):
            own, shared = probe[angle]
            # with no border the two readings see the same pixels (so they agree by construction); the read change
            # is at least a quarter of the 4 deg applied, in the right direction (measured 1.41-3.77; a review,
            # session 34: the bound of 0.3 passed a net that read 8 % of it)
            assert abs(own - shared) < 1e-6 and own > 1.0


def test_orientation_channels_give_the_double_angle_of_an_edge_free_of_its_contrast():
    from detector.attitude_net import orientation_channels

    h, w = CFG.height_px, CFG.width_px
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for edge_deg in (0.0, 30.0, 90.0, 135.0):
        t = math.radians(edge_deg)
        across = -math.sin(t) * (xx - w / 2) + math.cos(t) * (yy - h / 2)  # signed distance to the edge, px
        side = 0.5 + 0.5 * np.tanh(across / 1.5)  # a slightly blurred step, as a camera takes it
        out = []
        for contrast in (0.3, 0.6):
            img = torch.from_numpy((0.2 + contrast * side).astype(np.float32))[None, None]
            out.append(orientation_channels(img)[0, :, h // 2, w // 2].numpy())
        phi = t + math.pi / 2  # the gradient runs across the edge
        for o in out:
            assert np.allclose(o[:2], [math.cos(2 * phi), math.sin(2 * phi)], atol=0.03)
        # well above the energy floor only the energy channel sees the contrast
        assert np.allclose(out[0][:2], out[1][:2], atol=0.02) and out[1][2] > out[0][2] + 0.2
    flat = orientation_channels(torch.full((1, 1, h, w), 0.5))
    assert torch.all(flat[:, :2] == 0) and torch.allclose(flat[:, 2], torch.tensor(-1.0))
    # mirroring the view negates the double angle's sine, as it does a roll
    img = torch.rand(1, 1, h, w, generator=torch.Generator().manual_seed(0))
    a, b = orientation_channels(img), orientation_channels(torch.flip(img, dims=[3]))
    assert torch.allclose(torch.flip(b, dims=[3]), a * torch.tensor([1.0, -1.0, 1.0])[:, None, None], atol=1e-5)


def test_a_net_with_orientation_channels_round_trips_and_older_checkpoints_load_without_them(tmp_path):
    from detector.attitude_train import build_parser, net_config

    assert net_config(build_parser().parse_args([])) == AttitudeNetConfig()  # without the flag: the grey-only net
    cfg = net_config(build_parser().parse_args(["--orientation"]))
    assert cfg.orientation and cfg == AttitudeNetConfig(orientation=True)
    model = AttitudeNet(cfg).eval()
    x = torch.rand(2, 1, cfg.height_px, cfg.width_px, generator=torch.Generator().manual_seed(1))
    save_checkpoint(tmp_path / "net.pt", model)
    again = load_model(tmp_path / "net.pt")
    assert again.cfg == cfg
    assert all(torch.equal(model(x)[k], again(x)[k]) for k in model(x))
    # a checkpoint written before the option has no such key: it loads as the grey-only net it is
    old = AttitudeNet(CFG).eval()
    d = CFG.to_dict()
    del d["orientation"]
    torch.save({"state_dict": old.state_dict(), "config": d, "meta": {}}, tmp_path / "old.pt")
    assert load_model(tmp_path / "old.pt").cfg == CFG


@pytest.mark.parametrize(
    "flag, value",
    [("--steps", "0"), ("--val-per-frame", "0"), ("--real-fraction", "2"), ("--threads", "0"), ("--sigma-deg", "nan")],
)
def test_the_training_refuses_flags_out_of_range_in_one_line(flag, value, capsys):
    # the audit of session 28: --steps 0 and --val-per-frame 0 were tracebacks from deep in the run, and
    # --real-fraction 2 divided by zero with --pair-weight
    import detector.attitude_train as at

    with pytest.raises(SystemExit) as exc:
        at.build_parser().parse_args([flag, value])
    assert exc.value.code == 2
    assert f"argument {flag}: expected" in capsys.readouterr().err


def test_a_checkpoint_from_before_threads_was_recorded_still_resumes(tmp_path):
    # the review of session 28: a .last written while --threads was free could not be resumed at all
    from detector.attitude_train import check_resume_flags
    from geomono.errors import InputError

    check_resume_flags(tmp_path / "x.last", {"steps": 2}, {"steps": 2, "threads": 1})
    with pytest.raises(InputError, match="--threads 2 in the checkpoint, 1 now"):
        check_resume_flags(tmp_path / "x.last", {"steps": 2, "threads": 2}, {"steps": 2, "threads": 1})


def test_a_training_resumes_only_with_the_flags_it_was_started_with(kitti_object_root, tmp_path):
    import detector.attitude_train as at
    from geomono.errors import InputError

    data = kitti_object_root.parent.parent  # the shared data folder
    out = tmp_path / "net.pt"
    flags = ["--data", str(data), "--out", str(out), "--steps", "2", "--batch", "2", "--val-per-frame", "1"]
    flags += ["--eval-every", "2", "--seed", "3"]
    assert at.main(flags) == 0
    before = torch.load(out, weights_only=True)["state_dict"]
    # QA (session 23): a resume to more --steps failed inside the restored schedule; another --lr or --batch was
    # accepted and ignored (the restored schedule kept the old rate)
    # the audit of session 28: another --threads sums the gradients in another order (they differ by 4e-4)
    for changed, value in (("--steps", "4"), ("--lr", "0.5"), ("--batch", "4"), ("--threads", "2")):
        i = flags.index(changed) + 1 if changed in flags else None
        again = flags[:i] + [value] + flags[i + 1 :] if i else [*flags, changed, value]
        with pytest.raises(InputError, match=f"cannot resume: {changed} .* in the checkpoint, .* now"):
            at.main([*again, "--resume"])
    # the same flags (the log's cadence is free): it continues, here with nothing left to do
    assert at.main([*flags, "--resume", "--eval-every", "1"]) == 0
    after = torch.load(out, weights_only=True)["state_dict"]
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_a_damaged_resume_file_is_one_error_and_a_fresh_run_starts_its_log_afresh(kitti_object_root, tmp_path):
    # A kill while OUT.last was written left a torn file (the save was not atomic) and --resume raised a
    # traceback; a second run into the same --out appended to the first run's log
    import json

    import detector.attitude_train as at
    from geomono.errors import InputError

    data = kitti_object_root.parent.parent
    out = tmp_path / "net.pt"
    flags = ["--data", str(data), "--out", str(out), "--steps", "4", "--batch", "2", "--val-per-frame", "1"]
    flags += ["--eval-every", "2", "--seed", "3"]
    for _ in range(2):
        assert at.main(flags) == 0
    log = out.with_suffix(".pt.log.jsonl")
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [2, 4]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary file left
    last = out.with_suffix(".pt.last")
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    with pytest.raises(InputError, match="cannot resume, not a readable checkpoint"):
        at.main([*flags, "--resume"])


def test_a_blank_image_narrower_than_the_view_or_padded_with_black_is_no_estimate(kitti_object_root):
    # The structure check counted the straight edge between a narrow image and the view's black fill as a
    # segment: a uniform grey 700x230 image read as valid (pitch -3 deg). Black padding around a crop hid the
    # border from the gate: 000012's pitch moved by 2.4 deg, valid.
    est = load_default_estimator()
    for w, h in ((700, 230), (660, 215)):
        att = est.estimate(np.full((h, w, 3), 128, np.uint8), Intrinsics(721.5, 721.5, w / 2 - 0.5, h / 2 - 0.5, w, h))
        assert not att.valid and "no line structure" in att.reason, (w, h, att.extra)
        assert 0.0 < att.extra["border_fraction"] <= est.config.max_border_fraction
    img = read_image(kitti_object_root / "image_2" / "000012.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000012.txt", img.shape[1], img.shape[0])
    padded = np.zeros_like(img)
    cy, cx = img.shape[0] // 2, img.shape[1] // 2
    padded[cy - 70 : cy + 70, cx - 200 : cx + 200] = img[cy - 70 : cy + 70, cx - 200 : cx + 200]
    att = est.estimate(padded, intr)
    assert not att.valid and "covers too little" in att.reason and att.extra["border_fraction"] > 0.5
    assert est.estimate(img, intr).valid  # the frame itself


def test_a_reading_at_the_edge_of_the_trained_range_says_so_and_inputs_are_read_as_the_cli_reads_them(
    kitti_object_root,
):
    est = load_default_estimator()
    img = read_image(kitti_object_root / "image_2" / "000012.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000012.txt", img.shape[1], img.shape[0])
    level = est.estimate(img, intr)
    assert level.valid and level.reason is None
    tilted = est.estimate(perturb_image(img, intr.K, R_cam_level_from_angles(np.radians(6.0), 0.0)).image, intr)
    assert tilted.valid and math.degrees(tilted.pitch_rad) > 4.0
    assert "the tilt may be larger" in tilted.reason
    # the angle and its sign said (QA, session 36: "a reading of 5.1 deg" of a roll of -5.1), for the fusion too
    assert tilted.reason.startswith(f"pitch {math.degrees(tilted.pitch_rad):+.1f} deg: at the edge")
    assert tilted.extra["at_range_edge"] == ("pitch",) and level.extra["at_range_edge"] == ()
    # a 16-bit, a float and a grey copy read as the 8-bit image (the API took any array: a float image in 0..1
    # read as blank, one with a NaN patch as valid with no angles)
    for other in (img.astype(np.uint16) * 257, img.astype(np.float32) / 255.0, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)):
        att = est.estimate(other, intr)
        assert att.valid and abs(att.pitch_rad - level.pitch_rad) < math.radians(0.2)
    nan = img.astype(np.float32) / 255.0
    nan[100:150, 300:400] = np.nan
    att = est.estimate(nan, intr)
    # valid with finite angles, or invalid with none: never "valid with no angles" (audit, session 33: the check
    # before passed that very case)
    if att.valid:
        assert math.isfinite(att.pitch_rad) and math.isfinite(att.roll_rad)
    else:
        assert att.pitch_rad is None and att.roll_rad is None and att.reason


def test_black_bars_are_uniform_edge_rows_and_columns_not_a_dark_sky():
    from detector.attitude_net import black_bars

    img = np.full((60, 80, 3), 90, np.uint8)
    img[:8] = 0
    img[-5:] = 0
    img[:, :3] = 0
    img[:, -4:] = 0
    assert black_bars(img) == (8, 5, 3, 4)
    assert black_bars(np.where(img == 0, 2, img)) == (8, 5, 3, 4)  # at most 2: a compressed bar's black
    sky = img.copy()
    sky[:20] = np.random.default_rng(0).integers(0, 3, (20, 80, 3))  # very dark, but not one value
    assert black_bars(sky)[0] == 0
    assert black_bars(np.zeros((4, 6), np.uint8)) == (4, 0, 0, 0) and black_bars(img[30:31, 10:20]) == (0, 0, 0, 0)


def test_huge_or_non_finite_network_outputs_are_no_estimate(monkeypatch, kitti_object_root):
    # a finite but huge log-scale head overflowed math.exp: a traceback
    est = load_default_estimator()
    img = read_image(kitti_object_root / "image_2" / "000012.png")
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000012.txt", img.shape[1], img.shape[0])
    real = est.predict_heads
    # and one past the scales the loss trains (log b <= 3, a std of 28 deg) is no reading (session 28's audit)
    for bad in (1e4, math.nan, 3.5):

        def heads(views, bad=bad):
            out = real(views)
            out["log_b_roll"] = np.array([bad])
            return out

        monkeypatch.setattr(est, "predict_heads", heads)
        att = est.estimate(img, intr)
        assert not att.valid and "not finite or out of range" in att.reason


def test_a_resumed_log_keeps_its_lines_up_to_the_step_past_torn_or_odd_ones(tmp_path):
    from detector.attitude_train import _trim_log

    log = tmp_path / "net.pt.log.jsonl"
    log.write_text('{"step": 2}\n{"step": 4, "lo\nnull\n{"step": 6}\n[1]\n{"step": 8}\n')
    _trim_log(log, 6)
    assert log.read_text() == '{"step": 2}\n{"step": 6}\n'
    _trim_log(log, 0)
    assert log.read_text() == ""
