"""How exact are the 2D boxes that ``geomono perturb`` gives the moved labels? Against rendered silhouettes.

``perturb`` moves a label's 2D box to the box of its four corners warped by ``K R K^-1``: an upper bound of
where the object's pixels went. A synthetic root made with ``--sigma-deg > 0`` holds the truth for the same
move: ``label_level`` has each object's box as the level camera sees it, ``label_2`` the box of its silhouette
rendered in the tilted camera. This script moves every untruncated car of ``label_level`` with
:func:`geomono.perturb.perturb_labels` and compares its box with ``label_2``'s; the projected rotated 3D box
(:func:`geomono.boxes.rotate_object` with ``box_2d="corners"``) is shown beside it, and a tighter upper bound:
the box of the warped intersection of the 2D box with the projected 3D box (the object's pixels lie in both).
Last, it counts the cars that pass KITTI's hard cut (height > 25 px, occlusion <= 2, truncation <= 0.5) in the
level labels, in the rendered tilted truth and in ``perturb``'s moved labels: how many more hard cars a tilted
frame really shows, and how many more the warped boxes add.

    python -m geomono synth --out /tmp/boxcheck --frames 300 --seed 777 --sigma-deg 1
    python bench/perturb_boxes.py --data /tmp/boxcheck
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from geomono.boxes import object_corners, rotate_object  # noqa: E402
from geomono.camera import Intrinsics  # noqa: E402
from geomono.kitti import camera_offset_m, read_attitude_csv, read_labels  # noqa: E402
from geomono.metrics.kitti_ap import MAX_OCCLUSION, MAX_TRUNCATION, MIN_HEIGHT_PX  # noqa: E402
from geomono.perturb import p2_from_calib, perturb_labels  # noqa: E402
from geomono.rotation import H_cam_level, R_cam_level_from_angles  # noqa: E402

RULES = ("warped 2D box (perturb)", "projected rotated 3D box", "warped 2D box & 3D box")


def warped_box_within_3d(obj, P2: np.ndarray, H: np.ndarray) -> np.ndarray | None:
    """Box of ``H`` applied to the intersection of ``obj``'s 2D box with its projected 3D box (None if behind)."""
    from shapely.geometry import MultiPoint, box

    X = object_corners(obj) + camera_offset_m(P2)  # camera 2's frame
    if np.any(X[:, 2] <= 0.1):
        return None
    uv = X @ P2[:, :3].T
    region = MultiPoint([tuple(q) for q in uv[:, :2] / uv[:, 2:]]).convex_hull.intersection(box(*obj.bbox))
    if region.is_empty or region.geom_type != "Polygon":
        return None
    pts = np.c_[np.asarray(region.exterior.coords), np.ones(len(region.exterior.coords))] @ H.T
    pts = pts[:, :2] / pts[:, 2:]
    return np.r_[pts.min(axis=0), pts.max(axis=0)]


def is_hard(obj, height_px: float) -> bool:
    """KITTI's hard cut for a car (``geomono.metrics.kitti_ap``)."""
    return (
        obj.type == "Car"
        and obj.occluded <= MAX_OCCLUSION[2]
        and obj.truncated <= MAX_TRUNCATION[2]
        and height_px > MIN_HEIGHT_PX[2]
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="a geomono synth root made with --sigma-deg > 0")
    p.add_argument("--width", type=int, default=1242)
    p.add_argument("--height", type=int, default=375)
    args = p.parse_args(argv)

    attitude = read_attitude_csv(args.data / "attitude.csv")
    rows = []
    hard = {"level labels": 0, "rendered tilted truth": 0, "perturb's moved labels": 0}
    for stem, (pitch, roll) in sorted(attitude.items()):
        level = read_labels(args.data / "label_level" / f"{stem}.txt")
        cam = read_labels(args.data / "label_2" / f"{stem}.txt")
        calib = args.data / "calib" / f"{stem}.txt"
        P2 = p2_from_calib(calib)
        intr = Intrinsics.from_P(P2, args.width, args.height)
        t = camera_offset_m(P2)
        R = R_cam_level_from_angles(pitch, roll)
        H = H_cam_level(P2[:, :3], R)
        for a, truth in zip(level, cam):
            moved = perturb_labels([a], P2, R, args.width, args.height)  # [] when the box leaves the image
            hard["level labels"] += is_hard(a, a.bbox[3] - a.bbox[1])
            hard["rendered tilted truth"] += is_hard(truth, truth.bbox[3] - truth.bbox[1])
            hard["perturb's moved labels"] += bool(moved) and is_hard(moved[0], moved[0].bbox[3] - moved[0].bbox[1])
            if a.type != "Car" or truth.type != "Car" or a.truncated > 0.01 or truth.truncated > 0.01:
                continue
            if not moved:
                continue
            boxes = {
                "warped 2D box (perturb)": np.array(moved[0].bbox),
                "projected rotated 3D box": np.array(rotate_object(a, R, intr, t, box_2d="corners").bbox),
                "warped 2D box & 3D box": warped_box_within_3d(a, P2, H),
            }
            if boxes["warped 2D box & 3D box"] is None:
                continue
            tb = np.array(truth.bbox)
            rec = {"roll_deg": abs(math.degrees(roll))}
            for name, b in boxes.items():
                rec[name] = ((b[3] - b[1]) - (tb[3] - tb[1]), float(np.abs(b - tb).max()))
            rows.append(rec)
    if not rows:
        print("no untruncated cars with a tilted truth: make the root with --sigma-deg > 0", file=sys.stderr)
        return 1
    print(f"{len(rows)} untruncated cars of {len(attitude)} frames in {args.data}")
    print(f"{'rule':<26}{'height err mean':>16}{'median':>8}{'p90':>8}{'|roll|>1 mean':>15}{'max side med':>14}  px")
    big = np.array([r["roll_deg"] > 1.0 for r in rows])
    for name in RULES:
        dh = np.array([r[name][0] for r in rows])
        side = np.array([r[name][1] for r in rows])
        print(
            f"{name:<26}{dh.mean():+16.3f}{np.median(dh):+8.3f}{np.percentile(dh, 90):+8.3f}"
            f"{dh[big].mean() if big.any() else math.nan:+15.3f}{np.median(side):14.3f}"
        )
    print("cars in KITTI's hard cut (all cars of the root, truncated ones included):")
    for name, n in hard.items():
        print(f"  {name:<24}{n:6d}  ({100 * (n / hard['level labels'] - 1):+.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
