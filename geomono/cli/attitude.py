"""``geomono attitude INPUT... [--out FILE.jsonl] [--method classical|learned]`` (``CONTRACTS.md``).

One JSON object per image, in input order, flushed line by line. An image that shows nothing usable
is ``valid: false`` with a reason (exit code 0); a user's mistake (missing file, unreadable image,
bad intrinsics or calib) is one line on stderr and exit code 1.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers) -> None:
    """Register ``geomono attitude``."""
    from geomono.cli.common import add_intrinsics_args, nonnegative_int, positive_int, remember_options

    p = subparsers.add_parser(
        "attitude",
        help="camera pitch, roll and yaw from single images (vanishing points)",
        description="Estimate the camera's pitch and roll (and yaw) to the road from each image. "
        "INPUT: image files, folders of images, or KITTI object roots (per-frame calib used).",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="image files, folders, or KITTI object roots")
    p.add_argument("--out", metavar="FILE.jsonl", help="output file (default: stdout)")
    p.add_argument(
        "--method",
        choices=("classical", "learned"),
        default="classical",
        help="geometry (vanishing points; default) or the shipped attitude network",
    )
    p.add_argument(
        "--mount",
        metavar="FILE",
        help="mounting file from 'geomono calibrate --mount-out': also report each frame's deviation from it "
        "(pitch_dev_deg, roll_dev_deg, yaw_dev_deg)",
    )
    add_intrinsics_args(p)
    g = p.add_argument_group("classical estimator")
    classical = []  # its options: --method learned refuses them (changed_options)

    def add(*names, **kwargs) -> None:
        classical.append(g.add_argument(*names, **kwargs))

    add(
        "--fast",
        action="store_true",
        help="fast path: FLD at half resolution + full-resolution refinement, 1024 previewed RANSAC hypotheses; "
        "4-5x faster, less accurate (--detector/--downscale/--hypotheses/--restarts/--preview override it)",
    )
    add("--detector", choices=("lsd", "fld"), default=None, help="line segment detector (default lsd, fld with --fast)")
    add(
        "--downscale",
        type=float,
        default=None,
        help="detect segments at this scale (0 < s <= 1; default 1, 0.5 with --fast)",
    )
    add(
        "--bands",
        type=positive_int,
        default=None,
        metavar="N",
        help="detect segments in N horizontal bands at once, one thread each (default 1: the whole image); "
        "2 takes LSD 21-35%% less time on two cores; the result depends on N, not on the number of cores",
    )
    add("--seed", type=nonnegative_int, default=0, help="RANSAC seed (default 0)")
    add(
        "--hypotheses",
        type=positive_int,
        default=None,
        metavar="N",
        help="RANSAC hypotheses a run (default 256, 1024 with --fast); more make the result depend less on --seed",
    )
    add(
        "--restarts",
        type=positive_int,
        default=None,
        metavar="N",
        help="independent RANSAC runs, the best fit after refinement kept (default 4, 1 with --fast)",
    )
    add(
        "--preview",
        type=int,
        default=None,
        metavar="N",
        help="rank each batch of hypotheses on the N longest segments first and score only its best eighth on all "
        "(0: off, the default; 64 with --fast)",
    )
    add(
        "--no-mask-fill",
        action="store_true",
        help="keep segments along exactly black (0) pixels: by default they are taken for a warped image's black "
        "border and dropped, which also drops real edges of crushed blacks or a 1-bit image",
    )
    add("--roll-prior-deg", type=float, default=None, help="Gaussian prior on roll, degrees")
    add(
        "--roll-prior-std-deg",
        type=float,
        default=1.0,
        help="its standard deviation, degrees (default 1; needs the prior)",
    )
    add("--pitch-prior-deg", type=float, default=None, help="Gaussian prior on pitch, degrees")
    add(
        "--pitch-prior-std-deg",
        type=float,
        default=1.0,
        help="its standard deviation, degrees (default 1; needs the prior)",
    )
    remember_options(p, "classical", classical)
    p.set_defaults(func=run)


def _config(args: argparse.Namespace):
    import math
    from dataclasses import replace

    from geomono.attitude import PRIOR_LIMITS_DEG, PRIOR_STD_RANGE_DEG, AttitudeConfig
    from geomono.cli.common import changed_options
    from geomono.errors import InputError

    cfg = AttitudeConfig.fast(seed=args.seed) if args.fast else AttitudeConfig(seed=args.seed)
    if args.detector is not None:
        cfg = replace(cfg, detector=args.detector)
    if args.downscale is not None:
        if not (math.isfinite(args.downscale) and 0 < args.downscale <= 1):
            raise InputError(f"--downscale must be in (0, 1], got {args.downscale}")
        cfg = replace(cfg, downscale=args.downscale)
    if args.bands is not None:
        cfg = replace(cfg, bands=args.bands)
    if args.no_mask_fill:
        cfg = replace(cfg, mask_fill=False)
    if args.hypotheses is not None:
        cfg = replace(cfg, ransac_iterations=args.hypotheses, ransac_min_iterations=args.hypotheses)
    if args.restarts is not None:
        cfg = replace(cfg, ransac_restarts=args.restarts)
    if args.preview is not None:
        if args.preview != 0 and args.preview < 3:
            raise InputError(f"--preview must be 0 (off) or >= 3 segments, got {args.preview}")
        cfg = replace(cfg, ransac_preview=args.preview or None)
    for name, limit in PRIOR_LIMITS_DEG.items():
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and abs(v) < limit):
            raise InputError(f"--{name.replace('_', '-')} must be in (-{limit:g}, {limit:g}) degrees, got {v}")
    given = changed_options(args, "classical")
    for name in ("roll_prior_std_deg", "pitch_prior_std_deg"):
        v, flag = getattr(args, name), "--" + name.replace("_", "-")
        lo, hi = PRIOR_STD_RANGE_DEG
        if not (lo <= v <= hi):
            raise InputError(f"{flag} must be in [{lo:g}, {hi:g}] degrees, got {v}")
        prior = name.replace("_std_deg", "_deg")
        if getattr(args, prior) is None and flag in given:  # the std of no prior would be ignored: refused
            raise InputError(f"{flag} is the standard deviation of --{prior.replace('_', '-')}, which is not given")
    return replace(
        cfg,
        roll_prior_deg=args.roll_prior_deg,
        roll_prior_std_deg=args.roll_prior_std_deg,
        pitch_prior_deg=args.pitch_prior_deg,
        pitch_prior_std_deg=args.pitch_prior_std_deg,
    )


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    from geomono.attitude import estimate_attitude
    from geomono.cli.common import (
        changed_options,
        check_frame_calibs,
        check_out_file,
        explicit_intrinsics,
        learned_estimator,
        resolve_intrinsics,
        same_file,
        undistorted,
    )
    from geomono.errors import InputError
    from geomono.images import read_image
    from geomono.inputs import expand_inputs

    frames = expand_inputs(args.inputs)
    if args.method == "learned":
        given = changed_options(args, "classical")
        if given:
            raise InputError(f"{given[0]} is an option of the classical estimator; --method learned takes none")
        estimator = learned_estimator("--method learned").estimate
        cfg = None
    else:
        cfg = _config(args)
        estimator = estimate_attitude
    explicit_intrinsics(args, 640, 480, check_only=True)  # a bad flag or calib fails before any output
    check_frame_calibs(args, frames)  # the frames' own calibs too, before --out is opened
    mount = None
    if args.mount:
        from geomono.mount import deviation_from_mount, read_mount

        mount = read_mount(args.mount)
    if args.out:
        check_out_file(args.out, "--out")
        # opened for writing first, an input named by mistake (an image, the calib, the mount file, by a link or
        # another path) was emptied before it was read
        inputs = [fr.image_path for fr in frames] + [fr.calib_path for fr in frames if fr.calib_path is not None]
        inputs += [x for x in (args.calib, args.mount) if x]
        if any(same_file(args.out, x) for x in inputs):
            raise InputError(f"--out {args.out} is one of the inputs; give another file")
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    from geomono.cli.common import RecordLines, UnreadImages
    from geomono.errors import ImageReadError

    unread = UnreadImages()  # images that could not be read: the others are still estimated, then the run exits 1
    with RecordLines(args.out, len(frames)) as out, unread.named_in_errors():
        for fr in frames:
            try:
                image = read_image(fr.image_path)
            except ImageReadError as exc:
                unread.add(exc)
                continue
            h, w = image.shape[:2]
            intr = resolve_intrinsics(args, w, h, fr.calib_path, missing_calib=fr.missing_calib)
            image = undistorted(args, image, intr, fr.calib_path)
            att = estimator(image, intr, cfg) if cfg is not None else estimator(image, intr)
            record = att.to_record(fr.frame, str(fr.image_path))
            record["intrinsics_assumed"] = bool(intr.assumed)  # on every line: the same fields in each
            if mount is not None:
                record.update(deviation_from_mount(att, mount).to_fields())
            out.write(record)
    unread.raise_if_any("records", f"written to {args.out or 'stdout'}", len(frames))
    return 0
