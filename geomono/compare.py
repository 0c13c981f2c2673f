"""Attitude estimators against ground truth: classical, learned and their fusion, side by side.

A *ground-truth folder* is what ``geomono synth`` and ``geomono perturb`` write: ``image_2/``,
``calib/`` and ``attitude.csv`` (``frame,pitch_deg,roll_deg``: the ``R_cam_level`` that made each
image, ``CONVENTIONS.md``). :func:`write_yud_root` converts York Urban DB's training split into the
same layout.

Methods are plain callables ``(image_bgr, intr) -> Attitude``, so this module stays free of torch;
the command line hands it the learned estimator of ``detector/``. The fusion is the attitude Kalman
filter of :mod:`geomono.smoothing` fed both measurements of a frame with their uncertainties, each
first calibrated (:mod:`geomono.uncertainty`: the reported standard deviations mapped through a scale
and floor fitted per method on separate data): on a fresh filter (independent single images) each angle's
more confident measurement starts it and the other is an update, which for Gaussian errors is the
inverse-variance weighted mean of the two, an outlier beyond the gate first having its variance inflated onto
the gate (``fused``). On a
sequence folder (``times.txt``) the same filter also runs over time (``fused_kalman``).

Per method: median, p90 and max absolute error of pitch and roll over the frames it estimated, the
horizon AUC (:mod:`geomono.metrics.attitude`; a failed frame counts as an infinite error), the
failure rate and the estimator's own milliseconds per frame.
"""

from __future__ import annotations

import math
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from geomono.attitude import Attitude
from geomono.camera import Intrinsics
from geomono.errors import InputError, first_names
from geomono.images import Undistortion, read_image
from geomono.inputs import list_images, refuse_two_images_of_a_frame
from geomono.kitti import (
    calib_from_intrinsics,
    distortion_from_calib,
    read_attitude_csv,
    read_calib,
    write_attitude_csv,
    write_calib,
)
from geomono.rotation import horizon_from_angles
from geomono.uncertainty import StdCalibration, calibrations_for, median_abs_z

#: A method: one image (H, W, 3) uint8 BGR and its intrinsics -> the frame's attitude.
Estimator = Callable[[np.ndarray, Intrinsics], Attitude]

ANGLES = ("pitch", "roll")
FUSED = "fused"
FUSED_KALMAN = "fused_kalman"


# ---------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class GroundTruthFrame:
    """One image of a ground-truth folder.

    Attributes
    ----------
    frame : str, the image's stem.
    image_path, calib_path : Path
    pitch_rad, roll_rad : float, the true attitude (``R_cam_level = Rz(roll) @ Rx(pitch)``).
    t_s : float or None, the frame's time (from ``times.txt``), seconds.
    """

    frame: str
    image_path: Path
    calib_path: Path
    pitch_rad: float
    roll_rad: float
    t_s: float | None = None


def read_ground_truth(data: str | Path, with_times: bool = True) -> list[GroundTruthFrame]:
    """The frames of a ground-truth folder that have an image, a calib and a row in ``attitude.csv``.

    ``with_times=False`` leaves ``times.txt`` unread (every ``t_s`` None): only the filter over time needs it,
    and a damaged one should not stop a comparison that does not.

    Raises
    ------
    InputError
        When the folder lacks ``image_2/``, ``calib/`` or ``attitude.csv``, or no frame is complete.
    CalibFormatError
        For a damaged ``attitude.csv`` (``geomono.kitti.read_attitude_csv``).
    """
    root = Path(data)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder")
    for sub in ("image_2", "calib"):
        if not (root / sub).is_dir():
            raise InputError(f"{root}: no {sub}/ folder (expected what 'geomono synth' or 'perturb' writes)")
    if not (root / "attitude.csv").is_file():
        raise InputError(f"{root}: no attitude.csv (expected what 'geomono synth' or 'perturb' writes)")
    truth = read_attitude_csv(root / "attitude.csv")
    times = None
    if with_times and (root / "times.txt").is_file():
        from geomono.video import frame_time, read_times

        times = read_times(root / "times.txt")
    frames = []
    skipped: dict[str, list[str]] = {"no calib file": [], "no row in attitude.csv": []}
    images = list_images(root / "image_2")
    refuse_two_images_of_a_frame(root / "image_2", [img for img in images if img.stem in truth])
    for img in images:
        calib = root / "calib" / f"{img.stem}.txt"
        if img.stem not in truth:
            skipped["no row in attitude.csv"].append(img.stem)
            continue
        if not calib.is_file():
            skipped["no calib file"].append(img.stem)
            continue
        # KITTI's rule, as geomono run's: image N takes times.txt's line N + 1 (index N; by its place in the
        # folder, one missing image shifted every later time)
        t_s = None if times is None else frame_time(img, times)[1]
        frames.append(GroundTruthFrame(img.stem, img, calib, *truth[img.stem], t_s=t_s))
    skipped["a row in attitude.csv but no image"] = sorted(set(truth) - {img.stem for img in images})
    if not frames:
        raise InputError(f"{root}: no frame has an image, a calib file and a row in attitude.csv")
    for reason, stems in skipped.items():
        if stems:
            shown = first_names(stems)
            print(f"geomono compare: skipping {len(stems)} frame(s) of {root} with {reason}: {shown}", file=sys.stderr)
    return frames


