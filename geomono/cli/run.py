"""``geomono run VIDEO --out DIR [intrinsics] [--detect] [--resume]``: attitude over a dashcam video.

VIDEO: a video file (mp4, avi, mkv, mov ...), a folder of images, a KITTI odometry sequence folder
(``image_2/`` or ``image_0/`` with ``times.txt``) or a KITTI object root (``image_2/`` + ``calib/``, as
``geomono synth`` writes). Several videos (a folder of video files, a glob, or
several paths) give one output folder each, ``DIR/<name>/``, processed by ``--workers`` processes.

Writes ``DIR/frames.jsonl`` (flushed frame by frame), ``DIR/overlay.mp4``, ``DIR/summary.json``,
``DIR/attitude.png``, ``DIR/run.json`` (the run's settings, which ``--resume`` checks) and with ``--detect``
``DIR/labels/NNNNNN.txt``. ``--resume`` continues a run that was killed; Ctrl-C stops with valid outputs.
"""

from __future__ import annotations

import argparse
import glob
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from geomono import interrupts
from geomono.cli.common import learned_estimator, thread_count
from geomono.errors import InputError

#: Narrowest ``--overlay-width``: below it the overlay's text and lines cannot be drawn legibly.
MIN_OVERLAY_WIDTH_PX = 16


@dataclass(frozen=True)
class CameraSpec:
    """The intrinsics flags, resolved once a video's frame size is known (picklable for the worker pool)."""

    calib: str | None = None
    intrinsics: str | None = None
    fov_deg: float | None = None

    #: ``run_video`` passes this provider a function that finds the source's calib (read only when needed)
    lazy_source_calib = True

    def __call__(self, width: int, height: int, source_calib=None):
        """The :class:`~geomono.runner.Camera` for frames of ``width x height`` px.

        ``source_calib``: the source's own calib file, or a function that finds it (called only when no
        flag gives the camera).
        """
        from geomono.cli.common import calib_camera_offset, resolve_intrinsics, warn_flag_over_calib
        from geomono.conventions import DEFAULT_DASHCAM_HFOV_DEG
        from geomono.kitti import distortion_from_calib
        from geomono.runner import Camera

        ns = argparse.Namespace(calib=self.calib, intrinsics=self.intrinsics, fov_deg=self.fov_deg)
        camera = getattr(source_calib, "camera", None)  # the frames' KITTI camera (image_0/: P0's offset)
        if callable(source_calib):
            given = self.calib or self.intrinsics or self.fov_deg is not None
            if given:  # the source's own calib files are not read: said once, as attitude and detect say it
                for calib in getattr(source_calib, "unread", list)():  # (said at the first one --calib is not)
                    warn_flag_over_calib(ns, calib)
            source_calib = None if given else source_calib()
        # A --calib file made at another size is scaled to the video's (or refused) in resolve_intrinsics.
        intr = resolve_intrinsics(ns, width, height, source_calib, what="video")
        dist = None
        if self.calib:
            source = f"from {self.calib}"
            dist = distortion_from_calib(self.calib)
        elif self.intrinsics:
            source = "from --intrinsics"
        elif self.fov_deg is not None:
            source = f"from --fov-deg {self.fov_deg:g}"
        elif source_calib is not None:
            source = f"from {source_calib}"
            dist = distortion_from_calib(source_calib)  # the distortion of the calib that gives K
        else:
            source = f"assumed ({DEFAULT_DASHCAM_HFOV_DEG:g} deg horizontal FOV)"
        # the camera's offset from its labels' frame where a KITTI calib gives the camera, as in `geomono detect`
        return Camera(intr, dist, source, calib_camera_offset(ns, source_calib, camera))


