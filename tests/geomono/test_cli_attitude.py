import json
import math

import cv2
import numpy as np
import pytest
from attitude_scenes import SIZE_KITTI, draw_segments, manhattan_segments


def records(text):
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_kitti_root_one_line_per_image_in_order(cli, kitti_object_root, tmp_path):
    out = tmp_path / "att.jsonl"
    res = cli("attitude", kitti_object_root, "--out", out)
    assert res.returncode == 0, res.stderr
    recs = records(out.read_text())
    stems = sorted(p.stem for p in (kitti_object_root / "image_2").iterdir())
    assert [r["frame"] for r in recs] == stems
    keys = {
        "frame",
        "path",
        "valid",
        "reason",
        "pitch_deg",
        "roll_deg",
        "yaw_deg",
        "pitch_std_deg",
        "roll_std_deg",
        "horizon",
        "vp_forward",
        "time_ms",
    }
    for r in recs:
        assert keys <= set(r)
        if r["valid"]:
            assert abs(r["pitch_deg"]) < 10 and abs(r["roll_deg"]) < 10 and len(r["horizon"]) == 3
    assert sum(r["valid"] for r in recs) >= 14
    # 000015 has no calib: the assumed field of view is announced on stderr, naming the missing file, and the
    # record says that its intrinsics were assumed.
    assert "assuming" in res.stderr and "000015.txt: no such calib file" in res.stderr
    assert [r["frame"] for r in recs if r["intrinsics_assumed"]] == ["000015"]


