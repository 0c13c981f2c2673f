import re

import numpy as np
import pytest

from geomono.kitti import distortion_from_calib, intrinsics_from_calib, read_calib


def test_udacity_chessboards_give_the_known_camera(cli, dashcam_root, tmp_path):
    images = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal"
    out = tmp_path / "cam.txt"
    res = cli("intrinsics", images, "--pattern", "9x6", "--out", out)
    assert res.returncode == 0, res.stderr
    assert "boards found: 17 of 20" in res.stdout
    rms = float(res.stdout.split("RMS reprojection error:")[1].split()[0])
    assert 0.3 < rms < 1.5
    intr = intrinsics_from_calib(out, 1280, 720)
    assert intr.fx == pytest.approx(1156, abs=10)
    assert intr.cx == pytest.approx(671, abs=10)
    assert intr.cy == pytest.approx(389, abs=10)
    d = distortion_from_calib(out)
    assert d.shape == (5,) and d[0] < -0.1  # strong barrel distortion of that lens
    assert np.allclose(read_calib(out)["image_size"], [1280, 720])


def test_no_board_is_a_one_line_error(cli, tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "plain.png"), np.full((120, 160, 3), 128, np.uint8))
    res = cli("intrinsics", tmp_path / "plain.png", "--out", tmp_path / "c.txt")
    assert res.returncode == 1
    assert "no 9x6 chessboard found" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "c.txt").exists()


