import math

import numpy as np
import pytest

from geomono import kitti
from geomono.errors import CalibFormatError, LabelFormatError

LINE = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"


def test_label_round_trip(tmp_path):
    obj = kitti.parse_label_line(LINE)
    assert obj.type == "Car" and obj.dimensions == (1.65, 1.67, 3.64) and obj.score is None
    path = tmp_path / "a.txt"
    kitti.write_labels(path, [obj, obj.with_(score=0.5)])
    back = kitti.read_labels(path)
    assert back[0] == obj
    assert back[1].score == 0.5


def test_empty_and_whitespace(tmp_path):
    path = tmp_path / "e.txt"
    path.write_text("")
    assert kitti.read_labels(path) == []
    path.write_text("\n  " + LINE.replace(" ", "   ") + "  \n\n")
    assert len(kitti.read_labels(path)) == 1


@pytest.mark.parametrize(
    "bad,message",
    [
        ("Car 0 0 1 2 3", "expected 15 or 16 fields"),
        (LINE.replace("46.70", "nan"), "NaN"),
        (LINE.replace("46.70", "abc"), "non-numeric"),
        (LINE.replace("587.01", "614.50"), "left edge right of its right edge"),
        (LINE.replace("173.33", "200.50"), "top below its bottom"),
        # 1e300 metres overflowed the evaluator's IoUs into numpy warnings (QA, session 26)
        (LINE.replace("46.70", "1e300"), "a field beyond"),
    ],
)
def test_bad_label_lines_name_file_and_line(tmp_path, bad, message):
    path = tmp_path / "bad.txt"
    path.write_text(LINE + "\n" + bad + "\n")
    with pytest.raises(LabelFormatError, match=rf"bad.txt:2: .*{message}"):
        kitti.read_labels(path)
    # the evaluator's bulk reader refuses what read_labels refuses
    from geomono.metrics.kitti_ap import _read_rows

    with pytest.raises(LabelFormatError, match=rf"bad.txt:2: .*{message}"):
        _read_rows(path, detections=False)


GOOD_P2 = "P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003"


@pytest.mark.parametrize(
    "bad,message",
    [
        ("P2: 1 2 3", "P2 has 3 values, expected 12"),
        (GOOD_P2.replace("721.5", "0"), "focal"),
        ("image_size: 0 0", "image_size must be two positive integers"),
        ("D: 0.1 0.2 0.3", "expected 4, 5, 8, 12 or 14 distortion coefficients"),
    ],
)
def test_bad_calib_lines_name_file_and_line(tmp_path, bad, message):
    # issue 2: a malformed line is an error that names the file and the line (a P2 of the wrong size named the
    # file only: the checks after reading did not know the line, the audit of session 31)
    path = tmp_path / "bad.txt"
    lines = ["# a comment", "P0: " + GOOD_P2[4:], GOOD_P2, "R0_rect: 1 0 0 0 1 0 0 0 1"]
    key = bad.split(":")[0]
    lines = [bad if line.startswith(key + ":") else line for line in lines]
    if key not in ("P2",):
        lines.insert(2, bad)  # line 3
    path.write_text("\n".join(lines) + "\n")
    line = next(k for k, text in enumerate(lines, start=1) if text == bad)
    with pytest.raises(CalibFormatError, match=rf"bad.txt:{line}: .*{message}"):
        calib = kitti.read_calib(path)
        kitti.intrinsics_from_calib(path, 1242, 375, calib)
        kitti.calib_image_size(path, calib)
        kitti.distortion_from_calib(path, calib)
    # the same message from a dict made by hand names the file alone
    with pytest.raises(CalibFormatError, match=r"^<calib>: P2 has 3 values"):
        kitti.projection_matrix({"P2": np.zeros(3)})


def test_a_far_but_finite_box_is_a_box(tmp_path):
    # the bound is for overflow, not for judging: a detection 2e6 m away is read (and scored) by both readers
    from geomono.metrics.kitti_ap import _read_rows

    path = tmp_path / "far.txt"
    path.write_text(LINE.replace("46.70", "2e6") + "\n")
    assert kitti.read_labels(path)[0].location[2] == 2e6
    assert _read_rows(path, detections=False)[1][0, 12] == 2e6


def test_detection_needs_score(tmp_path):
    path = tmp_path / "det.txt"
    path.write_text(LINE + "\n")
    with pytest.raises(LabelFormatError, match="without a score"):
        kitti.read_labels(path, require_score=True)