def expand_videos(items: list[str]) -> list[Path]:
    """Command-line VIDEO arguments -> videos (a file, an image folder or a KITTI sequence each)."""
    from geomono.images import IMAGE_SUFFIXES
    from geomono.video import is_kitti_sequence, is_video_file

    videos: list[Path] = []
    for item in items:
        path = Path(item)
        if not path.exists() and any(ch in item for ch in "*?["):
            matches = sorted(Path(p) for p in glob.glob(item))
            if not matches:
                raise InputError(f"{item}: no file matches")
            videos.extend(matches)
            continue
        if not path.exists():
            raise InputError(f"{path}: no such file or folder")
        if path.is_dir() and not is_kitti_sequence(path):
            files = sorted(p for p in path.iterdir() if p.is_file())
            inner = [p for p in files if is_video_file(p)]
            has_images = any(p.suffix.lower() in IMAGE_SUFFIXES for p in files) or (path / "image_2").is_dir()
            if inner and has_images:
                # a dashcam card's clips with their thumbnails: the thumbnails were run as the one "video"
                raise InputError(
                    f"{path}: holds {len(inner)} video(s) and images: name the videos (or a glob such as "
                    f"'{path}/*.mp4'), or give a folder of images alone"
                )
            if inner:
                videos.extend(inner)
                continue
            if not has_images:
                seqs = sorted(p for p in path.iterdir() if is_kitti_sequence(p))
                if seqs:
                    videos.extend(seqs)
                    continue
        videos.append(path)
    return videos


def _refuse_output_in_input_folders(out: Path, videos: list[Path]) -> None:
    """InputError when ``--out`` is a folder of input frames, or a KITTI root of them or one of its data folders.

    (``run sc/image_2 --out sc`` wrote frames.jsonl and overlay.mp4 into the root, whose next run was refused as
    a folder of videos and images; ``run sc --out sc/label_2 --detect`` wrote its labels/ among the root's.)
    """
    from geomono.cli.common import refuse_output_in_inputs, refuse_output_in_root
    from geomono.inputs import is_kitti_root
    from geomono.video import is_kitti_sequence

    for v in videos:
        if not v.is_dir():
            continue
        if is_kitti_root(v) or is_kitti_sequence(v):
            refuse_output_in_root(out, "--out", v, extra=("image_0",))
        elif v.name in ("image_2", "image_0") and (is_kitti_root(v.parent) or is_kitti_sequence(v.parent)):
            refuse_output_in_root(out, "--out", v.parent, extra=("image_0",))
        elif out.resolve() == v.resolve():
            refuse_output_in_inputs(out, "--out", folders=[v])


def _load_detector(weights: str | None, flip_test: bool = False):
    """The 3D detector as ``(image_bgr, intr) -> list[KittiObject]``, or a one-line error.

    On video the network runs once per frame by default (``flip_test=False``), unlike ``geomono detect``:
    mirror averaging would double the detector's time per frame.
    """
    from geomono.errors import DetectorError, GeomonoError

    try:
        from detector.infer import Detector, KittiBoxDetector  # lazy: torch only when --detect is asked for
    except ImportError as exc:
        raise GeomonoError(
            f"--detect needs the 3D detector (package 'detector' with its weights), not available here ({exc.name})"
        ) from None
    try:
        model = Detector.from_weights(weights, flip_test=flip_test)
    except (OSError, DetectorError) as exc:
        raise GeomonoError(f"--detect: cannot load the detector weights ({exc})") from None
    return _RunDetector(KittiBoxDetector(model), weights, flip_test)


class _RunDetector:
    """The loaded detector with its configuration, which ``run.json`` records (a resume must use the same)."""

    def __init__(self, detect, weights: str | None, flip_test: bool) -> None:
        self._detect = detect
        self.weights = weights
        self.flip_test = flip_test

    def __call__(self, image_bgr, intr):
        """KITTI boxes of one image, in its camera frame (the labels' frame is the camera's)."""
        return self._detect(image_bgr, intr)

    def for_camera(self, t_cam_m):
        """The detector for a camera ``t_cam_m`` metres from its labels' frame (KITTI camera 2's offset; None: 0)."""
        if t_cam_m is None:
            return self
        from detector.infer import KittiBoxDetector

        return KittiBoxDetector(self._detect.detector, t_cam_m, self._detect.score_threshold)

    def describe(self) -> dict:
        """The configuration as a JSON record (``run.json``)."""
        weights = str(Path(self.weights).resolve()) if self.weights else "shipped"
        return {"weights": weights, "flip_test": self.flip_test}


