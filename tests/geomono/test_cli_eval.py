"""``geomono eval`` end to end: table, JSON layout, one-line errors with exit 1."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from geomono.cli import main
from geomono.kitti import KittiObject, read_labels, write_labels


class _Run:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


@pytest.fixture
def run(capsys):
    """``run(*args)``: ``geomono`` in this process (fast), with the exit code and captured output."""

    def _run(*args):
        code = main([str(a) for a in args])
        out = capsys.readouterr()
        return _Run(code, out.out, out.err)

    return _run


def _obj(k, f, type="Car", score=None):
    dims = (1.5, 1.6, 3.9) if type == "Car" else (1.7, 0.6, 0.8)
    return KittiObject(
        type=type,
        truncated=0.0,
        occluded=0,
        alpha=0.1 * k,
        bbox=(10 + 300 * k, 150, 90 + 300 * k, 210),
        dimensions=dims,
        location=(-12 + 8 * k, 1.6, 15 + f % 5),
        rotation_y=0.1 * k,
        score=score,
    )


@pytest.fixture
def folders(tmp_path):
    gt, det = tmp_path / "gt", tmp_path / "det"
    gt.mkdir()
    det.mkdir()
    for f in range(20):
        objs = [_obj(k, f) for k in range(3)] + [_obj(3, f, "Pedestrian")]
        write_labels(gt / f"{f:06d}.txt", objs + [KittiObject("DontCare", -1, -1, -10, (1000, 100, 1100, 200))])
        if f < 10:  # half the frames detected: Car R40 = 50 (recall 0.5 at precision 1)
            write_labels(det / f"{f:06d}.txt", [o.with_(score=0.9) for o in objs])
        else:
            write_labels(det / f"{f:06d}.txt", [])
    return gt, det


def test_eval_table_and_json(cli, folders, tmp_path):
    gt, det = folders
    out = tmp_path / "res" / "eval.json"
    r = cli("eval", "--gt", gt, "--det", det, "--json", out, "--r11-points", "11")
    assert r.returncode == 0, r.stderr
    assert "Car@0.5" in r.stdout and "Pedestrian@0.25" in r.stdout and "AP|R40" in r.stdout and "AP|R11" in r.stdout
    data = json.loads(out.read_text())
    assert list(data) == ["Car", "Car@0.5", "Pedestrian", "Pedestrian@0.25"]  # no Cyclist ground truth
    assert data["Car"]["iou"] == {"2d": 0.7, "bev": 0.7, "3d": 0.7}
    assert data["Car@0.5"]["iou"] == {"2d": 0.7, "bev": 0.5, "3d": 0.5}
    assert data["Pedestrian@0.25"]["iou"] == {"2d": 0.5, "bev": 0.25, "3d": 0.25}
    for key in data:
        assert set(data[key]) == {"iou", "2d", "bev", "3d", "aos"}
        for m in ("2d", "bev", "3d", "aos"):
            assert set(data[key][m]) == {"R40", "R11"}
            assert all(len(data[key][m][s]) == 3 for s in ("R40", "R11"))
    # 60 cars, 30 found exactly: R40 thresholds at recall 0..20/40 -> 50; R11 at 0..0.5 -> 6/11.
    assert data["Car"]["3d"]["R40"] == pytest.approx([50.0] * 3)
    assert data["Car"]["3d"]["R11"] == pytest.approx([6 / 11 * 100] * 3)
    # 20 pedestrians, 10 found: with fewer than 40 objects each true positive becomes one of the 41 sample
    # points (0..9), so R40 counts 9 of 40; the 11 coarser steps reach recall 0.5 (points 0..5) -> 6/11.
    assert data["Pedestrian"]["2d"]["R40"] == pytest.approx([22.5] * 3)
    assert data["Pedestrian"]["2d"]["R11"] == pytest.approx([6 / 11 * 100] * 3)


def test_classes_flag_and_unknown_class(run, folders, tmp_path):
    gt, det = folders
    out = tmp_path / "car.json"
    r = run("eval", "--gt", gt, "--det", det, "--json", out, "--classes", "car")
    assert r.returncode == 0, r.stderr
    assert list(json.loads(out.read_text())) == ["Car", "Car@0.5"]
    r = run("eval", "--gt", gt, "--det", det, "--classes", "Car,Truck")
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "Truck" in r.stderr and "Traceback" not in r.stderr


def test_missing_detection_file_said_once(run, folders):
    gt, det = folders
    for f in range(10, 20):
        (det / f"{f:06d}.txt").unlink()
    r = run("eval", "--gt", gt, "--det", det)
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "no detection file" in line]
    assert len(warnings) == 1 and "10 ground-truth frames" in warnings[0]


def test_ground_truth_with_scores_is_warned_of(run, folders):
    # QA (session 30): the detections given as --gt too were scored without a word
    gt, det = folders
    r = run("eval", "--gt", gt, "--det", det)
    assert r.returncode == 0 and "has scores" not in r.stderr, r.stderr
    r = run("eval", "--gt", det, "--det", det)
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "has scores" in line]
    assert len(warnings) == 1 and "ground truth of 10 frames" in warnings[0], r.stderr  # 10 empty files have none


def _one_line_error(r, *needles):
    assert r.returncode == 1
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_bad_inputs_name_file_and_line(run, folders, tmp_path):
    gt, det = folders
    bad = det / "000003.txt"
    good = bad.read_text()
    bad.write_text(good + "Car 0 0 0.1 10 150 90 210 1.5 1.6 3.9\n")  # 11 fields
    _one_line_error(run("eval", "--gt", gt, "--det", det), "000003.txt:5", "fields")
    bad.write_text(good + "Car 0 0 nan 10 150 90 210 1.5 1.6 3.9 0 1.6 15 0 0.5\n")
    _one_line_error(run("eval", "--gt", gt, "--det", det), "000003.txt:5", "NaN")
    bad.write_text(good + "Car 0 0 0.1 10 150 90 210 1.5 1.6 3.9 0 1.6 15 0\n")  # no score
    _one_line_error(run("eval", "--gt", gt, "--det", det), "000003.txt:5", "score")
    bad.write_text(good)
    (gt / "000001.txt").write_text("Car 0 0 0.1 10 150 90 210\n")
    _one_line_error(run("eval", "--gt", gt, "--det", det), "000001.txt:1")


def test_detection_without_ground_truth_and_missing_folders(run, folders, tmp_path):
    gt, det = folders
    (det / "000777.txt").write_text("")
    _one_line_error(run("eval", "--gt", gt, "--det", det), "000777.txt", "no ground truth")
    (det / "000777.txt").unlink()
    _one_line_error(run("eval", "--gt", tmp_path / "nope", "--det", det), "nope", "not found")
    _one_line_error(run("eval", "--gt", gt, "--det", tmp_path / "nope"), "nope", "not found")
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_line_error(run("eval", "--gt", empty, "--det", det), "no ground-truth label files")
    # no detection file for any frame: a wrong folder (QA, session 29: a table of zeros and exit 0)
    _one_line_error(run("eval", "--gt", gt, "--det", empty), "no detection file for any of the", "ground-truth")


def test_real_labels_as_detections(cli, kitti_object_root, tmp_path):
    det = tmp_path / "det"
    det.mkdir()
    for p in sorted((kitti_object_root / "label_2").glob("*.txt")):
        write_labels(det / p.name, [o.with_(score=0.7) for o in read_labels(p) if o.type != "DontCare"])
    out = tmp_path / "real.json"
    r = cli("eval", "--gt", kitti_object_root / "label_2", "--det", det, "--json", out, "--r11-points", "11")
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    # 11 easy / 19 moderate / 21 hard cars in these 16 frames: every point up to recall 1 has precision 1,
    # so R11 is 100 while R40 sees only the n_gt - 1 steps past recall 0 (devkit behaviour below 40 objects).
    assert data["Car"]["3d"]["R11"] == pytest.approx([100.0] * 3)
    assert data["Car"]["3d"]["R40"] == pytest.approx([10 / 40 * 100, 18 / 40 * 100, 20 / 40 * 100])
    assert all(math.isfinite(v) for v in data["Car"]["aos"]["R40"])


def test_frames_list_selects_a_split(run, folders, tmp_path):
    gt, det = folders
    (det / "000777.txt").write_text("")  # outside the split: ignored, not an error
    split = tmp_path / "val.txt"
    split.write_text("\n".join(f"{f:06d}" for f in range(10)) + "\n")  # only the detected frames
    out = tmp_path / "val.json"
    r = run(
        "eval", "--gt", gt, "--det", det, "--frames", split, "--json", out, "--classes", "Car", "--r11-points", "11"
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    # 30 cars, all found: below 40 objects R40 reaches only 29/40 of the points; R11 is 100.
    assert data["Car"]["3d"]["R11"] == pytest.approx([100.0] * 3)
    assert data["Car"]["3d"]["R40"] == pytest.approx([29 / 40 * 100] * 3)
    # Default R11: every 4th point of that 41-step curve, whose points 0..28 have precision 1 -> 8 of 11.
    r = run("eval", "--gt", gt, "--det", det, "--frames", split, "--json", out, "--classes", "Car")
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["Car"]["3d"]["R11"] == pytest.approx([8 / 11 * 100] * 3)
    split.write_text("000000\n000999\n")
    _one_line_error(run("eval", "--gt", gt, "--det", det, "--frames", split), "000999.txt", "not found")
    # audit (session 33): a list of frames none of which has ground truth read "no detection file for any of them"
    split.write_text("000999\n")
    _one_line_error(run("eval", "--gt", gt, "--det", det, "--frames", split), "000999.txt: label file not found")
    _one_line_error(run("eval", "--gt", gt, "--det", det, "--frames", tmp_path / "none.txt"), "frame list not found")


def test_aos_null_in_json_when_a_detection_has_no_alpha(run, folders, tmp_path):
    gt, det = folders
    f = det / "000000.txt"
    objs = read_labels(f, require_score=True)
    write_labels(f, [objs[0].with_(alpha=-10.0), *objs[1:]])
    out = tmp_path / "noaos.json"
    r = run("eval", "--gt", gt, "--det", det, "--json", out)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["Car"]["aos"] == {"R40": [None] * 3, "R11": [None] * 3}
    assert data["Car"]["2d"]["R40"] == pytest.approx([50.0] * 3)
    assert "AOS not computed" in r.stdout


def test_plots_written(run, folders, tmp_path):
    gt, det = folders
    r = run("eval", "--gt", gt, "--det", det, "--classes", "Car", "--plots", tmp_path / "pr")
    assert r.returncode == 0, r.stderr
    pngs = sorted(p.name for p in (tmp_path / "pr").glob("*.png"))
    assert pngs == ["pr_Car.png", "pr_Car_at_0.5.png"]
    assert all((tmp_path / "pr" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_an_aos_not_computed_is_no_curve_in_the_plots(run, folders, tmp_path, monkeypatch):
    # QA (session 35): with a detection's alpha -10 (AOS off: "-" in the table, null in the JSON) the AOS panel
    # still drew full curves, its legend "easy nan"
    from conftest import record_plot_calls

    gt, det = folders
    f = det / "000000.txt"
    objs = read_labels(f, require_score=True)
    write_labels(f, [objs[0].with_(alpha=-10.0), *objs[1:]])
    drawn = record_plot_calls(monkeypatch)
    r = run("eval", "--gt", gt, "--det", det, "--classes", "Car", "--plots", tmp_path / "pr")
    assert r.returncode == 0, r.stderr
    titles = [ax.get_title() for ax, _, _ in drawn]
    assert titles and not any("AOS" in t for t in titles) and any("3D" in t for t in titles)


def test_eval_json_into_a_label_folder_is_refused(cli, folders):
    # --json det/000000.txt replaced a detection file with JSON (exit 0); the next eval failed on it
    gt, det = folders
    before = (det / "000000.txt").read_text()
    r = cli("eval", "--gt", gt, "--det", det, "--json", det / "000000.txt")
    assert r.returncode == 1 and "is a label file of --det" in r.stderr
    assert (det / "000000.txt").read_text() == before


def test_a_plot_that_cannot_be_written_is_refused_before_any_output(run, folders, tmp_path):
    # QA (session 37): a folder named like a plot (pr_Car.png) failed with a bare "[Errno 21] Is a directory" after
    # --json was written
    gt, det = folders
    (tmp_path / "pr" / "pr_Car_at_0.5.png").mkdir(parents=True)
    r = run(
        "eval", "--gt", gt, "--det", det, "--classes", "Car", "--plots", tmp_path / "pr", "--json", tmp_path / "r.json"
    )
    assert r.returncode == 1 and "pr_Car_at_0.5.png: --plots names a file to write, and this is a folder" in r.stderr
    assert not (tmp_path / "r.json").exists() and not (tmp_path / "pr" / "pr_Car.png").exists()


def test_an_output_folder_this_user_cannot_write_into_is_refused_before_the_work(tmp_path, monkeypatch):
    # QA (session 37): a read-only --plots or --trajectory-out folder failed with "[Errno 13] Permission denied" after
    # the work and after other outputs were written (as root the permission bits do not apply: os.access decides)
    import os

    from geomono.cli import common
    from geomono.errors import InputError

    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    monkeypatch.setattr(common.os, "access", lambda p, mode: False if Path(p) == ro else real(p, mode))
    with pytest.raises(InputError, match="this user cannot write into that folder"):
        common.check_out_folder(ro, "--plots")
    (ro / "r.json").write_text("{}")  # an existing file may be written in place (a link, a pipe): not refused
    assert common.check_out_file(ro / "r.json", "--json") == ro / "r.json"
    assert common.check_out_folder(tmp_path, "--plots") == tmp_path
