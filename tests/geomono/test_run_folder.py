import json
import math
from pathlib import Path

import numpy as np
import pytest

from geomono.errors import InputError
from geomono.rotation import horizon_from_angles
from geomono.run_folder import (
    RESUME_KEYS,
    RunRecords,
    check_resume,
    measurement_from_record,
    read_records,
    read_stored_run,
    reported_geometry,
)
from geomono.smoothing import AttitudeSmoother


def test_read_records_drops_a_torn_last_line_and_repair_cuts_the_file_back(tmp_path):
    path = tmp_path / "frames.jsonl"
    good = [{"index": 0, "t_s": 0.0}, {"index": 1, "t_s": 0.1}]
    whole = "".join(json.dumps(r) + "\n" for r in good)
    path.write_text(whole + '{"index": 2, "t_')  # killed mid-write
    assert read_records(path) == good
    assert path.read_text().endswith('"t_')  # reading alone leaves the file as it is
    assert read_records(path, repair=True) == good
    assert path.read_text() == whole
    assert read_records(tmp_path / "missing.jsonl") == []


def test_a_record_without_raw_angles_is_no_measurement():
    assert measurement_from_record({"pitch_raw_deg": None, "roll_raw_deg": None}) is None
    m = measurement_from_record({"pitch_raw_deg": 1.5, "roll_raw_deg": None, "pitch_std_deg": 0.1})
    assert m.observed() == ("pitch",) and m.angle("pitch") == pytest.approx(math.radians(1.5))


def test_an_angle_with_an_infinite_std_is_recorded_as_not_measured():
    # QA (session 29): JSON has no infinity, so the std was written null and read back as the default 1 deg: an
    # angle of no information was smoothed as a measured one (live and on resume, both from the record)
    from geomono.attitude import Attitude
    from geomono.run_folder import raw_record

    att = Attitude(pitch_rad=0.02, roll_rad=0.01, pitch_std_rad=0.003, roll_std_rad=math.inf, valid=True)
    rec = json.loads(json.dumps(raw_record(att, 0, 0.0, "000000", "x.png"), allow_nan=False))
    assert rec["roll_raw_deg"] is None and rec["pitch_raw_deg"] == pytest.approx(math.degrees(0.02))
    assert measurement_from_record(rec).observed() == ("pitch",)


def test_reported_geometry_is_that_of_the_reported_angles():
    K = np.array([[700.0, 0, 600], [0, 700.0, 180], [0, 0, 1]])
    geo = reported_geometry({"pitch_deg": 2.0, "roll_deg": -1.0, "yaw_deg": None}, K)
    assert np.allclose(geo["horizon"], horizon_from_angles(math.radians(2.0), math.radians(-1.0), K))
    assert geo["vp_forward"] is None  # no yaw: no forward vanishing point
    assert reported_geometry({"pitch_deg": None, "roll_deg": 0.0}, K) == {"horizon": None, "vp_forward": None}


def _run_info(**changes):
    info = {k: None for k in RESUME_KEYS}
    info.update(input="clip.mp4", selection={"start": 0, "stride": 1, "max_frames": None}, detect=False)
    info.update(
        camera={
            "fx_px": 700.0,
            "fy_px": 700.0,
            "cx_px": 320.0,
            "cy_px": 240.0,
            "t_cam_m": None,
            "source": "--fov-deg 60",
        }
    )
    info.update(changes)
    return info


def test_check_resume_names_what_differs_and_ignores_where_the_camera_came_from(tmp_path):
    old = _run_info()
    check_resume(tmp_path, old, _run_info(camera={**old["camera"], "source": "--intrinsics"}))
    with pytest.raises(InputError, match="different selection"):
        check_resume(tmp_path, old, _run_info(selection={"start": 5, "stride": 1, "max_frames": None}))
    with pytest.raises(InputError, match="different intrinsics .*cx=320.00.* vs .*cx=330.00"):
        check_resume(tmp_path, old, _run_info(camera={**old["camera"], "cx_px": 330.0}))
    with pytest.raises(InputError, match="detection off vs on"):
        check_resume(tmp_path, old, _run_info(detect=True))
    # a configuration names only the fields that differ (a field a newer geomono added reads <none>)
    estimator = {"method": "classical", "detector": "lsd", "seed": 0}
    stored = _run_info(estimator=estimator)
    with pytest.raises(InputError) as exc:
        check_resume(tmp_path, stored, _run_info(estimator={**estimator, "seed": 3, "new_option": 2.0}))
    assert str(exc.value).endswith("different estimator (seed: 0 vs 3; new_option: <none> vs 2.0)")
    # only the keys asked for are compared (the camera is checked once the first frame is read)
    check_resume(tmp_path, old, _run_info(camera=None), [k for k in RESUME_KEYS if k != "camera"])
    older = {k: v for k, v in old.items() if k != "mount"}
    with pytest.raises(InputError, match="older geomono.*mount"):
        check_resume(tmp_path, older, _run_info())


