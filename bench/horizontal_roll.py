r"""How well roll is known when the fitted frame has no vertical direction: the horizontal vanishing points alone.

Where a frame shows a vertical direction, the classical estimator's roll rests on it; where it shows only the
forward and the lateral directions (a highway without poles, a frame cropped to the road), roll rests on the
lateral one, whose segments may not be lateral world lines at all (a diamond road sign's edges, the car's own
hood). This script measures that case where it can be measured: on frames whose full fit observes all three
directions, the segments the full fit labels vertical are removed and the frame fitted again, as the
estimator does (the vertical is searched among the remaining segments first). Where the refit again has no
vertical, its roll is compared with the truth (a ``geomono synth`` folder's ``attitude.csv``) or, on real
frames without truth, with the full fit's roll (vertical-based: the best reading the frame offers).

Printed per source: frames, refits without a vertical, median / p90 / max |roll error|, the fraction over
2 deg, the fit's own median roll std, median |error| / std (0.67 for a calibrated std), and
``1.4826 * median |error|``, the standard deviation of a Gaussian with that median error.

Usage (sources that exist are measured):

    python bench/horizontal_roll.py --synth /tmp/std-cal/calib_synth \\
        --video ../shared/data/dashcam/udacity_lanelines_p1/test_videos/solidWhiteRight.mp4 --fov-deg 60 \\
        --kitti ../shared/data/kitti_object/training
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from geomono.attitude import AttitudeConfig, angle_stds, manhattan_options, select_segments  # noqa: E402
from geomono.camera import Intrinsics  # noqa: E402
from geomono.rotation import angles_from_R_cam_level  # noqa: E402
from geomono.segments import gray8  # noqa: E402
from geomono.vanishing import estimate_manhattan, lift_segments  # noqa: E402


def horizontal_only_roll(image_bgr: np.ndarray, intr: Intrinsics, cfg: AttitudeConfig) -> dict | None:
    """The full fit's roll and the roll refitted without its vertical segments, radians (None: no such frame).

    Only frames whose full fit observes all three directions, and whose refit observes the forward and
    lateral ones but no vertical, give a result.
    """
    segs, _ = select_segments(gray8(image_bgr), cfg)
    if len(segs) < 2 * cfg.min_vp_inliers:
        return None
    opts = manhattan_options(cfg)
    full = estimate_manhattan(lift_segments(segs, intr.K), np.random.default_rng(cfg.seed), **opts)
    if not (full.success and all(full.supported)):
        return None
    rest = segs[full.labels != 1]
    part = estimate_manhattan(lift_segments(rest, intr.K), np.random.default_rng(cfg.seed), **opts)
    lat, vert, fwd = (bool(x) for x in part.supported) if part.success else (False, False, False)
    if vert or not (lat and fwd):
        return None
    stds = angle_stds(part.R_cam_manhattan, part.cov_rot)
    return {
        "roll_full_rad": angles_from_R_cam_level(full.R_cam_manhattan)[1],
        "roll_rad": angles_from_R_cam_level(part.R_cam_manhattan)[1],
        "roll_std_rad": None if stds is None else stds[1],
    }


def synth_frames(root: Path):
    from geomono.images import read_image
    from geomono.kitti import intrinsics_from_calib

    with open(root / "attitude.csv", newline="") as f:
        for row in csv.DictReader(f):
            stem = row["frame"]
            img = read_image(root / "image_2" / f"{stem}.png")
            yield img, intrinsics_from_calib(root / "calib" / f"{stem}.txt"), math.radians(float(row["roll_deg"]))


def kitti_frames(root: Path):
    from geomono.images import read_image
    from geomono.kitti import intrinsics_from_calib

    for path in sorted((root / "image_2").glob("*.png")):
        calib = root / "calib" / f"{path.stem}.txt"
        if calib.is_file():
            yield read_image(path), intrinsics_from_calib(calib), None


def video_frames(path: Path, fov_deg: float):
    import av

    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            img = frame.to_ndarray(format="bgr24")
            intr = Intrinsics.from_fov(fov_deg, img.shape[1], img.shape[0])
            yield img, intr, None


def summarize(name: str, frames, cfg: AttitudeConfig) -> str:
    n = 0
    err, std = [], []
    for img, intr, truth in frames:
        n += 1
        r = horizontal_only_roll(img, intr, cfg)
        if r is None:
            continue
        ref = r["roll_full_rad"] if truth is None else truth
        err.append(abs(math.degrees(r["roll_rad"] - ref)))
        std.append(math.nan if r["roll_std_rad"] is None else math.degrees(r["roll_std_rad"]))
    if not err:
        return f"{name:<28} {n:>6} {0:>6}"
    e, s = np.asarray(err), np.asarray(std)
    return (
        f"{name:<28} {n:>6} {len(e):>6} {np.median(e):>8.3f} {np.percentile(e, 90):>7.3f} {e.max():>7.2f}"
        f" {100 * np.mean(e > 2.0):>6.1f} {np.nanmedian(s):>8.3f} {np.nanmedian(e / s):>7.2f}"
        f" {1.4826 * np.median(e):>8.3f}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--synth", type=Path, action="append", default=[], help="geomono synth folder (truth)")
    ap.add_argument("--kitti", type=Path, action="append", default=[], help="KITTI object root (reference: full fit)")
    ap.add_argument("--video", type=Path, action="append", default=[], help="video (reference: full fit)")
    ap.add_argument("--fov-deg", type=float, default=60.0, help="horizontal field of view of --video")
    ap.add_argument("--fast", action="store_true", help="AttitudeConfig.fast() instead of the default path")
    args = ap.parse_args(argv)
    cfg = AttitudeConfig.fast() if args.fast else AttitudeConfig()
    print(f"roll from the horizontal vanishing points only ({'fast' if args.fast else 'default'} path), deg")
    print(
        f"{'source':<28} {'frames':>6} {'refits':>6} {'med err':>8} {'p90':>7} {'max':>7} {'% > 2':>6}"
        f" {'med std':>8} {'med |z|':>7} {'1.48 med':>8}"
    )
    for root in args.synth:
        print(summarize(f"synth {root.name} (truth)", synth_frames(root), cfg), flush=True)
    for root in args.kitti:
        print(summarize(f"kitti {root.name} (full fit)", kitti_frames(root), cfg), flush=True)
    for path in args.video:
        print(summarize(f"video {path.stem[:16]} (full fit)", video_frames(path, args.fov_deg), cfg), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
