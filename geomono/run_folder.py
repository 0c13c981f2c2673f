"""The files of a ``geomono run`` folder: the per-frame records, the resume checks, the summary and its plot.

``frames.jsonl`` holds one record a frame (``CONTRACTS.md``): the ``geomono attitude`` record with ``index``
and ``t_s``; ``pitch_deg``/``roll_deg`` are the smoothed angles, ``pitch_raw_deg``/``roll_raw_deg`` the
single-frame ones, and ``horizon``/``vp_forward`` those of the smoothed angles (``horizon_raw``/``vp_forward_raw``
the single frame's). ``run.json`` records what the run was asked, which a resume must match; ``summary.json``
and ``attitude.png`` describe the whole run. :mod:`geomono.runner` writes them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from geomono.errors import InputError
from geomono.smoothing import AttitudeSmoother, Measurement

if TYPE_CHECKING:
    from geomono.runner import Camera, RunOptions
    from geomono.video import FrameSource

FRAMES_NAME = "frames.jsonl"
SUMMARY_NAME = "summary.json"
OVERLAY_NAME = "overlay.mp4"
PLOT_NAME = "attitude.png"
RUN_NAME = "run.json"


# ------------------------------------------------------------------------------------------ records
def measurement_from_record(record: dict) -> Measurement | None:
    """The filter's measurement from a record's stored raw angles (the one path, live and resumed).

    Raises InputError for a record whose std is negative (a damaged ``frames.jsonl``: the filter refuses it).
    """

    def rad(key):
        v = record.get(key)
        return None if v is None else math.radians(v)

    try:
        m = Measurement(rad("pitch_raw_deg"), rad("roll_raw_deg"), rad("pitch_std_deg"), rad("roll_std_deg"))
    except ValueError as exc:
        raise InputError(f"{FRAMES_NAME}: the record of frame {record.get('index')}: {exc}") from None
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
        "pitch_offset_std_deg": _deg(smoothed.pitch_offset_std_rad),
        "roll_offset_std_deg": _deg(smoothed.roll_offset_std_rad),
        "kalman_status": smoothed.status,
        "kalman_rejected": list(smoothed.rejected),
        "mahalanobis_sq": smoothed.mahalanobis_sq,
    }


def raw_record(attitude, index: int, t_s: float, name: str, path: str) -> dict:
    """The record of a frame before smoothing: ``index``, ``t_s``, the attitude record with raw fields renamed.

    ``pitch_deg``, ``roll_deg``, ``horizon`` and ``vp_forward`` become ``pitch_raw_deg``, ``roll_raw_deg``,
    ``horizon_raw`` and ``vp_forward_raw``; :func:`smoothed_fields` and :func:`reported_geometry` then give the
    record its reported (smoothed) angles and the horizon and vanishing point of those. An angle whose std is
    infinite or wider than :data:`geomono.smoothing.NO_INFORMATION_STD_RAD` says nothing, as the filter reads it:
    its raw angle is null (JSON has no infinity, and its null std read back as the filter's default 1 deg).
    """
    from geomono.smoothing import NO_INFORMATION_STD_RAD

    rec = attitude.to_record(name, path)
    for field_name, raw in (
        ("pitch_deg", "pitch_raw_deg"),
        ("roll_deg", "roll_raw_deg"),
        ("horizon", "horizon_raw"),
        ("vp_forward", "vp_forward_raw"),
    ):
        rec[raw] = rec.pop(field_name)
    for angle in ("pitch", "roll"):
        std = getattr(attitude, f"{angle}_std_rad", None)
        if std is not None and not std <= NO_INFORMATION_STD_RAD:
            rec[f"{angle}_raw_deg"] = rec[f"{angle}_std_deg"] = None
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


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _not_a_run_record(rec: dict, previous: dict | None) -> str | None:
    """Why ``rec`` cannot be a frame's record after ``previous`` (the fields a resume reads), or None."""
    index = rec.get("index")
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        return f"index {index!r}"
    if previous is not None and index <= previous["index"]:  # two runs into one folder interleave their records
        return f"index {index} after {previous['index']}"
    if not _number(rec.get("t_s")):
        return f"t_s {rec.get('t_s')!r}"
    for key in ("pitch_raw_deg", "roll_raw_deg", "pitch_std_deg", "roll_std_deg"):
        if rec.get(key) is not None and not _number(rec[key]):
            return f"{key} {rec[key]!r}"
    return None


def read_records(path: Path, repair: bool = False, check: bool = False) -> list[dict]:
    """Records of a ``frames.jsonl``; a torn last line (a run killed mid-write: no newline at its end) is dropped.

    With ``repair`` the file is cut back to its last complete line; with ``check`` (a resume's) each record must
    hold what a resume reads.

    Raises
    ------
    InputError
        A complete line that is not a JSON record: the file is damaged, not torn, and cutting it there would drop
        every record after it (a resume over a garbage file silently started again). With ``check``, likewise a
        record without an integer ``index`` above the one before, a finite ``t_s``, or numbers (or nulls) for its
        raw angles and their stds.
    """
    if not path.is_file():
        return []
    data = path.read_bytes()
    records, good_end, pos, lineno = [], 0, 0, 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        if nl < 0:
            break  # no newline: torn
        lineno += 1
        line = data[pos:nl]
        if line.strip():
            try:
                rec = json.loads(line)
            except (ValueError, UnicodeDecodeError, RecursionError):  # (5000 digits, arrays nested deep too)
                rec = None
            if not isinstance(rec, dict):
                raise InputError(
                    f"{path}:{lineno}: not a JSON record: the file is damaged (run again without --resume)"
                )
            why = _not_a_run_record(rec, records[-1] if records else None) if check else None
            if why:
                raise InputError(f"{path}:{lineno}: not a geomono run record ({why}): run again without --resume")
            records.append(rec)
        pos = good_end = nl + 1
    if repair and good_end != len(data):
        with path.open("r+b") as f:
            f.truncate(good_end)
    return records


# ------------------------------------------------------------------------------------------ resume
#: What ``run.json`` records and a resume must match. ``camera`` is known only at the first frame.
RESUME_KEYS = (
    "input",
    "selection",
    "frame_numbering",
    "smoother",
    "estimator",
    "detect",
    "detector",
    "mount",
    "camera",
)


def camera_record(camera: Camera) -> dict:
    """The camera as a JSON record (``run.json``: a resume must find the same intrinsics).

    ``source`` is kept for the message only: the same values from another flag are the same camera.
    """
    intr = camera.intr.to_dict()
    intr.pop("assumed")
    return {
        **intr,
        "dist": None if camera.dist is None else [float(v) for v in np.ravel(camera.dist)],
        # the boxes turn about this camera's centre: the same K without a KITTI calib's offset moved them 6 cm
        "t_cam_m": None if camera.t_cam_m is None else [float(v) for v in np.ravel(camera.t_cam_m)],
        "source": camera.source,
    }


def describe_camera(record: dict) -> str:
    """``fx=.. fy=.. cx=.. cy=.. px WxH, no distortion, from --fov-deg 60``: one camera record in a message."""
    values = " ".join(
        f"{k}={record[f'{k}_px']:.2f}" if isinstance(record.get(f"{k}_px"), float) else f"{k}={record.get(f'{k}_px')}"
        for k in ("fx", "fy", "cx", "cy")
    )
    distortion = "with distortion" if record.get("dist") else "no distortion"
    if record.get("t_cam_m"):
        distortion += ", camera offset " + ",".join(f"{v:.3f}" for v in record["t_cam_m"]) + " m"
    size = f"{record.get('width_px')}x{record.get('height_px')}"
    return f"{values} px {size}, {distortion}, {record.get('source')}"


def read_stored_run(out_dir: Path) -> dict | None:
    """The ``run.json`` of the run to resume, or None when there is none."""
    path = out_dir / RUN_NAME
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:  # (5000 digits, arrays nested deep)
        raise InputError(f"{path}: cannot resume: unreadable run.json ({type(exc).__name__}: {exc})") from None
    if not isinstance(old, dict):
        raise InputError(f"{path}: cannot resume: run.json is not a JSON object")
    return old


def check_resume(out_dir: Path, old: dict, run_info: dict, keys=RESUME_KEYS) -> None:
    """Raise InputError when the stored run (``old``, its ``run.json``) differs from this one in ``keys``.

    A ``run.json`` written before a key was recorded cannot show that the runs agree: refused too.
    """
    from geomono.cli.common import dumps_json, same_file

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
            if not {"fx_px", "t_cam_m"} <= set(old[key]):  # before session 25: fx ... height, no camera offset
                raise InputError(
                    f"{out_dir}: cannot resume: the stored run.json was written by an older geomono (its camera "
                    "record has no fx_px or t_cam_m, so it cannot be checked to match); run again without --resume"
                )
            same = {k: v for k, v in old[key].items() if k != "source"} == {
                k: v for k, v in new[key].items() if k != "source"
            }
            if not same:
                raise InputError(
                    f"{out_dir}: cannot resume: the stored run has different intrinsics "
                    f"({describe_camera(old[key])} vs {describe_camera(new[key])})"
                )
            continue
        stored = old[key]
        if key == "input" and isinstance(stored, str) and isinstance(new[key], str) and same_file(stored, new[key]):
            continue
        if key == "selection" and isinstance(stored, dict) and "fps" not in stored:
            if run_info.get("source_kind") == "images":  # before session 25 the default rate went unrecorded
                from geomono.video import DEFAULT_IMAGE_FOLDER_FPS

                stored = {**stored, "fps": DEFAULT_IMAGE_FOLDER_FPS}
        if key == "detect" and stored != new[key]:
            on_off = {True: "on", False: "off"}
            raise InputError(
                f"{out_dir}: cannot resume: the stored run has a different detect setting "
                f"(detection {on_off.get(stored, stored)} vs {on_off.get(new[key], new[key])})"
            )
        if stored != new[key]:
            raise InputError(
                f"{out_dir}: cannot resume: the stored run has a different {key} ({_difference(stored, new[key])})"
            )


def _difference(old, new) -> str:
    """``old vs new`` for a message; for two records, only the fields that differ (a missing one reads <none>)."""
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return f"{old!r} vs {new!r}"
    missing = object()
    fields = [k for k in {**old, **new} if old.get(k, missing) != new.get(k, missing)]
    shown = lambda d, k: "<none>" if k not in d else repr(d[k])  # noqa: E731
    return "; ".join(f"{k}: {shown(old, k)} vs {shown(new, k)}" for k in fields)


# ------------------------------------------------------------------------------------------ summary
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


def _last_offsets(recs: list[dict]) -> dict:
    """The filter's latest mounting offset of each angle: ``summary.json``'s three ``mount_offset_*`` entries.

    ``mount_offset_deg`` and ``mount_offset_std_deg`` ({"pitch", "roll"}, degrees) and ``mount_offset_index`` (the
    frame each is from): the latest record that has one (a video may end in a gap or with an angle unmeasured,
    whose last records have none); None for an angle the filter never estimated.
    """
    out: dict = {"mount_offset_deg": {}, "mount_offset_std_deg": {}, "mount_offset_index": {}}
    for a in ("pitch", "roll"):
        rec = next((r for r in reversed(recs) if r.get(f"{a}_offset_deg") is not None), None)
        out["mount_offset_deg"][a] = None if rec is None else rec[f"{a}_offset_deg"]
        out["mount_offset_std_deg"][a] = None if rec is None else rec.get(f"{a}_offset_std_deg")
        out["mount_offset_index"][a] = None if rec is None else rec.get("index")
    return out


class RunRecords:
    """Records of a run (stored and new) and what ``summary.json`` needs."""

    def __init__(self, out_dir: Path, options: RunOptions, source: FrameSource, stored: list[dict]) -> None:
        self.out_dir, self.options, self.source = out_dir, options, source
        self.records = list(stored)
        self.resumed_from = len(stored)
        self.new = 0
        self.time_ms: list[float] = []
        self.camera: Camera | None = None
        #: frames read but not processed: of another aspect ratio than the camera's pixels allow
        self.skipped: list[str] = []
        #: frames read but not processed: their own calib cannot be read (``(frame, error)``)
        self.calib_unreadable: list[tuple[str, str]] = []
        #: frames a resume reads before the stored run's last frame that have no record there (they did not
        #: decode then, and decode now): a resume does not go back to them, the run says so and exits 1
        self.not_resumed: list[str] = []
        #: the distinct cameras (K and image size) of this session's frames: a KITTI root mixes recording days
        self.cameras_seen: set[tuple] = set()

    def note_camera(self, camera: Camera) -> None:
        """The camera of a frame processed (``summary.json``'s ``cameras_used``)."""
        intr = camera.intr
        self.cameras_seen.add((intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height))

    def add(self, rec: dict) -> None:
        """A new frame's record."""
        self.records.append(rec)
        self.new += 1
        self.time_ms.append(rec.get("time_ms", 0.0))

    def summary(self, smoother: AttitudeSmoother, wall_s: float, interrupted: bool) -> dict:
        """The content of ``summary.json``."""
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
            # selected and decoded but left out (said on stderr); the first 20 named
            "frames_skipped_aspect_ratio": {"count": len(self.skipped), "frames": self.skipped[:20]},
            "frames_skipped_calib": {
                "count": len(self.calib_unreadable),
                "frames": [name for name, _ in self.calib_unreadable[:20]],
                "errors": [error for _, error in self.calib_unreadable[:20]],
            },
            "frames_not_resumed": {"count": len(self.not_resumed), "frames": self.not_resumed[:20]},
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
            **_last_offsets(recs),
            "intrinsics": intr,  # the first frame's camera; where frames have others, cameras_used says how many
            "intrinsics_assumed": bool(cam.intr.assumed) if cam is not None else None,
            "cameras_used": len(self.cameras_seen) if self.cameras_seen else None,
            "fps": self.new / wall_s if wall_s > 0 and self.new else None,
            "wall_s": wall_s,
            "estimator_time_ms_mean": float(np.mean(self.time_ms)) if self.time_ms else None,
            "interrupted": interrupted,
            "complete": not interrupted,
        }


