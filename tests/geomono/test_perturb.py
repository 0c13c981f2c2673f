import math
import shutil

import numpy as np
import pytest

from geomono.boxes import box_through_homography
from geomono.errors import CalibFormatError, ImageReadError, InputError
from geomono.images import read_image
from geomono.kitti import KittiObject, read_calib, read_labels
from geomono.perturb import p2_from_calib, perturb_labels, perturb_root
from geomono.rectify import rectify_image
from geomono.rotation import R_cam_level_from_angles
from geomono.synth.labels import transform_object


def _attitude(root):
    rows = (root / "attitude.csv").read_text().splitlines()
    assert rows[0] == "frame,pitch_deg,roll_deg"
    return {r.split(",")[0]: tuple(math.radians(float(v)) for v in r.split(",")[1:]) for r in rows[1:]}


@pytest.fixture(scope="module")
def perturbed(tmp_path_factory):
    from conftest import require_data

    data = require_data("kitti_object", "training")
    out = tmp_path_factory.mktemp("perturbed")
    summary = perturb_root(data, out, math.radians(1.0), seed=3)
    return data, out, summary


def test_real_kitti_root_is_perturbed_and_frame_without_calib_skipped(perturbed):
    data, out, summary = perturbed
    stems = sorted(p.stem for p in (data / "image_2").iterdir())
    with_calib = [s for s in stems if (data / "calib" / f"{s}.txt").is_file()]
    assert [f.stem for f in summary.frames] == with_calib and len(with_calib) >= 15
    assert [s["frame"] for s in summary.skipped] == [s for s in stems if s not in with_calib]
    att = _attitude(out)
    assert sorted(att) == with_calib
    angles = np.array(list(att.values()))
    assert np.abs(angles).max() < math.radians(5) and angles.std() > math.radians(0.3)
    for s in with_calib:
        assert (out / "label_level" / f"{s}.txt").read_bytes() == (data / "label_2" / f"{s}.txt").read_bytes()
        assert (out / "calib" / f"{s}.txt").read_bytes() == (data / "calib" / f"{s}.txt").read_bytes()
        assert read_image(out / "image_2" / f"{s}.png").shape == read_image(data / "image_2" / f"{s}.png").shape
    report = (out / "perturb.json").read_text()
    assert '"border_fraction_mean"' in report and '"no calib file"' in report
    assert 0.0 < max(f.border_fraction for f in summary.frames) < 0.2


def test_sigma_zero_keeps_every_labels_3d_fields_and_alpha(tmp_path):
    from conftest import require_data

    data = require_data("kitti_object", "training")
    perturb_root(data, tmp_path / "out", 0.0, seed=0)
    kept = 0
    for path in sorted((tmp_path / "out" / "label_2").iterdir()):
        for a, b in zip(read_labels(data / "label_2" / path.name), read_labels(path), strict=True):
            assert (b.type, b.alpha, b.rotation_y) == (a.type, pytest.approx(a.alpha, abs=1e-9), a.rotation_y)
            assert b.location == pytest.approx(a.location, abs=1e-9)
            kept += a.type != "DontCare"
    assert kept >= 30


def test_draws_past_89_degrees_are_clipped_so_that_attitude_csv_stays_readable(tmp_path):
    # QA (session 26): at --sigma-deg 20 seed 1950 drew a pitch of 91.09 deg, which attitude.csv readers refuse
    from conftest import require_data

    from geomono.kitti import read_attitude_csv

    perturb_root(require_data("kitti_object", "training"), tmp_path / "out", math.radians(20.0), seed=1950)
    angles = np.degrees([v for pr in read_attitude_csv(tmp_path / "out" / "attitude.csv").values() for v in pr])
    assert np.abs(angles).max() == pytest.approx(89.0) and np.abs(angles).std() > 5.0


