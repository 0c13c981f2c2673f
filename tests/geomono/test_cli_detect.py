"""``geomono detect`` per CONTRACTS.md: one KITTI label file with scores per image, --viz, errors as one line."""

import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from geomono.kitti import read_labels


@pytest.fixture
def tiny_weights(tmp_path):
    from detector.config import InputConfig, ModelConfig
    from detector.infer import save_weights
    from detector.model import CenterNet3D

    torch.manual_seed(0)
    cfg = ModelConfig(stem_channels=8, stage_channels=(8, 8, 16, 16), neck_channels=8, head_channels=8)
    path = tmp_path / "tiny.pt"
    save_weights(path, CenterNet3D(cfg), cfg, InputConfig(input_width_px=320))
    return path


def test_detect_kitti_root_writes_one_scored_label_file_per_image(cli, kitti_object_root, tiny_weights, tmp_path):
    out, viz = tmp_path / "labels", tmp_path / "viz"
    res = cli("detect", kitti_object_root, "--out", out, "--weights", tiny_weights, "--viz", viz,
              "--score-threshold", "0.05")  # fmt: skip
    assert res.returncode == 0, res.stderr
    images = sorted(p.stem for p in (kitti_object_root / "image_2").glob("*.png"))
    assert sorted(p.stem for p in out.glob("*.txt")) == images
    assert sorted(p.stem for p in viz.glob("*.png")) == images
    n = 0
    for f in out.glob("*.txt"):
        for obj in read_labels(f, require_score=True):
            assert obj.type in ("Car", "Pedestrian", "Cyclist") and 0.05 <= obj.score <= 1
            assert obj.dimensions[0] > 0 and np.isfinite(obj.location).all()
            n += 1
    assert n > 0  # an untrained net at a 0.05 threshold still has peaks above it
    # 000015 has no calib: the assumed field of view is announced, naming the missing file
    assert "assuming" in res.stderr and str(kitti_object_root / "calib" / "000015.txt") in res.stderr


