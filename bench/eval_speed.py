"""Speed of the KITTI evaluator on a generated set the size of KITTI val (3769 frames).

Ground truth: seeded random scenes with KITTI-like class mix and object counts (about 6.5 objects and
1.5 DontCare regions per frame), 2D boxes projected with a KITTI P2. Detections: noisy copies of most
objects (depth error growing with distance, duplicates), false positives, optionally padded with
low-score clutter up to a number per frame (a detector exported without a score threshold).

Prints one row per detection density: time to read the two label folders into ``KittiObject`` lists
(``read_label_folders``), to ``evaluate`` them, ``evaluate_folders`` (bulk reading + evaluation, the
CLI's path; checked to give the same numbers), and the whole ``python -m geomono eval`` command.

    python bench/eval_speed.py --frames 3769 --seed 0
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from geomono.boxes import alpha_from_rotation_y, box_2d_from_corners, box_corners  # noqa: E402
from geomono.camera import Intrinsics  # noqa: E402
from geomono.kitti import KittiObject, write_labels  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.metrics.kitti_ap import evaluate, evaluate_folders, read_label_folders  # noqa: E402

# KITTI 000000's P2 (training calib), image 1242 x 375.
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]])
INTR = Intrinsics.from_P(P2, 1242, 375)
# Class mix of KITTI training labels (approximate shares of non-DontCare objects) and mean sizes h, w, l.
CLASS_MIX = {
    "Car": 0.70,
    "Van": 0.07,
    "Truck": 0.03,
    "Pedestrian": 0.11,
    "Person_sitting": 0.01,
    "Cyclist": 0.04,
    "Tram": 0.01,
    "Misc": 0.03,
}
SIZES = {
    "Car": (1.53, 1.63, 3.88),
    "Van": (2.21, 1.90, 5.08),
    "Truck": (3.25, 2.59, 10.1),
    "Pedestrian": (1.76, 0.66, 0.84),
    "Person_sitting": (1.27, 0.59, 0.80),
    "Cyclist": (1.74, 0.60, 1.76),
    "Tram": (3.53, 2.54, 16.1),
    "Misc": (1.91, 1.51, 3.58),
}


def make_object(rng, type_, x, y, z, ry, dims, occluded, truncated, score=None):
    corners = box_corners(dims, (x, y, z), ry)
    box = box_2d_from_corners(corners, INTR)
    if box is None:
        return None
    return KittiObject(
        type=type_,
        truncated=truncated,
        occluded=occluded,
        alpha=alpha_from_rotation_y(ry, x, z),
        bbox=box,
        dimensions=tuple(float(d) for d in dims),
        location=(float(x), float(y), float(z)),
        rotation_y=float(ry),
        score=score,
    )


def generate(rng, n_frames, det_per_frame=0):
    names, probs = list(CLASS_MIX), np.array(list(CLASS_MIX.values()))
    probs = probs / probs.sum()
    gt, det = {}, {}
    for f in range(n_frames):
        objs = []
        for _ in range(rng.poisson(6.5)):
            t = names[rng.choice(len(names), p=probs)]
            z = rng.uniform(4, 70)
            x = rng.uniform(-0.75, 0.75) * z
            dims = np.array(SIZES[t]) * rng.normal(1, 0.05, 3)
            occ = int(rng.choice(4, p=[0.5, 0.3, 0.15, 0.05]))
            trunc = float(rng.choice([0.0, 0.0, 0.0, 0.1, 0.3, 0.6]))
            o = make_object(rng, t, x, 1.65 + rng.normal(0, 0.1), z, rng.uniform(-math.pi, math.pi), dims, occ, trunc)
            if o is not None:
                objs.append(o)
        for _ in range(rng.poisson(1.5)):
            left, top = rng.uniform(0, 1100), rng.uniform(120, 200)
            objs.append(
                KittiObject("DontCare", -1, -1, -10, (left, top, left + rng.uniform(10, 120), top + rng.uniform(8, 40)))
            )
        name = f"{f:06d}"
        gt[name] = objs
        dets = []
        for o in objs:
            if o.type == "DontCare" or rng.uniform() > 0.85:
                continue
            for _ in range(1 + int(rng.uniform() < 0.1)):  # sometimes a duplicate
                x, y, z = o.location
                z2 = z + rng.normal(0, 0.02 * z + 0.1)
                x2 = x * z2 / z + rng.normal(0, 0.1)
                ry = o.rotation_y + rng.normal(0, 0.15)
                dims = np.array(o.dimensions) * rng.normal(1, 0.05, 3)
                score = float(1 / (1 + math.exp(-(2.5 - 0.04 * z + rng.normal(0, 1)))))
                d = make_object(rng, o.type, x2, y + rng.normal(0, 0.05), z2, ry, dims, 0, 0.0, score)
                if d is not None:
                    dets.append(d)
        n_fp = rng.poisson(2.0)
        if det_per_frame:
            n_fp = max(n_fp, det_per_frame - len(dets))
        for _ in range(n_fp):
            t = ["Car", "Pedestrian", "Cyclist"][int(rng.choice(3, p=[0.7, 0.2, 0.1]))]
            z = rng.uniform(4, 70)
            d = make_object(
                rng,
                t,
                rng.uniform(-0.7, 0.7) * z,
                1.65,
                z,
                rng.uniform(-3, 3),
                np.array(SIZES[t]),
                0,
                0.0,
                float(rng.uniform(0, 0.4)),
            )
            if d is not None:
                dets.append(d)
        det[name] = dets
    return gt, det


def main() -> None:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=3769)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--densities", default="0,50", help="detections per frame to pad to (0: no padding)")
    args = ap.parse_args()
    rows = []
    for density in (int(v) for v in args.densities.split(",")):
        rng = np.random.default_rng(args.seed)
        gt, det = generate(rng, args.frames, density)
        with tempfile.TemporaryDirectory() as tmp:
            gt_dir, det_dir = Path(tmp) / "gt", Path(tmp) / "det"
            gt_dir.mkdir()
            det_dir.mkdir()
            for name in gt:
                write_labels(gt_dir / f"{name}.txt", gt[name])
                write_labels(det_dir / f"{name}.txt", det[name])
            t0 = time.perf_counter()
            folders = read_label_folders(gt_dir, det_dir)
            t1 = time.perf_counter()
            result = evaluate(folders.gt, folders.det)
            t2 = time.perf_counter()
            fast = evaluate_folders(gt_dir, det_dir).result
            t2b = time.perf_counter()
            assert fast.to_dict() == result.to_dict()
            env = dict(os.environ, PYTHONPATH=str(REPO))
            cmd = [
                sys.executable,
                "-m",
                "geomono",
                "eval",
                "--gt",
                gt_dir,
                "--det",
                det_dir,
                "--json",
                Path(tmp) / "r.json",
            ]
            t3 = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
            t4 = time.perf_counter()
            if proc.returncode != 0:
                raise SystemExit(proc.stderr)
        n_gt = sum(len(v) for v in gt.values())
        n_det = sum(len(v) for v in det.values())
        rows.append((args.frames, n_gt, n_det, t1 - t0, t2 - t1, t2b - t2, t4 - t3, result["Car"].ap_3d.R40[1]))
    print(
        f"{'frames':>7} {'GT objs':>8} {'dets':>8} {'read s':>7} {'eval s':>7} {'folders s':>10} {'CLI s':>7} "
        f"{'Car 3D R40 mod':>15}"
    )
    for r in rows:
        print(f"{r[0]:>7} {r[1]:>8} {r[2]:>8} {r[3]:>7.2f} {r[4]:>7.2f} {r[5]:>10.2f} {r[6]:>7.2f} {r[7]:>15.2f}")


if __name__ == "__main__":
    main()
