"""``geomono detect INPUT... --out DIR``: 3D boxes, one KITTI label file (with scores) per image.

Per frame: read the image and its intrinsics -> attitude (``--attitude``) -> rectify to the level
camera -> detector -> boxes in the level frame -> rotated back into the image's camera frame
(``--frame cam``) or left level (``--frame level``). This build supports ``--attitude none``: the
image is taken as level (``R_cam_level = I``), so both frames coincide; the attitude and rectify steps
are where the pipeline inserts its estimators.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from geomono.cli.common import add_intrinsics_args, explicit_intrinsics, resolve_intrinsics
from geomono.errors import InputError

ATTITUDE_CHOICES = ("none", "classical", "learned", "gt")


def add_parser(subparsers) -> None:
    """Register ``geomono detect``."""
    p = subparsers.add_parser(
        "detect",
        help="monocular 3D detection: one KITTI label file with scores per image",
        description="Detect Cars, Pedestrians and Cyclists in 3D. INPUT: image files, folders of images or "
        "KITTI object roots (per-frame calib used without any flag).",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the label files (NNNNNN.txt)")
    p.add_argument("--weights", metavar="FILE", help="detector weights (default: the weights shipped with geomono)")
    p.add_argument(
        "--attitude",
        default="none",
        choices=ATTITUDE_CHOICES,
        help="how the image is rectified before detection; this build supports 'none' (image taken as level)",
    )
    p.add_argument(
        "--frame",
        default="cam",
        choices=("cam", "level"),
        help="boxes in the input camera's frame (cam, default) or the level frame",
    )
    p.add_argument("--viz", metavar="DIR", help="also write NNNNNN.png: projected 3D boxes and a bird's-eye view")
    p.add_argument("--score-threshold", type=float, default=0.2, help="keep detections scoring at least this")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    add_intrinsics_args(p)
    p.set_defaults(func=run)


def camera_offset_m(args: argparse.Namespace, calib_path: Path | None, intr) -> np.ndarray:
    """``K^-1 P2[:, 3]`` of the calib that applies (KITTI camera 2's offset from the label frame), else zeros."""
    from geomono.kitti import projection_matrix, read_calib

    path = Path(args.calib) if getattr(args, "calib", None) else calib_path
    if path is None or getattr(args, "intrinsics", None) or getattr(args, "fov_deg", None) is not None:
        return np.zeros(3)
    P = projection_matrix(read_calib(path), path)
    return intr.K_inv @ P[:, 3]


def estimate_attitude(args: argparse.Namespace, frame, image: np.ndarray, intr) -> np.ndarray:
    """``R_cam_level`` (3, 3) for one frame; ``--attitude none`` takes the camera as level (identity).

    The place where the pipeline plugs in ``classical`` / ``learned`` / ``gt``.
    """
    return np.eye(3)


def rectify(image: np.ndarray, intr, R_cam_level: np.ndarray):
    """The level camera's image and intrinsics (``H_level_cam = K R^T K^-1``, same ``K``)."""
    if np.allclose(R_cam_level, np.eye(3)):
        return image
    from geomono.rectify import warp
    from geomono.rotation import H_level_cam

    return warp(image, H_level_cam(intr.K, R_cam_level)).image


def run(args: argparse.Namespace) -> int:
    """Run ``geomono detect``."""
    from geomono.inputs import expand_inputs

    if args.attitude != "none":
        raise InputError(
            f"--attitude {args.attitude} is not available in this build yet (it comes with the rectifying "
            "pipeline); use --attitude none"
        )
    if not 0.0 <= args.score_threshold <= 1.0:
        raise InputError(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    if args.weights is not None and not Path(args.weights).is_file():
        raise InputError(f"{args.weights}: weights file not found")
    frames = expand_inputs(args.inputs)
    explicit_intrinsics(args, 100, 100)  # fail early on a bad --calib/--intrinsics/--fov-deg

    import torch
    from tqdm import tqdm

    from detector.infer import Detector
    from geomono.boxes import rotate_object
    from geomono.images import read_image
    from geomono.kitti import read_labels, write_labels

    if args.threads:
        torch.set_num_threads(args.threads)
    detector = Detector.from_weights(args.weights)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    viz = Path(args.viz) if args.viz else None
    if viz is not None:
        viz.mkdir(parents=True, exist_ok=True)
    for frame in tqdm(frames, desc="detect", file=sys.stderr, disable=len(frames) < 2):
        image = read_image(frame.image_path)
        h, w = image.shape[:2]
        intr = resolve_intrinsics(args, w, h, frame.calib_path)
        t_cam = camera_offset_m(args, frame.calib_path, intr)
        R_cam_level = estimate_attitude(args, frame, image, intr)
        level_image = rectify(image, intr, R_cam_level)
        dets = detector.detect(level_image, intr, t_cam, args.score_threshold)
        objects = [d.to_kitti() for d in dets]
        if args.frame == "cam" and not np.allclose(R_cam_level, np.eye(3)):
            objects = [rotate_object(o, R_cam_level, intr) for o in objects]
        write_labels(out / f"{frame.frame}.txt", objects)
        if viz is not None:
            import cv2

            from geomono.draw import detection_figure

            gt = []
            if frame.root is not None and (frame.root / "label_2" / f"{frame.frame}.txt").is_file():
                gt = read_labels(frame.root / "label_2" / f"{frame.frame}.txt")
            cam_objects = objects if args.frame == "cam" else [rotate_object(o, R_cam_level, intr) for o in objects]
            fig = detection_figure(image, intr, cam_objects, gt, t_cam)
            cv2.imwrite(str(viz / f"{frame.frame}.png"), fig)
    print(f"detect: {len(frames)} image(s) -> {out}", file=sys.stderr)
    return 0