def test_detect_default_weights_on_one_image(cli, kitti_object_root, tmp_path):
    img = kitti_object_root / "image_2" / "000001.png"
    res = cli(
        "detect", img, "--calib", kitti_object_root / "calib" / "000001.txt", "--out", tmp_path, "--frame", "level"
    )
    assert res.returncode == 0, res.stderr
    objs = read_labels(tmp_path / "000001.txt", require_score=True)
    assert all(0.0 < o.score <= 1.0 for o in objs)
    # The threshold asks the heatmap peak (the score also carries the 3D confidence): a higher threshold
    # keeps a subset of the same boxes, with the same scores.
    res = cli(
        "detect", img, "--calib", kitti_object_root / "calib" / "000001.txt", "--out", tmp_path / "hi",
        "--frame", "level", "--score-threshold", "0.5",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    high = read_labels(tmp_path / "hi" / "000001.txt", require_score=True)
    assert len(high) < len(objs)
    assert {(o.location, o.score) for o in high} <= {(o.location, o.score) for o in objs}


def test_detect_averages_with_the_mirror_image_unless_told_not_to(cli, kitti_object_root, tmp_path):
    from detector.config import InputConfig, ModelConfig
    from detector.infer import Detector, save_weights
    from detector.model import CenterNet3D
    from geomono.images import read_image
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib

    torch.manual_seed(0)
    cfg = ModelConfig(stem_channels=8, stage_channels=(8, 8, 16, 16), neck_channels=8, head_channels=8)
    model = CenterNet3D(cfg)
    with torch.no_grad():  # outputs that vary over the image, so that the two modes differ visibly
        model.heads.reg[-1].weight.normal_(0, 0.3)
        model.heads.cls[-1].weight.normal_(0, 0.3)
    tiny_weights = tmp_path / "spread.pt"
    save_weights(tiny_weights, model, cfg, InputConfig(input_width_px=320))

    img = kitti_object_root / "image_2" / "000001.png"
    calib = kitti_object_root / "calib" / "000001.txt"
    common = ("--calib", calib, "--frame", "level", "--weights", tiny_weights, "--score-threshold", "0.05")
    for args, name in (((), "flip"), (("--no-flip-test",), "once")):
        res = cli("detect", img, "--out", tmp_path / name, *common, *args)
        assert res.returncode == 0, res.stderr
    got = {name: read_labels(tmp_path / name / "000001.txt", require_score=True) for name in ("flip", "once")}
    image = read_image(img)
    h, w = image.shape[:2]
    intr = intrinsics_from_calib(calib, w, h)
    for name, flip in (("flip", True), ("once", False)):
        det = Detector.from_weights(tiny_weights, flip_test=flip)
        ref = det.detect(image, intr, calib_camera_offset_m(calib), score_threshold=0.05)
        assert len(got[name]) == len(ref) > 0
        assert np.allclose([o.score for o in got[name]], [d.score for d in ref], atol=1e-4)  # files: 4 decimals
        assert np.allclose([o.location for o in got[name]], [d.location_m for d in ref], atol=0.006)  # 2 decimals
    assert [o.location for o in got["flip"]] != [o.location for o in got["once"]]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--attitude", "gt"], "needs KITTI roots with attitude.csv"),
        (["--weights", "/nonexistent.pt"], "weights file not found"),
        (["--intrinsics", "1,2,3"], "fx,fy,cx,cy"),
    ],
)
def test_detect_bad_input_is_one_line(cli, kitti_object_root, tmp_path, args, message):
    res = cli("detect", kitti_object_root / "image_2" / "000001.png", "--out", tmp_path, *args)
    assert res.returncode == 1
    assert message in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_detect_corrupt_weights_is_one_line(cli, kitti_object_root, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    res = cli("detect", kitti_object_root / "image_2" / "000001.png", "--out", tmp_path / "o", "--weights", bad)
    assert res.returncode == 1 and "not a weights file" in res.stderr and "Traceback" not in res.stderr


def test_detect_foreign_pickle_is_one_line_without_torch_warnings(cli, kitti_object_root, tmp_path):
    # a plain pickle of protocol 4 made torch print a two-line UserWarning before the error
    bad = tmp_path / "plain.pkl"
    bad.write_bytes(pickle.dumps({"x": 1}, protocol=4))
    res = cli("detect", kitti_object_root / "image_2" / "000001.png", "--out", tmp_path / "o", "--weights", bad)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [f"geomono detect: error: {bad}: not a weights file (UnpicklingError)"]


def test_detect_weights_with_a_bad_config_is_one_line(cli, kitti_object_root, tiny_weights, tmp_path):
    # a config the code cannot build (a misspelt option) was a traceback
    ckpt = torch.load(tiny_weights, map_location="cpu", weights_only=True)
    ckpt["model_cfg"]["orientation"] = "multi-bin"
    bad = tmp_path / "badcfg.pt"
    torch.save(ckpt, bad)
    res = cli("detect", kitti_object_root / "image_2" / "000001.png", "--out", tmp_path / "o", "--weights", bad)
    assert res.returncode == 1 and "bad model config" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [("std_rgb", [0.0, 0.0, 0.0], "std_rgb must be positive"), ("input_width_px", 0, "input_width_px must be > 0")],
)
def test_detect_weights_with_an_input_config_no_image_can_have_is_one_line(
    cli, kitti_object_root, tiny_weights, tmp_path, field, value, says
):
    # QA (session 26): an all-zero std gave a divide-by-zero warning and empty labels with exit 0
    ckpt = torch.load(tiny_weights, map_location="cpu", weights_only=True)
    ckpt["input_cfg"][field] = value
    bad = tmp_path / "badinput.pt"
    torch.save(ckpt, bad)
    res = cli("detect", kitti_object_root / "image_2" / "000001.png", "--out", tmp_path / "o", "--weights", bad)
    assert res.returncode == 1 and says in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_export_onnx_cli(cli, tiny_weights, tmp_path):
    res = cli("export", "--onnx", tmp_path / "d.onnx", "--weights", tiny_weights, "--check")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "d.onnx").is_file()
    err = float(res.stderr.strip().splitlines()[-1].split("=")[-1])
    assert err < 1e-3
    res = cli("export", "--onnx", tmp_path / "once.onnx", "--weights", tiny_weights, "--check", "--no-flip-test")
    assert res.returncode == 0, res.stderr
    assert float(res.stderr.strip().splitlines()[-1].split("=")[-1]) < 1e-3
    assert (tmp_path / "once.onnx").stat().st_size < (tmp_path / "d.onnx").stat().st_size
    # QA (session 29): a file onnxruntime cannot load gave its traceback; a device is written through, not replaced
    res = cli("export", "--onnx", "/dev/null", "--weights", tiny_weights, "--check")
    assert res.returncode == 1 and "/dev/null: onnxruntime cannot load it" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and Path("/dev/null").is_char_device()


def test_export_writes_the_onnx_file_whole_or_not_at_all(tiny_weights, tmp_path):
    # QA (session 29): under a file-size limit the export left a cut file over a good one (INVALID_PROTOBUF)
    import resource
    import signal

    (tmp_path / "o").mkdir()
    good = tmp_path / "o" / "d.onnx"
    assert (
        subprocess.run(
            [sys.executable, "-m", "geomono", "export", "--onnx", good, "--weights", tiny_weights]
        ).returncode
        == 0
    )
    before = good.read_bytes()
    limit = len(before) // 2

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "geomono", "export", "--onnx", good, "--weights", tiny_weights, "--no-flip-test"],
            capture_output=True,
            text=True,
            preexec_fn=small_files,
        )
    finally:
        signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert good.read_bytes() == before and sorted(p.name for p in good.parent.iterdir()) == ["d.onnx"]