def test_a_damaged_line_is_an_error_not_a_torn_end(tmp_path):
    # a complete line that is no record: the file is damaged, and it was cut there with every record after it
    frames = tmp_path / "frames.jsonl"
    frames.write_text('{"index": 0}\ngarbage\n{"index": 2}\n')
    with pytest.raises(InputError, match="frames.jsonl:2: not a JSON record"):
        read_records(frames, repair=True)
    assert frames.read_text() == '{"index": 0}\ngarbage\n{"index": 2}\n'


def test_read_stored_run_refuses_an_unreadable_run_json(tmp_path):
    assert read_stored_run(tmp_path) is None
    (tmp_path / "run.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="not a JSON object"):
        read_stored_run(tmp_path)
    (tmp_path / "run.json").write_text("{broken")
    with pytest.raises(InputError, match="unreadable run.json"):
        read_stored_run(tmp_path)


class _Source:
    path = Path("clip.mp4")
    kind = "video"
    fps = 10.0

    def report(self):
        from geomono.video import SourceReport

        return SourceReport(4, 0, 4, ())


def test_summary_counts_stored_and_new_frames_and_measures_jitter(tmp_path):
    from geomono.runner import RunOptions

    stored = [{"index": 0, "valid": True, "pitch_raw_deg": 1.0, "pitch_deg": 1.0, "kalman_status": "init"}]
    stored[0].update(roll_raw_deg=0.0, roll_deg=0.0)
    records = RunRecords(tmp_path, RunOptions(), _Source(), stored)
    rolls = [(0.5, 0.2), (-0.5, 0.1), (None, 0.1)]
    for i, (raw, smooth) in enumerate([(2.0, 1.5), (0.0, 1.4), (None, 1.4)], start=1):
        records.add(
            {"index": i, "valid": raw is not None, "pitch_raw_deg": raw, "pitch_deg": smooth, "time_ms": 10.0 * i}
            | {"roll_raw_deg": rolls[i - 1][0], "roll_deg": rolls[i - 1][1]}
        )
    s = records.summary(AttitudeSmoother(), wall_s=2.0, interrupted=False)
    assert (s["frames_processed"], s["frames_processed_this_session"], s["resumed_from_frames"]) == (4, 3, 1)
    assert s["valid_rate"] == 0.75
    assert s["smoothed_rate"] == 1.0  # the invalid frame has a smoothed (predicted) value (QA, session 30)
    assert s["pitch_jitter_deg"]["raw"] == pytest.approx((1.0 + 2.0) / 2)  # the unknown frame is skipped
    assert s["pitch_jitter_deg"]["smoothed"] == pytest.approx((0.5 + 0.1 + 0.0) / 3)
    # roll's from roll's values (QA, session 30: the raw roll jitter read from the pitch passed)
    assert s["roll_jitter_deg"]["raw"] == pytest.approx((0.5 + 1.0) / 2)
    assert s["roll_jitter_deg"]["smoothed"] == pytest.approx((0.2 + 0.1 + 0.0) / 3)
    assert s["pitch_raw_deg"]["n"] == 3 and s["pitch_raw_deg"]["median"] == 1.0
    assert s["fps"] == 1.5 and s["estimator_time_ms_mean"] == 20.0
    assert s["complete"] and s["roll_deg"]["n"] == 4


def test_summary_reports_the_latest_mount_offset_with_its_std_even_after_a_gap_at_the_end(tmp_path):
    # The summary took the last record's offset: None when a video ended in a gap, and no std with it
    from geomono.runner import RunOptions

    recs = [
        {"index": 0, "pitch_offset_deg": 1.0, "pitch_offset_std_deg": 0.5, "roll_offset_deg": None},
        {"index": 1, "pitch_offset_deg": 1.2, "pitch_offset_std_deg": 0.1, "roll_offset_deg": -0.3},
        {"index": 2, "pitch_offset_deg": None, "roll_offset_deg": None},  # the filter restarted, then nothing
    ]
    s = RunRecords(tmp_path, RunOptions(), _Source(), recs).summary(AttitudeSmoother(), wall_s=1.0, interrupted=False)
    assert s["mount_offset_deg"] == {"pitch": 1.2, "roll": -0.3}
    assert s["mount_offset_std_deg"] == {"pitch": 0.1, "roll": None}
    assert s["mount_offset_index"] == {"pitch": 1, "roll": 1}


def test_a_record_with_a_negative_std_is_one_error_not_a_traceback():
    from geomono.errors import InputError
    from geomono.run_folder import measurement_from_record

    with pytest.raises(InputError, match="frames.jsonl: the record of frame 7: .*pitch_std_rad"):
        measurement_from_record({"index": 7, "pitch_raw_deg": 1.0, "pitch_std_deg": -0.5})


def test_the_truth_plot_draws_the_estimates_the_truth_and_their_errors(tmp_path, monkeypatch):
    # plot_attitude_vs_truth (geomono demo's picture; the mutation audit of session 31: only its file was checked):
    # per angle, the single-frame values (a gate rejection drawn apart), the smoothed line, the truth, and the
    # errors raw - truth and smoothed - truth, NaN where a value is missing
    from conftest import record_plot_calls

    from geomono.run_folder import plot_attitude_vs_truth

    records = [
        {"t_s": 0.0, "pitch_raw_deg": 1.0, "roll_raw_deg": -0.5, "pitch_deg": 0.9, "roll_deg": -0.4},
        {"t_s": 0.1, "pitch_raw_deg": 1.2, "roll_raw_deg": None, "pitch_deg": 1.0, "roll_deg": -0.3},
        {"t_s": 0.2, "pitch_raw_deg": 3.0, "roll_raw_deg": -0.1, "pitch_deg": 1.1, "roll_deg": -0.2,
         "kalman_rejected": ["pitch"]},
    ]  # fmt: skip
    truth = {"pitch": np.array([0.8, 1.1, 1.3]), "roll": np.array([-0.6, -0.2, np.nan])}
    drawn = record_plot_calls(monkeypatch)
    plot_attitude_vs_truth(records, truth, tmp_path / "t.png", "title")
    assert (tmp_path / "t.png").stat().st_size > 5000
    lines = {(ax.get_ylabel(), k.get("label")): a for ax, a, k in drawn}
    t = np.array([0.0, 0.1, 0.2])
    raw = {"pitch": np.array([1.0, 1.2, 3.0]), "roll": np.array([-0.5, np.nan, -0.1])}
    smoothed = {"pitch": np.array([0.9, 1.0, 1.1]), "roll": np.array([-0.4, -0.3, -0.2])}
    for angle in ("pitch", "roll"):
        x, y = lines[(f"{angle} (deg)", "truth")][:2]
        np.testing.assert_array_equal(x, t)
        np.testing.assert_array_equal(y, truth[angle])
        np.testing.assert_array_equal(lines[(f"{angle} (deg)", "Kalman smoothed")][1], smoothed[angle])
        np.testing.assert_array_equal(lines[(f"{angle} error (deg)", "single frame")][1], raw[angle] - truth[angle])
        np.testing.assert_array_equal(
            lines[(f"{angle} error (deg)", "Kalman smoothed")][1], smoothed[angle] - truth[angle]
        )
    # the rejected pitch is drawn as a rejection, not as a single-frame value
    np.testing.assert_array_equal(lines[("pitch (deg)", "rejected by the gate")][1], [3.0])
    np.testing.assert_array_equal(lines[("pitch (deg)", "single frame")][1], [1.0, 1.2])


def test_a_file_name_that_is_not_utf8_or_lacks_glyphs_titles_a_plot(tmp_path):
    # QA (session 35): a video named b"\xff.mp4" (Python's '\udcff.mp4') stopped `run` in matplotlib's set_text with
    # a traceback, before its summary and plot, on every --resume too; a Chinese name printed five glyph warnings
    import warnings

    from geomono.draw import figure_text
    from geomono.run_folder import plot_attitude, plot_attitude_vs_truth

    assert figure_text("a\udcffb.mp4") == "a\\xffb.mp4" and figure_text("行车.mp4") == "行车.mp4"
    assert figure_text("x\ud800") == "x\\ud800"  # a surrogate no file name's byte gives: escaped as well
    records = [{"t_s": 0.1 * i, "pitch_raw_deg": 1.0, "roll_raw_deg": -0.5, "pitch_deg": 0.9, "roll_deg": -0.4}
               for i in range(3)]  # fmt: skip
    truth = {"pitch": np.ones(3), "roll": np.zeros(3)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a glyph warning fails the test
        for title in ("\udcff.mp4", "行车记录🚗.mp4"):
            plot_attitude(records, tmp_path / "a.png", title)
            plot_attitude_vs_truth(records, truth, tmp_path / "t.png", title)
            assert (tmp_path / "a.png").stat().st_size > 5000 and (tmp_path / "t.png").stat().st_size > 5000


def test_json_a_reader_cannot_hold_is_a_damaged_file_not_a_traceback(tmp_path):
    # a review (session 36): a frames.jsonl line with a 5000-digit number (ValueError) or a run.json of arrays
    # nested 100 000 deep (RecursionError) ended run --resume with a traceback
    frames = tmp_path / "frames.jsonl"
    frames.write_text('{"index": 0}\n{"index": 1' + "0" * 5000 + "}\n")
    with pytest.raises(InputError, match="frames.jsonl:2: not a JSON record: the file is damaged"):
        read_records(frames)
    (tmp_path / "run.json").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(InputError, match="cannot resume: unreadable run.json \\(RecursionError"):
        read_stored_run(tmp_path)
