"""Fit the attitude estimators' standard-deviation models (``geomono.uncertainty``) on calibration data.

The calibration folder is a synthetic ground-truth folder made for this purpose only (its seed is used
nowhere else: not in the detector's or the learned regressor's training, not in any benchmark):

    geomono synth --out WORK/calib_synth --frames 200 --seed 4242 --sigma-deg 1

Both estimators run on it (classical: ``AttitudeConfig()``; learned: the shipped weights, or
``--weights``); per method and angle, :func:`geomono.uncertainty.fit_std_model` fits
``std_cal = sqrt((scale * std)^2 + floor^2)``. The script prints the table (median ``|error| / std``
before and after, 0.674 = calibrated) and the ``DEFAULT_CALIBRATIONS`` literal to paste into
``geomono/uncertainty.py``. Whether the fit carries over to real data is checked by ``bench/compare.py``,
which prints the calibrated median ``|z|`` on every folder.

Usage: ``python bench/std_calibration.py [--work /tmp/std-cal] [--frames 200] [--seed 4242]``
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: E402
from geomono.compare import compare, errors_and_stds  # noqa: E402
from geomono.uncertainty import fit_std_model, median_abs_z  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/std-cal"))
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--weights", type=Path, default=None, help="learned regressor weights (default: shipped)")
    args = ap.parse_args()

    root = args.work / "calib_synth"
    if not (root / "attitude.csv").is_file():
        cmd = [sys.executable, "-m", "geomono", "synth", "--out", str(root), "--frames", str(args.frames)]
        cmd += ["--seed", str(args.seed), "--sigma-deg", "1", "--overwrite"]
        subprocess.run(cmd, check=True, cwd=REPO)

    from detector.attitude_net import load_default_estimator
    from geomono.errors import DetectorError

    try:
        learned = load_default_estimator(args.weights)
    except DetectorError as exc:
        ap.error(str(exc))
    estimators = {
        "classical": lambda im, intr: estimate_attitude(im, intr, AttitudeConfig()),
        "learned": learned.estimate,
    }
    report = compare(root, estimators, ["classical", "learned"])
    print(f"calibration folder: {root} ({len(report.frames)} frames, seed {args.seed}, sigma 1 deg)")
    print(
        f"{'method':<10}{'angle':<6}{'n':>5}{'med |err| deg':>15}{'med std deg':>13}"
        f"{'|z| before':>12}{'scale':>8}{'floor deg':>11}{'|z| after':>11}"
    )
    fitted = {}
    for m, results in report.results.items():
        fitted[m] = {}
        for a in ("pitch", "roll"):
            err, std = errors_and_stds(results, a)
            model = fit_std_model(err, std)
            fitted[m][a] = model
            cal = model.apply_array(std)
            print(
                f"{m:<10}{a:<6}{err.size:>5}{np.degrees(np.median(np.abs(err))):>15.3f}"
                f"{np.degrees(np.nanmedian(std)):>13.3f}{median_abs_z(err, std):>12.2f}"
                f"{model.scale:>8.3f}{math.degrees(model.floor_rad):>11.4f}{median_abs_z(err, cal):>11.2f}"
            )
    print("\nDEFAULT_CALIBRATIONS = {")
    for m, d in fitted.items():
        parts = ", ".join(
            f"{a}=StdModel({d[a].scale:.4g}, math.radians({round(math.degrees(d[a].floor_rad), 4):.4g}))"
            for a in ("pitch", "roll")
        )
        print(f'    "{m}": StdCalibration({parts}),')
    print("}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