@pytest.fixture(scope="module")
def tilted_root(tmp_path_factory):
    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    root = tmp_path_factory.mktemp("tilted")
    write_dataset(root, 2, seed=11, cfg=SynthConfig(sigma_rad=math.radians(2.0)), overwrite=True, preview=False)
    return root


def test_detect_gt_with_an_empty_or_repeating_attitude_csv_is_one_line(cli, tilted_root, tmp_path):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(tilted_root, root)
    for text, message in (
        ("frame,pitch_deg,roll_deg\n", "has a header but no rows"),
        ("frame,pitch_deg,roll_deg\n000000,1,0\n000000,2,0\n", "attitude.csv:3: frame '000000' again"),
    ):
        (root / "attitude.csv").write_text(text)
        res = cli("detect", root, "--attitude", "gt", "--out", tmp_path / "o")
        assert res.returncode == 1 and message in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


def test_detect_with_true_attitude_rotates_level_boxes_back(cli, tilted_root, tmp_path):
    from geomono.boxes import rotate_object
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib, read_attitude_csv
    from geomono.rotation import R_cam_level_from_angles

    for frame in ("level", "cam"):
        res = cli("detect", tilted_root, "--attitude", "gt", "--frame", frame, "--out", tmp_path / frame)
        assert res.returncode == 0, res.stderr
    truth = read_attitude_csv(tilted_root / "attitude.csv")
    n = 0
    for stem, (pitch, roll) in truth.items():
        R = R_cam_level_from_angles(pitch, roll)
        calib = tilted_root / "calib" / f"{stem}.txt"
        intr = intrinsics_from_calib(calib, 1242, 375)
        level = read_labels(tmp_path / "level" / f"{stem}.txt", require_score=True)
        cam = read_labels(tmp_path / "cam" / f"{stem}.txt", require_score=True)
        assert len(level) == len(cam)
        for a, b in zip(level, cam):
            expected = rotate_object(a, R, intr, calib_camera_offset_m(calib))
            assert b.location == pytest.approx(expected.location, abs=0.011)  # labels carry 2 decimals
            assert b.bbox == pytest.approx(expected.bbox, abs=0.011)
            n += 1
    assert n > 0, "the detector found nothing: the rotation was not exercised"


def test_detect_frame_ground_is_the_level_frame_moved_down_by_the_camera_height(cli, tilted_root, tmp_path):
    # issue 6: the boxes "with the camera height, on the ground" (level_to_ground was reachable from no command)
    res = cli("detect", tilted_root, "--attitude", "gt", "--frame", "level", "--out", tmp_path / "level")
    assert res.returncode == 0, res.stderr
    for height, extra in ((1.65, []), (100.0, ["--cam-height-m", "100"])):  # the default, and the highest taken
        out = tmp_path / f"ground{height}"
        res = cli("detect", tilted_root, "--attitude", "gt", "--frame", "ground", "--out", out, *extra)
        assert res.returncode == 0, res.stderr
        n = 0
        for path in sorted((tmp_path / "level").glob("*.txt")):
            level = read_labels(path, require_score=True)
            ground = read_labels(out / path.name, require_score=True)
            assert len(ground) == len(level)
            for a, b in zip(level, ground):
                assert b.location == pytest.approx((a.location[0], a.location[1] - height, a.location[2]), abs=0.011)
                assert (b.bbox, b.dimensions, b.rotation_y) == (a.bbox, a.dimensions, a.rotation_y)
                n += 1
        assert n > 0, "the detector found nothing"
    # the boxes of the ground truth stand on the road in the level frame: at the camera's height there
    truth = read_labels(tilted_root / "label_level" / "000000.txt")
    cars = [o for o in truth if o.type == "Car"]
    assert cars and all(abs(o.location[1] - 1.65) < 0.3 for o in cars)
    for bad, says in (
        (["--frame", "cam", "--cam-height-m", "1.5"], "--cam-height-m places the boxes of --frame ground"),
        (["--frame", "ground", "--cam-height-m", "0"], "--cam-height-m must be in (0, 100] m"),
        (["--frame", "ground", "--cam-height-m", "nan"], "--cam-height-m must be in (0, 100] m"),
        (["--frame", "ground", "--cam-height-m", "100.1"], "--cam-height-m must be in (0, 100] m"),
    ):
        res = cli("detect", tilted_root, "--out", tmp_path / "bad", *bad)
        assert res.returncode == 1 and says in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert not (tmp_path / "bad").exists()