def test_calib_variants(tmp_path):
    K = np.array([[700.0, 0, 600.0], [0, 701.0, 180.0], [0, 0, 1]])
    P = np.hstack([K, [[45.0], [0.2], [0.003]]])
    only_p2 = tmp_path / "p2.txt"
    only_p2.write_text(kitti.format_calib_line("P2", P.ravel()) + "\n")
    intr = kitti.intrinsics_from_calib(only_p2)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (700.0, 701.0, 600.0, 180.0)
    only_p0 = tmp_path / "p0.txt"
    kitti.write_calib(only_p0, {"P0": np.hstack([K, np.zeros((3, 1))]), "Tr": np.eye(3, 4)})
    assert kitti.intrinsics_from_calib(only_p0).fx == 700.0
    no_p = tmp_path / "none.txt"
    no_p.write_text("R0_rect: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(CalibFormatError, match="no P2 or P0"):
        kitti.intrinsics_from_calib(no_p)
    bad = tmp_path / "bad.txt"
    bad.write_text("P2: 1 2 x\n")
    with pytest.raises(CalibFormatError, match="bad.txt:1"):
        kitti.read_calib(bad)
    zero = tmp_path / "zero.txt"
    zero.write_text(kitti.format_calib_line("P2", np.zeros(12)) + "\n")
    with pytest.raises(CalibFormatError):
        kitti.intrinsics_from_calib(zero)
    # KITTI raw's calib_cam_to_cam.txt: a date line first, then P_rect_02 (the date was a non-numeric error)
    raw = tmp_path / "calib_cam_to_cam.txt"
    raw.write_text(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
        + kitti.format_calib_line("P_rect_02", P.ravel())
        + "\n"
    )
    assert kitti.intrinsics_from_calib(raw).fx == 700.0
    # a byte-order mark before the first key (it was read as part of the key)
    bom = tmp_path / "bom.txt"
    bom.write_text("\ufeff" + kitti.format_calib_line("P2", P.ravel()) + "\n", encoding="utf-8")
    assert kitti.intrinsics_from_calib(bom).cx == 600.0
    twice = tmp_path / "twice.txt"
    twice.write_text(
        kitti.format_calib_line("P2", P.ravel()) + "\n" + kitti.format_calib_line("P2", 2 * P.ravel()) + "\n"
    )
    with pytest.raises(CalibFormatError, match="twice.txt:2: 'P2' given a second time"):
        kitti.read_calib(twice)
    label = tmp_path / "bom_label.txt"
    label.write_text("\ufeff" + LINE + "\n", encoding="utf-8")
    assert kitti.read_labels(label)[0].type == "Car"


def test_real_kitti_files(kitti_object_root):
    for calib in sorted((kitti_object_root / "calib").glob("*.txt")):
        intr = kitti.intrinsics_from_calib(calib)
        assert 650 < intr.fx < 760 and 550 < intr.cx < 650
    n = 0
    for label in sorted((kitti_object_root / "label_2").glob("*.txt")):
        for obj in kitti.read_labels(label):
            assert obj.type in kitti.KITTI_CLASSES
            if obj.type == "DontCare":
                continue
            assert -math.pi - 0.01 <= obj.rotation_y <= math.pi + 0.01
            n += 1
    assert n > 20


def test_attitude_csv_rows_never_read_minus_zero():
    # synth and perturb write these lines; -0.0 (a zero roll's sign) printed "-0.000000"
    assert kitti.attitude_csv_row("000000", -0.0, -1e-12) == "000000,0.000000,0.000000\n"
    assert kitti.attitude_csv_row("x", math.radians(1.25), math.radians(-0.5)) == "x,1.250000,-0.500000\n"


@pytest.mark.parametrize(
    "frame, pitch_deg",
    [("000001", math.nan), ("000001", 90.0), ("000001", -120.0), ("a,b", 1.0), (" a", 1.0), ("", 1.0)],
)
def test_an_attitude_row_that_would_not_read_back_is_refused(tmp_path, frame, pitch_deg):
    # QA (session 30): written without a word, then refused by read_attitude_csv (or read as another frame)
    with pytest.raises(CalibFormatError, match="attitude.csv"):
        kitti.write_attitude_csv(tmp_path / "a.csv", [(frame, math.radians(pitch_deg), 0.0)])
    assert not (tmp_path / "a.csv").exists()
    kitti.write_attitude_csv(tmp_path / "ok.csv", [("000001", math.radians(89.9), 0.0)])
    assert kitti.read_attitude_csv(tmp_path / "ok.csv")["000001"][0] == pytest.approx(math.radians(89.9))


def test_attitude_csv(tmp_path):
    path = tmp_path / "attitude.csv"
    kitti.write_attitude_csv(path, [("000001", 0.01, -0.02), ("x_2", 0.0, 0.5)])
    got = kitti.read_attitude_csv(path)
    assert got["000001"] == pytest.approx((0.01, -0.02), abs=1e-9)
    assert got["x_2"] == pytest.approx((0.0, 0.5), abs=1e-9)
    path.write_text("frame,pitch_deg,roll_deg\n000001,1.5,-0.5\n000002_3,0,2\n")
    att = kitti.read_attitude_csv(path)
    assert att["000001"] == pytest.approx((math.radians(1.5), math.radians(-0.5)))
    assert set(att) == {"000001", "000002_3"}
    path.write_text("frame,pitch_deg,roll_deg\n000001,abc,1\n")
    with pytest.raises(CalibFormatError, match="attitude.csv:2"):
        kitti.read_attitude_csv(path)
    path.write_text("a,b\n")
    with pytest.raises(CalibFormatError, match="header"):
        kitti.read_attitude_csv(path)
    path.write_text("frame,pitch_deg,roll_deg\n000000,1,0\n000001,0,0\n000000,2,0\n")
    with pytest.raises(CalibFormatError, match=r"attitude.csv:4: frame '000000' again \(first on line 2\)"):
        kitti.read_attitude_csv(path)
    # as a spreadsheet saves it: a byte-order mark and CRLF line ends
    path.write_bytes("frame,pitch_deg,roll_deg\r\n000001,1.5,-0.5\r\n".encode("utf-8-sig"))
    assert kitti.read_attitude_csv(path)["000001"] == pytest.approx((math.radians(1.5), math.radians(-0.5)))
    # QA (session 36): a fourth field under the three-column header was dropped, an empty frame name read as ''
    for row, needle in [
        ("000001,1.0,2.0,99", "expected 3 fields as the header has, got 4"),
        ("000001,1.0", "expected 3 fields as the header has, got 2"),
        (" ,1.0,2.0", "the frame name is empty"),
    ]:
        path.write_text(f"frame,pitch_deg,roll_deg\n{row}\n")
        with pytest.raises(CalibFormatError, match=f"attitude.csv:2: {needle}"):
            kitti.read_attitude_csv(path)
    path.write_text("frame,pitch_deg,roll_deg,note\n000001,1.0,2.0,x\n")  # a column of one's own, in every row
    assert set(kitti.read_attitude_csv(path)) == {"000001"}


@pytest.mark.parametrize("field", ["score", "location", "bbox"])
def test_a_label_with_a_nan_field_is_refused_when_written(tmp_path, field):
    # QA (session 25): a plug-in detector's NaN score was written as "nan", a file this module's reader refuses
    obj = kitti.KittiObject("Car", 0.0, 0, 0.1, (1, 2, 30, 40), (1.5, 1.6, 3.9), (1.0, 1.5, 20.0), 0.2, 0.9)
    bad = {"score": math.nan, "location": (1.0, math.inf, 20.0), "bbox": (1, 2, math.nan, 40)}[field]
    with pytest.raises(LabelFormatError, match="NaN or infinite"):
        kitti.write_labels(tmp_path / "x.txt", [obj.with_(**{field: bad})])


@pytest.mark.parametrize(
    "change, says",
    [
        ({"type": "Person sitting"}, "one word"),
        ({"type": ""}, "one word"),
        ({"type": " Car"}, "one word"),
        ({"location": (1.0, 1.5, 2e12)}, "beyond"),
        ({"occluded": 1.7}, "occluded must be an integer"),
        ({"occluded": math.nan}, "NaN or infinite"),
        ({"occluded": 2e12}, "beyond"),
        ({"bbox": (10, 0, 5, 10)}, "left edge right of its right"),
    ],
)
def test_a_label_no_reader_takes_back_is_refused_when_written(tmp_path, change, says):
    # QA (session 30): each was written, then refused by read_labels ("non-numeric field", 14 fields) or read as 1
    obj = kitti.KittiObject("Car", 0.0, 0, 0.1, (1, 2, 30, 40), (1.5, 1.6, 3.9), (1.0, 1.5, 20.0), 0.2, 0.9)
    kitti.write_labels(tmp_path / "ok.txt", [obj.with_(type="Person_sitting")])
    assert kitti.read_labels(tmp_path / "ok.txt")[0].type == "Person_sitting"
    with pytest.raises(LabelFormatError, match=says):
        kitti.write_labels(tmp_path / "x.txt", [obj.with_(**change)])
    assert not (tmp_path / "x.txt").exists()


def test_as_written_is_what_the_label_line_reads_back_and_needs_no_reader():
    from geomono.kitti import KittiObject, parse_label_line

    obj = KittiObject(
        "Car", 0.123, 1, -1.2345, (100.126, 50.0, 200.004, 90.5), (1.234, 1.6, 3.9), (0.01234, 1.6049, 12.3456), 0.6789,
        0.91234,
    )  # fmt: skip
    assert obj.as_written() == parse_label_line(obj.to_line())
    assert obj.with_(score=None).as_written() == parse_label_line(obj.with_(score=None).to_line())
    # run draws its boxes so: a plug-in detector's type with a space (which no reader takes) still draws (s27)
    assert obj.with_(type="Traffic sign").as_written().bbox == (100.13, 50.0, 200.0, 90.5)


@pytest.mark.parametrize("d, says", [("-0.2 0.1 0", "got 3"), ("-0.2 0.1 0 0 0 0", "got 6")])
def test_a_distortion_opencv_cannot_take_is_a_calib_error(tmp_path, d, says):
    # QA (session 27): 3 coefficients were a cv2 traceback once a frame's own calib undistorted it
    path = tmp_path / "c.txt"
    path.write_text(f"P2: 700 0 600 0 0 700 180 0 0 0 1 0\nD: {d}\n")
    with pytest.raises(CalibFormatError, match=f"c.txt:2: D: expected 4, 5, 8, 12 or 14 distortion .*{says}"):
        kitti.distortion_from_calib(path)
    path.write_text("P2: 700 0 600 0 0 700 180 0 0 0 1 0\nD: 0 0 0 0 0\n")
    assert kitti.distortion_from_calib(path) is None
    path.write_text("P2: 700 0 600 0 0 700 180 0 0 0 1 0\nD: -0.2 0.1 0 0\n")
    assert kitti.distortion_from_calib(path).tolist() == [-0.2, 0.1, 0.0, 0.0]


def test_write_labels_writes_a_link_through_not_over(tmp_path):
    obj = kitti.KittiObject("Car", bbox=(1, 2, 30, 40), dimensions=(1.5, 1.6, 3.9), location=(1, 1.6, 20), score=0.9)
    path = tmp_path / "000000.txt"
    kitti.write_labels(path, [obj])
    # a link (as /dev/stdout is) is written through, not replaced by a file (a failure part-way is tested through
    # geomono detect, test_cli_detect.py)
    link = tmp_path / "link.txt"
    link.symlink_to(path)
    kitti.write_labels(link, [obj, obj])
    assert link.is_symlink() and len(kitti.read_labels(path)) == 2


def test_a_calib_file_is_replaced_whole_or_not_at_all(tmp_path):
    # QA (session 29): geomono intrinsics cut under a size limit left a calib without its D: and image_size lines,
    # which every command then read as a pinhole camera
    import resource
    import signal
    import subprocess
    import sys

    path = tmp_path / "cam.txt"
    P = np.hstack([np.diag([700.0, 700.0, 1.0]), np.zeros((3, 1))])
    kitti.write_calib(path, {"P2": P, "D": np.array([-0.2, 0.05, 0.0, 0.0, 0.0]), "image_size": np.array([640, 360])})
    before = path.read_bytes()
    code = (
        "from geomono import kitti; import numpy as np; "
        f"kitti.write_calib({str(path)!r}, {{f'P{{i}}': np.eye(3, 4) for i in range(9)}})"
    )

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (256, 256))

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, preexec_fn=small_files)
    finally:
        signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    assert res.returncode != 0 and "File too large" in res.stderr, res.stderr
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["cam.txt"]