def write_yud_root(yud_root: str | Path, out_dir: str | Path, split: str = "train") -> Path:
    """York Urban DB's split as a ground-truth folder: ``image_2/NAME.jpg`` (copied), ``calib/``, ``attitude.csv``.

    The attitude is the one of the database's vertical vanishing direction
    (:func:`geomono.yud.load_frame`), i.e. the camera's pitch and roll to gravity.
    """
    from geomono import yud

    out = Path(out_dir)
    (out / "image_2").mkdir(parents=True, exist_ok=True)
    (out / "calib").mkdir(parents=True, exist_ok=True)
    rows = []
    for fr in yud.iter_frames(yud_root, split):
        shutil.copyfile(fr.image_path, out / "image_2" / fr.image_path.name)
        write_calib(out / "calib" / f"{fr.name}.txt", calib_from_intrinsics(fr.intr))
        rows.append((fr.name, fr.pitch_rad, fr.roll_rad))
    write_attitude_csv(out / "attitude.csv", rows)
    return out


# ---------------------------------------------------------------------------------------- fusion
def _measurement(att: Attitude | None):
    from geomono.smoothing import Measurement

    return None if att is None else Measurement.from_attitude(att)


def _attitude_of(smoothed, time_ms: float, parts: dict) -> Attitude:
    if smoothed is None or (smoothed.pitch_rad is None and smoothed.roll_rad is None):
        return Attitude.invalid("no input measurement", time_ms=time_ms, **parts)
    if not smoothed.valid:  # one angle observed by no input: reported as such, not as the filter's start value
        missing = "roll" if smoothed.roll_rad is None else "pitch"
        return Attitude.invalid(f"{missing} unobservable: no input measured it", time_ms=time_ms, **parts)
    return Attitude(
        pitch_rad=smoothed.pitch_rad,
        roll_rad=smoothed.roll_rad,
        pitch_std_rad=smoothed.pitch_std_rad,
        roll_std_rad=smoothed.roll_std_rad,
        valid=True,
        time_ms=time_ms,
        extra=parts,
    )


def _confidence_key(att: Attitude | None, angles: Sequence[str] = ("pitch", "roll")) -> float:
    """The sum of ``att``'s variances of ``angles`` (inf: invalid, missing, or an angle without a std)."""
    if att is None or not att.valid:
        return math.inf
    var = 0.0
    for angle in angles:
        std = getattr(att, f"{angle}_std_rad")
        var += math.inf if std is None else std * std
    return var


def _calibrated(
    measurements: Sequence[Attitude | None], calibrations: Sequence[StdCalibration | None] | None
) -> list[Attitude | None]:
    """The measurements with their stds mapped through their calibrations (None: as reported)."""
    if calibrations is None:
        return list(measurements)
    if len(calibrations) != len(measurements):
        raise ValueError(f"{len(calibrations)} calibrations for {len(measurements)} measurements")
    return [a if a is None or c is None else c.apply(a) for a, c in zip(measurements, calibrations)]


#: An input's angle is beyond its trained range when another input puts it there by this many of that input's
#: standard deviations (:func:`_within_trained_ranges`).
BEYOND_RANGE_STDS = 3.0


