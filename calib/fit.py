"""Robust fit of the constant mounting attitude from per-frame estimates and poses; time offset; association.

Model (``CONVENTIONS.md``): frame ``i``'s attitude is ``R_cam_i_level0 = R_0_i.T @ R_m`` with the unknown
mounting attitude ``R_m = R_cam0_level0 = Rz(roll_m) @ Rx(pitch_m)``. Each valid estimate alone implies one
mounting attitude (:func:`calib.reference.implied_mount`, exact, no small-angle step); the fit is a robust
location of those per-frame mounts, one per angle:

- ``huber``: Huber's M-estimator of location (Huber, Ann. Math. Statist. 1964) with ``k = 1.345`` times a
  MAD scale (95 % efficiency at the normal; Holland & Welsch 1977), by iteratively reweighted means.
- ``tukey``: Tukey's biweight (Beaton & Tukey 1974, ``c = 4.685`` MAD scales), started from the Huber
  estimate; it gives zero weight to frames beyond ``c`` scales, so one-sided outliers do not bias it.
- ``median``: the median (breakdown 50 %).
- ``mean``: the plain mean, for comparison only (no robustness: one bad frame moves it).

Association of estimates with poses: by index (a frame's stem is its pose line) or by time (the record's
``t_s``, else ``times.txt`` at its index, plus a time offset; poses slerped between neighbours).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from calib.estimates import AttitudeEstimates
from calib.odometry import Poses, check_covers
from calib.reference import implied_mount, interpolate_positions, interpolate_rotations, reference_attitude
from geomono.errors import InputError, PosesError

FIT_METHODS = ("huber", "tukey", "median", "mean")

#: Huber's tuning constant: 95 % asymptotic efficiency at the normal distribution (Holland & Welsch 1977).
HUBER_K = 1.345

#: Tukey's biweight constant: 95 % efficiency at the normal (Beaton & Tukey, Technometrics 1974).
TUKEY_C = 4.685

#: MAD -> standard deviation at the normal distribution (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826

#: Smallest scale used by the robust fits, radians (0.001 deg): keeps noiseless synthetic data well-posed.
MIN_SCALE_RAD = math.radians(1e-3)


# ------------------------------------------------------------------------------------------ location
@dataclass(frozen=True)
class Location:
    """A robust location estimate of one angle (radians).

    Attributes
    ----------
    value_rad : the estimate.
    std_rad : its one-sigma uncertainty (asymptotic, from the residuals).
    scale_rad : robust spread of the samples (MAD * 1.4826).
    weights : (N,) float64 final weights of the samples (1 = full weight; all ones for median and mean).
    """

    value_rad: float
    std_rad: float
    scale_rad: float
    weights: np.ndarray


def _mad_scale(r: np.ndarray) -> float:
    return MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r))))


def robust_location(
    x_rad: np.ndarray,
    method: str = "huber",
    prior_weights: np.ndarray | None = None,
    huber_k: float = HUBER_K,
    max_iter: int = 100,
    tol_rad: float = 1e-12,
) -> Location:
    """Robust location of samples ``x_rad`` (N,) float64 radians.

    Parameters
    ----------
    method : ``"huber"``, ``"tukey"``, ``"median"`` or ``"mean"``.
    prior_weights : (N,) float64 or None
        Per-sample weights (e.g. ``1 / std**2``) for ``huber``, ``tukey`` and ``mean`` (ignored by ``median``);
        None = equal.

    Returns
    -------
    Location
        The estimate, its standard error and scale. The standard error is the sandwich estimate of the
        weighted estimating equation ``sum w_i psi(x_i - mu) = 0``: ``sqrt(sum w_i^2 psi_i^2) / sum w_i psi'_i``
        (Huber 1964; with equal weights ``s sqrt(mean(psi^2)) / mean(psi') / sqrt(N)``) for Huber and Tukey,
        ``sqrt(sum w_i^2 (x_i - mu)^2 N / (N - 1)) / sum w_i`` for the mean (with equal weights
        ``std / sqrt(N)``), and ``1.2533 s / sqrt(N)`` for the median (the same sandwich with ``psi = sign``,
        ``1 / (2 f(mu) sqrt(N))`` (Huber 1964), is ``sqrt(pi / 2) s / sqrt(N)`` at the normal). With
        inverse-variance weights and Gaussian errors it is ``1 / sqrt(sum w_i)``, and it stays right when the
        weights are only relative.
    """
    x = np.asarray(x_rad, dtype=np.float64)
    n = x.shape[0]
    if n == 0:
        raise ValueError("robust_location needs at least one sample")
    if method not in FIT_METHODS:
        raise ValueError(f"unknown fit method {method!r}; expected one of {FIT_METHODS}")
    w0 = np.ones(n) if prior_weights is None else np.asarray(prior_weights, dtype=np.float64)
    scale = max(_mad_scale(x), MIN_SCALE_RAD)
    if method == "mean":
        mu = float(np.sum(w0 * x) / np.sum(w0))
        sd = math.sqrt(float(np.sum((w0 * (x - mu)) ** 2)) * n / (n - 1)) / float(np.sum(w0)) if n > 1 else 0.0
        return Location(mu, sd, scale, np.ones(n))
    if method == "median":
        mu = float(np.median(x))
        # asymptotic std of the median: 1 / (2 f(mu) sqrt(n)) (Huber 1964), sqrt(pi / 2) s / sqrt(n) at the normal
        return Location(mu, 1.2533 * scale / math.sqrt(n), scale, np.ones(n))
    mu = _irls(x, float(np.median(x)), w0, lambda r: _huber_weight(r, huber_k * scale), max_iter, tol_rad)
    if method == "huber":
        u = (x - mu) / scale
        psi = np.clip(u, -huber_k, huber_k)
        dpsi = (np.abs(u) <= huber_k).astype(np.float64)
    else:
        c = TUKEY_C * scale
        mu = _irls(x, mu, w0, lambda r: _tukey_weight(r, c), max_iter, tol_rad)
        u = (x - mu) / scale
        inside = np.abs(u) <= TUKEY_C
        q = (u / TUKEY_C) ** 2
        psi = np.where(inside, u * (1 - q) ** 2, 0.0)
        dpsi = np.where(inside, (1 - q) * (1 - 5 * q), 0.0)
    w = _huber_weight(x - mu, huber_k * scale) if method == "huber" else _tukey_weight(x - mu, TUKEY_C * scale)
    # sandwich: psi in units of the scale; the slope's sum at least one sample's weight (all in the tails)
    slope = max(float(np.sum(w0 * dpsi)), float(np.sum(w0)) / n)
    std = scale * math.sqrt(float(np.sum((w0 * psi) ** 2))) / slope
    return Location(mu, std, scale, w)


def _huber_weight(r: np.ndarray, c: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def _tukey_weight(r: np.ndarray, c: float) -> np.ndarray:
    q = (np.asarray(r) / c) ** 2
    return np.where(q < 1.0, (1.0 - q) ** 2, 0.0)


def _irls(x, mu, w0, weight_fn, max_iter, tol_rad) -> float:
    """Iteratively reweighted mean from ``mu``; keeps the last estimate if every weight vanishes."""
    for _ in range(max_iter):
        w = w0 * weight_fn(x - mu)
        if np.sum(w) <= 0:
            break
        new = float(np.sum(w * x) / np.sum(w))
        done = abs(new - mu) < tol_rad
        mu = new
        if done:
            break
    return mu


# ------------------------------------------------------------------------------------------ mount fit
@dataclass(frozen=True)
class FitConfig:
    """How to fit the mounting attitude.

    Attributes
    ----------
    method : ``huber`` (default), ``tukey``, ``median`` or ``mean``.
    use_std : weight each frame's implied mount angles by their inverse variance, the estimates' stds carried
        through the pose (:func:`implied_mount_variances`; where every used frame has both stds, and not for the
        median, which takes no weights).
    huber_k : Huber's constant in units of the MAD scale.
    """

    method: str = "huber"
    use_std: bool = False
    huber_k: float = HUBER_K

    def __post_init__(self) -> None:
        if self.method not in FIT_METHODS:
            raise InputError(f"fit method must be one of {', '.join(FIT_METHODS)}, got {self.method!r}")
        if not (math.isfinite(self.huber_k) and self.huber_k > 0):
            raise InputError(f"huber_k must be > 0, got {self.huber_k}")


@dataclass(frozen=True)
class MountFit:
    """The fitted mounting attitude ``R_cam0_level0 = Rz(roll) @ Rx(pitch)`` (radians).

    Attributes
    ----------
    pitch_rad, roll_rad : the mounting attitude.
    pitch_std_rad, roll_std_rad : one-sigma uncertainties.
    pitch_scale_rad, roll_scale_rad : robust spread of the per-frame implied mounts.
    n_frames : frames used.
    method : the fit method.
    weighted : whether the frames were weighted by their stds (``FitConfig.use_std`` and every frame has both).
    """

    pitch_rad: float
    roll_rad: float
    pitch_std_rad: float
    roll_std_rad: float
    pitch_scale_rad: float
    roll_scale_rad: float
    n_frames: int
    method: str
    weighted: bool = False


def _usable_stds(pitch_std_rad, roll_std_rad) -> bool:
    """Whether every frame has a finite, positive std of both angles (else a fit is unweighted)."""
    if pitch_std_rad is None or roll_std_rad is None:
        return False
    sp, sr = np.asarray(pitch_std_rad), np.asarray(roll_std_rad)
    return bool(np.all(np.isfinite(sp) & (sp > 0)) and np.all(np.isfinite(sr) & (sr > 0)))


def implied_mount_variances(
    R_0_i: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray, pitch_std_rad: np.ndarray, roll_std_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Variances of each frame's implied mount ``(pitch_m, roll_m)`` (N,) rad^2 from the estimate's stds.

    The implied mount ``R_0_i @ Rz(roll_i) @ Rx(pitch_i)`` turns the estimate's errors with the pose: after a
    90 degree turn the mount's pitch carries the estimate's roll error. First order, through the Jacobian
    ``d(pitch_m, roll_m) / d(pitch_i, roll_i)`` (central differences), the two errors taken as independent.
    """
    h = 1e-6
    pitch_rad, roll_rad = np.asarray(pitch_rad, dtype=np.float64), np.asarray(roll_rad, dtype=np.float64)
    wrap = lambda a: np.remainder(a + np.pi, 2 * np.pi) - np.pi  # noqa: E731
    d_pitch = [wrap(a - b) / (2 * h) for a, b in zip(*(implied_mount(R_0_i, pitch_rad + s, roll_rad) for s in (h, -h)))]
    d_roll = [wrap(a - b) / (2 * h) for a, b in zip(*(implied_mount(R_0_i, pitch_rad, roll_rad + s) for s in (h, -h)))]
    sp2, sr2 = np.square(pitch_std_rad), np.square(roll_std_rad)
    return d_pitch[0] ** 2 * sp2 + d_roll[0] ** 2 * sr2, d_pitch[1] ** 2 * sp2 + d_roll[1] ** 2 * sr2


def fit_mount(
    R_0_i: np.ndarray,
    pitch_rad: np.ndarray,
    roll_rad: np.ndarray,
    config: FitConfig = FitConfig(),
    pitch_std_rad: np.ndarray | None = None,
    roll_std_rad: np.ndarray | None = None,
) -> MountFit:
    """Fit the mounting attitude to per-frame estimates.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations of the estimated frames (frame ``i`` -> frame 0).
    pitch_rad, roll_rad : (N,) float64 estimates (attitude to the road), radians, all finite.
    pitch_std_rad, roll_std_rad : (N,) float64 or None, used when ``config.use_std``: each implied mount angle is
        weighted by its inverse variance, the stds carried through the pose (:func:`implied_mount_variances`).
    """
    pitch_m, roll_m = implied_mount(R_0_i, pitch_rad, roll_rad)
    wp = wr = None
    if config.use_std and _usable_stds(pitch_std_rad, roll_std_rad):
        var_p, var_r = implied_mount_variances(R_0_i, pitch_rad, roll_rad, pitch_std_rad, roll_std_rad)
        wp, wr = 1.0 / var_p, 1.0 / var_r
    lp = robust_location(pitch_m, config.method, wp, config.huber_k)
    lr = robust_location(roll_m, config.method, wr, config.huber_k)
    return MountFit(
        lp.value_rad,
        lr.value_rad,
        lp.std_rad,
        lr.std_rad,
        lp.scale_rad,
        lr.scale_rad,
        len(pitch_m),
        config.method,
        wp is not None and config.method != "median",  # the median takes no weights
    )


def residuals(
    R_0_i: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray, pitch_mount_rad: float, roll_mount_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Estimate minus reference, ``(pitch, roll)`` (N,) float64 radians wrapped to ``[-pi, pi)``, for a given mount.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations of the estimated frames (frame ``i`` -> frame 0).
    pitch_rad, roll_rad : (N,) float64 estimates (attitude to the road), radians.
    pitch_mount_rad, roll_mount_rad : the mounting attitude ``Rz(roll) @ Rx(pitch)``, radians.
    """
    ref = reference_attitude(R_0_i, pitch_mount_rad, roll_mount_rad)
    wrap = lambda a: np.remainder(a + np.pi, 2 * np.pi) - np.pi  # noqa: E731
    return wrap(np.asarray(pitch_rad) - ref.pitch_rad), wrap(np.asarray(roll_rad) - ref.roll_rad)


def held_out_residuals(
    R_0_i: np.ndarray,
    pitch_rad: np.ndarray,
    roll_rad: np.ndarray,
    config: FitConfig = FitConfig(),
    max_leave_one_out: int = 500,
    folds: int = 10,
    pitch_std_rad: np.ndarray | None = None,
    roll_std_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Residual of every frame against a mount fitted without it, (N,) radians each (NaN when N < 2).

    Leave-one-out up to ``max_leave_one_out`` frames, else ``folds`` contiguous blocks (a block of a drive
    shares its road and light, so held-out blocks are the stricter test). An honest error on small sets,
    where a 2-parameter fit to a handful of frames flatters its own residuals. Each fit is :func:`fit_mount`'s
    with the same ``config`` and the kept frames' stds (used when ``config.use_std``).

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations of the estimated frames (frame ``i`` -> frame 0).
    pitch_rad, roll_rad : (N,) float64 estimates (attitude to the road), radians.
    pitch_std_rad, roll_std_rad : (N,) float64 radians or None, their stds.
    """
    n = len(pitch_rad)
    rp, rr = np.full(n, np.nan), np.full(n, np.nan)
    if n < 2:
        return rp, rr
    groups = [np.array([i]) for i in range(n)] if n <= max_leave_one_out else np.array_split(np.arange(n), folds)
    if not _usable_stds(pitch_std_rad, roll_std_rad):
        # as the fit of all frames decides: unweighted (a held-out frame without a std left the others weighted)
        pitch_std_rad = roll_std_rad = None
    for held in groups:
        keep = np.ones(n, dtype=bool)
        keep[held] = False
        stds = [None if s_ is None else np.asarray(s_)[keep] for s_ in (pitch_std_rad, roll_std_rad)]
        f = fit_mount(R_0_i[keep], pitch_rad[keep], roll_rad[keep], config, *stds)
        p, r = residuals(R_0_i[held], pitch_rad[held], roll_rad[held], f.pitch_rad, f.roll_rad)
        rp[held], rr[held] = p, r
    return rp, rr


@dataclass(frozen=True)
class PosesOnlyMount:
    """The mounting tilt that makes the poses' attitude to gravity independent of the heading.

    Attributes
    ----------
    pitch_rad, roll_rad : the mounting attitude ``Rz(roll) @ Rx(pitch)``, radians; None when unobservable.
    heading_resultant : length of the mean heading unit vector (0: every direction driven equally, 1: one).
    reason : why it is None.
    """

    pitch_rad: float | None
    roll_rad: float | None
    heading_resultant: float
    reason: str | None = None


def mount_from_poses_only(R_0_i: np.ndarray, max_heading_resultant: float = 0.8) -> PosesOnlyMount:
    """A cross-check of the mount from the poses alone, without any estimate.

    A wrong mount tilts frame 0's level frame; that tilt turns with the heading (``reference_attitude``), so
    on a drive that heads in many directions the pitch and roll to gravity vary more than they need to. The
    mount that minimises ``var(pitch) + var(roll)`` of the reference over all frames removes that part. It
    assumes the attitude to gravity does not depend on the heading (roads graded and banked alike in every
    direction); on a drive that keeps one heading (``heading_resultant`` above ``max_heading_resultant``)
    the mount is unobservable this way and the result is None with a reason, as it is with fewer than 3 poses.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 every pose rotation of the sequence.
    """
    from scipy.optimize import minimize

    R_0_i = np.asarray(R_0_i, dtype=np.float64)
    yaw0 = reference_attitude(R_0_i, 0.0, 0.0).yaw_rad
    resultant = float(np.hypot(np.mean(np.cos(yaw0)), np.mean(np.sin(yaw0))))
    if len(R_0_i) < 3:
        return PosesOnlyMount(None, None, resultant, f"too few poses ({len(R_0_i)} < 3)")
    if resultant > max_heading_resultant:
        return PosesOnlyMount(None, None, resultant, f"heading too uniform (resultant {resultant:.2f})")

    def cost(x: np.ndarray) -> float:
        ref = reference_attitude(R_0_i, float(x[0]), float(x[1]))
        return float(np.var(ref.pitch_rad) + np.var(ref.roll_rad))

    res = minimize(cost, np.zeros(2), method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-14, "maxiter": 400})
    return PosesOnlyMount(float(res.x[0]), float(res.x[1]), resultant)


# ------------------------------------------------------------------------------------------ association
ASSOCIATIONS = ("index", "time")


@dataclass(frozen=True)
class Association:
    """Valid estimates matched to poses.

    Attributes
    ----------
    rows : (M,) int64 rows of the estimates used.
    R_0_i : (M, 3, 3) float64 pose rotations at the matched instants.
    positions_m : (M, 3) float64 camera centres in frame 0, metres.
    distance_m : (M,) float64 distance driven from frame 0, metres.
    x : (M,) float64 the matched pose index (index mode) or time in seconds (time mode), for plots.
    mode : ``index`` or ``time``.
    time_offset_s : float, added to the estimates' times (time mode or a fixed offset).
    n_out_of_range : valid estimates whose time fell outside the poses' times.
    """

    rows: np.ndarray
    R_0_i: np.ndarray
    positions_m: np.ndarray
    distance_m: np.ndarray
    x: np.ndarray
    mode: str
    time_offset_s: float
    n_out_of_range: int


def check_times(poses: Poses, times_s: np.ndarray | None, times_name: str) -> None:
    """PosesError unless ``times_s`` (None: no times) has one time per pose; ``times_name`` names it."""
    if times_s is not None and len(times_s) != len(poses):
        raise PosesError(
            f"{times_name}: has {len(times_s)} lines, but {poses.path or '<poses>'} has {len(poses)} "
            "(the times of other poses? give the right file with --times FILE, or --no-times)"
        )


def estimate_times(est: AttitudeEstimates, times_s: np.ndarray | None, mode: str) -> np.ndarray:
    """Each estimate's own time, seconds (N,): ``t_s`` of the record (time mode), else ``times[pose_index]``."""
    t = np.full(len(est), np.nan)
    if times_s is not None:
        ok = (est.pose_index >= 0) & (est.pose_index < len(times_s))
        t[ok] = times_s[est.pose_index[ok]]
    if mode == "time":
        has = np.isfinite(est.t_s)
        t[has] = est.t_s[has]
    return t


def associate(
    est: AttitudeEstimates,
    poses: Poses,
    times_s: np.ndarray | None = None,
    mode: str = "index",
    time_offset_s: float = 0.0,
    times_name: str = "times.txt",
    rows: np.ndarray | None = None,
) -> Association:
    """Match valid estimates with poses, by index or by time.

    Parameters
    ----------
    est : the estimates; only valid ones are matched.
    times_s : (N_poses,) float64 pose times (``times.txt``) or None.
    mode : ``index`` (a frame's stem is its pose line) or ``time`` (the record's ``t_s``, else
        ``times_s[index]``, plus ``time_offset_s``; needs ``times_s``).
    time_offset_s : seconds added to every estimate's time; a non-zero offset in index mode needs times too.
    rows : restrict to these estimate rows (they must be valid).

    Raises
    ------
    PosesError
        A frame matched through its pose line past the end of the poses (fewer lines than images), times and
        poses of different lengths.
    InputError
        Time association without times, a frame with no pose index in index mode, a frame with no time (no
        ``t_s`` and no pose index) in time mode.
    """
    if mode not in ASSOCIATIONS:
        raise InputError(f"association must be one of {', '.join(ASSOCIATIONS)}, got {mode!r}")
    check_times(poses, times_s, times_name)
    use = np.flatnonzero(est.valid) if rows is None else np.asarray(rows, dtype=np.int64)
    # the frames matched through their pose line must have one; a frame matched by its own time (t_s) need not,
    # nor an invalid one (a run over a video longer than the poses was refused)
    by_line = use[est.pose_index[use] >= 0]
    if mode == "time":
        by_line = by_line[~np.isfinite(est.t_s[by_line])]
    check_covers(poses, est.pose_index[by_line], "the estimates")
    needs_time = mode == "time" or time_offset_s != 0.0
    if needs_time and times_s is None:
        raise InputError("association by time (or a time offset) needs the poses' times.txt (--times FILE)")
    if needs_time and len(times_s) > 1 and not np.all(np.diff(times_s) > 0):
        # a time shared by two poses matches either: all-equal times matched every estimate to the first pose
        k = int(np.argmax(np.diff(times_s) <= 0))
        raise InputError(
            f"{times_name}: association by time (or a time offset) needs increasing times; line {k + 2} reads "
            f"{times_s[k + 1]:g} s after {times_s[k]:g} s on line {k + 1}"
        )
    if not needs_time:
        nameless = [est.frames[i] for i in use if est.pose_index[i] < 0]
        if nameless:
            raise InputError(f"frame {nameless[0]!r} names no pose index (expected a stem like 000012)")
        idx = est.pose_index[use]
        dist = poses.distance_m()
        return Association(
            use, poses.R_0_i[idx], poses.positions_m[idx], dist[idx], idx.astype(np.float64), mode, 0.0, 0
        )
    t = estimate_times(est, times_s, mode)[use] + time_offset_s
    timeless = ~np.isfinite(t)
    if timeless.any():  # not "outside the poses' time range": it has no time at all
        raise InputError(
            f"frame {est.frames[use[timeless][0]]!r} has no time: no t_s in its record and no pose index in its "
            f"name ({int(timeless.sum())} such frame(s))"
        )
    R_q, inside = interpolate_rotations(times_s, poses.R_0_i, t)
    use, t, R_q = use[inside], t[inside], R_q[inside]
    pos = interpolate_positions(times_s, poses.positions_m, t)
    dist = np.interp(t, times_s, poses.distance_m())
    x = t if mode == "time" else est.pose_index[use].astype(np.float64)
    return Association(use, R_q, pos, dist, x, mode, float(time_offset_s), int((~inside).sum()))


# ------------------------------------------------------------------------------------------ time offset
@dataclass(frozen=True)
class TimeOffsetFit:
    """The time offset that best explains the estimates (seconds added to their times).

    Attributes
    ----------
    offset_s : the fitted offset.
    grid_s, cost : (G,) float64 the searched offsets and the robust cost (sum of Huber losses) at each.
    n_frames : frames that stay inside the poses' time range over the whole search.
    """

    offset_s: float
    grid_s: np.ndarray
    cost: np.ndarray
    n_frames: int


def _huber_rho(u: np.ndarray, k: float) -> np.ndarray:
    a = np.abs(u)
    return np.where(a <= k, 0.5 * u**2, k * a - 0.5 * k**2)


def fit_time_offset(
    est: AttitudeEstimates,
    poses: Poses,
    times_s: np.ndarray,
    max_offset_s: float,
    mode: str = "index",
    config: FitConfig = FitConfig(),
    step_s: float | None = None,
    centre_s: float = 0.0,
    times_name: str = "times.txt",
) -> TimeOffsetFit:
    """Search the time offset in ``centre_s +- max_offset_s`` that minimises the robust residual cost.

    At each offset the mount is re-fitted (with the estimates' stds where ``config.use_std``) and the cost is the
    sum of Huber losses of the pitch and roll residuals, scaled by the residual spread at ``centre_s`` (a fixed
    scale keeps costs comparable). A grid over the whole range, its ends included (spacing at most the step;
    default step: a fifth of the median frame interval), then a bounded scalar search in the best cell.
    Only frames inside the poses' time range for every offset take part. ``centre_s`` is a known offset (the
    caller's fixed one); the result is the whole offset, centre included.
    """
    if times_s is None:
        raise InputError("fitting a time offset needs the poses' times.txt (--times FILE)")
    if not (math.isfinite(max_offset_s) and max_offset_s > 0):
        raise InputError(f"the time offset search range must be > 0 s, got {max_offset_s}")
    check_times(poses, times_s, times_name)
    dt = float(np.median(np.diff(times_s))) if len(times_s) > 1 else 0.1
    step = step_s or max(dt / 5.0, 1e-4)
    t_own = estimate_times(est, times_s, mode)
    rows = np.flatnonzero(est.valid & np.isfinite(t_own))
    t = t_own[rows]
    rows = rows[(t + centre_s - max_offset_s >= times_s[0]) & (t + centre_s + max_offset_s <= times_s[-1])]
    if rows.size < 3:
        wide = max_offset_s >= times_s[-1] - times_s[0]
        raise InputError(
            "fitting a time offset needs at least 3 valid frames inside the poses' times at every offset within "
            f"+-{max_offset_s:g} s, got {rows.size}" + (" (the range is as long as the drive)" if wide else "")
        )
    P, Rr = est.pitch_rad, est.roll_rad

    def residual_at(offset: float):
        a = associate(est, poses, times_s, mode, offset, rows=rows)
        f = fit_mount(a.R_0_i, P[a.rows], Rr[a.rows], config, est.pitch_std_rad[a.rows], est.roll_std_rad[a.rows])
        return residuals(a.R_0_i, P[a.rows], Rr[a.rows], f.pitch_rad, f.roll_rad)

    rp0, rr0 = residual_at(centre_s)
    sp, sr = max(_mad_scale(rp0), MIN_SCALE_RAD), max(_mad_scale(rr0), MIN_SCALE_RAD)

    def cost(offset: float) -> float:
        rp, rr = residual_at(offset)
        return float(np.sum(_huber_rho(rp / sp, config.huber_k)) + np.sum(_huber_rho(rr / sr, config.huber_k)))

    # both ends and at least one point between (a range under one step searched nothing: only 0)
    n_steps = max(int(math.ceil(max_offset_s / step - 1e-9)), 1)
    grid = centre_s + np.linspace(-max_offset_s, max_offset_s, 2 * n_steps + 1)
    costs = np.array([cost(g) for g in grid])
    k = int(np.argmin(costs))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = float(grid[k])
    if hi > lo:
        res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": step / 100})
        if res.fun <= costs[k]:
            best = float(res.x)
    return TimeOffsetFit(best, grid, costs, int(rows.size))
