"""``geomono demo``: the main job on a bundled default, with no arguments needed and no network.

Generates a short synthetic drive with known camera attitude (``geomono synth --sequence``), runs
``geomono run`` on its video (classical attitude, Kalman smoothing, detection on the rectified frames
with the shipped weights, boxes rotated back), scores both against the ground truth, and prints where
to look. Outputs in ``./geomono-demo/``.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

from geomono import interrupts
from geomono.cli.common import nonnegative_int


def add_parser(subparsers) -> None:
    """Register ``geomono demo``."""
    p = subparsers.add_parser(
        "demo",
        help="run the whole method on a bundled synthetic drive (no arguments needed, no network)",
        description="Synthetic drive -> attitude per frame -> Kalman smoothing -> rectify -> detect -> boxes "
        "rotated back; scored against the drive's exact ground truth.",
    )
    p.add_argument("--out", default="geomono-demo", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--frames", type=int, default=40, metavar="N", help="frames of the drive (default: %(default)s)")
    p.add_argument("--seed", type=nonnegative_int, default=7, help="seed of the drive (default: %(default)s)")
    p.add_argument("--no-detect", action="store_true", help="attitude only")
    p.set_defaults(func=run)


def _attitude_errors(frames_jsonl: Path, attitude_csv: Path) -> dict:
    """Median absolute raw and smoothed pitch/roll errors (degrees) of a run against ``attitude.csv``."""
    import numpy as np

    from geomono.kitti import read_attitude_csv
    from geomono.run_folder import read_records
    from geomono.synth import frame_stem

    truth = read_attitude_csv(attitude_csv)
    errs: dict[str, list[float]] = {"pitch_raw": [], "roll_raw": [], "pitch_smoothed": [], "roll_smoothed": []}
    valid = 0
    records = read_records(frames_jsonl)
    for rec in records:
        stem = frame_stem(rec["index"])
        if stem not in truth:
            continue
        valid += bool(rec["valid"])
        for angle, k in (("pitch", 0), ("roll", 1)):
            true_deg = math.degrees(truth[stem][k])
            for kind, key in (("raw", f"{angle}_raw_deg"), ("smoothed", f"{angle}_deg")):
                if rec.get(key) is not None:
                    errs[f"{angle}_{kind}"].append(abs(rec[key] - true_deg))
    out = {f"{k}_median_abs_err_deg": (float(np.median(v)) if v else None) for k, v in errs.items()}
    out["frames"] = len(records)
    out["valid_frames"] = valid
    return out


#: The file that marks a folder as a demo's own output (a later demo may replace its drive/ and run/).
DEMO_MARKER = ".geomono-demo"


def _is_demo_folder(out: Path) -> bool:
    """Whether the demo may write into ``out``: empty, marked as the demo's, or an earlier demo's output.

    An earlier demo (before the marker) left exactly ``drive/``, a synth drive (``video.mp4``, ``attitude.csv``,
    ``poses.txt`` and only ``NNNNNN.png`` frames in ``image_2/``), and ``run/`` with its ``run.json``: a folder of
    the user's that merely holds a ``drive/video.mp4`` and an ``attitude.csv`` had its ``drive/image_2`` emptied.
    """
    import re

    names = {p.name for p in out.iterdir()}
    if not names or DEMO_MARKER in names:
        return True
    drive = out / "drive"
    if names != {"drive", "run"} or not (out / "run" / "run.json").is_file():
        return False
    if not all((drive / f).is_file() for f in ("video.mp4", "attitude.csv", "poses.txt")):
        return False
    frames = drive / "image_2"
    return frames.is_dir() and all(re.fullmatch(r"\d{6}\.png", p.name) for p in frames.iterdir())


def run(args: argparse.Namespace) -> int:
    """Run ``geomono demo``."""
    from geomono.cli.common import check_out_folder
    from geomono.errors import InputError

    if args.frames < 2:
        raise InputError(f"--frames must be >= 2, got {args.frames}")
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib
    from geomono.runner import Camera, RunOptions, run_video
    from geomono.synth import write_dataset

    out = check_out_folder(args.out)  # a path that cannot be made is named with its flag, not a bare errno
    drive, run_dir = out / "drive", out / "run"
    marker = out / DEMO_MARKER
    if out.exists() and (not out.is_dir() or not _is_demo_folder(out)):
        # a folder of the user's: never overwrite what the demo did not write itself
        raise InputError(f"{out}: exists and is not a geomono demo folder; give another --out or remove it")
    try:
        out.mkdir(parents=True, exist_ok=True)
        marker.write_text(
            "written by geomono demo: the next demo into this folder replaces drive/, run/ and its pictures\n"
        )
    except OSError as exc:  # an earlier demo's folder made read-only: "[Errno 13] ... '.geomono-demo'"
        raise InputError(f"--out {out}: cannot write there ({exc.strerror})") from None
    print(f"geomono demo: 1/3 synthesising a {args.frames}-frame drive with known attitude -> {drive}", file=sys.stderr)
    write_dataset(drive, args.frames, args.seed, progress=True, sequence=True, overwrite=True)

    calib = drive / "calib" / "000000.txt"
    detector = None
    if not args.no_detect:
        detector = _shipped_detector(calib)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    for name in (TRUTH_PLOT_NAME, DETECTIONS_PICTURE_NAME):  # an earlier demo's (a --no-detect one draws no boxes)
        (out / name).unlink(missing_ok=True)

    def camera_for(width: int, height: int, _source_calib=None) -> Camera:
        return Camera(intrinsics_from_calib(calib, width, height), None, f"calib {calib}", calib_camera_offset_m(calib))

    what = "attitude, smoothing" + (", detection" if detector else "")
    print(f"geomono demo: 2/3 geomono run on {drive / 'video.mp4'} ({what}) -> {run_dir}", file=sys.stderr)
    result = run_video(drive / "video.mp4", run_dir, camera_for, RunOptions(), detector=detector)
    if result.interrupted:
        print(f"geomono demo: interrupted; the outputs so far are in {run_dir}", file=sys.stderr)
        return interrupts.exit_code()

    print("geomono demo: 3/3 scoring against the ground truth", file=sys.stderr)
    errors = _attitude_errors(run_dir / "frames.jsonl", drive / "attitude.csv")
    pictures = _pictures(out, drive, run_dir, detector is not None)
    lines = [
        "",
        f"geomono demo: {errors['frames']} frames, {errors['valid_frames']} with a valid single-frame attitude, "
        f"{result.summary.get('fps', float('nan')):.1f} frames/s",
    ]
    for angle in ("pitch", "roll"):
        raw = errors[f"{angle}_raw_median_abs_err_deg"]
        sm = errors[f"{angle}_smoothed_median_abs_err_deg"]
        if raw is not None and sm is not None:
            lines.append(f"  {angle:5s} error vs truth, median: raw {raw:.3f} deg, smoothed {sm:.3f} deg")
    if detector is not None:
        lines.append(_detection_score(run_dir / "labels", drive / "label_2"))
    looks = [
        *pictures,
        (run_dir / "overlay.mp4", "horizon (raw and smoothed), vanishing point, boxes"),
        (run_dir / "attitude.png", "pitch and roll over time"),
        (run_dir / "frames.jsonl", "one record per frame (raw and smoothed angles)"),
        (run_dir / "summary.json", "frames, valid rate, angle statistics, fps"),
        (drive, "the drive: image_2, label_2, label_level, attitude.csv, video.mp4, poses.txt"),
    ]
    if detector is not None:
        looks.append((run_dir / "labels", "KITTI labels of the detections, camera frame"))
    width = max(len(str(p)) for p, _ in looks)
    lines += ["", "Where to look:"] + [f"  {str(p):<{width}}  {what}" for p, what in looks]
    print("\n".join(lines))
    return 0


#: The demo's own pictures, beside drive/ and run/.
TRUTH_PLOT_NAME = "attitude_vs_truth.png"
DETECTIONS_PICTURE_NAME = "detections.png"
#: The lowest score of a box in the picture (the labels keep every box, for the scoring).
PICTURE_MIN_SCORE = 0.1


def _pictures(out: Path, drive: Path, run_dir: Path, detected: bool) -> list[tuple[Path, str]]:
    """Write the estimates against the truth over time and, with detection, one frame's boxes; ``looks`` rows.

    The frame pictured is the one with the most labelled cars (the first of them): the run's boxes (camera
    frame) scored :data:`PICTURE_MIN_SCORE` or more over the drive's frame, the true boxes thin and white, with
    a bird's-eye view.
    """
    import numpy as np

    from geomono.draw import detection_figure
    from geomono.images import read_image, write_png
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib, read_attitude_csv, read_labels
    from geomono.run_folder import plot_attitude_vs_truth, read_records
    from geomono.synth import frame_stem

    records = read_records(run_dir / "frames.jsonl")
    truth = read_attitude_csv(drive / "attitude.csv")
    nan = (math.nan, math.nan)
    truth_deg = {
        angle: np.degrees([truth.get(frame_stem(r["index"]), nan)[k] for r in records])
        for k, angle in enumerate(("pitch", "roll"))
    }
    plot_attitude_vs_truth(records, truth_deg, out / TRUTH_PLOT_NAME, "the attitude against the drive's truth")
    looks = [(out / TRUTH_PLOT_NAME, "pitch and roll against the truth, and their errors, over time")]
    if not detected:
        return looks
    stems = [s for s in (frame_stem(r["index"]) for r in records) if (run_dir / "labels" / f"{s}.txt").is_file()]
    if not stems:
        return looks
    truths = [read_labels(drive / "label_2" / f"{s}.txt") for s in stems]
    most = int(np.argmax([sum(o.type == "Car" for o in labels) for labels in truths]))
    stem, ground_truth = stems[most], truths[most]
    image = read_image(drive / "image_2" / f"{stem}.png")
    calib = drive / "calib" / f"{stem}.txt"
    intr = intrinsics_from_calib(calib, image.shape[1], image.shape[0])
    detections = [o for o in read_labels(run_dir / "labels" / f"{stem}.txt") if (o.score or 0.0) >= PICTURE_MIN_SCORE]
    figure = detection_figure(image, intr, detections, ground_truth, calib_camera_offset_m(calib))
    write_png(out / DETECTIONS_PICTURE_NAME, figure)
    what = f"frame {stem}: boxes scored {PICTURE_MIN_SCORE:g} or more, true ones thin white; bird's-eye view"
    looks.append((out / DETECTIONS_PICTURE_NAME, what))
    return looks


def _shipped_detector(calib: Path):
    """The shipped detector as a ``(image, intr) -> [KittiObject]`` callable, or None with a note."""
    try:
        from detector.infer import Detector, KittiBoxDetector, default_weights_path
    except ImportError as exc:
        print(f"geomono demo: detection skipped ({exc})", file=sys.stderr)
        return None
    if not default_weights_path().is_file():
        print("geomono demo: detection skipped (no shipped weights)", file=sys.stderr)
        return None
    from geomono.kitti import calib_camera_offset_m

    # One network pass per frame, as `geomono run --detect` does on video (no flip test).
    return KittiBoxDetector(Detector.from_weights(flip_test=False), calib_camera_offset_m(calib))


def _detection_score(det_dir: Path, gt_dir: Path) -> str:
    """One line: Car AP (R40, moderate) of the run's detections against the drive's labels."""
    from geomono.metrics.kitti_ap import evaluate_folders

    try:
        result = evaluate_folders(gt_dir, det_dir, ("Car",)).result
    except Exception as exc:  # noqa: BLE001 - a score line must not fail the demo
        return f"  detection: not scored ({exc})"
    try:
        strict, loose = result["Car"], result["Car@0.5"]
    except KeyError:  # a drive without a Car
        return "  detection: no Car ground truth to score"
    vals = [strict.ap_2d.R40[1], strict.ap_3d.R40[1], loose.ap_3d.R40[1]]
    if not all(math.isfinite(v) for v in vals):
        return "  detection: no Car ground truth to score"
    return (
        f"  Car AP R40 moderate: 2D {vals[0]:.1f}, 3D@0.7 {vals[1]:.1f}, 3D@0.5 {vals[2]:.1f} "
        f"(a {sum(1 for _ in det_dir.glob('*.txt'))}-frame drive; small sets give coarse AP)"
    )
