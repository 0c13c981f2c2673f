"""``geomono calibrate``: fit the camera's mounting attitude to KITTI odometry poses, report the residuals.

``geomono calibrate --poses FILE (--images DIR... [intrinsics] | --estimates FILE.jsonl) [--json FILE]``
(``CONTRACTS.md``). The work is :func:`calib.calibration.calibrate`; this module parses, reads, prints, writes.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from geomono.cli.common import (
    RecordLines,
    add_intrinsics_args,
    check_out_file,
    check_out_folder,
    check_positive,
    nonnegative_int,
    resolve_intrinsics,
    same_file,
    undistorted,
    write_json,
)


def plot_suffixes() -> list[str]:
    """The file suffixes ``--plot`` can write: matplotlib's formats (it picks one from the suffix)."""
    from matplotlib.figure import Figure

    return sorted(f".{ext}" for ext in Figure().canvas.get_supported_filetypes())


def add_parser(subparsers) -> None:
    """Register ``geomono calibrate``."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit the camera's mounting attitude to KITTI odometry poses and report residuals",
        description=(
            "Associate per-frame attitude estimates with KITTI odometry ground-truth poses (a frame's stem is "
            "its pose line, or by time), fit the constant mounting attitude R_cam0_level0 robustly, and report "
            "pitch/roll residuals before and after the fit (RMSE, median, p95, max, degrees) and the angular "
            "error per metre driven. The intrinsics options and --seed are those of the estimator --images runs "
            "(refused with --estimates)."
        ),
    )
    p.add_argument("--poses", required=True, metavar="FILE", help="KITTI odometry poses/XX.txt (T_0_i of camera 0)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--images",
        nargs="+",
        metavar="DIR",
        help="image folders or files (a KITTI sequence folder: one image a frame, from image_2, else image_3, "
        "image_0, image_1); the classical estimator runs on them",
    )
    src.add_argument("--estimates", metavar="FILE.jsonl", help="'geomono attitude' or 'geomono run' JSONL records")
    p.add_argument(
        "--raw",
        action="store_true",
        help="with 'geomono run' records: fit the single-frame pitch_raw_deg/roll_raw_deg, not the smoothed angles",
    )
    add_intrinsics_args(p)
    p.add_argument(
        "--times",
        metavar="FILE",
        help="the poses' times.txt (default: found beside the images, at poses/../sequences/XX/times.txt or "
        "beside the poses)",
    )
    p.add_argument("--no-times", action="store_true", help="do not look for a times.txt")
    p.add_argument(
        "--associate",
        choices=("index", "time"),
        default="index",
        help="index: a frame's stem is its pose line (default); time: the record's t_s (else times.txt at its "
        "index) plus the time offset, poses interpolated",
    )
    p.add_argument("--time-offset-s", type=float, default=0.0, metavar="S", help="added to the estimates' times")
    p.add_argument(
        "--fit-time-offset",
        type=float,
        metavar="MAX_S",
        help="search the time offset within MAX_S seconds (> 0) of --time-offset-s (default: no search)",
    )
    p.add_argument(
        "--fit",
        choices=("huber", "tukey", "median", "mean"),
        default="huber",
        help="robust fit of the mounting attitude (default huber; mean only for comparison)",
    )
    p.add_argument(
        "--weight-by-std",
        action="store_true",
        help="weight each frame's implied mount angles by their inverse variance, the estimates' stds carried "
        "through the pose (not with --fit median; unweighted, with a warning, where a frame has no std)",
    )
    p.add_argument("--json", metavar="FILE", help="write the report as JSON")
    p.add_argument("--mount-out", metavar="FILE", help="write the mounting file that --mount FILE accepts")
    p.add_argument("--plot", metavar="FILE.png", help="plot estimates and reference over frames")
    p.add_argument(
        "--trajectory-out",
        metavar="DIR",
        help="write reference and estimate trajectories of the used frames in KITTI and TUM formats (for evo)",
    )
    p.add_argument("--estimates-out", metavar="FILE.jsonl", help="with --images: save the estimator's records")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the estimator's RANSAC (default 0)")
    p.set_defaults(func=run)


def _refuse_times_of_positions(args: argparse.Namespace) -> None:
    """With ``--associate time``, refuse the records of a ``geomono run`` over a plain image folder.

    Their ``t_s`` are positions over the folder's rate (``--fps``), not a clock: seq 06's frames 12, 13, 14
    and 17 read 0.0-0.3 s and were matched to poses 0-3 without a word (their residuals looked fine). The run's
    ``run.json`` beside the records says what it read; a KITTI sequence's times and a video's are clocks.
    """
    if args.associate != "time":
        return
    import json

    from geomono.errors import InputError

    run_json = Path(args.estimates).parent / "run.json"
    try:
        kind = json.loads(run_json.read_text(encoding="utf-8")).get("source_kind")
    except (OSError, ValueError, AttributeError, RecursionError):  # no run folder, or not one geomono wrote
        return
    if kind == "images":
        raise InputError(
            f"--associate time: {args.estimates} is a run over a folder of images ({run_json}), whose t_s are "
            "positions over its --fps, not the poses' clock; use --associate index (frames named by pose line), "
            "or run over the KITTI sequence folder, whose times.txt the run reads"
        )


def _find_times(args, poses_path: Path) -> Path | None:
    if args.no_times:
        return None
    if args.times:
        return Path(args.times)
    candidates = []
    for item in args.images or []:
        d = Path(item)
        d = d if d.is_dir() else d.parent
        candidates += [d / "times.txt", d.parent / "times.txt"]
    candidates.append(poses_path.parent.parent / "sequences" / poses_path.stem / "times.txt")
    candidates.append(poses_path.parent / "times.txt")  # beside the poses, as geomono synth --sequence writes them
    return next((c for c in candidates if c.is_file()), None)


def _image_frames(items: list[str]):
    """Frames of ``--images``: files, folders, or KITTI sequence folders.

    A sequence folder gives one image a frame: image_2's, else image_3's, image_0's, image_1's.
    """
    from geomono.errors import InputError
    from geomono.inputs import FrameInput, expand_inputs, is_kitti_root, list_images

    frames: dict[str, FrameInput] = {}
    for item in items:
        path = Path(item)
        # a KITTI object root (what geomono synth --sequence writes) pairs its images with calib/ (CONTRACTS.md)
        cams = [path / f"image_{k}" for k in (2, 3, 0, 1)] if path.is_dir() and not is_kitti_root(path) else []
        cams = [c for c in cams if c.is_dir()]
        if cams:
            found = [FrameInput(p.stem, p) for c in cams for p in list_images(c)]
            if not found:
                raise InputError(f"{path}: sequence folder holds no images")
        else:
            found = expand_inputs([path])
        for f in found:
            frames.setdefault(f.frame, f)
    return sorted(frames.values(), key=lambda f: (len(f.frame), f.frame))


def _sequence_calib(items: list[str]) -> Path | None:
    for item in items:
        d = Path(item)
        d = d if d.is_dir() else d.parent
        for c in (d / "calib.txt", d.parent / "calib.txt"):
            if c.is_file():
                return c
    return None


def _estimate_images(args, frames, poses, times, times_path):
    """Run the classical estimator on ``--images``' ``frames`` (:func:`_image_frames`); records to ``--estimates-out``.

    What the association would refuse once every image is estimated (minutes on a sequence) is checked first.
    """
    from tqdm import tqdm

    from calib.estimates import estimates_from_records, pose_index_of
    from calib.fit import check_times
    from calib.odometry import check_covers
    from geomono.attitude import AttitudeConfig, estimate_attitude
    from geomono.errors import InputError
    from geomono.images import read_image

    check_covers(poses, [pose_index_of(f.frame) for f in frames if pose_index_of(f.frame) >= 0], "the images")
    check_times(poses, times, str(times_path))
    nameless = [f.frame for f in frames if pose_index_of(f.frame) < 0]
    if times is None and (args.associate == "time" or args.fit_time_offset is not None or args.time_offset_s):
        raise InputError("association by time (or a time offset) needs the poses' times.txt (--times FILE)")
    if nameless:  # an image's record has no t_s: by index or by time, its stem must name its pose line
        raise InputError(f"image {nameless[0]!r} names no pose index (expected a stem like 000012)")
    seq_calib = _sequence_calib(args.images)
    config = AttitudeConfig(seed=args.seed)
    if args.estimates_out:
        Path(args.estimates_out).parent.mkdir(parents=True, exist_ok=True)
    records = []
    out = RecordLines(args.estimates_out, len(frames)) if args.estimates_out else contextlib.nullcontext()
    with out, _estimates_out_named(out):
        for f in tqdm(frames, desc="attitude", unit="frame", file=sys.stderr, disable=len(frames) < 2):
            img = read_image(f.image_path)
            h, w = img.shape[:2]
            calib_path = f.calib_path if f.calib_path is not None else seq_calib  # the frame's own, else the sequence's
            intr = resolve_intrinsics(args, w, h, calib_path)
            img = undistorted(args, img, intr, calib_path)  # the distortion of the calib that gave K
            rec = estimate_attitude(img, intr, config).to_record(f.frame, str(f.image_path))
            rec["intrinsics_assumed"] = bool(intr.assumed)
            records.append(rec)
            if args.estimates_out:
                out.write(rec)  # flushed as it comes, each line whole
    return estimates_from_records(records, "<images>"), _intrinsics_source(args, frames, seq_calib, records)


@contextlib.contextmanager
def _estimates_out_named(out):
    """An input error in the frames' loop also says what ``--estimates-out`` now holds.

    (QA, session 37: an unreadable image stopped the run with the file already rewritten, the records before the image
    in it, and the error said nothing of it.) A write error of the file says so itself (:class:`RecordLines`).
    """
    from geomono.errors import GeomonoError, OutputError

    try:
        yield
    except OutputError:
        raise
    except GeomonoError as exc:
        if getattr(out, "path", None) is None:
            raise
        raise type(exc)(
            f"{exc} (--estimates-out {out.path} now holds the {out.written} record(s) before this frame)"
        ) from None


def _intrinsics_source(args, frames, seq_calib: Path | None, records: list[dict]) -> dict:
    """Where ``--images``' camera came from, for the JSON: ``intrinsics`` (in words) and ``intrinsics_assumed``."""
    from geomono.conventions import DEFAULT_DASHCAM_HFOV_DEG

    if args.calib:
        source = f"--calib {args.calib}"
    elif args.intrinsics:
        source = f"--intrinsics {args.intrinsics}"
    elif args.fov_deg is not None:
        source = f"--fov-deg {args.fov_deg:g}"
    elif any(f.calib_path is not None for f in frames):
        source = "each frame's calib/ file"
    elif seq_calib is not None:
        source = str(seq_calib)
    else:
        source = f"assumed (a {DEFAULT_DASHCAM_HFOV_DEG:g} degree horizontal field of view)"
    return {"intrinsics": source, "intrinsics_assumed": any(r["intrinsics_assumed"] for r in records)}


