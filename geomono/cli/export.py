"""``geomono export --onnx FILE``: the detector (network + decoder) as ONNX with ``K`` as an input."""

from __future__ import annotations

import argparse
import sys

from geomono.errors import InputError


def add_parser(subparsers) -> None:
    """Register ``geomono export``."""
    p = subparsers.add_parser(
        "export",
        help="export the detector to ONNX (inputs: normalised image and K)",
        description="Export network + decoder as one ONNX graph. Inputs: 'image' (B, 3, H, W) float32 normalised "
        "RGB, H and W multiples of 32; 'K' (B, 3, 3) float32 intrinsics of that image. Outputs: top-k "
        "detections (score, class_id, center_px, location_m, dims_m, alpha_rad, rotation_y_rad, box2d_px, ...).",
    )
    p.add_argument("--onnx", required=True, metavar="FILE", help="output .onnx file")
    p.add_argument("--weights", metavar="FILE", help="detector weights (default: the shipped weights)")
    p.add_argument("--check", action="store_true", help="compare onnxruntime's outputs with torch's on a test input")
    p.add_argument(
        "--no-flip-test",
        action="store_true",
        help="run the network once per image (half the time) instead of averaging it with the mirror image",
    )
    p.set_defaults(func=run)


#: ``--check`` fails above this largest difference between onnxruntime's and torch's outputs (metres, pixels,
#: radians and scores alike; float32 arithmetic in another order gives about 1e-4 on the test input).
CHECK_TOLERANCE = 1e-2


def run(args: argparse.Namespace) -> int:
    """Run ``geomono export``."""
    from geomono.cli.common import check_out_file, require_file, same_file

    if args.weights is not None:
        require_file(args.weights, "weights file")

    check_out_file(args.onnx, "--onnx")
    if args.weights is not None and same_file(args.onnx, args.weights):
        raise InputError(f"--onnx {args.onnx} is the --weights file: the export would replace the weights")
    from detector.export import check_onnx, export_onnx
    from detector.infer import default_weights_path, load_weights

    shipped = default_weights_path().parent
    if any(same_file(args.onnx, f) for f in shipped.iterdir()):  # without --weights the default was unguarded
        raise InputError(f"--onnx {args.onnx} is a file geomono ships in {shipped}: the export would replace it")

    model, _, _ = load_weights(args.weights)
    flip = not args.no_flip_test
    path = export_onnx(model, args.onnx, flip_test=flip)
    print(f"export: wrote {path}", file=sys.stderr)
    if args.check:
        err = check_onnx(model, path, flip_test=flip)
        print(f"export: max |onnxruntime - torch| = {err:.3g}", file=sys.stderr)
        if not err <= CHECK_TOLERANCE:
            raise InputError(
                f"--check: onnxruntime's outputs differ from torch's by {err:.3g}, more than {CHECK_TOLERANCE:g} "
                f"({path} was written; it does not reproduce the detector)"
            )
    return 0
