"""Backs two README statements about the learned estimator (session 36; they had no kept output).

1. Past its trained range (|pitch|, |roll| <= 5 deg) it saturates without saying so: on `geomono synth --sigma-deg 8`
   frames (seed 0, 40 frames) the frames whose true |pitch| passes 6 deg, with what it reads.
2. Small images: six `geomono synth` frames (seed 0) resized with their K to 1242, 186 and 124 px across, the median
   |roll error| against attitude.csv, over the frames with a valid estimate.

    python bench/results/learned_limits_probe_s36.py /tmp/s36/probe     (a work folder; writes two synth roots)
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from detector.attitude_net import load_default_estimator
from geomono.images import read_image, resize
from geomono.kitti import intrinsics_from_calib, read_attitude_csv

work = Path(sys.argv[1])
est = load_default_estimator()


def root(name, *flags):
    out = work / name
    if not out.is_dir():
        subprocess.run(
            [sys.executable, "-m", "geomono", "synth", "--out", str(out), *flags], check=True, capture_output=True
        )
    return out


wide = root("sigma8", "--frames", "40", "--seed", "0", "--sigma-deg", "8")
truth = read_attitude_csv(wide / "attitude.csv")
print("(1) synth --sigma-deg 8, seed 0: frames with true |pitch| > 6 deg")
print("frame    true pitch  read pitch  pitch std  reason")
for frame, (p, _r) in sorted(truth.items()):
    if abs(math.degrees(p)) <= 6:
        continue
    img = read_image(wide / "image_2" / f"{frame}.png")
    a = est.estimate(img, intrinsics_from_calib(wide / "calib" / f"{frame}.txt", img.shape[1], img.shape[0]))
    read = "-" if a.pitch_rad is None else f"{math.degrees(a.pitch_rad):+.1f}"
    std = "-" if a.pitch_std_rad is None else f"{math.degrees(a.pitch_std_rad):.1f}"
    print(f"{frame}   {math.degrees(p):+6.1f}      {read:>6}      {std:>5}    {a.reason}")

small = root("six", "--frames", "6", "--seed", "0")
truth = read_attitude_csv(small / "attitude.csv")
print("\n(2) six synth frames (seed 0) resized with their K: median |roll error|, deg")
for width in (1242, 186, 124):
    errs = []
    for frame, (_p, r) in sorted(truth.items()):
        img = read_image(small / "image_2" / f"{frame}.png")
        intr = intrinsics_from_calib(small / "calib" / f"{frame}.txt", img.shape[1], img.shape[0])
        s = width / img.shape[1]
        im, k = resize(img, intr, s)
        a = est.estimate(im, k)
        errs.append(math.inf if a.roll_rad is None else abs(math.degrees(a.roll_rad - r)))
    valid = [e for e in errs if math.isfinite(e)]
    median = f"{np.median(valid):.2f}" if valid else "-"
    shown = ", ".join(f"{e:.2f}" if math.isfinite(e) else "invalid" for e in errs)
    print(f"{width:5d} px across: {median} over the {len(valid)} of {len(errs)} valid  ({shown})")
