"""``geomono compare DATA [--methods classical,learned,fused] [--json FILE] [--plots DIR]``.

Runs attitude estimators over a folder with ground truth (``image_2/``, ``calib/``, ``attitude.csv``)
and prints one table row per method; ``--json`` writes the same numbers (and per-frame values).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from geomono.cli.common import nonnegative_int

DEFAULT_METHODS = "classical,learned,fused"


def add_parser(subparsers) -> None:
    """Register ``compare``."""
    p = subparsers.add_parser(
        "compare",
        help="classical vs learned vs fused attitude on a folder with ground truth",
        description=__doc__.split("\n\n")[1].replace("``", ""),
    )
    p.add_argument("data", metavar="DATA", help="folder with image_2/, calib/ and attitude.csv")
    p.add_argument(
        "--methods",
        default=DEFAULT_METHODS,
        help="comma-separated: classical, learned, fused (both, inverse-variance through the Kalman update), "
        "fused_kalman (sequence folders with times.txt: the filter over time) (default: %(default)s)",
    )
    p.add_argument("--json", metavar="FILE", help="write the numbers as JSON")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--weights", metavar="FILE", help="weights of the learned estimator (default: shipped)")
    p.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the classical estimator's RANSAC (default 0)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _shipped(weights: str) -> bool:
    """Whether ``weights`` is the shipped attitude net's file (its std calibration is the shipped one)."""
    from detector.attitude_net import DEFAULT_WEIGHTS
    from geomono.cli.common import same_file

    return same_file(weights, DEFAULT_WEIGHTS)


def run(args: argparse.Namespace) -> int:
    """Build the estimators that the methods need, compare, print, write."""
    from geomono.cli.common import (
        check_out_file,
        check_out_folder,
        learned_estimator,
        refuse_output_in_inputs,
        write_json,
    )
    from geomono.compare import FUSED, FUSED_KALMAN, compare, format_table, write_plots
    from geomono.errors import InputError

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    data = Path(args.data)
    inputs = {
        "files": [data / name for name in ("attitude.csv", "times.txt", "poses.txt", "video.mp4", "preview.png")],
        "folders": [data / sub for sub in ("image_2", "calib", "label_2", "label_level")],
    }
    if args.json:
        check_out_file(args.json, "--json")
        refuse_output_in_inputs(args.json, "--json", **inputs)
    if args.plots:
        check_out_folder(args.plots, "--plots")
        refuse_output_in_inputs(args.plots, "--plots", **inputs)
    if not methods:
        raise InputError("--methods: give at least one method")
    known = ("classical", "learned", FUSED, FUSED_KALMAN)
    for m in methods:
        if m not in known:
            raise InputError(f"--methods: unknown method {m!r} (known: {', '.join(known)})")
    need = set(methods)
    if need & {FUSED, FUSED_KALMAN}:
        need |= {"classical", "learned"}
    estimators = {}
    if "classical" in need:
        from geomono.attitude import AttitudeConfig, estimate_attitude

        config = AttitudeConfig(seed=args.seed)
        estimators["classical"] = lambda image, intr: estimate_attitude(image, intr, config)
    if "learned" in need:
        estimators["learned"] = learned_estimator("--methods learned", args.weights).estimate
    if args.weights and "learned" not in need:
        print(
            f"geomono compare: warning: --weights {args.weights} is not used: no method runs the learned estimator",
            file=sys.stderr,
        )
    if args.weights and set(methods) & {FUSED, FUSED_KALMAN} and not _shipped(args.weights):
        print(
            "geomono compare: warning: the fusion weighs the learned estimate by the std calibration fitted for "
            f"the shipped weights (geomono.uncertainty.DEFAULT_CALIBRATIONS), not for {args.weights}",
            file=sys.stderr,
        )
    report = compare(args.data, estimators, methods, progress=not args.quiet)
    print(f"{args.data}: {len(report.frames)} frames")
    print(format_table(report.summaries))
    try:
        if args.json:
            write_json(args.json, report.to_json())
    except OSError as e:  # checked before the run; a folder that could not be made, a full disk: say which flag
        raise InputError(f"{args.json}: --json cannot be written: {e.strerror or e}") from None
    try:
        if args.plots:
            paths = write_plots(report, args.plots)
            print(f"plots: {', '.join(str(p) for p in paths)}", file=sys.stderr)
    except OSError as e:
        raise InputError(f"{args.plots}: --plots cannot be written: {e.strerror or e}") from None
    return 0
