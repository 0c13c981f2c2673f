"""How much the detector's AP depends on where a level camera's image rows are: shift, then detect.

Every validation image is shifted vertically by DY pixels (``cv2.warpAffine``, bilinear, so whole
pixels are an exact copy and half pixels the strongest resampling blur), and the principal point moves
with it (``cy + DY``), so a detector that used only the geometry would score the same. A change of AP
says how much the network reads depth from the image row, which is what a small error of the estimated
pitch costs after rectification (``bench/perturbation.py``, row (c)). Car AP R40 at IoU 0.7 and 0.5.

Usage: python bench/detector_shift.py --data VAL_ROOT [--weights FILE] [--shifts 0,1,-1,0.5,-0.5]
"""

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.dataset import KittiDetectionDataset
from detector.infer import Detector
from detector.train import default_evaluate
from geomono.kitti import write_labels


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="KITTI object root with label_2 (level camera)")
    ap.add_argument("--weights", help="weights file (default: shipped)")
    ap.add_argument("--shifts", default="0,1,-1,0.5,-0.5", help="vertical shifts, px of the input image")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    det = Detector.from_weights(args.weights)
    ds = KittiDetectionDataset(args.data, det.cfg, det.input_cfg, None, "label_2", train=False)
    evaluate = default_evaluate()
    print(f"{len(ds)} frames of {args.data}; image shifted down by DY px, cy + DY")
    print(f"{'DY px':>6}  {'AP3D@0.7 E/M/H':<22}{'AP3D@0.5 E/M/H':<22}AP2D@0.7 M")
    for dy in (float(v) for v in args.shifts.split(",")):
        out = Path(tempfile.mkdtemp(prefix="det_shift_"))
        (out / "det").mkdir()
        (out / "gt").mkdir()
        M = np.float32([[1, 0, 0], [0, 1, dy]])
        for i in range(len(ds)):
            image, intr, t_cam, labels = ds.load(i)
            shifted = cv2.warpAffine(image, M, (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR)
            dets = det.detect(shifted, dataclasses.replace(intr, cy=intr.cy + dy), t_cam, 0.05)
            stem = ds.frames[i][0]
            write_labels(out / "det" / f"{stem}.txt", [d.to_kitti() for d in dets])
            write_labels(out / "gt" / f"{stem}.txt", labels)
        m = evaluate(out / "gt", out / "det")
        a7, a5 = (" ".join(f"{v:6.2f}" for v in m[k]["3d"]["R40"]) for k in ("Car", "Car@0.5"))
        print(f"{dy:>+6.2f}  {a7:<22}{a5:<22}{m['Car']['2d']['R40'][1]:6.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