def _within_trained_ranges(calibrated: Sequence[Attitude | None]) -> tuple[list[Attitude | None], list[list[str]]]:
    """The measurements without the angles that another input puts beyond their estimator's trained range.

    An estimator that reads only a bounded range of attitudes says so in ``extra["trained_range_deg"]`` (the
    learned regressor: +-5 deg; past it the network saturates, a 12-deg pitch read 2 deg,
    :class:`detector.attitude_net.LearnedEstimatorConfig`). Where another input's angle (with a std) lies beyond
    that range by more than :data:`BEYOND_RANGE_STDS` of its own (calibrated) std, the bounded input's reading of
    the angle is no measurement of it and is left out; so is a reading the bounded input itself puts at the edge
    of its range (``extra["at_range_edge"]``) where another input measures that angle (the learned net read the
    dashcam clip's level roll -5 deg, saturated, and its calibrated std, smaller than the classical one's, made
    the fused roll -3.5 deg in the median of 30 frames). Returns the measurements and, per measurement, the
    angles left out.
    """

    def beyond(b: Attitude, angle: str, limit_rad: float) -> bool:
        value, std = getattr(b, f"{angle}_rad"), getattr(b, f"{angle}_std_rad")
        return value is not None and std is not None and abs(value) - BEYOND_RANGE_STDS * std > limit_rad

    def measures(b: Attitude, angle: str) -> bool:
        return b.valid and getattr(b, f"{angle}_rad") is not None and getattr(b, f"{angle}_std_rad") is not None

    out, dropped = list(calibrated), [[] for _ in calibrated]
    for i, a in enumerate(calibrated):
        limit = None if a is None else a.extra.get("trained_range_deg")
        if limit is None:
            continue
        others = [b for j, b in enumerate(calibrated) if j != i and b is not None]
        for angle in ("pitch", "roll"):
            at_edge = angle in a.extra.get("at_range_edge", ()) and any(measures(b, angle) for b in others)
            if getattr(a, f"{angle}_rad") is not None and (
                at_edge or any(beyond(b, angle, math.radians(limit)) for b in others)
            ):
                out[i] = replace(out[i], **{f"{angle}_rad": None, f"{angle}_std_rad": None})
                dropped[i].append(angle)
    return out, dropped


def _by_confidence(calibrated: Sequence[Attitude | None], angles: Sequence[str] = ("pitch", "roll")) -> list[int]:
    """Indices of the measurements, the most confident in ``angles`` (smallest sum of variances) first."""
    return sorted(range(len(calibrated)), key=lambda i: _confidence_key(calibrated[i], angles))


