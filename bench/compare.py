"""Benchmark: classical vs learned vs fused attitude on perturbed real KITTI frames, YUD and a synthetic drive.

Perturbed KITTI: each frame of ``kitti_object/training`` is warped by seeded rotations with pitch and
roll drawn from N(0, sigma) (the MonoEF protocol, paper Sec. 4.2) through ``geomono.rectify.perturb_image``;
the ground truth is the applied rotation (a KITTI camera is level to within its mounting offset).
The held-out frames (000012-000014, never seen in training) and the training frames (000000-000011)
are reported separately. YUD: the 51 images of the training split, converted by
:func:`geomono.compare.write_yud_root`. Synthetic: any ground-truth folder given with ``--synth``.
After each folder's table: whether the fusion beats its better input, and as a diagnostic the best
weighted mean of the two with one fixed weight, the weight chosen with the truth (:func:`best_constant_weight`).

    nice -n 10 python bench/compare.py --work /tmp/compare-bench --per-frame 20
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from detector.attitude_train import VAL_KITTI_FRAMES as HELD_OUT  # noqa: E402  (the frames training holds out)
from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: E402
from geomono.compare import (  # noqa: E402
    compare,
    errors_and_stds,
    format_table,
    fuse_frame,
    write_attitude_csv,
    write_plots,
    write_yud_root,
)
from geomono.images import read_image  # noqa: E402
from geomono.kitti import intrinsics_from_calib  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.metrics.attitude import recovered_perturbation_error  # noqa: E402
from geomono.rectify import perturb_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles  # noqa: E402
from geomono.uncertainty import DEFAULT_CALIBRATIONS, calibrations_for, median_abs_z  # noqa: E402


def perturbed_kitti_root(src: Path, out: Path, frames: list[str], per_frame: int, sigma_deg: float, seed: int) -> Path:
    """Warp each frame ``per_frame`` times by ``Rz(roll) Rx(pitch)``, angles ~ N(0, sigma): a ground-truth folder."""
    rng = np.random.default_rng(seed)
    if out.exists():
        shutil.rmtree(out)
    (out / "image_2").mkdir(parents=True)
    (out / "calib").mkdir()
    rows = []
    import cv2

    for name in frames:
        image = read_image(src / "image_2" / f"{name}.png")
        calib = src / "calib" / f"{name}.txt"
        intr = intrinsics_from_calib(calib, image.shape[1], image.shape[0])
        for k in range(per_frame):
            p, r = np.radians(rng.normal(0.0, sigma_deg, 2))
            warped = perturb_image(image, intr.K, R_cam_level_from_angles(p, r))
            stem = f"{name}_{k:02d}"
            cv2.imwrite(str(out / "image_2" / f"{stem}.png"), warped.image)
            shutil.copyfile(calib, out / "calib" / f"{stem}.txt")
            rows.append((stem, float(p), float(r)))
    write_attitude_csv(out / "attitude.csv", rows)
    return out


def _finite(x) -> float | None:
    """``x`` as a float, None where it is None or not finite (the JSON is strict: no NaN)."""
    return None if x is None or not math.isfinite(x) else float(x)


def _num(x, spec: str) -> str:
    """``x`` formatted by ``spec``, ``-`` where there is no number (a method that failed every frame)."""
    width = "".join(ch for ch in spec.split(".")[0] if ch.isdigit())
    return format(x, spec) if x is not None else "-".rjust(int(width or 0))


def recovered_table(kitti: Path, report, estimators: dict, methods: list[str]) -> dict:
    """Errors of the *recovered rotation*: estimate(warped) composed against estimate(original) vs the applied one.

    Removes each base frame's own (unknown, not exactly level) attitude from the score: the error is
    ``recovered_perturbation_error(est_orig, est_warped, applied)`` (``geomono.metrics.attitude``).
    """
    bases = sorted({r.frame.rsplit("_", 1)[0] for r in report.results[methods[0]]})
    orig = {}
    for name in bases:
        image = read_image(kitti / "image_2" / f"{name}.png")
        intr = intrinsics_from_calib(kitti / "calib" / f"{name}.txt", image.shape[1], image.shape[0])
        est = {m: estimators[m](image, intr) for m in ("classical", "learned")}
        est["fused"] = fuse_frame(
            [est["learned"], est["classical"]],
            calibrations=calibrations_for(("learned", "classical")),
        )
        orig[name] = est
    out = {}
    print(
        f"{'recovered rotation':<19}{'fail%':>7}"
        f"{'pitch med':>10}{'p90':>7}{'max':>7}{'roll med':>10}{'p90':>7}{'max':>7}"
    )
    for m in methods:
        errs, fails = [], 0
        for r in report.results[m]:
            o = orig[r.frame.rsplit("_", 1)[0]][m]
            a = r.attitude
            if not (a.valid and o.valid):
                fails += 1
                continue
            e = recovered_perturbation_error(
                (o.pitch_rad, o.roll_rad), (a.pitch_rad, a.roll_rad), (r.truth_pitch_rad, r.truth_roll_rad)
            )
            errs.append(np.degrees(np.abs(e)))
        e = np.array(errs).reshape(-1, 2)
        rec = {"failure_rate": fails / len(report.results[m])}
        for i, a in enumerate(("pitch", "roll")):
            rec[f"{a}_median_abs_err_deg"] = float(np.median(e[:, i])) if len(e) else None
            rec[f"{a}_p90_abs_err_deg"] = float(np.percentile(e[:, i], 90)) if len(e) else None
            rec[f"{a}_max_abs_err_deg"] = float(np.max(e[:, i])) if len(e) else None
        out[m] = rec
        print(
            f"{m:<19}{100 * rec['failure_rate']:>7.1f}"
            + "".join(
                _num(rec[f"{a}_median_abs_err_deg"], ">10.3f")
                + _num(rec[f"{a}_p90_abs_err_deg"], ">7.2f")
                + _num(rec[f"{a}_max_abs_err_deg"], ">7.2f")
                for a in ("pitch", "roll")
            )
        )
    return out


def calibration_check(report) -> dict:
    """Median ``|error| / std`` of the base methods, reported and calibrated (0.674 = calibrated Gaussian).

    The calibrations (``DEFAULT_CALIBRATIONS``) were fitted on a separate synthetic folder
    (``bench/std_calibration.py``); this shows how well they carry over to each folder.
    """
    out = {}
    parts = []
    for m in ("classical", "learned"):
        rec = {}
        for a in ("pitch", "roll"):
            err, std = errors_and_stds(report.results[m], a)
            cal = getattr(DEFAULT_CALIBRATIONS[m], a).apply_array(std)
            rec[a] = {"reported": _finite(median_abs_z(err, std)), "calibrated": _finite(median_abs_z(err, cal))}
            parts.append(f"{m} {a} {_num(rec[a]['reported'], '.2f')} -> {_num(rec[a]['calibrated'], '.2f')}")
        out[m] = rec
    print("  median |err|/std, reported -> calibrated (0.67 = calibrated): " + ", ".join(parts))
    return out


def best_constant_weight(report, angle: str) -> dict:
    """The weighted mean ``(1 - w) classical + w learned`` with the lowest median |error|, ``w`` picked with the truth.

    A diagnostic, not a method: it bounds what any fusion with one fixed weight can reach on this folder
    (the Kalman fusion's weights vary per frame with the calibrated stds). Also the two methods'
    error correlation: correlated errors leave a weighted mean little to gain.
    Frames where either method has no estimate of ``angle`` are left out.
    """

    def err(r):
        e = getattr(r, f"{angle}_err_rad")
        return math.nan if (e is None or not r.attitude.valid) else e

    c = np.array([err(r) for r in report.results["classical"]], dtype=np.float64)
    ln = np.array([err(r) for r in report.results["learned"]], dtype=np.float64)
    ok = np.isfinite(c) & np.isfinite(ln)
    c, ln = np.degrees(c[ok]), np.degrees(ln[ok])
    corr = _finite(np.corrcoef(c, ln)[0, 1]) if len(c) > 2 else None
    if not len(c):  # no frame where both estimated the angle
        return {"weight_learned": None, "median_abs_err_deg": None, "error_correlation": corr}
    weights = np.linspace(0.0, 1.0, 101)
    medians = np.array([np.median(np.abs((1.0 - w) * c + w * ln)) for w in weights])
    k = int(np.argmin(medians))
    return {"weight_learned": float(weights[k]), "median_abs_err_deg": float(medians[k]), "error_correlation": corr}


def main() -> int:
    """Build the folders, run the comparison on each, print tables, write JSON and plots under --work."""
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/compare-bench"))
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--per-frame", type=int, default=20, help="perturbed copies of each held-out KITTI frame")
    ap.add_argument("--per-train-frame", type=int, default=3, help="perturbed copies of each training KITTI frame")
    ap.add_argument("--sigma-deg", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--synth", type=Path, action="append", default=[], help="a synthetic ground-truth folder")
    ap.add_argument("--skip-yud", action="store_true")
    ap.add_argument("--weights", type=Path, default=None)
    args = ap.parse_args()

    from detector.attitude_net import load_default_estimator
    from geomono.errors import DetectorError

    try:
        learned = load_default_estimator(args.weights)
    except DetectorError as exc:
        ap.error(str(exc))
    config = AttitudeConfig(seed=args.seed)
    estimators = {"classical": lambda im, intr: estimate_attitude(im, intr, config), "learned": learned.estimate}
    methods = ["classical", "learned", "fused"]

    kitti = args.data / "kitti_object" / "training"
    train_frames = [f"{i:06d}" for i in range(12)]
    sets = {
        "kitti_heldout": perturbed_kitti_root(
            kitti, args.work / "kitti_heldout", list(HELD_OUT), args.per_frame, args.sigma_deg, args.seed
        ),
        "kitti_train": perturbed_kitti_root(
            kitti, args.work / "kitti_train", train_frames, args.per_train_frame, args.sigma_deg, args.seed + 1
        ),
    }
    if not args.skip_yud:
        sets["yud_train"] = write_yud_root(args.data / "yud", args.work / "yud_train")
    for i, s in enumerate(args.synth):
        sets[f"synth{i}" if len(args.synth) > 1 else "synth"] = s
    summary = {}
    for name, root in sets.items():
        ms = methods + (["fused_kalman"] if (Path(root) / "times.txt").is_file() else [])
        report = compare(root, estimators, ms)
        print(f"\n## {name}: {root} ({len(report.frames)} frames)")
        print(format_table(report.summaries))
        write_plots(report, args.work / "plots" / name)
        doc = report.to_json()
        (args.work / f"{name}.json").write_text(json.dumps(doc, indent=1, allow_nan=False))
        summary[name] = doc["methods"]
        summary[name + "_calibration"] = calibration_check(report)
        if name.startswith("kitti"):
            summary[name + "_recovered"] = recovered_table(kitti, report, estimators, methods)
        best = {
            a: min(methods[:2], key=lambda m: doc["methods"][m][f"{a}_median_abs_err_deg"] or math.inf)
            for a in ("pitch", "roll")
        }
        for a in ("pitch", "roll"):
            fused = doc["methods"]["fused"][f"{a}_median_abs_err_deg"]
            other = doc["methods"][best[a]][f"{a}_median_abs_err_deg"]
            bound = best_constant_weight(report, a)
            summary.setdefault(name + "_best_constant_weight", {})[a] = bound
            better = fused is not None and (other is None or fused < other)
            print(
                f"  {a}: fused median {_num(fused, '.3f')} deg vs best input ({best[a]}) {_num(other, '.3f')} deg -> "
                f"{'fusion better' if better else 'fusion NOT better'}; best fixed weight on learned, "
                f"chosen with the truth: {_num(bound['weight_learned'], '.2f')} -> "
                f"{_num(bound['median_abs_err_deg'], '.3f')} deg "
                f"(error correlation {_num(bound['error_correlation'], '+.2f')})"
            )
    (args.work / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
