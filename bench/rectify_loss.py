"""Why rectifying with the true attitude loses AP: border pixels or resampling, taken apart.

Row (b) of ``bench/perturbation.py`` detects ``rectify(perturb(level image))``. That composition is the
identity on the scene's geometry; it differs from the level image only in (1) the border, the pixels that
left the frame in the perturbation and come back black, and (2) two bilinear resamplings. This benchmark
detects the level images of a root in variants that carry one effect at a time, with each frame's own
perturbation angles, and scores each against the level labels (``label_2`` of the level root):

  original        the level image as it is
  composed        rectify(perturb(image)) with a black border, resampled twice (what (b) saw until the
                  pipeline filled the border)
  border only     the original pixels, with the composition's border blacked out
  resample only   the composition's pixels, with the original pixels in its border
  composed, fill  the composition with its border filled by the tilted image's edge pixels
                  (``DETECTOR_BORDER``, replicated edges: what (b) sees now)
  composed, cubic the composition with bicubic resampling (black border)

    python bench/rectify_loss.py --data LEVEL_ROOT --perturbed PERTURBED_ROOT [--weights FILE] [--limit N]

PERTURBED_ROOT: the output of ``geomono perturb LEVEL_ROOT`` (its ``attitude.csv`` gives the angles).
Prints Car AP3D R40 at IoU 0.7 and 0.5 (E/M/H) and AP2D@0.7 moderate per variant.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from detector.infer import Detector  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.inputs import expand_inputs  # noqa: E402
from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib, read_attitude_csv, write_labels  # noqa: E402
from geomono.metrics.kitti_ap import evaluate_folders  # noqa: E402
from geomono.rectify import DETECTOR_BORDER, perturb_image, rectify_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles  # noqa: E402

VARIANTS = ("original", "composed", "border only", "resample only", "composed, fill", "composed, cubic")


def variants(image: np.ndarray, K: np.ndarray, pitch: float, roll: float) -> tuple[dict[str, np.ndarray], float]:
    """The level image in every variant of :data:`VARIANTS` for one perturbation, and its border fraction."""
    R = R_cam_level_from_angles(pitch, roll)
    tilted = {i: perturb_image(image, K, R, interpolation=i).image for i in (cv2.INTER_LINEAR, cv2.INTER_CUBIC)}
    out = {
        "original": image,
        "composed": rectify_image(tilted[cv2.INTER_LINEAR], K, R).image,
        "composed, cubic": rectify_image(tilted[cv2.INTER_CUBIC], K, R, interpolation=cv2.INTER_CUBIC).image,
        "composed, fill": rectify_image(tilted[cv2.INTER_LINEAR], K, R, border=DETECTOR_BORDER).image,
    }
    ones = np.full(image.shape[:2], 255, np.uint8)
    valid = perturb_image(ones, K, R, interpolation=cv2.INTER_NEAREST).image
    border = rectify_image(valid, K, R, interpolation=cv2.INTER_NEAREST).image == 0
    out["border only"] = np.where(border[..., None], 0, image).astype(np.uint8)
    out["resample only"] = np.where(border[..., None], image, out["composed"]).astype(np.uint8)
    return out, float(np.mean(border))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, help="level KITTI object root (label_2 = level labels)")
    ap.add_argument("--perturbed", required=True, type=Path, help="geomono perturb output of --data")
    ap.add_argument("--weights", help="detector weights (default: shipped)")
    ap.add_argument("--no-flip-test", action="store_true", help="one network pass per image")
    ap.add_argument("--limit", type=int, help="first N frames only")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    det = Detector.from_weights(args.weights, flip_test=not args.no_flip_test)
    angles = read_attitude_csv(args.perturbed / "attitude.csv")
    frames = [fr for fr in expand_inputs([args.data]) if fr.calib_path is not None and fr.frame in angles]
    frames = frames[: args.limit] if args.limit else frames
    work = Path(tempfile.mkdtemp(prefix="rectify_loss_"))
    dirs = {v: work / f"v{i}" for i, v in enumerate(VARIANTS)}
    for d in [*dirs.values(), work / "gt"]:
        d.mkdir()
    border_fractions = []
    t0 = time.perf_counter()
    for k, fr in enumerate(frames):
        image = read_image(fr.image_path)
        h, w = image.shape[:2]
        intr = intrinsics_from_calib(fr.calib_path, w, h)
        t_cam = calib_camera_offset_m(fr.calib_path)
        shutil.copyfile(args.data / "label_2" / f"{fr.frame}.txt", work / "gt" / f"{fr.frame}.txt")
        imgs, border = variants(image, intr.K, *angles[fr.frame])
        border_fractions.append(border)
        for name, img in imgs.items():
            write_labels(dirs[name] / f"{fr.frame}.txt", [d.to_kitti() for d in det.detect(img, intr, t_cam)])
        if (k + 1) % 200 == 0:
            print(f"  {k + 1}/{len(frames)} frames, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    print(
        f"{len(frames)} level frames of {args.data}, angles of {args.perturbed / 'attitude.csv'}; "
        f"border {100 * np.mean(border_fractions):.2f} % of an image on average, "
        f"max {100 * np.max(border_fractions):.2f} %"
    )
    print(f"{'variant':<18}{'AP3D@0.7 E/M/H':<23}{'AP3D@0.5 E/M/H':<23}AP2D@0.7 M")
    for name in VARIANTS:
        result = evaluate_folders(work / "gt", dirs[name], ("Car",)).result
        a7, a5 = (" ".join(f"{v:6.2f}" for v in result[key].metric("3d").R40) for key in ("Car", "Car@0.5"))
        print(f"{name:<18}{a7:<23}{a5:<23}{result['Car'].metric('2d').R40[1]:6.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
