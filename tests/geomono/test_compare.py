import json
import math
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from geomono.attitude import Attitude
from geomono.camera import Intrinsics
from geomono.compare import (
    compare,
    format_table,
    fuse_frame,
    fuse_sequence,
    read_ground_truth,
    write_plots,
    write_yud_root,
)
from geomono.errors import CalibFormatError, InputError
from geomono.images import read_image
from geomono.kitti import intrinsics_from_calib, write_attitude_csv
from geomono.rectify import perturb_image
from geomono.rotation import R_cam_level_from_angles
from geomono.smoothing import SmootherConfig


def tiny_root(root, stems=("000000", "000001")):
    """A ground-truth folder of black 8x8 frames and their calibs, without attitude.csv."""
    from geomono.kitti import calib_from_intrinsics, write_calib

    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    for stem in stems:
        cv2.imwrite(str(root / "image_2" / f"{stem}.png"), np.zeros((8, 8, 3), np.uint8))
        write_calib(root / "calib" / f"{stem}.txt", calib_from_intrinsics(Intrinsics(100, 100, 4, 4, 8, 8)))
    return root


def make_root(kitti_root, out, frames=("000012", "000013"), per_frame=2, seed=0, scale=0.5):
    """A small ground-truth folder of perturbed real KITTI frames (downscaled for speed)."""
    rng = np.random.default_rng(seed)
    (out / "image_2").mkdir(parents=True)
    (out / "calib").mkdir()
    rows = []
    from geomono.images import resize
    from geomono.kitti import calib_from_intrinsics, write_calib

    for name in frames:
        img = read_image(kitti_root / "image_2" / f"{name}.png")
        intr = intrinsics_from_calib(kitti_root / "calib" / f"{name}.txt", img.shape[1], img.shape[0])
        img, intr = resize(img, intr, scale)
        for k in range(per_frame):
            p, r = np.radians(rng.normal(0.0, 1.0, 2))
            stem = f"{name}_{k}"
            cv2.imwrite(
                str(out / "image_2" / f"{stem}.png"), perturb_image(img, intr.K, R_cam_level_from_angles(p, r)).image
            )
            write_calib(out / "calib" / f"{stem}.txt", calib_from_intrinsics(intr))
            rows.append((stem, p, r))
    write_attitude_csv(out / "attitude.csv", rows)
    return rows


class Oracle:
    """The truth plus an offset (one for all frames, or one per frame), in frame order; fails on the frames listed."""

    def __init__(self, rows, offset_deg=(0.0, 0.0), std_deg=0.5, fail=(), time_ms=2.0):
        self.rows, self.i = rows, 0
        self.off = np.broadcast_to(np.radians(offset_deg), (len(rows), 2))
        self.std, self.fail, self.time_ms = math.radians(std_deg), set(fail), time_ms

    def __call__(self, image, intr):
        frame, p, r = self.rows[self.i]
        off = self.off[self.i]
        time_ms = self.time_ms if np.isscalar(self.time_ms) else self.time_ms[self.i]  # one for all, or per frame
        self.i += 1
        if frame in self.fail:
            return Attitude.invalid("test failure", time_ms=time_ms)
        return Attitude(p + off[0], r + off[1], None, self.std, self.std, True, time_ms=time_ms)


def test_ground_truth_needs_attitude_csv(tmp_path):
    with pytest.raises(InputError):
        read_ground_truth(tmp_path)
    # audit (session 33): with image_2/ and calib/ there, the missing attitude.csv was a CalibFormatError, not the
    # InputError the docstring names (the empty folder above stopped at image_2/)
    (tmp_path / "image_2").mkdir()
    (tmp_path / "calib").mkdir()
    with pytest.raises(InputError, match="no attitude.csv"):
        read_ground_truth(tmp_path)