def _options(args: argparse.Namespace, progress: bool):
    import math

    from geomono.mount import read_mount
    from geomono.runner import RunOptions
    from geomono.smoothing import SmootherConfig

    changes = {}
    if args.smooth_fast_std_deg is not None:
        if not (math.isfinite(args.smooth_fast_std_deg) and args.smooth_fast_std_deg > 0):
            raise InputError(f"--smooth-fast-std-deg must be > 0 degrees, got {args.smooth_fast_std_deg}")
        changes["fast_std_rad"] = math.radians(args.smooth_fast_std_deg)
    if args.smooth_freq_hz is not None:
        changes["fast_freq_hz"] = args.smooth_freq_hz
    if args.gate_probability is not None:
        changes["gate_probability"] = args.gate_probability
    if args.no_confirm:
        changes["confirm_probability"] = None
    try:
        smoother = SmootherConfig(**changes)
    except ValueError as exc:
        raise InputError(f"smoothing options: {exc}") from None
    return RunOptions(
        smoother=smoother,
        start=args.start,
        stride=args.stride,
        max_frames=args.max_frames,
        resume=args.resume,
        overlay=not args.no_overlay,
        overlay_width_px=args.overlay_width,
        plot=True,
        progress=progress,
        folder_fps=args.fps,
        mount=read_mount(args.mount) if args.mount else None,
    )


def _say_if_nothing_to_resume(video: Path, out: Path) -> None:
    """A warning when ``--resume`` finds no stored frame in ``out`` (a mistyped --out started again silently).

    For one video only: a resume of several videos starts the ones that had not started, as it should.
    """
    from geomono.run_folder import FRAMES_NAME, RUN_NAME

    frames = out / FRAMES_NAME
    if frames.is_file() and frames.stat().st_size > 0:
        return
    other = out / (video.stem if video.is_file() else video.name)
    hint = (
        f"; {other} holds this video's run from a run of several videos: --out {other} resumes it"
        if (other / RUN_NAME).is_file()
        else ""
    )
    print(
        f"geomono: warning: {out}: --resume: no frames stored there, so the run starts from its first frame{hint}",
        file=sys.stderr,
    )


def _run_one(video: Path, out_dir: Path, camera: CameraSpec, args: argparse.Namespace, progress: bool) -> dict:
    from dataclasses import replace

    from geomono.attitude import AttitudeConfig
    from geomono.runner import ClassicalEstimator, run_video

    detector = _load_detector(args.weights, args.flip_test) if args.detect else None
    config = AttitudeConfig.fast(bands=args.bands) if args.fast else AttitudeConfig(bands=args.bands)
    # --segments and --downscale override the fast path's too, as in geomono attitude (they were dropped)
    if args.segments is not None:
        config = replace(config, detector=args.segments)
    if args.downscale is not None:
        config = replace(config, downscale=args.downscale)
    estimator = ClassicalEstimator(config)
    if args.method != "classical":
        estimator = LearnedOrFusedEstimator(args.method, estimator)
    result = run_video(video, out_dir, camera, _options(args, progress), estimator=estimator, detector=detector)
    return {"video": str(video), "out": str(out_dir), "interrupted": result.interrupted, **_brief(result.summary)}