def _record_column(records: list[dict], key: str) -> np.ndarray:
    """One field of the records as floats, NaN where it is None or missing."""
    return np.array([np.nan if r.get(key) is None else r[key] for r in records], np.float64)


def _plot_angle(ax, t: np.ndarray, records: list[dict], name: str) -> None:
    """Raw (dots; gate rejections as crosses), smoothed and mounting offset of one angle over time."""
    raw = _record_column(records, f"{name}_raw_deg")
    rejected = np.array([name in (r.get("kalman_rejected") or []) for r in records])
    ax.plot(t[~rejected], raw[~rejected], ".", ms=3, color="tab:orange", label="single frame")
    if rejected.any():
        ax.plot(t[rejected], raw[rejected], "x", ms=5, color="tab:red", label="rejected by the gate")
    ax.plot(t, _record_column(records, f"{name}_deg"), "-", lw=1.5, color="tab:green", label="Kalman smoothed")
    ax.plot(t, _record_column(records, f"{name}_offset_deg"), "--", lw=1, color="tab:blue", label="mounting offset")
    ax.set_ylabel(f"{name} (deg)")
    ax.grid(alpha=0.3)


def plot_attitude(records: list[dict], path: Path, title: str = "") -> None:
    """PNG of raw (dots) and smoothed (lines) pitch and roll over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomono.draw import figure_text, save_figure

    t = _record_column(records, "t_s")
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5), constrained_layout=True)
    for ax, name in zip(axes, ("pitch", "roll")):
        _plot_angle(ax, t, records, name)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(figure_text(title))
    save_figure(fig, path, 100)
    plt.close(fig)


def plot_attitude_vs_truth(records: list[dict], truth_deg: dict[str, np.ndarray], path: Path, title: str = "") -> None:
    """PNG of :func:`plot_attitude`'s curves with the truth (left) and the raw and smoothed errors (right).

    ``truth_deg``: the true ``"pitch"`` and ``"roll"`` in degrees, one per record (NaN where unknown).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomono.draw import figure_text, save_figure

    t = _record_column(records, "t_s")
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(13, 5), constrained_layout=True)
    for row, name in enumerate(("pitch", "roll")):
        truth = np.asarray(truth_deg[name], np.float64)
        _plot_angle(axes[row, 0], t, records, name)
        axes[row, 0].plot(t, truth, "-", lw=1, color="black", label="truth")
        ax = axes[row, 1]
        ax.axhline(0.0, color="black", lw=1)
        ax.plot(
            t, _record_column(records, f"{name}_raw_deg") - truth, ".", ms=4, color="tab:orange", label="single frame"
        )
        ax.plot(
            t, _record_column(records, f"{name}_deg") - truth, "-", lw=1.5, color="tab:green", label="Kalman smoothed"
        )
        ax.set_ylabel(f"{name} error (deg)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[0, 1].legend(loc="upper right", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(figure_text(title))
    save_figure(fig, path, 100)
    plt.close(fig)
