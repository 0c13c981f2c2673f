"""``geomono detect INPUT... --out DIR``: 3D boxes, one KITTI label file (with scores) per image.

Per frame: read the image and its intrinsics -> attitude (``--attitude``) -> rectify to the level
camera -> detector -> boxes in the level frame -> rotated back into the image's camera frame
(``--frame cam``), left level (``--frame level``) or moved down to the road (``--frame ground``,
:func:`geomono.pipeline.level_to_ground` by ``--cam-height-m``), through :func:`geomono.pipeline.detect_frame`.
``--attitude none`` takes the image as level (the camera and level frames coincide); an invalid estimate leaves
the frame unrectified.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

from geomono.cli.common import (
    ATTITUDE_METHODS,
    add_intrinsics_args,
    attitude_source,
    calib_camera_offset,
    check_out_folder,
    explicit_intrinsics,
    positive_int,
    require_file,
    resolve_intrinsics,
    thread_count,
    undistorted,
)
from geomono.conventions import KITTI_CAM_HEIGHT_M
from geomono.errors import GeomonoError, InputError

#: The highest --cam-height-m taken (a truck's or a bus's camera is under 4 m; 100 m is a typo's size).
MAX_CAM_HEIGHT_M = 100.0


def add_parser(subparsers) -> None:
    """Register ``geomono detect``."""
    p = subparsers.add_parser(
        "detect",
        help="monocular 3D detection: one KITTI label file with scores per image",
        description="Detect Cars, Pedestrians and Cyclists in 3D. INPUT: image files, folders of images or "
        "KITTI object roots (per-frame calib used without any flag).",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the label files (NNNNNN.txt)")
    p.add_argument("--weights", metavar="FILE", help="detector weights (default: the weights shipped with geomono)")
    p.add_argument(
        "--attitude",
        default="none",
        choices=ATTITUDE_METHODS,
        help="how the image is rectified before detection: none (taken as level), classical or learned estimate, "
        "gt (attitude.csv of a KITTI root)",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="with --attitude classical: the estimator's fast path (FLD at half resolution, refined at full), "
        "a quarter to a fifth of the default's time per KITTI frame (geomono attitude --fast)",
    )
    p.add_argument(
        "--bands",
        type=positive_int,
        default=None,
        metavar="N",
        help="with --attitude classical: detect the estimator's segments in N horizontal bands at once, one thread "
        "each (geomono attitude --bands)",
    )
    p.add_argument(
        "--frame",
        default="cam",
        choices=("cam", "level", "ground"),
        help="boxes in the input camera's frame (cam, default), the level frame, or the ground frame (the level "
        "frame moved down to the road by --cam-height-m: y ~ 0 for a box on the road)",
    )
    p.add_argument(
        "--cam-height-m",
        type=float,
        default=None,
        metavar="H",
        help=f"with --frame ground: the camera's height above the road, m (default {KITTI_CAM_HEIGHT_M:g}, KITTI's)",
    )
    p.add_argument("--viz", metavar="DIR", help="also write NNNNNN.png: projected 3D boxes and a bird's-eye view")
    p.add_argument(
        "--score-threshold",
        type=float,
        default=0.2,
        help="keep detections whose heatmap peak is at least this (default 0.2; the score written is the peak "
        "times the 3D confidence, so it can be lower)",
    )
    p.add_argument(
        "--no-flip-test",
        action="store_true",
        help="run the network once per image (half the time) instead of averaging it with the mirror image",
    )
    p.add_argument("--threads", type=thread_count, default=0, help="torch CPU threads (0: torch's default)")
    add_intrinsics_args(p)
    p.set_defaults(func=run)


def _refuse_input_folders(out: str | Path, flag: str, frames, calib: str | None = None) -> None:
    """InputError when ``out`` is a folder of the inputs' labels, calibs or images (their folder would mix in labels).

    Those of a KITTI root given as the input, of the root above an ``image_N/`` folder whose images are given
    (``x/image_2`` as the input, ``x/label_2`` as --out replaced the truth) and the ``--calib`` file's folder. And
    a file ``out/<frame>.txt`` that exists and is not a label file of scored detections (an earlier detect's),
    wherever it lies, is not replaced either.
    """
    from geomono.kitti import read_labels

    target = Path(out).resolve()
    subs = ("label_2", "label_level", "calib")
    inputs = {fr.root / sub for fr in frames if fr.root is not None for sub in subs}
    inputs |= {Path(fr.calib_path).parent for fr in frames if fr.calib_path is not None}
    image_dirs = {Path(fr.image_path).parent for fr in frames}
    inputs |= {d.parent / sub for d in image_dirs if d.name.startswith("image_") for sub in subs}
    if calib:
        inputs.add(Path(calib).parent)
    if any(target == p.resolve() for p in inputs):
        raise InputError(f"{flag} {out} is a folder of the input's labels or calibs: its files would be replaced")
    if any(target == d.resolve() for d in image_dirs):
        # labels among the images (a KITTI root's image_2/ became a folder of images and labels), as run refuses
        raise InputError(f"{flag} {out} is the folder of the input images; give another")
    for fr in frames:
        path = target / f"{fr.frame}.txt"
        if path.is_file() and path.stat().st_size > 0:
            try:
                read_labels(path, require_score=True)
            except GeomonoError:
                raise InputError(
                    f"{flag} {out}: {path.name} there is not a label file of detections (no scores: ground truth, a "
                    "calib?), and the run would replace it; give another folder"
                ) from None


def _check_before_writing(args: argparse.Namespace, frames, attitude_for) -> None:
    """Calib and attitude errors a frame would raise mid-run, raised before the first label; a warning for old labels.

    Every frame's own calib is read (a malformed one in frame 3 stopped the run after two label files), with the
    ``D:`` line of each calib that gives a ``K``, and with ``--attitude gt`` every frame must be in
    ``attitude.csv``. Images are not decoded here (that would read each twice): an undecodable one, or one whose
    size its calib's focal length does not fit, still stops the run at its frame, the earlier frames' labels
    written.
    """
    from geomono.cli.common import check_frame_calibs, warn_once

    check_frame_calibs(args, frames)  # (a bad calib in frame 3 stopped the run after two labels)
    known = getattr(attitude_for, "frames", None)
    if known is not None:
        missing = [fr.frame for fr in frames if fr.frame not in known]
        if missing:
            raise InputError(
                f"--attitude gt: {len(missing)} frame(s) are not in their root's attitude.csv (e.g. {missing[0]}); "
                "nothing was written"
            )
    out = Path(args.out)
    if out.is_dir():
        others = sorted({p.stem for p in out.glob("*.txt")} - {fr.frame for fr in frames})
        if others:
            warn_once(
                f"stale-labels:{out}",
                f"{out} already holds {len(others)} label file(s) of frames not in this run (e.g. {others[0]}.txt): "
                "they stay beside the new ones (an eval of the folder scores them too)",
            )


def run(args: argparse.Namespace) -> int:
    """Run ``geomono detect``."""
    from geomono.inputs import expand_inputs

    if not 0.0 <= args.score_threshold <= 1.0:
        raise InputError(f"--score-threshold must be in [0, 1], got {args.score_threshold}")
    if args.cam_height_m is not None and args.frame != "ground":  # it would be ignored without a word
        raise InputError(f"--cam-height-m places the boxes of --frame ground; this is --frame {args.frame}")
    cam_height_m = KITTI_CAM_HEIGHT_M if args.cam_height_m is None else args.cam_height_m
    if not (math.isfinite(cam_height_m) and 0.0 < cam_height_m <= MAX_CAM_HEIGHT_M):
        raise InputError(f"--cam-height-m must be in (0, {MAX_CAM_HEIGHT_M:g}] m, got {args.cam_height_m}")
    if args.weights is not None:
        require_file(args.weights, "weights file")
    frames = expand_inputs(args.inputs)
    # One label file per frame stem: two inputs with one stem would overwrite each other's boxes.
    seen: dict[str, Path] = {}
    for fr in frames:
        if fr.frame in seen and Path(fr.image_path).resolve() == Path(seen[fr.frame]).resolve():
            raise InputError(f"{fr.image_path} is given twice (its label file would be written twice); give it once")
        if fr.frame in seen:
            raise InputError(
                f"{fr.image_path} and {seen[fr.frame]} have the same stem {fr.frame!r}: their label files would "
                f"both be {Path(args.out) / (fr.frame + '.txt')}; detect them into separate --out folders"
            )
        seen[fr.frame] = fr.image_path
    explicit_intrinsics(args, 100, 100, check_only=True)  # fail early on a bad --calib/--intrinsics/--fov-deg
    check_out_folder(args.out)
    _refuse_input_folders(args.out, "--out", frames, args.calib)
    if args.viz:
        viz_dir = check_out_folder(args.viz, "--viz").resolve()
        # the pictures among the images: one over an input image of its name (through a link too), or beside them
        # as inputs of the next run (which then refused two images of one stem; session 35's QA); the folders as
        # given, and a folder given as INPUT, whose images may lie in its image_2/
        image_dirs = {Path(fr.image_path).parent.resolve() for fr in frames}
        image_dirs |= {Path(i).resolve() for i in args.inputs if Path(i).is_dir()}
        over = [fr for fr in frames if (viz_dir / f"{fr.frame}.png").resolve() == Path(fr.image_path).resolve()]
        if viz_dir in image_dirs or over:
            raise InputError(
                f"--viz {args.viz} is the folder of the input images (its pictures NNNNNN.png would join them, or "
                "write over one); give another folder"
            )
    roots = sorted({fr.root for fr in frames if fr.root is not None})
    if args.attitude == "gt" and not roots:
        raise InputError("--attitude gt needs KITTI roots with attitude.csv as INPUT")
    if args.fast and args.attitude != "classical":
        raise InputError(
            f"--fast is the classical estimator's fast path: it needs --attitude classical, not {args.attitude}"
        )
    if args.bands is not None and args.attitude != "classical":
        raise InputError(f"--bands needs --attitude classical, got --attitude {args.attitude}")
    config = None
    if args.fast or args.bands is not None:
        from geomono.attitude import AttitudeConfig

        config = AttitudeConfig.fast() if args.fast else AttitudeConfig()
        if args.bands is not None:
            config = replace(config, bands=args.bands)
    own = {fr.frame: fr.root for fr in frames if fr.root is not None}  # (stems are unique: checked above)
    attitude_for = attitude_source(args.attitude, roots, config, frame_roots=own)
    _check_before_writing(args, frames, attitude_for)

    from tqdm import tqdm

    from detector.infer import Detector, KittiBoxDetector  # (torch's import: geomono.interrupts.deferred)
    from geomono.images import read_image
    from geomono.kitti import camera_of_image, read_labels, write_labels
    from geomono.pipeline import detect_frame, level_to_ground

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    detector = Detector.from_weights(args.weights, flip_test=not args.no_flip_test)
    out = Path(args.out)  # checked above, before the detector was loaded
    out.mkdir(parents=True, exist_ok=True)
    viz = Path(args.viz) if args.viz else None
    if viz is not None:
        viz.mkdir(parents=True, exist_ok=True)
    from geomono.cli.common import UnreadImages
    from geomono.errors import ImageReadError

    unrectified, assumed = [], 0  # frames left as they are (no valid attitude), frames of an assumed camera
    unread = UnreadImages()  # images that could not be read: the others are still detected, then the run exits 1
    earlier = {p.name for p in out.glob("*.txt")}  # label files of an earlier run into this folder
    done: set[str] = set()
    with unread.named_in_errors(), _said_if_interrupted(out, earlier, done, len(frames)):
        for frame in tqdm(frames, desc="detect", file=sys.stderr, disable=len(frames) < 2):
            try:
                image = read_image(frame.image_path)
            except ImageReadError as exc:
                unread.add(exc)
                # an earlier run's label (and picture) of this frame would be scored as this run's
                (out / f"{frame.frame}.txt").unlink(missing_ok=True)
                if viz is not None:
                    (viz / f"{frame.frame}.png").unlink(missing_ok=True)
                continue
            h, w = image.shape[:2]
            intr = resolve_intrinsics(args, w, h, frame.calib_path, missing_calib=frame.missing_calib)
            # the boxes and --viz are those of the undistorted image
            image = undistorted(args, image, intr, frame.calib_path)
            # None: the labels' frame is the camera's; an image_0/ frame's camera is P0's
            t_cam = calib_camera_offset(args, frame.calib_path, camera_of_image(frame.image_path))
            boxes = KittiBoxDetector(detector, t_cam, args.score_threshold)
            result = detect_frame(image, intr, boxes, attitude_for(frame.frame, image, intr), t_cam_m=t_cam)
            if args.frame == "ground":
                objects = [level_to_ground(o, cam_height_m) for o in result.objects_level]
            else:
                objects = result.objects_cam if args.frame == "cam" else result.objects_level
            write_labels(out / f"{frame.frame}.txt", objects)
            done.add(f"{frame.frame}.txt")
            assumed += bool(intr.assumed)
            if args.attitude != "none" and not result.rectified:
                unrectified.append(frame.frame)
            if viz is not None:
                from geomono.draw import detection_figure
                from geomono.images import write_png

                gt = []
                if frame.root is not None and (frame.root / "label_2" / f"{frame.frame}.txt").is_file():
                    gt = read_labels(frame.root / "label_2" / f"{frame.frame}.txt")
                fig = detection_figure(image, intr, result.objects_cam, gt, t_cam)
                write_png(viz / f"{frame.frame}.png", fig)  # whole or not at all, as the labels
    notes = []
    if unrectified:  # their boxes are the camera's, in --frame level too (said per run; labels cannot carry it)
        notes.append(
            f"{len(unrectified)} not rectified, no valid --attitude {args.attitude} estimate (e.g. {unrectified[0]}): "
            "their boxes are those of the unrectified camera"
        )
    if assumed:
        notes.append(f"{assumed} with assumed intrinsics (a field of view, no calibration)")
    said = "".join(f"; {n}" for n in notes)
    unread.raise_if_any("labels", f"in {out}{said}", len(frames))
    print(f"detect: {len(frames)} image(s) -> {out}{said}", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _said_if_interrupted(out: Path, earlier: set[str], done: set[str], total: int) -> Iterator[None]:
    """On a Ctrl-C, say how many label files are this run's and how many an earlier one's (they look alike)."""
    try:
        yield
    except KeyboardInterrupt:
        stale = len(earlier - done)
        older = f"; the other {stale} label file(s) in {out} are an earlier run's" if stale else ""
        print(f"detect: stopped after {len(done)} of {total} image(s){older}", file=sys.stderr)
        raise