class LearnedOrFusedEstimator:
    """``--method learned``: the learned regressor; ``--method fused``: learned and classical fused per frame.

    The fusion is :func:`geomono.compare.fuse_frame` (inverse-variance after the per-method std calibration of
    :data:`geomono.uncertainty.DEFAULT_CALIBRATIONS`, an outlier's variance inflated onto the gate); the Kalman
    filter then smooths whichever estimate this returns. The regressor is loaded at once (a missing package or weights
    fails before any frame) and again in each worker process (it is not pickled).
    """

    def __init__(self, method: str, classical) -> None:
        self.method = method
        self.classical = classical
        self._learned = learned_estimator(f"--method {method}")

    def __call__(self, image_bgr, intr):
        """The frame's :class:`~geomono.attitude.Attitude`."""
        if self._learned is None:
            self._learned = learned_estimator(f"--method {self.method}")
        learned = self._learned.estimate(image_bgr, intr)
        if self.method == "learned":
            return learned
        from geomono.compare import fuse_frame
        from geomono.uncertainty import calibrations_for

        cals = calibrations_for(("learned", "classical"))
        classical = self.classical(image_bgr, intr)
        fused = fuse_frame([learned, classical], calibrations=cals)
        if fused.valid:
            # the fusion is of pitch and roll; yaw is the classical estimate's (else the learned one's) where the
            # fusion used it, and the horizon and vanishing point are those of these angles, as in the other
            # methods' records
            from dataclasses import replace

            from geomono.rotation import horizon_from_angles, vp_forward_from_angles

            # inputs in the order given to fuse_frame: learned, then classical. The yaw goes with the pitch (both
            # come from the forward vanishing point): an input whose pitch the fusion left out, or took with its
            # variance inflated onto the gate (an outlier of it), gives none. Each angle is fused on its own, so an
            # input can have its pitch used and its roll left out; only "used" lost the yaw when the two inputs
            # were each refused one angle
            names = ("learned", "classical")
            used = dict(zip(names, fused.extra.get("inputs", ())))
            inflated = dict(zip(names, fused.extra.get("inflated_std", ({}, {}))))
            yaw = next(
                (
                    m.yaw_rad
                    for name, m in (("classical", classical), ("learned", learned))
                    if used.get(name) in ("used", "rejected roll")
                    and "pitch" not in inflated.get(name, {})
                    and m.valid
                    and m.yaw_rad is not None
                ),
                None,
            )
            # the inputs' own warnings, by method (a saturated learned reading was dropped without a word), and the
            # classical input's account of what it observed
            reasons = [
                f"{name}: {m.reason}" for name, m in zip(names, (learned, classical)) if m is not None and m.reason
            ]
            carried = {k: classical.extra[k] for k in ("observed", "roll_source") if k in classical.extra}
            fused = replace(
                fused,
                reason="; ".join(reasons) or None,
                extra={**fused.extra, **carried},
                yaw_rad=yaw,
                horizon=horizon_from_angles(fused.pitch_rad, fused.roll_rad, intr.K),
                vp_forward=None
                if yaw is None
                else vp_forward_from_angles(fused.pitch_rad, fused.roll_rad, yaw, intr.K),
            )
        return fused

    def describe(self) -> dict:
        """The configuration as a JSON record (``run.json``)."""
        return {"method": self.method, "classical": self.classical.describe() if self.method == "fused" else None}

    def __getstate__(self):
        return {"method": self.method, "classical": self.classical, "_learned": None}


# A worker's stop: the first SIGINT (Ctrl-C reaches every process of the terminal's group; the main process
# forwards SIGTERM as SIGINT) interrupts the video it runs, which closes its outputs, and marks the worker as
# stopping, so that a video already queued to it is not started. A second signal is ignored: it must not cut
# the closing of the outputs short. A signal between videos only marks the worker.
_stop_requested = False
_in_video = False


def _worker_signal(signum, frame):
    global _stop_requested
    first = not _stop_requested
    _stop_requested = True
    if first and _in_video:
        raise KeyboardInterrupt


def _init_worker() -> None:
    import threading

    from geomono.cli import _Diagnostics

    if not isinstance(sys.stderr, _Diagnostics):  # (a fork has it; a spawned or forkserver worker starts without)
        sys.stderr = _Diagnostics(sys.stderr)
    signal.signal(signal.SIGINT, _worker_signal)
    signal.signal(signal.SIGTERM, _worker_signal)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()


