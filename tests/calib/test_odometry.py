import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.odometry import (
    check_covers,
    quat_xyzw_from_R,
    read_odometry_calib,
    read_poses,
    read_times,
    read_tum_trajectory,
    write_kitti_trajectory,
    write_tum_trajectory,
)
from geomono.errors import PosesError

IDENTITY_LINE = "1 0 0 0 0 1 0 0 0 0 1 0"


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 50, (n, 3))
    return T


def _write(tmp_path, name, lines):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


# ------------------------------------------------------------------------------------------ real data
@pytest.mark.parametrize("seq", [f"{k:02d}" for k in range(11)])
def test_reads_every_real_poses_file(odometry_root, seq):
    path = odometry_root / "poses" / f"{seq}.txt"
    n_lines = sum(1 for line in path.read_text().splitlines() if line.strip())
    poses = read_poses(path)
    assert len(poses) == n_lines
    # T_0_0 is the identity in every KITTI sequence.
    np.testing.assert_allclose(poses.T_0_i[0], np.eye(4), atol=1e-6)
    R = poses.R_0_i
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    raw = np.loadtxt(path).reshape(-1, 3, 4)
    np.testing.assert_allclose(poses.T_0_i[:, :3, :], raw, atol=1e-6)
    d = poses.distance_m()
    assert d[0] == 0 and np.all(np.diff(d) >= 0) and d[-1] > 100


def test_real_times_match_poses(odometry_root):
    for seq in ("00", "06"):
        times = read_times(odometry_root / "sequences" / seq / "times.txt")
        assert len(times) == len(read_poses(odometry_root / "poses" / f"{seq}.txt"))
        assert times[0] == 0.0 and 0.09 < np.median(np.diff(times)) < 0.11  # KITTI records at 10 Hz


# ------------------------------------------------------------------------------------------ bad poses
@pytest.mark.parametrize(
    "bad_line, needle",
    [
        ("1 0 0 0 0 1 0 0 0 0 1", "expected 12 numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 0 7", "expected 12 numbers"),
        ("1 0 0 0 0 1 0 nan 0 0 1 0", "NaN"),
        ("1 0 0 0 0 1 0 inf 0 0 1 0", "NaN"),
        ("1 0 0 0 0 1 0 0 0 0 1 abc", "not a number"),
        ("1 0.2 0 0 0 1 0 0 0 0 1 0", "not orthonormal"),
        ("2 0 0 0 0 2 0 0 0 0 2 0", "not orthonormal"),
        ("-1 0 0 0 0 1 0 0 0 0 1 0", "not orthonormal"),  # a reflection, det -1
        ("1e300 0 0 0 0 1e300 0 0 0 0 1e300 0", "not orthonormal"),  # (session 37: overflow warnings first)
        ("1 0 0 1e308 0 1 0 0 0 0 1 0", "a translation of 1e+308 m is not a vehicle's pose"),  # NaN stats (s27)
        ("", "blank line"),
    ],
)
def test_bad_poses_name_the_line(tmp_path, bad_line, needle):
    import warnings

    p = _write(tmp_path, "07.txt", [IDENTITY_LINE, IDENTITY_LINE, bad_line, IDENTITY_LINE])
    with pytest.raises(PosesError) as exc, warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way
        read_poses(p)
    msg = str(exc.value)
    assert f"{p}:3:" in msg and needle in msg


def test_missing_and_empty_poses(tmp_path):
    with pytest.raises(PosesError, match="not found"):
        read_poses(tmp_path / "nope.txt")
    with pytest.raises(PosesError, match="empty"):
        read_poses(_write(tmp_path, "e.txt", [""]))
    with pytest.raises(PosesError, match="is a folder, expected a poses file"):
        read_poses(tmp_path)
    # the same message from every reader of geomono.errors.read_text (its folder case said "[Errno 21] Is a directory")
    from geomono.errors import CalibFormatError, LabelFormatError
    from geomono.kitti import read_calib, read_labels

    with pytest.raises(CalibFormatError, match="is a folder, expected a calib file"):
        read_calib(tmp_path)
    with pytest.raises(LabelFormatError, match="is a folder, expected a label file"):
        read_labels(tmp_path)