def test_detect_with_classical_and_learned_attitude(cli, tilted_root, tmp_path):
    from detector.attitude_net import load_default_estimator
    from geomono.attitude import estimate_attitude
    from geomono.boxes import rotate_object
    from geomono.images import read_image
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib

    for method in ("classical", "learned"):
        for frame in ("level", "cam"):
            out = tmp_path / f"{method}-{frame}"
            res = cli("detect", tilted_root, "--attitude", method, "--frame", frame, "--out", out)
            assert res.returncode == 0, res.stderr
            assert sorted(p.name for p in out.glob("*.txt")) == ["000000.txt", "000001.txt"]
    # The camera frame's boxes are the level frame's rotated back by that method's own estimate.
    estimators = {"classical": estimate_attitude, "learned": load_default_estimator().estimate}
    for method, estimate in estimators.items():
        n = 0
        for stem in ("000000", "000001"):
            image = read_image(tilted_root / "image_2" / f"{stem}.png")
            calib = tilted_root / "calib" / f"{stem}.txt"
            intr = intrinsics_from_calib(calib, image.shape[1], image.shape[0])
            R = estimate(image, intr).R_cam_level
            level = read_labels(tmp_path / f"{method}-level" / f"{stem}.txt", require_score=True)
            cam = read_labels(tmp_path / f"{method}-cam" / f"{stem}.txt", require_score=True)
            assert len(level) == len(cam)
            for a, b in zip(level, cam):
                expected = rotate_object(a, R, intr, calib_camera_offset_m(calib))
                assert b.location == pytest.approx(expected.location, abs=0.011), method  # labels carry 2 decimals
                assert b.bbox == pytest.approx(expected.bbox, abs=0.011), method
                n += 1
        assert n > 0, f"{method}: the detector found nothing, the rotation was not exercised"


def test_detect_fast_uses_the_classical_fast_path(cli, tilted_root, tmp_path):
    from geomono.attitude import AttitudeConfig, estimate_attitude
    from geomono.boxes import rotate_object
    from geomono.images import read_image
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib

    res = cli("detect", tilted_root, "--attitude", "none", "--fast", "--out", tmp_path / "x")
    assert res.returncode == 1 and "--attitude classical" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = cli("detect", tilted_root, "--attitude", "learned", "--bands", "2", "--out", tmp_path / "x")
    assert res.returncode == 1 and "--bands" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    for frame in ("level", "cam"):
        res = cli(
            "detect", tilted_root, "--attitude", "classical", "--fast", "--frame", frame, "--out", tmp_path / frame
        )
        assert res.returncode == 0, res.stderr
        res = cli(
            "detect",
            tilted_root,
            "--attitude",
            "classical",
            "--bands",
            "2",
            "--frame",
            frame,
            "--out",
            tmp_path / f"{frame}-bands",
        )
        assert res.returncode == 0, res.stderr
    fits = {"fast": [], "default": [], "bands": []}
    for stem in ("000000", "000001"):
        image = read_image(tilted_root / "image_2" / f"{stem}.png")
        calib = tilted_root / "calib" / f"{stem}.txt"
        intr = intrinsics_from_calib(calib, image.shape[1], image.shape[0])
        for name, cfg, out in (
            ("fast", AttitudeConfig.fast(), ""),
            ("default", AttitudeConfig(), ""),
            ("bands", AttitudeConfig(bands=2), "-bands"),
        ):
            level = read_labels(tmp_path / f"level{out}" / f"{stem}.txt", require_score=True)
            cam = read_labels(tmp_path / f"cam{out}" / f"{stem}.txt", require_score=True)
            R = estimate_attitude(image, intr, cfg).R_cam_level
            for a, b in zip(level, cam):
                expected = rotate_object(a, R, intr, calib_camera_offset_m(calib))
                err = max(
                    np.abs(np.subtract(b.bbox, expected.bbox)).max(),
                    np.abs(np.subtract(b.location, expected.location)).max(),
                )
                fits[name].append(err)
    assert fits["fast"] and max(fits["fast"]) <= 0.011  # labels carry 2 decimals
    assert fits["bands"] and max(fits["bands"]) <= 0.011
    assert max(fits["default"]) > 0.011  # the default estimate would have rotated the boxes differently