def _watch_parent(parent: int, poll_s: float = 1.0, close_s: float = 60.0) -> None:
    """End the worker when the main process is gone (killed with -9: its workers wrote on, then idled for ever).

    The video it runs is interrupted as by Ctrl-C (its outputs closed, resumable), then the process exits.
    """
    import time

    while os.getppid() == parent:
        time.sleep(poll_s)
    os.kill(os.getpid(), signal.SIGINT)
    deadline = time.monotonic() + close_s
    while _in_video and time.monotonic() < deadline:
        time.sleep(0.1)
    os._exit(1)


def _not_started(job) -> dict:
    """The result of a video that never ran (its line says so)."""
    return {"video": str(job[0]), "out": str(job[1]), "not_started": True}


def _worker(job):
    global _in_video
    import cv2

    cv2.setNumThreads(1)  # one process per core: no nested threading
    video, out_dir, camera, args = job
    not_started = _not_started(job)
    _in_video = True
    try:
        if _stop_requested:
            return not_started
        return _run_one(video, out_dir, camera, args, progress=False)
    except KeyboardInterrupt:  # before its first frame (run_video closes its outputs after that)
        return {**not_started, "interrupted": True}
    except Exception as exc:  # noqa: BLE001 - one bad video must not stop the others; reported per video
        return {"video": str(video), "out": str(out_dir), "error": str(exc)}
    finally:
        _in_video = False


def _brief(summary: dict) -> dict:
    return {
        "frames": summary["frames_processed"],
        "failed_decode": summary["frames_failed_decode"],
        "valid_rate": summary["valid_rate"],
        "fps": summary["fps"],
    }


