"""``geomono train --data DIR --out DIR``: train the 3D detector (torch imported inside the command)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from geomono.cli.common import positive_int, thread_count, torch_seed
from geomono.errors import InputError


def add_parser(subparsers) -> None:
    """Register ``geomono train``."""
    p = subparsers.add_parser(
        "train",
        help="train the monocular 3D detector on a KITTI object root",
        description="Train the CenterNet-style 3D detector. Runs alone or under torchrun (DistributedDataParallel; "
        "gloo on the CPU, nccl on GPUs); uses a GPU when there is one.",
    )
    p.add_argument("--data", required=True, metavar="DIR", help="KITTI object root for training")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder: checkpoints, logs, validation")
    p.add_argument("--val-data", metavar="DIR", help="KITTI object root for validation (default: none)")
    p.add_argument("--train-list", metavar="FILE", help="frames to train on, one stem a line (default: all)")
    p.add_argument("--val-list", metavar="FILE", help="frames to validate on, one stem a line (default: all)")
    p.add_argument(
        "--label-dir", default="label_2", help="label folder of the roots (label_2, the default, or label_level)"
    )
    p.add_argument("--epochs", type=positive_int, default=10, help="passes over the training frames (default 10)")
    p.add_argument(
        "--batch-size", type=positive_int, default=8, help="global batch size (split over processes; default 8)"
    )
    p.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (default 2e-3)")
    p.add_argument("--seed", type=torch_seed, default=0, help="seed of every random step (default 0)")
    p.add_argument("--workers", type=thread_count, default=0, help="data-loader worker processes per training process")
    p.add_argument("--threads", type=thread_count, default=0, help="torch CPU threads per process (0: torch's default)")
    p.add_argument(
        "--val-every", type=positive_int, default=1, metavar="EPOCHS", help="validate every EPOCHS epochs (default 1)"
    )
    p.add_argument("--max-steps", type=positive_int, help="stop after this many optimiser steps")
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=200,
        metavar="STEPS",
        help="write last.pt every STEPS steps (default 200)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--init", metavar="FILE", help="start from these weights (fine-tuning)")
    p.add_argument("--orientation", choices=("multibin", "sincos"), default="multibin", help="decoded orientation head")
    p.add_argument(
        "--input-width", type=int, default=640, help="network input width, px (images resized to it; default 640)"
    )
    p.add_argument(
        "--crop", default="448x192", metavar="WxH", help="training crop of the resized image, px (default 448x192)"
    )
    p.add_argument(
        "--rectify-prob",
        type=float,
        default=0.0,
        metavar="P",
        help="share of training images tilted and rectified back (the pipeline's border and resampling; default 0)",
    )
    p.add_argument(
        "--rectify-sigma-deg",
        type=float,
        default=1.0,
        metavar="DEG",
        help="std of that tilt's pitch and roll (default 1)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _crop(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--crop: expected WxH, e.g. 448x192, got {text!r}") from None
    if w <= 0 or h <= 0 or w % 32 or h % 32:
        raise InputError(f"--crop: width and height must be positive multiples of 32, got {text!r}")
    return w, h


#: The widest --input-width (the shipped detector reads 640 px; 4096 is a 4K frame at full width).
MAX_INPUT_WIDTH_PX = 4096


def run(args: argparse.Namespace) -> int:
    """Run ``geomono train``."""
    from geomono.cli.common import MAX_SIGMA_DEG, check_out_folder, refuse_output_in_root

    check_out_folder(args.out, "--out")
    for name in ("data", "val_data"):
        value = getattr(args, name)
        if value is not None and not (Path(value) / "image_2").is_dir():
            raise InputError(f"{value}: not a KITTI object root (no image_2/)")
        if value is not None:
            refuse_output_in_root(args.out, "--out", value, extra=(args.label_dir,))
    if args.val_list and not args.val_data:  # it was ignored: no validation ran, and nothing said so
        raise InputError("--val-list needs --val-data (the root whose frames it lists)")
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise InputError(f"--lr must be > 0, got {args.lr}")
    crop_w, crop_h = _crop(args.crop)
    if args.input_width <= 0 or args.input_width % 32 or args.input_width > MAX_INPUT_WIDTH_PX:
        raise InputError(
            f"--input-width must be a positive multiple of 32 up to {MAX_INPUT_WIDTH_PX}, got {args.input_width}"
        )
    if crop_w > args.input_width:
        raise InputError(f"--crop {args.crop} is wider than the --input-width {args.input_width} it is cut from")

    if not 0.0 <= args.rectify_prob <= 1.0:
        raise InputError(f"--rectify-prob must be in [0, 1], got {args.rectify_prob}")
    if not (math.isfinite(args.rectify_sigma_deg) and 0 <= args.rectify_sigma_deg <= MAX_SIGMA_DEG):
        raise InputError(f"--rectify-sigma-deg must be in [0, {MAX_SIGMA_DEG:g}], got {args.rectify_sigma_deg}")

    from detector.config import InputConfig, ModelConfig, TrainConfig
    from detector.train import TrainData, default_evaluate, train

    data = TrainData(
        root=Path(args.data),
        val_root=Path(args.val_data) if args.val_data else None,
        train_list=Path(args.train_list) if args.train_list else None,
        val_list=Path(args.val_list) if args.val_list else None,
        label_dir=args.label_dir,
    )
    result = train(
        data,
        args.out,
        ModelConfig(orientation=args.orientation),
        InputConfig(
            input_width_px=args.input_width,
            crop_width_px=crop_w,
            crop_height_px=crop_h,
            rectify_prob=args.rectify_prob,
            rectify_sigma_deg=args.rectify_sigma_deg,
        ),
        TrainConfig(
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            workers=args.workers,
            val_every_epochs=args.val_every,
            max_steps=args.max_steps,
            checkpoint_every_steps=args.checkpoint_every,
        ),
        resume=args.resume,
        init_weights=args.init,
        evaluate=default_evaluate(),
        threads=args.threads or None,
        progress=not args.no_progress,
    )
    weights = result.out_dir / "weights.pt"
    if args.resume and not result.steps_this_run:
        print(
            f"nothing to train: the checkpoint is at step {result.steps} ({result.epochs} epochs), the schedule's end "
            f"(more --epochs or --max-steps train on); weights: {weights}"
        )
        return 0
    this_run = "" if result.steps_this_run == result.steps else f", {result.steps_this_run} of them this run"
    print(
        f"trained {result.steps} steps ({result.epochs} epochs){this_run} in {result.seconds:.0f} s; weights: {weights}"
    )
    return 0