def fuse_frame(
    measurements: Sequence[Attitude | None],
    config=None,
    calibrations: Sequence[StdCalibration | None] | None = None,
) -> Attitude:
    """One frame's measurements fused by a fresh attitude Kalman filter.

    Each measurement's standard deviations are first mapped through its method's
    :class:`geomono.uncertainty.StdCalibration` (``calibrations``, aligned with ``measurements``; None:
    as reported). Each angle is fused on its own (a fresh filter's angles are independent): the measurement
    with the smallest calibrated variance of that angle starts it (taken once, with its own variance), each
    further one is a Kalman update (:func:`geomono.smoothing.update`): the result is the inverse-variance
    weighted mean, unless a measurement lies beyond the Mahalanobis gate (``SmootherConfig.gate_probability``):
    then its variance is first inflated until it lies on the gate (:func:`_inflated_onto_gate`, Chang 2014), so
    when the two disagree about an angle beyond their uncertainties the result stays near the one more confident
    of it, pulled the less the farther the other lies, and moves continuously with the inputs' values. (The gate
    left such a measurement out: from a frame to its slightly rotated copy the fused angle jumped between the mean
    and the confident input, by their disagreement about the frame's own tilt.) It still jumps where the inputs'
    stds cross (the other one then starts the filter), and with more than two inputs the result depends on the
    order of equally confident ones. ``extra["inflated_std"]``, where any angle was inflated, gives per
    measurement ``{angle: inflated std / the filter's std of it}`` (the filter's: floored at
    ``SmootherConfig.min_meas_std_rad``, ``default_meas_std_rad`` for none). An angle no input measured makes the
    result invalid, with that reason. An input's angle
    that another input puts beyond the first one's trained range, or that the input itself reads at that range's
    edge where another input measures it, is left out first (:func:`_within_trained_ranges`;
    ``extra["beyond_trained_range"]``, per measurement, lists such angles where there are any; ``inputs`` counts
    them as rejected).
    ``extra["inputs"]`` says, per measurement in the given order, ``used``, ``rejected`` (every angle it observed
    left out), ``rejected pitch`` (its roll used), ``rejected roll`` (its pitch used) or ``missing``; an inflated
    angle counts as used.
    """
    from geomono.smoothing import ANGLES, SmootherConfig, initial_state, predict, update

    # One frame has no history: the filter's start takes the first measurement once, with its own variance
    config = config or SmootherConfig()
    as_given = _calibrated(measurements, calibrations)
    calibrated, beyond = _within_trained_ranges(as_given)

    gate_sq = config.gate_threshold(1)
    # the updates run without the confirmation rule, a rule of a sequence's bumps (each inflated measurement left
    # it a hypothesis that a third input could switch to); the gate they keep passes every inflated measurement
    single = replace(config, confirm_probability=None)

    def fused_in(order: Sequence[int]):
        """The filter over the measurements in ``order``; per measurement the angles refused, and the inflations."""
        state = predict(initial_state(), 0.0, config)
        smoothed, refused, inflated = None, [None] * len(calibrated), [{} for _ in calibrated]
        for i in order:
            m = _measurement(calibrated[i])
            if m is None:
                continue
            if smoothed is not None:
                m, inflated[i] = _inflated_onto_gate(m, smoothed, gate_sq, config)
            state, smoothed = update(state, m, single)
            refused[i] = ANGLES if smoothed.status == "rejected" else smoothed.rejected
        return smoothed, refused, inflated

    # A fresh filter's angles are independent, and where two inputs disagree the result stays near the first
    # one's value: each angle is fused in its own order, the most confident in that angle first (one order for both
    # sums the variances, so an input sure of its roll kept its doubtful pitch over a sure one)
    orders = {angle: tuple(_by_confidence(calibrated, (angle,))) for angle in ANGLES}
    by_order = {order: fused_in(order) for order in set(orders.values())}  # one run when the orders agree
    runs = {angle: by_order[order] for angle, order in orders.items()}
    smoothed = runs["pitch"][0]
    if runs["roll"] is not runs["pitch"] and smoothed is not None:
        roll = runs["roll"][0]
        smoothed = replace(smoothed, roll_rad=roll.roll_rad, roll_std_rad=roll.roll_std_rad)
    used = []
    for i in range(len(calibrated)):
        # an angle the gate left out (none since the inflation puts every measurement inside it), or one
        # left out beyond the input's trained range; "rejected" where that is every angle it observed, else e.g.
        # "rejected pitch" (its roll used)
        observed = _measurement(as_given[i])
        measured = [] if observed is None else [a for a in ANGLES if observed.angle(a) is not None]
        if not measured:  # a measurement of no angle (e.g. an invalid estimate without one) gave nothing
            used.append("missing")
            continue
        refused = [a for a in measured if a in beyond[i] or a in (runs[a][1][i] or ())]
        used.append("used" if not refused else "rejected" if refused == measured else "rejected " + ",".join(refused))
    time_ms = float(sum(a.time_ms for a in measurements if a is not None))
    parts = {"inputs": used}
    inflated = [{a: runs[a][2][i][a] for a in ANGLES if a in runs[a][2][i]} for i in range(len(calibrated))]
    if any(inflated):
        parts["inflated_std"] = inflated
    if any(beyond):
        parts["beyond_trained_range"] = beyond
    return _attitude_of(smoothed, time_ms, parts)


#: How far inside the gate :func:`_inflated_onto_gate` puts a measurement, as a fraction of its inflated variance
#: (on the gate itself, rounding could tip the update's own gate test either way).
INSIDE_GATE = 1e-9


def _inflated_onto_gate(m, smoothed, gate_sq: float, config):
    """``m`` with the variance of each angle beyond the gate inflated until it lies on the gate (Chang 2014).

    For an angle whose squared Mahalanobis distance to the filter's estimate, ``d^2 / (P + R)``, exceeds
    ``gate_sq``, the measurement variance becomes ``R' = d^2 / gate_sq - P`` (times ``1 + INSIDE_GATE``): the
    distance is then the gate's,
    and the update moves the estimate by ``P gate_sq / d``, less the farther the measurement lies (G. Chang,
    "Robust Kalman filtering based on Mahalanobis distance as outlier judging criterion", J. Geodesy 88, 2014).
    Returns the measurement and ``{angle: inflated std / the filter's std}`` of the angles inflated (the filter's
    std: :func:`geomono.smoothing.measurement_noise`'s).
    """
    from geomono.smoothing import ANGLES, measurement_noise

    changes, factors = {}, {}
    for a in ANGLES:
        value, mean, std = m.angle(a), getattr(smoothed, f"{a}_rad"), getattr(smoothed, f"{a}_std_rad")
        if value is None or mean is None or std is None:
            continue
        P, R = std * std, measurement_noise(m.std(a), config)
        d_sq = (value - mean) ** 2
        if d_sq > gate_sq * (P + R):
            inflated = math.sqrt((d_sq / gate_sq - P) * (1.0 + INSIDE_GATE))
            changes[f"{a}_std_rad"] = inflated
            factors[a] = inflated / math.sqrt(R)
    return (replace(m, **changes) if changes else m), factors


