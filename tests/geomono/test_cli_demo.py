import json

import numpy as np
import pytest


def test_demo_runs_end_to_end_and_scores_against_truth(cli, tmp_path):
    out = tmp_path / "demo"
    r = cli("demo", "--out", out, "--frames", "6")
    assert r.returncode == 0, r.stderr
    assert "Where to look" in r.stdout and "pitch error vs truth" in r.stdout
    assert "Car AP R40 moderate" in r.stdout  # detection ran with the shipped weights and was scored
    # and found the cars where they are (QA, session 30: boxes decoded a box height too high passed; here 2D 84.1,
    # 3D@0.7 32.2, 3D@0.5 67.0 with the shipped weights; with that bug 84.1 / 0.0 / 0.0)
    ap = r.stdout.split("Car AP R40 moderate:")[1].split("(")[0]
    ap2d, ap07, ap05 = (float(part.split()[-1]) for part in ap.split(","))
    assert ap2d > 60 and ap05 > 30 and ap07 > 10, ap
    assert len(list((out / "run" / "labels").glob("*.txt"))) == 6
    for name in ("overlay.mp4", "attitude.png", "frames.jsonl", "summary.json"):
        assert (out / "run" / name).is_file(), name
    # its own pictures, listed: the truth plot, and the most crowded frame's boxes beside a bird's-eye view
    import cv2

    for name in ("attitude_vs_truth.png", "detections.png"):
        assert str(out / name) in r.stdout, name
    plot = cv2.imread(str(out / "attitude_vs_truth.png"))
    assert plot is not None and plot.shape[1] > plot.shape[0] > 300
    picture = cv2.imread(str(out / "detections.png"))
    frame = cv2.imread(str(out / "drive" / "image_2" / "000000.png"))
    assert picture.shape[0] == frame.shape[0] and picture.shape[1] > frame.shape[1]
    stem = r.stdout.split("detections.png")[1].split("frame ")[1].split(":")[0]
    cars = {
        p.stem: sum(line.split()[0] == "Car" for line in p.read_text().splitlines())
        for p in (out / "drive" / "label_2").glob("*.txt")
    }
    assert cars[stem] == max(cars.values()) > 0
    assert not np.array_equal(picture[:, : frame.shape[1]], cv2.imread(str(out / "drive" / "image_2" / f"{stem}.png")))
    records = [json.loads(line) for line in (out / "run" / "frames.jsonl").read_text().splitlines()]
    assert len(records) == 6 and sum(r["valid"] for r in records) >= 4
    # The printed errors are those of the records against the drive's truth, at most a degree on this clean
    # drive, and the pitch follows the truth frame by frame (a level stub passed before).
    lines = [line for line in r.stdout.splitlines() if "error vs truth" in line]
    printed = {line.split()[0]: float(line.split("raw ")[1].split()[0]) for line in lines}
    truth = {}
    for row in (out / "drive" / "attitude.csv").read_text().splitlines()[1:]:
        frame, pitch, roll = row.split(",")[:3]
        truth[int(frame)] = (float(pitch), float(roll))
    for k, angle in enumerate(("pitch", "roll")):
        key = f"{angle}_raw_deg"
        errs = [abs(rec[key] - truth[rec["index"]][k]) for rec in records if rec.get(key) is not None]
        assert printed[angle] == pytest.approx(float(np.median(errs)), abs=1e-3)
        assert printed[angle] < 1.0
    # (Not "below a level camera's error": these 6 frames climb a steady 1.2-deg grade beside plumb walls,
    # whose vertical pulls the default path's pitch by about -0.3 deg, see BENCHMARKS "Curves and grades".)
    pairs = np.array([(rec["pitch_raw_deg"], truth[rec["index"]][0]) for rec in records if rec["valid"]])
    assert np.ptp(pairs[:, 1]) > 1.0 and np.corrcoef(pairs.T)[0, 1] > 0.8
    assert 0.6 < np.polyfit(pairs[:, 1], pairs[:, 0], 1)[0] < 1.4  # and with the truth's gain (0.91 here)


def test_demo_rejects_bad_frames(cli, tmp_path):
    r = cli("demo", "--out", tmp_path / "d", "--frames", "1")
    assert r.returncode == 1 and "frames" in r.stderr and "Traceback" not in r.stderr


def test_demo_refuses_a_folder_it_did_not_write_and_reuses_its_own(cli, tmp_path):
    # it once deleted a user's files: run/ was removed and drive/ overwritten whatever they held
    mine = tmp_path / "mine"
    (mine / "run").mkdir(parents=True)
    (mine / "run" / "important.txt").write_text("keep me")
    r = cli("demo", "--out", mine, "--frames", "2", "--no-detect")
    assert r.returncode == 1 and "is not a geomono demo folder" in r.stderr and "Traceback" not in r.stderr
    assert (mine / "run" / "important.txt").read_text() == "keep me"
    out = tmp_path / "demo"
    for _ in range(2):  # a second demo into its own folder replaces the first
        r = cli("demo", "--out", out, "--frames", "2", "--no-detect")
        assert r.returncode == 0, r.stderr
    assert len((out / "run" / "frames.jsonl").read_text().splitlines()) == 2
    (out / "detections.png").write_bytes(b"an earlier demo's, with detection")
    r = cli("demo", "--out", out, "--frames", "2", "--no-detect")
    assert r.returncode == 0 and not (out / "detections.png").exists()  # no boxes drawn: none left from before
    # a demo folder of an earlier version (no marker and no pictures: the demo's own layout then) is still the demo's
    for name in (".geomono-demo", "attitude_vs_truth.png"):
        (out / name).unlink()
    r = cli("demo", "--out", out, "--frames", "3", "--no-detect")
    assert r.returncode == 0 and len((out / "run" / "frames.jsonl").read_text().splitlines()) == 3, r.stderr