def test_rounded_poses_are_accepted_and_projected(tmp_path):
    R = Rotation.from_euler("xyz", [3, -20, 5], degrees=True).as_matrix()
    line = " ".join(f"{v:.4f}" for v in np.hstack([R, [[1.0], [2.0], [3.0]]]).ravel())
    poses = read_poses(_write(tmp_path, "r.txt", [IDENTITY_LINE, line]))
    R1 = poses.R_0_i[1]
    np.testing.assert_allclose(R1.T @ R1, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R1, R, atol=1e-4)


def test_fewer_lines_than_images(tmp_path):
    poses = read_poses(_write(tmp_path, "06.txt", [IDENTITY_LINE] * 10))
    check_covers(poses, [0, 9])
    with pytest.raises(PosesError) as exc:
        check_covers(poses, [3, 12], "the images")
    msg = str(exc.value)
    assert "has 10 lines" in msg and "000012" in msg and "line 13" in msg


# ------------------------------------------------------------------------------------------ times
@pytest.mark.parametrize(
    "lines, needle, lineno",
    [
        (["0.0", "0.1", "nan"], "NaN", 3),
        (["0.0", "0.2", "0.1"], "earlier", 3),
        (["0.0", "0.1 0.2"], "one time", 2),
        (["x"], "not a number", 1),
    ],
)
def test_bad_times(tmp_path, lines, needle, lineno):
    p = _write(tmp_path, "times.txt", lines)
    with pytest.raises(PosesError) as exc:
        read_times(p)
    assert f"{p}:{lineno}:" in str(exc.value) and needle in str(exc.value)


# ------------------------------------------------------------------------------------------ calib.txt
def test_odometry_calib(tmp_path):
    P0 = [707.0912, 0, 601.8873, 0, 0, 707.0912, 183.1104, 0, 0, 0, 1, 0]
    P1 = [707.0912, 0, 601.8873, -379.8145, 0, 707.0912, 183.1104, 0, 0, 0, 1, 0]
    Tr = [0, -1, 0, 0.1, 0, 0, -1, -0.05, 1, 0, 0, -0.3]
    p = _write(
        tmp_path,
        "calib.txt",
        [f"P0: {' '.join(map(str, P0))}", f"P1: {' '.join(map(str, P1))}", f"Tr: {' '.join(map(str, Tr))}"],
    )
    calib = read_odometry_calib(p)
    assert set(calib.P) == {"P0", "P1"}
    np.testing.assert_allclose(calib.T_cam0_velo[:3, :4].ravel(), Tr)
    intr = calib.intrinsics(1226, 370)  # no P2 here: P0
    assert (intr.fx, intr.cx, intr.cy) == (707.0912, 601.8873, 183.1104)
    with pytest.raises(PosesError, match="11 values"):
        read_odometry_calib(_write(tmp_path, "bad.txt", ["P0: " + " ".join(map(str, P0[:11]))]))
    with pytest.raises(PosesError, match="P2 or P0"):
        read_odometry_calib(_write(tmp_path, "none.txt", ["Tr: " + " ".join(map(str, Tr))]))
    # a review (session 36): a KITTI raw calib's P_rect_02 alone, which --calib reads, read as no matrix at all
    raw = read_odometry_calib(_write(tmp_path, "raw.txt", [f"P_rect_02: {' '.join(map(str, P1))}"]))
    assert set(raw.P) == {"P_rect_02"} and raw.intrinsics(1226, 370).fx == 707.0912


# ------------------------------------------------------------------------------------------ writers
def test_kitti_writer_round_trip(tmp_path):
    T = _random_poses(20)
    write_kitti_trajectory(tmp_path / "k.txt", T)
    back = read_poses(tmp_path / "k.txt")
    np.testing.assert_allclose(back.T_0_i, T, atol=1e-8)
    assert all(len(line.split()) == 12 for line in (tmp_path / "k.txt").read_text().splitlines())