def test_fusion_is_the_inverse_variance_mean_and_inflates_outliers_onto_the_gate():
    a = Attitude(math.radians(1.0), math.radians(-0.5), None, math.radians(0.4), math.radians(0.8), True, time_ms=3)
    b = Attitude(math.radians(1.6), math.radians(0.1), None, math.radians(0.3), math.radians(0.2), True, time_ms=5)
    f = fuse_frame([a, b])
    assert f.valid and f.time_ms == 8
    for name, (x1, s1), (x2, s2) in [("pitch", (1.0, 0.4), (1.6, 0.3)), ("roll", (-0.5, 0.8), (0.1, 0.2))]:
        w1, w2 = 1 / s1**2, 1 / s2**2
        # the filter starts from a diffuse prior, so the first measurement enters once: the mean exactly (the
        # video filter's 5-deg start, used before, counted the first twice over: 0.08 % of the gap off here,
        # 7 % with two 2-deg stds)
        assert math.degrees(getattr(f, f"{name}_rad")) == pytest.approx((w1 * x1 + w2 * x2) / (w1 + w2), abs=1e-7)
        assert math.degrees(getattr(f, f"{name}_std_rad")) == pytest.approx(math.sqrt(1 / (w1 + w2)), rel=1e-6)
    r = fuse_frame([b, a])  # the order of the inputs does not matter
    assert (r.pitch_rad, r.roll_rad) == pytest.approx((f.pitch_rad, f.roll_rad), abs=1e-12)
    outlier = Attitude(math.radians(9.0), math.radians(0.0), None, math.radians(1.0), math.radians(1.0), True)
    gate_sq = SmootherConfig().gate_threshold(1)  # 4.42 sigma
    for inputs in ([a, outlier], [outlier, a]):
        # the more confident measurement starts the filter; the other's pitch lies beyond the gate, so its variance
        # is inflated until it lies on it (Chang 2014), which moves the pitch by P g^2 / d; its roll passes as it is
        g = fuse_frame(inputs)
        assert g.extra["inputs"] == ["used", "used"]
        P, d = 0.4**2, 9.0 - 1.0
        inflated = math.sqrt(d * d / gate_sq - P)
        assert g.extra["inflated_std"] == [{}, {"pitch": pytest.approx(inflated / 1.0)}][:: 1 if inputs[0] is a else -1]
        assert math.degrees(g.pitch_rad) == pytest.approx(1.0 + P * gate_sq / d, abs=1e-7)
        assert math.degrees(g.pitch_std_rad) == pytest.approx(math.sqrt(P * inflated**2 / (P + inflated**2)), rel=1e-6)
        w1, w2 = 1 / 0.8**2, 1 / 1.0**2
        assert math.degrees(g.roll_rad) == pytest.approx((w1 * -0.5 + w2 * 0.0) / (w1 + w2), abs=1e-7)

    # continuous at the gate (a measurement just past it was left out: the fused pitch jumped back to a's 1.0),
    # and the farther the other lies beyond it, the less it pulls
    def pitch_with(x2_deg: float) -> float:
        other = Attitude(math.radians(x2_deg), math.radians(-0.5), None, math.radians(1.0), math.radians(0.8), True)
        return math.degrees(fuse_frame([a, other]).pitch_rad)

    # a wider configured gate than the updates' own: still inflated onto it, not then rejected (a review)
    wider = SmootherConfig(gate_probability=1 - 1e-13)  # 7.4 sigma
    far = replace(outlier, pitch_rad=math.radians(12.0))
    g = fuse_frame([a, far], config=wider)
    assert g.extra["inputs"] == ["used", "used"] and "pitch" in g.extra["inflated_std"][1]
    assert math.degrees(g.pitch_rad) == pytest.approx(1.0 + 0.4**2 * wider.gate_threshold(1) / 11.0, abs=1e-7)
    edge = 1.0 + math.sqrt(gate_sq * (0.4**2 + 1.0**2))
    assert pitch_with(edge + 1e-6) == pytest.approx(pitch_with(edge - 1e-6), abs=1e-5)
    assert pitch_with(edge - 1e-6) - 1.0 == pytest.approx(0.4**2 / (0.4**2 + 1.0) * (edge - 1.0), rel=1e-5)
    pulls = [pitch_with(x) - 1.0 for x in (edge, edge + 2.0, edge + 10.0, edge + 50.0)]
    assert all(p > q > 0 for p, q in zip(pulls, pulls[1:]))
    # a confident wrong measurement wins the disagreement: why the stds must be calibrated
    confident = Attitude(math.radians(9.0), math.radians(-0.5), None, math.radians(0.1), math.radians(0.1), True)
    assert math.degrees(fuse_frame([a, confident]).pitch_rad) == pytest.approx(9.0 - 0.1**2 * gate_sq / 8.0, abs=1e-7)
    only = fuse_frame([Attitude.invalid("none"), b])
    assert math.degrees(only.pitch_rad) == pytest.approx(1.6, abs=0.01)
    assert not fuse_frame([Attitude.invalid("x"), None]).valid
    # an angle no input measured is no estimate (it was the filter's start value, roll 0 with a 5-deg std)
    pitch_only = Attitude(math.radians(1.6), None, None, math.radians(0.3), None, False, reason="roll unobservable")
    f = fuse_frame([pitch_only, pitch_only])
    assert not f.valid and f.roll_rad is None and f.reason == "roll unobservable: no input measured it"
    assert math.degrees(fuse_frame([pitch_only, a]).roll_rad) == pytest.approx(-0.5, abs=1e-7)  # a's roll alone


