import math
from dataclasses import replace

import numpy as np
import pytest

from geomono.smoothing import (
    AttitudeSmoother,
    Measurement,
    SmootherConfig,
    discrete_model,
    initial_state,
    predict,
    smooth_offline,
    step,
    update,
)

CFG = SmootherConfig()
STD = math.radians(0.3)


def drive(seed, n=400, fps=30.0, offset=(0.02, -0.01), jitter_dt=0.3, outlier_every=0, missing_every=0):
    """Seeded pitch/roll truth (offset + damped bumps) and noisy measurements at jittered times."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(1.0 / fps * (1.0 + jitter_dt * rng.random(n)))
    truth = np.stack([offset[0] + 0.006 * np.sin(2 * np.pi * 1.1 * t), offset[1] + 0.004 * np.sin(2 * np.pi * 0.8 * t)])
    meas = []
    for k in range(n):
        if missing_every and k % missing_every == missing_every - 1:
            meas.append(None)
            continue
        z = truth[:, k] + rng.normal(0, STD, 2)
        if outlier_every and k % outlier_every == outlier_every // 2:
            z = z + np.radians([8.0, -6.0])
        meas.append(Measurement(float(z[0]), float(z[1]), STD, STD))
    return t, truth, meas


def bump_drive(seed, kick_deg_s, fps=10.0, n=60, k0=30, f_hz=1.3, zeta=0.35, std_deg=0.03, lead=0.9):
    """A true bump at 10 fps: the rate kicked ``lead`` of a frame interval before frame k0, then a damped oscillation.

    The truth's spring (1.3 Hz, zeta 0.35, as ``geomono synth``'s) is not the filter's (1.2 Hz, 0.5).
    Precise measurements (``std_deg``), roll flat. Returns times (n,), pitch truth (n,) rad, measurements.
    """
    rng = np.random.default_rng(seed)
    std = math.radians(std_deg)
    t = np.arange(n) / fps
    w = 2 * math.pi * f_hz
    wd = w * math.sqrt(1 - zeta**2)
    tau = np.clip(t - (t[k0] - lead / fps), 0, None)
    truth = 0.01 + math.radians(kick_deg_s) / wd * np.exp(-zeta * w * tau) * np.sin(wd * tau)
    meas = [Measurement(float(truth[k] + rng.normal(0, std)), float(rng.normal(0, std)), std, std) for k in range(n)]
    return t, truth, meas


def with_wild(values_deg, fps=10.0, n=40, k0=30, seed=0):
    """Precise measurements of a slow pitch motion with wild values (deg, added) from frame k0; statuses, errors."""
    rng = np.random.default_rng(seed)
    s = AttitudeSmoother()
    outs, err = [], []
    for k in range(n):
        truth = 0.01 + 0.004 * math.sin(2 * math.pi * 0.5 * k / fps)
        z = truth + rng.normal(0, math.radians(0.03))
        if k0 <= k < k0 + len(values_deg):
            z += math.radians(values_deg[k - k0])
        outs.append(s.step(k / fps, Measurement(z, 0.0, math.radians(0.03), math.radians(0.03))))
        err.append(math.degrees(outs[-1].pitch_rad - truth))
    return s, outs, np.array(err)


def test_class_and_pure_functions_agree_on_a_drive_with_gaps_outliers_and_partial_frames():
    t, _, meas = drive(1, outlier_every=37, missing_every=9)
    meas[50] = Measurement(0.03, None, STD, None)  # pitch only
    meas[51] = Measurement(None, -0.02, None, STD)  # roll only
    # the confirmation rule's paths: a true bump (taken at once, or confirmed), two wild values in a row (rejected),
    # and a wrong value inside the gate followed by a good value (reverted to the old track)
    bump = [math.radians(v) for v in (0.0, -3.0, -4.0, -3.0, -0.5, 1.5)]
    for j, k in enumerate(range(100, 106)):
        meas[k] = replace(meas[k], pitch_rad=meas[k].pitch_rad + bump[j])
    t[100:106] = t[99] + 0.1 * np.arange(1, 7)  # 10 fps here: a bump this fast is one the model does not expect
    t[106:] += t[105] + 1 / 30 - t[106]
    for k, extra in zip(range(300, 304), (5.0, 5.0, 0.0, 3.0)):
        meas[k] = replace(meas[k], roll_rad=meas[k].roll_rad + math.radians(extra))
    t[299:304] = t[298] + 0.1 * np.arange(1, 6)
    t[304:] += t[303] + 1 / 30 - t[304]
    t = t.copy()
    t[200:] += 1.0  # one long gap -> re-initialisation in both
    statuses, counts = [], []
    # the default takes the 10 fps bump at once (bump); without that, the confirmation rule follows it (confirm)
    for cfg in (SmootherConfig(max_gap_s=0.5), SmootherConfig(max_gap_s=0.5, bump_rate_hz=0.0)):
        obj, state = AttitudeSmoother(cfg), initial_state()
        for tk, m in zip(t, meas):
            a = obj.step(tk, m)
            state, b = step(state, tk, m, cfg)
            statuses.append(a.status)
            assert a.status == b.status and a.valid == b.valid
            if a.pitch_rad is not None or a.roll_rad is not None:
                assert a.rejected == b.rejected and a.confirmed == b.confirmed
                for name in ("pitch_rad", "roll_rad", "pitch_std_rad", "roll_std_rad", "pitch_offset_rad"):
                    va, vb = getattr(a, name), getattr(b, name)
                    assert (va is None) == (vb is None) and (va is None or va == pytest.approx(vb, abs=1e-13))
        np.testing.assert_allclose(obj.x, state.x, atol=1e-13)
        np.testing.assert_allclose(obj.P, state.P, atol=1e-15)
        assert obj.counts() == {
            "updates": state.n_updates,
            "rejected": state.n_rejected,
            "rejected_angles": state.n_rejected_angles,
            "predict_only": state.n_predict_only,
            "reinit": state.n_reinit,
            "confirmed": state.n_confirmed,
            "reverted": state.n_reverted,
            "bumps": state.n_bumps,
        }
        counts.append(obj.counts())
    assert {"init", "update", "rejected", "predict", "reinit", "confirm", "bump"} <= set(statuses)
    assert counts[0]["bumps"] >= 1 and counts[1]["bumps"] == 0
    assert counts[1]["confirmed"] >= 1 and counts[0]["reverted"] + counts[1]["reverted"] >= 1


def test_smoothing_beats_raw_and_rejects_every_outlier():
    t, truth, meas = drive(2, n=600, outlier_every=50)
    s = AttitudeSmoother()
    err_raw, err_smooth, rejected_at = [], [], []
    for k, (tk, m) in enumerate(zip(t, meas)):
        out = s.step(tk, m)
        if out.status == "rejected":
            rejected_at.append(k)
        if k >= 60:  # after convergence
            err_raw.append(m.pitch_rad - truth[0, k])
            err_smooth.append(out.pitch_rad - truth[0, k])
    outliers = [k for k in range(600) if k % 50 == 25]
    assert rejected_at == outliers
    assert s.counts()["rejected"] == len(outliers)
    rms_raw = np.sqrt(np.mean(np.square(err_raw)))
    rms_smooth = np.sqrt(np.mean(np.square(err_smooth)))
    assert rms_smooth < 0.6 * rms_raw


def test_offset_is_kept_apart_from_the_fast_motion():
    t, truth, meas = drive(3, n=900, offset=(math.radians(2.0), math.radians(-1.0)))
    s = AttitudeSmoother()
    offsets = []
    for tk, m in zip(t, meas):
        out = s.step(tk, m)
        if tk > 10.0 and abs(truth[1, len(offsets)] - math.radians(-1.0)) > math.radians(0.2):
            offsets.append((out.roll_offset_rad, truth[1, len(offsets)]))
        else:
            offsets.append(None)
    assert out.pitch_offset_rad == pytest.approx(math.radians(2.0), abs=math.radians(0.15))
    assert out.roll_offset_rad == pytest.approx(math.radians(-1.0), abs=math.radians(0.15))
    # audit (session 33): at the last frame the roll's fast part is 0.03 deg, so an offset reporting the whole angle
    # passed; where the fast part is over 0.2 deg the offset still stays at the mounting roll
    far = [o for o in offsets if o is not None]
    assert len(far) > 50
    assert all(abs(off - math.radians(-1.0)) < math.radians(0.15) for off, _ in far)


def test_predict_only_steps_grow_the_uncertainty_and_a_long_gap_restarts():
    s = AttitudeSmoother(SmootherConfig(max_gap_s=1.0))
    assert s.step(0.0, None).status == "uninitialised"
    assert not s.step(0.0, None).valid
    assert s.step(0.1, Measurement(0.01, 0.0, STD, STD)).status == "init"
    first = s.step(0.2, Measurement(0.01, 0.0, STD, STD))
    stds = [s.step(0.2 + 0.1 * k, None).pitch_std_rad for k in range(1, 6)]
    # grows, then saturates: the fast part is a stationary process, the offset a slow random walk
    assert first.pitch_std_rad < stds[0] < stds[1] < stds[2]
    assert max(stds) < math.hypot(CFG.init_offset_std_rad, CFG.fast_std_rad)
    # and it does saturate (audit, session 33: the bound above is 5 times the std reached): after 0.5 s the change
    # per step is under a tenth of the first step's (measured 0.004 against 0.44 deg)
    assert abs(stds[4] - stds[3]) < 0.1 * (stds[1] - stds[0])
    assert s.step(3.0, None).status == "uninitialised"
    assert s.step(3.1, Measurement(0.05, 0.0, STD, STD)).status == "reinit"
    assert s.counts()["reinit"] == 1


def test_a_run_of_rejections_reinitialises_on_a_lasting_jump():
    cfg = SmootherConfig(max_consecutive_rejects=5)
    s = AttitudeSmoother(cfg)
    for k in range(30):
        s.step(k / 30, Measurement(0.0, 0.0, STD, STD))
    outs = [s.step(1 + k / 30, Measurement(0.2, 0.0, STD, STD)) for k in range(8)]
    # pitch jumps, roll does not: pitch is rejected five times (roll still used), then restarts alone
    assert [o.rejected for o in outs[:5]] == [("pitch",)] * 5
    assert [o.status for o in outs[:5]] == ["update"] * 5
    assert outs[5].status == "reinit" and outs[5].rejected == ()
    assert s.step(2.0, Measurement(0.2, 0.0, STD, STD)).pitch_rad == pytest.approx(0.2, abs=0.01)
    assert abs(outs[-1].roll_rad) < 0.005
    assert s.counts()["rejected_angles"] == 5 and s.counts()["rejected"] == 0
    assert s.counts()["confirmed"] == 0  # a jump that stands still is no bump
    # both angles jump: whole frames are rejected (predict-only)
    both = [s.step(3 + k / 30, Measurement(-0.3, 0.3, STD, STD)) for k in range(3)]
    assert [o.status for o in both] == ["rejected"] * 3 and s.counts()["rejected"] == 3


def test_discrete_model_composes_over_variable_time_steps():
    F1, Q1 = discrete_model(0.013, CFG)
    F2, Q2 = discrete_model(0.029, CFG)
    F12, Q12 = discrete_model(0.042, CFG)
    np.testing.assert_allclose(F2 @ F1, F12, atol=1e-12)
    np.testing.assert_allclose(F2 @ Q1 @ F2.T + Q2, Q12, atol=1e-14)
    F0, Q0 = discrete_model(0.0, CFG)
    np.testing.assert_allclose(F0, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(Q0, 0, atol=1e-18)


def test_discrete_model_matches_van_loans_matrix_exponential():
    # independent check of the closed form: C. F. Van Loan, IEEE TAC 23(3), 1978
    from scipy.linalg import expm

    w, z = CFG.omega_rad_s, CFG.fast_damping
    A = np.array([[0.0, 0, 0], [0, 0, 1], [0, -w * w, -2 * z * w]])
    Qc = np.diag([CFG.offset_drift_rad**2, 0.0, 4 * z * w**3 * CFG.fast_std_rad**2])
    for dt in (0.01, 0.0333, 0.1, 0.7):
        M = np.block([[-A, Qc], [np.zeros((3, 3)), A.T]]) * dt
        E = expm(M)
        F_ref = E[3:, 3:].T
        Q_ref = F_ref @ E[:3, 3:]
        F, Q = discrete_model(dt, CFG)
        np.testing.assert_allclose(F, F_ref, atol=1e-10)
        np.testing.assert_allclose(Q, Q_ref, rtol=1e-6, atol=1e-16)


def test_stationary_spread_of_the_fast_part_matches_the_config():
    # iterate the covariance of the fast part to steady state: its std must equal fast_std_rad
    F, Q = discrete_model(0.05, CFG)
    P = np.zeros((3, 3))
    for _ in range(4000):
        P = F @ P @ F.T + Q
    assert math.sqrt(P[1, 1]) == pytest.approx(CFG.fast_std_rad, rel=1e-3)


def test_a_std_wider_than_half_a_turn_is_no_measurement():
    # QA (session 26): a std of 1e200 rad (a damaged frames.jsonl on --resume) overflowed squaring it
    huge = Measurement(0.01, 0.0, 1e200, 0.002)
    assert huge.observed() == ("roll",)
    smoother = AttitudeSmoother(CFG)
    out = smoother.step(0.0, huge)
    assert out.roll_rad == pytest.approx(0.0, abs=1e-9) and math.isfinite(out.roll_std_rad)
    assert Measurement(0.01, 0.0, 3.0, 0.002).observed() == ("pitch", "roll")  # wide, but some information


def test_same_input_same_output():
    t, _, meas = drive(4, outlier_every=20, missing_every=5)
    runs = []
    for _ in range(2):
        s = AttitudeSmoother()
        runs.append([s.step(tk, m) for tk, m in zip(t, meas)])
    assert runs[0] == runs[1]


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        SmootherConfig(gate_probability=1.5)
    with pytest.raises(ValueError):
        SmootherConfig(fast_freq_hz=0.0)
    with pytest.raises(ValueError):
        SmootherConfig(fast_damping=1.2)


@pytest.mark.parametrize(("seed", "kick_deg_s"), [(0, -45.0), (1, 45.0), (2, -50.0)])
def test_the_confirmation_rule_follows_a_true_fast_bump_from_its_second_frame(seed, kick_deg_s):
    # the rule alone (bump_rate_hz 0: no bump taken at its first frame)
    t, truth, meas = bump_drive(seed, kick_deg_s)
    k0 = 30
    runs = {}
    no_bump = SmootherConfig(bump_rate_hz=0.0)
    for name, cfg in (("old", replace(no_bump, confirm_probability=None)), ("new", no_bump)):
        s = AttitudeSmoother(cfg)
        outs = [s.step(tk, m) for tk, m in zip(t, meas)]
        runs[name] = (outs, np.degrees([o.pitch_rad - truth[k] for k, o in enumerate(outs)]), s.counts())
    jump = math.degrees(truth[k0] - truth[k0 - 1])
    assert abs(jump) > 2.5  # faster than the filter's model expects in one frame
    old_outs, old_err, old_counts = runs["old"]
    # without the rule the gate rejects the bump's first frame too, and nothing confirms it (at these kicks its second
    # frame passes the gate: since session 37's kick times, the rule's confirmation seldom changes an estimate)
    assert old_outs[k0].rejected == ("pitch",) and abs(old_err[k0]) > 2.5 and old_counts["confirmed"] == 0
    assert old_outs[k0 + 1].status == "update"
    outs, err, counts = runs["new"]
    # with it, the first frame of the bump is still rejected (one frame cannot tell a bump from an
    # outlier), the second confirms it, and from then on the filter follows the truth within 0.2 deg
    assert outs[k0].rejected == ("pitch",)
    assert outs[k0 + 1].status == "confirm" and outs[k0 + 1].rejected == ()
    assert np.max(np.abs(err[k0 + 1 :])) < 0.2
    assert counts["confirmed"] == 1 and counts["reverted"] == 0 and counts["rejected_angles"] == 1


@pytest.mark.parametrize("lead", [0.9, 0.1])
@pytest.mark.parametrize(("seed", "kick_deg_s"), [(0, -40.0), (1, 45.0), (2, -50.0)])
def test_a_hard_bump_is_followed_from_its_first_frame_whenever_it_came_between_two(seed, kick_deg_s, lead):
    # session 36: on a synth drive at 10 fps a hard bump that came late between two frames was rejected twice (the kick
    # hypothesis put the kick just after the previous frame), and every rejected first frame cost the bump's size:
    # the filter was worse than the raw estimates. The kick's time is now unknown in the interval, and a rejected
    # value that is more likely a bump than an outlier is taken at once (bump_log_odds)
    # (a kick early in the interval shows at frame k0, one late in it at k0 + 1: the angle has hardly moved by k0)
    t, truth, meas = bump_drive(seed, kick_deg_s, lead=lead)
    first = 30 if lead > 0.5 else 31
    s = AttitudeSmoother()
    outs = [s.step(tk, m) for tk, m in zip(t, meas)]
    err = np.degrees([o.pitch_rad - truth[k] for k, o in enumerate(outs)])
    assert outs[first].status == "bump" and outs[first].rejected == ()
    assert np.max(np.abs(err)) < 0.3
    assert s.counts()["bumps"] == 1 and s.counts()["rejected_angles"] == 0
    for cfg in (SmootherConfig(bump_rate_hz=0.0), SmootherConfig(confirm_probability=None)):  # the rule, the gate alone
        other = AttitudeSmoother(cfg)
        other_err = np.degrees([other.step(tk, m).pitch_rad - truth[k] for k, (tk, m) in enumerate(zip(t, meas))])
        assert np.max(np.abs(other_err)) > 2.0


@pytest.mark.parametrize(
    ("values_deg", "fps"),
    [
        ([5.0], 10.0),
        ([5.0, -4.0], 10.0),
        ([8.0, 8.3], 10.0),
        ([5.0, 8.0], 10.0),
        ([5.0, 5.0], 10.0),  # session 36 confirmed this pair as a bump (its kick just after the previous frame)
        ([8.0], 30.0),
        ([8.0, -6.0], 30.0),
        ([8.0, 8.0], 30.0),
        ([2.5, 2.5], 30.0),
        ([2.5, 5.0], 30.0),
        ([8.0, 16.0], 30.0),
    ],
)
def test_isolated_outliers_and_two_wild_values_in_a_row_are_still_rejected(values_deg, fps):
    k0 = 30 if fps == 10.0 else 60
    s, outs, err = with_wild(values_deg, fps=fps, n=k0 + 20, k0=k0)
    assert [o.rejected for o in outs[k0 : k0 + len(values_deg)]] == [("pitch",)] * len(values_deg)
    assert s.counts()["confirmed"] == 0
    assert np.max(np.abs(err[k0 - 5 :])) < 0.3  # the filter never followed them


def test_a_wrongly_taken_bump_reverts_on_the_next_good_frame():
    # at 10 fps a single precise value 3 deg off is more likely a bump than an outlier (bump_log_odds) and is taken at
    # once; the next good value fits the track it left far better and returns the filter there
    k0 = 30
    s, outs, err = with_wild([3.0], fps=10.0, n=k0 + 20, k0=k0)
    assert outs[k0].status == "bump" and err[k0] == pytest.approx(3.0, abs=0.3)
    assert outs[k0 + 1].status == "confirm" and np.max(np.abs(err[k0 + 1 :])) < 0.3
    assert s.counts()["bumps"] == 1 and s.counts()["reverted"] == 1 and s.counts()["confirmed"] == 0
    # with one frame of look-ahead the bump's frame is put back on the track too
    t, meas, truth = _wild_sequence([3.0])
    outs = smooth_offline(t, meas)
    assert [o.status for o in outs[30:32]] == ["revised", "confirm"]
    assert np.max(np.abs(np.degrees([o.pitch_rad for o in outs]) - np.degrees(truth))) < 0.3


def _one_surprise(jump_deg, none_there=False):
    """:func:`_wild_sequence` with one value ``jump_deg`` off at frame 30 of 40, roll unmeasured.

    ``none_there``: frame 30 has no measurement instead (its noise is drawn all the same). Times, measurements, truth.
    """
    return _wild_sequence([jump_deg], n=40, roll=None, missing=(30,) if none_there else ())


@pytest.mark.parametrize("jump_deg", [2.0, -1.8])
def test_a_wrong_value_inside_the_gate_is_undone_when_the_next_returns_to_the_track(jump_deg):
    # session 33: with the estimator's std too small for a wrong frame (synth drive seed 13: 2.4 deg off at a std of
    # 0.12), the gate took it, the track moved, and the next, correct, frame failed the gate; the filter was worse
    # than the raw estimate. A surprise the gate takes now keeps the track it left, and the next value returns to it
    k0 = 30
    t, meas, truth = _one_surprise(jump_deg)
    s, state = AttitudeSmoother(), initial_state()
    outs = [s.step(tk, m) for tk, m in zip(t, meas)]
    for tk, m, o in zip(t, meas, outs):
        state, b = step(state, tk, m, CFG)
        assert _same(o, b)  # the class and the functions agree
    err = np.degrees([o.pitch_rad for o in outs]) - np.degrees(truth)
    assert CFG.confirm_threshold() < outs[k0].mahalanobis_sq < CFG.gate_threshold(1)  # a surprise the gate takes
    assert outs[k0].status == "update" and abs(err[k0]) > 1.5  # a causal filter follows it
    assert outs[k0 + 1].status == "confirm" and outs[k0 + 1].rejected == () and abs(err[k0 + 1]) < 0.05
    assert s.counts()["reverted"] == 1 and s.counts()["confirmed"] == 0
    # from then on it is the filter that never had the wrong value
    s2 = AttitudeSmoother()
    t2, meas2, _ = _one_surprise(jump_deg, none_there=True)
    for k, (o, tk, m) in enumerate(zip(outs, t2, meas2)):
        o2 = s2.step(tk, m)
        if k > k0:
            assert (o.pitch_rad, o.pitch_std_rad) == pytest.approx((o2.pitch_rad, o2.pitch_std_rad), abs=1e-12)
    # without the rule (the behaviour before), the correct value fails the gate and the error stays
    s3 = AttitudeSmoother(SmootherConfig(confirm_probability=None))
    outs3 = [s3.step(tk, m) for tk, m in zip(t, meas)]
    assert outs3[k0 + 1].rejected == ("pitch",) and abs(outs3[k0 + 1].pitch_rad - truth[k0 + 1]) > math.radians(2.0)


@pytest.mark.parametrize("kick_deg_s", [-25.0, 30.0])
def test_a_true_bump_whose_first_frame_is_a_surprise_inside_the_gate_is_followed(kick_deg_s):
    # the other side of the rule above: a bump goes on, so the next value fits the moved track, not the one left
    k0 = 30
    t, truth, meas = bump_drive(0, kick_deg_s)
    s = AttitudeSmoother()
    outs = [s.step(tk, m) for tk, m in zip(t, meas)]
    assert CFG.confirm_threshold() < outs[k0].mahalanobis_sq < CFG.gate_threshold(1)
    assert {o.status for o in outs[1:]} == {"update"} and s.counts()["reverted"] == 0
    assert np.max(np.abs(np.degrees([o.pitch_rad for o in outs]) - np.degrees(truth))) < 0.1
    assert all(_same(o, c) for o, c in zip(smooth_offline(t, meas), outs))  # nothing for the look-ahead to revise


def test_look_ahead_estimates_an_undone_frame_from_its_neighbours():
    # the frame of the undone value gets the prediction there conditioned on the next measurement (one RTS step),
    # here checked against the Gaussian conditioning written out
    from geomono.smoothing import H_ANGLE, measurement_noise, predict

    k0 = 30
    t, meas, truth = _one_surprise(2.0)
    outs = smooth_offline(t, meas)
    state = initial_state()
    for tk, m in zip(t[:k0], meas[:k0]):
        state, _ = step(state, tk, m, CFG)
    ahead = predict(state, t[k0], CFG)
    x, P = ahead.x[0], ahead.P[0]
    F, Q = discrete_model(t[k0 + 1] - t[k0], CFG)
    h = (H_ANGLE @ F)[0]  # the next measurement of x: h x + H w + noise
    var = float(h @ P @ h) + float((H_ANGLE @ Q @ H_ANGLE.T)[0, 0]) + measurement_noise(meas[k0 + 1].pitch_std_rad, CFG)
    gain = P @ h / var
    xs = x + gain * (meas[k0 + 1].pitch_rad - float(h @ x))
    Ps = P - np.outer(gain, P @ h)
    assert outs[k0].status == "revised"
    assert outs[k0].pitch_rad == pytest.approx(float(H_ANGLE[0] @ xs), abs=1e-12)
    assert outs[k0].pitch_std_rad == pytest.approx(math.sqrt(float(H_ANGLE[0] @ Ps @ H_ANGLE[0])), rel=1e-9)
    assert abs(outs[k0].pitch_rad - truth[k0]) < math.radians(0.05)
    s = AttitudeSmoother()
    causal = [s.step(tk, m) for tk, m in zip(t, meas)]
    assert all(_same(o, c) for k, (o, c) in enumerate(zip(outs, causal)) if k != k0)


def test_the_confirmation_rule_is_configurable():
    assert SmootherConfig(confirm_probability=None).confirm_threshold() is None
    assert SmootherConfig(confirm_probability=0.999).confirm_threshold() == pytest.approx(10.83, abs=0.01)  # chi2(1)
    with pytest.raises(ValueError):
        SmootherConfig(confirm_probability=1.0)
    with pytest.raises(ValueError):
        SmootherConfig(kick_std_rad_s=0.0)


def _wild_sequence(values_deg, fps=10.0, n=50, k0=30, seed=0, roll=0.0, missing=()):
    """Precise pitch measurements (0.03 deg) of a slow motion, ``values_deg`` added from frame ``k0``.

    ``roll``: every frame's roll (None: unmeasured); frames in ``missing`` have no measurement (their noise is
    drawn all the same). Times, measurements, pitch truth.
    """
    rng = np.random.default_rng(seed)
    std = math.radians(0.03)
    roll_std = None if roll is None else std
    t, meas, truth = [], [], []
    for k in range(n):
        tk = 0.01 + 0.004 * math.sin(2 * math.pi * 0.5 * k / fps)
        z = tk + rng.normal(0, std)
        if k0 <= k < k0 + len(values_deg):
            z += math.radians(values_deg[k - k0])
        t.append(k / fps)
        meas.append(None if k in missing else Measurement(z, roll, std, roll_std))
        truth.append(tk)
    return t, meas, np.array(truth)


def _same(a, b):
    """Two estimates equal up to rounding (the class and the functions differ in the last bits)."""
    return (a.status, a.rejected, a.confirmed) == (b.status, b.rejected, b.confirmed) and all(
        getattr(a, f) == pytest.approx(getattr(b, f), abs=1e-12) for f in ("pitch_rad", "roll_rad", "pitch_std_rad")
    )


def test_look_ahead_revises_the_first_frame_of_a_bump_and_undoes_a_wrong_confirmation():
    cfg = SmootherConfig(bump_rate_hz=0.0)  # the confirmation rule alone: a bump's first frame rejected
    t, truth, meas = bump_drive(0, -45.0)
    k0 = 30
    outs = smooth_offline(t, meas, cfg)
    s = AttitudeSmoother(cfg)
    causal = [s.step(tk, m) for tk, m in zip(t, meas)]
    err = np.degrees([o.pitch_rad - truth[k] for k, o in enumerate(outs)])
    assert outs[k0].status == "revised" and outs[k0].rejected == ()
    assert abs(np.degrees(causal[k0].pitch_rad - truth[k0])) > 2.5  # the causal filter cannot know yet
    # the bump is fast motion: the revised frame's mounting offset stays with its neighbours' (QA, session 30: the
    # offset given the bump's whole value passed)
    offsets = np.degrees([outs[k].pitch_offset_rad for k in (k0 - 1, k0, k0 + 1)])
    assert np.ptp(offsets) < 0.5 and abs(np.degrees(outs[k0].pitch_rad) - offsets[1]) > 2.0
    assert np.max(np.abs(err)) < 0.2
    # every other frame is the causal filter's
    assert all(_same(o, c) for k, (o, c) in enumerate(zip(outs, causal)) if k != k0)
    # a wrongly confirmed pair (see above) is put back on the track, both frames
    t, meas, truth = _wild_sequence([3.0, 3.0])
    outs = smooth_offline(t, meas, cfg)
    assert [o.status for o in outs[30:33]] == ["update", "revised", "confirm"]
    assert outs[30].rejected == ("pitch",)
    assert np.max(np.abs(np.degrees([o.pitch_rad for o in outs]) - np.degrees(truth))) < 0.3
    # outliers that confirm nothing: look-ahead changes nothing
    t, meas, _ = _wild_sequence([5.0, -4.0])
    s = AttitudeSmoother(cfg)
    assert all(_same(o, s.step(tk, m)) for tk, m, o in zip(t, meas, smooth_offline(t, meas, cfg)))


def test_a_bump_beyond_the_allowed_kick_is_treated_as_before():
    # a rate kick of 150 deg/s (5 x kick_std_rad_s) moves pitch ~10 deg in one frame: no hypothesis is
    # kept for a jump that size, so the filter behaves as without the rule (the known limit)
    t, truth, meas = bump_drive(3, 150.0)
    outs = {}
    for name, cfg in (("old", SmootherConfig(confirm_probability=None)), ("new", SmootherConfig())):
        s = AttitudeSmoother(cfg)
        outs[name] = [s.step(tk, m) for tk, m in zip(t, meas)]
    assert [o.rejected for o in outs["new"][30:32]] == [("pitch",)] * 2
    assert [o.pitch_rad for o in outs["new"][:32]] == [o.pitch_rad for o in outs["old"][:32]]


def test_an_angle_never_measured_has_no_estimate_and_its_first_measurement_starts_it():
    # It was reported as 0 (its start value) with the prior's std, and its first real measurement was gated
    # against that 0: a 25 deg roll was rejected for ten frames while the records said 0.00.
    cfg = SmootherConfig(max_gap_s=0.5)
    seq = [
        (0.0, Measurement(0.02, None, STD, None)),
        (0.1, Measurement(0.021, None, STD, None)),
        (0.2, Measurement(0.02, math.radians(25.0), STD, STD)),
        (0.3, Measurement(0.02, math.radians(25.1), STD, STD)),
        (2.0, Measurement(0.03, None, STD, None)),  # after a gap the filter starts again: roll unknown again
    ]
    obj, state = AttitudeSmoother(cfg), initial_state()
    outs = []
    for t_s, m in seq:
        a = obj.step(t_s, m)
        state, b = step(state, t_s, m, cfg)
        assert (a.status, a.pitch_rad is None, a.roll_rad is None) == (
            b.status,
            b.pitch_rad is None,
            b.roll_rad is None,
        )
        for name in ("pitch_rad", "roll_rad", "pitch_std_rad", "roll_std_rad"):
            if getattr(a, name) is not None:
                assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-13)
        outs.append(a)
    assert [o.status for o in outs] == ["init", "update", "update", "update", "reinit"]
    assert outs[0].pitch_rad == pytest.approx(0.02, abs=1e-3) and outs[0].roll_rad is None and not outs[0].valid
    assert outs[1].roll_rad is None and outs[1].roll_std_rad is None and outs[1].roll_offset_rad is None
    assert outs[2].rejected == () and math.degrees(outs[2].roll_rad) == pytest.approx(25.0, abs=0.01)
    assert outs[2].valid and math.degrees(outs[3].roll_rad) == pytest.approx(25.05, abs=0.05)
    assert outs[4].roll_rad is None and outs[4].pitch_rad is not None
    assert obj.counts()["rejected_angles"] == state.n_rejected_angles == 0


def _agree(a, b):
    """The class's and the functions' estimates of one step are the same."""
    assert (a.status, a.rejected, a.confirmed) == (b.status, b.rejected, b.confirmed)
    for name in ("pitch", "roll"):
        for suffix in ("_rad", "_std_rad", "_offset_rad", "_offset_std_rad"):
            va, vb = getattr(a, name + suffix), getattr(b, name + suffix)
            assert (va is None) == (vb is None) and (va is None or va == pytest.approx(vb, rel=1e-9, abs=1e-12))


@pytest.mark.parametrize("seed", range(12))
def test_class_and_functions_agree_on_edge_cases(seed):
    # repeated and backward times, gaps, one angle missing for long, stds of 0, inf and None, bursts of wild values
    rng = np.random.default_rng(seed)
    cfg = SmootherConfig(max_consecutive_rejects=int(rng.integers(1, 6)), max_gap_s=1.0)
    t, times, ms = 0.0, [], []
    for k in range(150):
        r = rng.random()
        t += 0.0 if r < 0.05 else (-0.01 if r < 0.08 else (1.5 if r < 0.1 else float(rng.choice([1 / 30, 0.1, 0.3]))))
        times.append(t)
        if rng.random() < 0.1:
            ms.append(None)
            continue
        p = 0.02 + rng.normal(0, 0.002) + (math.radians(rng.choice([-6, 4, 8])) if rng.random() < 0.15 else 0.0)
        q = None if 60 <= k < 100 else -0.01 + rng.normal(0, 0.002)  # roll missing for several seconds
        std = [math.radians(0.1), 0.0, math.inf, None][int(rng.integers(4))]
        ms.append(Measurement(p if rng.random() > 0.15 else None, q, std, math.radians(0.1)))
    obj, state = AttitudeSmoother(cfg), initial_state()
    for tk, m in zip(times, ms):
        a = obj.step(tk, m)
        state, b = step(state, tk, m, cfg)
        _agree(a, b)
    assert obj.counts()["reinit"] == state.n_reinit and obj.counts()["updates"] == state.n_updates


def test_an_infinite_std_is_no_measurement_and_nan_or_negative_stds_are_refused():
    # An infinite std was fused as the 1 deg default: a roll "of no information" at 3 deg moved the estimate to 2.45
    s = AttitudeSmoother()
    for k in range(30):
        s.step(k / 30, Measurement(0.0, 0.0, STD, STD))
    for k in range(10):
        out = s.step(1 + k / 30, Measurement(0.0, math.radians(3.0), STD, math.inf))
        assert out.status == "update" and abs(math.degrees(out.roll_rad)) < 0.05
    assert Measurement(0.1, None, math.inf, None).observed() == ()
    assert Measurement.from_attitude(None) is None
    for bad in (math.nan, -1.0):
        with pytest.raises(ValueError, match="pitch_std_rad"):
            Measurement(0.0, 0.0, bad, STD)


def _stepper(impl: str, cfg: SmootherConfig):
    """``step(t_s, measurement) -> Smoothed`` of the class or of the pure functions."""
    if impl == "class":
        return AttitudeSmoother(cfg).step
    box = [initial_state()]

    def go(t_s, m):
        box[0], out = step(box[0], t_s, m, cfg)
        return out

    return go


def test_after_a_run_of_rejections_a_measurement_that_passes_the_gate_is_an_update():
    # A burst of exactly max_consecutive_rejects wild values used to restart the angle on the good value after it,
    # throwing away the converged track (its offset)
    cfg = SmootherConfig(max_consecutive_rejects=5)
    for impl in ("class", "functions"):
        go = _stepper(impl, cfg)
        for k in range(300):
            go(k / 30, Measurement(math.radians(2.0), 0.0, STD, STD))
        offset = go(10.0, Measurement(math.radians(2.0), 0.0, STD, STD)).pitch_offset_rad
        burst = [go(10 + k / 30, Measurement(math.radians(10.0), 0.0, STD, STD)) for k in range(1, 6)]
        assert all(o.rejected == ("pitch",) for o in burst)
        back = go(10.2, Measurement(math.radians(2.0), 0.0, STD, STD))
        assert back.status == "update" and back.rejected == ()
        assert back.pitch_offset_rad == pytest.approx(offset, abs=math.radians(0.02))
        # a lasting jump still restarts: the next failing measurement after the run starts the angle afresh
        outs = [go(10.2 + k / 30, Measurement(math.radians(10.0), 0.0, STD, STD)) for k in range(1, 8)]
        assert [o.status for o in outs] == ["update"] * 5 + ["reinit", "update"]
        assert math.degrees(outs[-1].pitch_rad) == pytest.approx(10.0, abs=0.1)


def test_an_angle_unmeasured_for_longer_than_the_gap_loses_its_estimate():
    # Roll missing for minutes while pitch updated stayed "valid" at its old value (and rectified frames with it)
    cfg = SmootherConfig(max_gap_s=1.0)
    obj, state = AttitudeSmoother(cfg), initial_state()
    outs = []
    for k in range(100):
        t = k / 10
        roll = 0.0 if k < 20 or k >= 60 else None
        if k >= 60:
            roll = math.radians(6.0)  # the camera was turned meanwhile: no gate against the stale roll
        m = Measurement(0.01, roll, STD, STD)
        a = obj.step(t, m)
        state, b = step(state, t, m, cfg)
        _agree(a, b)
        outs.append(a)
    assert outs[25].roll_rad is not None and outs[25].valid  # within the gap: predicted
    assert outs[31].roll_rad is None and not outs[31].valid and outs[31].pitch_rad is not None
    # the roll starts again: a restart, reported and counted (QA, session 29: it read "update", reinit 0)
    assert outs[60].status == "reinit" and outs[60].rejected == () and outs[61].status == "update"
    assert math.degrees(outs[60].roll_rad) == pytest.approx(6.0, abs=0.05)
    assert obj.counts()["rejected_angles"] == 0 and obj.counts()["reinit"] == 1


def test_a_step_back_in_time_restarts_the_filter_and_a_repeated_time_is_a_second_update():
    # audit (session 33): only the class-against-functions test had such times, and it asserts their agreement alone
    m = Measurement(0.01, 0.0, STD, STD)
    s, state = AttitudeSmoother(), initial_state()
    for k in range(5):
        s.step(k / 10, m)
        state, _ = step(state, k / 10, m, CFG)
    same = s.step(0.4, Measurement(0.012, 0.0, STD, STD))  # the same time again: an update, no prediction step
    assert same.status == "update" and same.t_s == 0.4
    assert s.step(0.35, None).status == "uninitialised" and not predict(state, 0.35, CFG).initialised
    back = s.step(0.36, m)
    assert back.status == "reinit" and s.counts()["reinit"] == 1
    assert back.pitch_std_rad == pytest.approx(STD, rel=1e-9)  # started afresh from this measurement alone


def test_times_must_be_finite_and_an_update_before_any_predict_is_at_time_zero():
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="finite"):
            AttitudeSmoother().predict(bad)
        with pytest.raises(ValueError, match="finite"):
            step(initial_state(), bad, None, CFG)
    s = AttitudeSmoother()
    first = s.update(Measurement(0.01, 0.0, STD, STD))
    assert first.status == "init" and first.t_s == 0.0 and s.t_s == 0.0
    state, out = step(initial_state(), 0.0, None, CFG)
    assert out.status == "uninitialised" and state.t_s == 0.0
    from geomono.smoothing import update

    state, out = update(initial_state(), Measurement(0.01, 0.0, STD, STD), CFG)
    assert out.status == "init" and out.t_s == 0.0 and state.t_s == 0.0
    a, (_, b) = s.step(0.1, Measurement(0.011, 0.0, STD, STD)), step(state, 0.1, Measurement(0.011, 0.0, STD, STD), CFG)
    assert a.status == b.status == "update" and a.pitch_rad == pytest.approx(b.pitch_rad, abs=1e-13)


@pytest.mark.parametrize("first_std_deg", [0.05, 1.0, 60.0])
def test_a_start_takes_the_measurement_once_with_its_own_std(first_std_deg):
    # QA (session 29): the start (offset at the value, a 5-deg prior) was then updated by the same value: a first
    # estimate of std 60 deg read 5.1 deg, and ten precise estimates 30 deg away were rejected before a restart
    std = math.radians(first_std_deg)
    obj, state = AttitudeSmoother(), initial_state()
    first = Measurement(math.radians(10.0), math.radians(-2.0), std, None)
    a = obj.step(0.0, first)
    state, b = step(state, 0.0, first, CFG)
    _agree(a, b)
    assert a.status == "init" and a.pitch_rad == pytest.approx(math.radians(10.0), abs=1e-12)
    assert a.pitch_std_rad == pytest.approx(max(std, CFG.min_meas_std_rad), rel=1e-9)
    assert a.roll_std_rad == pytest.approx(CFG.default_meas_std_rad, rel=1e-9)  # None: the default std
    outs = []
    for k in range(1, 13):
        m = Measurement(math.radians(-20.0), math.radians(-2.0), math.radians(0.2), math.radians(0.2))
        a = obj.step(0.1 * k, m)
        state, b = step(state, 0.1 * k, m, CFG)
        _agree(a, b)
        outs.append(a)
    if first_std_deg > 30:  # 30 deg is half a sigma of the start: taken at once
        assert obj.counts()["rejected_angles"] == 0 and obj.counts()["reinit"] == 0
        assert math.degrees(outs[0].pitch_rad) == pytest.approx(-20.0, abs=0.05)
    else:  # a confident start: rejected, then restarted after the run of rejections
        assert obj.counts()["rejected_angles"] == CFG.max_consecutive_rejects and obj.counts()["reinit"] == 1


def test_the_config_refuses_values_that_break_the_filter():
    # NaN default_meas_std_rad or offset_drift_rad made every later frame "rejected"; a negative max_gap_s
    # restarted the filter on every frame
    for field, bad in (
        ("default_meas_std_rad", math.nan),
        ("offset_drift_rad", math.nan),
        ("offset_drift_rad", -1e-3),
        ("max_gap_s", -1.0),
        ("max_gap_s", 0.0),
        ("max_consecutive_rejects", 0),
        ("max_consecutive_rejects", 2.5),
    ):
        with pytest.raises(ValueError, match=field):
            SmootherConfig(**{field: bad})
    assert SmootherConfig(offset_drift_rad=0.0).offset_drift_rad == 0.0


def test_a_second_measurement_of_the_same_time_tests_the_bump_the_first_left():
    # compare.fuse_sequence feeds a frame's two inputs at one time and says the second tests the first's kick
    # hypothesis; it never did (the alternative was predicted only to later times), and the second dropped it
    cfg = SmootherConfig(bump_rate_hz=0.0)  # the 3 deg jump would be taken at once as a bump
    obj, state = AttitudeSmoother(cfg), initial_state()
    still = Measurement(0.0, 0.0, math.radians(0.1), math.radians(0.1))
    for k in range(30):
        a = obj.step(k / 10, still)
        state, b = step(state, k / 10, still, cfg)
    jump = Measurement(math.radians(3.0), 0.0, math.radians(0.1), math.radians(0.1))
    a, (state, b) = obj.step(3.0, jump), step(state, 3.0, jump, cfg)
    _agree(a, b)
    assert a.rejected == ("pitch",) and state.alternative[0] is not None
    a, (state, b) = obj.update(jump), update(state, jump, cfg)  # the other input, the same frame
    _agree(a, b)
    assert a.status == "confirm" and a.confirmed == ("pitch",) and a.rejected == ()
    assert math.degrees(a.pitch_rad) == pytest.approx(3.0, abs=0.1)


@pytest.mark.parametrize("std_deg", [0.05, 1.5])
def test_the_gate_is_the_innovation_against_the_predicted_and_the_measurement_variance(std_deg):
    # QA (session 30): a gate without the measurement's variance (S = H P H' alone) or at another quantile passed
    # every test (their measurements were precise, their outliers 5-8 deg); here a measurement 1 % inside the gate's
    # edge, sqrt(thr (H P H' + R)) from the prediction, is taken and one 1 % outside it is rejected
    from scipy.stats import chi2

    from geomono.smoothing import H_ANGLE, measurement_noise, predict

    assert CFG.gate_threshold(1) == pytest.approx(chi2.ppf(CFG.gate_probability, 1), rel=1e-9)
    assert CFG.gate_threshold(2) == pytest.approx(chi2.ppf(CFG.gate_probability, 2), rel=1e-9)
    std = math.radians(std_deg)
    cfg = SmootherConfig(bump_rate_hz=0.0)  # the gate alone: at 0.05 deg a value just outside it would be a bump
    state = initial_state()
    for k in range(20):  # a level drive measured at that std
        state = predict(state, k / 30.0, cfg)
        state, _ = update(state, Measurement(0.0, 0.0, std, std), cfg)
    ahead = predict(state, 20 / 30.0, cfg)
    R = measurement_noise(std, cfg)
    for i, angle in enumerate(("pitch", "roll")):
        s = float((H_ANGLE @ ahead.P[i] @ H_ANGLE.T)[0, 0]) + R
        edge = math.sqrt(cfg.gate_threshold(1) * s)
        centre = float(ahead.x[i, 0] + ahead.x[i, 1])
        for factor, taken in ((0.99, True), (1.01, False)):
            values = {"pitch": 0.0, "roll": 0.0, angle: centre + factor * edge}
            _, out = update(ahead, Measurement(values["pitch"], values["roll"], std, std), cfg)
            assert (angle not in out.rejected) == taken, (angle, factor, out.status)


def test_the_reported_stds_are_those_of_the_state_covariance():
    # QA (session 30): the offset's std read from the fast part's variance (0.37 deg for 0.14 at 30 fps) passed every
    # test; the angle's std is that of offset + fast, the offset's that of the offset alone
    state = initial_state()
    t, _, meas = drive(4, n=90)
    for t_s, m in zip(t, meas):
        state, out = step(state, float(t_s), m, CFG)
    for i, angle in enumerate(("pitch", "roll")):
        P = state.P[i]
        assert getattr(out, f"{angle}_offset_std_rad") == pytest.approx(math.sqrt(P[0, 0]), rel=1e-12)
        assert getattr(out, f"{angle}_std_rad") == pytest.approx(math.sqrt(P[0, 0] + 2 * P[0, 1] + P[1, 1]), rel=1e-12)
        assert getattr(out, f"{angle}_offset_std_rad") < CFG.fast_std_rad  # the offset is known better than the bumps


@pytest.mark.parametrize("ratio", [10.0, 100.0])
def test_a_bump_is_confirmed_where_its_gaussian_likelihood_ratio_reaches_the_configured_one(ratio):
    # confirm_likelihood_ratio: the next measurement switches to the kick hypothesis only where that hypothesis
    # explains it at least this many times better than the track, a ratio of the two Gaussian predictive densities,
    # each with its own variance (here the two stds differ by some 20 %, a factor of that size in the ratio).
    # At 10 fps a 2.5 deg jump is rejected and leaves a hypothesis; within that hypothesis's chi-square region, a
    # next measurement at log ratio log(ratio) + 0.2 confirms it, one at log(ratio) - 0.2 does not.
    from scipy.optimize import brentq
    from scipy.stats import norm

    from geomono.smoothing import H_ANGLE, alternative_prediction, measurement_noise, predict

    cfg = SmootherConfig(confirm_likelihood_ratio=ratio, bump_rate_hz=0.0)  # the rule alone
    std, fps = math.radians(0.1), 10.0
    state = initial_state()
    for k in range(30):
        state, _ = step(state, k / fps, Measurement(0.0, 0.0, std, std), cfg)
    state, out = step(state, 30 / fps, Measurement(math.radians(2.5), 0.0, std, std), cfg)
    assert out.rejected == ("pitch",) and state.alternative[0].origin == "kick"
    t = 31 / fps
    ahead = predict(state, t, cfg)
    R = measurement_noise(std, cfg)
    x_alt, P_alt = alternative_prediction(state.alternative[0], t, cfg)
    track = (float(ahead.x[0, 0] + ahead.x[0, 1]), math.sqrt(float((H_ANGLE @ ahead.P[0] @ H_ANGLE.T)[0, 0]) + R))
    kick = (float(x_alt[0] + x_alt[1]), math.sqrt(float((H_ANGLE @ P_alt @ H_ANGLE.T)[0, 0]) + R))
    assert abs(math.log(track[1] / kick[1])) > 0.15  # the variances differ: their ratio counts

    def log_lr(z):
        return norm.logpdf(z, *kick) - norm.logpdf(z, *track)

    for margin, confirmed in ((0.2, True), (-0.2, False)):
        z = brentq(lambda z, m=margin: log_lr(z) - math.log(ratio) - m, track[0], kick[0])
        assert ((z - kick[0]) / kick[1]) ** 2 < cfg.confirm_threshold()  # within the hypothesis's own region
        _, out = update(ahead, Measurement(z, 0.0, std, std), cfg)
        assert (out.status == "confirm") == confirmed, (margin, out.status)


def test_smooth_offline_refuses_times_and_measurements_of_two_lengths():
    # QA (session 36): three times and one measurement gave one result, the rest cut off without a word
    with pytest.raises(ValueError, match="3 times for 1 measurements"):
        smooth_offline([0.0, 0.1, 0.2], [Measurement(0.01, 0.02, 1e-3, 1e-3)])
    assert len(smooth_offline(np.array([0.0, 0.1]), iter([None, Measurement(0.01, 0.02, 1e-3, 1e-3)]))) == 2


def test_the_kick_covariance_is_the_mean_over_a_kick_time_uniform_in_the_interval():
    # session 37: a kick at tau after the previous frame moves the state by kick_direction(dt - tau); the covariance is
    # kick_std^2 times the mean of g g^T over tau (integrated here), not the kick just after the previous frame's
    from scipy.integrate import quad

    from geomono.smoothing import kick_covariance, kick_direction

    dt = 0.1
    exact = (
        np.array(
            [
                [
                    quad(
                        lambda tau, r=r, c=c: kick_direction(dt - tau, CFG)[r] * kick_direction(dt - tau, CFG)[c], 0, dt
                    )[0]
                    for c in range(3)
                ]
                for r in range(3)
            ]
        )
        * CFG.kick_std_rad_s**2
        / dt
    )
    np.testing.assert_allclose(kick_covariance(dt, CFG), exact, rtol=0.02, atol=1e-12)
    g = kick_direction(dt, CFG)
    start = CFG.kick_std_rad_s**2 * np.outer(g, g)
    assert kick_covariance(dt, CFG)[1, 1] < 0.5 * start[1, 1]  # a late kick has moved the angle less by the frame


def test_a_rejected_value_is_taken_as_a_bump_where_the_posterior_odds_favour_it():
    # bump_log_odds: Poisson bump prior and the kick's Gaussian against the outlier prior and its uniform density;
    # on either side of the innovation where the odds are 1 the filter takes the value as a bump or rejects it
    from scipy.optimize import brentq
    from scipy.stats import norm

    from geomono.smoothing import H_ANGLE, bump_log_odds, kick_covariance, measurement_noise

    std, fps = math.radians(0.03), 10.0
    state = initial_state()
    for k in range(30):
        state, _ = step(state, k / fps, Measurement(0.0, 0.0, std, std), CFG)
    ahead = predict(state, 30 / fps, CFG)
    R = measurement_noise(std, CFG)
    s = float(H_ANGLE[0] @ ahead.P[0] @ H_ANGLE[0]) + R
    centre = float(ahead.x[0, 0] + ahead.x[0, 1])
    dt = ahead.last_dt_s
    p_b = 1 - math.exp(-CFG.bump_rate_hz * dt)
    sk = s + float(H_ANGLE[0] @ kick_covariance(dt, CFG) @ H_ANGLE[0])
    for y in (math.radians(1.0), math.radians(3.0)):
        expected = math.log(p_b * (1 - CFG.outlier_probability) * norm.pdf(y, 0, math.sqrt(sk))) - math.log(
            CFG.outlier_probability * (1 - p_b) / (2 * CFG.outlier_range_rad)
        )
        assert bump_log_odds(y, s, dt, CFG) == pytest.approx(expected, rel=1e-9)
    edge = math.sqrt(CFG.gate_threshold(1) * s)
    y0 = brentq(lambda y: bump_log_odds(y, s, dt, CFG), edge, math.radians(10.0))
    assert ((y0 / math.sqrt(sk)) ** 2) < CFG.confirm_threshold()  # the kick explains values on both sides of y0
    for factor, status in ((0.97, "bump"), (1.03, "rejected")):
        new, out = update(ahead, Measurement(centre + factor * y0, None, std, None), CFG)
        assert out.status == status, (factor, out.status)
        if status == "rejected":
            assert new.alternative[0].origin == "kick"  # left for the next frame to confirm
        else:
            assert new.alternative[0].origin == "bump" and new.n_bumps == 1
    assert bump_log_odds(math.radians(3.0), s, dt, replace(CFG, bump_rate_hz=0.0)) == -math.inf
    narrow = replace(CFG, outlier_range_rad=math.radians(1.0))  # no outlier lands 2 deg away: a bump, whatever
    assert bump_log_odds(math.radians(2.0), s, dt, narrow) == math.inf


def test_the_bump_prior_is_validated():
    for bad in (
        {"bump_rate_hz": -0.1},
        {"bump_rate_hz": math.inf},
        {"outlier_probability": 0.0},
        {"outlier_probability": 1.0},
        {"outlier_range_rad": 0.0},
        {"outlier_range_rad": 4.0},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SmootherConfig(**bad)


def test_a_frame_without_an_estimate_or_a_second_input_of_the_same_time_leaves_the_bump_decision_alone():
    # review (session 37): the kick's interval was the last prediction step, so a predict-only frame before a bump
    # shrank it (the same prediction, another decision), and a second measurement of the same time was allowed a
    # second kick of its own. The interval is now the time since the angle's last measurement
    std = math.radians(0.03)

    def level(n=30):
        st = initial_state()
        for k in range(n):
            st, _ = step(st, k / 10, Measurement(0.0, 0.0, std, std), CFG)
        return st

    jump = Measurement(math.radians(4.0), 0.0, std, std)
    with_gap, _ = step(level(), 3.0, None, CFG)
    _, a = step(with_gap, 3.1, jump, CFG)
    _, b = step(level(), 3.1, jump, CFG)
    assert a.status == b.status == "bump"
    assert a.pitch_rad == pytest.approx(b.pitch_rad, abs=1e-12)
    state, first = step(level(), 3.0, Measurement(math.radians(3.0), 0.0, std, std), CFG)
    assert first.status == "bump"
    state, second = update(state, Measurement(math.radians(5.0), 0.0, std, std), CFG)  # the other input, same frame
    assert second.rejected == ("pitch",) and state.n_bumps == 1


def test_a_bump_the_next_value_does_not_continue_is_dropped_for_the_track_it_left():
    # review (session 37): after a bump taken at once, a next value that fits neither the bump nor the old track
    # (two precise wild values, 3 then -3 deg at 10 fps) left the filter on the bump, 4.5 deg off; it now goes back
    k0 = 30
    s, outs, err = with_wild([3.0, -3.0], fps=10.0, n=k0 + 20, k0=k0)
    assert outs[k0].status == "bump" and outs[k0 + 1].rejected == ("pitch",)
    assert np.max(np.abs(err[k0 + 1 :])) < 0.3
    assert s.counts()["bumps"] == 1 and s.counts()["reverted"] == 1
    state = initial_state()
    t, meas, _ = _wild_sequence([3.0, -3.0])
    for tk, m in zip(t, meas):  # the pure functions the same
        state, out = step(state, tk, m, CFG)
    assert (state.n_bumps, state.n_reverted) == (1, 1)
    assert math.degrees(out.pitch_rad) == pytest.approx(math.degrees(outs[-1].pitch_rad), abs=0.05)
    # with the look-ahead the bump's frame is put back on the track too
    truth = np.degrees(_wild_sequence([3.0, -3.0])[2])
    ahead = smooth_offline(t, meas)
    assert ahead[30].status == "revised" and np.max(np.abs(np.degrees([o.pitch_rad for o in ahead]) - truth)) < 0.3