def _line(r: dict) -> str:
    if "error" in r:
        return f"{r['video']}: error: {r['error']}"
    if r.get("not_started"):
        return f"{r['video']}: not started (interrupted)"
    valid = "-" if r["valid_rate"] is None else f"{100 * r['valid_rate']:.0f}%"
    fps = "-" if r["fps"] is None else f"{r['fps']:.1f}"
    extra = f", {r['failed_decode']} frames failed to decode" if r["failed_decode"] else ""
    stop = " (interrupted: --resume continues)" if r.get("interrupted") else ""
    return f"{r['video']} -> {r['out']}: {r['frames']} frames, valid {valid}, {fps} fps{extra}{stop}"


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from geomono.cli.common import changed_options, check_out_folder, check_positive

    if args.start is not None:
        check_positive("--start", args.start)
    if args.max_frames is not None:
        check_positive("--max-frames", args.max_frames, allow_zero=False)  # 0 would write an empty run
    check_positive("--stride", args.stride, allow_zero=False)
    check_positive("--workers", args.workers, allow_zero=False)
    # flags that would do nothing are refused, not ignored
    given = changed_options(args, "detect")
    if not args.detect and given:
        raise InputError(f"{given[0]} is an option of --detect")
    if args.method == "learned":
        given = changed_options(args, "classical")
        if given:
            raise InputError(f"{given[0]} is an option of the classical estimator; --method learned runs none")
    if args.fps is not None:
        check_positive("--fps", args.fps, allow_zero=False)
    if args.overlay_width is not None and args.no_overlay:
        raise InputError("--overlay-width is an option of the overlay; --no-overlay writes none")
    if args.overlay_width is not None and args.overlay_width < MIN_OVERLAY_WIDTH_PX:
        raise InputError(f"--overlay-width must be at least {MIN_OVERLAY_WIDTH_PX} px, got {args.overlay_width}")
    if args.downscale is not None and not 0.0 < args.downscale <= 1.0:
        raise InputError(f"--downscale must be in (0, 1], got {args.downscale}")
    from geomono.cli.common import explicit_intrinsics, require_file

    if args.calib:
        require_file(args.calib, "calib file")
    # a bad --calib / --intrinsics / --fov-deg fails here, before a run's earlier outputs are replaced
    explicit_intrinsics(args, 640, 480, check_only=True)
    _options(args, False)  # bad smoothing options fail here, once
    camera = CameraSpec(args.calib, args.intrinsics, args.fov_deg)
    if args.detect:
        _load_detector(args.weights, args.flip_test)  # fail early, once, with one line
    videos = expand_videos(args.videos)
    from geomono.video import is_kitti_sequence

    if args.fps is not None and all(v.is_file() or is_kitti_sequence(v) for v in videos):
        # a video has its own rate and a KITTI sequence its times.txt: the flag would do nothing (it was ignored)
        raise InputError("--fps sets the frame rate of a folder of images; no VIDEO here is one")
    out = check_out_folder(args.out)
    _refuse_output_in_input_folders(out, videos)
    signal.signal(signal.SIGTERM, interrupts.stop_once)
    if len(videos) == 1:
        if args.workers > 1:  # one video runs in this process: the flag did nothing, without a word
            raise InputError(f"--workers {args.workers} runs several videos at once; one VIDEO was given")
        if args.resume:
            _say_if_nothing_to_resume(videos[0], out)
        previous = signal.signal(signal.SIGINT, interrupts.stop_once)  # (several videos: the workers' own)
        try:
            r = _run_one(videos[0], out, camera, args, progress=not args.quiet)
        finally:
            signal.signal(signal.SIGINT, previous)
        print(_line(r))
        return interrupts.exit_code() if r["interrupted"] else 0
    used: set[str] = set()
    jobs = []
    for v in videos:
        stem = v.stem if v.is_file() else v.name
        name, k = stem, 0
        while name in used:  # a.mp4 and a.mkv: a, a_1 (and a_1.mp4 beside them then a_1_1, not a second a_1)
            k += 1
            name = f"{stem}_{k}"
        used.add(name)
        jobs.append((v, out / name, camera, args))
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    failed = interrupted = 0
    pool = ProcessPoolExecutor(max_workers=min(args.workers, len(jobs)), initializer=_init_worker)
    futures = [pool.submit(_worker, job) for job in jobs]
    printed = 0
    try:
        for job, fut in zip(jobs, futures):  # in input order
            r = _result(job, fut)
            print(_line(r), flush=True)
            printed += 1
            failed += "error" in r
            interrupted += bool(r.get("interrupted"))
    except KeyboardInterrupt:
        # Ctrl-C reached the workers too, SIGTERM only this process: tell them (a second signal is ignored).
        # Each closes the outputs of the video it runs (valid, resumable) and starts no other; queued videos
        # are dropped.
        for child in multiprocessing.active_children():
            _send_sigint(child.pid)
        pool.shutdown(wait=True, cancel_futures=True)
        for job, fut in list(zip(jobs, futures))[printed:]:
            if fut.cancelled():  # still queued: said too, so that stdout names every video that never ran
                print(_line(_not_started(job)), flush=True)
            elif fut.done():
                print(_line(_result(job, fut)), flush=True)
        print("geomono run: interrupted; --resume continues the videos that had started", file=sys.stderr)
        return interrupts.exit_code()
    pool.shutdown()
    if failed:
        print(f"geomono run: {failed} of {len(jobs)} videos failed", file=sys.stderr)
        return 1
    return interrupts.exit_code() if interrupted else 0  # as for one video: an interrupted one can be --resume'd


def _send_sigint(pid: int | None) -> None:
    import os

    if pid is not None:
        try:
            os.kill(pid, signal.SIGINT)
        except ProcessLookupError:  # it ended meanwhile
            pass


def _result(job, fut) -> dict:
    """A video's result line's fields; a killed worker's videos fail, one line each."""
    from concurrent.futures.process import BrokenProcessPool

    try:
        return fut.result()
    except BrokenProcessPool:  # a worker killed (out of memory, say)
        return {"video": str(job[0]), "out": str(job[1]), "error": "its worker process died; --resume continues it"}


