"""``geomono eval``: KITTI object evaluation of a detection folder against a ground-truth folder."""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers) -> None:
    """Register ``geomono eval``."""
    p = subparsers.add_parser(
        "eval",
        help="KITTI 3D object AP (2D, BEV, 3D, AOS; R40 and R11), scored as the official devkit",
        description=(
            "Score KITTI label files with scores (--det) against ground-truth label files (--gt), frame by frame "
            "(files matched by stem). Prints AP in percent for Easy/Moderate/Hard at the strict and the loose IoU."
        ),
    )
    p.add_argument("--gt", required=True, metavar="LABEL_DIR", help="ground-truth label folder (label_2)")
    p.add_argument("--det", required=True, metavar="LABEL_DIR", help="detection label folder (16 fields, with score)")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON (layout in CONTRACTS.md)")
    p.add_argument(
        "--classes", default="Car,Pedestrian,Cyclist", metavar="LIST", help="comma-separated (default: %(default)s)"
    )
    p.add_argument(
        "--r11-points",
        type=int,
        choices=(11, 41),
        default=11,
        help="R11 from its own 11-step sampling as the devkit (11, default) or every 4th point of the 41-step "
        "curve as OpenPCDet (41)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the evaluation; returns the exit code."""
    from geomono.cli.common import write_json
    from geomono.metrics.kitti_ap import evaluate, normalise_classes, read_label_folders

    classes = normalise_classes(args.classes)
    folders = read_label_folders(args.gt, args.det)
    if folders.missing_det:
        n = len(folders.missing_det)
        print(
            f"geomono eval: warning: {n} ground-truth frame{'s' if n > 1 else ''} ha{'ve' if n > 1 else 's'} no "
            f"detection file in {args.det} (e.g. {folders.missing_det[0]}.txt): scored as frames with no detections",
            file=sys.stderr,
        )
    result = evaluate(folders.gt, folders.det, classes, r11_points=args.r11_points, progress=True)
    if not result.rows:
        print("geomono eval: warning: no ground truth of the evaluated classes: nothing to score", file=sys.stderr)
    print(result.format_table())
    if args.json:
        write_json(args.json, result.to_dict())
    return 0
