"""Tests of ``bench/smoothing.py``: the lag and error metrics, the synth-drive table and the simulated drives.

(Named ``test_bench_smoothing.py``, not ``test_smoothing.py``: the tests have no ``__init__.py``, so a second
``test_smoothing`` module beside ``tests/geomono/test_smoothing.py`` would stop pytest collecting the suite.)
"""

import json
import math

import numpy as np
import pytest

from bench import smoothing as bench
from geomono.attitude import Attitude
from geomono.kitti import attitude_csv_row
from geomono.run_folder import measurement_from_record, raw_record, reported_geometry, smoothed_fields
from geomono.smoothing import AttitudeSmoother, Measurement, SmootherConfig

K_CAM = np.array([[700.0, 0.0, 620.0], [0.0, 700.0, 185.0], [0.0, 0.0, 1.0]])


def bumpy_truth(t, bumps, amp_deg=1.0, f_hz=1.2, zeta=0.3):
    """(2, N) rad: a slow sine per angle plus a damped oscillation starting at each ``(angle, frame)`` of ``bumps``."""
    truth = np.radians(np.stack([0.5 + 0.2 * np.sin(0.3 * t), -0.3 + 0.2 * np.cos(0.25 * t)]))
    for a, k0 in bumps:
        tau = t[k0:] - t[k0]
        truth[a, k0:] += (
            math.radians(amp_deg) * np.exp(-zeta * 2 * math.pi * f_hz * tau) * np.sin(2 * math.pi * f_hz * tau)
        )
    return truth


def delayed(x, frames):
    """``x`` (2, N) delayed by ``frames`` frames (``out[:, k] = x[:, k - frames]``; negative: ahead), NaN outside."""
    out = np.full_like(x, np.nan)
    n = x.shape[1]
    if frames >= 0:
        out[:, frames:] = x[:, : n - frames]
    else:
        out[:, : n + frames] = x[:, -frames:]
    return out