def add_parser(subparsers) -> None:
    """Register ``geomono run``."""
    from geomono.cli.common import add_intrinsics_args, positive_int, remember_options

    p = subparsers.add_parser(
        "run",
        help="pitch and roll (smoothed) over a video, with overlay, plot and summary",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "videos", nargs="+", metavar="VIDEO", help="video file, image folder, KITTI sequence, folder or glob"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_intrinsics_args(p)
    p.add_argument("--detect", action="store_true", help="3D detection on the rectified frames")
    detect_only = [p.add_argument("--weights", metavar="FILE", help="detector weights (default: the shipped ones)")]
    detect_only += [
        p.add_argument(
            "--flip-test",
            action="store_true",
            help="with --detect: average the detector over each frame and its mirror image (as 'geomono detect' "
            "does; better depth, twice the detector's time)",
        )
    ]
    remember_options(p, "detect", detect_only)
    p.add_argument("--resume", action="store_true", help="continue a run that was killed, from its frames.jsonl")
    p.add_argument(
        "--mount",
        metavar="FILE",
        help="mounting file from 'geomono calibrate --mount-out': also report each frame's deviation from it",
    )
    p.add_argument("--start", type=int, default=0, help="first frame index (default 0)")
    p.add_argument("--max-frames", type=int, default=None, help="process at most this many frames")
    p.add_argument("--stride", type=int, default=1, help="process every N-th frame (default 1)")
    p.add_argument("--workers", type=thread_count, default=1, help="processes for several videos (default 1)")
    p.add_argument("--fps", type=float, default=None, help="frame rate of a folder of images (default 10)")
    p.add_argument("--no-overlay", action="store_true", help="do not write overlay.mp4")
    p.add_argument(
        "--overlay-width",
        type=int,
        default=None,
        metavar="PX",
        help=f"downscale the overlay to this width, at least {MIN_OVERLAY_WIDTH_PX} px (default: the frames' width)",
    )
    classical = [
        p.add_argument(
            "--segments",
            choices=("lsd", "fld"),
            default=None,
            help="line segment detector (default lsd; fld with --fast)",
        )
    ]
    p.add_argument(
        "--method",
        choices=("classical", "learned", "fused"),
        default="classical",
        help="per-frame attitude: classical (default), the learned regressor, or both fused per frame",
    )
    classical += [
        p.add_argument(
            "--fast",
            action="store_true",
            help="the estimator's fast path (AttitudeConfig.fast(): FLD at half resolution, refined at full; "
            "--segments and --downscale override it)",
        ),
        p.add_argument(
            "--downscale",
            type=float,
            default=None,
            help="detect segments on the frame resized by this factor (0..1]; default 1, 0.5 with --fast",
        ),
        p.add_argument(
            "--bands",
            type=positive_int,
            default=1,
            metavar="N",
            help="detect segments in N horizontal bands at once, one thread each (default 1); 2 takes LSD 21-35%% "
            "less time on two cores",
        ),
    ]
    remember_options(p, "classical", classical)
    p.add_argument(
        "--smooth-fast-std-deg",
        type=float,
        default=None,
        help="expected spread of the fast (suspension) pitch/roll motion, degrees (default 1)",
    )
    p.add_argument(
        "--smooth-freq-hz",
        type=float,
        default=None,
        help="natural frequency of that motion, Hz (default 1.2)",
    )
    p.add_argument(
        "--gate-probability",
        type=float,
        default=None,
        help="Mahalanobis gate: reject a measured angle outside this probability (default 0.99999)",
    )
    p.add_argument(
        "--no-confirm",
        action="store_true",
        help="turn off the gate's confirmation rule (a rejected angle followed by one that continues the same "
        "fast bump is taken as real), its bump rule (a rejected angle more likely a bump than an outlier is taken "
        "at once) and its return rule (a surprising accepted angle followed by one back on the track it left is "
        "undone); every angle failing the gate is then rejected, every one passing it taken",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
