"""Benchmark: Kalman smoothing of pitch/roll vs the single-frame estimates on simulated drives.

The measurements are simulated here, seeded, so that their noise, its reported std and the outliers are known
(``--synth``/``--run`` below score a ``geomono synth --sequence`` drive through the real estimator instead):
truth = mounting offset (slow random walk) + suspension motion (damped oscillations after bumps at
random times + small road texture); measurements at ~30 fps with jittered timestamps, per-frame noise
whose standard deviation the "estimator" reports (with a +-30% error in that report), confidently
wrong outliers, dropped frames (invalid estimates) and one 3 s gap. Compared side by side on the same
measurements: raw single-frame values, an exponential moving average (alpha 0.3, the obvious peer),
the Kalman filter (``geomono.smoothing``, default configuration: fast_std 1 deg) and the same filter
with fast_std 0.5 deg ("Kalman .5", ``geomono run --smooth-fast-std-deg 0.5``).

Metrics (degrees, milliseconds), over frames where a method has a value:
rmse, p95 of |error|, jitter = mean |frame-to-frame change of the error|, lag = the time shift that best
aligns the estimate with the truth (least median |difference|) in the 1.5 s after each bump
(0 = no delay; a frame is ~33 ms),
outliers rejected by the gate (frames with an outlier where it rejected at least one angle, of those
injected; and in brackets frames without one where it rejected an angle).

Run: ``nice -n 10 python bench/smoothing.py [--seeds 5]``. On a synthetic drive with the real estimator:
``geomono synth --out D --frames 150 --seed 2 --sequence; geomono run D --out R --calib D/calib/000000.txt;
python bench/smoothing.py --synth D --run R``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from geomono.smoothing import AttitudeSmoother, Measurement, SmootherConfig, smooth_offline

SCENARIOS = {
    # name: (bumps per minute, bump amplitude deg, meas std deg range, outlier rate, dropout rate[, fps])
    "highway": (6, (0.3, 1.0), (0.1, 0.4), 0.02, 0.05),
    "rough road": (40, (0.5, 2.0), (0.1, 0.4), 0.02, 0.05),
    "noisy estimator": (15, (0.5, 1.5), (0.6, 1.5), 0.05, 0.10),
    "many outliers": (15, (0.5, 1.5), (0.1, 0.4), 0.15, 0.10),
    # bumps faster than the filter's model at 10 fps (as on a 'geomono synth --sequence' drive), seen by a
    # precise estimator: the case the confirmation rule is for, with outliers as well
    "hard bumps 10 fps": (20, (2.0, 5.0), (0.03, 0.1), 0.05, 0.05, 10.0),
}


def simulate(seed: int, scenario: str, duration_s: float = 60.0, onset: str = "between"):
    """One drive: times (N,), truth (2, N) rad, measurements list, bump onsets (list of (angle, k)), outlier mask.

    ``onset``: ``"between"`` starts each bump at a uniform random time in the interval before its frame ``k``, as a
    road's bumps come; ``"frame"`` starts it on frame ``k``'s time (sessions before 37: the case the filter's kick
    hypothesis, a kick just after the previous frame, models exactly). The onsets' fractions come from their own
    generator, so the two give the same drives, outliers and noise otherwise.
    """
    if onset not in ("between", "frame"):
        raise ValueError(f"onset must be 'between' or 'frame', got {onset!r}")
    rate, amp_deg, std_deg, p_out, p_drop, *rest = SCENARIOS[scenario]
    fps = rest[0] if rest else 30.0
    rng = np.random.default_rng(seed)
    n = int(duration_s * fps)
    dt = 1.0 / fps * (1.0 + 0.2 * (rng.random(n) - 0.5))
    t = np.cumsum(dt) - dt[0]
    t[n // 2 :] += 3.0  # a 3 s gap: the filter must restart
    offset = np.radians([1.2, -0.6])[:, None] + np.cumsum(rng.normal(0, math.radians(0.003), (2, n)), axis=1)
    fast = np.zeros((2, n))
    onsets = []
    onset_rng = np.random.default_rng([seed, 37])
    n_bumps = rng.poisson(rate * duration_s / 60.0)
    for _ in range(n_bumps):
        k0 = int(rng.integers(int(fps), n - 2 * int(fps)))
        a = 0 if rng.random() < 0.7 else 1  # pitch bumps more often than roll
        amp = math.radians(rng.uniform(*amp_deg)) * rng.choice([-1, 1]) * (1.0 if a == 0 else 0.6)
        f_hz, zeta = rng.uniform(1.0, 1.5), rng.uniform(0.2, 0.4)
        early = onset_rng.random() * dt[k0] if onset == "between" else 0.0  # how long before frame k0 it starts
        tau = t[k0:] - t[k0] + early
        wd = 2 * math.pi * f_hz * math.sqrt(1 - zeta**2)
        fast[a, k0:] += amp * np.exp(-zeta * 2 * math.pi * f_hz * tau) * np.sin(wd * tau)
        onsets.append((a, k0, amp))
    texture = rng.normal(0, 1, (2, n))
    for a in range(2):  # band-limited road texture, ~0.05 deg
        texture[a] = np.convolve(texture[a], np.ones(5) / 5, mode="same") * math.radians(0.05) * math.sqrt(5)
    truth = offset + fast + texture
    meas, outlier = [], np.zeros(n, bool)
    for k in range(n):
        if rng.random() < p_drop:
            meas.append(None)
            continue
        std_true = np.radians(rng.uniform(*std_deg, 2))
        z = truth[:, k] + rng.normal(0, std_true)
        if rng.random() < p_out:
            z = z + np.radians(rng.uniform(4, 15, 2) * rng.choice([-1, 1], 2))
            outlier[k] = True
        reported = std_true * np.exp(rng.normal(0, 0.3, 2))
        meas.append(Measurement(float(z[0]), float(z[1]), float(reported[0]), float(reported[1])))
    return t, truth, meas, onsets, outlier


def kalman_configs(config: SmootherConfig) -> dict[str, SmootherConfig]:
    """The filter configurations compared: default and fast_std 0.5 deg, each with and without confirmation."""
    half = replace(config, fast_std_rad=math.radians(0.5))
    return {
        "Kalman": config,
        "Kalman (no confirm)": replace(config, confirm_probability=None),
        "Kalman .5": half,
        "Kalman .5 (no confirm)": replace(half, confirm_probability=None),
    }


def run_methods(t, meas, config: SmootherConfig):
    """(2, N) estimates (NaN where none) of raw, EMA and the Kalman filters; per filter its rejections and counts.

    Returns ``(estimates, rejected, counts, bumped)``: ``rejected[name]`` (N,) bool, a frame where the filter
    rejected at least one angle; ``counts[name]`` its :meth:`AttitudeSmoother.counts`; ``bumped[name]`` (N,) bool, a
    frame of status ``bump`` (a rejected angle taken at once as a bump).
    """
    n = len(meas)
    raw = np.full((2, n), np.nan)
    ema = np.full((2, n), np.nan)
    state = None
    for k, m in enumerate(meas):
        if m is not None:
            raw[:, k] = (m.pitch_rad, m.roll_rad)
            state = raw[:, k].copy() if state is None else 0.7 * state + 0.3 * raw[:, k]
        if state is not None:
            ema[:, k] = state
    ests = {"raw": raw, "EMA 0.3": ema}
    rejected, counts, bumped = {}, {}, {}
    for name, cfg in kalman_configs(config).items():
        smoother = AttitudeSmoother(cfg)
        est = np.full((2, n), np.nan)
        rej = np.zeros(n, bool)
        bump = np.zeros(n, bool)
        bumps_before = 0
        for k, m in enumerate(meas):
            out = smoother.step(t[k], m)
            rej[k] = bool(out.rejected)  # either angle
            bumps = smoother.counts()["bumps"]
            bump[k] = bumps > bumps_before  # (status "bump" only where no angle confirms or restarts)
            bumps_before = bumps
            if out.valid:
                est[:, k] = (out.pitch_rad, out.roll_rad)
        ests[name], rejected[name], counts[name] = est, rej, smoother.counts()
        bumped[name] = bump
        if name == "Kalman":
            ests["Kalman + look-ahead"] = look_ahead(t, meas, cfg)
    return ests, rejected, counts, bumped


def look_ahead(t, meas, config: SmootherConfig) -> np.ndarray:
    """(2, N) estimates of :func:`geomono.smoothing.smooth_offline` (the filter with a one-frame look-ahead)."""
    est = np.full((2, len(meas)), np.nan)
    for k, out in enumerate(smooth_offline(t, meas, config)):
        if out.valid:
            est[:, k] = (out.pitch_rad, out.roll_rad)
    return est


def lag_s(t, truth, est, onsets, max_lead=6, max_lag=15):
    """Delay of the estimate behind the truth around bumps, s (NaN without bumps, or without estimates in them).

    The frame shift (times the mean frame time) that best aligns ``est[k + shift]`` with ``truth[k]``
    (least median absolute difference, so that outliers do not decide) over the 1.5 s after each bump.
    """
    n = truth.shape[1]
    end = lambda k0: int(np.searchsorted(t, t[k0] + 1.5))  # noqa: E731
    # (from frame max_lead on: an earlier onset's shifted frames would wrap to the drive's end)
    windows = [(a, np.arange(max(k0, max_lead), min(end(k0), n - max_lag))) for a, k0, _ in onsets]
    if not windows:
        return float("nan")
    best, best_shift = np.inf, 0
    for shift in range(-max_lead, max_lag + 1):
        d = np.concatenate([est[a, k + shift] - truth[a, k] for a, k in windows])
        d = d[~np.isnan(d)]
        mad = np.median(np.abs(d)) if d.size else np.inf
        if mad < best:
            best, best_shift = mad, shift
    if not np.isfinite(best):  # no estimate in any window at any shift: nothing to align (it read 0 ms)
        return float("nan")
    return best_shift * float(np.mean(np.diff(t[: n // 2])))


def metrics(t, truth, est, onsets):
    """rmse, p95, jitter (deg) and mean lag (ms) of one method on one drive."""
    err = np.degrees(est - truth)
    ok = ~np.isnan(err)
    e = err[ok]
    jit = []
    for a in range(2):
        ea = err[a][ok[a]]
        jit.append(np.mean(np.abs(np.diff(ea))) if ea.size > 1 else np.nan)
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "p95": float(np.percentile(np.abs(e), 95)),
        "jitter": float(np.nanmean(jit)),
        "lag_ms": 1000 * lag_s(t, truth, est, onsets),
        "coverage": float(ok.mean()),
    }


#: A synthetic drive's bumps, read off its truth: the frames whose change from the frame before is at or above this
#: quantile of an angle's changes (0.95: the top 5 %).
BUMP_QUANTILE = 0.95


def synth_drive_table(synth_dir: Path, run_dir: Path, config: SmootherConfig) -> None:
    """Raw vs smoothed on a ``geomono synth --sequence`` drive run through ``geomono run`` (real estimator).

    The filter is re-fed the stored raw measurements of ``run_dir/frames.jsonl`` with each
    configuration; the truth is ``synth_dir/attitude.csv``. "bias-free" columns remove each method's
    mean error first (the estimator's pitch is measured to gravity-ish vertical structure, the truth
    to the local road: they differ by the road grade). "lag ms": :func:`lag_s` in the 1.5 s after each of the
    drive's bumps, read off the truth (the frames where an angle's frame-to-frame change is in its top
    :data:`BUMP_QUANTILE`; the drive's own bump times are not written), both angles together.
    """
    import csv
    import json

    from geomono.run_folder import measurement_from_record

    recs = [json.loads(x) for x in (run_dir / "frames.jsonl").read_text().splitlines()]
    truth = {
        r["frame"]: (float(r["pitch_deg"]), float(r["roll_deg"]))
        for r in csv.DictReader((synth_dir / "attitude.csv").open())
    }
    gt = np.array([truth[r["frame"]] for r in recs])
    raw = np.array([[np.nan if r[k] is None else r[k] for k in ("pitch_raw_deg", "roll_raw_deg")] for r in recs])
    methods, counts = {"raw": raw}, {}
    for name, cfg in kalman_configs(config).items():
        sm = AttitudeSmoother(cfg)
        est = []
        for r in recs:
            out = sm.step(r["t_s"], measurement_from_record(r))
            est.append((out.pitch_rad, out.roll_rad) if out.valid else (np.nan, np.nan))
        methods[name] = np.degrees(np.array(est, np.float64))
        counts[name] = sm.counts()
        if name == "Kalman":
            times = [r["t_s"] for r in recs]
            methods["Kalman + look-ahead"] = np.degrees(
                look_ahead(times, [measurement_from_record(r) for r in recs], cfg).T
            )
    t = np.array([r["t_s"] for r in recs], np.float64)
    steps = np.abs(np.diff(gt, axis=0))
    onsets = [
        (a, k + 1, None)
        for a in range(2)
        for k in np.flatnonzero(steps[:, a] >= np.quantile(steps[:, a], BUMP_QUANTILE))
    ]
    print(f"\n{synth_dir}: {len(recs)} frames, truth std pitch/roll {gt.std(0)[0]:.2f}/{gt.std(0)[1]:.2f} deg")
    print(
        "| method                 | rmse pitch | rmse roll | bias-free pitch | bias-free roll | jitter pitch "
        "| jitter roll | max abs err pitch | lag ms | rejected | confirmed | bumps |"
    )
    print(
        "|------------------------|------------|-----------|-----------------|----------------|--------------"
        "|-------------|-------------------|--------|----------|-----------|"
    )
    for name, est in methods.items():
        e = est - gt
        rm = np.sqrt(np.nanmean(e**2, axis=0))
        bf = np.sqrt(np.nanmean((e - np.nanmean(e, axis=0)) ** 2, axis=0))
        jit = np.nanmean(np.abs(np.diff(e, axis=0)), axis=0)
        c = counts.get(name)
        rej = f"{c['rejected_angles']:8d}" if c else f"{'-':>8}"
        conf = f"{c['confirmed']:9d} | {c['bumps']:5d}" if c else f"{'-':>9} | {'-':>5}"
        lag_ms = 1000 * lag_s(t, gt.T, est.T, onsets)
        print(
            f"| {name:<22} | {rm[0]:10.3f} | {rm[1]:9.3f} | {bf[0]:15.3f} | {bf[1]:14.3f} | "
            f"{jit[0]:12.3f} | {jit[1]:11.3f} | {np.nanmax(np.abs(e[:, 0])):17.3f} | {lag_ms:6.0f} | {rej} | {conf} |"
        )


def kick_sweep(seeds: int, synth_runs: list[tuple[Path, Path]], config: SmootherConfig, onset: str = "between") -> None:
    """The choice of ``kick_std_rad_s``: per value, rmse and confirmations on the simulated drives and synth runs."""
    import csv
    import json

    from geomono.run_folder import measurement_from_record

    drives = []
    for synth_dir, run_dir in synth_runs:
        recs = [json.loads(x) for x in (run_dir / "frames.jsonl").read_text().splitlines()]
        truth = {r["frame"]: float(r["pitch_deg"]) for r in csv.DictReader((synth_dir / "attitude.csv").open())}
        drives.append((synth_dir.name, recs, np.array([truth[r["frame"]] for r in recs])))
    cols = [f"{sc} rmse (conf.)" for sc in SCENARIOS] + [f"{name} pitch rmse (conf.)" for name, _, _ in drives]
    print(
        f"kick_std sweep, confirm_probability {config.confirm_probability}, {seeds} seeds per scenario; "
        "rmse deg (confirmations+reverts+bumps)"
    )
    print("| kick_std deg/s | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for kick in (None, 10.0, 20.0, 30.0, 50.0, 100.0):
        cfg = config if kick is None else replace(config, kick_std_rad_s=math.radians(kick))
        if kick is None:
            cfg = replace(cfg, confirm_probability=None)
        cells = []
        for scenario in SCENARIOS:
            rm, conf = [], 0
            for seed in range(seeds):
                t, truth, meas, onsets, _ = simulate(seed, scenario, onset=onset)
                sm = AttitudeSmoother(cfg)
                est = np.full((2, len(meas)), np.nan)
                for k, m in enumerate(meas):
                    out = sm.step(t[k], m)
                    if out.valid:
                        est[:, k] = (out.pitch_rad, out.roll_rad)
                rm.append(metrics(t, truth, est, onsets)["rmse"])
                conf += sm.counts()["confirmed"] + sm.counts()["reverted"] + sm.counts()["bumps"]
            cells.append(f"{np.mean(rm):.3f} ({conf})")
        for _, recs, gt in drives:
            sm = AttitudeSmoother(cfg)
            est = []
            for r in recs:
                out = sm.step(r["t_s"], measurement_from_record(r))
                est.append(out.pitch_rad if out.valid else np.nan)
            e = np.degrees(np.array(est, np.float64)) - gt
            n = sm.counts()["confirmed"] + sm.counts()["reverted"] + sm.counts()["bumps"]
            cells.append(f"{np.sqrt(np.nanmean(e**2)):.3f} ({n})")
        print(f"| {'off' if kick is None else f'{kick:.0f}'} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--synth", type=Path, metavar="DIR", help="a 'geomono synth --sequence' folder ...")
    ap.add_argument("--run", type=Path, metavar="DIR", help="... and the 'geomono run' output on it")
    ap.add_argument(
        "--kick-sweep",
        nargs="*",
        metavar="SYNTH:RUN",
        help="sweep SmootherConfig.kick_std_rad_s on the simulated drives and these synth/run folder pairs",
    )
    ap.add_argument(
        "--confirm-probability", type=float, default=None, help="SmootherConfig.confirm_probability (default: its own)"
    )
    ap.add_argument(
        "--onset",
        choices=("between", "frame"),
        default="between",
        help="where a simulated bump starts: at a random time between two frames (default) or on a frame's time "
        "(the tables before session 37)",
    )
    args = ap.parse_args()
    config = SmootherConfig()
    if args.confirm_probability is not None:
        config = replace(config, confirm_probability=args.confirm_probability)
    if args.kick_sweep is not None:
        kick_sweep(
            args.seeds, [tuple(Path(p) for p in pair.split(":")) for pair in args.kick_sweep], config, args.onset
        )
        return
    if args.synth and args.run:
        synth_drive_table(args.synth, args.run, config)
        return
    print(
        f"{args.seeds} seeded 60 s drives per scenario at ~30 fps, bumps starting "
        f"{'between frames' if args.onset == 'between' else 'on frames'}; "
        "errors in degrees over pitch and roll"
    )
    header = (
        f"| {'scenario':<16} | {'method':<22} | {'rmse deg':>8} | {'p95 deg':>7} | {'jitter deg':>10} | "
        f"{'lag ms':>6} | {'coverage':>8} | {'outliers rejected':>23} | {'confirmed':>9} | "
        f"{'bumps (outliers)':>16} |"
    )
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    totals: dict[str, list[int]] = {}
    for scenario in SCENARIOS:
        acc: dict[str, list[dict]] = {}
        injected = 0
        # name -> [caught, inliers rejected, confirmed, bump frames, of them with an outlier]
        caught: dict[str, list[int]] = {}
        for seed in range(args.seeds):
            t, truth, meas, onsets, outlier = simulate(seed, scenario, onset=args.onset)
            ests, rejected, counts, bumped = run_methods(t, meas, config)
            for name, est in ests.items():
                acc.setdefault(name, []).append(metrics(t, truth, est, onsets))
            injected += int(outlier.sum())
            for name, rej in rejected.items():
                c = caught.setdefault(name, [0, 0, 0, 0, 0])
                c[0] += int((rej & outlier).sum())
                c[1] += int((rej & ~outlier).sum())
                c[2] += counts[name]["confirmed"]
                c[3] += int(bumped[name].sum())
                c[4] += int((bumped[name] & outlier).sum())
        for name, rows in acc.items():
            mean = {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}
            rej, conf, bumps = "-", "-", "-"
            if name in caught:
                c = caught[name]
                rej, conf, bumps = f"{c[0]}/{injected} (+{c[1]} inliers)", str(c[2]), f"{c[3]} ({c[4]})"
                tot = totals.setdefault(name, [0, 0, 0, 0])
                tot[0] += c[0]
                tot[1] += injected
                tot[2] += c[1]
                tot[3] += c[2]
            print(
                f"| {scenario:<16} | {name:<22} | {mean['rmse']:8.3f} | {mean['p95']:7.3f} | {mean['jitter']:10.3f} | "
                f"{mean['lag_ms']:6.0f} | {mean['coverage']:8.2f} | {rej:>23} | {conf:>9} | {bumps:>16} |"
            )
    for name, (c, inj, fr, conf) in totals.items():
        print(f"{name}: {c}/{inj} injected outliers rejected, {fr} inlier frames rejected, {conf} confirmations")


if __name__ == "__main__":
    main()
