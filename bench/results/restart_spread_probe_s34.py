"""Session 34's diagnosis: whether the default path's RANSAC restarts disagree where its recovered rotation is wrong.

For KITTI 000012-14 and 20 warps each (pitch, roll ~ N(0, 1 deg), seed 0 per frame), prints the recovered rotation's
error, the reported stds without the restarts' spread (``AttitudeConfig(restart_spread=False)``) and the range
(max - min) of the four restarts' refined frames' pitch and roll. Run from the repository root:

    python bench/results/restart_spread_probe_s34.py
"""

import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import geomono.vanishing as vanishing  # noqa: E402
from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.kitti import intrinsics_from_calib  # noqa: E402
from geomono.metrics.attitude import recovered_perturbation_error  # noqa: E402
from geomono.rectify import perturb_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level  # noqa: E402

real = vanishing.estimate_manhattan
seen = {}


def recording(rays, rng, **options):
    """The real fit; also the pitch and roll (deg) of the kept frame and of every other start that observes them."""
    fit = real(rays, rng, **options)
    frames = [(fit.R_cam_manhattan, fit.supported)] + list(fit.other_frames)
    seen["angles"] = np.degrees([angles_from_R_cam_level(R)[:2] for R, sup in frames if sup[1] or (sup[0] and sup[2])])
    return fit


vanishing.estimate_manhattan = recording
cfg = AttitudeConfig(restart_spread=False)
kitti = REPO.parent / "shared" / "data" / "kitti_object" / "training"
print("frame warp  error pitch roll  std pitch roll (without the spread)  restarts' range pitch roll, deg")
for name in ("000012", "000013", "000014"):
    image = read_image(kitti / "image_2" / f"{name}.png")
    intr = intrinsics_from_calib(kitti / "calib" / f"{name}.txt", image.shape[1], image.shape[0])
    base = estimate_attitude(image, intr, cfg)
    rng = np.random.default_rng(0)
    for k in range(20):
        p, r = np.radians(rng.normal(0.0, 1.0, 2))
        att = estimate_attitude(perturb_image(image, intr.K, R_cam_level_from_angles(p, r)).image, intr, cfg)
        e = np.degrees(
            recovered_perturbation_error((base.pitch_rad, base.roll_rad), (att.pitch_rad, att.roll_rad), (p, r))
        )
        a = seen["angles"]
        span = a.max(axis=0) - a.min(axis=0)
        print(
            f"{name} {k:4d}  {e[0]:+.3f} {e[1]:+.3f}  {math.degrees(att.pitch_std_rad):.3f} "
            f"{math.degrees(att.roll_std_rad):.3f}  {span[0]:.3f} {span[1]:.3f}"
        )
