"""The video runner behind ``geomono run``: frames -> attitude -> Kalman smoothing -> records, overlay, summary.

State lives here (the smoother, the open output files); the per-frame steps are the library's pure
functions. Outputs in the run folder (``CONTRACTS.md``):

- ``frames.jsonl``: one record a frame, written and flushed as soon as the frame is done: the
  ``geomono attitude`` record with ``index`` and ``t_s``; ``pitch_deg``/``roll_deg`` are the smoothed
  angles, ``pitch_raw_deg``/``roll_raw_deg`` the single-frame ones, and ``horizon``/``vp_forward`` those of the
  smoothed angles (``horizon_raw``/``vp_forward_raw`` the single frame's);
- ``overlay.mp4`` (fragmented mp4: playable up to its last second even after a crash);
- ``summary.json``, ``attitude.png`` (pitch and roll over time), ``run.json`` (what the run was asked);
- with a detector, ``labels/NNNNNN.txt`` (KITTI boxes in the frame's camera frame).

``resume=True`` continues a run that died: the last, possibly torn line of ``frames.jsonl`` is dropped,
the filter is re-fed the stored raw measurements (the live run feeds it the very same stored numbers,
so a resumed run's records equal an uninterrupted run's), the overlay is redrawn from the records, and
processing goes on after the last stored frame. A resume refuses a stored run whose ``run.json`` records
another input, selection, smoother, estimator, detector, mounting pose or camera (the camera is checked at the first
frame, before any output is reopened), or that lacks any of these keys (written by an older geomono).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics
from geomono.errors import InputError
from geomono.mount import Mount, deviation_fields
from geomono.smoothing import AttitudeSmoother, Measurement, SmootherConfig
from geomono.video import FrameSource, open_source

FRAMES_NAME = "frames.jsonl"
SUMMARY_NAME = "summary.json"
OVERLAY_NAME = "overlay.mp4"
PLOT_NAME = "attitude.png"
RUN_NAME = "run.json"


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
        """The frame selection as a JSON record."""
        return {"start": self.start, "stride": self.stride, "max_frames": self.max_frames}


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


# ------------------------------------------------------------------------------------------ records
def measurement_from_record(record: dict) -> Measurement | None:
    """The filter's measurement from a record's stored raw angles (the one path, live and resumed)."""

    def rad(key):
        v = record.get(key)
        return None if v is None else math.radians(v)

    m = Measurement(rad("pitch_raw_deg"), rad("roll_raw_deg"), rad("pitch_std_deg"), rad("roll_std_deg"))
    return m if m.observed() else None


def _deg(x: float | None) -> float | None:
    return None if x is None else math.degrees(x)


def smoothed_fields(smoothed) -> dict:
    """The smoothed part of a record."""
    return {
        "pitch_deg": _deg(smoothed.pitch_rad),
        "roll_deg": _deg(smoothed.roll_rad),
        "pitch_smooth_std_deg": _deg(smoothed.pitch_std_rad),
        "roll_smooth_std_deg": _deg(smoothed.roll_std_rad),
        "pitch_offset_deg": _deg(smoothed.pitch_offset_rad),
        "roll_offset_deg": _deg(smoothed.roll_offset_rad),
        "kalman_status": smoothed.status,
        "kalman_rejected": list(smoothed.rejected),
        "mahalanobis_sq": smoothed.mahalanobis_sq,
    }


def raw_record(attitude, index: int, t_s: float, name: str, path: str) -> dict:
    """The record of a frame before smoothing: ``index``, ``t_s``, the attitude record with raw fields renamed.

    ``pitch_deg``, ``roll_deg``, ``horizon`` and ``vp_forward`` become ``pitch_raw_deg``, ``roll_raw_deg``,
    ``horizon_raw`` and ``vp_forward_raw``; :func:`smoothed_fields` and :func:`reported_geometry` then give the
    record its reported (smoothed) angles and the horizon and vanishing point of those.
    """
    rec = attitude.to_record(name, path)
    for field_name, raw in (
        ("pitch_deg", "pitch_raw_deg"),
        ("roll_deg", "roll_raw_deg"),
        ("horizon", "horizon_raw"),
        ("vp_forward", "vp_forward_raw"),
    ):
        rec[raw] = rec.pop(field_name)
    return {"index": index, "t_s": t_s, **rec}


def reported_geometry(record: dict, K: np.ndarray) -> dict:
    """``horizon`` and ``vp_forward`` of a record's reported (smoothed) ``pitch_deg``/``roll_deg`` (and ``yaw_deg``).

    As in every ``geomono attitude`` record, the two follow the reported angles (CONVENTIONS.md: the horizon
    ``K^-T R_cam_level e_y``, the forward vanishing point ``K R_cam_level Ry(yaw) e_z``); None where the filter
    has no estimate yet, or (``vp_forward``) where the frame gave no yaw.
    """
    from geomono.attitude import json_vector
    from geomono.rotation import horizon_from_angles, vp_forward_from_angles

    pitch, roll, yaw = (record.get(k) for k in ("pitch_deg", "roll_deg", "yaw_deg"))
    if pitch is None or roll is None:
        return {"horizon": None, "vp_forward": None}
    p, r = math.radians(pitch), math.radians(roll)
    with np.errstate(divide="ignore", invalid="ignore"):  # a forward direction at infinity: None
        vp = None if yaw is None else json_vector(vp_forward_from_angles(p, r, math.radians(yaw), K))
    return {"horizon": json_vector(horizon_from_angles(p, r, K)), "vp_forward": vp}


def read_records(path: Path, repair: bool = False) -> list[dict]:
    """Records of a ``frames.jsonl``; a torn last line (a run killed mid-write) is dropped.

    With ``repair`` the file is cut back to its last complete line.
    """
    if not path.is_file():
        return []
    data = path.read_bytes()
    records, good_end, pos = [], 0, 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        if nl < 0:
            break  # no newline: torn
        line = data[pos:nl]
        if line.strip():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                break
        pos = good_end = nl + 1
    if repair and good_end != len(data):
        with path.open("r+b") as f:
            f.truncate(good_end)
    return records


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


class _Undistort:
    """Lens undistortion by a precomputed map; the undistorted image keeps the same ``K``."""

    def __init__(self, camera: Camera, width: int, height: int) -> None:
        import cv2

        self._cv2 = cv2
        self.maps = cv2.initUndistortRectifyMap(
            camera.intr.K, camera.dist, None, camera.intr.K, (width, height), cv2.CV_16SC2
        )

    def __call__(self, image: np.ndarray) -> np.ndarray:
        return self._cv2.remap(image, *self.maps, self._cv2.INTER_LINEAR, borderMode=self._cv2.BORDER_CONSTANT)


#: What ``run.json`` records and a resume must match. ``camera`` is known only at the first frame.
RESUME_KEYS = ("input", "selection", "smoother", "estimator", "detect", "detector", "mount", "camera")


def camera_record(camera: Camera) -> dict:
    """The camera as a JSON record (``run.json``: a resume must find the same intrinsics).

    ``source`` is kept for the message only: the same values from another flag are the same camera.
    """
    intr = camera.intr.to_dict()
    intr.pop("assumed")
    return {
        **intr,
        "dist": None if camera.dist is None else [float(v) for v in np.ravel(camera.dist)],
        "source": camera.source,
    }


def _describe_camera(record: dict) -> str:
    """``fx=.. fy=.. cx=.. cy=.. px WxH, no distortion, from --fov-deg 60``: one camera record in a message."""
    values = " ".join(
        f"{k}={record[k]:.2f}" if isinstance(record.get(k), float) else f"{k}={record.get(k)}"
        for k in ("fx", "fy", "cx", "cy")
    )
    distortion = "with distortion" if record.get("dist") else "no distortion"
    return f"{values} px {record.get('width')}x{record.get('height')}, {distortion}, {record.get('source')}"


def _read_stored_run(out_dir: Path) -> dict | None:
    """The ``run.json`` of the run to resume, or None when there is none."""
    path = out_dir / RUN_NAME
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot resume: unreadable run.json ({exc})") from None
    if not isinstance(old, dict):
        raise InputError(f"{path}: cannot resume: run.json is not a JSON object")
    return old


def _check_resume(out_dir: Path, old: dict, run_info: dict, keys=RESUME_KEYS) -> None:
    """Raise InputError when the stored run (``old``, its ``run.json``) differs from this one in ``keys``.

    A ``run.json`` written before a key was recorded cannot show that the runs agree: refused too.
    """
    from geomono.cli.common import dumps_json

    missing = [k for k in RESUME_KEYS if k not in old]
    if missing:
        raise InputError(
            f"{out_dir}: cannot resume: the stored run.json (written by an older geomono) does not record the run's "
            f"{', '.join(missing)}, so it cannot be checked to match; run again without --resume"
        )
    new = json.loads(dumps_json({k: run_info.get(k) for k in keys}))  # as it reads back from run.json
    for key in keys:
        if key in ("estimator", "detector") and not (isinstance(old[key], dict) and isinstance(new[key], dict)):
            continue  # a custom callable has no configuration to compare
        if key == "camera" and isinstance(old[key], dict) and isinstance(new[key], dict):
            same = {k: v for k, v in old[key].items() if k != "source"} == {
                k: v for k, v in new[key].items() if k != "source"
            }
            if not same:
                raise InputError(
                    f"{out_dir}: cannot resume: the stored run has different intrinsics "
                    f"({_describe_camera(old[key])} vs {_describe_camera(new[key])})"
                )
            continue
        if key == "detect" and old[key] != new[key]:
            on_off = {True: "on", False: "off"}
            raise InputError(
                f"{out_dir}: cannot resume: the stored run has a different detect setting "
                f"(detection {on_off.get(old[key], old[key])} vs {on_off.get(new[key], new[key])})"
            )
        if old[key] != new[key]:
            raise InputError(
                f"{out_dir}: cannot resume: the stored run has a different {key} ({old[key]!r} vs {new[key]!r})"
            )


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
        For an input that cannot be opened, one none of whose frames decodes (after the empty outputs are
        written), or a ``resume`` of a different run.
    """
    from geomono.cli.common import dumps_json, write_json

    options = options or RunOptions()
    out_dir = Path(out_dir)
    source = open_source(input_path, options.folder_fps)
    estimator = estimator or default_estimator()
    run_info = {
        "input": str(Path(input_path)),
        "source_kind": source.kind,
        "selection": options.selection(),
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
    out_dir.mkdir(parents=True, exist_ok=True)
    frames_path = out_dir / FRAMES_NAME
    stored_run = None  # the run.json of the frames resumed; kept until the camera is checked too
    if options.resume:
        stored = read_records(frames_path, repair=True)
        stored_run = _read_stored_run(out_dir) if stored else None
        if stored_run is not None:
            _check_resume(out_dir, stored_run, run_info, [k for k in RESUME_KEYS if k != "camera"])
        if stored and "horizon_raw" not in stored[0]:
            # before horizon_raw, `horizon` and `vp_forward` were the single frame's; appending would mix meanings
            raise InputError(
                f"{out_dir}: cannot resume: its frames.jsonl was written by an older geomono (horizon and vp_forward "
                "of the single-frame angles, no horizon_raw); run again without --resume"
            )
    else:
        stored = []
        frames_path.unlink(missing_ok=True)
    if stored_run is None:
        write_json(out_dir / RUN_NAME, run_info)

    smoother = AttitudeSmoother(options.smoother)
    for rec in stored:  # re-feed the filter exactly as the live run fed it
        smoother.step(rec["t_s"], measurement_from_record(rec))
    stored_by_index = {rec["index"]: rec for rec in stored}
    last_stored = max(stored_by_index) if stored_by_index else -1

    state = _RunState(out_dir, options, source, stored)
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
    own_calib = source.own_calib if getattr(camera_for, "lazy_source_calib", False) else source.own_calib()
    try:
        with frames_path.open("a", encoding="utf-8") as out:
            frames = _Prefetch(
                lambda: source.frames(options.start, options.stride, options.max_frames), options.background_io
            )
            for frame in frames:
                image = frame.image
                if camera is None:
                    h, w = image.shape[:2]
                    camera = camera_for(w, h, own_calib)
                    run_info["camera"] = camera_record(camera)
                    if stored_run is not None:  # before the overlay is opened: a refusal loses nothing
                        _check_resume(out_dir, stored_run, run_info, ["camera"])
                    write_json(out_dir / RUN_NAME, run_info)
                    state.camera = camera
                    if camera.dist is not None:
                        undistort = _Undistort(camera, w, h)
                    if options.overlay:
                        overlay = _Overlay(out_dir / OVERLAY_NAME, source.fps / options.stride, options, camera)
                    bar = _progress(options, source, len(stored))  # after the camera's warnings
                    cameras = {(w, h): (camera, undistort)}
                frame_camera, frame_undistort = camera, undistort
                if image.shape[:2] != (h, w):
                    # A folder of images of several sizes: each size gets the camera the intrinsics flags give
                    # for it (run.json records the first); the overlay letterboxes the frame.
                    size = (image.shape[1], image.shape[0])
                    if size not in cameras:
                        from geomono.cli.common import warn_once

                        warn_once(
                            f"frame-size:{source.path}",
                            f"{source.path}: frame {frame.name} is {size[0]}x{size[1]} px, the first was {w}x{h} px: "
                            "it gets the intrinsics for its own size and is letterboxed in the overlay",
                        )
                        cam = camera_for(*size, own_calib)
                        cameras[size] = (cam, _Undistort(cam, *size) if cam.dist is not None else None)
                    frame_camera, frame_undistort = cameras[size]
                if frame_undistort is not None:
                    image = frame_undistort(image)
                if frame.index <= last_stored:
                    rec = stored_by_index.get(frame.index)
                    if overlay is not None and rec is not None:
                        # the stored frame's boxes too (the overlay is redrawn; its first frames had lost them)
                        labels = labels_dir / f"{frame.index:06d}.txt" if detector is not None else None
                        stored_objects = None
                        if labels is not None and labels.is_file():
                            from geomono.kitti import read_labels

                            stored_objects = read_labels(labels)
                        overlay.write(image, rec, stored_objects, frame_camera.intr)
                    continue
                attitude = estimator(image, frame_camera.intr)
                rec = raw_record(attitude, frame.index, frame.t_s, frame.name, str(input_path))
                smoothed = smoother.step(rec["t_s"], measurement_from_record(rec))
                rec.update(smoothed_fields(smoothed))
                rec.update(reported_geometry(rec, frame_camera.intr.K))
                if options.mount is not None:
                    rec.update(deviation_fields(rec, options.mount))
                objects = None
                if detector is not None:
                    objects, rec["detect_frame"] = _detect(detector, image, frame_camera, smoothed)
                    from geomono.kitti import write_labels

                    write_labels(labels_dir / f"{frame.index:06d}.txt", objects)
                    rec["detections"] = len(objects)
                out.write(dumps_json(rec) + "\n")
                out.flush()
                state.add(rec)
                if overlay is not None:
                    overlay.write(image, rec, objects, frame_camera.intr)
                if bar is not None:
                    bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if frames is not None:
            frames.close()
        if bar is not None:
            bar.close()
        if overlay is not None:
            overlay.close()
    wall_s = time.perf_counter() - t_begin
    undecodable = None
    if not state.records and not interrupted:
        undecodable = _no_frames(source, options)
    summary = state.summary(smoother, wall_s, interrupted)
    write_json(out_dir / SUMMARY_NAME, summary)
    if options.plot and state.records:
        plot_attitude(state.records, out_dir / PLOT_NAME, title=Path(input_path).name)
    if undecodable is not None:
        raise InputError(undecodable)
    return RunResult(out_dir, summary, interrupted)


def _no_frames(source: FrameSource, options: RunOptions) -> str | None:
    """For a run that got no frame at all: the error message when none could be decoded, else None.

    An input none of whose frames decodes is unreadable, an error. A selection past the end is not: one
    warning on stderr, and the outputs are written, empty.
    """
    from geomono.cli.common import warn_once

    rep = source.report()
    if rep.frames_failed and not rep.frames_read:
        return f"{source.path}: no frame processed: every frame it tried to decode failed ({rep.frames_failed})"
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


class _Prefetch:
    """Iterate a generator in a background thread (decoding overlaps the estimator); order is kept.

    Exceptions of the generator are raised in the consuming thread; :meth:`close` stops the thread.
    """

    _END = object()

    def __init__(self, make_iter, threaded: bool = True, maxsize: int = 4) -> None:
        import queue
        import threading

        self._direct = None if threaded else make_iter()
        if self._direct is not None:
            return
        self._queue: queue.Queue = queue.Queue(maxsize)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(make_iter,), daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        import queue

        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, make_iter) -> None:
        it = make_iter()
        try:
            for item in it:
                if not self._put(("item", item)):
                    break
            else:
                self._put(("end", None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            self._put(("error", exc))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    def __iter__(self):
        if self._direct is not None:
            yield from self._direct
            return
        while True:
            kind, item = self._queue.get()
            if kind == "end":
                return
            if kind == "error":
                raise item
            yield item

    def close(self) -> None:
        """Stop the producer and wait for it (the source's container is closed in its thread)."""
        if self._direct is not None:
            self._direct.close()
            return
        self._stop.set()
        self._thread.join()


class _Overlay:
    """Draws and encodes the overlay frames in a background thread (frames keep their order)."""

    def __init__(self, path: Path, fps: float, options: RunOptions, camera: Camera) -> None:
        import queue
        import threading

        from geomono.video import VideoWriter

        # fit: a folder of images of several sizes gives one video, each frame letterboxed into the first one's size
        self.writer = VideoWriter(path, fps=fps, fragmented=True, preset="ultrafast", fit=True)
        self.width = options.overlay_width_px
        self.camera = camera
        self.note = f"intrinsics {camera.source}" if camera.intr.assumed else None
        self._error: BaseException | None = None
        self._threaded = options.background_io
        if self._threaded:
            self._queue: queue.Queue = queue.Queue(4)
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _draw_and_encode(self, image: np.ndarray, record: dict, objects, intr: Intrinsics) -> None:
        import cv2

        from geomono.overlay import draw_overlay

        frame = draw_overlay(image, record, intr, objects, self.note)
        if self.width and self.width < frame.shape[1]:
            h = max(2, int(round(frame.shape[0] * self.width / frame.shape[1])))
            frame = cv2.resize(frame, (self.width, h), interpolation=cv2.INTER_AREA)
        self.writer.write(frame)

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            if self._error is None:
                try:
                    self._draw_and_encode(*job)
                except BaseException as exc:  # noqa: BLE001 - re-raised in the runner's thread
                    self._error = exc

    def write(self, image: np.ndarray, record: dict, objects, intr: Intrinsics) -> None:
        """Queue one frame drawn with the intrinsics of its size (raises an earlier encoding error)."""
        if self._error is not None:
            raise self._error
        if not self._threaded:
            self._draw_and_encode(image, record, objects, intr)
            return
        self._queue.put((image, record, objects, intr))

    def close(self) -> None:
        """Encode what is queued and close the file."""
        if self._threaded:
            self._queue.put(None)
            self._thread.join()
        self.writer.close()
        if self._error is not None:
            raise self._error


def _stats(values: list[float]) -> dict | None:
    arr = np.asarray([v for v in values if v is not None], np.float64)
    if arr.size == 0:
        return None
    return {
        "mean": float(arr.mean()),
        "std": float(arr.std()),
        "median": float(np.median(arr)),
        "min": float(arr.min()),
        "max": float(arr.max()),
        "n": int(arr.size),
    }


def _jitter(values: list[float | None]) -> float | None:
    """Mean absolute change between consecutive known values."""
    arr = np.asarray([v for v in values if v is not None], np.float64)
    return float(np.mean(np.abs(np.diff(arr)))) if arr.size > 1 else None


class _RunState:
    """Records of the run (stored and new) and what the summary needs."""

    def __init__(self, out_dir: Path, options: RunOptions, source: FrameSource, stored: list[dict]) -> None:
        self.out_dir, self.options, self.source = out_dir, options, source
        self.records = list(stored)
        self.resumed_from = len(stored)
        self.new = 0
        self.time_ms: list[float] = []
        self.camera: Camera | None = None

    def add(self, rec: dict) -> None:
        self.records.append(rec)
        self.new += 1
        self.time_ms.append(rec.get("time_ms", 0.0))

    def summary(self, smoother: AttitudeSmoother, wall_s: float, interrupted: bool) -> dict:
        recs = self.records
        rep = self.source.report()
        n = len(recs)
        valid = sum(bool(r.get("valid")) for r in recs)
        smoothed = sum(r.get("pitch_deg") is not None for r in recs)
        statuses: dict[str, int] = {}
        for r in recs:
            statuses[r.get("kalman_status", "?")] = statuses.get(r.get("kalman_status", "?"), 0) + 1
        cam = self.camera
        intr = None
        if cam is not None:
            intr = {**cam.intr.to_dict(), "source": cam.source, "undistorted": cam.dist is not None}
            if cam.intr.assumed and cam.intr.width:
                intr["hfov_deg"] = math.degrees(2 * math.atan(cam.intr.width / 2 / cam.intr.fx))
        return {
            "input": str(self.source.path),
            "source_kind": self.source.kind,
            "source_fps": self.source.fps,
            "selection": self.options.selection(),
            "frames_expected": rep.frames_expected,
            "frames_read": rep.frames_read,
            "frames_failed_decode": rep.frames_failed,
            "decode_errors": list(rep.errors),
            "frames_processed": n,
            "frames_processed_this_session": self.new,
            "resumed_from_frames": self.resumed_from,
            "valid_rate": valid / n if n else None,
            "smoothed_rate": smoothed / n if n else None,
            "kalman": {**smoother.counts(), "status_counts": statuses},
            "pitch_deg": _stats([r.get("pitch_deg") for r in recs]),
            "roll_deg": _stats([r.get("roll_deg") for r in recs]),
            "pitch_raw_deg": _stats([r.get("pitch_raw_deg") for r in recs]),
            "roll_raw_deg": _stats([r.get("roll_raw_deg") for r in recs]),
            "pitch_jitter_deg": {
                "raw": _jitter([r.get("pitch_raw_deg") for r in recs]),
                "smoothed": _jitter([r.get("pitch_deg") for r in recs]),
            },
            "roll_jitter_deg": {
                "raw": _jitter([r.get("roll_raw_deg") for r in recs]),
                "smoothed": _jitter([r.get("roll_deg") for r in recs]),
            },
            "mount_offset_deg": {
                "pitch": recs[-1].get("pitch_offset_deg") if recs else None,
                "roll": recs[-1].get("roll_offset_deg") if recs else None,
            },
            "intrinsics": intr,
            "intrinsics_assumed": bool(cam.intr.assumed) if cam is not None else None,
            "fps": self.new / wall_s if wall_s > 0 and self.new else None,
            "wall_s": wall_s,
            "estimator_time_ms_mean": float(np.mean(self.time_ms)) if self.time_ms else None,
            "interrupted": interrupted,
            "complete": not interrupted,
        }


def plot_attitude(records: list[dict], path: Path, title: str = "") -> None:
    """PNG of raw (dots) and smoothed (lines) pitch and roll over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["t_s"] for r in records], np.float64)

    def col(key):
        return np.array([np.nan if r.get(key) is None else r[key] for r in records], np.float64)

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5), constrained_layout=True)
    for ax, name in zip(axes, ("pitch", "roll")):
        raw = col(f"{name}_raw_deg")
        rejected = np.array([name in (r.get("kalman_rejected") or []) for r in records])
        ax.plot(t[~rejected], raw[~rejected], ".", ms=3, color="tab:orange", label="single frame")
        if rejected.any():
            ax.plot(t[rejected], raw[rejected], "x", ms=5, color="tab:red", label="rejected by the gate")
        ax.plot(t, col(f"{name}_deg"), "-", lw=1.5, color="tab:green", label="Kalman smoothed")
        ax.plot(t, col(f"{name}_offset_deg"), "--", lw=1, color="tab:blue", label="mounting offset")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