def fuse_sequence(
    times_s: Sequence[float],
    measurements: Sequence[Sequence[Attitude | None]],
    config=None,
    calibrations: Sequence[StdCalibration | None] | None = None,
) -> list[Attitude]:
    """A sequence's frames through one attitude Kalman filter, each frame's measurements as updates.

    Each measurement is an update of its own, the most confident first: the filter's run of rejections counts
    measurements (with two inputs, ``max_consecutive_rejects`` is reached in half as many frames), and a kick
    hypothesis left by the first is tested by the second, taken at the same time.

    Parameters
    ----------
    times_s : (N,) frame times, seconds.
    measurements : N sequences of per-frame measurements (e.g. ``[learned, classical]``).
    calibrations : one :class:`geomono.uncertainty.StdCalibration` (or None) per measurement slot.
    """
    from geomono.smoothing import SmootherConfig, initial_state, predict, update

    config = config or SmootherConfig()
    times_s, measurements = list(times_s), list(measurements)
    if len(times_s) != len(measurements):  # zip cut the longer one off without a word (as smooth_offline's did)
        raise ValueError(f"fuse_sequence: {len(times_s)} times for {len(measurements)} frames of measurements")
    state = initial_state()
    out = []
    for t_s, frame_meas in zip(times_s, measurements):
        state = predict(state, float(t_s), config)
        smoothed = None
        calibrated, _ = _within_trained_ranges(_calibrated(frame_meas, calibrations))
        for i in _by_confidence(calibrated):
            m = _measurement(calibrated[i])
            state, smoothed = update(state, m, config) if m is not None else (state, smoothed)
        time_ms = float(sum(a.time_ms for a in frame_meas if a is not None))
        if smoothed is None:
            # no input measured this frame: the filter's prediction is not an estimate of it, and counted as
            # one (valid) a sequence whose every estimator failed read a failure rate of 0
            out.append(Attitude.invalid("no input measured this frame (the filter only predicted)", time_ms=time_ms))
            continue
        out.append(_attitude_of(smoothed, time_ms, {}))
    return out


# ---------------------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class FrameResult:
    """One method's estimate of one frame, scored.

    Attributes
    ----------
    frame : str
    attitude : Attitude
    truth_pitch_rad, truth_roll_rad : float
    pitch_err_rad, roll_err_rad : float or None
        Estimate minus truth (wrapped), radians; None where the angle was not estimated.
    horizon_err : float
        Horizon error as a fraction of the image height (``inf`` without a horizon).
    """

    frame: str
    attitude: Attitude
    truth_pitch_rad: float
    truth_roll_rad: float
    pitch_err_rad: float | None
    roll_err_rad: float | None
    horizon_err: float


def score_frame(frame: GroundTruthFrame, att: Attitude, intr: Intrinsics) -> FrameResult:
    """Errors of one estimate against the frame's ground truth."""
    from geomono.metrics.attitude import angle_diff_rad, horizon_error

    def err(est, true):
        return None if est is None or not math.isfinite(est) else float(angle_diff_rad(est, true))

    finite = [v is not None and math.isfinite(v) for v in (att.pitch_rad, att.roll_rad)]
    if att.valid and not all(finite):
        # an estimator's bug: its angle dropped out of the error statistics while the frame counted as estimated
        # (and the horizon AUC counted it as a failure); it is a failure in both
        att = Attitude.invalid(
            "a valid estimate without a finite pitch and roll", time_ms=att.time_ms, **(att.extra or {})
        )
    K = intr.K
    horizon_true = horizon_from_angles(frame.pitch_rad, frame.roll_rad, K)
    horizon_est = att.horizon
    if horizon_est is None and att.pitch_rad is not None and att.roll_rad is not None:
        horizon_est = horizon_from_angles(att.pitch_rad, att.roll_rad, K)
    h_err = horizon_error(horizon_est if att.valid else None, horizon_true, intr.width, intr.height)
    return FrameResult(
        frame.frame,
        att,
        frame.pitch_rad,
        frame.roll_rad,
        err(att.pitch_rad, frame.pitch_rad) if att.valid else None,
        err(att.roll_rad, frame.roll_rad) if att.valid else None,
        h_err,
    )


