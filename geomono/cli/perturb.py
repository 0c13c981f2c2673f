"""``geomono perturb DATA --out DIR --sigma-deg 1.0 --seed S``: MonoEF's pitch/roll perturbation of a KITTI root."""

from __future__ import annotations

import argparse
import math

from geomono.cli.common import nonnegative_int


def add_parser(subparsers) -> None:
    """Register ``perturb``."""
    p = subparsers.add_parser(
        "perturb",
        help="warp a KITTI object root by random camera pitch and roll, with its labels",
        description="Per image: pitch, roll ~ N(0, sigma); image warped by K R K^-1, label_2 rotated to the "
        "perturbed camera, label_level = the input labels, calib copied, attitude.csv, perturb.csv/json "
        "(border fractions). Frames without a calib file are skipped with a message.",
    )
    p.add_argument("data", metavar="DATA", help="KITTI object root with image_2/, label_2/ and calib/")
    p.add_argument("--out", required=True, metavar="DIR", help="output KITTI object root")
    p.add_argument(
        "--sigma-deg", type=float, default=1.0, help="std of pitch and roll, degrees (0..20, default 1 as MonoEF)"
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--border-value",
        type=int,
        default=0,
        help="grey value of pixels with no source (0..255, default 0; times 257 on a 16-bit image)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace the frames of a previous run in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``geomono perturb``."""
    from pathlib import Path

    from geomono.cli.common import check_out_folder, check_sigma_deg
    from geomono.errors import InputError
    from geomono.perturb import perturb_root

    check_sigma_deg(args.sigma_deg)
    check_out_folder(args.out)  # a parent that is a file was a bare errno
    if not 0 <= args.border_value <= 255:
        raise InputError(f"--border-value must be in 0..255, got {args.border_value}")
    summary = perturb_root(
        Path(args.data),
        Path(args.out),
        math.radians(args.sigma_deg),
        args.seed,
        args.border_value,
        progress=True,
        overwrite=args.overwrite,
    )
    fr = [f.border_fraction for f in summary.frames]  # (a root whose every frame would be skipped is refused)
    print(
        f"perturbed {len(summary.frames)} frames into {summary.out_dir} (skipped {len(summary.skipped)}); "
        f"border fraction mean {sum(fr) / len(fr):.4f}, max {max(fr):.4f}"
    )
    return 0