def test_a_reading_another_input_puts_beyond_its_trained_range_is_left_out():
    """The learned net reads +-5 deg (past it it saturates: a 12-deg pitch read 2): where the classical estimate is
    confidently beyond that, the net's reading of that angle is no measurement of it (YUD, session 34: cameras
    pitched up to 30 deg, the net's readings there 5 deg off in the median)."""
    rad = math.radians

    def learned(p, r):
        a = Attitude(rad(p), rad(r), None, rad(0.3), rad(0.4), True)
        return replace(a, extra={"trained_range_deg": 5.0})

    steep = Attitude(rad(12.0), rad(1.0), None, rad(0.1), rad(0.1), True)
    for inputs in ([learned(2.0, 1.2), steep], [steep, learned(2.0, 1.2)]):
        f = fuse_frame(inputs)
        beyond = f.extra["beyond_trained_range"]
        assert beyond == ([["pitch"], []] if inputs[0] is not steep else [[], ["pitch"]])
        # counted as rejected (`run --method fused` takes no yaw from an input whose pitch was left out; the review
        # of this rule found the learned yaw taken with the classical pitch while the input read "used")
        assert f.extra["inputs"] == (
            ["rejected pitch", "used"] if inputs[0] is not steep else ["used", "rejected pitch"]
        )
        assert math.degrees(f.pitch_rad) == pytest.approx(12.0, abs=1e-9)  # the classical pitch alone
        w1, w2 = 1 / 0.4**2, 1 / 0.1**2  # the roll, within the range, still fused
        assert math.degrees(f.roll_rad) == pytest.approx((w1 * 1.2 + w2 * 1.0) / (w1 + w2), abs=1e-7)
    # within the range, or beyond it by less than 3 of its stds (6 - 3 x 0.5 < 5): the net's pitch is still an input
    # (the gate then judges the two pitches, 2.8 and 4.0 deg apart: the less confident one's variance is inflated)
    within = Attitude(rad(4.8), 0.0, None, rad(0.1), rad(0.1), True)
    unsure = Attitude(rad(6.0), 0.0, None, rad(0.5), rad(0.1), True)
    for other, less_sure in ((within, 0), (unsure, 1)):
        f = fuse_frame([learned(2.0, 0.0), other])
        assert "beyond_trained_range" not in f.extra and f.extra["inputs"] == ["used", "used"]
        assert [sorted(x) for x in f.extra["inflated_std"]] == [["pitch"] if i == less_sure else [] for i in (0, 1)]
    # both of its angles beyond the range: "rejected", not "missing" (it measured them)
    steeper = Attitude(rad(12.0), rad(-9.0), None, rad(0.1), rad(0.1), True)
    f = fuse_frame([learned(2.0, 1.2), steeper])
    assert f.extra["beyond_trained_range"] == [["pitch", "roll"], []] and f.extra["inputs"] == ["rejected", "used"]
    # an input without a trained range is never left out, however far the other input's angle lies
    plain = Attitude(rad(2.0), rad(1.2), None, rad(0.3), rad(0.4), True)
    assert "beyond_trained_range" not in fuse_frame([plain, steep]).extra
    # QA (session 36): a reading the net itself puts at the edge of its range (the dashcam clip's level roll read
    # -5.2 deg, with a calibrated std under the classical one's) outweighed a classical roll of about 0; left out
    # where another input measures that angle, kept where none does
    edge = replace(learned(1.0, -5.2), extra={"trained_range_deg": 5.0, "at_range_edge": ("roll",)})
    level = Attitude(rad(1.1), rad(0.3), None, rad(0.2), rad(0.7), True)
    f = fuse_frame([edge, level])
    assert f.extra["beyond_trained_range"] == [["roll"], []] and f.extra["inputs"] == ["rejected roll", "used"]
    assert math.degrees(f.roll_rad) == pytest.approx(0.3, abs=1e-9)
    no_roll = Attitude(rad(1.1), None, None, rad(0.2), None, True)
    f = fuse_frame([edge, no_roll])
    assert "beyond_trained_range" not in f.extra and math.degrees(f.roll_rad) == pytest.approx(-5.2, abs=1e-9)


