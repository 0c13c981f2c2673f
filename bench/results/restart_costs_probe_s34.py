"""Session 34's check: whether the restarts' refined MSAC costs tell the right frame from the wrong ones.

For four frames of the synthetic drives (made by ``bash bench/smooth_drives.sh /tmp/s34/drv``) and four warps of
KITTI 000012 (pitch, roll ~ N(0, 1 deg), seed 0), prints each other restart's cost on all segments over the kept
frame's (the cost ``estimate_manhattan`` ranks them by, segment weights ``(L / L_max)^2``) and its pitch minus the
kept frame's, deg. Run from the repository root: ``python bench/results/restart_costs_probe_s34.py [DRIVES]``.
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
from geomono.rectify import perturb_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level  # noqa: E402

real = vanishing.estimate_manhattan


def recording(rays, rng, **options):
    """The real fit; prints the other restarts' cost ratios and pitch deviations."""
    fit = real(rays, rng, **options)
    L = rays.lengths_px
    thresholds = np.clip(options.get("inlier_px", 2.0) / L, np.sin(np.radians(0.5)), np.sin(np.radians(3.0)))
    weights = (L / L.max()) ** 2

    def cost(R):
        _, residuals = vanishing.assign(R, rays, thresholds)
        return float(np.minimum(residuals**2, thresholds**2) @ weights)

    kept_cost = cost(fit.R_cam_manhattan)
    kept_pitch = math.degrees(angles_from_R_cam_level(fit.R_cam_manhattan)[0])
    rows = [
        f"{cost(R) / kept_cost:.3f} {math.degrees(angles_from_R_cam_level(R)[0]) - kept_pitch:+.3f}"
        for R, _ in fit.other_frames
    ]
    print("   cost ratio, pitch deviation:", ";  ".join(rows))
    return fit


vanishing.estimate_manhattan = recording
drives = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/tmp/s34/drv")
for seed, index in ((11, 76), (5, 116), (13, 42), (7, 138)):
    d = drives / f"drv_{seed}"
    image = read_image(d / "image_2" / f"{index:06d}.png")
    print(f"drive seed {seed} frame {index}")
    estimate_attitude(image, intrinsics_from_calib(d / "calib" / "000000.txt", image.shape[1], image.shape[0]))
kitti = REPO.parent / "shared" / "data" / "kitti_object" / "training"
image = read_image(kitti / "image_2" / "000012.png")
intr = intrinsics_from_calib(kitti / "calib" / "000012.txt", image.shape[1], image.shape[0])
rng = np.random.default_rng(0)
for k in range(4):
    p, r = np.radians(rng.normal(0.0, 1.0, 2))
    print(f"KITTI 000012 warp {k}")
    estimate_attitude(perturb_image(image, intr.K, R_cam_level_from_angles(p, r)).image, intr, AttitudeConfig())
