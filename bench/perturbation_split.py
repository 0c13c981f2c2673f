"""Where the classical estimate costs AP on level images: row (c) of ``bench/perturbation.py`` split by its error.

Reads the detections that a ``bench/perturbation.py --work WORK`` run wrote for the *original* (level)
images, rectified with the true attitude (b, ``WORK/original/gt/level``) and with the classical estimate
(c, ``WORK/original/classical/level``); runs the classical estimator again on each original image (its
truth is level, so the estimate is its error) and scores both rows, Car AP3D R40 in the level frame, on
the frames whose pitch and roll errors are both below a bound and on the rest.

Usage: python bench/perturbation_split.py --data VAL_ROOT --work WORK [--bound-deg 0.1]
"""

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from geomono.attitude import estimate_attitude
from geomono.images import read_image
from geomono.kitti import intrinsics_from_calib
from geomono.metrics import kitti_ap


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, help="the level KITTI root given to bench/perturbation.py")
    ap.add_argument("--work", required=True, type=Path, help="its --work folder")
    ap.add_argument("--bound-deg", type=float, default=0.1)
    args = ap.parse_args()
    errors = {}
    for img_path in sorted((args.data / "image_2").glob("*.png")):
        img = read_image(img_path)
        intr = intrinsics_from_calib(args.data / "calib" / f"{img_path.stem}.txt", img.shape[1], img.shape[0])
        a = estimate_attitude(img, intr)
        errors[img_path.stem] = (
            (abs(math.degrees(a.pitch_rad)), abs(math.degrees(a.roll_rad))) if a.valid else (math.inf, math.inf)
        )
    pe, re = (np.array([e[k] for e in errors.values()]) for k in (0, 1))
    print(
        f"{len(errors)} level frames of {args.data}: classical |error| median / p90 pitch "
        f"{np.median(pe):.3f} / {np.percentile(pe, 90):.3f} deg, "
        f"roll {np.median(re):.3f} / {np.percentile(re, 90):.3f} deg"
    )
    b = args.bound_deg
    subsets = {
        "all frames": list(errors),
        f"both errors < {b:g} deg": [s for s, (p, r) in errors.items() if p < b and r < b],
        f"an error >= {b:g} deg": [s for s, (p, r) in errors.items() if not (p < b and r < b)],
    }
    gt_dir = args.data / ("label_level" if (args.data / "label_level").is_dir() else "label_2")
    print(
        f"{'frames':<26}{'n':>5}  {'(b) AP3D@0.7 E/M/H':<22}{'(c) AP3D@0.7 E/M/H':<22}{'(b) AP3D@0.5':<22}(c) AP3D@0.5"
    )
    for name, frames in subsets.items():
        res = {
            method: kitti_ap.evaluate_folders(
                gt_dir, args.work / "original" / method / "level", frames=frames
            ).result.to_dict()
            for method in ("gt", "classical")
        }
        cells = [
            " ".join(f"{v:6.2f}" for v in res[method][key]["3d"]["R40"])
            for key in ("Car", "Car@0.5")
            for method in ("gt", "classical")
        ]
        print(f"{name:<26}{len(frames):>5}  " + "".join(f"{c:<22}" for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
