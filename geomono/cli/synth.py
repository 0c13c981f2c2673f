"""``geomono synth --out DIR --frames N --seed S [--sigma-deg 1.0] [--sequence]``: synthetic KITTI scenes."""

from __future__ import annotations

import argparse
import math

from geomono.cli.common import check_sigma_deg, nonnegative_int

#: The largest image side ``synth`` renders (8K; a frame's buffers grow with its area, and 100000 px a side
#: would ask for tens of GB).
MAX_SIDE_PX = 8192

#: A drive's frame rate without --fps, Hz (KITTI's).
DEFAULT_FPS = 10.0

#: The most frames one synth run makes: KITTI's six-digit frame stems.
MAX_FRAMES = 1_000_000


def add_parser(subparsers) -> None:
    """Register ``synth``."""
    p = subparsers.add_parser(
        "synth",
        help="generate synthetic KITTI-format driving scenes with exact labels and camera attitude",
        description="Writes a KITTI object root: image_2, calib, label_2 (perturbed camera frame), label_level "
        "(level frame) and attitude.csv; --sequence adds video.mp4, poses.txt and times.txt.",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output KITTI object root")
    p.add_argument("--frames", type=int, required=True, metavar="N", help="number of frames (>= 1)")
    p.add_argument(
        "--seed", type=nonnegative_int, default=0, metavar="S", help="random seed (default 0; same seed, same bytes)"
    )
    p.add_argument(
        "--sigma-deg", type=float, default=1.0, help="std of per-frame pitch and roll, degrees (0..20, default 1)"
    )
    p.add_argument("--mount-pitch-deg", type=float, default=0.0, help="fixed mounting pitch added to every frame")
    p.add_argument("--mount-roll-deg", type=float, default=0.0, help="fixed mounting roll added to every frame")
    p.add_argument(
        "--sequence", action="store_true", help="one continuous drive (also video.mp4, poses.txt, times.txt)"
    )
    p.add_argument("--fps", type=float, default=None, help="frame rate of --sequence (default 10, as KITTI)")
    p.add_argument("--width", type=int, default=1242, help="image width, px (default 1242)")
    p.add_argument("--height", type=int, default=375, help="image height, px (default 375)")
    p.add_argument(
        "--p2",
        metavar="12 NUMBERS",
        help="camera-2 projection matrix, row-major, comma or space separated (default: KITTI's P2)",
    )
    p.add_argument(
        "--cam-height-m", type=float, default=1.65, help="camera height above the road, metres (default 1.65)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace the frames of a previous run in --out")
    p.add_argument("--clean", action="store_true", help="no lighting noise, blur or compression (for debugging)")
    p.set_defaults(func=run)


def _parse_p2(text: str, size: tuple[int, int] | tuple[None, None] = (None, None)):
    import numpy as np

    from geomono.errors import InputError

    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(f"--p2: expected 12 numbers, got {text!r}") from None
    if len(values) != 12 or not all(math.isfinite(v) for v in values):
        raise InputError(f"--p2: expected 12 finite numbers, got {len(values)}")
    P = np.array(values).reshape(3, 4)
    if P[0, 0] <= 0 or P[1, 1] <= 0 or abs(P[2, 2] - 1.0) > 1e-9:
        raise InputError("--p2: expected fx > 0, fy > 0 and P[2, 2] = 1")
    from geomono.camera import Intrinsics
    from geomono.errors import CameraError

    try:  # the renderer uses fx, fy, cx, cy only: a skew would be in calib/ but not in the images
        Intrinsics.from_P(P, *size)
    except CameraError as exc:
        raise InputError(f"--p2: {exc}") from None
    return P


#: The frame rates a sequence may have, Hz: a dashcam's video, not a time-lapse.
MIN_FPS, MAX_FPS = 1.0, 1000.0


def run(args: argparse.Namespace) -> int:
    """Run ``geomono synth``."""
    from geomono.errors import InputError
    from geomono.synth import CameraConfig, SynthConfig, write_dataset
    from geomono.synth.generate import KITTI_P2

    if not 1 <= args.frames <= MAX_FRAMES:
        # KITTI's six-digit stems end at 999999 (later ones sorted out of order), and a --sequence lays out its whole
        # drive first: 1e8 frames ended in a MemoryError traceback and a half-made folder
        raise InputError(f"--frames must be in [1, {MAX_FRAMES}], got {args.frames}")
    check_sigma_deg(args.sigma_deg)
    if not math.isfinite(args.cam_height_m) or args.cam_height_m <= 0:
        raise InputError(f"--cam-height-m must be > 0, got {args.cam_height_m}")
    if args.fps is not None and not args.sequence:  # independent frames have no rate: it did nothing
        raise InputError("--fps is the frame rate of a --sequence drive; independent frames have none")
    if args.fps is None:
        args.fps = DEFAULT_FPS
    if not MIN_FPS <= args.fps <= MAX_FPS:  # NaN, 0 and negative rates too
        # the road is laid out for the whole drive: at 1e-6 fps its 2 frames lie 15,000 km apart (8.6 TiB of road)
        raise InputError(f"--fps must be in [{MIN_FPS:g}, {MAX_FPS:g}] frames a second, got {args.fps:g}")
    for name in ("mount_pitch_deg", "mount_roll_deg"):
        if not math.isfinite(getattr(args, name)) or abs(getattr(args, name)) > 30:
            raise InputError(f"--{name.replace('_', '-')} must be within +-30 degrees")
    if args.width < 16 or args.height < 16:
        raise InputError(f"image size must be at least 16x16, got {args.width}x{args.height}")
    if args.width > MAX_SIDE_PX or args.height > MAX_SIDE_PX:
        raise InputError(f"image size must be at most {MAX_SIDE_PX}x{MAX_SIDE_PX}, got {args.width}x{args.height}")
    from geomono.cli.common import check_out_folder

    check_out_folder(args.out)
    P2 = _parse_p2(args.p2, (args.width, args.height)) if args.p2 else KITTI_P2.copy()
    cam = CameraConfig(P2=P2, width=args.width, height=args.height, cam_height_m=args.cam_height_m)
    from geomono.camera import Intrinsics
    from geomono.cli.common import warn_principal_point_outside

    # --width/--height keep the camera matrix: KITTI's at 320x240 puts its principal point outside the image
    subject = "--p2" if args.p2 else "KITTI's P2 (the default; give --p2 for another size)"
    warn_principal_point_outside(
        Intrinsics.from_P(P2, args.width, args.height), args.width, args.height, subject, "image"
    )
    cfg = SynthConfig(
        camera=cam,
        sigma_rad=math.radians(args.sigma_deg),
        mount_pitch_rad=math.radians(args.mount_pitch_deg),
        mount_roll_rad=math.radians(args.mount_roll_deg),
        effects=not args.clean,
    )
    summary = write_dataset(
        args.out,
        args.frames,
        args.seed,
        cfg,
        progress=True,
        sequence=args.sequence,
        fps=args.fps,
        overwrite=args.overwrite,
    )
    objs = ", ".join(f"{k} {v}" for k, v in sorted(summary.objects.items()))
    print(f"wrote {summary.frames} frames to {summary.out_dir} ({objs or 'no objects'})")
    return 0