def test_tum_writer_round_trip_and_quaternions(tmp_path):
    T = _random_poses(50, seed=3)
    times = np.arange(50) * 0.1036 + 12.5
    write_tum_trajectory(tmp_path / "t.txt", times, T)
    t_back, T_back = read_tum_trajectory(tmp_path / "t.txt")
    np.testing.assert_allclose(t_back, times, atol=1e-9)
    np.testing.assert_allclose(T_back, T, atol=1e-8)
    for R in T[:, :3, :3]:
        q = quat_xyzw_from_R(R)
        q_ref = Rotation.from_matrix(R).as_quat()  # scipy: scalar-last (x, y, z, w), as TUM
        q_ref = -q_ref if q_ref[3] < 0 else q_ref
        np.testing.assert_allclose(q, q_ref, atol=1e-12)
    # 90 degrees about z: (0, 0, sin 45, cos 45).
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(quat_xyzw_from_R(Rz), [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    # 180 degrees about x exercises the branch with a vanishing trace.
    np.testing.assert_allclose(quat_xyzw_from_R(np.diag([1.0, -1, -1])), [1, 0, 0, 0], atol=1e-15)


def test_a_byte_order_mark_is_read_as_the_other_files_read_it(tmp_path):
    # QA (session 25): poses and times with a UTF-8 BOM were refused; estimates and calibs took them
    (tmp_path / "p.txt").write_text("\ufeff" + "1 0 0 0 0 1 0 0 0 0 1 0\n" * 2, encoding="utf-8")
    (tmp_path / "t.txt").write_text("\ufeff0.0\n0.1\n", encoding="utf-8")
    assert len(read_poses(tmp_path / "p.txt")) == 2
    np.testing.assert_array_equal(read_times(tmp_path / "t.txt"), [0.0, 0.1])


@pytest.mark.parametrize(("line", "says"), [("P1: 1 2 3", "P1 has 3 values"), ("Tr: 1 0 0 0 1 0", "Tr has 6 values")])
def test_an_odometry_calib_matrix_of_the_wrong_size_names_its_line(tmp_path, line, says):
    # issue 2: a malformed line names the file and the line (these named the file only; the review of session 31)
    path = tmp_path / "calib.txt"
    path.write_text("P0: 718.9 0 607.2 0 0 718.9 185.2 0 0 0 1 0\n" + line + "\n")
    with pytest.raises(PosesError, match=rf"calib\.txt:2: {says}, expected 12"):
        read_odometry_calib(path)


def test_trajectory_writers_refuse_what_the_readers_refuse(tmp_path):
    # QA (session 36): a NaN in a pose or a time was written as "nan", which read_poses / read_tum_trajectory
    # refuse; an empty pose array wrote a file read_poses calls empty
    from calib.odometry import write_kitti_trajectory, write_tum_trajectory

    T = np.tile(np.eye(4), (2, 1, 1))
    bad = T.copy()
    bad[1, 2, 3] = np.nan
    for write in (write_kitti_trajectory, lambda p, x: write_tum_trajectory(p, [0.0, 1.0], x)):
        for poses in (bad, np.zeros((0, 4, 4))):
            with pytest.raises(ValueError, match="at least one pose, all finite"):
                write(tmp_path / "t.txt", poses)
    with pytest.raises(ValueError, match="the times must be finite"):
        write_tum_trajectory(tmp_path / "t.txt", [np.nan, 1.0], T)
    with pytest.raises(ValueError, match="pose 0: rotation is not orthonormal"):  # (a review: it was written)
        write_kitti_trajectory(tmp_path / "t.txt", np.zeros((2, 4, 4)))
    assert not (tmp_path / "t.txt").exists()
    write_kitti_trajectory(tmp_path / "t.txt", T)
    assert len(read_poses(tmp_path / "t.txt")) == 2