# ------------------------------------------------------------------------------------------------ lag_s
@pytest.mark.parametrize("fps", [10.0, 30.0])
@pytest.mark.parametrize("k", [0, 1, 3])
def test_lag_s_is_the_delay_in_frames_times_the_frame_time(fps, k):
    """An estimate that is the truth delayed by k frames has a lag of k frame times (an onset near the end too)."""
    n = int(10 * fps)
    t = np.arange(n) / fps
    starts = [(0, int(2 * fps)), (1, int(4 * fps)), (0, n - 20)]  # the last: a window cut at n - max_lag
    truth = bumpy_truth(t, starts)
    onsets = [(a, k0, None) for a, k0 in starts]
    assert bench.lag_s(t, truth, delayed(truth, k), onsets) == pytest.approx(k / fps, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("k", [-6, 15])
def test_lag_s_searches_from_max_lead_ahead_to_max_lag_behind(k):
    """An estimate max_lead (6) frames ahead of the truth or max_lag (15) behind it: both ends of the search."""
    fps, n = 10.0, 100
    t = np.arange(n) / fps
    truth = bumpy_truth(t, [(0, 20), (1, 50)])
    lag = bench.lag_s(t, truth, delayed(truth, k), [(0, 20, None), (1, 50, None)], max_lead=6, max_lag=15)
    assert lag == pytest.approx(k / fps, rel=1e-9)


def test_lag_s_frame_time_ignores_a_gap_in_the_second_half():
    """The frame time is that of the drive's first half: simulate's 3 s gap does not stretch the lag."""
    fps, n = 30.0, 300
    t = np.arange(n) / fps
    t[n // 2 :] += 3.0
    truth = bumpy_truth(t, [(0, 60)])
    assert bench.lag_s(t, truth, delayed(truth, 2), [(0, 60, None)]) == pytest.approx(2 / fps, rel=1e-9)


def test_lag_s_skips_nan_frames_of_the_estimate():
    """Frames where the estimate is NaN (dropped) are left out: the lag is still the true delay."""
    fps, n = 30.0, 300
    t = np.arange(n) / fps
    truth = bumpy_truth(t, [(0, 60), (1, 150)])
    est = delayed(truth, 3)
    rng = np.random.default_rng(7)
    est[:, rng.random(n) < 0.25] = np.nan
    est[:, ::5] = np.nan
    assert bench.lag_s(t, truth, est, [(0, 60, None), (1, 150, None)]) == pytest.approx(3 / fps, rel=1e-9)


def test_lag_s_is_decided_by_the_median_not_by_a_burst_of_outliers():
    """Ten confidently wrong frames right after the bump do not move the lag (a mean of |diff| would)."""
    fps, n = 30.0, 300
    t = np.arange(n) / fps
    truth = bumpy_truth(t, [(0, 60)])
    est = delayed(truth, 2)
    est[0, 62:72] += math.radians(30.0)  # frames 60..69 of the truth, seen 2 frames late
    assert bench.lag_s(t, truth, est, [(0, 60, None)]) == pytest.approx(2 / fps, rel=1e-9)


def test_lag_s_without_onsets_is_nan():
    """No bump onsets: no lag to measure, NaN."""
    t = np.arange(100) / 30.0
    truth = bumpy_truth(t, [])
    assert math.isnan(bench.lag_s(t, truth, truth.copy(), []))


def test_lag_s_without_an_estimate_around_the_bumps_is_nan():
    """Bumps where the estimate is NaN at every shift (the estimator failed there): NaN, not a lag of 0."""
    t = np.arange(300) / 30.0
    truth = bumpy_truth(t, [(0, 60)])
    est = truth.copy()
    est[:, 40:120] = np.nan  # the window (60..104) at every shift of -6..15
    assert math.isnan(bench.lag_s(t, truth, est, [(0, 60, None)]))


def test_lag_s_onset_before_max_lead_does_not_wrap_to_the_drive_end():
    """An onset at frame 0: frames before max_lead are left out, so a negative shift cannot read the drive's end.

    The estimate is the truth 2 frames late, known only from frame 39 on (the frames a positive shift reads),
    and the drive ends where it began (its last 6 frames are the truth's first 6). Frames 0..5 of the window
    shifted by -6 would wrap to exactly those and fit perfectly: the clamp must keep them out.
    """
    fps, n, max_lead = 30.0, 300, 6
    t = np.arange(n) / fps
    truth = bumpy_truth(t, [(0, 0)])
    est = delayed(truth, 2)
    est[:, :39] = np.nan
    est[:, n - max_lead :] = truth[:, :max_lead]
    lag = bench.lag_s(t, truth, est, [(0, 0, None)], max_lead=max_lead)
    assert lag == pytest.approx(2 / fps, rel=1e-9)


# ---------------------------------------------------------------------------------------------- metrics
def test_metrics_match_hand_computed_values():
    """rmse, p95, jitter and coverage of errors 0..20 deg (one NaN frame) equal the values worked out by hand."""
    err_deg = np.array(
        [
            [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10],
            [-11, -13, -15, -17, -19, np.nan, -20, -18, -16, -14, -12],
        ]
    )
    t = np.arange(11) / 30.0
    truth = np.radians(np.full((2, 11), 0.4))
    m = bench.metrics(t, truth, truth + np.radians(err_deg), onsets=[])
    # |errors| are 0..20 once each (21 values): rmse sqrt(sum k^2 / 21); the 95th percentile is at
    # 0.95 * 20 = position 19 of the sorted values, i.e. 19 deg
    assert m["rmse"] == pytest.approx(math.sqrt(2870 / 21))
    assert m["p95"] == pytest.approx(19.0)
    # jitter: pitch steps all 1; roll steps over its valid frames 2, 2, 2, 2, 1, 2, 2, 2, 2 (mean 17/9)
    assert m["jitter"] == pytest.approx((1 + 17 / 9) / 2)
    assert m["coverage"] == pytest.approx(21 / 22)
    assert math.isnan(m["lag_ms"])


def test_metrics_lag_ms_is_lag_s_in_milliseconds():
    """metrics' lag_ms is the estimate's delay in milliseconds (3 frames at 30 fps: 100 ms)."""
    t = np.arange(300) / 30.0
    truth = bumpy_truth(t, [(0, 60)])
    m = bench.metrics(t, truth, delayed(truth, 3), [(0, 60, None)])
    assert m["lag_ms"] == pytest.approx(100.0)


# ------------------------------------------------------------------------------------- synth_drive_table
PITCH_BIAS, PITCH_NOISE = 0.03, 0.04  # deg: rmse 0.05, bias-free 0.04, jitter 0.08, max |error| 0.07
ROLL_BIAS, ROLL_NOISE = -0.06, 0.08  # deg: rmse 0.10, bias-free 0.08, jitter 0.16
DROPPED = (20, 41)  # one frame of each noise sign: the noise stays zero-mean on the frames that remain


def write_drive(synth_dir, run_dir, truth_deg, fps=10.0):
    """A fake ``geomono synth --sequence`` drive (``attitude.csv``, truth (2, N) deg) and its ``geomono run``.

    ``run_dir/frames.jsonl``: the raw angles are the truth plus a constant bias and an alternating +-noise (the
    sign of the frame's parity); frames :data:`DROPPED` have no estimate. Records are made as ``geomono run``
    makes them.
    """
    n = truth_deg.shape[1]
    t = np.arange(n) / fps
    truth_deg = np.round(truth_deg, 6)  # as attitude.csv holds it
    synth_dir.mkdir()
    run_dir.mkdir()
    names = [f"{k:06d}" for k in range(n)]
    rows = [attitude_csv_row(name, *np.radians(truth_deg[:, k])) for k, name in enumerate(names)]
    (synth_dir / "attitude.csv").write_text("frame,pitch_deg,roll_deg\n" + "".join(rows))
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    raw_deg = truth_deg + np.array([[PITCH_BIAS], [ROLL_BIAS]]) + sign * np.array([[PITCH_NOISE], [ROLL_NOISE]])
    smoother = AttitudeSmoother(SmootherConfig())
    lines = []
    for k, name in enumerate(names):
        if k in DROPPED:
            attitude = Attitude.invalid("too few segments")
        else:
            p, r = np.radians(raw_deg[:, k])
            attitude = Attitude(p, r, 0.0, math.radians(0.05), math.radians(0.05), valid=True, time_ms=12.0)
        rec = raw_record(attitude, k, float(t[k]), name, str(synth_dir / "image_2" / f"{name}.png"))
        rec.update(smoothed_fields(smoother.step(rec["t_s"], measurement_from_record(rec))))
        rec.update(reported_geometry(rec, K_CAM))
        lines.append(json.dumps(rec) + "\n")
    (run_dir / "frames.jsonl").write_text("".join(lines))


def table_rows(text):
    """The markdown table's rows of ``synth_drive_table``'s output: {method: [cells after the name]}."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and cells[0] != "method":
            rows[cells[0]] = cells[1:]
    return rows


def test_synth_drive_table_raw_row_reports_the_injected_error(tmp_path, capsys):
    """One row per method; the raw row's rmse, bias-free rmse, jitter, max error and lag are the injected ones."""
    truth_deg = np.degrees(bumpy_truth(np.arange(60) / 10.0, [(0, 12), (1, 20), (0, 30)], amp_deg=3.0))
    write_drive(tmp_path / "synth", tmp_path / "run", truth_deg)
    bench.synth_drive_table(tmp_path / "synth", tmp_path / "run", SmootherConfig())
    out = capsys.readouterr().out
    assert "60 frames" in out
    rows = table_rows(out)
    assert list(rows) == [
        "raw",
        "Kalman",
        "Kalman + look-ahead",
        "Kalman (no confirm)",
        "Kalman .5",
        "Kalman .5 (no confirm)",
    ]
    rmse_p, rmse_r, bf_p, bf_r, jit_p, jit_r, max_p, lag, rej, conf, bumps = rows["raw"]
    assert (float(rmse_p), float(rmse_r)) == (0.05, 0.1)  # sqrt(bias^2 + noise^2): 3-4-5
    assert (float(bf_p), float(bf_r)) == (0.04, 0.08)
    assert (float(jit_p), float(jit_r)) == (0.08, 0.16)
    assert float(max_p) == 0.07
    assert float(lag) == 0.0
    assert (rej, conf, bumps) == ("-", "-", "-")
    for name in ("Kalman", "Kalman (no confirm)", "Kalman .5", "Kalman .5 (no confirm)"):
        assert all(math.isfinite(float(c)) for c in rows[name][:8]), name
        assert rows[name][8].isdigit() and rows[name][9].isdigit() and rows[name][10].isdigit(), name
    assert rows["Kalman + look-ahead"][8:] == ["-", "-", "-"]


def test_synth_drive_table_reads_the_bumps_off_the_truth(tmp_path, monkeypatch, capsys):
    """The lag windows start at the frames after the truth's 3 largest jumps per angle (top 5 % of 59 steps)."""
    k = np.arange(60)
    truth_deg = np.stack([0.5 + 0.01 * np.sin(k), -0.2 + 0.01 * np.cos(1.3 * k)])
    for a, frame, jump in [(0, 10, 1.0), (0, 25, -1.5), (0, 40, 2.0), (1, 15, -1.0), (1, 33, 1.2), (1, 47, 0.8)]:
        truth_deg[a, frame:] += jump  # the jump between frame - 1 and frame: the bump's onset is frame
    write_drive(tmp_path / "synth", tmp_path / "run", truth_deg)
    onsets_seen, lag_s = [], bench.lag_s

    def recording_lag_s(t, truth, est, onsets, **kwargs):
        onsets_seen.append(onsets)
        return lag_s(t, truth, est, onsets, **kwargs)

    monkeypatch.setattr(bench, "lag_s", recording_lag_s)
    bench.synth_drive_table(tmp_path / "synth", tmp_path / "run", SmootherConfig())
    capsys.readouterr()
    expected = [(0, 10, None), (0, 25, None), (0, 40, None), (1, 15, None), (1, 33, None), (1, 47, None)]
    assert onsets_seen == [expected] * 6  # the same bumps for each of the 6 methods


# ----------------------------------------------------------------------------------------------- simulate
def test_simulate_is_seeded():
    """The same seed gives the same drive (times, truth, measurements, bumps, outliers); another seed another."""
    a, b, c = (bench.simulate(seed, "rough road", duration_s=10.0) for seed in (3, 3, 4))
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y
    assert not np.array_equal(a[1], c[1])
    assert a[2] != c[2]


# -------------------------------------------------------------------------------------------- run_methods
def test_run_methods_raw_and_ema_follow_the_measurements():
    """raw is each measurement (NaN where none); EMA 0.3 starts at the first and mixes 0.7 old + 0.3 new."""
    t = np.arange(6) / 30.0
    deg = [(1.0, -1.0), None, (2.0, 1.0), (4.0, 3.0), None, (0.0, 0.0)]
    s = math.radians(0.2)
    meas = [None if d is None else Measurement(*np.radians(d), s, s) for d in deg]
    ests, rejected, counts, bumped = bench.run_methods(t, meas, SmootherConfig())
    kalman = list(bench.kalman_configs(SmootherConfig()))
    assert list(ests) == ["raw", "EMA 0.3", "Kalman", "Kalman + look-ahead", *kalman[1:]]
    assert list(rejected) == list(counts) == list(bumped) == kalman
    assert all(b.shape == (6,) and b.dtype == bool for b in bumped.values())
    nan = np.nan
    np.testing.assert_allclose(np.degrees(ests["raw"]), [[1, nan, 2, 4, nan, 0], [-1, nan, 1, 3, nan, 0]])
    p = [1.0, 1.0, 1.3, 2.11, 2.11, 1.477]  # 0.7 * 1 + 0.3 * 2 = 1.3; 0.7 * 1.3 + 0.3 * 4 = 2.11; 0.7 * 2.11
    r = [-1.0, -1.0, -0.4, 0.62, 0.62, 0.434]
    np.testing.assert_allclose(np.degrees(ests["EMA 0.3"]), [p, r])
    assert all(est.shape == (2, 6) for est in ests.values())