def test_a_valid_estimate_with_a_nan_angle_is_a_failure_in_every_statistic(tmp_path):
    # it counted as estimated (failure rate 0) while its angle left the error statistics and the horizon AUC
    # counted it as a failure
    root = tiny_root(tmp_path / "gt")
    write_attitude_csv(root / "attitude.csv", [(s, 0.0, 0.0) for s in ("000000", "000001")])

    def buggy(image, intr):
        return Attitude(math.nan, 0.0, pitch_std_rad=0.01, roll_std_rad=0.01, valid=True)

    s = compare(root, {"classical": buggy}, ["classical"], progress=False).summaries["classical"]
    assert s.failure_rate == 1.0 and s.n_valid == 0 and s.horizon_auc == 0.0


def test_two_images_of_one_frame_are_refused(tmp_path):
    # 000000.png and 000000.jpg were both scored against the one row of attitude.csv, the frame counted twice
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 2, seed=3, overwrite=True)
    cv2.imwrite(str(root / "image_2" / "000000.jpg"), read_image(root / "image_2" / "000000.png"))
    with pytest.raises(InputError, match="two images of the frame '000000'"):
        read_ground_truth(root)


def test_each_angle_keeps_the_input_more_confident_of_it():
    # The inputs' confidences cross: one is sure of its pitch, the other of its roll, and each angle's values
    # disagree beyond the gate. One order for both angles (by the sum of the variances) kept the doubtful
    # pitch: 3.0 +- 0.5 deg over 0.0 +- 0.05.
    d = math.radians
    sure_pitch = Attitude(0.0, d(5.0), pitch_std_rad=d(0.05), roll_std_rad=d(1.0), valid=True)
    sure_roll = Attitude(d(3.0), 0.0, pitch_std_rad=d(0.5), roll_std_rad=d(0.06), valid=True)
    gate_sq = SmootherConfig().gate_threshold(1)
    for inputs in ([sure_pitch, sure_roll], [sure_roll, sure_pitch]):
        f = fuse_frame(inputs)
        assert f.valid and f.extra["inputs"] == ["used", "used"]
        # each angle starts from its sure input, and the other input's reading, beyond the gate, pulls it by
        # P g^2 / d only (its variance inflated onto the gate): 0.016 deg of pitch, 0.006 of roll
        for angle, std, d in (("pitch", 0.05, 3.0), ("roll", 0.06, 5.0)):
            assert math.degrees(getattr(f, f"{angle}_rad")) == pytest.approx(std**2 * gate_sq / d, abs=1e-7)
            inflated_sq = d * d / gate_sq - std**2
            fused_std = math.sqrt(std**2 * inflated_sq / (std**2 + inflated_sq))
            assert math.degrees(getattr(f, f"{angle}_std_rad")) == pytest.approx(fused_std, rel=1e-6)
        expected = {id(sure_pitch): ["roll"], id(sure_roll): ["pitch"]}
        assert [list(x) for x in f.extra["inflated_std"]] == [expected[id(a)] for a in inputs]


def test_sequence_fusion_smooths_noise():
    rng = np.random.default_rng(0)
    t = np.arange(200) / 10.0
    truth = math.radians(0.5)
    meas = [
        [Attitude(truth + rng.normal(0, 0.01), 0.0 + rng.normal(0, 0.01), None, 0.01, 0.01, True) for _ in range(2)]
        for _ in t
    ]
    out = fuse_sequence(t, meas)
    late = np.array([o.pitch_rad for o in out[50:]])
    raw = np.array([m[0].pitch_rad for m in meas[50:]])
    assert np.median(np.abs(late - truth)) < 0.6 * np.median(np.abs(raw - truth))
    # a frame no input measured is a failure, not the filter's prediction (QA, session 23: counted valid, a run
    # whose every estimator failed read a failure rate of 0)
    meas[100] = [Attitude.invalid("test"), None]
    out = fuse_sequence(t, meas)
    assert not out[100].valid and "no input measured" in out[100].reason
    assert out[99].valid and out[101].valid


