"""Detector accuracy on a KITTI object root: Car (Pedestrian, Cyclist) AP R40 3D/BEV at strict and loose IoU.

Usage: python bench/detector_accuracy.py --data ROOT [--weights FILE] [--out DIR] [--threads 2] [--score heat]
    [--no-flip-test]
Also prints the orientation measurement (both heads) and the median relative depth error of found cars.
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch

from detector.dataset import KittiDetectionDataset
from detector.infer import load_weights
from detector.train import default_evaluate, validate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="KITTI object root with label_2")
    ap.add_argument("--weights", help="weights file (default: shipped)")
    ap.add_argument("--list", help="split file (default: every frame with a calib)")
    ap.add_argument("--label-dir", default="label_2")
    ap.add_argument("--out", help="folder for det/ and gt/ (default: a temporary folder)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", help="write the metrics here")
    ap.add_argument(
        "--score",
        choices=("3d", "heat"),
        default="3d",
        help="rank by heatmap peak x 3D confidence (default, what detect does) or by the heatmap peak alone",
    )
    ap.add_argument("--no-flip-test", action="store_true", help="run the network once per frame (no mirror averaging)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, input_cfg, info = load_weights(args.weights)
    ds = KittiDetectionDataset(args.data, model.cfg, input_cfg, args.list, args.label_dir, train=False)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="det_acc_"))
    t0 = time.time()
    m = validate(
        model,
        input_cfg,
        ds,
        out,
        default_evaluate(),
        score_threshold=0.05,
        depth_confidence=args.score == "3d",
        flip_test=not args.no_flip_test,
    )
    dt = time.time() - t0
    print(
        f"{len(ds)} frames of {args.data} in {dt:.0f} s; weights {args.weights or 'shipped'} ({info}); "
        f"score: {args.score}; flip test: {not args.no_flip_test}"
    )
    print(f"{'class':<16}{'IoU 3d':>7}  {'AP3D R40 E/M/H':<24}{'APBEV R40 E/M/H':<24}{'AP2D R40 E/M/H':<24}AOS R40 M")
    for key, row in m.items():
        if not isinstance(row, dict) or "3d" not in row:
            continue
        cells = [" ".join(f"{v:6.2f}" for v in row[k]["R40"]) for k in ("3d", "bev", "2d")]
        aos = row["aos"]["R40"][1]
        print(f"{key:<16}{row['iou']['3d']:>7g}  {cells[0]:<24}{cells[1]:<24}{cells[2]:<24}{aos:6.2f}")
    o = m["orientation"]
    print(
        f"orientation on {o['matched']}/{o['cars']} found cars (not truncated > 0.3, occlusion <= 1): median error "
        f"sin/cos {o['sincos_median_err_deg']} deg, multi-bin {o['multibin_median_err_deg']} deg; within 30 deg: "
        f"sin/cos {o['sincos_within_30deg']}, multi-bin {o['multibin_within_30deg']}; "
        f"median |dz|/z {o['depth_median_rel_err']}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(m, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