def test_unreadable_images_and_bad_pattern_are_one_line_errors(cli, tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    res = cli("intrinsics", bad, "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "broken.jpg" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "c.txt").exists()
    res = cli("intrinsics", bad, "--pattern", "nine", "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "--pattern" in res.stderr
    res = cli("intrinsics", tmp_path / "missing.jpg", "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "no such file" in res.stderr
    (tmp_path / "empty").mkdir()
    res = cli("intrinsics", tmp_path / "empty", "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and f"no input images in {tmp_path / 'empty'}" in res.stderr


def test_tiny_and_extreme_aspect_images_are_skipped_not_fatal(cli, dashcam_root, tmp_path):
    import cv2

    for name, shape in (("one.png", (1, 1, 3)), ("three.png", (3, 3, 3)), ("wide.png", (4, 4000, 3))):
        cv2.imwrite(str(tmp_path / name), np.zeros(shape, np.uint8))
        res = cli("intrinsics", tmp_path / name, "--out", tmp_path / "c.txt")
        assert res.returncode == 1, res.stderr
        assert res.stderr == "geomono intrinsics: error: no 9x6 chessboard found in any of the 1 images\n"
        assert not (tmp_path / "c.txt").exists()
    # before a good image, a tiny one neither crashes nor sets the size the good one is measured against
    board = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal" / "calibration2.jpg"
    res = cli("intrinsics", tmp_path / "one.png", tmp_path / "wide.png", board, "--out", tmp_path / "c.txt")
    assert res.returncode == 0, res.stderr
    assert "boards found: 1 of 3 images" in res.stdout and "Traceback" not in res.stderr
    assert np.allclose(read_calib(tmp_path / "c.txt")["image_size"], [1280, 720])


@pytest.mark.parametrize("pattern", ["1x1", "2x2", "2x9", "9x2"])
def test_a_pattern_under_3x3_is_a_one_line_error(cli, dashcam_root, tmp_path, pattern):
    board = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal" / "calibration2.jpg"
    res = cli("intrinsics", board, "--pattern", pattern, "--out", tmp_path / "c.txt")
    assert res.returncode == 1
    assert res.stderr == f"geomono intrinsics: error: --pattern needs at least 3x3 inner corners, got '{pattern}'\n"
    assert not (tmp_path / "c.txt").exists()


@pytest.mark.parametrize("square", ["nan", "inf", "-inf", "0", "-0.02"])
def test_square_size_must_be_finite_and_positive(cli, dashcam_root, tmp_path, square):
    cal = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal"
    res = cli(
        "intrinsics",
        cal / "calibration2.jpg",
        cal / "calibration3.jpg",
        f"--square-m={square}",
        "--out",
        tmp_path / "c.txt",
    )
    assert res.returncode == 1
    assert res.stderr == f"geomono intrinsics: error: --square-m must be a finite number > 0, got {float(square)}\n"
    assert not (tmp_path / "c.txt").exists()


def test_an_unreadable_board_among_good_ones_is_an_error_and_one_board_a_warning(cli, dashcam_root, tmp_path):
    # CONTRACTS.md: an unreadable image is a one-line error and exit 1 (it was a warning, and K came from the rest)
    boards = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal"
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    res = cli("intrinsics", boards / "calibration2.jpg", bad, "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "broken.jpg" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "c.txt").exists()
    # one board: K is written, with a warning that one view constrains it poorly
    res = cli("intrinsics", boards / "calibration2.jpg", "--out", tmp_path / "c.txt")
    assert res.returncode == 0 and "a chessboard in only 1 image(s)" in res.stderr
    assert (tmp_path / "c.txt").is_file()


def test_a_fronto_parallel_board_an_out_over_an_input_and_the_order_of_the_inputs(dashcam_root, tmp_path, capsys):
    # QA (session 25): a board square to the camera (a scan) gave a cv2.error traceback; --out could replace an
    # input image; an odd-sized image first skipped every other board (fx 2096 for 1156); a file named and inside
    # its folder counted twice
    import cv2

    from geomono.cli import main
    from geomono.cli.intrinsics import calibrate_chessboard

    board = np.full((480, 640), 255, np.uint8)
    for i in range(10):
        for j in range(7):
            if (i + j) % 2 == 0:
                board[100 + j * 40 : 140 + j * 40, 120 + i * 40 : 160 + i * 40] = 0
    cv2.imwrite(str(tmp_path / "scan.png"), board)
    assert main(["intrinsics", str(tmp_path / "scan.png"), "--out", str(tmp_path / "cam.txt")]) == 1
    err = capsys.readouterr().err.splitlines()  # the one-board warning, then the one-line error
    assert err[-1].startswith("geomono intrinsics: error:") and "do not constrain the camera" in err[-1]
    assert "Traceback" not in "".join(err)
    assert main(["intrinsics", str(tmp_path / "scan.png"), "--out", str(tmp_path / "scan.png")]) == 1
    assert "--out is one of the input images" in capsys.readouterr().err
    images = sorted((dashcam_root / "udacity_advanced_lane_lines" / "camera_cal").glob("*.jpg"))
    odd = [p for p in images if cv2.imread(str(p)).shape[:2] != (720, 1280)]
    assert odd  # the set holds 1281x721 images
    a = calibrate_chessboard(images, (9, 6))
    b = calibrate_chessboard(odd[:1] + [p for p in images if p != odd[0]] + [images[0]], (9, 6))
    np.testing.assert_allclose(b.K, a.K, rtol=1e-6)
    assert len(b.found) == len(a.found)


def test_board_views_all_square_to_the_camera_are_refused(cli, tmp_path):
    # QA (session 29): three fronto-parallel views (scaled and shifted, as a scan is) calibrated without a
    # cv2.error: RMS 0.000 px, fx = 3.6e6 px, written as a valid camera that every command then read
    import cv2

    board = np.full((9 * 40, 12 * 40), 255, np.uint8)
    for j in range(7):
        for i in range(10):
            if (i + j) % 2 == 0:
                board[(j + 1) * 40 : (j + 2) * 40, (i + 1) * 40 : (i + 2) * 40] = 0
    for n, (scale, dx, dy) in enumerate([(1.0, 100, 50), (1.3, 300, 100), (0.8, 500, 200)]):
        M = np.array([[scale, 0, dx], [0, scale, dy]], np.float64)
        cv2.imwrite(str(tmp_path / f"f{n}.png"), cv2.warpAffine(board, M, (1280, 720), borderValue=200))
    res = cli("intrinsics", *sorted(tmp_path.glob("f*.png")), "--out", tmp_path / "cam.txt")
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert "of square to the camera: the focal length is not constrained" in res.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "cam.txt").exists()


def test_a_fit_that_puts_the_principal_point_outside_the_image_is_refused(cli, dashcam_root, tmp_path):
    # QA (session 35): a 3x3 pattern found in one view fitted cy = 2030 px for a 720-px image (p1 = -1.1), written
    # with exit 0; every image undistorted by it then read "too few segments (0)"
    cal = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal"
    res = cli("intrinsics", cal, "--pattern", "3x3", "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert re.search(r"puts the principal point at \(-?\d+, -?\d+\) px, outside the 1280x720 image", res.stderr)
    assert not (tmp_path / "c.txt").exists()


def test_a_board_too_large_to_print_is_a_one_line_error(cli, tmp_path):
    # QA (session 37): --pattern 99999x99999 ended in an _ArrayMemoryError traceback (112 GiB of object points)
    res = cli("intrinsics", tmp_path / "any.jpg", "--pattern", "99999x99999", "--out", tmp_path / "c.txt")
    assert res.returncode == 1 and "at most 100x100 inner corners" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_the_square_size_changes_nothing_written(cli, dashcam_root, tmp_path):
    # QA (session 37): --square-m 1e-30 failed as "all fronto-parallel?" and 1e38 overflowed a cast: the size only
    # scales the boards' translations, which nothing writes
    cal = dashcam_root / "udacity_advanced_lane_lines" / "camera_cal"
    views = [cal / f"calibration{k}.jpg" for k in (2, 3, 6)]
    outs = []
    for square in ("0.025", "1e-30", "1e38"):
        out = tmp_path / f"{square}.txt"
        res = cli("intrinsics", *views, "--square-m", square, "--out", out)
        assert res.returncode == 0 and "Warning" not in res.stderr, res.stderr
        outs.append(out.read_text())
    assert outs[0] == outs[1] == outs[2]