def test_bad_and_odd_inputs(cli, tmp_path):
    rng = np.random.default_rng(0)
    segs, _ = manhattan_segments(rng, 0.02, 0.01, 0.1)
    img = draw_segments(segs, SIZE_KITTI)
    cv2.imwrite(str(tmp_path / "grey.png"), img)
    cv2.imwrite(str(tmp_path / "deep.png"), img.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "rgba.png"), cv2.cvtColor(img, cv2.COLOR_GRAY2BGRA))
    cv2.imwrite(str(tmp_path / "tiny.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((200, 200), 90, np.uint8))
    intr = "721.5,721.5,609.6,172.9"
    res = cli(
        "attitude", *(tmp_path / f"{n}.png" for n in ("grey", "deep", "rgba", "tiny", "blank")), "--intrinsics", intr
    )
    assert res.returncode == 0, res.stderr
    recs = records(res.stdout)
    assert [r["valid"] for r in recs] == [True, True, True, False, False]
    assert "NaN" not in res.stdout and "too small" in recs[3]["reason"] and "segments" in recs[4]["reason"]
    for bad in (["--intrinsics", "nan,700,300,200"], ["--intrinsics", "0,0,300,200"]):
        r = cli("attitude", tmp_path / "grey.png", *bad)
        assert r.returncode == 1 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # focal lengths no camera has: a one-line error naming the image's own size, not a numpy warning
    (tmp_path / "tiny_f.txt").write_text("P2: 1e-300 0 600 0 0 1e-300 180 0 0 0 1 0\n")
    for bad, says in (
        (["--intrinsics", "1e-300,1e-300,600,180"], "fx=1e-300 px is no pinhole camera's"),
        (["--intrinsics", "0.5,0.5,600,180"], "fx=0.5 px is no pinhole camera's for a 1242x375 image"),
        (["--fov-deg", "179.9999"], "179.9999 deg is no pinhole camera's"),
        (["--calib", tmp_path / "tiny_f.txt"], "tiny_f.txt:1: intrinsics: fx=1e-300"),
    ):
        r = cli("attitude", tmp_path / "grey.png", *bad)
        assert r.returncode == 1 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not r.stdout
    # priors outside an upright camera's range (a roll prior of 1e9 deg once read roll 4347014 deg)
    for bad in (
        ["--roll-prior-deg", "1e9"],
        ["--roll-prior-deg", "360"],
        ["--pitch-prior-deg", "-95"],
        ["--pitch-prior-deg", "46"],
    ):
        r = cli("attitude", tmp_path / "grey.png", "--intrinsics", intr, *bad)
        assert r.returncode == 1 and bad[0] in r.stderr and "degrees, got" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not r.stdout
    # a prior's standard deviation without the prior would do nothing (it was ignored): refused
    for angle, std in (("roll", "2"), ("pitch", "2"), ("roll", "1")):  # 1 is the default: refused as well (s27)
        r = cli("attitude", tmp_path / "grey.png", "--intrinsics", intr, f"--{angle}-prior-std-deg", std)
        assert r.returncode == 1 and f"--{angle}-prior-deg, which is not given" in r.stderr and not r.stdout
    calib = tmp_path / "calib.txt"
    calib.write_text("P1: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    r = cli("attitude", tmp_path / "grey.png", "--calib", calib)
    assert r.returncode == 1 and "P2" in r.stderr and "Traceback" not in r.stderr
    r = cli("attitude", tmp_path / "missing.png")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    # --out in a folder that does not exist yet: made, as eval, compare and intrinsics make theirs
    r = cli("attitude", tmp_path / "grey.png", "--intrinsics", intr, "--out", tmp_path / "new" / "sub" / "a.jsonl")
    assert r.returncode == 0 and len(records((tmp_path / "new" / "sub" / "a.jsonl").read_text())) == 1
    (tmp_path / "broken.png").write_bytes(b"not an image")
    r = cli("attitude", tmp_path / "broken.png", "--fov-deg", "60")
    assert r.returncode == 1 and "Traceback" not in r.stderr


def test_a_principal_point_outside_the_image_is_warned_of_once(cli, tmp_path):
    rng = np.random.default_rng(0)
    segs, _ = manhattan_segments(rng, 0.02, 0.01, 0.1)
    cv2.imwrite(str(tmp_path / "a.png"), draw_segments(segs, SIZE_KITTI))
    cv2.imwrite(str(tmp_path / "b.png"), draw_segments(segs, SIZE_KITTI))
    r = cli("attitude", tmp_path / "a.png", tmp_path / "b.png", "--intrinsics", "700,700,5000,180")
    assert r.returncode == 0 and len(records(r.stdout)) == 2
    assert r.stderr.count("\n") == 1 and "principal point (5000, 180) lies outside the 1242x375 px image" in r.stderr
    r = cli("attitude", tmp_path / "a.png", "--intrinsics", "721.5,721.5,609.6,172.9")
    assert r.returncode == 0 and r.stderr == ""


def test_learned_method_refuses_the_classical_estimators_flags(cli, tmp_path):
    # they were ignored silently (a roll prior of 1e9 deg exited 0)
    cv2.imwrite(str(tmp_path / "a.png"), np.full((50, 50), 9, np.uint8))
    # a value equal to the default is refused too (the doc audit, session 27: --seed 0 was taken without a word)
    for flags in (["--roll-prior-deg", "1e9"], ["--fast"], ["--hypotheses", "64"], ["--seed", "3"], ["--seed", "0"]):
        r = cli("attitude", tmp_path / "a.png", "--method", "learned", "--fov-deg", "60", *flags)
        assert r.returncode == 1 and f"{flags[0]} is an option of the classical estimator" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not r.stdout


def test_learned_method_on_a_featureless_image_is_a_failed_estimate(cli, tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((50, 50), 9, np.uint8))
    r = cli("attitude", tmp_path / "a.png", "--method", "learned", "--fov-deg", "60")
    assert r.returncode == 0, r.stderr
    (rec,) = records(r.stdout)
    assert rec["valid"] is False and rec["reason"] and rec["pitch_deg"] is None


def test_learned_method_without_its_weights_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    import detector.attitude_net
    from geomono.cli import main

    cv2.imwrite(str(tmp_path / "a.png"), np.full((50, 50), 9, np.uint8))
    monkeypatch.setattr(detector.attitude_net, "DEFAULT_WEIGHTS", tmp_path / "missing.pt")
    code = main(["attitude", str(tmp_path / "a.png"), "--method", "learned", "--fov-deg", "60"])
    err = capsys.readouterr().err
    assert code == 1 and len(err.strip().splitlines()) == 1 and "missing.pt" in err, err


def test_fast_flag_gives_close_angles(cli, kitti_object_root, tmp_path):
    img = kitti_object_root / "image_2" / "000001.png"
    calib = kitti_object_root / "calib" / "000001.txt"
    default = records(cli("attitude", img, "--calib", calib).stdout)[0]
    fast = records(cli("attitude", img, "--calib", calib, "--fast").stdout)[0]
    assert default["valid"] and fast["valid"]
    # Two estimators of the same frame: within a degree of each other (BENCHMARKS.md: both near 0.1 deg
    # recovered-rotation error on KITTI warps).
    assert abs(default["pitch_deg"] - fast["pitch_deg"]) < 1.0 and abs(default["roll_deg"] - fast["roll_deg"]) < 1.0


def test_hypotheses_and_preview_flags(cli, tmp_path):
    rng = np.random.default_rng(1)
    segs, _ = manhattan_segments(rng, 0.03, -0.02, 0.2)
    cv2.imwrite(str(tmp_path / "scene.png"), draw_segments(segs, SIZE_KITTI))
    args = (tmp_path / "scene.png", "--intrinsics", "721.5,721.5,609.6,172.9")
    plain = records(cli("attitude", *args).stdout)[0]
    more = records(cli("attitude", *args, "--hypotheses", "2048", "--preview", "64").stdout)[0]
    assert plain["valid"] and more["valid"]
    assert abs(plain["pitch_deg"] - math.degrees(0.03)) < 0.3 and abs(more["pitch_deg"] - math.degrees(0.03)) < 0.3
    assert abs(more["roll_deg"] - math.degrees(-0.02)) < 0.3
    two_bands = records(cli("attitude", *args, "--bands", "2").stdout)[0]
    assert two_bands["valid"] and abs(two_bands["pitch_deg"] - math.degrees(0.03)) < 0.3
    for bad in (["--hypotheses", "0"], ["--preview", "2"], ["--bands", "0"], ["--restarts", "0"]):
        r = cli("attitude", *args, *bad)
        assert r.returncode == 1 and bad[0] in r.stderr and "Traceback" not in r.stderr


def test_a_calib_file_made_at_another_size_is_scaled_or_refused(cli, tmp_path, capsys):
    # 'geomono intrinsics' writes image_size: a 1280x720 camera on a 960x540 image is the same camera
    # scaled by 0.75; on a 1242x375 image it is another camera.
    from geomono.cli.common import calib_file_intrinsics
    from geomono.errors import InputError
    from geomono.kitti import write_calib

    K = np.array([[1156.0, 0.0, 671.0], [0.0, 1154.0, 389.0], [0.0, 0.0, 1.0]])
    P = np.hstack([K, np.zeros((3, 1))])
    calib = tmp_path / "cam.txt"
    write_calib(calib, {"P0": P, "P1": P, "P2": P, "P3": P, "image_size": np.array([1280.0, 720.0])})
    intr = calib_file_intrinsics(calib, 960, 540)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == pytest.approx((867.0, 865.5, 503.25, 291.75))
    assert "scaled to 960x540" in capsys.readouterr().err
    assert calib_file_intrinsics(calib, 1280, 720).fx == 1156.0
    with pytest.raises(InputError, match="another aspect ratio"):
        calib_file_intrinsics(calib, 1242, 375)
    img = tmp_path / "wide.png"
    cv2.imwrite(str(img), np.zeros((375, 1242, 3), np.uint8))
    res = cli("attitude", img, "--calib", calib)
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1 and "another aspect ratio" in res.stderr


def test_a_frames_own_calib_made_at_another_size_is_scaled_as_a_given_one(cli, dashcam_root, tmp_path):
    # QA (session 29): a KITTI root's own calib from geomono intrinsics (1280x720) beside a 640x360 frame had its
    # image_size line ignored: attitude and run read pitch 9.3 deg for 1.2, valid, without a word
    from geomono.kitti import write_calib

    still = cv2.imread(str(dashcam_root / "udacity_advanced_lane_lines" / "test_images" / "test4.jpg"))
    root = tmp_path / "root"
    for sub in ("image_2", "calib"):
        (root / sub).mkdir(parents=True)
    cv2.imwrite(str(root / "image_2" / "000000.png"), cv2.resize(still, (640, 360), interpolation=cv2.INTER_AREA))
    K = np.array([[1156.0, 0.0, 671.0], [0.0, 1154.0, 389.0], [0.0, 0.0, 1.0]])
    P = np.hstack([K, np.zeros((3, 1))])
    write_calib(root / "calib" / "000000.txt", {"P2": P, "image_size": np.array([1280.0, 720.0])})
    given = cli("attitude", root / "image_2" / "000000.png", "--calib", root / "calib" / "000000.txt")
    own = cli("attitude", root)
    assert given.returncode == 0 and own.returncode == 0, own.stderr
    (a,), (b,) = records(given.stdout), records(own.stdout)
    assert a["valid"] and (a["pitch_deg"], a["roll_deg"]) == (b["pitch_deg"], b["roll_deg"])
    assert "scaled to 640x360" in own.stderr
    res = cli("run", root, "--out", tmp_path / "r", "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["intrinsics"]["fx_px"] == pytest.approx(578.0)


def test_noise_is_no_attitude_on_either_path(cli, tmp_path):
    rng = np.random.default_rng(3)
    cv2.imwrite(str(tmp_path / "noise.png"), rng.integers(0, 256, (375, 1242, 3)).astype(np.uint8))
    for extra in ([], ["--fast"]):
        res = cli("attitude", tmp_path / "noise.png", "--intrinsics", "721.5,721.5,609.6,172.9", *extra)
        assert res.returncode == 0, res.stderr
        (rec,) = records(res.stdout)
        assert rec["valid"] is False and rec["pitch_deg"] is None and rec["reason"], rec


def test_a_calib_with_lens_distortion_undistorts_the_image_first(cli, dashcam_root, tmp_path):
    # QA (session 23): attitude, detect and calibrate --images ignored the D: line that geomono intrinsics writes
    # (geomono run used it): the same still and calib read their roll up to 4.6 deg apart
    still = dashcam_root / "udacity_advanced_lane_lines" / "test_images" / "test4.jpg"
    K = np.array([[1156.5, 0.0, 671.3], [0.0, 1151.3, 389.2], [0.0, 0.0, 1.0]])
    D = np.array([-0.247, -0.03, 0.0, 0.0, 0.0])
    p = " ".join(f"{v:.6e}" for v in np.hstack([K, np.zeros((3, 1))]).ravel())
    (tmp_path / "lens.txt").write_text(f"P2: {p}\nD: {' '.join(map(str, D))}\n")
    (tmp_path / "pinhole.txt").write_text(f"P2: {p}\n")
    img = cv2.imread(str(still))
    cv2.imwrite(str(tmp_path / "straight.png"), cv2.undistort(img, K, D, None, K))
    lens = records(cli("attitude", still, "--calib", tmp_path / "lens.txt").stdout)[0]
    plain = records(cli("attitude", still, "--calib", tmp_path / "pinhole.txt").stdout)[0]
    by_hand = records(cli("attitude", tmp_path / "straight.png", "--calib", tmp_path / "pinhole.txt").stdout)[0]
    assert lens["valid"] and by_hand["valid"]
    assert abs(lens["roll_deg"] - by_hand["roll_deg"]) < 0.2 and abs(lens["pitch_deg"] - by_hand["pitch_deg"]) < 0.2
    assert abs(lens["roll_deg"] - plain["roll_deg"]) > 1.0  # the distortion matters on this still


def _lens_root(dashcam_root, tmp_path):
    """A KITTI root of two distorted stills whose calib/ files carry the lens's D: line; and that calib file."""
    stills = dashcam_root / "udacity_advanced_lane_lines" / "test_images"
    K = np.array([[1156.5, 0.0, 671.3], [0.0, 1151.3, 389.2], [0.0, 0.0, 1.0]])
    p = " ".join(f"{v:.6e}" for v in np.hstack([K, np.zeros((3, 1))]).ravel())
    lens = tmp_path / "lens.txt"
    lens.write_text(f"P2: {p}\nD: -0.247 -0.03 0 0 0\n")
    root = tmp_path / "root"
    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    for i, name in enumerate(("test4.jpg", "test1.jpg")):
        (root / "image_2" / f"{i:06d}.jpg").write_bytes((stills / name).read_bytes())
        (root / "calib" / f"{i:06d}.txt").write_text(lens.read_text())
    return root, lens


def test_a_frames_own_calib_with_lens_distortion_undistorts_it_as_the_same_calib_given_does(
    cli, dashcam_root, tmp_path
):
    # QA (session 27): a KITTI root's calib/ file (or a sequence's calib.txt) gave K but its D: line was ignored,
    # so one camera read two ways: rolls up to 1.1 deg apart
    root, lens = _lens_root(dashcam_root, tmp_path)
    own = records(cli("attitude", root).stdout)
    given = records(cli("attitude", root / "image_2", "--calib", lens).stdout)
    assert len(own) == len(given) == 2 and all(r["valid"] for r in own)
    for a, b in zip(own, given):
        assert (a["pitch_deg"], a["roll_deg"]) == (b["pitch_deg"], b["roll_deg"])
    # --fov-deg gives the camera: the frames' calibs (and their distortion) are not used
    fov = records(cli("attitude", root, "--fov-deg", "60").stdout)
    assert fov[0]["roll_deg"] != own[0]["roll_deg"]


@pytest.mark.parametrize("std", ["1e-300", "1e200", "0", "nan", "46"])
def test_a_prior_std_outside_its_range_is_a_one_line_error(tmp_path, capsys, std):
    # QA (session 25): 1e-300 raised ZeroDivisionError and 1e200 OverflowError in the fusion, with tracebacks;
    # one wider than the estimator's 45-deg domain left the angle it gave unobservable
    from geomono.attitude import AttitudeConfig
    from geomono.cli import main

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((40, 60, 3), np.uint8))
    assert main(["attitude", str(tmp_path / "a.png"), "--fov-deg", "60", "--roll-prior-deg", "0",
                 "--roll-prior-std-deg", std]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--roll-prior-std-deg must be in [1e-06, 45] degrees" in err
    with pytest.raises(ValueError, match="pitch_prior_std_deg must be in"):
        AttitudeConfig(pitch_prior_deg=0.0, pitch_prior_std_deg=float(std))


def test_no_mask_fill_keeps_the_edges_of_a_one_bit_image(tmp_path, capsys):
    # QA (session 25): every segment along exactly black pixels is taken for a warp's fill: a thresholded 0/255
    # image kept 2 of 107 segments and read invalid (here: its vertical direction lost); --no-mask-fill keeps them
    from geomono.cli import main

    segs, _ = manhattan_segments(np.random.default_rng(1), 0.03, -0.02, 0.2)
    binary = np.where(draw_segments(segs, SIZE_KITTI) > 128, 255, 0).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "binary.png"), binary)
    args = ["attitude", str(tmp_path / "binary.png"), "--intrinsics", "721.5,721.5,609.6,172.9"]
    out = {}
    for name, extra in (("masked", []), ("kept", ["--no-mask-fill"])):
        assert main(args + extra) == 0
        out[name] = records(capsys.readouterr().out)[0]
    # masked, 17 of 592 segments are left and the vertical direction is lost
    assert "vertical" not in out["masked"]["observed_directions"] and out["masked"].get("roll_source") != "vertical"
    assert out["kept"]["valid"] and out["kept"]["roll_source"] == "vertical" and out["kept"]["reason"] is None
    assert out["kept"]["valid"] and abs(out["kept"]["pitch_deg"] - math.degrees(0.03)) < 0.3
    assert abs(out["kept"]["roll_deg"] - math.degrees(-0.02)) < 0.3


def test_a_bad_calib_of_a_later_frame_fails_before_out_is_touched(cli, kitti_object_root, tmp_path):
    # QA (session 29): a root's own calibs were read in the loop, after --out was opened: a bad calib of the
    # second frame emptied an earlier --out file; image_size 0 0 divided by zero (a traceback)
    import shutil

    root = tmp_path / "root"
    for sub in ("image_2", "calib"):
        (root / sub).mkdir(parents=True)
        for stem in ("000000", "000001", "000002"):
            name = f"{stem}.png" if sub == "image_2" else f"{stem}.txt"
            shutil.copy(kitti_object_root / sub / name, root / sub / name)
    good = (root / "calib" / "000001.txt").read_text()
    (tmp_path / "prev.jsonl").write_text("old\n")
    for bad, message in (("P2: 1 2\n", "P2 has 2 values"), (good + "image_size: 0 0\n", "image_size must be two")):
        (root / "calib" / "000001.txt").write_text(bad)
        res = cli("attitude", root, "--out", tmp_path / "prev.jsonl")
        assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert "000001.txt" in res.stderr and message in res.stderr and "Traceback" not in res.stderr
        assert (tmp_path / "prev.jsonl").read_text() == "old\n"


def test_an_intrinsics_flag_over_a_roots_own_calibs_is_said_once(cli, kitti_object_root, tmp_path):
    # the issue checklist audit (session 31): --fov-deg, --intrinsics or --calib replaced a KITTI root's per-frame
    # cameras without a word (the pitch then reads off another K)
    from conftest import copy_kitti_frames

    from geomono.kitti import read_calib, write_calib

    root = copy_kitti_frames(kitti_object_root, tmp_path / "root", ["000001", "000002"], ("image_2", "calib"))
    other = read_calib(root / "calib" / "000001.txt")
    other["P2"] = other["P2"] * np.r_[[1.05] * 8, [1.0] * 4]  # another focal length
    write_calib(tmp_path / "other.txt", other)
    for flag in (["--fov-deg", "60"], ["--intrinsics", "700,700,600,180"], ["--calib", tmp_path / "other.txt"]):
        res = cli("attitude", root, *flag)
        assert res.returncode == 0, res.stderr
        said = [line for line in res.stderr.splitlines() if "are not read" in line]
        assert said == [f"geomono: warning: {flag[0]} {flag[1]} gives the camera of every frame: the frames' own calib "
                        f"files ({root / 'calib'}) are not read"], res.stderr  # fmt: skip
    # a frame's own calib given as --calib is no replacement: a root of one frame, and that frame's own file; nor a
    # copy of the frames' files (these two frames share one: a synth root's frames all do)
    one = copy_kitti_frames(kitti_object_root, tmp_path / "one", ["000001"], ("image_2", "calib"))
    res = cli("attitude", one, "--calib", one / "calib" / "000001.txt")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr
    (tmp_path / "copy.txt").write_bytes((root / "calib" / "000001.txt").read_bytes())
    res = cli("attitude", root, "--calib", tmp_path / "copy.txt")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr
    res = cli("detect", root, "--fov-deg", "60", "--out", tmp_path / "det")  # detect says it too
    assert res.returncode == 0 and res.stderr.count("--fov-deg 60 gives the camera of every frame") == 1, res.stderr


def test_restarts_and_hypotheses_flags_set_the_estimator():
    """--restarts and --hypotheses reach AttitudeConfig, over --fast's values too."""
    from geomono.cli import build_parser
    from geomono.cli.attitude import _config

    parse = build_parser().parse_args
    cfg = _config(parse(["attitude", "x.png", "--restarts", "2", "--hypotheses", "64"]))
    assert (cfg.ransac_restarts, cfg.ransac_iterations, cfg.ransac_min_iterations) == (2, 64, 64)
    assert _config(parse(["attitude", "x.png", "--fast", "--restarts", "3"])).ransac_restarts == 3
    assert _config(parse(["attitude", "x.png"])).ransac_restarts == 4


def test_a_line_that_does_not_fit_on_the_disk_is_cut_off_again_and_the_file_named(tmp_path):
    # session 35: on a full disk `attitude --out` left a torn JSON line (a JSON-lines reader refuses the file) and
    # said only "[Errno 28] No space left on device"
    import errno
    import io

    from geomono.errors import append_whole_line

    class Full(io.FileIO):  # a disk with `room` bytes left: writes what fits, then ENOSPC
        def __init__(self, path, room):
            super().__init__(path, "wb")
            self.room = room

        def write(self, b):
            if self.room <= 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            n = min(len(b), self.room)
            self.room -= n
            return super().write(bytes(b[:n]))

    path = tmp_path / "a.jsonl"
    lines = [json.dumps({"frame": f"{i:06d}", "x": i * 0.5}) + "\n" for i in range(5)]
    with Full(path, len(lines[0]) + len(lines[1]) + 7) as f:
        append_whole_line(f, lines[0], path)
        append_whole_line(f, lines[1], path)
        with pytest.raises(OSError, match="No space left") as info:
            append_whole_line(f, lines[2], path)
    assert info.value.filename == str(path) and info.value.errno == errno.ENOSPC
    assert path.read_text() == lines[0] + lines[1]


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_full_disk_is_one_line_naming_the_output_and_what_it_holds(cli, tmp_path):
    import os
    import subprocess
    import sys

    from conftest import REPO_ROOT

    rng = np.random.default_rng(0)
    segs, _ = manhattan_segments(rng, 0.02, 0.01, 0.1)
    cv2.imwrite(str(tmp_path / "a.png"), draw_segments(segs, SIZE_KITTI))
    r = cli("attitude", tmp_path / "a.png", "--fov-deg", "80", "--out", "/dev/full")
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "/dev/full: cannot write (No space left on device); it holds the whole records of 0 of 1 image(s)" in (
        r.stderr
    )
    with open("/dev/full", "w") as full:  # stdout onto a full disk
        r = subprocess.run(
            [sys.executable, "-m", "geomono", "attitude", str(tmp_path / "a.png"), "--fov-deg", "80"],
            stdout=full,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONPATH": str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")},
            text=True,
            timeout=120,
        )
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "stdout: cannot write (No space left on device) after the records of 0 of 1 image(s)" in r.stderr


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_stderr_that_cannot_be_written_loses_the_words_not_the_records(tmp_path):
    # QA (session 35): with stderr on a full disk the assumed-camera warning failed to write and the command exited
    # 1 with no record
    import os
    import subprocess
    import sys

    from conftest import REPO_ROOT

    rng = np.random.default_rng(0)
    segs, _ = manhattan_segments(rng, 0.02, 0.01, 0.1)
    cv2.imwrite(str(tmp_path / "a.png"), draw_segments(segs, SIZE_KITTI))
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with open("/dev/full", "w") as full:
        r = subprocess.run(
            [sys.executable, "-m", "geomono", "attitude", str(tmp_path / "a.png")],  # no camera: a warning
            stdout=subprocess.PIPE,
            stderr=full,
            text=True,
            env=env,
            timeout=120,
        )
    assert r.returncode == 0 and [rec["frame"] for rec in records(r.stdout)] == ["a"]
    assert records(r.stdout)[0]["intrinsics_assumed"] is True


@pytest.mark.skipif(not __import__("os").path.exists("/dev/stdout"), reason="needs /dev/stdout (Linux)")
def test_out_may_be_a_pipe(cli, tmp_path):
    # QA (session 36): --out /dev/stdout into a pipe (or --out >(...)) failed with "Illegal seek": the whole-line
    # writer asked a pipe for its position
    rng = np.random.default_rng(0)
    segs, _ = manhattan_segments(rng, 0.02, 0.01, 0.1)
    cv2.imwrite(str(tmp_path / "a.png"), draw_segments(segs, SIZE_KITTI))
    r = cli("attitude", tmp_path / "a.png", "--fov-deg", "80", "--out", "/dev/stdout")  # stdout is a pipe here
    assert r.returncode == 0, r.stderr
    assert [json.loads(line)["frame"] for line in r.stdout.splitlines()] == ["a"]