def test_perturbed_labels_project_where_the_warp_moves_the_object(perturbed):
    data, out, summary = perturbed
    att = _attitude(out)
    n = 0
    for f in summary.frames:
        P2 = p2_from_calib(data / "calib" / f"{f.stem}.txt")
        K = P2[:, :3]
        R = R_cam_level_from_angles(*att[f.stem])
        H = K @ R @ np.linalg.inv(K)
        img = read_image(data / "image_2" / f"{f.stem}.png")
        level = {(o.type, o.dimensions): o for o in read_labels(data / "label_2" / f"{f.stem}.txt")}
        for o in read_labels(out / "label_2" / f"{f.stem}.txt"):
            assert 0 <= o.bbox[0] < o.bbox[2] <= img.shape[1] - 1 and 0 <= o.bbox[1] < o.bbox[3] <= img.shape[0] - 1
            if o.type == "DontCare":
                continue
            lv = level[(o.type, o.dimensions)]
            # The bottom centre of label_2, projected by P2, is the warp of the original's projection
            # (exact: the perturbation is a rotation about camera 2's centre). Labels are written with
            # 2 decimals, hence the tolerance.
            p_new = P2 @ np.append(o.location, 1.0)
            p_old = H @ (P2 @ np.append(lv.location, 1.0))
            err = np.abs(p_new[:2] / p_new[2] - p_old[:2] / p_old[2])
            assert err.max() < 0.01 * 721 / max(o.location[2], 1.0) + 0.05, (f.stem, err)
            assert 0.0 <= o.truncated <= 1.0 and o.occluded == lv.occluded

            # alpha keeps the label's own offset from ry - atan2(x, z) (KITTI's is up to a few hundredths)
            def offset(b):
                return math.remainder(b.alpha - (b.rotation_y - math.atan2(b.location[0], b.location[2])), 2 * math.pi)

            assert abs(math.remainder(offset(o) - offset(lv), 2 * math.pi)) < 0.02
            n += 1
    assert n >= 20


def test_perturb_then_rectify_gives_back_the_original(perturbed):
    data, out, summary = perturbed
    att = _attitude(out)
    f = max(summary.frames, key=lambda f: abs(f.pitch_rad) + abs(f.roll_rad))
    P2 = p2_from_calib(data / "calib" / f"{f.stem}.txt")
    orig = read_image(data / "image_2" / f"{f.stem}.png")
    pert = read_image(out / "image_2" / f"{f.stem}.png")
    back = rectify_image(pert, P2[:, :3], R_cam_level_from_angles(*att[f.stem]))
    band = 25  # 2 deg at f = 721 px moves the border by ~25 px
    inner = np.s_[band:-band, band:-band]
    err = np.abs(back.image[inner].astype(int) - orig[inner].astype(int))
    assert np.median(err) <= 3 and err.mean() < 8
    # Far worse against an unrelated attitude: the test can fail.
    wrong = rectify_image(pert, P2[:, :3], np.eye(3))
    assert np.abs(wrong.image[inner].astype(int) - orig[inner].astype(int)).mean() > err.mean() + 2


def test_label_transform_inverse_and_box_warp():
    P2 = np.array([[721.5, 0, 609.6, 44.86], [0, 721.5, 172.9, 0.216], [0, 0, 1, 0.0027]])
    R = R_cam_level_from_angles(math.radians(1.2), math.radians(-0.8))
    obj = KittiObject("Car", 0.0, 0, 0.3, (500.0, 160.0, 560.0, 200.0), (1.5, 1.6, 3.9), (1.0, 1.7, 20.0), 0.35)
    (moved,) = perturb_labels([obj], P2, R, 1242, 375)
    t = np.linalg.solve(P2[:, :3], P2[:, 3])
    back = transform_object(moved, R.T, t)
    np.testing.assert_allclose(back.location, obj.location, atol=1e-9)
    # A box mapped by the identity stays; one mapped out of the image is dropped.
    assert box_through_homography(obj.bbox, np.eye(3), 1242, 375) == (obj.bbox, 1.0)
    far = obj.with_(bbox=(1300.0, 10.0, 1400.0, 50.0))
    assert perturb_labels([far], P2, R, 1242, 375) == []
    half = obj.with_(bbox=(-50.0, 150.0, 50.0, 200.0))
    (h,) = perturb_labels([half], P2, np.eye(3), 1242, 375)
    assert h.bbox[0] == 0.0 and 0.45 < h.truncated < 0.55