#: The files ``--trajectory-out DIR`` writes, in that folder.
TRAJECTORY_FILES = ("reference.kitti.txt", "estimate.kitti.txt", "reference.tum.txt", "estimate.tum.txt")


def _refuse_outputs_over_inputs(args, frames, outputs: list[tuple[str, str]], poses_path: Path, times_path) -> None:
    """InputError when an output file is an input or another output.

    The inputs: the poses, times and estimates, and with ``--images`` every image and the calib files that give
    their camera (``--calib``, a found ``calib.txt``, a root's ``calib/`` files): ``--estimates-out`` named as one
    of the images emptied it before it was read.
    """
    import os

    from geomono.errors import InputError

    inputs = [("--poses", poses_path), ("--times", times_path), ("--estimates", args.estimates)]
    if frames is not None:  # the frames of --images
        inputs += [("--images", f.image_path) for f in frames]
        calibs = [args.calib, _sequence_calib(args.images)] + [f.calib_path for f in frames]
        inputs += [("calib", c) for c in dict.fromkeys(calibs) if c is not None]
    for i, (flag, value) in enumerate(outputs):
        for other, path in inputs:
            if path and same_file(value, path):
                what = "an --images" if other == "--images" else f"the {other}"
                raise InputError(f"{value}: {flag} would write over {what} file")
        for other, path in outputs[:i]:
            if same_file(value, path) or os.path.abspath(value) == os.path.abspath(path):
                raise InputError(f"{value}: {flag} and {other} name the same file")


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    import numpy as np

    from calib.calibration import CalibrateConfig, calibrate
    from calib.estimates import read_estimates_jsonl
    from calib.fit import FitConfig
    from calib.odometry import read_poses, read_times, write_kitti_trajectory, write_tum_trajectory
    from calib.reference import reference_attitude
    from calib.report import plot_calibration
    from geomono.errors import InputError
    from geomono.mount import write_mount

    if args.fit_time_offset is not None:
        check_positive("--fit-time-offset", args.fit_time_offset, allow_zero=False)
    if not np.isfinite(args.time_offset_s):
        raise InputError("--time-offset-s must be a finite number of seconds")
    if args.no_times and args.times:
        raise InputError("--no-times and --times FILE say opposite things: give one of them")
    if args.estimates_out and not args.images:
        raise InputError("--estimates-out needs --images")
    # flags that would do nothing are refused, not ignored
    if args.estimates:
        for flag, given in (
            ("--seed", args.seed != 0),
            ("--calib", args.calib),
            ("--intrinsics", args.intrinsics),
            ("--fov-deg", args.fov_deg is not None),
        ):
            if given:
                raise InputError(f"{flag} is an option of the estimator that --images runs; --estimates runs none")
    if args.raw and args.images:
        raise InputError("--raw picks geomono run's single-frame angles in --estimates records; --images has no others")
    if args.weight_by_std and args.fit == "median":
        raise InputError("--weight-by-std does not apply to --fit median (it has no weights); use huber or tukey")
    if args.plot:  # checked before the fit, not after
        suffixes = plot_suffixes()
        if Path(args.plot).suffix.lower() not in suffixes:
            raise InputError(f"--plot {args.plot}: expected a file name ending in one of {', '.join(suffixes)}")
    if args.trajectory_out:
        check_out_folder(args.trajectory_out, "--trajectory-out")
        for name in TRAJECTORY_FILES:  # checked before the work, not when the fourth fails after the others
            check_out_file(Path(args.trajectory_out) / name, "--trajectory-out")
    outputs = [
        (flag, value)
        for flag, value in (
            ("--json", args.json),
            ("--mount-out", args.mount_out),
            ("--plot", args.plot),
            ("--estimates-out", args.estimates_out),
        )
        if value
    ]
    for flag, value in outputs:
        check_out_file(value, flag)
    if args.trajectory_out:  # its four files are outputs too: reference.kitti.txt is a poses file, --poses again
        outputs += [("--trajectory-out", str(Path(args.trajectory_out) / name)) for name in TRAJECTORY_FILES]
    poses_path = Path(args.poses)
    times_path = _find_times(args, poses_path)
    frames = _image_frames(args.images) if args.images else None
    _refuse_outputs_over_inputs(args, frames, outputs, poses_path, times_path)
    poses = read_poses(poses_path)
    times = read_times(times_path) if times_path is not None else None
    camera = {}
    if args.images:
        est, camera = _estimate_images(args, frames, poses, times, times_path)
    else:
        _refuse_times_of_positions(args)
        est = read_estimates_jsonl(args.estimates, args.raw)
    config = CalibrateConfig(
        association=args.associate,
        time_offset_s=args.time_offset_s,
        fit_time_offset_max_s=args.fit_time_offset,
        fit=FitConfig(method=args.fit, use_std=args.weight_by_std),
    )
    result = calibrate(est, poses, times, config, str(times_path) if times_path else "times.txt")
    toff = result.time_offset
    if toff is not None and len(toff.grid_s) and toff.offset_s in (toff.grid_s[0], toff.grid_s[-1]):
        # the search's best is its edge: the cost may fall further outside it (QA, session 29: -0.2 s of +-0.2)
        print(
            f"geomono calibrate: warning: --fit-time-offset: the offset found, {toff.offset_s:+.3f} s, is the edge of "
            "the search: the best one may lie beyond it (widen --fit-time-offset)",
            file=sys.stderr,
        )
    if args.weight_by_std and not result.mount_fit.weighted:
        print(
            "geomono calibrate: warning: --weight-by-std: not every frame used has a pitch and roll std, so the fit "
            "is unweighted",
            file=sys.stderr,
        )

    sources = {
        "poses": str(poses_path),
        "times": str(times_path) if times_path else None,
        "estimates": args.estimates,
        "images": args.images,
        **camera,
    }
    if args.json:
        write_json(args.json, {**result.to_dict(), **sources})
    if args.mount_out:
        write_mount(args.mount_out, result.mount(poses=str(poses_path), estimates=args.estimates or args.images))
    if args.plot:
        f = result.mount_fit
        x_all = times if (args.associate == "time" and times is not None) else np.arange(len(poses), dtype=float)
        after = reference_attitude(poses.R_0_i, f.pitch_rad, f.roll_rad)
        before = reference_attitude(poses.R_0_i, 0.0, 0.0)
        rows = result.association.rows
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_calibration(
            args.plot,
            x_all,
            (np.degrees(after.pitch_rad), np.degrees(after.roll_rad)),
            (np.degrees(before.pitch_rad), np.degrees(before.roll_rad)),
            result.association.x,
            (np.degrees(est.pitch_rad[rows]), np.degrees(est.roll_rad[rows])),
            (np.degrees(result.residual_after[0]), np.degrees(result.residual_after[1])),
            x_label="time [s]" if args.associate == "time" else "frame (pose index)",
            title=f"{poses_path.name}: pitch rmse {np.degrees(result.stats_after[0].rmse_rad):.3f} deg, "
            f"roll rmse {np.degrees(result.stats_after[1].rmse_rad):.3f} deg after the fit",
        )
    if args.trajectory_out:
        T_ref, T_est = result.trajectories()
        d = Path(args.trajectory_out)
        write_kitti_trajectory(d / TRAJECTORY_FILES[0], T_ref)
        write_kitti_trajectory(d / TRAJECTORY_FILES[1], T_est)
        a = result.association
        if a.mode == "time":
            t = a.x
        elif times is not None:
            t = times[est.pose_index[a.rows]] + a.time_offset_s
        else:
            t = a.x  # no times: the pose index stands in for the time stamp
        write_tum_trajectory(d / TRAJECTORY_FILES[2], t, T_ref)
        write_tum_trajectory(d / TRAJECTORY_FILES[3], t, T_est)
    # printed after the files are written: a reader that leaves early (`| head -1`) costs no file
    print(f"poses: {poses_path} ({len(poses)} frames); times: {times_path or 'none'}")
    print(f"estimates: {len(est)} frames, {result.n_valid} valid, {len(result.association.rows)} used")
    print(result.table())
    return 0