def test_detect_refuses_two_inputs_with_one_stem(kitti_object_root, tmp_path, capsys):
    # Both would write out/x.txt: the second image's boxes would silently replace the first's.
    import shutil

    from geomono.cli import main

    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copy(kitti_object_root / "image_2" / "000001.png", tmp_path / folder / "x.png")
    code = main(["detect", str(tmp_path / "a" / "x.png"), str(tmp_path / "b" / "x.png"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 1 and len(err.strip().splitlines()) == 1 and "same stem 'x'" in err
    assert not (tmp_path / "o").exists()
    # one image twice (QA, session 29: "a/x.png and a/x.png have the same stem"), or as itself and in its folder
    for second in (tmp_path / "a" / "x.png", tmp_path / "a"):
        code = main(["detect", str(tmp_path / "a" / "x.png"), str(second), "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert code == 1 and len(err.strip().splitlines()) == 1 and "x.png is given twice" in err, err


def test_outputs_that_would_overwrite_the_inputs_are_refused(cli, kitti_object_root, tmp_path):
    import shutil

    # QA (session 23): --viz into the input folder replaced the image by its picture; --out on an input image
    # emptied it (opened for writing before it was read) and then said "cannot decode image"
    shutil.copy(kitti_object_root / "image_2" / "000001.png", tmp_path / "000001.png")
    before = (tmp_path / "000001.png").read_bytes()
    res = cli("detect", tmp_path, "--out", tmp_path / "labels", "--viz", tmp_path, "--fov-deg", "80")
    assert res.returncode == 1 and "--viz" in res.stderr and "is the folder of the input images" in res.stderr
    # nor beside them under other names (a.jpg's picture a.png: the next run refused two images of one stem)
    import cv2

    jpg = tmp_path / "jpg"
    jpg.mkdir()
    cv2.imwrite(str(jpg / "a.jpg"), cv2.imread(str(tmp_path / "000001.png")))
    res = cli("detect", jpg, "--out", tmp_path / "labels", "--viz", jpg, "--fov-deg", "80")
    assert res.returncode == 1 and "is the folder of the input images" in res.stderr, res.stderr
    assert sorted(p.name for p in jpg.iterdir()) == ["a.jpg"]
    # the folder as given, not a link's target's (a folder of links to the images: the image was overwritten by its
    # picture), and a folder given as INPUT whose images lie in its image_2/ (a review, session 35)
    links = tmp_path / "links"
    links.mkdir()
    (links / "a.png").symlink_to(tmp_path / "000001.png")
    seq = tmp_path / "seq"
    (seq / "image_2").mkdir(parents=True)
    shutil.copy(tmp_path / "000001.png", seq / "image_2" / "000000.png")
    for folder in (links, seq):
        res = cli("detect", folder, "--out", tmp_path / "labels", "--viz", folder, "--fov-deg", "80")
        assert res.returncode == 1 and "is the folder of the input images" in res.stderr, res.stderr
    assert (tmp_path / "000001.png").read_bytes() == before and not (seq / "000000.png").exists()
    res = cli("attitude", tmp_path / "000001.png", "--out", tmp_path / "000001.png", "--fov-deg", "80")
    assert res.returncode == 1 and "--out" in res.stderr and "is one of the inputs" in res.stderr
    # by another name (a hard link), and the calib file (the regression audit of session 23: both emptied)
    import os

    os.link(tmp_path / "000001.png", tmp_path / "linked.png")
    res = cli("attitude", tmp_path / "000001.png", "--out", tmp_path / "linked.png", "--fov-deg", "80")
    assert res.returncode == 1 and "is one of the inputs" in res.stderr
    assert (tmp_path / "000001.png").read_bytes() == before
    shutil.copy(kitti_object_root / "calib" / "000001.txt", tmp_path / "cal.txt")
    calib = (tmp_path / "cal.txt").read_bytes()
    res = cli("attitude", tmp_path / "000001.png", "--calib", tmp_path / "cal.txt", "--out", tmp_path / "cal.txt")
    assert res.returncode == 1 and "is one of the inputs" in res.stderr and (tmp_path / "cal.txt").read_bytes() == calib


def test_an_image_far_taller_than_wide_is_refused_before_the_network(cli, tmp_path):
    import cv2

    # QA (session 23): the width is scaled to the input's 640 px, so a 3x2000 px image became a 640x426,656 input
    # (12 GB and growing after a minute)
    cv2.imwrite(str(tmp_path / "tall.png"), np.zeros((2000, 3, 3), np.uint8))
    res = cli("detect", tmp_path / "tall.png", "--out", tmp_path / "labels", "--fov-deg", "70", timeout=120)
    assert res.returncode == 1 and "more than 4 times as tall as wide" in res.stderr and "Traceback" not in res.stderr


def test_detect_refuses_to_write_into_the_inputs_labels_or_calibs_and_warns_of_a_foreign_calib(
    cli, kitti_object_root, tiny_weights, tmp_path
):
    # --out r/label_2 replaced the ground truth with detections, --out r/calib the calibs (exit 0 both)
    import shutil

    from conftest import copy_kitti_frames

    root = copy_kitti_frames(kitti_object_root, tmp_path / "root", ["000001", "000002"])
    before = {p.name: p.read_bytes() for p in (root / "label_2").iterdir()}
    for sub in ("label_2", "calib"):
        res = cli("detect", root, "--out", root / sub, "--weights", tiny_weights)
        assert res.returncode == 1 and "is a folder of the input's labels or calibs" in res.stderr, res.stderr
    # QA (session 27): the same with the images given (image_2/ or a file) and the calib named, and a copy of
    # the truth anywhere: each was replaced, exit 0
    image, calib = root / "image_2" / "000001.png", root / "calib" / "000001.txt"
    for inputs, out in (
        ([root / "image_2", "--fov-deg", "80"], root / "label_2"),
        ([image, "--calib", calib], root / "calib"),
        ([image, "--calib", calib], root / "label_2"),
    ):
        res = cli("detect", *inputs, "--out", out, "--weights", tiny_weights)
        assert res.returncode == 1 and "is a folder of the input's labels or calibs" in res.stderr, res.stderr
    copy = tmp_path / "truth"
    shutil.copytree(root / "label_2", copy)
    res = cli("detect", image, "--out", copy, "--weights", tiny_weights, "--fov-deg", "80")
    assert res.returncode == 1 and "000001.txt there is not a label file of detections" in res.stderr
    assert {p.name: p.read_bytes() for p in copy.iterdir()} == before
    assert {p.name: p.read_bytes() for p in (root / "label_2").iterdir()} == before
    assert calib.read_bytes() == (kitti_object_root / "calib" / "000001.txt").read_bytes()
    # audit (session 33): the images' own folder as --out mixed label files into it (exit 0), as run refuses
    for inputs in ([root], [root / "image_2"], [image]):
        res = cli("detect", *inputs, "--out", root / "image_2", "--weights", tiny_weights, "--fov-deg", "80")
        assert res.returncode == 1 and "is the folder of the input images" in res.stderr, res.stderr
    assert sorted(p.suffix for p in (root / "image_2").iterdir()) == [".png", ".png"]
    out = tmp_path / "dets"  # an earlier detect's files are replaced, as before
    for _ in range(2):
        res = cli("detect", image, "--out", out, "--weights", tiny_weights, "--fov-deg", "80")
        assert res.returncode == 0, res.stderr
    # a KITTI calib (no image_size) on a quarter-size copy: its principal point lies outside, now said
    import cv2

    small = tmp_path / "small.png"
    img = cv2.imread(str(root / "image_2" / "000001.png"))
    cv2.imwrite(str(small), cv2.resize(img, (img.shape[1] // 4, img.shape[0] // 4)))
    res = cli(
        "detect", small, "--calib", root / "calib" / "000001.txt", "--out", tmp_path / "o", "--weights", tiny_weights
    )
    assert res.returncode == 0 and "principal point" in res.stderr and "lies outside" in res.stderr


def test_export_without_weights_refuses_to_write_over_a_shipped_file(tiny_weights, tmp_path, monkeypatch, capsys):
    # QA (session 27): `geomono export --onnx detector/weights/default.pt` replaced the shipped weights (the
    # guard covered an explicit --weights only); the shipped folder is a copy here, so a failure harms nothing
    import detector.infer
    from geomono.cli import main

    shipped = tmp_path / "weights"
    shipped.mkdir()
    for name in ("default.pt", "attitude_net.pt"):
        (shipped / name).write_bytes(tiny_weights.read_bytes())
    monkeypatch.setattr(detector.infer, "default_weights_path", lambda: shipped / "default.pt")
    for name in ("default.pt", "attitude_net.pt"):
        assert main(["export", "--onnx", str(shipped / name)]) == 1
        assert f"is a file geomono ships in {shipped}" in capsys.readouterr().err
        assert (shipped / name).read_bytes() == tiny_weights.read_bytes()
    assert main(["export", "--onnx", str(tmp_path / "d.onnx")]) == 0 and (tmp_path / "d.onnx").is_file()


def test_export_refuses_its_own_weights_as_output_and_check_fails_above_its_tolerance(
    cli, tiny_weights, tmp_path, monkeypatch
):
    before = tiny_weights.read_bytes()
    res = cli("export", "--onnx", tiny_weights, "--weights", tiny_weights)
    assert res.returncode == 1 and "would replace the weights" in res.stderr
    assert tiny_weights.read_bytes() == before
    import argparse

    import detector.export as ex
    from geomono.cli import export as export_cli
    from geomono.errors import InputError

    monkeypatch.setattr(ex, "check_onnx", lambda *a, **k: float("inf"))
    args = argparse.Namespace(onnx=str(tmp_path / "x.onnx"), weights=str(tiny_weights), check=True, no_flip_test=True)
    with pytest.raises(InputError, match="--check: onnxruntime's outputs differ"):
        export_cli.run(args)


def test_detect_gt_reads_each_frame_in_its_own_roots_attitude_csv(tiny_weights, tmp_path, monkeypatch):
    # QA (session 27): the roots' attitude.csv were merged by frame name, so a root whose file still listed
    # frames it had no images for gave its rows to another root's frames of those names
    from geomono.cli.common import attitude_source
    from geomono.kitti import write_attitude_csv

    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        (root / "image_2").mkdir(parents=True)
    write_attitude_csv(a / "attitude.csv", [("000000", 0.01, 0.02)])
    write_attitude_csv(b / "attitude.csv", [("000000", 0.05, -0.03), ("000001", 0.0, 0.0)])  # b has image 000001
    gt = attitude_source("gt", [a, b], frame_roots={"000000": a, "000001": b})  # a sorts before b
    att = gt("000000", None, None)
    assert (att.pitch_rad, att.roll_rad) == pytest.approx((0.01, 0.02), abs=1e-9) and gt.frames == {"000000", "000001"}
    assert attitude_source("gt", [b], frame_roots={"000002": b}).frames == frozenset()  # not in its own root's


def test_detect_checks_every_frame_before_writing_and_warns_of_other_labels_in_out(cli, tiny_weights, tmp_path):
    # a malformed calib in the third frame, or a frame missing from attitude.csv, stopped the run with two label
    # files written; labels of other frames in --out were left beside the new ones without a word
    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    root = tmp_path / "root"
    write_dataset(root, 3, seed=5, cfg=SynthConfig(effects=False), overwrite=True, preview=False)
    good = (root / "calib" / "000002.txt").read_text()
    (root / "calib" / "000002.txt").write_text("P2: 1 2 x\n")
    res = cli("detect", root, "--out", tmp_path / "o1", "--weights", tiny_weights)
    assert res.returncode == 1 and "000002.txt" in res.stderr and not list((tmp_path / "o1").glob("*.txt"))
    # a D: line OpenCV refuses (QA, session 29: frames 0 and 1 were written first), with --calib too
    (root / "calib" / "000002.txt").write_text(good + "D: 0.1 0.2 0.3\n")
    for extra in ([], ["--calib", root / "calib" / "000002.txt"]):
        res = cli("detect", root, "--out", tmp_path / "o1", "--weights", tiny_weights, *extra)
        line = len(good.splitlines()) + 1  # the error names the file and the D: line
        assert res.returncode == 1 and f"000002.txt:{line}: D: expected 4, 5, 8, 12 or 14" in res.stderr, res.stderr
        assert not list((tmp_path / "o1").glob("*.txt"))
    (root / "calib" / "000002.txt").write_text(good)
    rows = (root / "attitude.csv").read_text().splitlines()
    (root / "attitude.csv").write_text("\n".join(rows[:-1]) + "\n")
    res = cli("detect", root, "--out", tmp_path / "o2", "--weights", tiny_weights, "--attitude", "gt")
    assert res.returncode == 1 and "1 frame(s) are not in their root's attitude.csv" in res.stderr
    assert not list((tmp_path / "o2").glob("*.txt"))
    (tmp_path / "o3").mkdir()
    (tmp_path / "o3" / "999999.txt").write_text("")
    res = cli("detect", root, "--out", tmp_path / "o3", "--weights", tiny_weights)
    assert res.returncode == 0 and "already holds 1 label file(s) of frames not in this run" in res.stderr


def test_detect_writes_each_label_file_and_picture_whole_or_not_at_all(cli, tiny_weights, tmp_path):
    # QA (session 29): under a file-size limit a label file was cut mid-line, and the next detect into that folder
    # refused it as "not a label file of detections"
    import resource

    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    root = tmp_path / "root"
    write_dataset(root, 1, seed=5, cfg=SynthConfig(effects=False), overwrite=True, preview=False)
    out, viz = tmp_path / "o", tmp_path / "viz"
    res = cli("detect", root, "--out", out, "--weights", tiny_weights, "--viz", viz, "--score-threshold", "0")
    assert res.returncode == 0, res.stderr
    whole = (out / "000000.txt").read_bytes()
    assert len(whole) > 1024 and (viz / "000000.png").stat().st_size > 1024

    def small_files():  # in the child: files of at most 1 KiB
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))

    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # (inherited: a write past the limit fails, it does not kill)
    picture = (viz / "000000.png").read_bytes()
    try:
        for threshold, more in (("0", []), ("1", ["--viz", viz])):  # the labels over the limit, then the picture
            res = subprocess.run(
                [sys.executable, "-m", "geomono", "detect", root, "--out", out, "--weights", tiny_weights]
                + ["--score-threshold", threshold, *more],
                capture_output=True,
                text=True,
                preexec_fn=small_files,
            )
            assert res.returncode == 1 and res.stderr.count("\n") == 1, res.stderr
            if not more:
                assert (out / "000000.txt").read_bytes() == whole  # the earlier file, as it was
            assert sorted(p.name for p in out.iterdir()) == ["000000.txt"]
    finally:
        signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    assert (viz / "000000.png").read_bytes() == picture
    assert sorted(p.name for p in viz.iterdir()) == ["000000.png"]


def test_detect_says_which_frames_it_could_not_rectify_and_whose_camera_it_assumed(cli, tiny_weights, tmp_path):
    # QA (session 29): a frame without a valid estimate was detected unrectified, its --frame level boxes those of
    # the tilted camera, and an assumed camera was said only once as a warning: the labels cannot carry either
    import cv2

    cv2.imwrite(str(tmp_path / "blank.png"), np.full((120, 360, 3), 90, np.uint8))  # no lines: no attitude
    args = ["detect", tmp_path / "blank.png", "--out", tmp_path / "o", "--weights", tiny_weights]
    res = cli(*args, "--attitude", "classical", "--frame", "level")
    assert res.returncode == 0, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "1 not rectified, no valid --attitude classical estimate (e.g. blank)" in last, last
    assert "1 with assumed intrinsics (a field of view, no calibration)" in last
    res = cli(*args, "--intrinsics", "300,300,180,60")  # --attitude none, a given camera: nothing to say
    assert res.stderr.strip().splitlines()[-1].endswith(f"-> {tmp_path / 'o'}"), res.stderr


def test_an_unreadable_image_among_good_ones_is_named_and_the_others_are_detected(
    cli, kitti_object_root, tiny_weights, tmp_path
):
    # a crash-safety audit (session 34): detect (and attitude) stopped at the first bad image of a folder, the later
    # good ones never processed, without saying the output was partial
    import shutil

    folder = tmp_path / "images"
    folder.mkdir()
    for stem in ("000001", "000003"):
        shutil.copy(kitti_object_root / "image_2" / f"{stem}.png", folder / f"{stem}.png")
    (folder / "000002.png").write_bytes(b"not an image")
    out = tmp_path / "det"
    out.mkdir()
    (out / "000002.txt").write_text("Car 0 0 0 0 0 10 10 1 1 1 0 1 10 0 0.9\n")  # an earlier run's: not this run's
    res = cli("detect", folder, "--out", out, "--weights", tiny_weights, "--fov-deg", "80", "--attitude", "none")
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert "1 image(s) could not be read" in res.stderr and "000002.png: cannot decode image" in res.stderr
    assert "the labels of the other 2 are in" in res.stderr
    assert sorted(p.name for p in out.glob("*.txt")) == ["000001.txt", "000003.txt"]  # the earlier 000002 removed
    res = cli("attitude", folder, "--fov-deg", "80", "--out", tmp_path / "att.jsonl")
    assert res.returncode == 1 and "1 image(s) could not be read" in res.stderr, res.stderr
    assert f"the records of the other 2 are written to {tmp_path / 'att.jsonl'}" in res.stderr
    frames = [json.loads(line)["frame"] for line in (tmp_path / "att.jsonl").read_text().splitlines()]
    assert frames == ["000001", "000003"]
    # a later error of the loop names the unreadable image too (a review: it hid it until the flag was mended)
    first_bad = tmp_path / "first_bad"
    first_bad.mkdir()
    (first_bad / "a.png").write_bytes(b"not an image")
    shutil.copy(kitti_object_root / "image_2" / "000001.png", first_bad / "b.png")
    res = cli("attitude", first_bad, "--intrinsics", "0.5,0.5,160,120")  # no camera for b.png's size
    assert res.returncode == 1 and "no pinhole camera's" in res.stderr, res.stderr
    assert "; before it, 1 image(s) could not be read (" in res.stderr and "a.png: cannot decode" in res.stderr
    # a broken link is named like an undecodable file (it was left out silently, exit 0; session 35)
    (first_bad / "a.png").unlink()
    (first_bad / "a.png").symlink_to(tmp_path / "gone.png")
    res = cli("attitude", first_bad, "--fov-deg", "80")
    assert res.returncode == 1 and "1 image(s) could not be read" in res.stderr, res.stderr
    assert f"a.png: image not found (a broken link to {tmp_path / 'gone.png'})" in res.stderr
    assert [json.loads(line)["frame"] for line in res.stdout.splitlines()] == ["b"]
    # none readable: said so, not "the records of the other 0"
    for stem in ("000001", "000003"):
        (folder / f"{stem}.png").write_bytes(b"")
    res = cli("attitude", folder, "--fov-deg", "80")
    assert (
        res.returncode == 1 and "3 image(s) could not be read" in res.stderr and "no records were written" in res.stderr
    )


def test_a_stopped_detect_says_how_many_label_files_are_an_earlier_runs(tiny_weights, tmp_path, monkeypatch, capsys):
    # QA (session 36): stopped after 2 of 150 frames, a folder of an earlier run's labels held 2 new files and 148
    # old ones, all alike, and the run said only "interrupted"
    import geomono.kitti
    from geomono.cli import main
    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    root = tmp_path / "root"
    write_dataset(root, 3, seed=5, cfg=SynthConfig(effects=False), overwrite=True, preview=False)
    out = tmp_path / "o"
    assert main(["detect", str(root), "--out", str(out), "--weights", str(tiny_weights)]) == 0
    capsys.readouterr()
    write = geomono.kitti.write_labels

    written = []

    def stopped_after_one(path, objects):  # a Ctrl-C as the second frame's labels are about to be written
        if written:
            raise KeyboardInterrupt
        written.append(path)
        write(path, objects)

    monkeypatch.setattr(geomono.kitti, "write_labels", stopped_after_one)
    assert main(["detect", str(root), "--out", str(out), "--weights", str(tiny_weights)]) == 130
    err = capsys.readouterr().err
    assert f"detect: stopped after 1 of 3 image(s); the other 2 label file(s) in {out} are an earlier run's" in err