@dataclass(frozen=True)
class MethodSummary:
    """The scores of one method over a folder (degrees, milliseconds, fractions).

    Angle errors are over the frames the method estimated; ``failure_rate`` and ``horizon_auc`` are over
    all frames. ``*_median_std_deg`` is the median reported uncertainty and ``*_median_abs_z`` the median
    of ``|error| / std`` (0.674 for calibrated Gaussian errors; larger: over-confident).
    """

    method: str
    n_frames: int
    n_valid: int
    failure_rate: float
    pitch_median_abs_err_deg: float | None
    pitch_p90_abs_err_deg: float | None
    pitch_max_abs_err_deg: float | None
    roll_median_abs_err_deg: float | None
    roll_p90_abs_err_deg: float | None
    roll_max_abs_err_deg: float | None
    pitch_median_std_deg: float | None
    roll_median_std_deg: float | None
    pitch_median_abs_z: float | None
    roll_median_abs_z: float | None
    horizon_auc: float
    time_ms_per_frame_mean: float
    time_ms_per_frame_median: float
    extra: dict = field(default_factory=dict)

    def to_record(self) -> dict:
        """JSON-ready numbers, units in the field names.

        ``failure_rate`` and ``horizon_auc`` are fractions; ``failure_pct`` and ``horizon_auc_pct`` are the same
        in percent, as the table prints them.
        """
        rec = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("extra", "method")}
        rec["failure_pct"] = 100.0 * self.failure_rate
        rec["horizon_auc_pct"] = 100.0 * self.horizon_auc
        rec.update(self.extra)
        return rec


def errors_and_stds(results: Sequence[FrameResult], angle: str) -> tuple[np.ndarray, np.ndarray]:
    """(N,) errors and (N,) reported standard deviations of ``angle`` over the valid results, radians.

    NaN where the angle has no error or no std.
    """
    valid = [r for r in results if r.attitude.valid]

    def value(x):
        return math.nan if x is None else x

    err = np.array([value(getattr(r, f"{angle}_err_rad")) for r in valid], dtype=np.float64)
    std = np.array([value(getattr(r.attitude, f"{angle}_std_rad")) for r in valid], dtype=np.float64)
    return err, std


def summarize(method: str, results: Sequence[FrameResult]) -> MethodSummary:
    """Median / p90 / max absolute errors over the estimated frames, AUC and failure rate over all."""
    from geomono.metrics.attitude import horizon_auc

    n = len(results)
    valid = [r for r in results if r.attitude.valid]
    stats: dict[str, float | None] = {}
    for a in ANGLES:
        errs = np.array([abs(getattr(r, f"{a}_err_rad")) for r in valid if getattr(r, f"{a}_err_rad") is not None])
        errs_deg = np.degrees(errs)
        stats[f"{a}_median_abs_err_deg"] = float(np.median(errs_deg)) if errs.size else None
        stats[f"{a}_p90_abs_err_deg"] = float(np.percentile(errs_deg, 90)) if errs.size else None
        stats[f"{a}_max_abs_err_deg"] = float(np.max(errs_deg)) if errs.size else None
        stds = [getattr(r.attitude, f"{a}_std_rad") for r in valid]
        stds = [s for s in stds if s is not None and math.isfinite(s)]
        stats[f"{a}_median_std_deg"] = float(np.degrees(np.median(stds))) if stds else None
        # Calibration of the uncertainty: for Gaussian errors the median of |err| / std is 0.674.
        z = median_abs_z(*errors_and_stds(valid, a))
        stats[f"{a}_median_abs_z"] = z if math.isfinite(z) else None
    times = np.array([r.attitude.time_ms for r in results], dtype=np.float64)
    return MethodSummary(
        method=method,
        n_frames=n,
        n_valid=len(valid),
        failure_rate=(n - len(valid)) / n if n else float("nan"),
        horizon_auc=horizon_auc(np.array([r.horizon_err for r in results])),
        time_ms_per_frame_mean=float(times.mean()) if n else float("nan"),
        time_ms_per_frame_median=float(np.median(times)) if n else float("nan"),
        **stats,
    )