def test_demo_scores_a_drive_without_cars_in_one_line():
    # the scorer's own folders: an empty ground truth and no detections (it raised KeyError: 'Car')
    import tempfile
    from pathlib import Path

    from geomono.cli.demo import _detection_score

    with tempfile.TemporaryDirectory() as d:
        gt, det = Path(d) / "gt", Path(d) / "det"
        gt.mkdir()
        det.mkdir()
        (gt / "000000.txt").write_text("Pedestrian 0.00 0 0.0 10 10 40 80 1.7 0.6 0.8 1.0 1.6 10.0 0.0\n")
        (det / "000000.txt").write_text("")
        assert "no Car ground truth" in _detection_score(det, gt)


def test_a_users_folder_that_only_looks_like_an_old_demo_is_refused(tmp_path, capsys):
    # QA (session 25): a folder holding drive/ with a video.mp4 and an attitude.csv passed for a demo of before
    # the marker, and the demo emptied the user's drive/image_2
    from geomono.cli import main

    drive = tmp_path / "mine" / "drive"
    (drive / "image_2").mkdir(parents=True)
    (drive / "image_2" / "my_photo.png").write_bytes(b"mine")
    (drive / "video.mp4").write_bytes(b"")
    (drive / "attitude.csv").write_text("frame,pitch_deg,roll_deg\n")
    assert main(["demo", "--out", str(tmp_path / "mine")]) == 1
    assert "is not a geomono demo folder" in capsys.readouterr().err
    assert (drive / "image_2" / "my_photo.png").read_bytes() == b"mine"


def test_an_out_that_cannot_be_made_names_its_flag(cli, tmp_path):
    # QA (session 29): demo made --out without the check the other commands make: "[Errno 20] Not a directory"
    (tmp_path / "afile").write_text("")
    res = cli("demo", "--out", tmp_path / "afile" / "x")
    assert res.returncode == 1 and res.stderr.count("\n") == 1, res.stderr
    assert "--out cannot be made" in res.stderr and "is a file, not a folder" in res.stderr


def test_the_demos_pictures_get_the_drives_truth_and_only_the_boxes_scored_enough(tmp_path, monkeypatch):
    # the mutation audit of session 31: pitch and roll swapped in the truth, or every box drawn, passed
    import geomono.draw
    import geomono.run_folder
    from geomono.cli.demo import PICTURE_MIN_SCORE, _pictures
    from geomono.kitti import KittiObject, read_attitude_csv, read_labels, write_labels
    from geomono.synth import write_dataset

    out = tmp_path / "demo"
    drive, run_dir = out / "drive", out / "run"
    write_dataset(drive, 3, seed=7, sequence=True, overwrite=True, preview=False)
    (run_dir / "labels").mkdir(parents=True)
    records = [{"index": i, "t_s": 0.1 * i, "pitch_raw_deg": 0.0, "roll_raw_deg": 0.0} for i in range(3)]
    (run_dir / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    box = KittiObject("Car", 0.0, 0, 0.0, (100.0, 150.0, 200.0, 220.0), (1.5, 1.6, 3.9), (0.0, 1.65, 15.0), 0.0)
    for i in range(3):
        write_labels(run_dir / "labels" / f"{i:06d}.txt", [box.with_(score=0.05), box.with_(score=0.5)])
    seen = {}
    monkeypatch.setattr(
        geomono.run_folder, "plot_attitude_vs_truth", lambda recs, truth, path, title: seen.update(truth=truth)
    )

    def figure(image, intr, detections, ground_truth, cam_offset_m=None):
        seen.update(detections=detections, ground_truth=ground_truth)
        return image

    monkeypatch.setattr(geomono.draw, "detection_figure", figure)
    looks = _pictures(out, drive, run_dir, detected=True)
    truth = read_attitude_csv(drive / "attitude.csv")
    for k, angle in enumerate(("pitch", "roll")):
        np.testing.assert_allclose(seen["truth"][angle], [np.degrees(truth[f"{i:06d}"][k]) for i in range(3)])
    assert [d.score for d in seen["detections"]] == [0.5] and PICTURE_MIN_SCORE == 0.1
    cars = {i: sum(o.type == "Car" for o in read_labels(drive / "label_2" / f"{i:06d}.txt")) for i in range(3)}
    stem = f"{max(cars, key=lambda i: (cars[i], -i)):06d}"  # the most cars, the first of them
    assert seen["ground_truth"] == read_labels(drive / "label_2" / f"{stem}.txt")
    assert [p.name for p, _ in looks] == ["attitude_vs_truth.png", "detections.png"] and stem in looks[1][1]


def test_a_demo_stopped_by_sigterm_keeps_its_run_and_exits_143(tmp_path, monkeypatch, capsys):
    import os
    import signal
    import time
    import types

    import geomono.runner
    from geomono.cli import main

    def stopped_run(video, out_dir, camera_for, options, detector=None):  # run_video closes its outputs on it
        try:
            os.kill(os.getpid(), signal.SIGTERM)  # to the handler the command line installs
            time.sleep(5)
        except KeyboardInterrupt:
            return types.SimpleNamespace(interrupted=True)
        raise AssertionError("SIGTERM did not interrupt")

    monkeypatch.setattr(geomono.runner, "run_video", stopped_run)
    assert main(["demo", "--out", str(tmp_path / "d"), "--frames", "2", "--no-detect"]) == 143
    assert "geomono demo: interrupted; the outputs so far are in" in capsys.readouterr().err
