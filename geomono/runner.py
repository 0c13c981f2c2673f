"""The video runner behind ``geomono run``: frames -> attitude -> Kalman smoothing -> records, overlay, summary.

State lives here (the smoother, the open output files); the per-frame steps are the library's pure
functions, the run folder's file formats those of :mod:`geomono.run_folder`, the decoding ahead and the
overlay's encoding the threads of :mod:`geomono.background`. Outputs in the run folder (``CONTRACTS.md``):

- ``frames.jsonl``: one record a frame, written and flushed as soon as the frame is done: the
  ``geomono attitude`` record with ``index`` and ``t_s``; ``pitch_deg``/``roll_deg`` are the smoothed
  angles, ``pitch_raw_deg``/``roll_raw_deg`` the single-frame ones, and ``horizon``/``vp_forward`` those of the
  smoothed angles (``horizon_raw``/``vp_forward_raw`` the single frame's);
- ``overlay.mp4`` (fragmented mp4: playable up to its last second even after a crash);
- ``summary.json``, ``attitude.png`` (pitch and roll over time), ``run.json`` (what the run was asked);
- with a detector, ``labels/<frame>.txt`` (KITTI boxes in the frame's camera frame), named by the record's
  ``frame``: an image's stem, a video's frame number ``NNNNNN``.

``resume=True`` continues a run that died: the last, possibly torn line of ``frames.jsonl`` is dropped,
the filter is re-fed the stored raw measurements (the live run feeds it the very same stored numbers,
so a resumed run's records equal an uninterrupted run's), the overlay is redrawn from the records, and
processing goes on after the last stored frame. A resume refuses a stored run whose ``run.json`` records
another input, selection, smoother, estimator, detector, mounting pose or camera (the camera is checked at the first
frame, before any output is reopened), or that lacks any of these keys (written by an older geomono).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from geomono.background import OverlayWriter, Prefetch
from geomono.camera import Intrinsics
from geomono.errors import CalibFormatError, CameraError, InputError, append_whole_line
from geomono.images import Undistortion
from geomono.inputs import refuse_two_images_of_a_frame
from geomono.mount import Mount, deviation_fields
from geomono.run_folder import (
    FRAMES_NAME,
    OVERLAY_NAME,
    PLOT_NAME,
    RESUME_KEYS,
    RUN_NAME,
    SUMMARY_NAME,
    RunRecords,
    camera_record,
    check_resume,
    measurement_from_record,
    plot_attitude,
    raw_record,
    read_records,
    read_stored_run,
    reported_geometry,
    smoothed_fields,
)
from geomono.smoothing import AttitudeSmoother, SmootherConfig
from geomono.video import FrameSource, open_source

#: The outputs a run again without ``--resume`` replaces, beside ``labels/*.txt`` (and refuses to touch where no
#: ``run.json`` says they are a run's).
REPLACED_OUTPUTS = (FRAMES_NAME, OVERLAY_NAME, PLOT_NAME, SUMMARY_NAME)
#: How ``labels/`` files are named (``run.json``'s ``label_names``): by the frame's name, an image's stem.
LABEL_NAMES = "frame name"
#: A resume redraws the overlay here, beside the earlier one, and renames it over that one at its end.
OVERLAY_RESUMED = ".overlay.resumed.mp4"


@dataclass(frozen=True)
class Camera:
    """The camera of a run.

    Attributes
    ----------
    intr : Intrinsics of the (undistorted) frames.
    dist : (5,) float64 OpenCV distortion coefficients, or None (no undistortion).
    source : str, where the intrinsics came from (``calib FILE``, ``--fov-deg``, ``assumed ...``).
    t_cam_m : (3,) float64 or None
        The camera's offset from its labels' frame (KITTI camera 2's ``K^-1 P2[:, 3]``,
        ``geomono.kitti.calib_camera_offset_m``), for a camera from a KITTI calib; None: the labels' frame is
        the camera's. The detector's boxes are decoded and rotated back with it, as ``geomono detect`` does.
    """

    intr: Intrinsics
    dist: np.ndarray | None = None
    source: str = "given"
    t_cam_m: np.ndarray | None = None


def with_pixel_aspect(camera: Camera, source, width: int, height: int) -> Camera:
    """``camera`` with ``fy = fx * aspect`` where its intrinsics are assumed and the source's pixels are not square.

    ``aspect`` is ``source.pixel_aspect`` (a stored pixel's width over its height), inverted for frames turned by
    a quarter; assumed intrinsics are those of a field of view (``--fov-deg`` or none given). A focal length in
    pixels counts pixels: a pixel ``a`` times as wide as tall has ``fy = a fx``. A field of view gave ``fx = fy``,
    and an anamorphic video (720x540 stored, 16:9 shown) read pitch 0.8 deg off its square-pixel copy (session
    35's QA). Intrinsics a calib or ``--intrinsics`` gives are the user's, as they are.
    """
    aspect = float(getattr(source, "pixel_aspect", 1.0) or 1.0)
    if (width, height) != (getattr(source, "width", width), getattr(source, "height", height)):
        aspect = 1.0 / aspect  # a frame turned by its display matrix: its rows are the stored columns
    if aspect == 1.0 or not camera.intr.assumed:
        return camera
    from dataclasses import replace

    intr = replace(camera.intr, fy=camera.intr.fx * aspect)
    return replace(camera, intr=intr, source=f"{camera.source}, pixels {aspect:.4g} times as wide as tall")


#: (width_px, height_px, the source's own calib path or None) -> Camera; a provider with
#: ``lazy_source_calib = True`` gets a function that finds that path instead
CameraProvider = Callable[[int, int, "Path | None"], Camera]
#: (image_bgr, intr) -> Attitude
Estimator = Callable[[np.ndarray, Intrinsics], object]
#: (image_bgr, intr) -> list[KittiObject] in that image's camera frame
Detector = Callable[[np.ndarray, Intrinsics], list]


@dataclass(frozen=True)
class RunOptions:
    """What to process and what to write.

    Attributes
    ----------
    start, stride, max_frames : frame selection (indices ``start, start + stride, ...``, at most ``max_frames``).
    resume : continue the run found in the output folder.
    overlay : write ``overlay.mp4``.
    overlay_width_px : width of the overlay video (None: the frames' width).
    plot : write ``attitude.png``.
    progress : a tqdm progress bar on stderr.
    folder_fps : rate of a folder of images, Hz.
    background_io : decode and encode in background threads, overlapping the estimator (same output).
    smoother : the Kalman filter's configuration.
    mount : the calibrated mounting attitude (``geomono calibrate --mount-out``); with it each record also
        carries ``pitch_dev_deg``, ``roll_dev_deg``, ``yaw_dev_deg``: the smoothed attitude's deviation from it.
    """

    start: int = 0
    stride: int = 1
    max_frames: int | None = None
    resume: bool = False
    overlay: bool = True
    overlay_width_px: int | None = None
    plot: bool = True
    progress: bool = True
    folder_fps: float | None = None
    background_io: bool = True
    smoother: SmootherConfig = field(default_factory=SmootherConfig)
    mount: Mount | None = None

    def selection(self) -> dict:
        """The frame selection as a JSON record (with ``fps`` when an image folder's rate is given: it sets ``t_s``)."""
        out = {"start": self.start, "stride": self.stride, "max_frames": self.max_frames}
        if self.folder_fps is not None:
            out["fps"] = self.folder_fps
        return out


@dataclass(frozen=True)
class RunResult:
    """What a run did.

    Attributes
    ----------
    out_dir : Path
    summary : dict, the content of ``summary.json``.
    interrupted : bool, True when stopped by Ctrl-C (outputs are still valid; ``resume`` continues).
    """

    out_dir: Path
    summary: dict
    interrupted: bool


# ------------------------------------------------------------------------------------------ the run
class ClassicalEstimator:
    """``geomono.attitude.estimate_attitude`` with a fixed configuration (picklable, for worker pools).

    Parameters
    ----------
    config : geomono.attitude.AttitudeConfig or None (its defaults).
    """

    def __init__(self, config=None) -> None:
        try:
            from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: F401
        except ImportError:
            raise InputError(
                "the classical attitude estimator (geomono.attitude.estimate_attitude) is not in this checkout"
            ) from None
        self.config = config if config is not None else AttitudeConfig()

    def __call__(self, image_bgr: np.ndarray, intr: Intrinsics):
        """The frame's :class:`~geomono.attitude.Attitude`."""
        from geomono.attitude import estimate_attitude

        return estimate_attitude(image_bgr, intr, self.config)

    def describe(self) -> dict:
        """The configuration as a JSON record (``run.json``; a resume must use the same)."""
        return {"method": "classical", **asdict(self.config)}


def default_estimator() -> Estimator:
    """The classical estimator with its default configuration."""
    return ClassicalEstimator()


def lock_run_folder(out_dir: Path) -> int:
    """An exclusive lock on a run folder (its directory), held until the returned descriptor is closed.

    Two runs into one folder interleaved their records (and a resume took the duplicates): the second is refused.
    """
    import fcntl
    import os

    fd = os.open(out_dir, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise InputError(f"{out_dir}: another geomono run is writing this folder") from None
    return fd


def run_video(
    input_path: str | Path,
    out_dir: str | Path,
    camera_for: CameraProvider,
    options: RunOptions | None = None,
    estimator: Estimator | None = None,
    detector: Detector | None = None,
) -> RunResult:
    """Process one video (file, image folder, KITTI sequence, KITTI object root) into a run folder.

    Parameters
    ----------
    camera_for : gives the :class:`Camera` once the frame size is known, from ``(width, height, calib)``:
        ``calib`` is the source's own calib file or None; a provider with ``lazy_source_calib = True``
        (:class:`geomono.cli.run.CameraSpec`) gets :meth:`~geomono.video.FrameSource.own_calib` itself,
        to call only when it needs the file.
    estimator : per-frame attitude; default :func:`default_estimator`.
    detector : optional; run on the frame rectified with the smoothed attitude, boxes rotated back.

    Returns
    -------
    RunResult; on Ctrl-C the outputs are closed and valid and ``interrupted`` is True.

    Raises
    ------
    InputError, VideoError
        For an input that cannot be opened, one none of whose frames decodes, a ``resume`` of a different run,
        or a folder another run is writing (:func:`lock_run_folder`).
    """
    import os

    locks: list[int] = []
    try:
        return _run_video(input_path, out_dir, camera_for, options, estimator, detector, locks)
    finally:
        for fd in locks:
            os.close(fd)


def _run_video(
    input_path: str | Path,
    out_dir: str | Path,
    camera_for: CameraProvider,
    options: RunOptions | None,
    estimator: Estimator | None,
    detector: Detector | None,
    _locks: list[int],
) -> RunResult:
    """:func:`run_video`'s work; the run folder's lock goes into ``_locks`` (the caller releases it)."""
    from geomono.cli.common import dumps_json, write_json

    options = options or RunOptions()
    out_dir = Path(out_dir)
    source = open_source(input_path, options.folder_fps)
    estimator = estimator or default_estimator()
    run_info = {
        # absolute: a resume from another folder with the same relative name appended another video's frames
        "input": str(Path(input_path).resolve()),
        "source_kind": source.kind,
        "selection": options.selection(),
        "frame_numbering": source.frame_numbering,
        "smoother": {k: v for k, v in asdict(options.smoother).items()},
        "estimator": estimator.describe()
        if hasattr(estimator, "describe")
        else getattr(estimator, "__name__", "custom"),
        "detect": detector is not None,
        "detector": (detector.describe() if hasattr(detector, "describe") else "custom") if detector else None,
        "mount": None
        if options.mount is None
        else {k: getattr(options.mount, k) for k in ("pitch_rad", "roll_rad", "yaw_rad")},
        "camera": None,  # known at the first frame
    }
    if source.kind == "images":  # the rate that sets t_s, given or the default (a resume with --fps 10 is the same)
        run_info["selection"]["fps"] = source.fps
    if source.kind == "video":  # which file: a resume must find the same one at that path
        run_info["input_file"] = video_fingerprint(source.path)
    if detector is not None:
        # labels/<frame>.txt: an image's stem (a KITTI root's 000005 is 000005.txt, as its label_2 names it), a
        # video's frame number; a run before it named an image folder's files by position
        run_info["label_names"] = LABEL_NAMES
        if source.kind == "images":
            refuse_two_images_of_a_frame(source.path, source.images)
    image_folders = [Path(input_path), source.path] + [p.parent for p in getattr(source, "images", [])[:1]]
    from geomono.cli.common import same_file

    if source.kind == "video" and any(same_file(source.path, out_dir / name) for name in REPLACED_OUTPUTS):
        # an earlier run's overlay.mp4 as the input of a run into its folder: the run removed its own input
        raise InputError(f"{out_dir}: --out holds the input {source.path} as a run's output, which it would replace")
    if source.kind != "video" and any(out_dir.resolve() == f.resolve() for f in image_folders):
        # the run's plot would be read as a frame of the next run, and the folder mixes inputs and outputs
        # (a KITTI root's or sequence's image_2/ too)
        raise InputError(f"{out_dir}: --out is the folder of the input images; give another")
    if not options.resume and not (out_dir / RUN_NAME).is_file():
        # only an earlier run's outputs are replaced: files of these names in another folder are the user's
        theirs = [name for name in REPLACED_OUTPUTS if (out_dir / name).exists()]
        theirs += [f"labels/{p.name}" for p in sorted((out_dir / "labels").glob("*.txt"))[:1]]
        if theirs:
            raise InputError(
                f"{out_dir}: holds {theirs[0]} but no run.json, so no earlier geomono run whose outputs a run may "
                "replace; give another --out (or remove the files)"
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    _locks.append(lock_run_folder(out_dir))
    frames_path = out_dir / FRAMES_NAME
    stored_run = None  # the run.json of the frames resumed; kept until the camera is checked too
    if options.resume:
        stored = read_records(frames_path, repair=True, check=True)
        stored_run = read_stored_run(out_dir) if stored else None
        if stored and stored_run is None:  # nothing to check the stored frames against: they were appended to
            raise InputError(
                f"{out_dir}: cannot resume: its frames.jsonl has no run.json beside it to check that the runs match; "
                "give another --out, or remove its files to start again"
            )
        if stored_run is not None:
            check_resume(out_dir, stored_run, run_info, [k for k in RESUME_KEYS if k != "camera"])
            named = stored_run.get("label_names") == run_info.get("label_names")
            if stored_run.get("detect") and source.kind == "images" and not named:  # a video's were always numbers
                raise InputError(
                    f"{out_dir}: cannot resume: its labels/ files were named by an older geomono (by the frame's "
                    "position in the folder, not its name); run again without --resume"
                )
            if stored_run.get("input_file", run_info.get("input_file")) != run_info.get("input_file"):
                # dashcams reuse their file names: another clip copied over this one was appended as one drive
                raise InputError(
                    f"{out_dir}: cannot resume: {input_path} is not the video the stored run read (its first MiB "
                    "differs); run again without --resume"
                )
        names = source.frame_names() if hasattr(source, "frame_names") else None
        changed = [r for r in stored if names is not None and names.get(r["index"]) != r.get("frame")]
        if changed:  # an image added to the folder shifted every index: one frame ran twice, another never
            r = changed[0]
            raise InputError(
                f"{out_dir}: cannot resume: the input folder changed since the stored run (its frame {r['index']} "
                f"was {r.get('frame')!r}, now {names.get(r['index'])!r}); run again without --resume"
            )
        if stored and "horizon_raw" not in stored[0]:
            # before horizon_raw, `horizon` and `vp_forward` were the single frame's; appending would mix meanings
            raise InputError(
                f"{out_dir}: cannot resume: its frames.jsonl was written by an older geomono (horizon and vp_forward "
                "of the single-frame angles, no horizon_raw); run again without --resume"
            )
    else:
        stored = []
    if options.resume and stored_run is None:
        write_json(out_dir / RUN_NAME, run_info)

    smoother = AttitudeSmoother(options.smoother)
    for rec in stored:  # re-feed the filter exactly as the live run fed it
        smoother.step(rec["t_s"], measurement_from_record(rec))
    stored_by_index = {rec["index"]: rec for rec in stored}
    last_stored = max(stored_by_index) if stored_by_index else -1

    state = RunRecords(out_dir, options, source, stored)
    t_begin = time.perf_counter()
    interrupted = False
    camera = None
    undistort = None
    overlay = None
    labels_dir = out_dir / "labels"
    if detector is not None:
        labels_dir.mkdir(exist_ok=True)
    bar = None
    frames = None
    # the source's own calib: a function for providers that read it only when no flag gives the camera
    # (CameraSpec), else the path, as the CameraProvider signature says
    lazy = getattr(camera_for, "lazy_source_calib", False)
    own_calib_asked = []  # whether the provider read the source's own calib (no flag gave the camera)

    selection = (options.start, options.stride, options.max_frames)

    def own_calib_lazily():
        own_calib_asked.append(True)
        return source.own_calib(*selection)

    own_calib_lazily.unread = source.calib_files_unread  # what a flag replaces, for the provider to say so
    own_calib_lazily.camera = source.camera  # the frames' KITTI camera, whose P<N> gives the offset
    own_calib = own_calib_lazily if lazy else source.own_calib(*selection)
    per_frame = None  # {stem: calib file}: a KITTI root whose frames' calibs differ, each frame its own camera
    out = None  # frames.jsonl, opened once the first frame's camera is known
    stale_overlay = options.resume and not options.overlay and (out_dir / OVERLAY_NAME).exists()
    try:
        frames = Prefetch(
            lambda: source.frames(options.start, options.stride, options.max_frames), options.background_io
        )
        for frame in frames:
            image = frame.image
            if camera is None:
                h, w = image.shape[:2]
                camera = camera_for(w, h, own_calib)
                if own_calib_asked or (not lazy and own_calib is not None):
                    per_frame = source.frame_calib_paths
                    if per_frame is not None and frame.name in per_frame:  # run.json: the first frame's camera
                        calib = per_frame[frame.name]
                        camera = camera_for(w, h, (lambda c=calib: c) if lazy else calib)
                camera = with_pixel_aspect(camera, source, w, h)
                run_info["camera"] = camera_record(camera)
                from geomono.cli.common import warn_principal_point_outside

                warn_principal_point_outside(
                    camera.intr, w, h, f"{source.path}: the intrinsics {camera.source}", "frames"
                )
                if stored_run is not None:  # before the overlay is opened: a refusal loses nothing
                    check_resume(out_dir, stored_run, run_info, ["camera"])
                # an earlier run is replaced only now, with the camera known: a bad calib loses nothing
                out = _open_frames(out_dir, options.resume)
                write_json(out_dir / RUN_NAME, run_info)
                state.camera = camera
                if camera.dist is not None:
                    undistort = Undistortion(camera.intr.K, camera.dist, w, h)
                if options.overlay:
                    overlay = OverlayWriter(
                        out_dir / (OVERLAY_RESUMED if options.resume else OVERLAY_NAME),
                        source.fps / options.stride,
                        options.overlay_width_px,
                        f"intrinsics {camera.source}" if camera.intr.assumed else None,
                        options.background_io,
                        camera.t_cam_m,  # the boxes are in the labels' frame of a KITTI camera
                    )
                bar = _progress(options, source, len(stored))  # after the camera's warnings
                cameras = {(w, h): (camera, undistort)}
            frame_camera, frame_undistort = camera, undistort
            if per_frame is not None and frame.name in per_frame:  # its own calib
                calib = per_frame[frame.name]
                try:
                    frame_camera = camera_for(image.shape[1], image.shape[0], (lambda c=calib: c) if lazy else calib)
                except (CalibFormatError, CameraError) as exc:
                    # The selected frames' calibs were read before the run, so this is a frame reached past
                    # --max-frames (a selected image did not decode) or one whose image size its calib refuses:
                    # skipped like an undecodable image, the other frames written, the run exits 1 naming it
                    # (it stopped here, without a summary.json)
                    state.calib_unreadable.append((frame.name, str(exc)))
                    continue
                frame_undistort = (
                    None
                    if frame_camera.dist is None
                    else Undistortion.cached(frame_camera.intr.K, frame_camera.dist, image.shape[1], image.shape[0])
                )
            elif image.shape[:2] != (h, w):
                # A folder of images of several sizes: each size gets its own camera (run.json records the
                # first); the overlay letterboxes the frame.
                size = (image.shape[1], image.shape[0])
                if size not in cameras:
                    cam = camera_for_size(camera_for, camera, (w, h), size, own_calib, source.path, frame.name)
                    undist = (
                        Undistortion(cam.intr.K, cam.dist, *size) if cam is not None and cam.dist is not None else None
                    )
                    cameras[size] = (cam, undist)
                frame_camera, frame_undistort = cameras[size]
                if frame_camera is None:  # another aspect ratio than pixel intrinsics allow: skipped, said once
                    state.skipped.append(frame.name)
                    continue
            if frame.index > last_stored:  # a stored frame a resume reads again is not processed (cameras_used)
                state.note_camera(frame_camera)
            if frame_undistort is not None:
                image = frame_undistort(image)
            if frame.index <= last_stored:
                rec = stored_by_index.get(frame.index)
                if rec is None:
                    # not processed by the stored run (it did not decode then), read now: the filter has gone past
                    # it, so it is not processed here either, and the run says so (it was left out silently)
                    state.not_resumed.append(frame.name)
                if overlay is not None and rec is not None:
                    # the stored frame's boxes too (the overlay is redrawn; its first frames had lost them)
                    labels = labels_dir / f"{frame.name}.txt" if detector is not None else None
                    stored_objects = None
                    if labels is not None and labels.is_file():
                        from geomono.kitti import read_labels

                        stored_objects = read_labels(labels)
                    overlay.write(image, rec, stored_objects, frame_camera.intr, frame_camera.t_cam_m)
                continue
            if stale_overlay:
                # a resume without the overlay adds frames the earlier one lacks: it would outlive this run unmarked
                stale_overlay = False
                (out_dir / OVERLAY_NAME).unlink(missing_ok=True)
                print(
                    f"geomono: {out_dir / OVERLAY_NAME}: removed, it held only the frames before the resume "
                    "(--no-overlay)",
                    file=sys.stderr,
                )
            attitude = estimator(image, frame_camera.intr)
            rec = raw_record(attitude, frame.index, frame.t_s, frame.name, str(frame.path or input_path))
            smoothed = smoother.step(rec["t_s"], measurement_from_record(rec))
            rec.update(smoothed_fields(smoothed))
            rec.update(reported_geometry(rec, frame_camera.intr.K))
            if options.mount is not None:
                rec.update(deviation_fields(rec, options.mount))
            objects = None
            if detector is not None:
                objects, rec["detect_frame"] = _detect(detector, image, frame_camera, smoothed)
                from geomono.kitti import write_labels

                write_labels(labels_dir / f"{frame.name}.txt", objects)
                rec["detections"] = len(objects)
                # drawn as written (2 decimals), as a resume redraws a stored frame from its label file: the
                # overlay after a resume equals an uninterrupted run's (full precision moved edges and score tags)
                objects = [o.as_written() for o in objects]
            # whole or not at all, naming the file: a full disk left a torn last line, and the buffered file's
            # flush on closing raised an error that named no file
            append_whole_line(out, dumps_json(rec) + "\n", frames_path)
            state.add(rec)
            if overlay is not None:
                overlay.write(image, rec, objects, frame_camera.intr, frame_camera.t_cam_m)
            if bar is not None:
                bar.update(1)
        if bar is not None and bar.total != bar.n:
            # the source ended: its count was an estimate (a variable-rate video's) or frames failed to decode
            bar.total = bar.n
            bar.refresh()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if out is not None:
            out.close()
        if frames is not None:
            frames.close()
        if bar is not None:
            bar.close()
        if overlay is not None:
            overlay.close()
            if options.resume:
                # redrawn beside the earlier overlay: it replaces it unless the resume was stopped (a Ctrl-C, an
                # error) before a new frame (a Ctrl-C in the redraw of a finished run's frames left 37 of its 200)
                stopped = interrupted or sys.exc_info()[0] is not None
                if stopped and state.new == 0:
                    (out_dir / OVERLAY_RESUMED).unlink(missing_ok=True)
                else:
                    os.replace(out_dir / OVERLAY_RESUMED, out_dir / OVERLAY_NAME)
    wall_s = time.perf_counter() - t_begin
    if interrupted and options.resume and state.new == 0 and (out_dir / SUMMARY_NAME).is_file():
        # stopped before a frame of its own: the earlier run's summary and plot stay as they were (its summary read
        # "interrupted" and "incomplete" for a finished run)
        return RunResult(out_dir, state.summary(smoother, wall_s, interrupted), interrupted)
    if out is None and interrupted and not options.resume:
        # a Ctrl-C before the first frame: nothing was done, and an earlier run stays as it was
        return RunResult(out_dir, state.summary(smoother, wall_s, interrupted), interrupted)
    undecodable = None
    if not state.records and not interrupted:
        undecodable = _no_frames(source, options)
    if out is None and undecodable is not None and not options.resume and (out_dir / RUN_NAME).is_file():
        raise InputError(undecodable)  # an unreadable input: an earlier run in --out stays as it was
    if out is None:  # no frame in the selection: an empty run (frames.jsonl empty) replaces an earlier one
        _open_frames(out_dir, options.resume).close()
        if not options.resume:
            write_json(out_dir / RUN_NAME, run_info)
    if options.plot and state.records:
        try:  # before the summary, which says whether the run is complete
            plot_attitude(state.records, out_dir / PLOT_NAME, title=Path(input_path).name)
        except KeyboardInterrupt:  # after the last frame: the run is interrupted all the same (--resume draws it)
            interrupted = True
            (out_dir / PLOT_NAME).unlink(missing_ok=True)
    summary = state.summary(smoother, wall_s, interrupted)
    write_json(out_dir / SUMMARY_NAME, summary)
    if undecodable is not None:
        raise InputError(undecodable)
    rep = source.report()
    bad = []
    if source.kind != "video" and rep.frames_failed:
        # an image that does not decode is the user's bad input, as in geomono attitude (a video's damaged frames
        # are the recording's): every other frame is written, the run says which, and exits 1
        bad.append(f"{rep.frames_failed} image(s) could not be read ({rep.errors[0]})")
    if state.calib_unreadable:
        name, error = state.calib_unreadable[0]
        bad.append(f"{len(state.calib_unreadable)} frame(s) skipped, their calib unreadable (frame {name}: {error})")
    if state.not_resumed:
        bad.append(
            f"{len(state.not_resumed)} frame(s) that the stored run left out (it could not read them) are readable now "
            f"({', '.join(state.not_resumed[:3])}{', ...' if len(state.not_resumed) > 3 else ''}), but a resume does "
            "not go back to frames before the stored run's last: run again without --resume to process them"
        )
    if bad and not interrupted:
        raise InputError(f"{source.path}: {'; '.join(bad)}; the other frames are in {out_dir}")
    return RunResult(out_dir, summary, interrupted)


def _open_frames(out_dir: Path, resume: bool):
    """``frames.jsonl`` for appending; without ``resume`` the earlier run's outputs are removed first.

    A run again without ``--resume`` replaces the earlier one: none of its outputs may outlive it and mix with
    this run's (its overlay and plot where this run writes none, its labels of frames this run does not reach).
    """
    if not resume:
        for name in REPLACED_OUTPUTS:
            (out_dir / name).unlink(missing_ok=True)
        for old_label in (out_dir / "labels").glob("*.txt"):
            old_label.unlink()
    return (out_dir / FRAMES_NAME).open("ab", buffering=0)  # (for append_whole_line)


def camera_for_size(
    camera_for: CameraProvider,
    first: Camera,
    first_size: tuple[int, int],
    size: tuple[int, int],
    own_calib,
    path: Path,
    frame_name: str,
) -> Camera | None:
    """The camera of a frame of another ``size`` (width, height px) than the first frame's ``first_size``.

    The provider's camera for that size, unless it gives the first frame's pixel intrinsics unchanged (pixel
    values not tied to a size: ``--intrinsics``, a calib file without an image size): those belong to the
    first frame, so they are scaled to the new size, and refused for another aspect ratio, as a calib file that
    names its size is (:func:`geomono.cli.common.calib_file_intrinsics`): None, and the frames of that size are
    skipped. Said once on stderr.
    """
    from dataclasses import replace

    from geomono.cli.common import rescaled_intrinsics, warn_once
    from geomono.errors import GeomonoError

    try:
        cam = camera_for(*size, own_calib)
    except GeomonoError as exc:  # a calib that names its size refuses another aspect ratio: skipped, as above
        # (it stopped the run at that frame, without a summary.json, and a resume stopped there again)
        warn_once(
            f"frame-aspect:{path}:{size[0]}x{size[1]}",
            f"{path}: frame {frame_name} is {size[0]}x{size[1]} px, and the camera cannot be had for that size "
            f"({exc}): frames of that size are skipped",
        )
        return None
    a, b = cam.intr, first.intr
    what = "its own intrinsics"
    if (a.fx, a.fy, a.cx, a.cy) == (b.fx, b.fy, b.cx, b.cy):
        scaled = rescaled_intrinsics(first.intr, first_size, size)
        if scaled is None:
            warn_once(
                f"frame-aspect:{path}:{size[0]}x{size[1]}",
                f"{path}: frame {frame_name} is {size[0]}x{size[1]} px, another aspect ratio than the first frame's "
                f"{first_size[0]}x{first_size[1]} px: the pixel intrinsics given for the first cannot be carried over, "
                "so frames of that size are skipped (give --fov-deg, or run each size on its own)",
            )
            return None
        cam = replace(cam, intr=scaled)
        what = "the first frame's intrinsics scaled to its size"
    warn_once(
        f"frame-size:{path}",
        f"{path}: frame {frame_name} is {size[0]}x{size[1]} px, the first was {first_size[0]}x{first_size[1]} px: "
        f"it gets {what} and is letterboxed in the overlay",
    )
    return cam


def video_fingerprint(path: Path, head_bytes: int = 1 << 20) -> dict:
    """The SHA-256 of a video file's first MiB (``run.json``'s ``input_file``).

    Enough to tell two recordings apart without reading a whole file. Not the size: a resume after a truncated
    copy was completed reads the same frames.
    """
    import hashlib

    with open(path, "rb") as f:
        head = f.read(head_bytes)
    return {"sha256_first_mib": hashlib.sha256(head).hexdigest()}


def _no_frames(source: FrameSource, options: RunOptions) -> str | None:
    """For a run that got no frame at all: the error message when none could be decoded, else None.

    An input none of whose frames decodes is unreadable, an error. A selection past the end is not: one
    warning on stderr, and the outputs are written, empty.
    """
    from geomono.cli.common import warn_once

    rep = source.report()
    if rep.frames_failed and not rep.frames_read:
        first = f"; the first: {rep.errors[0]}" if rep.errors else ""  # (which file, and why, was not said)
        return f"{source.path}: no frame processed: every frame it tried to decode failed ({rep.frames_failed}){first}"
    if source.kind == "video" and not rep.frames_read and options.max_frames != 0:
        # a video decodes every frame up to the selection's: none at all is an empty recording, not the selection's
        return f"{source.path}: the video stream holds no frames"
    total = rep.frames_expected if rep.frames_expected is not None else rep.frames_read
    frames = f"{total} frames"
    if rep.frames_failed and rep.frames_read < total:  # a truncated file: what it holds, then what it announces
        frames = f"{rep.frames_read} decodable frames ({total} announced, {rep.frames_failed} failed)"
    sel = options.selection()
    asked = ", ".join(f"{k.replace('_', '-')} {v}" for k, v in sel.items() if v is not None)
    warn_once(
        f"no-frames:{source.path}",
        f"{source.path}: no frame processed: the selection ({asked}) holds none of its {frames}",
    )
    return None


def _detect(detector: Detector, image: np.ndarray, camera: Camera, smoothed) -> tuple[list, str]:
    """Detect on the frame rectified with the smoothed attitude, boxes rotated back (:mod:`geomono.pipeline`).

    A detector with a ``for_camera(t_cam_m)`` method (the shipped one's ``geomono run`` wrapper) decodes its
    boxes in the labels' frame of a KITTI camera (``Camera.t_cam_m``); the boxes turn about that camera's centre.
    """
    from geomono.attitude import Attitude
    from geomono.pipeline import detect_frame

    attitude = (
        Attitude(pitch_rad=smoothed.pitch_rad, roll_rad=smoothed.roll_rad, valid=True) if smoothed.valid else None
    )
    for_camera = getattr(detector, "for_camera", None)
    boxes = for_camera(camera.t_cam_m) if for_camera is not None else detector
    result = detect_frame(image, camera.intr, boxes, attitude, t_cam_m=camera.t_cam_m)
    return result.objects_cam, "level->cam" if result.rectified else "cam (no attitude)"


def _progress(options: RunOptions, source: FrameSource, done: int):
    if not options.progress:
        return None
    from tqdm import tqdm

    total = source.estimated_count(options.start, options.stride, options.max_frames)
    return tqdm(
        total=None if total is None else max(total - done, 0),
        unit="frame",
        desc=source.path.name[:30],
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.1,
    )
