import json
from pathlib import Path

import numpy as np
import pytest

from calib.odometry import read_poses, read_tum_trajectory, write_kitti_trajectory
from calib.simulate import DriveConfig, simulate_drive
from geomono.mount import read_mount

SEQ06_INTRINSICS = "707.0912,707.0912,601.8873,183.1104"  # sequences/06/intrinsics_derived.txt


@pytest.fixture
def drive_files(tmp_path):
    drive = simulate_drive(DriveConfig(n_frames=300), seed=11)
    write_kitti_trajectory(tmp_path / "poses.txt", drive.poses.T_0_i)
    (tmp_path / "times.txt").write_text("\n".join(f"{t:.6e}" for t in drive.times_s) + "\n")
    (tmp_path / "est.jsonl").write_text("\n".join(json.dumps(r) for r in drive.records) + "\n")
    return tmp_path, drive


def _one_line_error(res):
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    return lines[0]


def test_calibrate_synthetic_estimates(cli, drive_files):
    d, drive = drive_files
    res = cli(
        "calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--times", d / "times.txt",
        "--json", d / "r.json", "--mount-out", d / "mount.json", "--plot", d / "p.png", "--trajectory-out", d / "traj",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "after fit" in res.stdout and "pitch rmse" in res.stdout
    r = json.loads((d / "r.json").read_text())
    for key in ("pitch_rmse_deg", "roll_rmse_deg", "before", "after", "mount", "angular_error_deg_per_m", "frames"):
        assert key in r
    assert r["after"]["pitch_rmse_deg"] == r["pitch_rmse_deg"]
    assert r["before"]["pitch_rmse_deg"] > r["after"]["pitch_median_abs_deg"]
    assert abs(r["mount"]["pitch_deg"] - drive.config.mount_pitch_deg) < 0.05
    assert abs(r["mount"]["roll_deg"] - drive.config.mount_roll_deg) < 0.05
    assert r["frames_used"] == int(drive.estimates.valid.sum())
    # associated by pose index (the default): that index says when, and no field goes without a unit (CONTRACTS.md)
    assert r["association"] == "index"
    assert all(f["t_s"] is None and "x" not in f for f in r["frames"])
    m = read_mount(d / "mount.json")
    assert np.degrees(m.pitch_rad) == pytest.approx(r["mount"]["pitch_deg"])
    assert np.degrees(m.yaw_rad) == pytest.approx(drive.config.mount_yaw_deg, abs=0.02)
    assert (d / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ref = read_poses(d / "traj" / "reference.kitti.txt")
    est = read_poses(d / "traj" / "estimate.kitti.txt")
    assert len(ref) == len(est) == r["frames_used"]
    np.testing.assert_allclose(ref.positions_m, est.positions_m)
    t, T = read_tum_trajectory(d / "traj" / "estimate.tum.txt")
    np.testing.assert_allclose(T, est.T_0_i, atol=1e-7)
    assert np.all(np.diff(t) > 0)


def test_calibrate_by_time_with_an_offset_search(cli, drive_files):
    d, _ = drive_files
    res = cli(
        "calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--times", d / "times.txt",
        "--associate", "time", "--fit-time-offset", "0.2", "--json", d / "r.json",
    )  # fmt: skip
    assert res.returncode == 0 and "edge of the search" not in res.stderr, res.stderr
    r = json.loads((d / "r.json").read_text())
    assert r["association"] == "time" and abs(r["time_offset_fit"]["offset_s"]) < 0.05
    # searched around 0.5 s within 0.1: the best is the search's edge, 0.4 s, and the true 0 lies beyond it
    res = cli(
        "calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--times", d / "times.txt",
        "--associate", "time", "--time-offset-s", "0.5", "--fit-time-offset", "0.1",
    )  # fmt: skip
    assert res.returncode == 0 and "the offset found, +0.400 s, is the edge of the search" in res.stderr, res.stderr
    # each used frame's instant on the poses' clock, seconds, in the poses' time range and in order
    times = np.loadtxt(d / "times.txt")
    t = [f["t_s"] for f in r["frames"]]
    assert all(times[0] <= x <= times[-1] for x in t) and t == sorted(t)
    # the times.txt beside the poses (geomono synth --sequence's layout) is found without --times (QA, session 23)
    res = cli("calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--associate", "time",
              "--json", d / "found.json")  # fmt: skip
    assert res.returncode == 0 and f"times: {d / 'times.txt'}" in res.stdout, res.stderr
    err = _one_line_error(cli("calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl",
                              "--no-times", "--times", d / "times.txt"))  # fmt: skip
    assert "--no-times and --times FILE say opposite things" in err


def test_bad_poses_line_is_one_clear_error(cli, drive_files):
    d, _ = drive_files
    lines = (d / "poses.txt").read_text().splitlines()
    lines[41] = " ".join(lines[41].split()[:11])
    (d / "poses.txt").write_text("\n".join(lines) + "\n")
    err = _one_line_error(cli("calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl"))
    assert "poses.txt:42:" in err and "expected 12 numbers" in err


def test_fewer_pose_lines_than_frames(cli, drive_files):
    d, _ = drive_files
    lines = (d / "poses.txt").read_text().splitlines()[:100]
    (d / "short.txt").write_text("\n".join(lines) + "\n")
    err = _one_line_error(cli("calibrate", "--poses", d / "short.txt", "--estimates", d / "est.jsonl", "--no-times"))
    assert "has 100 lines" in err and "line" in err


def test_the_plot_is_written_in_its_suffixs_format(cli, drive_files, tmp_path):
    # QA (session 30): written whole since this session, the plot came out as PNG bytes under any suffix
    d, _ = drive_files
    for name, magic in (("fit.pdf", b"%PDF"), ("fit.svg", b"<?xml"), ("fit.png", b"\x89PNG")):
        res = cli("calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--no-times",
                  "--plot", tmp_path / name)  # fmt: skip
        assert res.returncode == 0, res.stderr
        assert (tmp_path / name).read_bytes().startswith(magic), name


def test_time_association_without_times(cli, drive_files):
    d, _ = drive_files
    err = _one_line_error(
        cli(
            "calibrate", "--poses", d / "poses.txt", "--estimates", d / "est.jsonl", "--associate", "time", "--no-times"
        )
    )
    assert "times" in err


def test_fewer_than_three_frames_and_bad_output_paths_are_one_line_errors(cli, drive_files):
    d, _ = drive_files
    lines = (d / "est.jsonl").read_text().splitlines()
    (d / "two.jsonl").write_text("\n".join(lines[:2]) + "\n")  # one frame once read RMSE 0 and "target met"
    args = ("calibrate", "--poses", d / "poses.txt", "--no-times")
    err = _one_line_error(cli(*args, "--estimates", d / "two.jsonl", "--mount-out", d / "m.json"))
    assert "needs at least 3 frames with a valid estimate and a pose, got 2" in err and not (d / "m.json").exists()
    # --plot's format and the output files are checked before the fit (a bad suffix failed after it)
    assert "--plot" in _one_line_error(cli(*args, "--estimates", d / "est.jsonl", "--plot", d / "fit.jpgx"))
    err = _one_line_error(cli(*args, "--estimates", d / "est.jsonl", "--json", d))
    assert "--json names a file to write, and this is a folder" in err


def test_flags_that_would_do_nothing_are_refused_and_a_dropped_weighting_is_said(cli, drive_files):
    d, _ = drive_files
    args = ("calibrate", "--poses", d / "poses.txt", "--no-times", "--estimates", d / "est.jsonl")
    # QA (session 23): each of these was accepted and did nothing
    for extra, says in (
        (("--seed", "3"), "--seed is an option of the estimator"),
        (("--fov-deg", "60"), "--fov-deg is an option of the estimator"),
        (("--fit", "median", "--weight-by-std"), "--weight-by-std does not apply to --fit median"),
    ):
        assert says in _one_line_error(cli(*args, *extra))
    err = _one_line_error(cli("calibrate", "--poses", d / "poses.txt", "--images", d, "--raw"))
    assert "--raw picks geomono run's single-frame angles" in err
    # a frame without a std: the fit is unweighted, and says so (it did so silently)
    recs = [json.loads(x) for x in (d / "est.jsonl").read_text().splitlines()]
    recs[0]["pitch_std_deg"] = None
    (d / "nostd.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    res = cli("calibrate", "--poses", d / "poses.txt", "--no-times", "--estimates", d / "nostd.jsonl",
              "--weight-by-std", "--json", d / "w.json")  # fmt: skip
    assert res.returncode == 0 and "--weight-by-std: not every frame used has a pitch and roll std" in res.stderr
    assert json.loads((d / "w.json").read_text())["mount"]["weighted_by_std"] is False
    res = cli(*args, "--weight-by-std", "--json", d / "w.json")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr
    assert json.loads((d / "w.json").read_text())["mount"]["weighted_by_std"] is True


def test_missing_inputs(cli, tmp_path):
    err = _one_line_error(cli("calibrate", "--poses", tmp_path / "no.txt", "--estimates", tmp_path / "no.jsonl"))
    assert "not found" in err


def test_real_sequence_06_frames_from_images(cli, odometry_root, tmp_path):
    seq = odometry_root / "sequences" / "06"
    res = cli(
        "calibrate", "--poses", odometry_root / "poses" / "06.txt", "--images", seq,
        "--intrinsics", SEQ06_INTRINSICS, "--json", tmp_path / "r.json", "--estimates-out", tmp_path / "e.jsonl",
        "--mount-out", tmp_path / "m.json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    r = json.loads((tmp_path / "r.json").read_text())
    # 4 colour frames (image_2) and 2 grey ones (image_0), matched to poses/06.txt by their stems.
    assert sorted(f["frame"] for f in r["frames"]) == ["000012", "000013", "000014", "000017", "000435", "000436"]
    assert r["times"].endswith("times.txt")
    for key in ("pitch_rmse_deg", "roll_rmse_deg"):
        # measured 0.10 / 0.19 deg (BENCHMARKS.md, calibrate section); 5 deg, the bound before, held for nonsense too
        assert r[key] is not None and 0 <= r[key] < 0.5
    assert r["pitch_rmse_deg"] <= r["before"]["pitch_rmse_deg"]
    assert len((tmp_path / "e.jsonl").read_text().splitlines()) == 6
    read_mount(tmp_path / "m.json")
    # The same records through --estimates, on a sequence without times, give the same fit.
    res2 = cli(
        "calibrate", "--poses", odometry_root / "poses" / "06.txt", "--estimates", tmp_path / "e.jsonl",
        "--no-times", "--json", tmp_path / "r2.json",
    )  # fmt: skip
    assert res2.returncode == 0, res2.stderr
    r2 = json.loads((tmp_path / "r2.json").read_text())
    assert r2["times"] is None
    assert r2["mount"]["pitch_deg"] == pytest.approx(r["mount"]["pitch_deg"], abs=1e-9)
    assert r2["pitch_rmse_deg"] == pytest.approx(r["pitch_rmse_deg"], abs=1e-9)


def test_real_images_past_the_end_of_the_poses(cli, odometry_root, tmp_path):
    lines = (odometry_root / "poses" / "06.txt").read_text().splitlines()[:400]
    (tmp_path / "06.txt").write_text("\n".join(lines) + "\n")
    err = _one_line_error(
        cli(
            "calibrate",
            "--poses",
            tmp_path / "06.txt",
            "--images",
            odometry_root / "sequences" / "06",
            "--intrinsics",
            SEQ06_INTRINSICS,
        )  # fmt: skip
    )
    assert "has 400 lines" in err and "000436" in err and "line 437" in err


def test_attitude_records_feed_calibrate(cli, odometry_root, tmp_path):
    seq = odometry_root / "sequences" / "06"
    res = cli(
        "attitude", seq / "image_2", seq / "image_0", "--intrinsics", SEQ06_INTRINSICS, "--out", tmp_path / "a.jsonl"
    )
    assert res.returncode == 0, res.stderr
    res = cli(
        "calibrate", "--poses", odometry_root / "poses" / "06.txt", "--estimates", tmp_path / "a.jsonl",
        "--json", tmp_path / "r.json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["frames_used"] == 6 and r["times"].endswith("06/times.txt")


def test_images_of_a_kitti_object_root_use_its_per_frame_calibs(cli, tmp_path):
    # QA (session 25): a root with image_2/ and calib/ (what synth --sequence writes) was taken for a sequence
    # folder, its calibs ignored and a 70-degree camera assumed: the mount came out 0.9 deg off in pitch.
    root = tmp_path / "drive"
    assert cli("synth", "--out", root, "--frames", "6", "--seed", "1", "--sequence").returncode == 0
    runs = {}
    for name, extra in (("own", []), ("given", ["--calib", root / "calib" / "000000.txt"])):
        res = cli(
            "calibrate", "--poses", root / "poses.txt", "--images", root, "--json", tmp_path / f"{name}.json",
            "--estimates-out", tmp_path / f"{name}.jsonl", *extra,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        assert "assuming" not in res.stderr
        # a --calib that is the frames' own camera is not said (a synth root's calib files are one file's copies)
        assert "are not read" not in res.stderr, res.stderr
        runs[name] = json.loads((tmp_path / f"{name}.json").read_text())
    assert runs["own"]["intrinsics"] == "each frame's calib/ file" and runs["own"]["intrinsics_assumed"] is False
    assert runs["own"]["mount"] == runs["given"]["mount"]
    records = [json.loads(line) for line in (tmp_path / "own.jsonl").read_text().splitlines()]
    assert len(records) == 6 and not any(r["intrinsics_assumed"] for r in records)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--json", "{d}/est.jsonl"], "would write over the --estimates file"),
        (["--mount-out", "{d}/poses.txt"], "would write over the --poses file"),
        (["--json", "{d}/times.txt"], "would write over the --times file"),
        (["--json", "{d}/out.json", "--mount-out", "{d}/./out.json"], "name the same file"),
        # QA (session 29): --trajectory-out's four files were checked against nothing
        (["--trajectory-out", "{d}", "--json", "{d}/estimate.tum.txt"], "name the same file"),
        # QA (session 37): a folder named like one of them failed after --json and the other three were written
        (["--trajectory-out", "{d}/T", "--json", "{d}/r.json"], "estimate.tum.txt: --trajectory-out names a file"),
    ],
)
def test_an_output_over_an_input_or_another_output_is_refused(drive_files, capsys, flags, message):
    # QA (session 25): --mount-out onto the poses and --json onto the estimates replaced them, exit 0
    from geomono.cli import main

    d, _ = drive_files
    (d / "T" / "estimate.tum.txt").mkdir(parents=True)
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    args = ["calibrate", "--poses", f"{d}/poses.txt", "--estimates", f"{d}/est.jsonl", "--times", f"{d}/times.txt"]
    assert main(args + [f.format(d=d) for f in flags]) == 1
    assert message in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in (d / "T").iterdir()) == ["estimate.tum.txt"]


def test_files_are_written_before_the_table_meets_a_closed_pipe(drive_files, monkeypatch):
    # QA (session 25): `| head -1` closed stdout at the table, and --json / --mount-out were never written
    from geomono.cli import main

    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError

        def flush(self):
            raise BrokenPipeError

    d, _ = drive_files
    monkeypatch.setattr("sys.stdout", ClosedPipe())
    args = ["calibrate", "--poses", f"{d}/poses.txt", "--estimates", f"{d}/est.jsonl", "--times", f"{d}/times.txt"]
    assert main(args + ["--json", f"{d}/r.json", "--mount-out", f"{d}/m.json"]) == 0
    assert "pitch_rmse_deg" in json.loads((d / "r.json").read_text())
    read_mount(d / "m.json")


def test_a_wrong_times_file_and_a_nameless_image_are_refused_before_any_image_is_estimated(
    odometry_root, tmp_path, capsys
):
    # QA (session 25): both came after the estimator had run on every image (minutes on a sequence); with
    # --fit-time-offset the message called any times file "times.txt"
    from geomono.cli import main

    seq = odometry_root / "sequences" / "06"
    (tmp_path / "short_times.txt").write_text("0.0\n0.1\n")
    base = ["calibrate", "--poses", str(odometry_root / "poses" / "06.txt"), "--intrinsics", SEQ06_INTRINSICS]
    out = tmp_path / "e.jsonl"
    for extra in ([], ["--fit-time-offset", "0.2"]):
        args = base + ["--images", str(seq), "--times", str(tmp_path / "short_times.txt"), "--estimates-out", str(out)]
        assert main(args + extra) == 1
        assert "short_times.txt: has 2 lines" in capsys.readouterr().err
        assert not out.exists()
    images = tmp_path / "images"
    images.mkdir()
    for name in ("000012.png", "left.png"):
        (images / name).write_bytes((seq / "image_2" / "000012.png").read_bytes())
    assert main(base + ["--images", str(images), "--estimates-out", str(out)]) == 1
    assert "'left' names no pose index" in capsys.readouterr().err
    assert not out.exists()
    (images / "left.png").unlink()
    assert main(base + ["--images", str(images), "--no-times", "--associate", "time", "--estimates-out", str(out)]) == 1
    assert "needs the poses' times.txt" in capsys.readouterr().err
    assert not out.exists()
    if Path("/dev/full").exists():  # a full disk: named, one line (it said only "[Errno 28] ..."; session 35)
        assert main(base + ["--images", str(images), "--no-times", "--estimates-out", "/dev/full"]) == 1
        err = capsys.readouterr().err
        assert "/dev/full: cannot write (No space left on device); it holds the whole records of 0 of 1" in err, err


def test_images_beside_a_calib_txt_with_lens_distortion_are_undistorted(cli, odometry_root, dashcam_root, tmp_path):
    # QA (session 27): the calib.txt found beside --images gave K but its D: line was ignored, where the same file
    # as --calib undistorted: the mount's roll read -0.26 against -0.94 deg
    stills = dashcam_root / "udacity_advanced_lane_lines" / "test_images"
    seq = tmp_path / "seq"
    seq.mkdir()
    for i, name in enumerate(("test4.jpg", "test1.jpg", "test5.jpg")):
        (seq / f"{i:06d}.jpg").write_bytes((stills / name).read_bytes())
    (seq / "calib.txt").write_text("P2: 1156.5 0 671.3 0 0 1151.3 389.2 0 0 0 1 0\nD: -0.247 -0.03 0 0 0\n")
    base = ["calibrate", "--poses", odometry_root / "poses" / "06.txt", "--images", seq, "--no-times"]
    found = cli(*base, "--estimates-out", tmp_path / "found.jsonl")
    given = cli(*base, "--calib", seq / "calib.txt", "--estimates-out", tmp_path / "given.jsonl")
    assert found.returncode == 0 and given.returncode == 0, found.stderr + given.stderr
    angles = {}
    for name in ("found", "given"):
        recs = [json.loads(line) for line in (tmp_path / f"{name}.jsonl").read_text().splitlines()]
        angles[name] = [(r["pitch_deg"], r["roll_deg"]) for r in recs]
    assert len(angles["found"]) == 3 and angles["found"] == angles["given"]
    # and the D: line is used at all (audit, session 33: a loader dropping it in both paths passed): without it the
    # same K reads other angles
    (tmp_path / "no_d.txt").write_text("P2: 1156.5 0 671.3 0 0 1151.3 389.2 0 0 0 1 0\n")
    plain = cli(*base, "--calib", tmp_path / "no_d.txt", "--estimates-out", tmp_path / "plain.jsonl")
    assert plain.returncode == 0, plain.stderr
    recs = [json.loads(line) for line in (tmp_path / "plain.jsonl").read_text().splitlines()]
    moved = [abs(r["roll_deg"] - g[1]) + abs(r["pitch_deg"] - g[0]) for r, g in zip(recs, angles["given"])]
    assert max(moved) > 0.1, moved
    assert "are not read" not in given.stderr  # --calib is the sequence's own file
    # another camera given over the sequence's calib.txt is said, once (the mutation audit of session 31)
    other = cli(*base, "--fov-deg", "60", "--estimates-out", tmp_path / "other.jsonl")
    assert other.returncode == 0, other.stderr
    said = [line for line in other.stderr.splitlines() if "are not read" in line]
    assert said == [
        f"geomono: warning: --fov-deg 60 gives the camera of every frame: the frames' own calib files ({seq}) are "
        "not read"
    ]


def test_outputs_over_an_image_or_a_calib_of_images_are_refused(cli, odometry_root, tmp_path):
    # QA (session 27): --estimates-out named as an input image emptied it before it was read; --json, --plot and
    # --mount-out overwrote an image or the --calib file
    seq = tmp_path / "06"
    (seq / "image_2").mkdir(parents=True)
    for stem in ("000012", "000013", "000014"):
        name = f"image_2/{stem}.png"
        (seq / name).write_bytes((odometry_root / "sequences" / "06" / name).read_bytes())
    image = seq / "image_2" / "000013.png"
    calib = tmp_path / "cam.txt"
    calib.write_text("P2: 707.0912 0 601.8873 0 0 707.0912 183.1104 0 0 0 1 0\n")
    before = image.read_bytes(), calib.read_text()
    base = ["calibrate", "--poses", odometry_root / "poses" / "06.txt", "--images", seq, "--calib", calib, "--no-times"]
    for flag, target, what in (
        ("--estimates-out", image, "an --images file"),
        ("--json", image, "an --images file"),
        ("--plot", image, "an --images file"),
        ("--mount-out", calib, "the calib file"),
    ):
        res = cli(*base, flag, target)
        assert f"{target}: {flag} would write over {what}" in _one_line_error(res)
    assert (image.read_bytes(), calib.read_text()) == before
    assert cli(*base, "--json", seq / "r.json").returncode == 0  # beside them is fine


def test_json_infinity_in_a_record_is_an_error_not_an_absent_value(cli, drive_files):
    # QA (session 29): Python reads JSON's Infinity; a valid frame with pitch Infinity was silently dropped, a std
    # of Infinity accepted, and a t_s of Infinity taken as absent
    d, _ = drive_files
    lines = (d / "est.jsonl").read_text().splitlines()
    for key in ("pitch_deg", "pitch_std_deg", "t_s"):
        rec = json.loads(lines[3])
        rec[key] = float("inf")
        (d / "bad.jsonl").write_text("\n".join(lines[:3] + [json.dumps(rec)] + lines[4:]) + "\n")
        res = cli("calibrate", "--poses", d / "poses.txt", "--estimates", d / "bad.jsonl", "--times", d / "times.txt")
        assert f"bad.jsonl:4: '{key}' must be a finite number or null, got inf" in _one_line_error(res)


def test_time_association_refuses_the_positions_of_an_image_folder_run(cli, odometry_root, tmp_path):
    # QA (session 29): a run over copies of seq 06's frames 12, 13, 14 and 17 reads t_s 0.0-0.3 s (positions over
    # --fps), and --associate time matched them to poses 0-3, exit 0, residuals that looked fine
    import shutil

    seq = odometry_root / "sequences" / "06"
    folder = tmp_path / "stills"
    folder.mkdir()
    for n in (12, 13, 14, 17):
        shutil.copy(seq / "image_2" / f"{n:06d}.png", folder)
    res = cli("run", folder, "--out", tmp_path / "r", "--intrinsics", SEQ06_INTRINSICS, "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr
    args = ["calibrate", "--poses", odometry_root / "poses" / "06.txt", "--estimates", tmp_path / "r" / "frames.jsonl"]
    args += ["--times", seq / "times.txt"]
    assert "is a run over a folder of images" in _one_line_error(cli(*args, "--associate", "time"))
    assert cli(*args, "--associate", "index").returncode == 0


def test_trajectory_out_refuses_to_write_over_the_poses_it_reads(cli, drive_files):
    # QA (session 29): reference.kitti.txt, which --trajectory-out writes, is a poses file: given as --poses from
    # that folder, 300 poses were replaced by the fit's few, exit 0
    d, _ = drive_files
    (d / "T").mkdir()
    (d / "T" / "reference.kitti.txt").write_bytes((d / "poses.txt").read_bytes())
    args = ["calibrate", "--poses", d / "T" / "reference.kitti.txt", "--estimates", d / "est.jsonl"]
    res = cli(*args, "--times", d / "times.txt", "--trajectory-out", d / "T")
    assert "reference.kitti.txt: --trajectory-out would write over the --poses file" in _one_line_error(res)
    assert (d / "T" / "reference.kitti.txt").read_bytes() == (d / "poses.txt").read_bytes()


def test_an_unreadable_image_says_what_estimates_out_now_holds(cli, odometry_root, tmp_path):
    # QA (session 37): the run stopped with --estimates-out already rewritten (the records before the bad image in
    # it, an earlier file's gone) and said nothing of it
    import shutil

    seq = tmp_path / "seq"
    (seq / "image_2").mkdir(parents=True)
    for stem in ("000012", "000013", "000014"):
        shutil.copy(odometry_root / "sequences" / "06" / "image_2" / f"{stem}.png", seq / "image_2")
    (seq / "image_2" / "000017.png").write_bytes(b"\x89PNG not really")
    out = tmp_path / "e.jsonl"
    out.write_text('{"frame": "earlier"}\n')
    res = cli(
        "calibrate", "--poses", odometry_root / "poses" / "06.txt", "--images", seq,
        "--intrinsics", SEQ06_INTRINSICS, "--estimates-out", out,
    )  # fmt: skip
    assert res.returncode == 1 and "000017.png" in res.stderr and "Traceback" not in res.stderr
    assert f"(--estimates-out {out} now holds the 3 record(s) before this frame)" in res.stderr, res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("geomono calibrate: error:")  # after the progress bar
    assert [json.loads(line)["frame"] for line in out.read_text().splitlines()] == ["000012", "000013", "000014"]
