import json
import math

import pytest

from geomono.attitude import Attitude
from geomono.mount import Mount, MountFileError, deviation_fields, deviation_from_mount, read_mount, write_mount
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level

DEG = math.pi / 180


def test_mount_file_round_trip(tmp_path):
    m = Mount(1.2 * DEG, -0.4 * DEG, 0.3 * DEG, 0.02 * DEG, 0.03 * DEG, {"frames_used": 12})
    write_mount(tmp_path / "m.json", m)
    obj = json.loads((tmp_path / "m.json").read_text())
    assert obj["pitch_deg"] == pytest.approx(1.2) and obj["roll_deg"] == pytest.approx(-0.4)
    assert obj["format"] == "geomono-mount" and obj["frames_used"] == 12
    back = read_mount(tmp_path / "m.json")
    assert back.pitch_rad == pytest.approx(m.pitch_rad, abs=1e-15)
    assert back.roll_rad == pytest.approx(m.roll_rad, abs=1e-15)
    assert back.yaw_rad == pytest.approx(m.yaw_rad, abs=1e-15)
    assert back.extra == {"frames_used": 12}


@pytest.mark.parametrize("mount, says", [(Mount(math.nan, 0.0), "no 'pitch_deg'"), (Mount(2.0, 0.0), "114.59")])
def test_a_mount_that_would_not_read_back_is_not_written(tmp_path, mount, says):
    # QA (session 30): a NaN pitch was written as null, a pitch of 2 rad as 114.6 deg: files read_mount refuses
    with pytest.raises(MountFileError, match=f"would not read back: .*{says}"):
        write_mount(tmp_path / "m.json", mount)
    assert not (tmp_path / "m.json").exists()


def test_minimal_mount_file(tmp_path):
    (tmp_path / "m.json").write_text('{"pitch_deg": 0.5, "roll_deg": 0}')
    m = read_mount(tmp_path / "m.json")
    assert m.yaw_rad is None and m.pitch_rad == pytest.approx(0.5 * DEG)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"roll_deg": 0}', "no 'pitch_deg'"),
        ('{"pitch_deg": "up", "roll_deg": 0}', "finite number"),
        ('{"pitch_deg": NaN, "roll_deg": 0}', "finite number"),
        ('{"pitch_deg": 95, "roll_deg": 0}', "not a camera mounting"),
        # session 35: a mount the estimator cannot reach was taken (every deviation then some 90 degrees)
        ('{"pitch_deg": 89.9, "roll_deg": 0}', r"'pitch_deg' = 89.9 degrees lies outside the upright camera's \+-45"),
        ('{"pitch_deg": 1, "roll_deg": -45}', r"'roll_deg' = -45 degrees lies outside the upright camera's \+-45"),
        ('{"format": "other", "pitch_deg": 1, "roll_deg": 0}', "not a geomono mounting file"),
        ('{"version": 7, "pitch_deg": 1, "roll_deg": 0}', "version"),
        ('{"pitch_deg": 1, "roll_deg": 0, "roll_std_deg": -0.2}', "roll_std_deg must be >= 0"),
        # QA (session 26): a huge integer gave an OverflowError traceback; true read as version 1
        ('{"pitch_deg": 1' + "0" * 400 + ', "roll_deg": 0}', "got a number beyond any float"),
        ('{"version": true, "pitch_deg": 1, "roll_deg": 0}', "version True"),
        ('{"pitch_deg": 1, "roll_deg": 0, "roll_std_deg": 90}', "not a standard deviation of a mounting angle"),
        # QA (session 29): arrays nested thousands deep (RecursionError) and a 5000-digit integer (ValueError)
        pytest.param("[" * 100000 + "]" * 100000, "not JSON that can be read", id="nested-arrays"),
        pytest.param(
            '{"pitch_deg": 1' + "0" * 5000 + ', "roll_deg": 0}', "not JSON that can be read", id="5000-digits"
        ),
        # QA (session 30): the last of two pitch_deg keys was read without a word
        ('{"pitch_deg": 1.2, "roll_deg": 0, "pitch_deg": -1.2}', 'key "pitch_deg" is given twice'),
    ],
)
def test_bad_mount_files(tmp_path, text, needle):
    p = tmp_path / "m.json"
    p.write_text(text)
    with pytest.raises(MountFileError, match=needle):
        read_mount(p)


def test_missing_mount_file(tmp_path):
    with pytest.raises(MountFileError, match="not found"):
        read_mount(tmp_path / "none.json")


def test_deviation_from_mount():
    m = Mount(1.0 * DEG, -0.5 * DEG, 0.2 * DEG)
    at_rest = Attitude(pitch_rad=1.0 * DEG, roll_rad=-0.5 * DEG, yaw_rad=0.2 * DEG, valid=True)
    dev = deviation_from_mount(at_rest, m)
    assert abs(dev.pitch_rad) < 1e-15 and abs(dev.roll_rad) < 1e-15 and abs(dev.yaw_rad) < 1e-15
    # Pitch only, on a pitch-only mount: exact difference.
    d = deviation_from_mount(Attitude(pitch_rad=3.0 * DEG, roll_rad=0.0, valid=True), Mount(1.0 * DEG, 0.0))
    assert d.pitch_rad == pytest.approx(2.0 * DEG, abs=1e-15) and abs(d.roll_rad) < 1e-15 and d.yaw_rad is None
    # General case: the deviation rotation composes back to the frame's attitude.
    att = Attitude(pitch_rad=2.5 * DEG, roll_rad=1.5 * DEG, valid=True)
    d = deviation_from_mount(att, m)
    R_dev = R_cam_level_from_angles(
        d.pitch_rad, d.roll_rad, angles_from_R_cam_level(att.R_cam_level @ m.R_cam_level_rest.T)[2]
    )
    assert abs(d.pitch_rad - 1.5 * DEG) < 0.01 * DEG and abs(d.roll_rad - 2.0 * DEG) < 0.01 * DEG
    assert abs(R_dev @ m.R_cam_level_rest - att.R_cam_level).max() < 1e-12
    # Unknown angles: a result with None, not an error.
    assert deviation_from_mount(Attitude.invalid("too few segments"), m).pitch_rad is None


def test_deviation_fields_of_a_record():
    m = Mount(1.0 * DEG, 0.0, None)
    f = deviation_fields({"frame": "000001", "pitch_deg": 1.25, "roll_deg": 0.0, "yaw_deg": 0.4}, m)
    assert f["pitch_dev_deg"] == pytest.approx(0.25) and f["yaw_dev_deg"] is None
    assert deviation_fields({"pitch_deg": None, "roll_deg": None}, m)["pitch_dev_deg"] is None