def test_a_file_replaced_whole_keeps_its_permissions(tmp_path):
    # QA (session 30): the renamed temporary file took the umask's mode: a read-only-for-others or executable file
    # changed its permissions when a command wrote it again
    import os

    from geomono.errors import write_file_atomic

    path = tmp_path / "labels.txt"
    path.write_text("old\n")
    os.chmod(path, 0o640)
    write_file_atomic(path, "new\n")
    assert path.read_text() == "new\n" and (os.stat(path).st_mode & 0o777) == 0o640


def test_an_image_0_frame_takes_camera_0s_offset_from_a_sequence_calib(tmp_path):
    # a review (session 35): a KITTI odometry sequence's image_0/ frames took calib.txt's P2 offset (6 cm) in detect
    # and run, though camera 0's P0 has none
    import argparse

    from geomono.cli.common import calib_camera_offset
    from geomono.cli.run import CameraSpec
    from geomono.kitti import calib_camera_offset_m, camera_of_image

    calib = tmp_path / "calib.txt"
    k = "707.0912 0 601.8873 {} 0 707.0912 183.1104 0 0 0 1 0"
    calib.write_text(
        f"P0: {k.format(0)}\nP1: {k.format(-379.8145)}\nP2: {k.format(46.88783)}\nP3: {k.format(-333.459)}\n"
    )
    p2 = np.array([46.88783 / 707.0912, 0.0, 0.0])
    assert camera_of_image(tmp_path / "image_0" / "000001.png") == 0
    assert camera_of_image(tmp_path / "image_2" / "000001.png") == 2
    assert camera_of_image(tmp_path / "frames" / "000001.png") is None
    np.testing.assert_allclose(calib_camera_offset_m(calib, 0), 0.0, atol=1e-12)
    np.testing.assert_allclose(calib_camera_offset_m(calib, 2), p2)
    np.testing.assert_allclose(calib_camera_offset_m(calib), p2)  # no camera: P2, as before
    np.testing.assert_allclose(calib_camera_offset_m(calib, 5), p2)  # a camera the calib lacks: P2 too
    ns = argparse.Namespace(calib=None, intrinsics=None, fov_deg=None)
    np.testing.assert_allclose(calib_camera_offset(ns, calib, 0), 0.0, atol=1e-12)

    def own(camera):  # run's lazy source calib, as geomono.runner hands it to the provider
        def found():
            return calib

        found.unread, found.camera = list, camera
        return found

    np.testing.assert_allclose(CameraSpec()(1226, 370, own(0)).t_cam_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(CameraSpec()(1226, 370, own(2)).t_cam_m, p2)
    # QA (session 36): a P0 of zeros beside a good P2 (whose intrinsics were all that was checked) ended detect
    # on an image_0 frame with numpy's LinAlgError traceback
    calib.write_text(f"P0: {' '.join(['0'] * 12)}\nP2: {k.format(46.88783)}\n")
    np.testing.assert_allclose(calib_camera_offset_m(calib, 2), p2)
    with pytest.raises(CalibFormatError, match=r"calib.txt:1: intrinsics: "):
        calib_camera_offset_m(calib, 0)


def test_write_calib_refuses_what_read_calib_would_not_read_back(tmp_path):
    # QA (session 36): P2 of NaNs was written as "P2: nan nan ...", and a key with a space as one read_calib refuses
    from geomono.kitti import read_calib, write_calib

    path = tmp_path / "c.txt"
    for matrices, needle in [
        ({"P2": np.full(12, np.nan)}, "NaN or infinity in 'P2'"),
        ({"P2": np.eye(3, 4), "R0_rect": np.array([np.inf])}, "NaN or infinity in 'R0_rect'"),
        ({"P 2": np.eye(3, 4)}, "'P 2' is not a key"),
        ({"calib_time": np.zeros(1)}, "'calib_time' is not a key"),
    ]:
        with pytest.raises(ValueError, match=needle):
            write_calib(path, matrices)
        assert not path.exists()
    write_calib(path, {"P2": np.eye(3, 4), "P_rect_02": np.eye(3, 4)})
    assert sorted(read_calib(path)) == ["P2", "P_rect_02"]


def test_a_distortion_no_lens_has_is_a_calib_error(tmp_path):
    # QA (session 37): D: 1e300 was taken, and every frame then failed as "no valid estimate"
    path = tmp_path / "c.txt"
    path.write_text("P2: 700 0 600 0 0 700 180 0 0 0 1 0\nD: 1e300 0 0 0 0\n")
    with pytest.raises(CalibFormatError, match=r"c.txt:2: D: a coefficient of 1e\+300 is no lens' distortion"):
        kitti.distortion_from_calib(path)
    # the rational model's terms of a real wide lens (k4..k6 in the tens) are taken
    path.write_text("P2: 700 0 600 0 0 700 180 0 0 0 1 0\nD: 12.5 -3.1 0.001 -0.002 40.2 12.9 -1.7 45.0\n")
    assert kitti.distortion_from_calib(path)[4] == 40.2