# ---------------------------------------------------------------------------------------- running
@dataclass(frozen=True)
class CompareReport:
    """Everything :func:`compare` measured.

    Attributes
    ----------
    data : str, the folder.
    frames : list of str, the frames scored, in order.
    results : {method: [FrameResult, ...]} in frame order.
    summaries : {method: MethodSummary}
    """

    data: str
    frames: list[str]
    results: dict[str, list[FrameResult]]
    summaries: dict[str, MethodSummary]

    def to_json(self) -> dict:
        """The JSON document of ``geomono compare --json``: summaries and per-frame numbers."""

        def deg(x):
            return None if x is None or not math.isfinite(x) else math.degrees(x)

        per_frame = {}
        for m, res in self.results.items():
            per_frame[m] = [
                {
                    "frame": r.frame,
                    "valid": r.attitude.valid,
                    "reason": r.attitude.reason,
                    "pitch_deg": deg(r.attitude.pitch_rad),
                    "roll_deg": deg(r.attitude.roll_rad),
                    "pitch_std_deg": deg(r.attitude.pitch_std_rad),
                    "roll_std_deg": deg(r.attitude.roll_std_rad),
                    "truth_pitch_deg": math.degrees(r.truth_pitch_rad),
                    "truth_roll_deg": math.degrees(r.truth_roll_rad),
                    "pitch_err_deg": deg(r.pitch_err_rad),
                    "roll_err_deg": deg(r.roll_err_rad),
                    "horizon_err_frac": r.horizon_err if math.isfinite(r.horizon_err) else None,
                    "time_ms": r.attitude.time_ms,
                }
                for r in res
            ]
        return {
            "data": self.data,
            "n_frames": len(self.frames),
            "methods": {m: s.to_record() for m, s in self.summaries.items()},
            "per_frame": per_frame,
        }


def compare(
    data: str | Path,
    estimators: dict[str, Estimator],
    methods: Sequence[str],
    fuse_order: Sequence[str] = ("learned", "classical"),
    progress: bool = True,
    calibrations: dict[str, StdCalibration] | None = None,
) -> CompareReport:
    """Run ``methods`` over a ground-truth folder and score them.

    Parameters
    ----------
    estimators : {name: Estimator} for the base methods (e.g. ``classical``, ``learned``).
    methods : names to report; ``fused`` and ``fused_kalman`` are built from the ``fuse_order``
        estimators (which then run even when not listed themselves).
    fuse_order : base methods fed to the fusion.
    calibrations : {method: StdCalibration} applied to the fusion's inputs (default:
        :data:`geomono.uncertainty.DEFAULT_CALIBRATIONS`; ``{}``: the stds as reported).

    Raises
    ------
    InputError
        For an unknown method, a missing estimator or a folder that is not a ground-truth folder.
    """
    frames = read_ground_truth(data, with_times=FUSED_KALMAN in methods)
    needed = []
    for m in methods:
        if m in (FUSED, FUSED_KALMAN):
            needed += list(fuse_order)
        elif m in estimators:
            needed.append(m)
        else:
            known = ", ".join([*estimators, FUSED, FUSED_KALMAN])
            raise InputError(f"unknown method {m!r} (known: {known})")
    for m in needed:
        if m not in estimators:
            raise InputError(f"method {m!r} is needed but not available")
    if FUSED_KALMAN in methods:
        if any(f.t_s is None for f in frames):
            raise InputError(f"{data}: {FUSED_KALMAN} needs a sequence folder with times.txt")
        steps = np.diff([f.t_s for f in frames])
        if np.any(steps <= 0):  # the filter's predictions would run backwards or not at all
            k = int(np.argmax(steps <= 0))
            raise InputError(
                f"{Path(data) / 'times.txt'}: {FUSED_KALMAN} needs increasing times; frame {frames[k + 1].frame} "
                f"is at {frames[k + 1].t_s:g} s, frame {frames[k].frame} at {frames[k].t_s:g} s"
            )
    base = list(dict.fromkeys(needed))
    estimates: dict[str, list[Attitude]] = {m: [] for m in base}
    intrs = []
    from tqdm import tqdm

    from geomono.cli.common import calib_file_intrinsics

    for fr in tqdm(frames, desc="compare", file=sys.stderr, disable=not progress):
        image = read_image(fr.image_path)
        # as geomono attitude reads the frame's own calib: scaled by its image_size line, undistorted by its D: line
        calib = read_calib(fr.calib_path)
        intr = calib_file_intrinsics(fr.calib_path, image.shape[1], image.shape[0], flag=None, calib=calib)
        dist = distortion_from_calib(fr.calib_path, calib)
        if dist is not None:
            image = Undistortion.cached(intr.K, dist, image.shape[1], image.shape[0])(image)
        intrs.append(intr)
        for m in base:
            estimates[m].append(estimators[m](image, intr))
    cals = calibrations_for(fuse_order, calibrations)
    if FUSED in methods:
        estimates[FUSED] = [
            fuse_frame([estimates[m][i] for m in fuse_order], calibrations=cals) for i in range(len(frames))
        ]
    if FUSED_KALMAN in methods:
        estimates[FUSED_KALMAN] = fuse_sequence(
            [f.t_s for f in frames],
            [[estimates[m][i] for m in fuse_order] for i in range(len(frames))],
            calibrations=cals,
        )
    results = {m: [score_frame(fr, att, intr) for fr, att, intr in zip(frames, estimates[m], intrs)] for m in methods}
    summaries = {m: summarize(m, results[m]) for m in methods}
    return CompareReport(str(data), [f.frame for f in frames], results, summaries)