def _mini_root(tmp_path, kitti_object_root, stems=("000001",)):
    root = tmp_path / "in"
    for sub in ("image_2", "label_2", "calib"):
        (root / sub).mkdir(parents=True)
    for s in stems:
        shutil.copy(kitti_object_root / "image_2" / f"{s}.png", root / "image_2")
        shutil.copy(kitti_object_root / "label_2" / f"{s}.txt", root / "label_2")
        shutil.copy(kitti_object_root / "calib" / f"{s}.txt", root / "calib")
    return root


def test_bad_inputs_raise_clear_errors(tmp_path, kitti_object_root):
    root = _mini_root(tmp_path, kitti_object_root)
    with pytest.raises(InputError, match="sigma"):
        perturb_root(root, tmp_path / "o1", -0.1, 0)
    no_labels = tmp_path / "nolab"
    (no_labels / "image_2").mkdir(parents=True)
    with pytest.raises(InputError, match="label_2"):
        perturb_root(no_labels, tmp_path / "o2", 0.01, 0)
    (root / "calib" / "000001.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(CalibFormatError, match="no P2"):
        perturb_root(root, tmp_path / "o3", 0.01, 0)
    # before any output (QA, session 23: a partial folder was left, and the rerun needed --overwrite)
    assert not (tmp_path / "o3").exists()
    # an image_size line: the warp took that size's P2 whatever the image's size (QA, session 29)
    (root / "calib" / "000001.txt").write_text(
        (kitti_object_root / "calib" / "000001.txt").read_text() + "image_size: 621 188\n"
    )
    with pytest.raises(InputError, match=r"000001.txt: an image_size line"):
        perturb_root(root, tmp_path / "o3", 0.01, 0)
    assert not (tmp_path / "o3").exists()
    # a D: line: the distorted image was warped as a pinhole one and the calib copied with its D: line
    calib = (kitti_object_root / "calib" / "000001.txt").read_text()
    (root / "calib" / "000001.txt").write_text(calib + "D: -0.25 0.05 0 0 0\n")
    with pytest.raises(InputError, match=r"000001.txt: a D: line .*undistort the frames first"):
        perturb_root(root, tmp_path / "o3", 0.01, 0)
    assert not (tmp_path / "o3").exists()
    (root / "calib" / "000001.txt").write_text(calib + "D: 0 0 0 0 0\n")  # all zero: no distortion
    perturb_root(root, tmp_path / "o3z", 0.01, 0)
    root = _mini_root(tmp_path / "b", kitti_object_root)
    (root / "image_2" / "000001.png").write_bytes(b"not a png")
    # an image is decoded at its frame: the message says what the partial folder holds (QA, session 27)
    with pytest.raises(ImageReadError, match=r"o4 holds the 0 frame\(s\) before it and no perturb.json"):
        perturb_root(root, tmp_path / "o4", 0.01, 0)
    # a broken link is a frame that fails to read, not one left out (perturbed 1 frame, exit 0; session 35)
    root = _mini_root(tmp_path / "c", kitti_object_root, ("000001", "000002"))
    (root / "image_2" / "000002.png").unlink()
    (root / "image_2" / "000002.png").symlink_to(tmp_path / "gone.png")
    with pytest.raises(ImageReadError, match=r"000002.png: image not found \(a broken link"):
        perturb_root(root, tmp_path / "o5", 0.01, 0)


def test_cli_perturb_and_its_errors(cli, tmp_path, kitti_object_root):
    root = _mini_root(tmp_path, kitti_object_root, ("000001", "000002"))
    # an output in the input root's folders: a whole root was written into its label_2/ (session 35's QA)
    for sub in ("label_2", "image_2/x"):
        r = cli("perturb", root, "--out", root / sub, "--sigma-deg", "1.0")
        assert r.returncode == 1 and "--out lies in the input folder" in r.stderr, r.stderr
    r = cli("perturb", root, "--out", root, "--sigma-deg", "1.0")
    assert r.returncode == 1 and "--out is the input root" in r.stderr, r.stderr
    assert sorted(p.name for p in (root / "label_2").iterdir()) == ["000001.txt", "000002.txt"]
    r = cli("perturb", root, "--out", tmp_path / "o", "--sigma-deg", "1.0", "--seed", "5")
    assert r.returncode == 0, r.stderr
    assert "perturbed 2 frames" in r.stdout
    r2 = cli("perturb", root, "--out", tmp_path / "o2", "--sigma-deg", "1.0", "--seed", "5")
    assert (tmp_path / "o" / "attitude.csv").read_bytes() == (tmp_path / "o2" / "attitude.csv").read_bytes()
    assert (tmp_path / "o" / "image_2" / "000002.png").read_bytes() == (
        tmp_path / "o2" / "image_2" / "000002.png"
    ).read_bytes()
    assert r2.returncode == 0
    for args in (["--sigma-deg", "-1"], ["--sigma-deg", "1e6"], []):
        target = root if args else tmp_path / "missing"
        r = cli("perturb", target, "--out", tmp_path / "o3", *args)
        assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert not args or "--sigma-deg must be in [0, 20]" in r.stderr
        assert not (tmp_path / "o3").exists()
    assert read_calib(tmp_path / "o" / "calib" / "000001.txt")
    # every frame skipped (no calib): an error that says so, not "border fraction mean nan" and exit 0
    for f in (root / "calib").iterdir():
        f.unlink()
    r = cli("perturb", root, "--out", tmp_path / "o4")
    assert r.returncode == 1 and "no frame has both a calib and a label file (2 image(s))" in r.stderr
    # before any output (QA, session 29: its attitude.csv and perturb.json made the rerun refuse the folder)
    assert not (tmp_path / "o4").exists()


def test_perturb_runs_on_a_synthetic_root(tmp_path):
    from geomono.synth import SynthConfig, write_dataset
    from geomono.synth.generate import KITTI_P2, CameraConfig

    cfg = SynthConfig(camera=CameraConfig(width=621, height=188, P2=KITTI_P2 * [[0.5], [0.5], [1.0]]))
    write_dataset(tmp_path / "s", 2, 3, cfg, preview=False)
    summary = perturb_root(tmp_path / "s", tmp_path / "p", math.radians(1.0), seed=1)
    assert len(summary.frames) == 2 and not summary.skipped
    for s in ("000000", "000001"):
        src = (tmp_path / "s" / "label_2" / f"{s}.txt").read_bytes()
        assert (tmp_path / "p" / "label_level" / f"{s}.txt").read_bytes() == src


def test_a_tilted_root_is_warned_of_and_one_frame_in_two_images_refused(tmp_path, capsys):
    # QA (session 25): perturb of a synth root made with a tilt took its tilted label_2 as level, and its angles
    # were then 0.77 deg off the images' (no word of it); 000001.jpg beside 000001.png wrote two rows of one frame
    from geomono.synth import SynthConfig, write_dataset

    root = tmp_path / "tilted"
    write_dataset(root, 2, seed=3, overwrite=True)  # the default 1-deg tilt
    perturb_root(root, tmp_path / "out", math.radians(1.0), seed=0)
    assert "already tilted" in capsys.readouterr().err
    level = tmp_path / "level"
    write_dataset(level, 2, seed=3, cfg=SynthConfig(sigma_rad=0.0), overwrite=True)
    perturb_root(level, tmp_path / "out2", math.radians(1.0), seed=0)
    assert "already tilted" not in capsys.readouterr().err
    shutil.copy(level / "image_2" / "000001.png", level / "image_2" / "000001.jpg")
    with pytest.raises(InputError, match="two images of the frame '000001'"):
        perturb_root(level, tmp_path / "out3", math.radians(1.0), seed=0)


def test_an_interrupted_frame_goes_with_its_rows(tmp_path, kitti_object_root, monkeypatch):
    # QA (session 29): the attitude.csv and perturb.csv rows came after the guarded files: a Ctrl-C between them
    # left frame 3 in attitude.csv and not in perturb.csv
    import geomono.perturb as perturb_module

    root = _mini_root(tmp_path, kitti_object_root, ("000001", "000002", "000003"))
    calls = []
    real = perturb_module.deg_text

    def interrupted(x):
        calls.append(1)
        if len(calls) == 5:  # the third frame's perturb.csv row, after its attitude.csv row
            raise KeyboardInterrupt
        return real(x)

    monkeypatch.setattr(perturb_module, "deg_text", interrupted)
    with pytest.raises(KeyboardInterrupt):
        perturb_root(root, tmp_path / "o", 0.01, 0)
    out = tmp_path / "o"
    assert sorted(p.stem for p in (out / "image_2").iterdir()) == ["000001", "000002"]
    for name in ("attitude.csv", "perturb.csv"):
        rows = (out / name).read_text().splitlines()[1:]
        assert [r.split(",")[0] for r in rows] == ["000001", "000002"], name


def test_grey_and_16_bit_frames_keep_their_depth(tmp_path, kitti_object_root):
    # QA (session 30): every frame was written as 8-bit colour: a 16-bit root lost its low byte, a grey one
    # tripled in size
    import cv2

    root = _mini_root(tmp_path, kitti_object_root, ("000001", "000002"))
    colour = perturb_root(root, tmp_path / "c", 0.02, 5, border_value=40)
    grey8 = cv2.cvtColor(read_image(root / "image_2" / "000001.png"), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(root / "image_2" / "000001.png"), grey8)
    cv2.imwrite(
        str(root / "image_2" / "000002.png"), read_image(root / "image_2" / "000002.png").astype(np.uint16) * 257
    )
    deep = perturb_root(root, tmp_path / "d", 0.02, 5, border_value=40)
    assert [(f.pitch_rad, f.roll_rad) for f in deep.frames] == [(f.pitch_rad, f.roll_rad) for f in colour.frames]
    out1 = cv2.imread(str(tmp_path / "d" / "image_2" / "000001.png"), cv2.IMREAD_UNCHANGED)
    out2 = cv2.imread(str(tmp_path / "d" / "image_2" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert out1.dtype == np.uint8 and out1.ndim == 2
    assert out2.dtype == np.uint16 and out2.shape[2] == 3
    ref1 = cv2.cvtColor(cv2.imread(str(tmp_path / "c" / "image_2" / "000001.png")), cv2.COLOR_BGR2GRAY)
    ref2 = cv2.imread(str(tmp_path / "c" / "image_2" / "000002.png")).astype(np.int32) * 257
    assert np.abs(out1.astype(np.int32) - ref1).max() <= 1  # the same warp, grey of the colour one
    assert np.abs(out2.astype(np.int32) - ref2).max() <= 257  # the same warp (one 8-bit level of rounding)
    assert (out2[0, 0] == 40 * 257).all() or (out2[-1, -1] == 40 * 257).all()  # the border grey on 16 bits


def test_a_terminated_perturb_keeps_whole_frames_with_their_rows(tmp_path, kitti_object_root):
    # QA (session 30): SIGTERM (and a kill) stopped perturb mid-frame: a cut PNG, its calib and labels, no rows
    import cv2
    from conftest import terminate_after_rows

    root = tmp_path / "in"
    for sub in ("image_2", "label_2", "calib"):
        (root / sub).mkdir(parents=True)
    stems = [p.stem for p in sorted((kitti_object_root / "calib").glob("*.txt"))]
    for k in range(120):  # the real frames over and over: a run long enough to stop part-way
        s = stems[k % len(stems)]
        (root / "image_2" / f"{k:06d}.png").symlink_to(kitti_object_root / "image_2" / f"{s}.png")
        shutil.copy(kitti_object_root / "label_2" / f"{s}.txt", root / "label_2" / f"{k:06d}.txt")
        shutil.copy(kitti_object_root / "calib" / f"{s}.txt", root / "calib" / f"{k:06d}.txt")
    out = tmp_path / "out"
    assert (
        terminate_after_rows(("perturb", root, "--out", out, "--seed", 2), out / "attitude.csv", 6) == 143
    )  # 128 + SIGTERM
    rows = [r.split(",")[0] for r in (out / "attitude.csv").read_text().splitlines()[1:]]
    images = sorted(q.stem for q in (out / "image_2").iterdir() if not q.name.startswith("."))
    assert 6 <= len(rows) < 120 and images == rows == sorted(q.stem for q in (out / "label_2").iterdir())
    for stem in rows:
        assert cv2.imread(str(out / "image_2" / f"{stem}.png")) is not None, stem
    assert not list((out / "image_2").glob(".*.part"))


@pytest.mark.parametrize(
    ("line", "says"), [("P2: 1 2 3", "P2 has 3 values"), ("P2: 0 0 600 0 0 0 180 0 0 0 1 0", "P2 is not")]
)
def test_perturbs_calib_errors_name_the_p2_line(tmp_path, line, says):
    # issue 2: a malformed line names the file and the line (the mutation audit of session 31: untested here)
    from geomono.errors import CalibFormatError
    from geomono.perturb import p2_from_calib

    path = tmp_path / "bad.txt"
    path.write_text("P0: 700 0 600 0 0 700 180 0 0 0 1 0\n" + line + "\n")
    with pytest.raises(CalibFormatError, match=rf"bad\.txt:2: {says}"):
        p2_from_calib(path)


def test_perturb_json_holds_the_sigma_as_given(tmp_path):
    # QA (session 36): --sigma-deg 3 was stored as 3.0000000000000004 (degrees -> radians -> degrees)
    import json

    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    write_dataset(tmp_path / "s", 1, seed=5, cfg=SynthConfig(effects=False), overwrite=True, preview=False)
    perturb_root(tmp_path / "s", tmp_path / "p", math.radians(3.0), seed=7)
    assert json.loads((tmp_path / "p" / "perturb.json").read_text())["sigma_deg"] == 3.0


@pytest.mark.parametrize(
    "p2",
    [
        "721 0 1e300 0 0 721 1e300 0 0 0 1 0",  # a principal point no camera has: a warp traceback
        "1e300 0 609 0 0 1e300 172 0 0 0 1 0",  # a focal length no camera has: an all-grey frame at exit 0
    ],
)
def test_a_camera_no_pinhole_camera_has_is_a_one_line_error_naming_the_calib(cli, kitti_object_root, tmp_path, p2):
    # QA (session 37): perturb used P2 as it came
    import shutil

    root = tmp_path / "r"
    for sub in ("image_2", "label_2", "calib"):
        (root / sub).mkdir(parents=True)
    shutil.copy(kitti_object_root / "image_2" / "000001.png", root / "image_2")
    shutil.copy(kitti_object_root / "label_2" / "000001.txt", root / "label_2")
    (root / "calib" / "000001.txt").write_text(f"P2: {p2}\n")
    res = cli("perturb", root, "--out", tmp_path / "o")
    assert res.returncode == 1 and f"{root / 'calib' / '000001.txt'}: P2: intrinsics:" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


def test_a_camera_implausible_for_its_image_size_says_the_output_is_incomplete(cli, kitti_object_root, tmp_path):
    # review (session 37): a focal length of 1e8 px passes the check without the image's size and fails the one
    # with it, in the loop: the error did not say that the output folder holds the frames before it
    import shutil

    root = tmp_path / "r"
    for sub in ("image_2", "label_2", "calib"):
        (root / sub).mkdir(parents=True)
    for stem in ("000000", "000001"):
        shutil.copy(kitti_object_root / "image_2" / f"{stem}.png", root / "image_2")
        shutil.copy(kitti_object_root / "label_2" / f"{stem}.txt", root / "label_2")
    shutil.copy(kitti_object_root / "calib" / "000000.txt", root / "calib")
    (root / "calib" / "000001.txt").write_text("P2: 1e8 0 609 0 0 1e8 172 0 0 0 1 0\n")
    res = cli("perturb", root, "--out", tmp_path / "o")
    assert res.returncode == 1 and "000001.txt: P2: intrinsics: fx=1e+08 px" in res.stderr, res.stderr
    assert f"{tmp_path / 'o'} holds the 1 frame(s) before it and no perturb.json (incomplete)" in res.stderr
