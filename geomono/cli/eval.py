"""``geomono eval``: KITTI object evaluation of a detection folder against a ground-truth folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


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
        default=41,
        help="R11 as every 4th point of the 41-step curve like the Python ports that report R40 and R11 together "
        "(41, default), or from its own 11-step sampling like the pre-2019 C++ devkit (11)",
    )
    p.add_argument(
        "--frames",
        metavar="FILE",
        help="evaluate only the frames listed in FILE, one a line (e.g. KITTI ImageSets/val.txt); "
        "detection files of other frames are ignored",
    )
    p.add_argument("--plots", metavar="DIR", help="also write precision-recall curves, one PNG per class and IoU")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the evaluation; returns the exit code."""
    from geomono.cli.common import check_out_file, check_out_folder, same_file, write_json
    from geomono.errors import InputError
    from geomono.metrics.kitti_ap import evaluate_folders, normalise_classes, read_frame_list

    classes = normalise_classes(args.classes)
    if args.json:
        check_out_file(args.json, "--json")
        json_path = Path(args.json).resolve()
        for flag, folder in (("--gt", args.gt), ("--det", args.det)):
            if json_path.parent == Path(folder).resolve() and json_path.suffix == ".txt":
                raise InputError(f"--json {args.json} is a label file of {flag} {folder}: give a file elsewhere")
        if args.frames and same_file(args.json, args.frames):
            raise InputError(f"--json {args.json} is the --frames list: give a file elsewhere")
    if args.plots:
        check_out_folder(args.plots, "--plots")
    frames = read_frame_list(args.frames) if args.frames else None
    folders = evaluate_folders(args.gt, args.det, classes, frames, r11_points=args.r11_points, progress=True)
    if folders.missing_det:
        n = len(folders.missing_det)
        print(
            f"geomono eval: warning: {n} ground-truth frame{'s' if n > 1 else ''} ha{'ve' if n > 1 else 's'} no "
            f"detection file in {args.det} (e.g. {folders.missing_det[0]}.txt): scored as frames with no detections"
            + ("" if args.frames else " (--frames FILE evaluates a split only)"),
            file=sys.stderr,
        )
    if folders.scored_gt:
        n = len(folders.scored_gt)
        print(
            f"geomono eval: warning: the ground truth of {n} frame{'s' if n > 1 else ''} has scores (16 fields; "
            f"KITTI's has 15), e.g. {Path(args.gt) / folders.scored_gt[0]}.txt: detections given as --gt? "
            "(scored as ground truth, the scores ignored)",
            file=sys.stderr,
        )
    result = folders.result
    if not result.rows:
        print("geomono eval: warning: no ground truth of the evaluated classes: nothing to score", file=sys.stderr)
    print(result.format_table())
    if args.plots:  # before the JSON: a plot that cannot be written leaves no JSON behind
        for path in write_pr_plots(result, args.plots):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        write_json(args.json, result.to_dict())
    return 0


def write_pr_plots(result, out_dir) -> list:
    """One PNG per row of ``result``: interpolated precision (and AOS) against recall, 41 steps."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomono.cli.common import check_out_file
    from geomono.draw import save_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    recall = [i / 40 for i in range(41)]
    paths = []
    names = [out_dir / f"pr_{row.key.replace('@', '_at_')}.png" for row in result.rows]
    for path in names:  # every name checked before the first is written (a folder pr_Car.png failed midway)
        check_out_file(path, "--plots")
    for row, path in zip(result.rows, names):
        fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), sharey=True)
        for ax, metric in zip(axes, ("2d", "bev", "3d", "aos")):
            if metric == "aos" and not result.aos_computed:  # (curves were drawn, their legend "easy nan")
                ax.set_title(f"{row.key} AOS")
                ax.text(0.5, 0.5, "not computed\n(a detection has alpha = -10)", ha="center", va="center")
                ax.set_xlim(0, 1)
                ax.set_xlabel("recall step i / 40 (the devkit's axis)")
                continue
            for diff in ("easy", "moderate", "hard"):
                curve = row.curves[(metric, diff)]
                values = curve.aos if metric == "aos" else curve.precision
                ap40 = row.metric(metric).R40[("easy", "moderate", "hard").index(diff)]
                ax.plot(recall, values, label=f"{diff} {ap40:.1f}")
            iou = row.iou[("2d", "bev", "3d").index(metric if metric != "aos" else "2d")]
            ax.set_title(f"{row.key} {metric.upper()} (IoU {iou:g})")
            ax.set_xlabel("recall step i / 40 (the devkit's axis)")
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(title="AP R40", fontsize=8)
        axes[0].set_ylabel("precision (AOS: orientation similarity)")
        fig.tight_layout()
        save_figure(fig, path, 80)
        plt.close(fig)
        paths.append(path)
    return paths
