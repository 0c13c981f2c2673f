import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import av
import numpy as np
import pytest

from geomono.attitude import Attitude
from geomono.cli.run import CameraSpec
from geomono.errors import InputError
from geomono.run_folder import read_records
from geomono.runner import RunOptions, run_video
from tests.conftest import REPO_ROOT

CLIP = ("udacity_lanelines_p1", "test_videos", "solidWhiteRight.mp4")


def lines(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


def _wait_for_lines(proc: subprocess.Popen, path: Path, n: int, timeout_s: float = 120.0) -> int:
    """Wait until ``path`` holds ``n`` lines or ``proc`` ends; the lines it holds then."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if path.is_file() and path.read_text().count("\n") >= n:
            break
        time.sleep(0.02)
    return path.read_text().count("\n") if path.is_file() else 0


def _sigint_default() -> None:
    """In a child before exec: Ctrl-C's default action, which Python turns into KeyboardInterrupt.

    A test suite started in the background of a non-interactive shell (``nohup .ci/run &``) inherits SIGINT
    ignored, and Python then leaves it ignored: the run went on to its end and exited 0 (session 28's CI).
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def without_timing(records):
    return [{k: v for k, v in r.items() if k != "time_ms"} for r in records]


def fake_estimator(image, intr):
    """Deterministic stand-in for the classical estimator: angles from the image's brightness."""
    m = float(image[::8, ::8].mean())
    if int(m) % 4 == 0:
        return Attitude.invalid("too few segments")
    pitch = math.radians((m - 100.0) / 20.0)
    if int(m * 10) % 13 == 0:
        pitch += math.radians(6.0)  # an outlier now and then
    return Attitude(pitch_rad=pitch, roll_rad=math.radians(0.2), pitch_std_rad=0.005, roll_std_rad=0.005, valid=True)


def test_run_end_to_end_on_the_dashcam_clip_with_assumed_fov(cli, dashcam_root, tmp_path):
    out = tmp_path / "run"
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", out, "--max-frames", "8", "--stride", "3", "--start", "4")
    assert res.returncode == 0, res.stderr
    assert "assuming a 70 degree" in res.stderr  # the clear warning
    recs = lines(out / "frames.jsonl")
    assert [r["index"] for r in recs] == [4, 7, 10, 13, 16, 19, 22, 25]
    assert [r["t_s"] for r in recs] == pytest.approx([0.04 * i for i in range(4, 26, 3)])
    for r in recs:
        for key in (
            "frame",
            "valid",
            "reason",
            "pitch_deg",
            "roll_deg",
            "pitch_raw_deg",
            "roll_raw_deg",
            "pitch_std_deg",
            "roll_std_deg",
            "horizon",
            "vp_forward",
            "horizon_raw",
            "vp_forward_raw",
            "time_ms",
            "kalman_status",
        ):
            assert key in r
    valid = [r for r in recs if r["valid"]]
    assert len(valid) >= 6  # the classical estimator sees this highway
    assert all(abs(r["pitch_raw_deg"]) < 10 and abs(r["roll_raw_deg"]) < 10 for r in valid)
    assert all(r["pitch_deg"] is not None for r in recs[recs.index(valid[0]) :])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_processed"] == 8 and summary["frames_failed_decode"] == 0
    assert summary["intrinsics_assumed"] is True and summary["intrinsics"]["hfov_deg"] == pytest.approx(70.0)
    assert 0 < summary["valid_rate"] <= 1 and summary["fps"] > 0
    assert set(summary["pitch_deg"]) >= {"mean", "std", "min", "max"}
    with av.open(str(out / "overlay.mp4")) as c:
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    assert len(frames) == 8 and frames[0].shape == (540, 960, 3)
    assert (out / "attitude.png").read_bytes()[:4] == b"\x89PNG"


def test_truncated_video_processes_what_decodes_and_says_what_did_not(cli, dashcam_root, tmp_path):
    data = dashcam_root.joinpath(*CLIP).read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "run"
    res = cli("run", cut, "--out", out, "--stride", "15", "--fov-deg", "60", "--no-overlay")
    assert res.returncode == 0, res.stderr
    recs = lines(out / "frames.jsonl")
    summary = json.loads((out / "summary.json").read_text())
    assert 3 <= len(recs) < 15 and recs[-1]["index"] < 221 // 2 + 15
    assert summary["frames_failed_decode"] == 221 - summary["frames_read"] > 50
    assert "failed to decode" in res.stdout
    assert summary["intrinsics"]["source"] == "from --fov-deg 60"
    # a selection past its decodable end says how many frames it holds, not the container's count
    res = cli("run", cut, "--out", tmp_path / "late", "--start", "200", "--fov-deg", "60", "--no-overlay", "--quiet")
    assert res.returncode == 0
    n = summary["frames_read"]
    assert f"holds none of its {n} decodable frames (221 announced, {221 - n} failed)" in res.stderr


def test_killed_run_resumes_to_the_uninterrupted_records(dashcam_root, tmp_path, cli):
    clip = dashcam_root.joinpath(*CLIP)
    args = ["--max-frames", "10", "--stride", "4", "--no-overlay", "--quiet", "--fov-deg", "65"]
    full = tmp_path / "full"
    assert cli("run", clip, "--out", full, *args).returncode == 0
    reference = lines(full / "frames.jsonl")
    assert len(reference) == 10

    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    for attempt in range(3):  # a fast or stalled machine can let the run finish before the kill: then again
        out = tmp_path / f"killed{attempt}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "geomono", "run", clip, "--out", out, *args],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        frames = out / "frames.jsonl"
        _wait_for_lines(proc, frames, 4)
        proc.kill()
        proc.wait()
        kept = frames.read_text().count("\n")
        if 4 <= kept < 10:
            break
    assert 4 <= kept < 10, "the run always finished before it could be killed"
    with frames.open("a") as f:
        f.write('{"index": 999, "t_s": 1.')  # a torn last line, as a kill mid-write leaves
    res = cli("run", clip, "--out", out, *args, "--resume")
    assert res.returncode == 0, res.stderr
    resumed = lines(frames)
    assert without_timing(resumed) == without_timing(reference)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from_frames"] == kept and summary["frames_processed"] == 10


def test_ctrl_c_leaves_valid_outputs_and_resume_equals_an_uninterrupted_run(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    opts = RunOptions(max_frames=40, progress=False)
    ref = run_video(clip, tmp_path / "ref", CameraSpec(fov_deg=70.0), opts, estimator=fake_estimator)
    assert ref.summary["kalman"]["rejected_angles"] >= 1 and ref.summary["kalman"]["predict_only"] >= 2

    calls = {"n": 0}

    def interrupting(image, intr):
        calls["n"] += 1
        if calls["n"] == 17:
            raise KeyboardInterrupt
        return fake_estimator(image, intr)

    out = tmp_path / "run"
    res = run_video(clip, out, CameraSpec(fov_deg=70.0), opts, estimator=interrupting)
    assert res.interrupted and res.summary["interrupted"] and res.summary["frames_processed"] == 16
    assert json.loads((out / "summary.json").read_text())["complete"] is False
    with av.open(str(out / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 16
    # cut the last line in the middle as well: resume drops it and redoes that frame
    data = (out / "frames.jsonl").read_bytes()
    (out / "frames.jsonl").write_bytes(data[: len(data) - 40])
    done = run_video(
        clip,
        out,
        CameraSpec(fov_deg=70.0),
        RunOptions(max_frames=40, progress=False, resume=True),
        estimator=fake_estimator,
    )
    assert not done.interrupted and done.summary["resumed_from_frames"] == 15
    assert (out / "frames.jsonl").read_bytes() == (tmp_path / "ref" / "frames.jsonl").read_bytes()
    assert done.summary["kalman"] == ref.summary["kalman"]
    with av.open(str(out / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 40
    # a resume without the overlay removes the earlier, partial one (QA, session 23: it stayed, 16 of 40 frames)
    calls["n"] = 0
    res = run_video(clip, out, CameraSpec(fov_deg=70.0), opts, estimator=interrupting)  # interrupted again
    assert res.interrupted and (out / "overlay.mp4").exists()
    no_overlay = RunOptions(max_frames=40, progress=False, resume=True, overlay=False)
    run_video(clip, out, CameraSpec(fov_deg=70.0), no_overlay, estimator=fake_estimator)
    assert not (out / "overlay.mp4").exists()
    # ... but not a complete run's, to which the resume adds nothing (the regression audit of session 23)
    run_video(clip, tmp_path / "ref", CameraSpec(fov_deg=70.0), no_overlay, estimator=fake_estimator)
    with av.open(str(tmp_path / "ref" / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 40


def test_resume_refuses_another_video_at_the_same_path_and_says_when_nothing_is_stored(dashcam_root, tmp_path, capsys):
    # QA (session 27): another clip copied over the video (dashcams reuse file names) was appended to the stored
    # frames as one drive; a --resume that found no frames started again without a word
    import cv2

    video = tmp_path / "clip.mp4"
    shutil.copy(dashcam_root.joinpath(*CLIP), video)
    options = RunOptions(max_frames=3, progress=False, overlay=False)
    run_video(video, tmp_path / "r", CameraSpec(), options, estimator=fake_estimator)
    frames = tmp_path / "r" / "frames.jsonl"
    frames.write_text("".join(frames.read_text().splitlines(keepends=True)[:2]))  # as if killed after two frames
    capsys.readouterr()
    again = dataclasses.replace(options, resume=True)
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25, (960, 540))
    for k in range(5):
        writer.write(np.full((540, 960, 3), 40 * k, np.uint8))
    writer.release()
    with pytest.raises(InputError, match="clip.mp4 is not the video the stored run read"):
        run_video(video, tmp_path / "r", CameraSpec(), again, estimator=fake_estimator)
    assert len(read_records(frames)) == 2
    from geomono.cli import main

    args = ["run", str(video), "--fov-deg", "60", "--quiet", "--no-overlay", "--max-frames", "2", "--resume"]
    assert main([*args, "--out", str(tmp_path / "new")]) == 0
    err = capsys.readouterr().err
    assert f"{tmp_path / 'new'}: --resume: no frames stored there, so the run starts from its first frame" in err
    assert len(read_records(tmp_path / "new" / "frames.jsonl")) == 2
    assert main([*args, "--out", str(tmp_path / "new")]) == 0 and "no frames stored" not in capsys.readouterr().err


def test_resume_refuses_a_different_run(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    run_video(
        clip, tmp_path, CameraSpec(), RunOptions(max_frames=3, progress=False, overlay=False), estimator=fake_estimator
    )
    with pytest.raises(InputError, match="different selection"):
        run_video(
            clip,
            tmp_path,
            CameraSpec(),
            RunOptions(max_frames=3, stride=2, progress=False, resume=True),
            estimator=fake_estimator,
        )
    assert len(read_records(tmp_path / "frames.jsonl")) == 3

    # an image folder at another rate: its t_s would go back in time (0.3 -> 0.16 s), the filter fed a negative step
    import cv2

    from geomono.video import open_source

    folder = tmp_path / "stills"
    folder.mkdir()
    for k, f in enumerate(open_source(clip).frames(max_frames=4, stride=20)):
        cv2.imwrite(str(folder / f"{k:03d}.png"), f.image)

    def run_at(fps, resume):
        options = RunOptions(max_frames=2, folder_fps=fps, progress=False, overlay=False, resume=resume)
        return run_video(folder, tmp_path / "r", CameraSpec(), options, estimator=fake_estimator)

    run_at(10.0, False)
    with pytest.raises(InputError, match="different selection"):
        run_at(25.0, True)


def test_kitti_sequence_and_a_detector_plug_in(odometry_root, tmp_path):
    from geomono.kitti import KittiObject, read_labels

    seen = []

    def detector(image, intr):
        seen.append(image.shape)
        return [
            KittiObject(
                "Car",
                bbox=(10, 10, 50, 40),
                dimensions=(1.5, 1.6, 3.9),
                location=(1.0, 1.6, 15.0),
                rotation_y=0.1,
                score=0.9,
            )
        ]

    seq = odometry_root / "sequences" / "06"
    res = run_video(
        seq,
        tmp_path,
        CameraSpec(intrinsics="707.0912,707.0912,601.8873,183.1104"),
        RunOptions(progress=False),
        estimator=fake_estimator,
        detector=detector,
    )
    recs = lines(tmp_path / "frames.jsonl")
    times = np.loadtxt(seq / "times.txt")
    assert [r["index"] for r in recs] == [12, 13, 14, 17]
    assert [r["t_s"] for r in recs] == pytest.approx(times[[12, 13, 14, 17]])
    # each record names its own image file, as geomono attitude's records do (not the sequence folder)
    assert [r["path"] for r in recs] == [str(seq / "image_2" / f"{n:06d}.png") for n in (12, 13, 14, 17)]
    assert res.summary["intrinsics_assumed"] is False and len(seen) == 4
    labels = read_labels(tmp_path / "labels" / "000012.txt", require_score=True)
    assert len(labels) == 1 and recs[0]["detections"] == 1
    # fake_estimator gives frame 12 an attitude: rectified, then rotated back, so not the level-frame box
    assert recs[0]["pitch_deg"] is not None and recs[0]["detect_frame"] == "level->cam"
    assert labels[0].location[1] != pytest.approx(1.6, abs=1e-3)


def _box_detector(image, intr):
    from geomono.kitti import KittiObject

    return [KittiObject("Car", bbox=(10, 10, 50, 40), dimensions=(1.5, 1.6, 3.9), location=(1.0, 1.6, 15.0), score=0.9)]


def test_labels_of_an_image_folder_are_named_by_the_frame(kitti_object_root, dashcam_root, tmp_path):
    # audit (session 33): `run --detect` on a KITTI root of frames 000005, 000009 and 000012 wrote labels/000000.txt,
    # 000001.txt and 000002.txt (the frames' positions), which `geomono eval --gt ROOT/label_2` paired with other frames
    root = tmp_path / "root"
    for sub in ("image_2", "calib", "label_2"):
        (root / sub).mkdir(parents=True)
    stems = ["000005", "000009", "000012"]
    for stem in stems:
        shutil.copy(kitti_object_root / "image_2" / f"{stem}.png", root / "image_2")
        shutil.copy(kitti_object_root / "calib" / f"{stem}.txt", root / "calib")
        shutil.copy(kitti_object_root / "label_2" / f"{stem}.txt", root / "label_2")
    out = tmp_path / "run"
    options = RunOptions(progress=False, overlay=False, plot=False)
    run_video(root, out, CameraSpec(), options, estimator=fake_estimator, detector=_box_detector)
    recs = lines(out / "frames.jsonl")
    assert [r["index"] for r in recs] == [0, 1, 2] and [r["frame"] for r in recs] == stems  # t_s by position
    assert sorted(p.stem for p in (out / "labels").iterdir()) == stems
    assert json.loads((out / "run.json").read_text())["label_names"] == "frame name"
    # a run of an older geomono named them by position: its resume is refused, not mixed with names
    run_json = json.loads((out / "run.json").read_text())
    del run_json["label_names"]
    (out / "run.json").write_text(json.dumps(run_json))
    with pytest.raises(InputError, match="labels/ files were named by an older geomono"):
        run_video(
            root,
            out,
            CameraSpec(),
            dataclasses.replace(options, resume=True),
            estimator=fake_estimator,
            detector=_box_detector,
        )
    # a video's labels were always named by frame number: its older run resumes
    clip = tmp_path / "clip"
    three = dataclasses.replace(options, max_frames=3)
    run_video(dashcam_root.joinpath(*CLIP), clip, CameraSpec(fov_deg=60.0), three, estimator=fake_estimator,
              detector=_box_detector)  # fmt: skip
    run_json = json.loads((clip / "run.json").read_text())
    del run_json["label_names"]
    (clip / "run.json").write_text(json.dumps(run_json))
    stored = (clip / "frames.jsonl").read_text().splitlines(keepends=True)
    (clip / "frames.jsonl").write_text("".join(stored[:2]))  # killed after two frames
    (clip / "labels" / "000002.txt").unlink()
    run_video(dashcam_root.joinpath(*CLIP), clip, CameraSpec(fov_deg=60.0), dataclasses.replace(three, resume=True),
              estimator=fake_estimator, detector=_box_detector)  # fmt: skip
    assert len(lines(clip / "frames.jsonl")) == 3
    assert sorted(p.name for p in (clip / "labels").iterdir()) == ["000000.txt", "000001.txt", "000002.txt"]
    # two images of one frame would write one label file: refused with a detector (an attitude-only run is not)
    shutil.copy(root / "image_2" / "000005.png", root / "image_2" / "000005.jpg")
    with pytest.raises(InputError, match="two images of the frame '000005'"):
        run_video(root, tmp_path / "run2", CameraSpec(), options, estimator=fake_estimator, detector=_box_detector)
    run_video(root, tmp_path / "run3", CameraSpec(), options, estimator=fake_estimator)
    assert len(lines(tmp_path / "run3" / "frames.jsonl")) == 4


def test_a_roots_own_calibs_with_lens_distortion_undistort_their_frames(cli, dashcam_root, tmp_path):
    # QA (session 27): the D: line of a calib that gave K (a root's calib/ files, a sequence's calib.txt) was
    # ignored, where the same file as --calib undistorted: frame by frame as `geomono attitude` on the same root
    stills = dashcam_root / "udacity_advanced_lane_lines" / "test_images"
    root = tmp_path / "root"
    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    for i, (name, fx) in enumerate((("test4.jpg", 1156.5), ("test1.jpg", 1150.0))):  # two cameras: per frame
        P = f"{fx} 0 671.3 0 0 1151.3 389.2 0 0 0 1 0"
        (root / "calib" / f"{i:06d}.txt").write_text(f"P2: {P}\nD: -0.247 -0.03 0 0 0\n")
        (root / "image_2" / f"{i:06d}.jpg").write_bytes((stills / name).read_bytes())
    res = cli("run", root, "--out", tmp_path / "run", "--no-overlay", "--quiet")
    assert res.returncode == 0, res.stderr
    recs = [json.loads(line) for line in (tmp_path / "run" / "frames.jsonl").read_text().splitlines()]
    still = [json.loads(line) for line in cli("attitude", root).stdout.splitlines()]
    assert [(r["pitch_raw_deg"], r["roll_raw_deg"]) for r in recs] == [(a["pitch_deg"], a["roll_deg"]) for a in still]
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["intrinsics"]["undistorted"] is True
    plain = cli("attitude", root, "--intrinsics", "1150,1151.3,671.3,389.2").stdout.splitlines()
    assert json.loads(plain[1])["roll_deg"] != still[1]["roll_deg"]  # undistorting changes the frames' reading


def test_frames_without_a_calib_file_are_named_with_the_camera_they_take(cli, kitti_object_root, tmp_path):
    # QA (session 27): a KITTI root's frame without calib/<stem>.txt took another frame's camera without a word
    root = tmp_path / "root"
    (root / "image_2").mkdir(parents=True)
    (root / "calib").mkdir()
    for stem in ("000001", "000002", "000003"):
        shutil.copy(kitti_object_root / "image_2" / f"{stem}.png", root / "image_2")
        if stem != "000001":
            shutil.copy(kitti_object_root / "calib" / f"{stem}.txt", root / "calib")
    res = cli("run", root, "--out", tmp_path / "run", "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr
    assert (
        f"{root / 'calib'}: 1 frame(s) have no calib file (000001): they take the camera of "
        f"{root / 'calib' / '000002.txt'}"
    ) in res.stderr
    # a selection whose frames all have one says nothing of it
    res = cli("run", root, "--out", tmp_path / "run2", "--quiet", "--no-overlay", "--start", "1")
    assert res.returncode == 0 and "no calib file" not in res.stderr, res.stderr


def test_calibrated_stills_are_undistorted(cli, dashcam_root, tmp_path):
    calib = tmp_path / "cam.txt"
    assert (
        cli("intrinsics", dashcam_root / "udacity_advanced_lane_lines" / "camera_cal", "--out", calib).returncode == 0
    )
    out = tmp_path / "run"
    res = cli(
        "run",
        dashcam_root / "udacity_advanced_lane_lines" / "test_images",
        "--out",
        out,
        "--calib",
        calib,
        "--max-frames",
        "3",
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["intrinsics"]["undistorted"] is True and summary["intrinsics_assumed"] is False
    assert summary["intrinsics"]["fx_px"] == pytest.approx(1156, abs=10)
    assert summary["source_kind"] == "images" and summary["frames_processed"] == 3
    assert "assuming" not in res.stderr


def test_many_videos_with_a_worker_pool(cli, dashcam_root, tmp_path):
    from geomono.video import VideoWriter, open_source

    src = open_source(dashcam_root.joinpath(*CLIP))
    folder = tmp_path / "clips"
    folder.mkdir()
    frames = [f.image for f in src.frames(max_frames=6, stride=10)]
    for name, part in (("a", frames[:3]), ("b", frames[3:])):
        with VideoWriter(folder / f"{name}.mp4", fps=5) as w:
            for img in part:
                w.write(img)
    out = tmp_path / "runs"
    res = cli("run", folder, "--out", out, "--workers", "2", "--fov-deg", "70")
    assert res.returncode == 0, res.stderr
    for name in ("a", "b"):
        assert len(lines(out / name / "frames.jsonl")) == 3
        assert (out / name / "summary.json").is_file() and (out / name / "overlay.mp4").is_file()
    assert res.stdout.count("3 frames") == 2
    # same stems from two folders, and a video named like the second one's folder: three folders, none shared
    # (a.mp4, a.mp4 and a_1.mp4 wrote both of the last two into a_1, and the first of them was lost)
    import shutil

    (tmp_path / "more").mkdir()
    shutil.copy(folder / "a.mp4", tmp_path / "more" / "a.mp4")
    shutil.copy(folder / "b.mp4", folder / "a_1.mp4")
    inputs = [folder / "a.mp4", tmp_path / "more" / "a.mp4", folder / "a_1.mp4"]
    res = cli("run", *inputs, "--out", tmp_path / "runs2", "--workers", "2", "--fov-deg", "70", "--no-overlay")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "runs2").iterdir()) == ["a", "a_1", "a_1_1"]
    for name, video in zip(("a", "a_1", "a_1_1"), inputs):
        assert json.loads((tmp_path / "runs2" / name / "run.json").read_text())["input"] == str(video)


def test_user_mistakes_are_one_line_errors(cli, tmp_path, dashcam_root):
    res = cli("run", tmp_path / "missing.mp4", "--out", tmp_path / "o")
    assert res.returncode == 1 and "no such file" in res.stderr and "Traceback" not in res.stderr
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--stride", "0")
    assert res.returncode == 1 and "--stride" in res.stderr
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--max-frames", "0")
    assert res.returncode == 1 and "--max-frames must be > 0" in res.stderr
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--fps", "5")
    assert res.returncode == 1 and "--fps sets the frame rate of a folder of images" in res.stderr
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--bands", "0")
    assert res.returncode == 1 and "--bands" in res.stderr and "Traceback" not in res.stderr
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--smooth-fast-std-deg", "-1")
    assert res.returncode == 1 and "--smooth-fast-std-deg must be > 0 degrees, got -1.0" in res.stderr
    # values past any motion: one line, no run folder (an OverflowError traceback left one half made; session 35)
    for flag, value, says in (
        ("--smooth-fast-std-deg", "1e200", "fast_std_rad must be at most pi (180 degrees), got 1e+200 deg"),
        ("--smooth-freq-hz", "1e300", "fast_freq_hz must be at most 1000 Hz, got 1e+300"),
    ):
        res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "big", flag, value)
        assert res.returncode == 1 and says in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert not (tmp_path / "big").exists()
    # flags that would do nothing: refused (they were ignored)
    for flags, message in (
        (["--flip-test"], "--flip-test is an option of --detect"),
        (["--method", "learned", "--fast"], "--fast is an option of the classical estimator"),
        (["--method", "learned", "--bands", "2"], "--bands is an option of the classical estimator"),
        (["--method", "learned", "--bands", "1"], "--bands is an option of the classical estimator"),  # the default
    ):
        res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", *flags)
        assert res.returncode == 1 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
    # not a mistake: the shipped detector runs (a broken default.pt would be a one-line error, and a failure here)
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", tmp_path / "o", "--detect", "--max-frames", "1")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "o" / "labels" / "000000.txt").is_file()


@pytest.mark.parametrize(("sig", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_ctrl_c_on_the_command_line_closes_every_output(dashcam_root, tmp_path, sig, code):
    import signal

    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    for attempt in range(3):  # a stalled machine can let the run finish before the signal: then again
        out = tmp_path / f"run{attempt}"
        cmd = [
            sys.executable,
            "-m",
            "geomono",
            "run",
            dashcam_root.joinpath(*CLIP),
            "--out",
            out,
            "--fov-deg",
            "70",
            "--quiet",
        ]
        proc = subprocess.Popen(
            cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default
        )
        frames = out / "frames.jsonl"
        written = _wait_for_lines(proc, frames, 3)
        finished_before = proc.poll() is not None
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=60)
        # the run can also end between the check and the signal: a run the signal never reached, so again
        ended_first = proc.returncode == 0 and "interrupted" not in stdout
        if not finished_before and written < 221 and not ended_first:
            break
    assert not finished_before and written < 221 and not ended_first, "the run always ended before the signal was sent"
    assert proc.returncode == code, (written, stdout, stderr)  # 128 + the signal
    assert "Traceback" not in stderr and "--resume continues" in stdout
    summary = json.loads((out / "summary.json").read_text())
    n = len(lines(frames))
    assert summary["interrupted"] is True and summary["frames_processed"] == n < 221
    with av.open(str(out / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == n


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_an_interrupted_multi_video_run_stops_every_worker_and_starts_no_queued_video(dashcam_root, tmp_path, how):
    import signal

    clip = dashcam_root.joinpath(*CLIP)  # three times: solidWhiteRight, solidWhiteRight_1, solidWhiteRight_2
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    for attempt in range(3):  # a stalled machine can let the first video finish before the signal: then again
        out = tmp_path / f"runs{attempt}"
        cmd = [sys.executable, "-m", "geomono", "run", clip, clip, clip, "--out", out, "--workers", "1"]
        cmd += ["--fov-deg", "70", "--fast", "--no-overlay"]
        # Ctrl-C in a terminal signals the whole process group, workers included; SIGTERM (a service
        # manager, `timeout`) only the main process
        proc = subprocess.Popen(
            cmd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            preexec_fn=_sigint_default,
        )
        written = _wait_for_lines(proc, out / "solidWhiteRight" / "frames.jsonl", 3)
        finished_before = proc.poll() is not None
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
        # the first video can also end between the check and the signal (a stalled test process): again
        first = out / "solidWhiteRight" / "summary.json"
        ended_first = first.is_file() and json.loads(first.read_text())["interrupted"] is False
        if not finished_before and written < 221 and not ended_first:
            break
    assert not finished_before and written < 221 and not ended_first, (
        "the first video always ended before the signal was sent"
    )
    assert proc.returncode == (130 if how == "ctrl-c" else 143), (stdout, stderr)  # 128 + the signal, as a shell says
    assert "Traceback" not in stderr
    summary = json.loads((out / "solidWhiteRight" / "summary.json").read_text())
    # the running video stopped (before, SIGTERM let it run to its end), its outputs closed
    assert (
        summary["interrupted"] is True
        and summary["frames_processed"] == len(lines(out / "solidWhiteRight" / "frames.jsonl")) < 221
    )
    # the video already queued to the worker was not started (before, Ctrl-C let it run), the last not either
    assert stdout.count("not started (interrupted)") == 2  # the one handed to the worker's queue, and the last
    assert not (out / "solidWhiteRight_1" / "frames.jsonl").exists()
    assert not (out / "solidWhiteRight_2" / "frames.jsonl").exists()


def test_ctrl_c_while_the_plot_is_drawn_leaves_an_interrupted_run(dashcam_root, tmp_path, monkeypatch):
    import geomono.runner

    def interrupted_plot(records, path, title=None):
        Path(path).write_bytes(b"partial")
        raise KeyboardInterrupt

    # QA (session 23): the summary said complete and not interrupted, the exit code 130, and the plot was missing
    monkeypatch.setattr(geomono.runner, "plot_attitude", interrupted_plot)
    opts = RunOptions(max_frames=3, progress=False, overlay=False)
    res = run_video(dashcam_root.joinpath(*CLIP), tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert res.interrupted and summary["interrupted"] is True and summary["complete"] is False
    assert not (tmp_path / "attitude.png").exists()


def test_background_threads_do_not_change_the_outputs(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    for threads in (True, False):
        opts = RunOptions(max_frames=12, stride=2, progress=False, plot=False, background_io=threads)
        run_video(clip, tmp_path / str(threads), CameraSpec(fov_deg=70.0), opts, estimator=fake_estimator)
    assert (tmp_path / "True" / "frames.jsonl").read_bytes() == (tmp_path / "False" / "frames.jsonl").read_bytes()
    decoded = []
    for threads in ("True", "False"):
        with av.open(str(tmp_path / threads / "overlay.mp4")) as c:
            decoded.append([f.to_ndarray(format="bgr24") for f in c.decode(video=0)])
    assert len(decoded[0]) == len(decoded[1]) == 12
    assert all(np.array_equal(a, b) for a, b in zip(*decoded))


def test_expand_videos_handles_folders_globs_and_sequences(tmp_path, odometry_root):
    import cv2

    from geomono.cli.run import expand_videos

    clips = tmp_path / "clips"
    clips.mkdir()
    for name in ("b.mp4", "a.mkv", "notes.txt"):
        (clips / name).write_bytes(b"x")
    assert expand_videos([str(clips)]) == [clips / "a.mkv", clips / "b.mp4"]
    assert expand_videos([str(clips / "*.mp4")]) == [clips / "b.mp4"]
    seq = odometry_root / "sequences" / "06"
    assert expand_videos([str(seq)]) == [seq]  # one KITTI sequence = one video
    assert expand_videos([str(odometry_root / "sequences")]) == [seq]  # a folder of sequences
    stills = tmp_path / "stills"
    stills.mkdir()
    cv2.imwrite(str(stills / "0.png"), np.zeros((4, 4, 3), np.uint8))
    assert expand_videos([str(stills)]) == [stills]  # a folder of images = one video
    with pytest.raises(InputError, match="no file matches"):
        expand_videos([str(tmp_path / "*.avi")])


def test_run_fast_path_on_the_dashcam_clip(cli, dashcam_root, tmp_path):
    clip = dashcam_root / "udacity_lanelines_p1" / "test_videos" / "solidWhiteRight.mp4"
    out = tmp_path / "fast"
    r = cli("run", clip, "--out", out, "--fov-deg", "60", "--fast", "--max-frames", "5", "--no-overlay", "--quiet")
    assert r.returncode == 0, r.stderr
    run_info = json.loads((out / "run.json").read_text())
    assert "fld" in json.dumps(run_info["estimator"])
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 5 and sum(rec["valid"] for rec in records) >= 3
    assert run_info["estimator"]["downscale"] == 0.5
    # --segments and --downscale override the fast path's (they were dropped: QA, session 23)
    r = cli("run", clip, "--out", out, "--fov-deg", "60", "--fast", "--max-frames", "1", "--no-overlay", "--quiet",
            "--segments", "lsd", "--downscale", "0.75")  # fmt: skip
    assert r.returncode == 0, r.stderr
    estimator = json.loads((out / "run.json").read_text())["estimator"]
    assert estimator["detector"] == "lsd" and estimator["downscale"] == 0.75 and estimator["refine"] is True


def test_run_in_two_bands_on_the_dashcam_clip(cli, dashcam_root, tmp_path):
    clip = dashcam_root / "udacity_lanelines_p1" / "test_videos" / "solidWhiteRight.mp4"
    runs = {}
    for bands in ("1", "2"):
        out = tmp_path / bands
        r = cli("run", clip, "--out", out, "--fov-deg", "60", "--bands", bands, "--max-frames", "4", "--no-overlay")
        assert r.returncode == 0, r.stderr
        assert json.loads((out / "run.json").read_text())["estimator"]["bands"] == int(bands)
        runs[bands] = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    # Nearly the same segments, so nearly the same angles (not the same: RANSAC draws other samples).
    assert len(runs["1"]) == len(runs["2"]) == 4
    for one, two in zip(runs["1"], runs["2"]):
        assert one["valid"] and two["valid"]
        assert abs(one["pitch_deg"] - two["pitch_deg"]) < 0.5 and abs(one["roll_deg"] - two["roll_deg"]) < 0.5


@pytest.fixture(scope="module")
def synth_drive(tmp_path_factory):
    from geomono.synth import write_dataset

    root = tmp_path_factory.mktemp("drive")
    write_dataset(root, 12, seed=21, sequence=True, overwrite=True, preview=False)
    return root


def test_run_on_a_synthetic_drive_follows_its_ground_truth(cli, synth_drive, tmp_path):
    from geomono.kitti import read_attitude_csv

    out = tmp_path / "drive"
    calib = synth_drive / "calib" / "000000.txt"
    r = cli("run", synth_drive / "video.mp4", "--out", out, "--calib", calib, "--detect", "--quiet")
    assert r.returncode == 0, r.stderr
    truth = list(read_attitude_csv(synth_drive / "attitude.csv").values())
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert len(records) == len(truth) == 12
    true_p = [math.degrees(truth[rec["index"]][0]) for rec in records]
    true_r = [math.degrees(truth[rec["index"]][1]) for rec in records]
    for kind in ("", "_raw"):
        est_p = [rec[f"pitch{kind}_deg"] for rec in records]
        est_r = [rec[f"roll{kind}_deg"] for rec in records]
        # The frames' attitude swings over about 2 deg of pitch and 3 of roll: the run must follow it frame
        # by frame (frame order, signs, smoothing lag) ...
        assert np.corrcoef(est_p, true_p)[0, 1] > 0.95 and np.corrcoef(est_r, true_r)[0, 1] > 0.95, kind
        # ... and be close to it. The estimator reads this drive's pitch 0.2-0.3 deg low, on its PNG frames
        # too (median -0.28 deg with the default estimator), so that bound has a margin above 0.3 deg.
        err_p = np.abs(np.subtract(est_p, true_p))
        err_r = np.abs(np.subtract(est_r, true_r))
        assert np.median(err_p) < 0.45 and np.median(err_r) < 0.3, (kind, err_p, err_r)
    # --detect: one label file per frame, detections rectified and rotated back.
    labels = sorted((out / "labels").glob("*.txt"))
    assert len(labels) == 12
    assert sum(rec.get("detections", 0) for rec in records) > 0
    assert all(rec["detect_frame"] == "level->cam" for rec in records if rec["pitch_deg"] is not None)


@pytest.mark.parametrize("method", ["learned", "fused"])
def test_run_with_learned_and_fused_attitude(cli, synth_drive, tmp_path, method):
    out = tmp_path / method
    calib = synth_drive / "calib" / "000000.txt"
    r = cli("run", synth_drive / "video.mp4", "--out", out, "--calib", calib, "--method", method, "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "run.json").read_text())["estimator"]["method"] == method
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 12 and all(rec["pitch_raw_deg"] is not None for rec in records)
    # every method's record has the horizon and vanishing point of its raw angles (fused ones had none) as
    # horizon_raw / vp_forward_raw, and horizon / vp_forward of its reported, smoothed angles (QA, session 13:
    # they were the raw angles', up to 23 px off the reported ones)
    from geomono.kitti import intrinsics_from_calib
    from geomono.rotation import horizon_from_angles, vp_forward_from_angles

    K = intrinsics_from_calib(calib, 1242, 375).K
    for rec in records:
        assert rec["yaw_deg"] is not None and rec["vp_forward_raw"] is not None
        h = horizon_from_angles(math.radians(rec["pitch_raw_deg"]), math.radians(rec["roll_raw_deg"]), K)
        np.testing.assert_allclose(rec["horizon_raw"], h, atol=1e-6)
        p, r, y = (math.radians(rec[k]) for k in ("pitch_deg", "roll_deg", "yaw_deg"))
        np.testing.assert_allclose(rec["horizon"], horizon_from_angles(p, r, K), atol=1e-6)
        np.testing.assert_allclose(rec["vp_forward"], vp_forward_from_angles(p, r, y, K), atol=1e-6)


def test_overlay_width_under_16_px_is_a_one_line_error(cli, dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    for width in ("-5", "0", "3", "15"):
        out = tmp_path / f"w{width}"
        res = cli(
            "run", clip, "--out", out, "--max-frames", "2", "--fov-deg", "60", "--quiet", "--overlay-width", width
        )
        assert res.returncode == 1
        assert res.stderr == f"geomono run: error: --overlay-width must be at least 16 px, got {width}\n"
        assert not out.exists()
    out = tmp_path / "w16"
    res = cli("run", clip, "--out", out, "--max-frames", "2", "--fov-deg", "60", "--quiet", "--overlay-width", "16")
    assert res.returncode == 0, res.stderr
    with av.open(str(out / "overlay.mp4")) as c:
        assert [(f.width, f.height) for f in c.decode(video=0)] == [(16, 10)] * 2  # 16x9, padded to even


def test_resume_refuses_other_intrinsics_or_detect_setting_and_keeps_the_run(cli, dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    args = ["--max-frames", "6", "--quiet", "--no-overlay"]
    out = tmp_path / "run"
    assert cli("run", clip, "--out", out, *args, "--fov-deg", "60").returncode == 0
    reference = (out / "frames.jsonl").read_text().splitlines(keepends=True)
    (out / "frames.jsonl").write_text("".join(reference[:3]))  # as a killed run leaves it
    run_json = (out / "run.json").read_bytes()
    assert json.loads(run_json)["camera"]["fx_px"] == pytest.approx(480 / math.tan(math.radians(30)))

    res = cli("run", clip, "--out", out, *args, "--fov-deg", "90", "--resume")
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert res.stderr.startswith(f"geomono run: error: {out}: cannot resume: the stored run has different intrinsics")
    assert "from --fov-deg 60 vs fx=480.00" in res.stderr and "from --fov-deg 90)" in res.stderr
    res = cli("run", clip, "--out", out, *args, "--fov-deg", "60", "--resume", "--detect")
    assert res.returncode == 1, res.stderr
    assert res.stderr == (
        f"geomono run: error: {out}: cannot resume: the stored run has a different detect setting "
        "(detection off vs on)\n"
    )
    # nothing of the stored run was touched by the refusals, and the right flags still resume it
    assert (out / "frames.jsonl").read_text() == "".join(reference[:3])
    assert (out / "run.json").read_bytes() == run_json and not (out / "labels").exists()
    res = cli("run", clip, "--out", out, *args, "--fov-deg", "60", "--resume")
    assert res.returncode == 0, res.stderr
    resumed = lines(out / "frames.jsonl")
    assert without_timing(resumed) == without_timing([json.loads(x) for x in reference])
    assert json.loads((out / "summary.json").read_text())["resumed_from_frames"] == 3


class _NamedDetector:
    """A detector plug-in that describes its configuration (as ``geomono run --detect``'s does)."""

    def __init__(self, weights: str) -> None:
        self.weights = weights

    def __call__(self, image, intr):
        return []

    def describe(self) -> dict:
        return {"weights": self.weights, "flip_test": False}


def test_a_camera_refused_at_the_first_frame_keeps_the_earlier_run(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)  # 960x540
    opts = RunOptions(max_frames=3, progress=False)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator, detector=_NamedDetector("a"))
    names = ("frames.jsonl", "run.json", "overlay.mp4", "summary.json", "attitude.png")
    kept = {name: (tmp_path / name).read_bytes() for name in names}
    kept_labels = sorted(p.name for p in (tmp_path / "labels").iterdir())
    assert len(kept_labels) == 3
    calib = tmp_path / "square.txt"  # calibrated at a size of another aspect ratio: known only at the first frame
    calib.write_text("P2: 500 0 320 0 0 500 320 0 0 0 1 0\nimage_size: 640 640\n")
    with pytest.raises(InputError, match="another aspect ratio"):
        run_video(clip, tmp_path, CameraSpec(calib=str(calib)), opts, estimator=fake_estimator)

    def ctrl_c(width, height, calib=None):
        raise KeyboardInterrupt

    # a Ctrl-C before the first frame keeps it too (it was replaced by an empty run: the regression audit)
    assert run_video(clip, tmp_path, ctrl_c, opts, estimator=fake_estimator).interrupted
    # before, the earlier run's frames, overlay, plot, summary and labels were removed first, and its run.json
    # replaced by one without a camera
    assert {name: (tmp_path / name).read_bytes() for name in names} == kept
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == kept_labels


def test_a_folder_without_an_earlier_run_keeps_its_files(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    opts = RunOptions(max_frames=2, progress=False, plot=False, overlay=False)
    (tmp_path / "mine" / "labels").mkdir(parents=True)
    (tmp_path / "mine" / "labels" / "car.txt").write_text("mine")
    (tmp_path / "mine" / "summary.json").write_text("mine")
    # QA (session 23): a run into any folder removed its labels/*.txt and replaced summary.json and attitude.png
    with pytest.raises(InputError, match="holds summary.json but no run.json"):
        run_video(clip, tmp_path / "mine", CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    assert (tmp_path / "mine" / "labels" / "car.txt").read_text() == "mine"
    assert (tmp_path / "mine" / "summary.json").read_text() == "mine"
    # a folder of images as its own --out: the plot was read as a frame of the next run
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "000000.png"), np.zeros((40, 60, 3), np.uint8))
    with pytest.raises(InputError, match="--out is the folder of the input images"):
        run_video(frames, frames, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)


def test_resume_refuses_other_detector_weights_other_intrinsics_and_an_older_run_json(dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    opts = RunOptions(max_frames=4, progress=False, plot=False)
    resume = RunOptions(max_frames=4, progress=False, plot=False, resume=True)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator, detector=_NamedDetector("a"))
    (tmp_path / "frames.jsonl").write_text("".join((tmp_path / "frames.jsonl").read_text().splitlines(True)[:2]))
    kept = {name: (tmp_path / name).read_bytes() for name in ("frames.jsonl", "run.json", "overlay.mp4")}
    with pytest.raises(InputError, match=r"different detector \(weights: 'a' vs 'b'\)"):
        run_video(
            clip, tmp_path, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator, detector=_NamedDetector("b")
        )
    # the intrinsics are checked at the first frame, before the overlay is reopened
    with pytest.raises(InputError, match="different intrinsics"):
        run_video(
            clip, tmp_path, CameraSpec(fov_deg=61.0), resume, estimator=fake_estimator, detector=_NamedDetector("a")
        )
    assert {name: (tmp_path / name).read_bytes() for name in kept} == kept
    # the same values from another flag are the same camera
    intr = json.loads(kept["run.json"])["camera"]
    same = CameraSpec(intrinsics=",".join(repr(intr[k]) for k in ("fx_px", "fy_px", "cx_px", "cy_px")))
    done = run_video(clip, tmp_path, same, resume, estimator=fake_estimator, detector=_NamedDetector("a"))
    assert done.summary["resumed_from_frames"] == 2 and done.summary["frames_processed"] == 4
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == [f"{i:06d}.txt" for i in range(4)]

    # a run.json of the older code (no detector, no camera) cannot show that the runs agree: refused
    old = json.loads((tmp_path / "run.json").read_text())
    del old["detector"], old["camera"]
    (tmp_path / "run.json").write_text(json.dumps(old))
    (tmp_path / "frames.jsonl").write_text("".join((tmp_path / "frames.jsonl").read_text().splitlines(True)[:2]))
    with pytest.raises(InputError, match="written by an older geomono.*detector, camera.*without --resume"):
        run_video(
            clip, tmp_path, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator, detector=_NamedDetector("a")
        )
    assert len(read_records(tmp_path / "frames.jsonl")) == 2


def test_resume_refuses_records_whose_horizon_is_the_single_frames(dashcam_root, tmp_path):
    # Before horizon_raw, a record's horizon and vp_forward were those of its raw angles; appending records
    # whose horizon follows the smoothed angles would mix the two meanings in one frames.jsonl.
    clip = dashcam_root.joinpath(*CLIP)
    opts = RunOptions(max_frames=4, progress=False, plot=False)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    older = []
    for line in (tmp_path / "frames.jsonl").read_text().splitlines()[:2]:
        rec = json.loads(line)
        rec["horizon"], rec["vp_forward"] = rec.pop("horizon_raw"), rec.pop("vp_forward_raw")
        older.append(json.dumps(rec) + "\n")
    (tmp_path / "frames.jsonl").write_text("".join(older))
    resume = RunOptions(max_frames=4, progress=False, plot=False, resume=True)
    with pytest.raises(InputError, match="frames.jsonl was written by an older geomono.*without --resume"):
        run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)
    assert (tmp_path / "frames.jsonl").read_text() == "".join(older)


def test_resume_redraws_the_stored_frames_with_their_boxes(dashcam_root, tmp_path, monkeypatch):
    # the overlay of a resumed --detect run had lost the boxes of every frame before the stop
    from geomono import background
    from geomono.kitti import KittiObject

    # values the label files round (QA, session 27: the resumed overlay's stored frames were drawn from the rounded
    # labels, the live ones at full precision, and thousands of pixels differed)
    car = KittiObject(
        "Car", 0.0, 0, 0.0, (100.123, 100.0, 200.0, 160.0), (1.5, 1.6, 3.9), (0.01234, 1.6049, 12.3456), 0.0, 0.91234
    )

    class OneCar(_NamedDetector):
        def __call__(self, image, intr):
            return [car]

    drawn = []
    write = background.OverlayWriter.write
    monkeypatch.setattr(
        background.OverlayWriter,
        "write",
        lambda self, im, rec, objs, intr, *off: (drawn.append(objs), write(self, im, rec, objs, intr, *off))[1],
    )
    clip = dashcam_root.joinpath(*CLIP)
    opts = RunOptions(max_frames=3, progress=False, plot=False)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator, detector=OneCar("a"))
    live = list(drawn)
    (tmp_path / "frames.jsonl").write_text("".join((tmp_path / "frames.jsonl").read_text().splitlines(True)[:2]))
    drawn.clear()
    resume = RunOptions(max_frames=3, progress=False, plot=False, resume=True)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator, detector=OneCar("a"))
    assert [len(objs or []) for objs in drawn] == [1, 1, 1]  # two stored frames from labels/, one new
    from geomono.kitti import read_labels

    assert drawn[0] == read_labels(tmp_path / "labels" / "000000.txt")  # the boxes the first run wrote
    assert drawn == live  # the boxes the uninterrupted run drew


def test_the_overlay_draws_each_frames_boxes_with_its_own_cameras_offset(kitti_object_root, tmp_path, monkeypatch):
    # the detect audit (session 27): every frame's boxes were projected with the first camera's KITTI offset
    from geomono import background
    from geomono.kitti import calib_camera_offset_m

    root = tmp_path / "root"
    for sub, ext in (("image_2", "png"), ("calib", "txt")):
        (root / sub).mkdir(parents=True)
        for stem in ("000005", "000006"):  # two recording days: their camera offsets differ by 1.1 mm
            shutil.copy(kitti_object_root / sub / f"{stem}.{ext}", root / sub)
    offsets = []
    write = background.OverlayWriter.write
    monkeypatch.setattr(
        background.OverlayWriter,
        "write",
        lambda self, im, rec, objs, intr, *off: (
            offsets.append(off[0] if off else self.cam_offset_m),  # what the frame is drawn with
            write(self, im, rec, objs, intr, *off),
        )[1],
    )
    opts = RunOptions(progress=False, plot=False)
    run_video(root, tmp_path / "run", CameraSpec(), opts, estimator=fake_estimator, detector=_NamedDetector("a"))
    expected = [calib_camera_offset_m(root / "calib" / f"{s}.txt") for s in ("000005", "000006")]
    assert len(offsets) == 2 and not np.allclose(expected[0], expected[1])
    for got, want in zip(offsets, expected):
        np.testing.assert_allclose(got, want)


def test_a_full_disk_names_the_file_it_could_not_write(dashcam_root, tmp_path, monkeypatch):
    # the run audit (session 27): without the overlay, a full disk said only "[Errno 28] No space left on device"
    import errno

    from geomono import runner

    class Full:
        def __init__(self, f):
            self.f = f

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

    opened = runner._open_frames
    monkeypatch.setattr(runner, "_open_frames", lambda out_dir, resume: Full(opened(out_dir, resume)))
    opts = RunOptions(max_frames=2, progress=False, overlay=False, plot=False)
    with pytest.raises(OSError, match="No space left on device") as exc:
        run_video(dashcam_root.joinpath(*CLIP), tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    assert exc.value.filename == str(tmp_path / "frames.jsonl") and exc.value.errno == errno.ENOSPC


def test_a_full_disk_leaves_frames_jsonl_with_its_last_whole_line(dashcam_root, tmp_path, monkeypatch):
    # QA (session 36): on a disk that fills in the middle of a record, frames.jsonl ended with a torn line and the
    # error, raised again by the buffered file's flush on closing, named no file
    import errno
    import io

    from geomono import runner

    class Room(io.FileIO):  # takes `room` bytes, then ENOSPC
        room = 0

        def write(self, b):
            if Room.room <= 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            b = b.encode() if isinstance(b, str) else bytes(b)  # (text too, as the file before the fix took it)
            n = min(len(b), Room.room)
            Room.room -= n
            return super().write(b[:n])

    original = runner._open_frames

    def opened(out_dir, resume):
        original(out_dir, resume).close()  # the earlier run's outputs removed, as the run does
        return Room(out_dir / "frames.jsonl", "ab")

    opts = RunOptions(max_frames=3, progress=False, overlay=False, plot=False)
    clip = dashcam_root.joinpath(*CLIP)
    run_video(clip, tmp_path / "whole", CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    whole = (tmp_path / "whole" / "frames.jsonl").read_bytes().splitlines(keepends=True)
    Room.room = len(whole[0]) + len(whole[1]) // 2
    monkeypatch.setattr(runner, "_open_frames", opened)
    with pytest.raises(OSError, match="No space left on device") as exc:
        run_video(clip, tmp_path / "full", CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    assert exc.value.filename == str(tmp_path / "full" / "frames.jsonl") and exc.value.errno == errno.ENOSPC
    got = (tmp_path / "full" / "frames.jsonl").read_bytes()
    assert without_timing([json.loads(got)]) == without_timing([json.loads(whole[0])])


def test_resume_refuses_another_mounting_pose(dashcam_root, tmp_path):
    # With --mount every record carries its deviation from the rest pose: a run resumed with another (or no)
    # mounting file would mix records of two meanings.
    from geomono.mount import Mount

    clip = dashcam_root.joinpath(*CLIP)
    mount = Mount(math.radians(-1.0), math.radians(0.5))
    opts = RunOptions(max_frames=4, progress=False, plot=False, overlay=False, mount=mount)
    run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    (tmp_path / "frames.jsonl").write_text("".join((tmp_path / "frames.jsonl").read_text().splitlines(True)[:2]))
    for other in (None, Mount(math.radians(-1.5), math.radians(0.5))):
        again = RunOptions(max_frames=4, progress=False, plot=False, overlay=False, mount=other, resume=True)
        with pytest.raises(InputError, match="different mount"):
            run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), again, estimator=fake_estimator)
    same = RunOptions(max_frames=4, progress=False, plot=False, overlay=False, mount=mount, resume=True)
    done = run_video(clip, tmp_path, CameraSpec(fov_deg=60.0), same, estimator=fake_estimator)
    assert done.summary["resumed_from_frames"] == 2
    assert all("pitch_dev_deg" in r for r in read_records(tmp_path / "frames.jsonl"))


def test_image_folder_of_two_frame_sizes_completes_with_a_letterboxed_overlay(cli, dashcam_root, tmp_path):
    import shutil

    folder = tmp_path / "stills"
    folder.mkdir()
    shutil.copy(dashcam_root / "udacity_lanelines_p1" / "test_images" / "solidWhiteCurve.jpg", folder / "a.jpg")
    shutil.copy(dashcam_root / "udacity_advanced_lane_lines" / "test_images" / "test1.jpg", folder / "c.jpg")
    out = tmp_path / "run"
    res = cli("run", folder, "--out", out, "--fov-deg", "60", "--quiet")
    assert res.returncode == 0, res.stderr
    assert res.stderr == (
        f"geomono: warning: {folder}: frame c is 1280x720 px, the first was 960x540 px: it gets its own intrinsics "
        "and is letterboxed in the overlay\n"
    )
    recs = lines(out / "frames.jsonl")
    assert [r["frame"] for r in recs] == ["a", "c"]
    # c.jpg is estimated with the camera --fov-deg 60 gives a 1280x720 image, as 'geomono attitude' does.
    alone = cli("attitude", folder / "c.jpg", "--fov-deg", "60")
    assert alone.returncode == 0, alone.stderr
    # (the first frame's camera would read about -11 deg)
    assert recs[1]["pitch_raw_deg"] == pytest.approx(json.loads(alone.stdout)["pitch_deg"], abs=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_processed"] == 2 and summary["complete"] is True
    with av.open(str(out / "overlay.mp4")) as c:
        assert [(f.width, f.height) for f in c.decode(video=0)] == [(960, 540)] * 2


def test_pixel_intrinsics_of_the_first_frame_are_scaled_to_other_sizes_or_refused(cli, dashcam_root, tmp_path):
    # --intrinsics are pixel values: for a folder of several sizes they belong to the first frame's size
    import cv2

    still = cv2.imread(str(dashcam_root / "udacity_lanelines_p1" / "test_images" / "solidWhiteCurve.jpg"))  # 960x540
    folder = tmp_path / "stills"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), still)
    cv2.imwrite(str(folder / "b.png"), cv2.resize(still, (640, 360), interpolation=cv2.INTER_AREA))
    K = "685.5,685.5,479.5,269.5"  # inside 960x540, outside 640x360 until scaled
    res = cli("run", folder, "--out", tmp_path / "run", "--intrinsics", K, "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr
    assert "frame b is 640x360 px, the first was 960x540 px: it gets the first frame's intrinsics scaled" in res.stderr
    a, b = lines(tmp_path / "run" / "frames.jsonl")
    alone = cli(
        "attitude", folder / "b.png", "--intrinsics", ",".join(str(v * 2 / 3) for v in (685.5, 685.5, 479.5, 269.5))
    )
    assert b["pitch_raw_deg"] == pytest.approx(json.loads(alone.stdout)["pitch_deg"], abs=1e-9)
    # the same scene: 1.6 deg apart (the estimator is not resolution-invariant); with the unscaled values, 8 deg
    assert abs(b["pitch_raw_deg"] - a["pitch_raw_deg"]) < 3.0
    assert "principal point" not in res.stderr  # the first frame's is inside; scaled, so is b's
    # another aspect ratio: the first frame's pixel intrinsics do not carry over; such frames are skipped, said once
    cv2.imwrite(str(folder / "c.png"), cv2.resize(still, (500, 500), interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(folder / "d.png"), still)
    res = cli("run", folder, "--out", tmp_path / "run2", "--intrinsics", K, "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr
    assert res.stderr.count("frame c is 500x500 px, another aspect ratio") == 1 and "skipped" in res.stderr
    assert [r["frame"] for r in lines(tmp_path / "run2" / "frames.jsonl")] == ["a", "b", "d"]
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["complete"] is True and summary["frames_read"] == 4 and summary["frames_processed"] == 3
    assert summary["frames_skipped_aspect_ratio"] == {"count": 1, "frames": ["c"]}  # nowhere before (s27)
    # a principal point outside the frames is warned of once
    one = tmp_path / "one"
    one.mkdir()
    cv2.imwrite(str(one / "a.png"), still)
    res = cli("run", one, "--out", tmp_path / "run3", "--intrinsics", "685.5,685.5,2000,269.5", "--quiet")
    assert res.returncode == 0 and res.stderr.count("principal point (2000, 269.5)") == 1, res.stderr


def test_a_selection_without_frames_warns_in_one_line(cli, dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    out = tmp_path / "run"
    res = cli("run", clip, "--out", out, "--fov-deg", "60", "--quiet", "--start", "500")
    assert res.returncode == 0, res.stderr
    assert res.stderr == (
        f"geomono: warning: {clip}: no frame processed: the selection (start 500, stride 1) holds none of its "
        "221 frames\n"
    )
    assert "0 frames" in res.stdout and (out / "frames.jsonl").read_text() == ""
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_processed"] == 0 and summary["frames_read"] == 221
    # a run that selects frames says nothing of the kind
    res = cli("run", clip, "--out", tmp_path / "some", "--fov-deg", "60", "--quiet", "--start", "220", "--no-overlay")
    assert res.returncode == 0 and res.stderr == "", res.stderr


def test_a_video_without_frames_is_an_error_and_an_overlay_in_out_is_not_its_input(cli, dashcam_root, tmp_path):
    # QA (session 27): a video stream with no frame exited 0, blaming the selection; a run of an earlier run's
    # overlay.mp4 into that run's folder removed its own input and wrote over it
    import cv2

    empty = tmp_path / "zero.avi"
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48)).release()
    res = cli("run", empty, "--out", tmp_path / "z", "--fov-deg", "60", "--quiet")
    assert res.returncode == 1 and res.stderr == f"geomono run: error: {empty}: the video stream holds no frames\n"
    out = tmp_path / "run"
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", out, "--fov-deg", "60", "--quiet", "--max-frames", "3")
    assert res.returncode == 0, res.stderr
    overlay = (out / "overlay.mp4").read_bytes()
    res = cli("run", out / "overlay.mp4", "--out", out, "--fov-deg", "60", "--quiet")
    assert res.returncode == 1 and "--out holds the input" in res.stderr and "would replace" in res.stderr
    assert (out / "overlay.mp4").read_bytes() == overlay
    assert cli("run", out / "overlay.mp4", "--out", tmp_path / "again", "--fov-deg", "60", "--quiet").returncode == 0


def test_a_folder_without_one_decodable_image_is_a_one_line_error(cli, tmp_path):
    # CONTRACTS.md: an unreadable input exits 1 (it exited 0 with a warning); the empty outputs are kept
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "a.png").write_bytes(b"not an image")
    (folder / "b.jpg").write_bytes(b"")
    out = tmp_path / "run"
    res = cli("run", folder, "--out", out, "--fov-deg", "60", "--quiet")
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert "every frame it tried to decode failed (2)" in res.stderr.strip().splitlines()[-1]
    assert "; the first: " in res.stderr and "a.png: cannot decode image" in res.stderr  # named (session 35)
    assert (out / "frames.jsonl").read_text() == ""
    assert json.loads((out / "summary.json").read_text())["frames_processed"] == 0


def test_run_on_a_kitti_root_reads_image_2_and_its_shared_calib(cli, tmp_path):
    # a synth root holds preview.png and attitude.csv beside image_2/ and calib/: run read only the preview,
    # with an assumed camera; now the frames of image_2/ with the calib that all of them share
    from geomono.kitti import read_calib, write_calib
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 3, seed=4, overwrite=True)
    assert (root / "preview.png").is_file()
    res = cli("run", root, "--out", tmp_path / "r", "--quiet", "--no-overlay")
    assert res.returncode == 0 and "warning" not in res.stderr, res.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["frames_processed"] == 3
    assert summary["intrinsics"]["source"] == f"from {root / 'calib' / '000000.txt'}"
    assert [r["frame"] for r in read_records(tmp_path / "r" / "frames.jsonl")] == ["000000", "000001", "000002"]
    # calib files that differ (a KITTI object root mixes recording days): each frame gets its own, as in
    # geomono attitude (QA, session 25: none was used, a 70-deg camera assumed, pitch 1.4 deg off on KITTI)
    calib = read_calib(root / "calib" / "000002.txt")
    P2 = calib["P2"].reshape(3, 4).copy()
    P2[:2] *= 1.1  # another focal length
    calib["P2"] = P2.ravel()
    write_calib(root / "calib" / "000002.txt", calib)
    (root / "calib" / "README.txt").write_text("not a calib")  # no frame of that stem: not read
    res = cli("run", root, "--out", tmp_path / "r2", "--quiet", "--no-overlay")
    assert res.returncode == 0 and "the frames' calib files differ: each frame gets its own camera" in res.stderr
    assert json.loads((tmp_path / "r2" / "summary.json").read_text())["intrinsics"]["assumed"] is False
    # summary.json records the first frame's camera and counts the cameras used (two here; one above)
    assert json.loads((tmp_path / "r2" / "summary.json").read_text())["cameras_used"] == 2
    assert summary["cameras_used"] == 1
    # of the frames this session processed: a resume that adds none counts none (QA, session 29: the stored frames
    # it reads again counted)
    res = cli("run", root, "--out", tmp_path / "r2", "--quiet", "--no-overlay", "--resume")
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "r2" / "summary.json").read_text())["cameras_used"] is None
    res = cli("attitude", root, "--out", tmp_path / "a.jsonl")
    assert res.returncode == 0, res.stderr
    single = read_records(tmp_path / "a.jsonl")
    ran = read_records(tmp_path / "r2" / "frames.jsonl")
    assert [r["pitch_raw_deg"] for r in ran] == [r["pitch_deg"] for r in single]
    # run.json and summary.json record the first processed frame's camera (with --start 2 they gave
    # calib 000000's, which no frame used)
    res = cli("run", root, "--out", tmp_path / "r5", "--quiet", "--no-overlay", "--start", "2")
    assert res.returncode == 0, res.stderr
    for name in ("run.json", "summary.json"):
        record = json.loads((tmp_path / "r5" / name).read_text())
        camera = record.get("camera") or record["intrinsics"]
        assert camera["source"] == f"from {root / 'calib' / '000002.txt'}"
        assert camera["fx_px"] == pytest.approx(P2[0, 0])
    # an unreadable one is a one-line error, as in geomono attitude, before any output
    (root / "calib" / "000001.txt").write_text("P2: 1 2\n")
    res = cli("run", root, "--out", tmp_path / "r4", "--quiet", "--no-overlay")
    assert res.returncode == 1 and res.stderr.count("\n") == 1 and "000001.txt" in res.stderr, res.stderr
    assert not (tmp_path / "r4" / "frames.jsonl").exists()
    # ... but only that of a frame the selection takes (a frame left out stopped the run)
    for selection in (["--start", "2"], ["--max-frames", "1"], ["--stride", "2"]):
        out = tmp_path / f"r6{selection[0]}"
        res = cli("run", root, "--out", out, "--quiet", "--no-overlay", *selection)
        assert res.returncode == 0 and "000001" not in res.stderr, (selection, res.stderr)
        assert [r["frame"] for r in read_records(out / "frames.jsonl")] != []
    # a camera given on the command line: the per-frame files are not read (frame 1's bad one is no error), and
    # that they are replaced is said, once (session 31; before, nothing was said of them)
    res = cli("run", root, "--out", tmp_path / "r3", "--quiet", "--no-overlay", "--fov-deg", "60")
    assert res.returncode == 0 and res.stderr == (
        "geomono: warning: --fov-deg 60 gives the camera of every frame: the frames' own calib files "
        f"({root / 'calib'}) are not read\n"
    ), res.stderr


def test_a_kitti_roots_calibs_are_read_for_the_frames_selected_and_numbered_as_the_source_numbers_them(cli, tmp_path):
    # QA (session 26): the selection was taken by position, but a root with times.txt numbers its frames by
    # file number; a calib that parses but is no camera, outside the selection, stopped the run
    from geomono.kitti import read_calib, write_calib
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 4, seed=4, overwrite=True)
    (root / "times.txt").write_text("".join(f"{i / 10:.6e}\n" for i in range(4)))
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("label_level", "txt")):
        (root / sub / f"000001.{ext}").unlink()  # a sparse sequence: frames 0, 2 and 3
    (root / "calib" / "000003.txt").write_text("P2: 1 2\n")
    res = cli("run", root, "--out", tmp_path / "a", "--quiet", "--no-overlay", "--start", "2", "--max-frames", "1")
    assert res.returncode == 0, res.stderr
    assert [r["frame"] for r in read_records(tmp_path / "a" / "frames.jsonl")] == ["000002"]
    res = cli("run", root, "--out", tmp_path / "b", "--quiet", "--no-overlay", "--start", "3")
    assert res.returncode == 1 and "000003.txt:1: P2 has 2 values" in res.stderr and res.stderr.count("\n") == 1
    # frame 3 another camera, frame 0 none at all (fx 0.5 px): neither is read for frames 2
    calib = read_calib(root / "calib" / "000002.txt")
    other = dict(calib, P2=calib["P2"] * np.r_[[1.1] * 8, [1.0] * 4])
    write_calib(root / "calib" / "000003.txt", other)
    absurd = calib["P2"].copy()
    absurd[[0, 5]] = 0.5
    write_calib(root / "calib" / "000000.txt", dict(calib, P2=absurd))
    res = cli("run", root, "--out", tmp_path / "c", "--quiet", "--no-overlay", "--start", "2", "--stride", "2")
    assert res.returncode == 0 and "differ" not in res.stderr, res.stderr  # (frame 3 is not in the selection)
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["intrinsics"]["source"] == f"from {root / 'calib' / '000002.txt'}"
    res = cli("run", root, "--out", tmp_path / "d", "--quiet", "--no-overlay")
    text = (root / "calib" / "000000.txt").read_text().splitlines()
    line = next(k for k, row in enumerate(text, start=1) if row.startswith("P2:"))  # the error names the P2 line
    assert res.returncode == 1 and f"000000.txt:{line}: intrinsics: fx=0.5 px is no pinhole camera's" in res.stderr
    assert not (tmp_path / "d" / "frames.jsonl").exists()


def test_a_frame_reached_past_max_frames_gets_its_own_calib(cli, tmp_path):
    # QA (session 26): an undecodable selected image makes the run read one frame further; that frame's calib,
    # another camera, was not read, and the frame ran with the first frame's camera (pitch 1.9 deg off)
    from geomono.kitti import read_calib, write_calib
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 3, seed=4, overwrite=True)
    calib = read_calib(root / "calib" / "000002.txt")
    write_calib(root / "calib" / "000002.txt", dict(calib, P2=calib["P2"] * np.r_[[1.1] * 8, [1.0] * 4]))
    (root / "image_2" / "000001.png").write_bytes(b"not a png")
    res = cli("run", root, "--out", tmp_path / "r", "--quiet", "--no-overlay", "--max-frames", "2")
    assert res.returncode == 1 and "could not be read" in res.stderr, res.stderr
    ran = {r["frame"]: r for r in read_records(tmp_path / "r" / "frames.jsonl")}
    assert sorted(ran) == ["000000", "000002"]
    res = cli("attitude", root / "image_2" / "000002.png", "--calib", root / "calib" / "000002.txt")
    assert ran["000002"]["pitch_raw_deg"] == json.loads(res.stdout)["pitch_deg"]


def test_a_frame_reached_past_max_frames_with_a_bad_calib_is_skipped_and_named(cli, tmp_path):
    # (listed as not done in earlier sessions' notes): that frame's calib stopped the run there, without a
    # summary.json, and the error named the calib only, not the image whose failure made the run read that frame
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 4, seed=4, overwrite=True)
    (root / "image_2" / "000001.png").write_bytes(b"not a png")
    (root / "calib" / "000002.txt").write_text("P2: 1 2 3\n")
    res = cli("run", root, "--out", tmp_path / "r", "--quiet", "--no-overlay", "--max-frames", "2")
    assert res.returncode == 1 and res.stderr.count("\n") == 1, res.stderr
    assert "000001.png: cannot decode" in res.stderr and "frame 000002: " in res.stderr
    assert "000002.txt:1: P2 has 3 values" in res.stderr
    # the skipped frame counts in --max-frames, as the undecodable one does not: the run read frames 0-2
    assert [r["frame"] for r in read_records(tmp_path / "r" / "frames.jsonl")] == ["000000"]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["frames_skipped_calib"]["frames"] == ["000002"] and summary["frames_processed"] == 1


def test_run_json_records_the_detector_and_resume_refuses_another(cli, dashcam_root, tmp_path):
    clip = dashcam_root.joinpath(*CLIP)
    out = tmp_path / "run"
    args = ["--out", out, "--max-frames", "2", "--fov-deg", "60", "--quiet", "--no-overlay", "--detect"]
    res = cli("run", clip, *args)
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "run.json").read_text())["detector"] == {"weights": "shipped", "flip_test": False}
    (out / "frames.jsonl").write_text((out / "frames.jsonl").read_text().splitlines(True)[0])
    res = cli("run", clip, *args, "--flip-test", "--resume")
    assert res.returncode == 1 and res.stderr.count("\n") == 1, res.stderr
    assert f"{out}: cannot resume: the stored run has a different detector" in res.stderr
    assert res.stderr.endswith("different detector (flip_test: False vs True)\n")
    assert len(read_records(out / "frames.jsonl")) == 1


def test_fused_records_take_yaw_only_from_an_input_the_fusion_used(monkeypatch):
    # the classical yaw was taken even where the gate had rejected the classical estimate
    import geomono.cli.run as run_cli
    from geomono.camera import Intrinsics
    from geomono.rotation import horizon_from_angles

    def att(pitch_deg, yaw_deg, std_deg):
        std = math.radians(std_deg)
        return Attitude(math.radians(pitch_deg), 0.0, math.radians(yaw_deg), std, std, valid=True)

    class Learned:
        def estimate(self, image, intr):
            return att(1.0, -2.0, 0.2)

    monkeypatch.setattr(run_cli, "learned_estimator", lambda *a, **k: Learned())
    intr = Intrinsics.from_fov(60.0, 640, 480)
    # agreeing and confident: the classical yaw; wild and less confident, so the fusion inflates its pitch's variance
    # onto the gate (an outlier of it): the learned one
    for classical, yaw in ((att(1.05, 3.0, 0.05), 3.0), (att(30.0, 3.0, 1.0), -2.0)):
        fused = run_cli.LearnedOrFusedEstimator("fused", lambda image, i, c=classical: c)(None, intr)
        assert math.degrees(fused.yaw_rad) == pytest.approx(yaw), fused.extra
        np.testing.assert_allclose(fused.horizon, horizon_from_angles(fused.pitch_rad, fused.roll_rad, intr.K))
    # each input refused one angle (the learned one sure of its roll, the classical one of its pitch): the yaw
    # goes with the pitch used, the classical one's (review, session 28: it was lost, and the record had no VP)
    d = math.radians
    sure_roll = Attitude(0.0, d(5.0), d(-2.0), d(0.5), d(0.06), valid=True)
    sure_pitch = Attitude(d(3.0), 0.0, d(3.0), d(0.05), d(1.0), valid=True)

    class SureRoll:
        def estimate(self, image, intr):
            return sure_roll

    monkeypatch.setattr(run_cli, "learned_estimator", lambda *a, **k: SureRoll())
    fused = run_cli.LearnedOrFusedEstimator("fused", lambda image, i: sure_pitch)(None, intr)
    assert fused.extra["inputs"] == ["used", "used"]
    assert fused.extra["inflated_std"][0].keys() == {"pitch"} and fused.extra["inflated_std"][1].keys() == {"roll"}
    assert math.degrees(fused.yaw_rad) == pytest.approx(3.0) and fused.vp_forward is not None
    # the classical pitch an outlier (inflated), the learned one's taken: the learned yaw, not the classical one
    wild = Attitude(d(9.0), 0.0, d(3.0), d(1.0), d(1.0), valid=True)
    fused = run_cli.LearnedOrFusedEstimator("fused", lambda image, i: wild)(None, intr)
    assert "pitch" in fused.extra["inflated_std"][1] and math.degrees(fused.yaw_rad) == pytest.approx(-2.0)
    # QA (session 36): the fused record lost its inputs' warnings (a saturated learned reading, a weakly observed
    # classical roll) and the classical roll_source and observed_directions
    edge = dataclasses.replace(
        att(1.0, -2.0, 0.2), reason="roll -5.2 deg: at the edge", extra={"at_range_edge": ("roll",)}
    )
    weak = dataclasses.replace(
        att(1.05, 3.0, 0.3), reason="roll weakly observed", extra={"observed": ["lateral"], "roll_source": "horizontal"}
    )

    class Edge:
        def estimate(self, image, intr):
            return edge

    monkeypatch.setattr(run_cli, "learned_estimator", lambda *a, **k: Edge())
    fused = run_cli.LearnedOrFusedEstimator("fused", lambda image, i: weak)(None, intr)
    assert fused.reason == "learned: roll -5.2 deg: at the edge; classical: roll weakly observed"
    assert fused.extra["roll_source"] == "horizontal" and fused.extra["observed"] == ["lateral"]


def test_run_detects_in_the_labels_frame_of_a_kitti_camera(kitti_object_root):
    # QA (session 13): `run --detect` decoded and rotated boxes as if camera 2 were the labels' origin, 6 cm off
    # `geomono detect` in x; a camera from a KITTI calib now carries K^-1 P2[:, 3] to the detector and the pipeline
    from geomono.kitti import calib_camera_offset_m
    from geomono.runner import _detect

    calib = kitti_object_root / "calib" / "000001.txt"
    camera = CameraSpec(calib=str(calib))(1242, 375)
    np.testing.assert_allclose(camera.t_cam_m, calib_camera_offset_m(calib))
    assert abs(camera.t_cam_m[0] - 0.06) < 0.01
    assert CameraSpec(fov_deg=60.0)(1242, 375).t_cam_m is None
    assert CameraSpec(intrinsics="700,700,600,180")(1242, 375, calib).t_cam_m is None  # the flag gives the camera
    assert CameraSpec()(1242, 375, calib).t_cam_m is not None  # the source's own calib does

    seen = []

    class Boxes:
        def __call__(self, image, intr):
            return []

        def for_camera(self, t_cam_m):
            seen.append(t_cam_m)
            return self

    class Level:
        valid, pitch_rad, roll_rad = True, 0.01, 0.0

    objects, how = _detect(Boxes(), np.zeros((375, 1242, 3), np.uint8), camera, Level())
    assert objects == [] and how == "level->cam" and seen[0] is camera.t_cam_m


def test_a_rerun_with_a_bad_camera_flag_keeps_the_earlier_run(cli, dashcam_root, tmp_path):
    # the flag was checked at the first frame, after frames.jsonl had been emptied and run.json rewritten
    out = tmp_path / "run"
    args = ["--out", out, "--max-frames", "2", "--fov-deg", "60", "--quiet", "--no-overlay"]
    assert cli("run", dashcam_root.joinpath(*CLIP), *args).returncode == 0
    before = {name: (out / name).read_bytes() for name in ("frames.jsonl", "run.json", "summary.json")}
    res = cli("run", dashcam_root.joinpath(*CLIP), "--out", out, "--intrinsics", "1,2,3", "--quiet")
    assert res.returncode == 1 and "expected 'fx,fy,cx,cy'" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert {name: (out / name).read_bytes() for name in before} == before


def test_a_worker_that_dies_is_one_line_per_video_not_a_traceback(dashcam_root, tmp_path, monkeypatch, capsys):
    # a worker killed (the out-of-memory killer, say) raised BrokenProcessPool from the pool: a traceback, and
    # the other videos' results unreported
    import multiprocessing

    import geomono.cli.run as run_cli
    from geomono.cli import main

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("needs the fork start method to hand the workers the patched function")
    monkeypatch.setattr(run_cli, "_worker", _dying_worker)
    clip = dashcam_root.joinpath(*CLIP)
    code = main(["run", str(clip), str(clip), "--out", str(tmp_path / "runs"), "--workers", "2", "--fov-deg", "60"])
    out, err = capsys.readouterr()
    assert code == 1 and "Traceback" not in err and "2 of 2 videos failed" in err
    assert out.count("its worker process died") == 2


def _dying_worker(job):
    """A worker that dies as the out-of-memory killer would have it (module level: the pool pickles it)."""
    import os

    os._exit(9)


def test_a_rerun_without_resume_leaves_nothing_of_the_earlier_run(dashcam_root, tmp_path):
    # its overlay and plot stayed where the new run wrote none, and its labels of frames the new run did not reach
    clip = dashcam_root.joinpath(*CLIP)

    def detector(image, intr):
        return []

    run_video(clip, tmp_path, CameraSpec(), RunOptions(max_frames=3, progress=False), estimator=fake_estimator)
    (tmp_path / "labels").mkdir(exist_ok=True)
    (tmp_path / "labels" / "000002.txt").write_text("")
    assert (tmp_path / "overlay.mp4").is_file() and (tmp_path / "attitude.png").is_file()
    options = RunOptions(max_frames=1, progress=False, overlay=False, plot=False)
    run_video(clip, tmp_path, CameraSpec(), options, estimator=fake_estimator, detector=detector)
    assert not (tmp_path / "overlay.mp4").exists() and not (tmp_path / "attitude.png").exists()
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == ["000000.txt"]
    assert len(read_records(tmp_path / "frames.jsonl")) == 1


def test_resume_refuses_stored_frames_without_their_run_json(dashcam_root, tmp_path):
    # there was nothing to check them against, and the new run's frames were appended to them
    clip = dashcam_root.joinpath(*CLIP)
    run_video(
        clip, tmp_path, CameraSpec(), RunOptions(max_frames=2, progress=False, overlay=False), estimator=fake_estimator
    )
    (tmp_path / "run.json").unlink()
    with pytest.raises(InputError, match="no run.json beside it"):
        options = RunOptions(max_frames=4, stride=2, progress=False, overlay=False, resume=True)
        run_video(clip, tmp_path, CameraSpec(), options, estimator=fake_estimator)
    assert len(read_records(tmp_path / "frames.jsonl")) == 2


def _image_folder(path: Path, n: int) -> Path:
    import cv2

    path.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(path / f"{i:06d}.png"), np.full((60, 80, 3), 60 + 7 * i, np.uint8))
    return path


def test_an_unreadable_input_leaves_an_earlier_run_and_an_undecodable_image_is_an_error(tmp_path):
    # QA (session 25): a video none of whose frames decodes removed the finished run in --out, then exited 1; a
    # folder with one undecodable image exited 0 (attitude, detect and perturb exit 1)
    folder = _image_folder(tmp_path / "frames", 4)
    out = tmp_path / "run"
    cam = CameraSpec(fov_deg=60.0)
    run_video(folder, out, cam, RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    from geomono.video import VideoWriter

    bad = tmp_path / "bad.mp4"
    rng = np.random.default_rng(0)
    with VideoWriter(bad, 10) as w:
        for _ in range(6):
            w.write(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    data = bytearray(bad.read_bytes())
    at = data.find(b"mdat")
    size = int.from_bytes(data[at - 4 : at], "big")
    data[at + 4 : at - 4 + size] = rng.integers(0, 255, size - 8, dtype=np.uint8).tobytes()  # every packet
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError, match="every frame it tried to decode failed"):
        run_video(bad, out, cam, RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    (folder / "000002.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match=r"1 image\(s\) could not be read .*000002.png"):
        run_video(folder, tmp_path / "run2", cam, RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    assert [r["index"] for r in read_records(tmp_path / "run2" / "frames.jsonl")] == [0, 1, 3]
    # a resume of it, still undecodable: the same error, the same frames (the stored run's failure is said again)
    resume = RunOptions(overlay=False, plot=False, resume=True)
    with pytest.raises(InputError, match=r"1 image\(s\) could not be read .*000002.png"):
        run_video(folder, tmp_path / "run2", cam, resume, estimator=fake_estimator)
    # mended, a resume cannot go back to it (the filter has passed it): it says so and exits 1 (a crash-safety
    # audit, session 34: it read "5 frames, valid 100 %", exit 0, the frame silently never processed)
    import shutil

    shutil.copy(folder / "000001.png", folder / "000002.png")
    with pytest.raises(
        InputError,
        match=r"1 frame\(s\) that the stored run left out \(it could not read them\) are readable now \(000002\).*"
        r"run again without --resume",
    ):
        run_video(folder, tmp_path / "run2", cam, resume, estimator=fake_estimator)
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["frames_not_resumed"] == {"count": 1, "frames": ["000002"]}
    assert [r["index"] for r in read_records(tmp_path / "run2" / "frames.jsonl")] == [0, 1, 3]
    run_video(folder, tmp_path / "run2", cam, RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    assert [r["index"] for r in read_records(tmp_path / "run2" / "frames.jsonl")] == [0, 1, 2, 3]  # run again


@pytest.mark.parametrize(
    "line, why",
    [
        ('{"index": 2}', "t_s None"),
        ('{"index": "x", "t_s": 0.1}', "index 'x'"),
        ('{"index": 1, "t_s": 0.1}', "index 1 after 1"),
        ('{"index": 2, "t_s": 0.2, "pitch_raw_deg": "a"}', "pitch_raw_deg 'a'"),
    ],
)
def test_a_resume_refuses_records_it_cannot_read_in_one_line(tmp_path, line, why):
    # QA (session 25): valid JSON that is no full record gave KeyError / TypeError tracebacks; two runs into one
    # folder interleaved their records, and a resume took the duplicates
    folder = _image_folder(tmp_path / "frames", 4)
    out = tmp_path / "run"
    opts = RunOptions(overlay=False, plot=False)
    run_video(folder, out, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    kept = (out / "frames.jsonl").read_text().splitlines(True)[:2]
    (out / "frames.jsonl").write_text("".join(kept) + line + "\n")
    resume = RunOptions(overlay=False, plot=False, resume=True)
    with pytest.raises(InputError, match=r"frames.jsonl:3: not a geomono run record \(" + why):
        run_video(folder, out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)


def test_out_in_the_image_folder_read_and_the_default_rate_on_resume(tmp_path):
    # QA (session 25): --out ROOT/image_2 was taken (the plot then read as a frame); a run at the default 10 fps
    # could not be resumed with --fps 10 ("fps: <none> vs 10.0")
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 2, seed=4, overwrite=True)
    with pytest.raises(InputError, match="--out is the folder of the input images"):
        run_video(root, root / "image_2", CameraSpec(fov_deg=60.0), RunOptions(plot=False), estimator=fake_estimator)
    folder = _image_folder(tmp_path / "frames", 3)
    out = tmp_path / "run"
    run_video(folder, out, CameraSpec(fov_deg=60.0), RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    (out / "frames.jsonl").write_text("".join((out / "frames.jsonl").read_text().splitlines(True)[:2]))
    again = RunOptions(overlay=False, plot=False, resume=True, folder_fps=10.0)
    done = run_video(folder, out, CameraSpec(fov_deg=60.0), again, estimator=fake_estimator)
    assert done.summary["resumed_from_frames"] == 2 and done.summary["frames_processed"] == 3


def test_a_resume_compares_the_cameras_offset_from_its_labels_frame(tmp_path):
    # QA (session 25): the same K without a KITTI calib's camera-2 offset resumed, and the boxes moved 6 cm
    from geomono.camera import Intrinsics
    from geomono.run_folder import RESUME_KEYS, camera_record, check_resume
    from geomono.runner import Camera

    intr = Intrinsics.from_K(np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1.0]]), 1242, 375)
    common = {key: None for key in RESUME_KEYS}
    with_offset = {**common, "camera": camera_record(Camera(intr, None, "calib", np.array([0.06, 0.0, 0.0])))}
    without = {**common, "camera": camera_record(Camera(intr, None, "--intrinsics", None))}
    with pytest.raises(InputError, match="camera offset 0.060,0.000,0.000 m"):
        check_resume(tmp_path, with_offset, without, ["camera"])


def test_a_resume_over_a_changed_folder_or_from_another_folder_and_a_second_writer(tmp_path, monkeypatch):
    # QA (session 25): an image added to the folder shifted every index (one frame ran twice, one never); the
    # input was compared as typed, so a resume from another folder with the same relative name appended another
    # video's frames; a second run into a folder being written interleaved its records
    import shutil

    from geomono.runner import lock_run_folder

    folder = _image_folder(tmp_path / "frames", 4)
    out = tmp_path / "run"
    opts = RunOptions(overlay=False, plot=False)
    run_video(folder, out, CameraSpec(fov_deg=60.0), opts, estimator=fake_estimator)
    (out / "frames.jsonl").write_text("".join((out / "frames.jsonl").read_text().splitlines(True)[:2]))
    resume = RunOptions(overlay=False, plot=False, resume=True)
    shutil.copy(folder / "000000.png", folder / "00.png")  # sorts first
    with pytest.raises(InputError, match="the input folder changed since the stored run"):
        run_video(folder, out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)
    (folder / "00.png").unlink()
    other = _image_folder(tmp_path / "elsewhere" / "frames", 4)
    monkeypatch.chdir(other.parent)
    with pytest.raises(InputError, match="different input"):
        run_video("frames", out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)
    monkeypatch.chdir(tmp_path)
    held = lock_run_folder(out)
    try:
        with pytest.raises(InputError, match="another geomono run is writing this folder"):
            run_video("frames", out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)
    finally:
        os.close(held)
    done = run_video("frames", out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)
    assert done.summary["resumed_from_frames"] == 2 and done.summary["frames_processed"] == 4


def test_a_folder_of_videos_and_images_is_refused(tmp_path):
    # QA (session 25): a dashcam card's clips with a thumbnail ran the thumbnail as the one "video"
    import cv2

    from geomono.cli.run import expand_videos

    cv2.imwrite(str(tmp_path / "clip1.jpg"), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "clip1.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="holds 1 video"):
        expand_videos([str(tmp_path)])


def test_a_worker_whose_main_process_is_gone_interrupts_its_video_and_exits(tmp_path):
    # QA (session 25): after kill -9 of a --workers run, its workers wrote on, then idled for ever. The watcher,
    # given a parent that is not its process's (as when the main process is gone), interrupts the video it runs
    # (a SIGINT, as Ctrl-C) and then exits; in a subprocess, its main thread in a video
    script = (
        "import signal, sys, time\n"
        "import geomono.cli.run as r\n"
        "signal.signal(signal.SIGINT, r._worker_signal)\n"
        "import threading\n"
        "r._in_video = True\n"
        "try:\n"
        "    threading.Thread(target=r._watch_parent, args=(-1, 0.01, 30.0), daemon=True).start()\n"
        "    time.sleep(30)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', flush=True)\n"
        "    r._in_video = False\n"
        "    time.sleep(30)\n"
        "print('not ended')\n"
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert res.stdout.split() == ["interrupted"] and res.returncode == 1


def test_a_run_json_of_an_older_geomono_is_said_to_be_one(tmp_path):
    # QA (session 25): a run stopped before session 25 was refused as "different selection (fps: <none> vs 10.0)"
    # or with "fx=None ... NonexNone"; the default rate is read as such, an old camera record is said to be old
    folder = _image_folder(tmp_path / "frames", 3)
    out = tmp_path / "run"
    run_video(folder, out, CameraSpec(fov_deg=60.0), RunOptions(overlay=False, plot=False), estimator=fake_estimator)
    (out / "frames.jsonl").write_text("".join((out / "frames.jsonl").read_text().splitlines(True)[:2]))
    info = json.loads((out / "run.json").read_text())
    del info["selection"]["fps"]
    info["camera"] = {k.removesuffix("_px"): v for k, v in info["camera"].items() if k != "t_cam_m"}
    (out / "run.json").write_text(json.dumps(info))
    resume = RunOptions(overlay=False, plot=False, resume=True)
    with pytest.raises(InputError, match="written by an older geomono .*no fx_px or t_cam_m"):
        run_video(folder, out, CameraSpec(fov_deg=60.0), resume, estimator=fake_estimator)


def test_the_progress_bar_ends_at_the_frames_the_source_gave(tmp_path, capsys):
    # a count announced before decoding (a folder's images, a variable-rate mkv's duration) can be more than the
    # frames that decode: the bar stopped at 5/6 and looked like a run cut short
    import cv2

    folder = tmp_path / "stills"
    folder.mkdir()
    for k in range(6):
        cv2.imwrite(str(folder / f"{k:03d}.png"), np.full((48, 64, 3), 30 * k + 8, np.uint8))
    (folder / "003.png").write_bytes(b"broken")
    with pytest.raises(InputError, match="1 image"):
        run_video(folder, tmp_path / "r", CameraSpec(fov_deg=60.0), RunOptions(overlay=False), estimator=fake_estimator)
    assert len(read_records(tmp_path / "r" / "frames.jsonl")) == 5
    bar = capsys.readouterr().err.split("\r")[-1]
    assert "5/5" in bar and "/6" not in bar, bar


def test_flags_that_would_do_nothing_in_a_run_are_refused(cli, dashcam_root, tmp_path):
    # QA (session 29): --overlay-width with --no-overlay, and --workers 2 with one video, exited 0 without a word
    clip = dashcam_root.joinpath(*CLIP)
    for args, message in (
        (["--no-overlay", "--overlay-width", "200"], "--overlay-width is an option of the overlay"),
        (["--workers", "2"], "--workers 2 runs several videos at once; one VIDEO was given"),
    ):
        res = cli("run", clip, "--out", tmp_path / "r", "--fov-deg", "60", "--max-frames", "2", *args)
        assert res.returncode == 1 and message in res.stderr and res.stderr.count("\n") == 1, res.stderr
        assert not (tmp_path / "r").exists()


def test_a_calib_that_names_its_size_skips_the_frames_of_another_aspect_ratio(cli, dashcam_root, tmp_path):
    # QA (session 29): in a folder of several sizes, such a --calib stopped the run at the first 400x400 frame,
    # without a summary.json (--intrinsics skipped those frames and counted them, as the README says)
    import cv2

    from geomono.kitti import write_calib

    still = cv2.imread(str(dashcam_root / "udacity_advanced_lane_lines" / "test_images" / "test4.jpg"))
    folder = tmp_path / "mixed"
    folder.mkdir()
    for k, size in enumerate([(640, 360), (400, 400), (640, 360), (400, 400), (1280, 720)]):
        cv2.imwrite(str(folder / f"{k:02d}.png"), cv2.resize(still, size, interpolation=cv2.INTER_AREA))
    K = np.array([[1156.0, 0.0, 671.0], [0.0, 1154.0, 389.0], [0.0, 0.0, 1.0]])
    write_calib(tmp_path / "cam.txt", {"P2": np.hstack([K, np.zeros((3, 1))]), "image_size": np.array([1280, 720])})
    res = cli("run", folder, "--out", tmp_path / "r", "--calib", tmp_path / "cam.txt", "--fast", "--no-overlay")
    assert res.returncode == 0 and "frames of that size are skipped" in res.stderr, res.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["frames_skipped_aspect_ratio"] == {"count": 2, "frames": ["01", "03"]}
    assert [r["frame"] for r in lines(tmp_path / "r" / "frames.jsonl")] == ["00", "02", "04"]


def test_a_ctrl_c_in_the_redraw_of_a_resume_leaves_the_finished_run_as_it_was(dashcam_root, tmp_path, monkeypatch):
    # QA (session 29): a resume of a finished run reopened overlay.mp4 and redrew its frames; a Ctrl-C in the redraw
    # left 37 of its 200 frames, and summary.json said "interrupted", "incomplete" for a run whose frames were all
    from geomono.background import OverlayWriter

    clip = dashcam_root.joinpath(*CLIP)
    out = tmp_path / "run"
    run_video(clip, out, CameraSpec(fov_deg=70.0), RunOptions(max_frames=20, progress=False), estimator=fake_estimator)
    summary, plot = (out / "summary.json").read_bytes(), (out / "attitude.png").read_bytes()
    calls = []
    real = OverlayWriter.write

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(OverlayWriter, "write", interrupted)
    again = RunOptions(max_frames=20, progress=False, resume=True)
    res = run_video(clip, out, CameraSpec(fov_deg=70.0), again, estimator=fake_estimator)
    assert res.interrupted
    with av.open(str(out / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 20
    assert (out / "summary.json").read_bytes() == summary and (out / "attitude.png").read_bytes() == plot
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    # (a resume that adds frames replaces the overlay with the redrawn one:
    # test_ctrl_c_leaves_valid_outputs_and_resume_equals_an_uninterrupted_run)


def test_run_says_a_flag_over_a_roots_own_calibs_once(cli, tmp_path):
    # as attitude, detect and calibrate say it (the review of session 31: run read none and said nothing)
    from geomono.synth import write_dataset

    root = tmp_path / "root"
    write_dataset(root, 2, seed=4, sequence=True, overwrite=True, preview=False)  # (a drive: its video too)
    res = cli("run", root, "--out", tmp_path / "a", "--quiet", "--no-overlay", "--fov-deg", "60")
    assert res.returncode == 0, res.stderr
    said = [line for line in res.stderr.splitlines() if "are not read" in line]
    assert said == [
        "geomono: warning: --fov-deg 60 gives the camera of every frame: the frames' own calib files "
        f"({root / 'calib'}) are not read"
    ], res.stderr
    # the frames' own camera given as --calib (a copy of their shared file) replaces nothing
    (tmp_path / "copy.txt").write_bytes((root / "calib" / "000001.txt").read_bytes())
    res = cli("run", root, "--out", tmp_path / "b", "--quiet", "--no-overlay", "--calib", tmp_path / "copy.txt")
    assert res.returncode == 0 and "are not read" not in res.stderr, res.stderr
    # a video has no calib files of its own
    res = cli("run", root / "video.mp4", "--out", tmp_path / "c", "--quiet", "--no-overlay", "--fov-deg", "60")
    assert res.returncode == 0 and "are not read" not in res.stderr, res.stderr


def test_an_image_that_cannot_be_read_is_bad_input_like_one_that_does_not_decode(tmp_path, monkeypatch):
    # a crash-safety audit (session 34): a folder run stopped at an image without read permission ("[Errno 13]
    # Permission denied", no summary.json, the later frames never processed); now it is one of the frames that
    # could not be read, the others written. (Simulated: as root, chmod 000 does not stop a read.)
    import numpy as np

    from geomono.errors import ImageReadError
    from geomono.images import read_image

    folder = _image_folder(tmp_path / "frames", 4)
    locked = folder / "000002.png"
    real = np.fromfile

    def fromfile(path, *args, **kwargs):
        if str(path) == str(locked):
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, *args, **kwargs)

    monkeypatch.setattr(np, "fromfile", fromfile)
    with pytest.raises(ImageReadError, match="000002.png: cannot read image \\(Permission denied\\)"):
        read_image(locked)
    out = tmp_path / "run"
    with pytest.raises(InputError, match=r"1 image\(s\) could not be read .*000002.png: cannot read image"):
        run_video(
            folder, out, CameraSpec(fov_deg=60.0), RunOptions(overlay=False, plot=False), estimator=fake_estimator
        )
    assert [r["index"] for r in read_records(out / "frames.jsonl")] == [0, 1, 3]
    assert json.loads((out / "summary.json").read_text())["frames_failed_decode"] == 1


def test_out_in_the_input_frames_folder_or_its_kitti_root_is_refused(cli, tmp_path):
    # QA (session 36): `run sc/image_2 --out sc` wrote frames.jsonl and overlay.mp4 into the root (whose next run
    # was refused as a folder of videos and images), `run sc --out sc/label_2` its outputs among the labels
    from geomono.synth import write_dataset
    from geomono.synth.generate import SynthConfig

    root = tmp_path / "sc"
    write_dataset(root, 2, seed=5, cfg=SynthConfig(effects=False), overwrite=True, preview=False)
    plain = tmp_path / "frames"
    shutil.copytree(root / "image_2", plain)
    seq = tmp_path / "seq"  # a KITTI sequence folder: image_2/ and times.txt (a review found it let through)
    shutil.copytree(root / "image_2", seq / "image_2")
    (seq / "times.txt").write_text("0.0\n0.1\n")
    for video, out, needle in [
        (seq / "image_2", seq, "--out is the input root"),
        (root / "image_2", root, "--out is the input root"),
        (root, root / "label_2", "--out lies in the input folder"),
        (root, root / "image_2" / "x", "--out lies in the input folder"),
        (plain, plain, "--out lies in the input folder"),
    ]:
        before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
        res = cli("run", video, "--out", out, "--fov-deg", "60", "--quiet")
        assert res.returncode == 1 and needle in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    res = cli("run", root, "--out", root / "results", "--fov-deg", "60", "--quiet", "--no-overlay")
    assert res.returncode == 0, res.stderr  # a folder of its own beside the data folders is no input's