# ---------------------------------------------------------------------------------------- output
def format_table(summaries: dict[str, MethodSummary]) -> str:
    """A plain-text table, one row per method (degrees, milliseconds)."""

    def f(x, nd=3):
        return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"

    head = (
        f"{'method':<14}{'frames':>7}{'fail%':>7}"
        f"{'pitch med':>10}{'p90':>7}{'max':>7}{'roll med':>10}{'p90':>7}{'max':>7}{'hor AUC':>9}{'ms/frame':>10}"
    )
    lines = [head, "-" * len(head)]
    for m, s in summaries.items():
        lines.append(
            f"{m:<14}{s.n_frames:>7d}{100 * s.failure_rate:>7.1f}"
            f"{f(s.pitch_median_abs_err_deg):>10}{f(s.pitch_p90_abs_err_deg, 2):>7}{f(s.pitch_max_abs_err_deg, 2):>7}"
            f"{f(s.roll_median_abs_err_deg):>10}{f(s.roll_p90_abs_err_deg, 2):>7}{f(s.roll_max_abs_err_deg, 2):>7}"
            f"{f(100 * s.horizon_auc, 1):>9}{f(s.time_ms_per_frame_mean, 1):>10}"
        )
    lines.append("errors: |estimate - truth| in degrees over estimated frames; hor AUC in % (errors <= 0.25 H)")
    return "\n".join(lines)


def write_plots(report: CompareReport, out_dir: str | Path) -> list[Path]:
    """PNG plots (matplotlib, Agg): errors over frames, error histograms, estimates against truth, AUC curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomono.draw import save_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []

    def series(res, name, what):
        vals = []
        for r in res:
            if what == "err":
                v = getattr(r, f"{name}_err_rad")
            elif what == "est":
                v = getattr(r.attitude, f"{name}_rad") if r.attitude.valid else None
            else:
                v = getattr(r, f"truth_{name}_rad")
            vals.append(np.nan if v is None else math.degrees(v))
        return np.array(vals)

    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, a in zip(axes, ANGLES):
        for m, res in report.results.items():
            ax.plot(series(res, a, "err"), ".-", ms=3, lw=0.6, label=m)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{a} error (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("frame index")
    fig.suptitle("estimate - truth over frames")
    fig.tight_layout()
    paths.append(out / "errors_over_frames.png")
    save_figure(fig, paths[-1], 110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, a in zip(axes, ANGLES):
        all_err = [np.abs(series(res, a, "err")) for res in report.results.values()]
        finite = np.concatenate([e[np.isfinite(e)] for e in all_err]) if all_err else np.array([])
        top = float(np.percentile(finite, 98)) if finite.size else 1.0
        bins = np.linspace(0.0, max(top, 1e-3), 30)
        for m, e in zip(report.results, all_err):
            ax.hist(np.clip(e[np.isfinite(e)], 0, bins[-1]), bins=bins, histtype="step", lw=1.5, label=m)
        ax.set_xlabel(f"|{a} error| (deg, clipped at p98)")
        ax.set_ylabel("frames")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "error_histograms.png")
    save_figure(fig, paths[-1], 110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    for ax, a in zip(axes, ANGLES):
        lo, hi = np.inf, -np.inf
        for m, res in report.results.items():
            t, e = series(res, a, "truth"), series(res, a, "est")
            ax.plot(t, e, ".", ms=4, alpha=0.7, label=m)
            lo, hi = min(lo, np.nanmin(t)), max(hi, np.nanmax(t))
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.7)
        ax.set_xlabel(f"true {a} (deg)")
        ax.set_ylabel(f"estimated {a} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "estimate_vs_truth.png")
    save_figure(fig, paths[-1], 110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    grid = np.linspace(0.0, 0.25, 200)
    for m, res in report.results.items():
        errs = np.array([r.horizon_err for r in res])
        ax.plot(grid, [(errs <= g).mean() for g in grid], label=f"{m} ({100 * report.summaries[m].horizon_auc:.1f}%)")
    ax.set_xlabel("horizon error (fraction of image height)")
    ax.set_ylabel("fraction of frames")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "horizon_error_cdf.png")
    save_figure(fig, paths[-1], 110)
    plt.close(fig)
    return paths
