"""``--mount FILE`` on ``geomono attitude`` and ``geomono run``: each frame's deviation from the rest pose."""

import json
import math

import pytest

from geomono.mount import Mount, write_mount

INTR = "707.0912,707.0912,601.8873,183.1104"


@pytest.fixture
def mount_file(tmp_path):
    path = tmp_path / "mount.json"
    write_mount(path, Mount(pitch_rad=math.radians(1.2), roll_rad=math.radians(-2.3)))
    return path


def test_attitude_reports_deviation_from_mount(cli, odometry_root, mount_file, tmp_path):
    images = odometry_root / "sequences" / "06" / "image_2"
    out = tmp_path / "a.jsonl"
    r = cli("attitude", images, "--intrinsics", INTR, "--mount", mount_file, "--out", out)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(recs) == 4
    valid = [rec for rec in recs if rec["valid"]]
    assert valid, "no frame had an attitude: the deviation was not checked"
    for rec in valid:
        # Small angles: the deviation is close to the difference of the angles.
        assert rec["pitch_dev_deg"] == pytest.approx(rec["pitch_deg"] - 1.2, abs=0.1)
        assert rec["roll_dev_deg"] == pytest.approx(rec["roll_deg"] + 2.3, abs=0.1)
    for rec in recs:
        if not rec["valid"]:
            assert rec["pitch_dev_deg"] is None and rec["roll_dev_deg"] is None


def test_run_reports_deviation_of_smoothed_attitude(cli, odometry_root, mount_file, tmp_path):
    images = odometry_root / "sequences" / "06" / "image_2"
    r = cli("run", images, "--out", tmp_path / "run", "--intrinsics", INTR, "--mount", mount_file, "--quiet")
    assert r.returncode == 0, r.stderr
    recs = [json.loads(line) for line in (tmp_path / "run" / "frames.jsonl").read_text().splitlines()]
    assert recs and all("pitch_dev_deg" in rec for rec in recs)
    with_pitch = [rec for rec in recs if rec["pitch_deg"] is not None]
    assert with_pitch, "no frame had a pitch: the deviation was not checked"
    for rec in with_pitch:
        assert rec["pitch_dev_deg"] == pytest.approx(rec["pitch_deg"] - 1.2, abs=0.1)


def test_bad_mount_file_is_one_line_error(cli, odometry_root, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    images = odometry_root / "sequences" / "06" / "image_2"
    for args in (("attitude", images), ("run", images, "--out", tmp_path / "r")):
        r = cli(*args, "--intrinsics", INTR, "--mount", bad)
        assert r.returncode == 1 and "bad.json" in r.stderr and "Traceback" not in r.stderr
        r = cli(*args, "--intrinsics", INTR, "--mount", tmp_path / "missing.json")
        assert r.returncode == 1 and "not found" in r.stderr
