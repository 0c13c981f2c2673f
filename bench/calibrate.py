"""Benchmark of ``geomono calibrate``: synthetic drives with a known mount, and the real KITTI sequence 06 frames.

    python bench/calibrate.py [--seeds 5] [--data ../shared/data]

Prints three tables:

1. Synthetic drives (600 frames at 10 Hz, heading through 450 deg, 0.2 deg noise, 10 % one-sided outliers of
   +2..6 deg pitch and -1..4 deg roll, 5 % invalid): error of the recovered mount per fit method, side by side
   on the same drives.
2. Synthetic time offset (70 ms lag): the recovered offset.
3. The real sequence 06 frames (image_2 000012-14, 17; image_0 000435-436) with ``poses/06.txt``: the classical
   estimator's residuals to the poses before the fit (mount taken as level), after it, and held out
   (leave-one-out), per fit method; per frame; and the change between consecutive frames, which no
   mount affects.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calib.calibration import CalibrateConfig, calibrate  # noqa: E402
from calib.estimates import estimates_from_records  # noqa: E402
from calib.fit import FitConfig  # noqa: E402
from calib.odometry import read_poses, read_times  # noqa: E402
from calib.reference import reference_attitude  # noqa: E402
from calib.simulate import DriveConfig, simulate_drive  # noqa: E402

METHODS = ("huber", "tukey", "median", "mean")
SEQ06_INTRINSICS = (707.0912, 707.0912, 601.8873, 183.1104)  # sequences/06/intrinsics_derived.txt


def synthetic(seeds: int) -> None:
    print("## Synthetic drives: |mount error| in degrees (mean / max over seeds), all methods on the same drives")
    cfg = DriveConfig()
    errs = {m: [] for m in METHODS}
    times = []
    for seed in range(seeds):
        drive = simulate_drive(cfg, seed=seed)
        for m in METHODS:
            t0 = time.perf_counter()
            r = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit=FitConfig(method=m)))
            times.append(time.perf_counter() - t0)
            f = r.mount_fit
            errs[m].append(
                (
                    abs(math.degrees(f.pitch_rad) - cfg.mount_pitch_deg),
                    abs(math.degrees(f.roll_rad) - cfg.mount_roll_deg),
                )
            )
    print(f"{'method':<8} {'pitch mean':>10} {'pitch max':>10} {'roll mean':>10} {'roll max':>10}  within 0.05 deg")
    for m in METHODS:
        e = np.array(errs[m])
        ok = int(np.sum(np.all(e < 0.05, axis=1)))
        print(
            f"{m:<8} {e[:, 0].mean():>10.4f} {e[:, 0].max():>10.4f} {e[:, 1].mean():>10.4f} {e[:, 1].max():>10.4f}"
            f"  {ok}/{len(e)}"
        )
    print(f"(calibrate() on 600 frames incl. leave-one-out: {np.median(times) * 1e3:.0f} ms median)\n")


def time_offset(seeds: int) -> None:
    print("## Synthetic time offset: true 70 ms, search +-300 ms (body pitch 2 deg amplitude, 0.1 deg noise)")
    cfg = DriveConfig(time_offset_s=0.07, body_pitch_amp_deg=2.0, noise_deg=0.1)
    found = []
    for seed in range(seeds):
        drive = simulate_drive(cfg, seed=seed)
        r = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(fit_time_offset_max_s=0.3))
        found.append(r.time_offset.offset_s * 1e3)
    print("recovered offsets [ms]: " + ", ".join(f"{x:.1f}" for x in found) + "\n")


def real_seq06(data: Path) -> None:
    from geomono.attitude import AttitudeConfig, estimate_attitude
    from geomono.camera import Intrinsics
    from geomono.images import read_image

    odo = data / "kitti_odometry"
    poses = read_poses(odo / "poses" / "06.txt")
    times = read_times(odo / "sequences" / "06" / "times.txt")
    paths = sorted((odo / "sequences" / "06").glob("image_[02]/*.png"), key=lambda p: p.stem)
    records, ms = [], []
    for p in paths:
        img = read_image(p)
        h, w = img.shape[:2]
        att = estimate_attitude(img, Intrinsics(*SEQ06_INTRINSICS, w, h), AttitudeConfig())
        ms.append(att.time_ms)
        records.append(att.to_record(p.stem, str(p)))
    est = estimates_from_records(records)
    print(f"## Real KITTI sequence 06 frames ({len(paths)} images, classical estimator, {np.median(ms):.0f} ms/frame)")
    print(
        f"{'fit':<8} {'mount pitch':>11} {'mount roll':>10}  {'phase':<9} {'pitch rmse':>10} {'med':>6} {'p95':>6} "
        f"{'max':>6}  {'roll rmse':>9} {'med':>6} {'p95':>6} {'max':>6}"
    )
    results = {}
    for m in METHODS:
        r = calibrate(est, poses, times, CalibrateConfig(fit=FitConfig(method=m)))
        results[m] = r
        f = r.mount_fit
        for phase, (sp, sr) in (("before", r.stats_before), ("after", r.stats_after), ("held-out", r.stats_held_out)):
            print(
                f"{m:<8} {math.degrees(f.pitch_rad):>11.3f} {math.degrees(f.roll_rad):>10.3f}  {phase:<9} "
                f"{math.degrees(sp.rmse_rad):>10.3f} {math.degrees(sp.median_abs_rad):>6.3f} "
                f"{math.degrees(sp.p95_abs_rad):>6.3f} {math.degrees(sp.max_abs_rad):>6.3f}  "
                f"{math.degrees(sr.rmse_rad):>9.3f} {math.degrees(sr.median_abs_rad):>6.3f} "
                f"{math.degrees(sr.p95_abs_rad):>6.3f} {math.degrees(sr.max_abs_rad):>6.3f}"
            )
    r = results["huber"]
    seg = r.segment_error
    print(
        f"angular error (huber): {seg.deg_per_m:.4f} deg/m over {seg.n_segments} segments, "
        f"mean {seg.mean_length_m:.0f} m (pitch+roll only, mount fitted on these frames; not comparable to MonoEF's "
        "full odometry on seq 08: LTMVO 0.0142, MonoEF 0.0287 deg/m)"
    )
    po = r.poses_only
    print(
        f"cross-check, mount from poses/06.txt alone (min. variance over headings): pitch "
        f"{math.degrees(po.pitch_rad):.3f}, roll {math.degrees(po.roll_rad):.3f} deg"
    )
    verdicts = []
    for phase, (sp, sr) in (("in-sample", r.stats_after), ("left out one at a time", r.stats_held_out)):
        met = math.degrees(sp.rmse_rad) <= 0.2 and math.degrees(sr.rmse_rad) <= 0.2
        verdicts.append(f"{phase} {'MET' if met else 'NOT MET'}")
    print(f"target rmse <= 0.2 deg in pitch and roll after the fit (huber): {'; '.join(verdicts)}\n")

    print("per frame (huber): estimate / reference / residual, degrees; estimator std")
    ref = reference_attitude(r.association.R_0_i, r.mount_fit.pitch_rad, r.mount_fit.roll_rad)
    print(
        f"{'frame':<8} {'pitch est':>9} {'ref':>6} {'res':>6} {'std':>5}   "
        f"{'roll est':>8} {'ref':>6} {'res':>6} {'std':>5}"
    )
    for k, row in enumerate(r.association.rows):
        print(
            f"{est.frames[row]:<8} {math.degrees(est.pitch_rad[row]):>9.3f} {math.degrees(ref.pitch_rad[k]):>6.3f} "
            f"{math.degrees(r.residual_after[0][k]):>6.3f} {math.degrees(est.pitch_std_rad[row]):>5.2f}   "
            f"{math.degrees(est.roll_rad[row]):>8.3f} {math.degrees(ref.roll_rad[k]):>6.3f} "
            f"{math.degrees(r.residual_after[1][k]):>6.3f} {math.degrees(est.roll_std_rad[row]):>5.2f}"
        )
    print("\nconsecutive frames: change of the estimate minus change of the reference (independent of the mount)")
    idx = {int(est.pose_index[row]): k for k, row in enumerate(r.association.rows)}
    dps, drs = [], []
    for i in sorted(idx):
        if i + 1 in idx:
            a, b = idx[i], idx[i + 1]
            dp = math.degrees(r.residual_after[0][b] - r.residual_after[0][a])
            dr = math.degrees(r.residual_after[1][b] - r.residual_after[1][a])
            dps.append(dp)
            drs.append(dr)
            print(f"{i:06d} -> {i + 1:06d}: pitch {dp:+.3f}  roll {dr:+.3f}")
    if dps:
        rp, rr = np.sqrt(np.mean(np.square(dps))), np.sqrt(np.mean(np.square(drs)))
        print(f"rms over {len(dps)} pairs: pitch {rp:.3f}, roll {rr:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = ap.parse_args()
    synthetic(args.seeds)
    time_offset(min(args.seeds, 3))
    if (args.data / "kitti_odometry" / "poses" / "06.txt").is_file():
        real_seq06(args.data)
    else:
        print(f"(no real data at {args.data}: sequence 06 skipped)")


if __name__ == "__main__":
    main()