def test_frames_left_out_of_a_comparison_are_named_on_stderr(kitti_object_root, tmp_path, capsys):
    rows = make_root(kitti_object_root, tmp_path / "gt", frames=("000012",), per_frame=3)
    (tmp_path / "gt" / "calib" / f"{rows[1][0]}.txt").unlink()
    write_attitude_csv(tmp_path / "gt" / "attitude.csv", [*rows[:2], ("999999", 0.0, 0.0)])  # no row for rows[2]
    frames = read_ground_truth(tmp_path / "gt")
    assert [f.frame for f in frames] == [rows[0][0]]
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3
    assert any("no calib file" in line and rows[1][0] in line for line in err)
    assert any("no row in attitude.csv" in line and rows[2][0] in line for line in err)
    assert any("no image" in line and "999999" in line for line in err)


def test_a_sequence_folder_times_its_images_by_their_frame_number(tmp_path):
    from geomono.kitti import calib_from_intrinsics, write_calib

    root = tmp_path / "seq"
    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    for stem in ("000000", "000002", "000003"):  # 000001 missing: the later times shifted by one before
        cv2.imwrite(str(root / "image_2" / f"{stem}.png"), np.zeros((8, 8, 3), np.uint8))
        write_calib(root / "calib" / f"{stem}.txt", calib_from_intrinsics(Intrinsics(100, 100, 4, 4, 8, 8)))
    write_attitude_csv(root / "attitude.csv", [(s, 0.0, 0.0) for s in ("000000", "000002", "000003")])
    (root / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    assert {f.frame: f.t_s for f in read_ground_truth(root)} == {"000000": 0.0, "000002": 0.2, "000003": 0.3}
    (root / "times.txt").write_text("0.0\n0.1\n0.2\n")
    with pytest.raises(InputError, match="frame 3 has no line in times.txt"):
        read_ground_truth(root)
    assert [f.t_s for f in read_ground_truth(root, with_times=False)] == [None, None, None]
    # only the filter over time reads times.txt: a short one stopped every comparison before
    from geomono.compare import FUSED, FUSED_KALMAN, compare

    rows = [(s, 0.0, 0.0) for s in ("000000", "000002", "000003")]
    report = compare(root, {"classical": Oracle(rows), "learned": Oracle(rows)}, [FUSED], progress=False)
    assert list(report.summaries) == [FUSED] and report.frames == ["000000", "000002", "000003"]
    with pytest.raises(InputError, match="frame 3 has no line in times.txt"):
        compare(root, {"classical": Oracle(rows), "learned": Oracle(rows)}, [FUSED_KALMAN], progress=False)


def test_truth_past_90_degrees_and_times_that_do_not_increase_are_refused(tmp_path):
    # QA (session 26): a truth of 90 deg read as an error of -89.85, all-zero times ran the filter without
    # a prediction (roll 0.52 deg against 0.08)
    from geomono.compare import FUSED_KALMAN, compare

    root = tiny_root(tmp_path / "seq")
    (root / "attitude.csv").write_text("frame,pitch_deg,roll_deg\n000000,90,0\n000001,0,0\n")
    with pytest.raises(CalibFormatError, match=r"attitude.csv:2: pitch and roll must be under 90 degrees"):
        read_ground_truth(root)
    write_attitude_csv(root / "attitude.csv", [(s, 0.0, 0.0) for s in ("000000", "000001")])
    (root / "times.txt").write_text("0.0\n0.0\n")
    assert [f.t_s for f in read_ground_truth(root)] == [0.0, 0.0]  # read; the filter over time refuses them
    with pytest.raises(InputError, match="fused_kalman needs increasing times; frame 000001 is at 0 s"):
        compare(root, {"classical": None, "learned": None}, [FUSED_KALMAN], progress=False)


def test_compare_scores_known_errors(kitti_object_root, tmp_path):
    rows = make_root(kitti_object_root, tmp_path / "gt")
    frames = read_ground_truth(tmp_path / "gt")
    assert [f.frame for f in frames] == [r[0] for r in rows]
    est = {
        "classical": Oracle(rows, offset_deg=(0.2, -0.1), std_deg=0.3, fail={rows[1][0]}),
        "learned": Oracle(rows, offset_deg=(-0.2, 0.1), std_deg=0.3, time_ms=1.0),
    }
    # calibrations={}: the oracles' stds as reported (the defaults belong to the real estimators)
    report = compare(tmp_path / "gt", est, ["classical", "learned", "fused"], progress=False, calibrations={})
    c, lr, f = (report.summaries[m] for m in ("classical", "learned", "fused"))
    assert c.failure_rate == pytest.approx(0.25) and c.n_valid == 3
    assert c.pitch_median_abs_err_deg == pytest.approx(0.2, abs=1e-6)
    assert c.roll_max_abs_err_deg == pytest.approx(0.1, abs=1e-6)
    assert c.pitch_median_abs_z == pytest.approx(0.2 / 0.3, abs=1e-5)
    assert lr.failure_rate == 0.0 and lr.pitch_p90_abs_err_deg == pytest.approx(0.2, abs=1e-6)
    assert lr.horizon_auc > 0.95 and lr.time_ms_per_frame_mean == pytest.approx(1.0)
    # equal weights: errors cancel where both measured, the learned alone where classical failed
    errs = [abs(r.pitch_err_rad) for r in report.results["fused"]]
    assert math.degrees(errs[1]) == pytest.approx(0.2, abs=0.01)
    assert max(math.degrees(e) for i, e in enumerate(errs) if i != 1) < 0.01
    assert f.failure_rate == 0.0 and f.time_ms_per_frame_mean == pytest.approx(3.0)
    doc = report.to_json()
    json.dumps(doc, allow_nan=False)
    assert doc["methods"]["classical"]["pitch_median_abs_err_deg"] == pytest.approx(0.2)
    assert "time_ms_per_frame_mean" in doc["methods"]["learned"] and len(doc["per_frame"]["fused"]) == 4
    table = format_table(report.summaries)
    assert "classical" in table and "25.0" in table
    paths = write_plots(report, tmp_path / "plots")
    assert len(paths) == 4 and all(p.stat().st_size > 5000 for p in paths)
    with pytest.raises(InputError, match="unknown method"):
        compare(tmp_path / "gt", est, ["nonsense"], progress=False)


def test_compare_median_p90_and_max_are_those_of_the_errors(kitti_object_root, tmp_path):
    # The known-errors test gives every frame the same error: p90 computed as the max passed it
    rows = make_root(kitti_object_root, tmp_path / "gt")
    assert len(rows) == 4
    offsets = [(0.1, -0.05), (-0.2, 0.1), (0.3, -0.4), (-0.6, 0.2)]
    est = {"classical": Oracle(rows, offset_deg=offsets, std_deg=0.3, time_ms=(1.0, 2.0, 3.0, 10.0))}
    s = compare(tmp_path / "gt", est, ["classical"], progress=False, calibrations={}).summaries["classical"]
    # per-frame times that differ (QA, session 30: the mean taken as the median passed with equal times)
    assert s.time_ms_per_frame_mean == pytest.approx(4.0) and s.time_ms_per_frame_median == pytest.approx(2.5)
    # numpy's linear percentile of 4 values: sorted[2] + 0.7 (sorted[3] - sorted[2])
    assert s.pitch_median_abs_err_deg == pytest.approx(0.25, abs=1e-6)
    assert s.pitch_p90_abs_err_deg == pytest.approx(0.51, abs=1e-6)
    assert s.pitch_max_abs_err_deg == pytest.approx(0.6, abs=1e-6)
    assert s.roll_median_abs_err_deg == pytest.approx(0.15, abs=1e-6)
    assert s.roll_p90_abs_err_deg == pytest.approx(0.34, abs=1e-6)
    assert s.roll_max_abs_err_deg == pytest.approx(0.4, abs=1e-6)


def test_yud_converter_matches_the_loader(yud_root, tmp_path):
    from geomono import yud

    out = write_yud_root(yud_root, tmp_path / "yud")
    frames = read_ground_truth(out)
    ref = {r.name: r for r in yud.iter_frames(yud_root, "train")}
    assert len(frames) == len(ref) == 51
    for fr in frames:
        r = ref[fr.frame]
        assert (fr.pitch_rad, fr.roll_rad) == pytest.approx((r.pitch_rad, r.roll_rad), abs=1e-6)
        intr = intrinsics_from_calib(fr.calib_path, 640, 480)
        np.testing.assert_allclose(intr.K, r.intr.K, atol=1e-6)


def test_cli_compare_learned(cli, kitti_object_root, tmp_path):
    make_root(kitti_object_root, tmp_path / "gt", frames=("000014",), per_frame=2)
    res = cli(
        "compare",
        tmp_path / "gt",
        "--methods",
        "learned",
        "--json",
        tmp_path / "c.json",
        "--plots",
        tmp_path / "p",
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    assert "learned" in res.stdout
    doc = json.loads((tmp_path / "c.json").read_text())
    rec = doc["methods"]["learned"]
    assert rec["failure_rate"] == 0.0 and rec["pitch_median_abs_err_deg"] < 2.0
    # the table's percentages, named as such (QA, session 25: the JSON held only the fractions, unnamed)
    assert rec["failure_pct"] == 0.0 and rec["horizon_auc_pct"] == pytest.approx(100 * rec["horizon_auc"])
    assert (tmp_path / "p" / "estimate_vs_truth.png").is_file()
    # the command's per-frame estimates are the shipped learned estimator's (a plumbing test: the accuracy of
    # the network itself is test_attitude_net's held-out test)
    from detector.attitude_net import load_default_estimator

    net = load_default_estimator()
    for fr in doc["per_frame"]["learned"]:
        img = read_image(tmp_path / "gt" / "image_2" / f"{fr['frame']}.png")
        intr = intrinsics_from_calib(tmp_path / "gt" / "calib" / f"{fr['frame']}.txt", img.shape[1], img.shape[0])
        att = net.estimate(img, intr)
        assert fr["pitch_deg"] == pytest.approx(math.degrees(att.pitch_rad), abs=1e-6)
        assert fr["roll_deg"] == pytest.approx(math.degrees(att.roll_rad), abs=1e-6)


def test_cli_compare_bad_input(cli, tmp_path):
    res = cli("compare", tmp_path / "nothing")
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    (tmp_path / "d" / "image_2").mkdir(parents=True)
    (tmp_path / "d" / "calib").mkdir()
    res = cli("compare", tmp_path / "d", "--methods", "classical")
    assert res.returncode == 1 and "attitude.csv" in res.stderr
    shutil.rmtree(tmp_path / "d")
    res = cli("compare", tmp_path, "--methods", "bogus")
    assert res.returncode == 1 and "unknown method" in res.stderr


def test_fusion_applies_the_calibrations():
    from geomono.uncertainty import StdCalibration, StdModel

    a = Attitude(math.radians(1.0), 0.0, None, math.radians(0.5), math.radians(0.5), True)
    b = Attitude(math.radians(2.0), 0.0, None, math.radians(0.5), math.radians(0.5), True)
    equal = fuse_frame([a, b], calibrations=[None, None])
    assert math.degrees(equal.pitch_rad) == pytest.approx(1.5, abs=0.01)
    # b's std inflated 3x: weights 9 : 1 for a
    cal = [None, StdCalibration(pitch=StdModel(3.0, 0.0), roll=StdModel())]
    weighted = fuse_frame([a, b], calibrations=cal)
    assert math.degrees(weighted.pitch_rad) == pytest.approx(1.1, abs=0.01)
    with pytest.raises(ValueError):
        fuse_frame([a, b], calibrations=cal[:1])


def test_cli_compare_says_the_fusion_keeps_the_shipped_calibration_with_other_weights(cli, kitti_object_root, tmp_path):
    from detector.attitude_net import DEFAULT_WEIGHTS

    make_root(kitti_object_root, tmp_path / "gt", frames=("000014",), per_frame=1)
    other = tmp_path / "other.pt"
    shutil.copy(DEFAULT_WEIGHTS, other)
    res = cli("compare", tmp_path / "gt", "--methods", "fused", "--weights", other, "--quiet")
    assert res.returncode == 0, res.stderr
    assert "std calibration fitted for the shipped weights" in res.stderr
    res = cli("compare", tmp_path / "gt", "--methods", "learned", "--weights", other, "--quiet")
    assert res.returncode == 0 and "calibration" not in res.stderr
    # the shipped file itself is not "other weights"; weights no method uses are said to be unused (QA, session 26)
    res = cli("compare", tmp_path / "gt", "--methods", "fused", "--weights", DEFAULT_WEIGHTS, "--quiet")
    assert res.returncode == 0 and "calibration" not in res.stderr, res.stderr
    res = cli("compare", tmp_path / "gt", "--methods", "classical", "--weights", other, "--quiet")
    assert res.returncode == 0 and f"--weights {other} is not used" in res.stderr


def test_a_frames_calib_with_lens_distortion_undistorts_it_as_attitude_does(tmp_path, monkeypatch):
    # the regression audit (session 27): attitude undistorted by a frame's own D: line, compare did not
    import geomono.compare
    from geomono.compare import compare
    from geomono.images import Undistortion

    root = tmp_path / "gt"
    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    cv2.imwrite(str(root / "image_2" / "000000.png"), img)
    (root / "calib" / "000000.txt").write_text("P2: 150 0 80 0 0 150 60 0 0 0 1 0\nD: -0.3 0.1 0 0 0\n")
    write_attitude_csv(root / "attitude.csv", [("000000", 0.0, 0.0)])
    seen = []

    def looking(image, intr):
        seen.append(image)
        return Attitude(0.0, 0.0, None, 0.01, 0.01, True, time_ms=1.0)

    import geomono.kitti

    reads = []
    read_calib = geomono.kitti.read_calib
    monkeypatch.setattr(geomono.kitti, "read_calib", lambda path: reads.append(path) or read_calib(path))
    monkeypatch.setattr(geomono.compare, "read_calib", geomono.kitti.read_calib, raising=False)
    compare(root, {"classical": looking}, ["classical"], progress=False)
    assert len(reads) == 1  # the frame's calib is read once, for its K and its D: line both
    K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
    np.testing.assert_array_equal(seen[0], Undistortion(K, np.array([-0.3, 0.1, 0, 0, 0]), 160, 120)(img))


def test_the_plots_draw_each_methods_errors_and_estimates_against_the_truth(kitti_object_root, tmp_path, monkeypatch):
    # the issue checklist audit (session 31): the plots were checked by their file size only. The lines drawn are
    # recorded as matplotlib receives them: per method, the per-frame errors over frames (NaN where it failed)
    # and its estimates against the truth, in degrees
    from conftest import record_plot_calls

    rows = make_root(kitti_object_root, tmp_path / "gt")
    offsets = [(0.1, -0.05), (-0.2, 0.1), (0.3, -0.4), (-0.6, 0.2)]
    est = {"classical": Oracle(rows, offset_deg=offsets, fail={rows[2][0]}), "learned": Oracle(rows, (0.4, 0.2))}
    report = compare(tmp_path / "gt", est, ["classical", "learned"], progress=False, calibrations={})
    drawn = record_plot_calls(monkeypatch)
    write_plots(report, tmp_path / "plots")
    drawn = [(ax.get_ylabel(), a, k) for ax, a, k in drawn]  # (the labels are set after the lines)
    truth = np.degrees([[p, r] for _, p, r in rows])
    errors = np.array(offsets)
    errors[2] = np.nan  # the failed frame
    for k, angle in enumerate(("pitch", "roll")):
        lines = {kw.get("label"): args for ylabel, args, kw in drawn if ylabel == f"{angle} error (deg)"}
        np.testing.assert_allclose(lines["classical"][0], errors[:, k], atol=1e-9)
        np.testing.assert_allclose(lines["learned"][0], [(0.4, 0.2)[k]] * 4, atol=1e-9)
        scatter = {kw.get("label"): args for ylabel, args, kw in drawn if ylabel == f"estimated {angle} (deg)"}
        x, y = scatter["learned"][:2]
        np.testing.assert_allclose(x, truth[:, k], atol=1e-9)
        np.testing.assert_allclose(y, truth[:, k] + (0.4, 0.2)[k], atol=1e-9)


def test_fuse_sequence_refuses_times_and_frames_of_two_lengths():
    # a review (session 36): three times and one frame of measurements gave one result, the rest cut off
    with pytest.raises(ValueError, match="3 times for 1 frames of measurements"):
        fuse_sequence([0.0, 0.1, 0.2], [[None]])
