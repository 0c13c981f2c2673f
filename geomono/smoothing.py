"""Temporal smoothing of per-frame pitch and roll: a Kalman filter (filterpy) with variable time steps.

Model, per angle (pitch and roll, independent of each other), state ``x = [offset, fast, fast_rate]``:

- ``offset`` (rad): the slow mounting attitude of the camera, a random walk of spectral density
  ``offset_drift_rad ** 2`` per second;
- ``fast`` (rad) and ``fast_rate`` (rad/s): suspension motion, a damped spring driven by white noise,
  ``fast'' = -w^2 fast - 2 zeta w fast' + noise``, whose stationary standard deviation is ``fast_std_rad``;
- measurement ``z = offset + fast`` (the single-frame estimate, rad) with the estimator's own standard
  deviation as measurement noise.

The continuous model is discretised exactly for each time step (closed-form transition; process
noise as ``P_inf - F P_inf F^T`` of the stationary covariance), so frames may come at any times.
A Mahalanobis gate rejects (and counts) measurements that disagree with the prediction; an invalid
frame is a predict-only step (``update(None)`` is an ordinary case); a gap longer than ``max_gap_s``
re-initialises the filter (and an angle not accepted for that long, while the other one is, loses its estimate
until it is measured again), and a measurement that fails the gate after a run of ``max_consecutive_rejects``
rejections of its angle re-initialises that angle. Each angle is gated on its own (they are independent in the
model). A (re)start takes its measurement once, from a diffuse offset: the angle starts with the measurement's
own variance (:func:`_start_angle`). Times must be finite; a measurement's standard deviation must be None (the
default), positive or infinite (no information: that angle counts as not measured).

A true fast change (a suspension bump faster than the model expects, e.g. 2.8 deg in one frame at
10 fps) fails the gate exactly like an outlier does; from one frame the two cannot be told apart. The
confirmation rule (``confirm_probability``) looks at the next one. With each rejected measurement the
state keeps that angle's alternative: "a bump kicked the suspension's rate at some time in this frame's
interval" (the prediction with a rate kick at a uniform unknown time allowed, :func:`kick_covariance`, updated
with the rejected value). Where that hypothesis is more likely than an outlier already from this one frame
(posterior odds with a Poisson bump rate against an outlier probability, :func:`bump_log_odds`), the filter takes
it at once (status ``bump``) and keeps the track it left for the next measurement to return to. A real bump goes
on moving the angle as the spring dictates, so the next measurement lands where the alternative predicts it; an
outlier is followed by a good value (back at the old prediction) or by another wild value that does not
continue the motion. When the next measurement of that angle fits the alternative (chi-square, 1 dof,
``confirm_probability``) far better than the track (``confirm_likelihood_ratio``; whether or not it passes
the gate), the alternative becomes that angle's state, updated with it
(status ``confirm``), and the old track is kept for one measurement in case the bump was wrong;
otherwise the measurement is rejected and, if a kick of the allowed size (``kick_std_rad_s``) can
explain its jump, becomes the new alternative (after a bump taken at once, a measurement that fits neither it nor
the track it left is rejected and the filter goes back to that track: ``drop``). A lasting
jump that then stands still (a moved camera) is not a bump: the run of rejections
(``max_consecutive_rejects``) restarts it, as before. The other way round, a wrong value that the
gate lets through (its reported std too small: a surprise, but inside the gate) moves the track, and
the next, correct, measurement may then fail the gate: so an accepted measurement farther than the
``confirm_probability`` quantile from the prediction keeps the track it left (the prediction) as the
alternative, and a next measurement that fits that track in the same way takes the filter back to it
(``confirm``, counted as ``reverted``), as if the surprising frame had had no measurement.

The filter exists twice: :class:`AttitudeSmoother` (state in filterpy ``KalmanFilter`` objects) and the
pure functions :func:`initial_state`, :func:`predict` and :func:`update` (filterpy's functional
``predict``/``update`` on an immutable :class:`SmootherState`). Both give the same numbers; a test checks it.
Angles in radians, times in seconds, ``R_cam_level = Rz(roll) @ Rx(pitch)`` (``CONVENTIONS.md``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from filterpy.kalman import KalmanFilter, rts_smoother
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from scipy.special import chdtri

ANGLES = ("pitch", "roll")
#: Measurement matrix of one angle: z = offset + fast.
H_ANGLE = np.array([[1.0, 1.0, 0.0]])


@dataclass(frozen=True)
class SmootherConfig:
    """Parameters of the attitude Kalman filter (radians, seconds, hertz).

    Attributes
    ----------
    fast_freq_hz : natural frequency of the suspension's pitch/roll motion. Passenger cars' sprung
        masses ride at about 1-1.5 Hz (T. D. Gillespie, Fundamentals of Vehicle Dynamics, SAE 1992, ch. 6).
    fast_damping : damping ratio zeta of that motion (dimensionless).
    fast_std_rad : stationary standard deviation of the fast (suspension) part.
    offset_drift_rad : random-walk density of the mounting offset, rad / sqrt(s).
    init_offset_std_rad : prior standard deviation of the offset of an angle a (re)start does not measure (a
        measured one starts from its measurement, with that measurement's own variance).
    default_meas_std_rad : measurement standard deviation when the estimate carries none.
    min_meas_std_rad : floor on the measurement standard deviation.
    gate_probability : an angle's measurement whose squared Mahalanobis distance to the prediction exceeds
        the chi-square quantile of this probability with one degree of freedom is rejected; each observed
        angle is gated on its own.
    max_gap_s : with no accepted measurement for longer than this, the filter starts again; with none of one
        angle for longer than this (the other angle still accepted), that angle has no estimate until its next
        measurement, which starts it afresh.
    max_consecutive_rejects : after this many rejections in a row of one angle, its next measurement that also
        fails the gate re-initialises that angle (one that passes the gate is an ordinary update).
    confirm_probability : float or None
        The confirmation rule. When the gate rejects an angle, the filter also keeps that angle's state
        under the alternative "a bump kicked the suspension's rate since the angle's last measurement" (the
        prediction with a rate kick of std ``kick_std_rad_s`` at an unknown time allowed, updated with the rejected
        measurement; where already that one frame favours a bump, see ``bump_rate_hz``, it is taken at once). When
        the next measurement of that angle lies within the chi-square quantile (1 dof) of this probability
        of that alternative's prediction and fits it much better than the filter's own track
        (``confirm_likelihood_ratio``), the two frames tell the story of one bump: the alternative
        becomes the angle's state, updated with the new measurement (status ``confirm``), and the track
        it left is kept for one more measurement in turn: if that one fits the old track in the same way,
        the filter goes back to it (also ``confirm``, counted as ``reverted``). Two wild values that do not
        continue one motion (an isolated outlier, two disagreeing ones, or, at 30 fps, a jump that then
        stands still) are rejected. The same quantile marks an accepted measurement as a surprise: the
        prediction it moved the track from is kept as the alternative (origin ``update``), and a next
        measurement that fits it in the same way returns the filter there (``confirm``, ``reverted``).
        None turns the rule off (every measurement failing the gate is rejected, every one passing it
        taken, the behaviour before the rule existed).
    confirm_likelihood_ratio : the next measurement switches to the alternative only when the alternative
        explains it at least this many times better (ratio of Gaussian likelihoods) than the filter's own
        track. This also applies when the gate accepted that measurement: a fast change whose first frame
        was rejected but whose second frame the widened gate let through is then still recognised (its
        first frame can be revised, :func:`smooth_offline`).
    kick_std_rad_s : standard deviation of the sudden rate change that hypothesis allows, rad/s (4 times
        the model's own stationary rate spread ``2 pi fast_freq_hz fast_std_rad`` = 7.5 deg/s by default).
        A rejected jump larger than a kick of this size can explain in one frame (chi-square at
        ``confirm_probability``) leaves no hypothesis: at 30 fps, 30 deg/s and 0.99 that is about 1.3 deg,
        at 10 fps about 3.2 deg, for a precise measurement (2.5 and 5 deg before session 37's kick times).
        Chosen by measurement (``bench/smoothing.py``, BENCHMARKS.md): 50 deg/s and more let pairs of outliers
        confirm each other on the simulated drives. The kick comes at an unknown time in the interval since the
        angle's last measurement (:func:`kick_covariance`).
    bump_rate_hz : how often, per second, a bump kicks the suspension (a Poisson rate): the prior of the
        hypothesis "a bump" when the gate rejects an angle. Against it stands "an outlier", of prior
        ``outlier_probability`` and a density uniform over ``+-outlier_range_rad`` around the prediction. When
        the kick hypothesis explains the rejected value (as above) and its posterior odds over an outlier are
        at least 1 (:func:`bump_log_odds`), the angle takes that hypothesis at once, updated with the value
        (action and status ``bump``, counted in ``counts()["bumps"]``), and keeps the track it left for the
        next measurement to return to (``confirm``, ``reverted``). So a precise estimator's hard bump is followed
        from its first frame where a one-frame hypothesis test favours it; where it does not, the next frame
        can still confirm it as before. 0 turns this off. 0.25 per second is the bump rate of
        ``geomono synth --sequence``'s drives; with ``outlier_probability`` 0.01 it was chosen on
        ``bench/smoothing.py``'s simulations and those drives (only their ratio matters much), not on real data.
    outlier_probability : prior probability that a frame's value of an angle is wrong beyond its std (in (0, 1)).
    outlier_range_rad : half-width of the uniform density of such wrong values around the prediction, rad.
    """

    fast_freq_hz: float = 1.2
    fast_damping: float = 0.5
    fast_std_rad: float = math.radians(1.0)
    offset_drift_rad: float = math.radians(0.02)
    init_offset_std_rad: float = math.radians(5.0)
    default_meas_std_rad: float = math.radians(1.0)
    min_meas_std_rad: float = math.radians(0.05)
    gate_probability: float = 0.99999  # 4.4 sigma: a true bump seen by a precise estimator passes
    max_gap_s: float = 2.0
    max_consecutive_rejects: int = 10
    confirm_probability: float | None = 0.99  # chosen by bench/smoothing.py (BENCHMARKS.md)
    confirm_likelihood_ratio: float = 100.0
    kick_std_rad_s: float = math.radians(30.0)  # 4x the stationary rate spread; chosen by bench/smoothing.py
    bump_rate_hz: float = 0.25
    outlier_probability: float = 0.01  # chosen by bench/smoothing.py (BENCHMARKS.md, session 37)
    outlier_range_rad: float = math.radians(15.0)

    def __post_init__(self) -> None:
        for name in (
            "fast_freq_hz",
            "fast_damping",
            "fast_std_rad",
            "init_offset_std_rad",
            "default_meas_std_rad",
            "min_meas_std_rad",
            "kick_std_rad_s",
            "max_gap_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SmootherConfig.{name} must be finite and > 0, got {value}")
        # past these a std says nothing of an angle, a frequency is no motion a video samples, and the covariances
        # overflowed (--smooth-fast-std-deg 1e200 ended in an OverflowError traceback)
        for name in ("fast_std_rad", "init_offset_std_rad", "default_meas_std_rad", "min_meas_std_rad"):
            value = getattr(self, name)
            if value > NO_INFORMATION_STD_RAD:
                raise ValueError(
                    f"SmootherConfig.{name} must be at most pi (180 degrees), got {math.degrees(value):g} deg"
                )
        if self.fast_freq_hz > MAX_FAST_FREQ_HZ:
            raise ValueError(
                f"SmootherConfig.fast_freq_hz must be at most {MAX_FAST_FREQ_HZ:g} Hz, got {self.fast_freq_hz}"
            )
        if not (math.isfinite(self.bump_rate_hz) and self.bump_rate_hz >= 0):
            raise ValueError(f"SmootherConfig.bump_rate_hz must be finite and >= 0, got {self.bump_rate_hz}")
        if not 0.0 < self.outlier_probability < 1.0:
            raise ValueError(f"SmootherConfig.outlier_probability must be in (0, 1), got {self.outlier_probability}")
        if not (math.isfinite(self.outlier_range_rad) and 0.0 < self.outlier_range_rad <= NO_INFORMATION_STD_RAD):
            raise ValueError(f"SmootherConfig.outlier_range_rad must be in (0, pi], got {self.outlier_range_rad}")
        if not (math.isfinite(self.offset_drift_rad) and self.offset_drift_rad >= 0):
            raise ValueError(f"SmootherConfig.offset_drift_rad must be finite and >= 0, got {self.offset_drift_rad}")
        if not (isinstance(self.max_consecutive_rejects, int) and self.max_consecutive_rejects >= 1):
            raise ValueError(
                f"SmootherConfig.max_consecutive_rejects must be an integer >= 1, got {self.max_consecutive_rejects}"
            )
        if not self.fast_damping < 1.0:
            raise ValueError(
                f"SmootherConfig.fast_damping must be < 1 (an under-damped motion), got {self.fast_damping}"
            )
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"SmootherConfig.gate_probability must be in (0, 1), got {self.gate_probability}")
        if not (math.isfinite(self.confirm_likelihood_ratio) and self.confirm_likelihood_ratio >= 1.0):
            raise ValueError(
                f"SmootherConfig.confirm_likelihood_ratio must be finite and >= 1, got {self.confirm_likelihood_ratio}"
            )
        if self.confirm_probability is not None and not 0.0 < self.confirm_probability < 1.0:
            raise ValueError(
                f"SmootherConfig.confirm_probability must be in (0, 1) or None, got {self.confirm_probability}"
            )

    @property
    def omega_rad_s(self) -> float:
        """Natural angular frequency of the fast part, rad/s."""
        return 2.0 * math.pi * self.fast_freq_hz

    def gate_threshold(self, dof: int) -> float:
        """Squared Mahalanobis distance above which a measurement with ``dof`` angles is rejected."""
        return float(chdtri(dof, 1.0 - self.gate_probability))  # chi-square quantile

    def confirm_threshold(self) -> float | None:
        """Squared Mahalanobis distance to the kick hypothesis within which a rejected angle confirms it."""
        if self.confirm_probability is None:
            return None
        return float(chdtri(1, 1.0 - self.confirm_probability))


@lru_cache(maxsize=256)
def _discrete_model_cached(dt_s: float, config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    w, zeta = config.omega_rad_s, config.fast_damping
    sigma, wd = zeta * w, w * math.sqrt(1.0 - zeta * zeta)
    # Transition of the under-damped oscillator x'' = -w^2 x - 2 zeta w x': F = expm(A dt) in closed form.
    e, c, s = math.exp(-sigma * dt_s), math.cos(wd * dt_s), math.sin(wd * dt_s)
    F = np.eye(3)
    F[1:, 1:] = e * np.array([[c + sigma / wd * s, s / wd], [-w * w / wd * s, c - sigma / wd * s]])
    # Process noise, exact for a stable linear system: Q(dt) = P_inf - F P_inf F^T, where P_inf is the
    # stationary covariance (fast: var x = fast_std^2, var x' = w^2 fast_std^2, uncorrelated, for white
    # acceleration noise of density 4 zeta w^3 fast_std^2; e.g. Bar-Shalom, Li & Kirubarajan 2001, sec. 1.4)
    # and the offset is a random walk, Q = drift^2 dt.
    P_inf = np.diag([config.fast_std_rad**2, (w * config.fast_std_rad) ** 2])
    Fb = F[1:, 1:]
    Q = np.zeros((3, 3))
    Q[0, 0] = config.offset_drift_rad**2 * dt_s
    Q[1:, 1:] = P_inf - Fb @ P_inf @ Fb.T
    Q = 0.5 * (Q + Q.T)
    F.setflags(write=False)
    Q.setflags(write=False)
    return F, Q


def discrete_model(dt_s: float, config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` (3, 3) and process noise ``Q`` (3, 3) of one angle over ``dt_s`` seconds (read-only)."""
    return _discrete_model_cached(float(dt_s), config)


def initial_covariance(config: SmootherConfig) -> np.ndarray:
    """(3, 3) prior covariance of one angle's ``[offset, fast, fast_rate]`` at (re-)initialisation."""
    return np.diag(
        [config.init_offset_std_rad**2, config.fast_std_rad**2, (config.omega_rad_s * config.fast_std_rad) ** 2]
    )


#: A measurement std wider than this says nothing of the angle (half a turn), radians: not observed.
NO_INFORMATION_STD_RAD = math.pi
#: The highest natural frequency of the fast motion a configuration may give, Hz (a thousand-frame-a-second video's).
MAX_FAST_FREQ_HZ = 1000.0


def measurement_noise(std_rad: float | None, config: SmootherConfig) -> float:
    """Measurement variance, rad^2, from an estimator's finite standard deviation (None -> the default).

    Floored at ``config.min_meas_std_rad``. A std over ``NO_INFORMATION_STD_RAD`` never gets here:
    :class:`Measurement` counts that angle as not measured.
    """
    std = config.default_meas_std_rad if std_rad is None else float(std_rad)
    return max(std, config.min_meas_std_rad) ** 2


def kick_direction(dt_s: float, config: SmootherConfig) -> np.ndarray:
    """(3,) change of ``[offset, fast, fast_rate]`` after ``dt_s`` seconds per rad/s of rate kicked at the start.

    The third column of the transition ``F(dt_s)``: a sudden change of the suspension's rate (a bump)
    moves the angle only through the dynamics, by about ``kick * dt`` in the first frame, and goes on
    moving it (less the spring's pull) in the next.
    """
    F, _ = discrete_model(dt_s, config)
    return F[:, 2].copy()


#: The kick times :func:`kick_covariance` averages over: the midpoints of this many equal parts of the interval.
KICK_TIME_POINTS = 8


@lru_cache(maxsize=256)
def _kick_covariance_cached(dt_s: float, config: SmootherConfig) -> np.ndarray:
    C = np.zeros((3, 3))
    for j in range(KICK_TIME_POINTS):
        g = kick_direction(dt_s * (1.0 - (j + 0.5) / KICK_TIME_POINTS), config)  # the time left after the kick
        C += np.outer(g, g)
    C *= config.kick_std_rad_s**2 / KICK_TIME_POINTS
    C.setflags(write=False)
    return C


def kick_covariance(dt_s: float, config: SmootherConfig) -> np.ndarray:
    """(3, 3) covariance that a rate kick at an unknown time in the last ``dt_s`` seconds adds to the state (read-only).

    A kick ``k`` (std ``config.kick_std_rad_s``) at ``tau`` seconds after the previous frame changes
    ``[offset, fast, fast_rate]`` by ``k`` times :func:`kick_direction` of the time left, ``dt_s - tau``. With
    ``tau`` uniform over the interval (a bump does not wait for a frame) the covariance is ``kick_std^2`` times
    the mean of ``g g^T`` over ``tau``: one Gaussian for every kick time (moment-matched), the mean over
    :data:`KICK_TIME_POINTS` midpoints. (Until session 37 the kick was put just after the previous frame, rank
    one along ``kick_direction(dt_s)``: a hard bump that came late between two frames, the angle moved little
    by the frame but still falling fast, was then taken for a slow one and its next frame rejected too.)
    """
    return _kick_covariance_cached(float(dt_s), config)


def bump_log_odds(innovation_rad: float, var_rad2: float, dt_s: float, config: SmootherConfig) -> float:
    """Log posterior odds of "a bump in the last ``dt_s``" over "an outlier" for one angle the gate rejected.

    ``innovation_rad``: the measurement minus the prediction; ``var_rad2``: its variance with no kick (the
    prediction's and the measurement's). A bump (Poisson, ``config.bump_rate_hz``; the measurement good)
    explains the innovation as a Gaussian of that variance plus the kick's (:func:`kick_covariance`); an
    outlier (``config.outlier_probability``, no bump) as a density uniform over ``+-config.outlier_range_rad``
    (``inf`` beyond it). ``-inf`` when ``bump_rate_hz`` is 0 or ``dt_s`` is not positive.
    """
    p_bump = -math.expm1(-config.bump_rate_hz * dt_s)
    if not p_bump > 0:
        return -math.inf
    if abs(innovation_rad) > config.outlier_range_rad:  # no outlier lands there
        return math.inf
    s = var_rad2 + float(H_ANGLE[0] @ kick_covariance(dt_s, config) @ H_ANGLE[0])
    log_bump = math.log(p_bump) + math.log1p(-config.outlier_probability)
    log_bump += -0.5 * innovation_rad * innovation_rad / s - 0.5 * math.log(2.0 * math.pi * s)
    log_outlier = math.log(config.outlier_probability) + math.log1p(-p_bump) - math.log(2.0 * config.outlier_range_rad)
    return log_bump - log_outlier


def kick_hypothesis(
    x_pred: np.ndarray, P_pred: np.ndarray, dt_s: float, value_rad: float, var_rad2: float, config: SmootherConfig
) -> tuple[np.ndarray, np.ndarray]:
    """One angle's state under "a bump kicked the rate in the last ``dt_s``", given its measurement.

    The prediction ``x_pred`` (3,), ``P_pred`` (3, 3) with the covariance of a rate kick of standard
    deviation ``config.kick_std_rad_s`` at an unknown time in the interval added (:func:`kick_covariance`),
    updated with the measurement (filterpy's functional ``update``). Under this hypothesis the measurement that
    the gate rejected is explained by the kick; the next measurement tests it.
    """
    P = P_pred + kick_covariance(dt_s, config)
    return kf_update(x_pred, P, np.array([value_rad]), np.array([[var_rad2]]), H_ANGLE)


@dataclass(frozen=True, eq=False)
class Alternative:
    """One angle's state under the hypothesis the gate did not take, kept one measurement for the next to test.

    Attributes
    ----------
    t_s : float
        Time of ``x`` and ``P``, seconds.
    x : (3,) float64
        ``[offset, fast, fast_rate]`` of the angle under the hypothesis, rad and rad/s.
    P : (3, 3) float64
        Its covariance.
    origin : str
        ``kick``: a measurement was rejected and a bump of the allowed size explains it
        (:func:`kick_hypothesis`); ``track``: the filter's own track, left when a kick was confirmed;
        ``update``: the prediction before an accepted but surprising measurement moved the track;
        ``bump``: the filter's own track, left when a rejected measurement was taken at once as a bump (a next
        measurement that fits neither returns to it, ``drop``) (the origins in :data:`RETURN_ORIGINS` are
        tracks left: taking one again is counted as ``reverted``).
    """

    t_s: float
    x: np.ndarray
    P: np.ndarray
    origin: str


def alternative_prediction(
    alt: Alternative, t_s: float, config: SmootherConfig
) -> tuple[np.ndarray, np.ndarray] | None:
    """``alt`` propagated to ``t_s`` (filterpy's functional ``predict``); None if ``t_s`` is earlier.

    At its own time ``alt`` is its own prediction: a second measurement of that time (``compare.fuse_sequence``'s
    second input) tests it, as its docstring says (it was never tested, and that measurement dropped it).
    """
    dt = float(t_s) - alt.t_s
    if dt == 0:
        return alt.x.copy(), alt.P.copy()
    if not dt > 0:
        return None
    F, Q = discrete_model(dt, config)
    return kf_predict(alt.x, alt.P, F, Q)


@dataclass(frozen=True)
class Measurement:
    """One frame's single-frame angles as the filter sees them.

    Attributes
    ----------
    pitch_rad, roll_rad : float or None
        Measured angles, radians; None (or not finite) for an angle the frame did not observe.
    pitch_std_rad, roll_std_rad : float or None
        Their one-sigma uncertainties, radians: None -> ``default_meas_std_rad``; infinite or wider than
        ``NO_INFORMATION_STD_RAD`` -> no information, the angle counts as not observed (1e200 overflowed);
        0 and small values are floored at ``min_meas_std_rad``. NaN and negative values are refused
        (ValueError).
    """

    pitch_rad: float | None = None
    roll_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None

    def __post_init__(self) -> None:
        for a in ANGLES:
            std = getattr(self, f"{a}_std_rad")
            if std is not None and not float(std) >= 0.0:  # NaN fails this too
                raise ValueError(f"Measurement: {a}_std_rad must be None, >= 0 or inf, got {std}")

    @classmethod
    def from_attitude(cls, attitude) -> Measurement | None:
        """From a :class:`~geomono.attitude.Attitude` (None, or nothing observed -> None)."""
        if attitude is None:
            return None
        m = cls(attitude.pitch_rad, attitude.roll_rad, attitude.pitch_std_rad, attitude.roll_std_rad)
        return m if m.observed() else None

    def angle(self, name: str) -> float | None:
        """Measured value of ``pitch`` or ``roll``.

        None when missing, not finite, or of a std over ``NO_INFORMATION_STD_RAD``.
        """
        value, std = getattr(self, f"{name}_rad"), getattr(self, f"{name}_std_rad")
        if value is None or not math.isfinite(value) or (std is not None and std > NO_INFORMATION_STD_RAD):
            return None
        return float(value)

    def std(self, name: str) -> float | None:
        """Standard deviation of ``pitch`` or ``roll``."""
        return getattr(self, f"{name}_std_rad")

    def observed(self) -> tuple[str, ...]:
        """Names of the angles this measurement observes."""
        return tuple(a for a in ANGLES if self.angle(a) is not None)


@dataclass(frozen=True)
class Smoothed:
    """The filter's estimate after one step.

    Attributes
    ----------
    t_s : float
        Time of the step, seconds.
    status : str
        ``uninitialised`` (no estimate yet), ``init`` (started from this measurement), ``reinit``
        (started again after a long gap or a run of rejections), ``confirm`` (an angle fitted the hypothesis
        its previous measurement left far better than the track, within the gate or not: a bump, after a
        rejected measurement, or the track left at such a confirmation or at a surprising accepted measurement; see
        ``SmootherConfig.confirm_probability``), ``bump`` (an angle the gate rejected, taken at once as a bump's
        first frame, :func:`bump_log_odds`; its track is kept for the next measurement to return to),
        ``update`` (measurement accepted), ``rejected`` (every measured angle failed the gate:
        predict-only), ``predict`` (no measurement); and, only from :func:`smooth_offline`, ``revised``
        (the next frame confirmed this frame's alternative, or dropped the bump this frame took, and the
        alternative's estimate replaced the filter's).
        Each angle is gated on its own: a frame with a good pitch and a wild roll updates pitch only
        (status ``update``, ``rejected == ("roll",)``).
    pitch_rad, roll_rad : float or None
        Smoothed angles (offset + fast), radians; None while uninitialised, and for an angle not measured
        since the filter started.
    pitch_std_rad, roll_std_rad : float or None
        Their one-sigma uncertainties, radians.
    pitch_offset_rad, roll_offset_rad : float or None
        The slow mounting-offset components, radians.
    pitch_offset_std_rad, roll_offset_std_rad : float or None
        Their one-sigma uncertainties, radians.
    mahalanobis_sq : float or None
        The sum over the gated angles of each one's squared Mahalanobis distance to the prediction (None
        without gating). Each angle is gated on its own against the one-degree-of-freedom threshold, so an
        accepted frame's sum of two can exceed that threshold.
    rejected : tuple of str
        Angles whose measurement the gate rejected in this step (``("roll",)``: pitch was used, roll not).
    confirmed : tuple of str
        Angles that switched to their alternative in this step (the confirmation rule fired).
    """

    t_s: float
    status: str
    pitch_rad: float | None = None
    roll_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None
    pitch_offset_rad: float | None = None
    roll_offset_rad: float | None = None
    pitch_offset_std_rad: float | None = None
    roll_offset_std_rad: float | None = None
    mahalanobis_sq: float | None = None
    rejected: tuple[str, ...] = ()
    confirmed: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        """True when the filter has an estimate of both angles (one never measured has none)."""
        return self.pitch_rad is not None and self.roll_rad is not None


@dataclass(frozen=True)
class SmootherState:
    """Immutable state of the pure-function filter.

    Attributes
    ----------
    x : (2, 3) float64
        ``[offset, fast, fast_rate]`` of pitch (row 0) and roll (row 1), rad and rad/s.
    P : (2, 3, 3) float64
        Their covariances.
    t_s : float or None
        Time of the last step, seconds (None before the first).
    last_accept_t_s : float or None
        Time of the last accepted measurement.
    angle_measure_t_s : (float or None, float or None)
        Per angle the time of its last measurement, accepted or not (the interval a kick is assumed in starts there).
    angle_accept_t_s : (float or None, float or None)
        Per angle the time of its last accepted measurement (the per-angle gap rule).
    initialised : bool
    consecutive_rejects : (int, int)
        Rejections in a row of pitch and roll.
    alternative : (Alternative or None, Alternative or None)
        Per angle the hypothesis the last measurement of that angle left open (a bump after a rejection,
        or the track left at a confirmation, at a bump taken at once or at a surprising accepted measurement); the
        next measurement of that angle tests it.
    last_dt_s : float
        Length of the last prediction step, seconds (the kick's interval for an angle with no measurement time).
    n_updates, n_rejected, n_rejected_angles, n_predict_only, n_reinit : int
        Counters: frames with an accepted angle, frames wholly rejected (also predict-only steps),
        single angle measurements rejected, predict-only steps, re-initialisations.
    n_confirmed, n_reverted : int
        Angle measurements that confirmed a bump (the kick hypothesis of the previous, rejected, one) and
        that returned to a track left (at such a confirmation, at a bump taken at once, or at a surprising accepted
        measurement).
    n_bumps : int
        Angle measurements the gate rejected but the filter took at once as a bump's first frame (status ``bump``).
    measured : (bool, bool)
        Whether pitch and roll have been measured since the filter (re)started. An angle never measured has
        no estimate (None), not its start value; its first measurement starts it without the gate.
    """

    x: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((2, 3, 3)))
    t_s: float | None = None
    last_accept_t_s: float | None = None
    angle_accept_t_s: tuple[float | None, float | None] = (None, None)
    angle_measure_t_s: tuple[float | None, float | None] = (None, None)
    initialised: bool = False
    consecutive_rejects: tuple[int, int] = (0, 0)
    alternative: tuple[Alternative | None, Alternative | None] = (None, None)
    last_dt_s: float = 0.0
    n_updates: int = 0
    n_rejected: int = 0
    n_rejected_angles: int = 0
    n_predict_only: int = 0
    n_reinit: int = 0
    n_confirmed: int = 0
    n_reverted: int = 0
    n_bumps: int = 0
    measured: tuple[bool, bool] = (False, False)


def initial_state() -> SmootherState:
    """An uninitialised filter."""
    return SmootherState()


def _summary(
    x: np.ndarray,
    P: np.ndarray,
    t_s: float,
    status: str,
    d2: float | None,
    on: bool,
    rejected: tuple = (),
    confirmed: tuple = (),
    measured: tuple[bool, bool] = (True, True),
) -> Smoothed:
    if not on:
        return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2)
    vals = {}
    for i, a in enumerate(ANGLES):
        if not measured[i]:  # never measured since the start: no estimate, not the start value
            continue
        vals[f"{a}_rad"] = float(x[i, 0] + x[i, 1])
        vals[f"{a}_std_rad"] = float(math.sqrt(max((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0], 0.0)))
        vals[f"{a}_offset_rad"] = float(x[i, 0])
        vals[f"{a}_offset_std_rad"] = float(math.sqrt(max(P[i][0, 0], 0.0)))
    return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2, rejected=rejected, confirmed=confirmed, **vals)


def smoothed_of(state: SmootherState, status: str = "predict", d2: float | None = None) -> Smoothed:
    """The estimate that ``state`` holds."""
    t_s = state.t_s if state.t_s is not None else 0.0
    return _summary(state.x, state.P, t_s, status, d2, state.initialised, measured=state.measured)


def _checked_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f"smoothing: a frame's time must be finite, got {t_s}")
    return t


def _fresh_angles(
    measured: tuple[bool, bool], accept_t_s: tuple, t_s: float, config: SmootherConfig
) -> tuple[bool, bool]:
    """``measured`` less the angles with no accepted measurement for longer than ``config.max_gap_s``."""
    return tuple(bool(m and (a is None or t_s - a <= config.max_gap_s)) for m, a in zip(measured, accept_t_s))


def _forget(values: tuple, keep: tuple[bool, bool], empty) -> tuple:
    """``values`` per angle with ``empty`` where ``keep`` is False."""
    return tuple(v if k else empty for v, k in zip(values, keep))


def predict(state: SmootherState, t_s: float, config: SmootherConfig) -> SmootherState:
    """Propagate the state to time ``t_s`` (filterpy's functional ``predict``); a pure function.

    An uninitialised filter only records the time. A step back in time or a gap longer than
    ``config.max_gap_s`` since the last accepted measurement leaves the filter uninitialised; an angle with
    no accepted measurement for that long loses its estimate (its next measurement starts it). A time that
    is not finite is a ValueError.
    """
    t_s = _checked_time(t_s)
    if not state.initialised:
        return replace(state, t_s=t_s)
    dt = t_s - state.t_s
    if dt < 0 or t_s - state.last_accept_t_s > config.max_gap_s:
        return replace(
            state,
            t_s=t_s,
            initialised=False,
            consecutive_rejects=(0, 0),
            alternative=(None, None),
            measured=(False, False),
            angle_accept_t_s=(None, None),
            angle_measure_t_s=(None, None),
        )
    fresh = _fresh_angles(state.measured, state.angle_accept_t_s, t_s, config)
    if fresh != state.measured:
        state = replace(
            state,
            measured=fresh,
            consecutive_rejects=_forget(state.consecutive_rejects, fresh, 0),
            alternative=_forget(state.alternative, fresh, None),
        )
    if dt == 0:
        return state
    F, Q = discrete_model(dt, config)
    x = np.empty_like(state.x)
    P = np.empty_like(state.P)
    for i in range(len(ANGLES)):
        xi, Pi = kf_predict(state.x[i], state.P[i], F, Q)
        x[i], P[i] = xi, Pi
    return replace(state, x=x, P=P, t_s=t_s, last_dt_s=dt)


#: The actions of :class:`_Plan` that use the angle's measurement, and those of them that start the angle afresh.
USED_ACTIONS = ("update", "restart", "first", "confirm", "bump")
#: The actions that reject the angle's measurement (``drop`` also returns to the track a bump left).
REJECT_ACTIONS = ("reject", "drop")
START_ACTIONS = ("restart", "first")
#: The origins of an :class:`Alternative` that is a track the filter left (taking it again is a return, ``reverted``).
RETURN_ORIGINS = ("track", "update", "bump")


@dataclass(frozen=True)
class _Plan:
    """What one update does, decided from the prediction (shared by the class and the functions).

    ``start``: (re)start the whole filter from the measurement; ``actions``: per angle ``update``,
    ``restart`` (that angle alone, after a run of rejections), ``first`` (that angle's first measurement
    since the start: started from it, no gate), ``confirm`` (it fits the kept alternative far better than
    the track, within the gate or not: ``switch[i]`` is that alternative predicted to now, to be updated),
    ``bump`` (rejected by the gate but more likely a bump than an outlier, :func:`bump_log_odds`: ``switch[i]``
    is the prediction with :func:`kick_covariance` added, to be updated), ``drop`` (rejected after a bump that it does
    not continue: ``switch[i]`` is the track the bump left, predicted to now, not updated), ``reject`` or ``none``
    (not measured);
    ``alternative``: the state's ``alternative`` after this update.
    """

    start: bool
    actions: tuple[str, str]
    status: str
    d2: float | None
    alternative: tuple = (None, None)
    switch: tuple = (None, None)
    origins: tuple = (None, None)

    @property
    def rejected(self) -> tuple[str, ...]:
        return tuple(a for a, act in zip(ANGLES, self.actions) if act in REJECT_ACTIONS)

    @property
    def confirmed(self) -> tuple[str, ...]:
        return tuple(a for a, act in zip(ANGLES, self.actions) if act == "confirm")

    def measured_after(self, measured: tuple[bool, bool]) -> tuple[bool, bool]:
        """Which angles have been measured after this update (a start forgets the earlier ones)."""
        before = (False, False) if self.start else measured
        return tuple(bool(m or act in USED_ACTIONS) for m, act in zip(before, self.actions))

    def measured_at_after(self, measure_t_s: tuple, t_s: float) -> tuple:
        """Per angle the time of its last measurement, accepted or not, after this update."""
        before = (None, None) if self.start else measure_t_s
        return tuple(b if act == "none" else t_s for b, act in zip(before, self.actions))

    def accepted_after(self, accept_t_s: tuple, t_s: float) -> tuple:
        """Per angle the time of its last accepted measurement after this update."""
        before = (None, None) if self.start else accept_t_s
        return tuple(t_s if act in USED_ACTIONS else a for a, act in zip(before, self.actions))

    def counters(
        self,
        n_updates,
        n_rejected,
        n_rejected_angles,
        n_predict_only,
        n_reinit,
        n_confirmed,
        n_reverted,
        n_bumps,
        consecutive,
    ):
        """The counters after this update."""
        used = self.status != "rejected"
        consec = tuple(
            c + 1 if act in REJECT_ACTIONS else (0 if act in USED_ACTIONS else c)
            for c, act in zip(consecutive, self.actions)
        )
        return {
            "n_updates": n_updates + used,
            "n_rejected": n_rejected + (not used),
            "n_rejected_angles": n_rejected_angles + len(self.rejected),
            "n_predict_only": n_predict_only + (not used),
            "n_reinit": n_reinit + (self.status == "reinit"),
            "n_confirmed": n_confirmed + sum(o == "kick" for o in self.origins),
            "n_reverted": n_reverted + sum(o in RETURN_ORIGINS for o in self.origins),
            "n_bumps": n_bumps + sum(act == "bump" for act in self.actions),
            "consecutive_rejects": consec,
        }


def _plan(
    x: np.ndarray,
    P: np.ndarray,
    m: Measurement,
    t_s: float,
    initialised: bool,
    consecutive: tuple[int, int],
    alternative: tuple,
    last_dt_s: float,
    had_history: bool,
    config: SmootherConfig,
    measured: tuple[bool, bool] = (True, True),
    accept_t_s: tuple = (None, None),
    measure_t_s: tuple = (None, None),
) -> _Plan:
    """Gate each measured angle on its own squared Mahalanobis distance (chi-square, 1 dof).

    Before the gate, an angle whose previous measurement left an alternative is tested against it
    (confirmation rule, ``config.confirm_probability`` and ``confirm_likelihood_ratio``); an angle the
    gate rejects leaves a kick hypothesis when a bump of the allowed size explains its jump, or is taken at once as
    a bump (:func:`bump_log_odds`), or, after a bump that it does not continue, returns to the track (``drop``).
    """
    names = m.observed()
    if not initialised:
        actions = tuple("first" if a in names else "none" for a in ANGLES)
        return _Plan(True, actions, "reinit" if had_history else "init", None)
    actions, d2_sum, gated = [], 0.0, False
    alt_out, switch, origins = list(alternative), [None, None], [None, None]
    threshold = config.gate_threshold(1)
    confirm_threshold = config.confirm_threshold()
    for i, a in enumerate(ANGLES):
        if a not in names:
            actions.append("none")
            continue
        alt_out[i] = None  # an alternative lives until the next measurement of its angle
        if not measured[i]:  # nothing to gate against: the start value of an unmeasured angle is no estimate
            # an angle accepted before but not for max_gap_s (the per-angle gap rule) starts again: a restart,
            # reported and counted as the one after a run of rejections is (it read as an ordinary update)
            actions.append("first" if accept_t_s[i] is None else "restart")
            continue
        z, R = m.angle(a), measurement_noise(m.std(a), config)
        y = z - float(x[i, 0] + x[i, 1])
        s_i = float((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0]) + R
        d2 = y * y / s_i
        d2_sum += d2
        gated = True
        if consecutive[i] >= config.max_consecutive_rejects and d2 > threshold:
            actions.append("restart")  # a lasting jump (a moved camera): start that angle from here
            continue
        pred = None
        if confirm_threshold is not None and alternative[i] is not None:
            pred = alternative_prediction(alternative[i], t_s, config)
        if pred is not None:
            ya = z - float(pred[0][0] + pred[0][1])
            s_a = float((H_ANGLE @ pred[1] @ H_ANGLE.T)[0, 0]) + R
            d2a = ya * ya / s_a
            # Gaussian log-likelihood ratio of the alternative against the track
            log_lr = 0.5 * (d2 - d2a) + 0.5 * math.log(s_i / s_a)
            if d2a <= confirm_threshold and log_lr >= math.log(config.confirm_likelihood_ratio):
                actions.append("confirm")
                switch[i], origins[i] = pred, alternative[i].origin
                if alternative[i].origin == "kick":  # the track left behind, in case the next frame returns to it
                    alt_out[i] = Alternative(t_s, x[i].copy(), P[i].copy(), "track")
                continue
        if d2 <= threshold:
            actions.append("update")
            if confirm_threshold is not None and d2 > confirm_threshold:
                # a surprising value the gate let through moves the track: keep the track it left, in case
                # the next measurement returns to it (an outlier the estimator's std did not flag)
                alt_out[i] = Alternative(t_s, x[i].copy(), P[i].copy(), "update")
            continue
        actions.append("reject")
        if confirm_threshold is None:
            continue
        if pred is not None and alternative[i].origin == "bump":
            # the bump taken at this angle's last measurement is not continued by this one, which fits neither it
            # nor the track it left: the bump was more likely an outlier after all, so go back to that track
            actions[-1] = "drop"
            switch[i], origins[i] = pred, "bump"
            continue
        # keep a kick hypothesis when a bump of the allowed size explains the jump; the kick came after this
        # angle's last measurement (not merely after the last prediction step: a frame without an estimate
        # shortened that interval, and a second measurement of the same time was allowed a kick of its own)
        kick_dt = t_s - measure_t_s[i] if measure_t_s[i] is not None else last_dt_s
        K = kick_covariance(kick_dt, config)
        if y * y / (s_i + float(H_ANGLE[0] @ K @ H_ANGLE[0])) > confirm_threshold:
            continue
        if bump_log_odds(y, s_i, kick_dt, config) >= 0.0:
            # more likely a bump than an outlier: take the kick hypothesis now, keep the track to return to
            actions[-1] = "bump"
            switch[i] = (x[i].copy(), P[i] + K)
            alt_out[i] = Alternative(t_s, x[i].copy(), P[i].copy(), "bump")
            continue
        alt_out[i] = Alternative(t_s, *kick_hypothesis(x[i], P[i], kick_dt, z, R, config), "kick")
    if "restart" in actions:
        status = "reinit"
    elif "confirm" in actions:
        status = "confirm"
    elif "bump" in actions:
        status = "bump"
    elif "update" in actions or "first" in actions:
        status = "update"
    else:
        status = "rejected"
    return _Plan(
        False, tuple(actions), status, d2_sum if gated else None, tuple(alt_out), tuple(switch), tuple(origins)
    )


def _start_angle(value: float | None, std_rad: float | None, config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """One angle started at a measurement: the posterior of a diffuse offset and the fast part's prior given it.

    The measurement ``z = offset + fast + e`` (variance ``R``, :func:`measurement_noise`) with the fast part and
    its rate at rest, ``N(0, Pf)``: offset = ``z - fast - e``, so ``x = [z, 0, 0]`` and the offset's variance is
    ``Pf[0, 0] + R``, its covariance with the fast part ``-Pf[0, :]``; the angle (offset + fast) then has the
    measurement's own variance ``R``. The measurement enters once: a start at ``z`` with the
    ``init_offset_std_rad`` prior, then an update by ``z``, counted it twice (a first estimate of std 60 deg gave
    5.1 deg, and ten precise measurements 30 deg away were rejected). An unmeasured angle (``value`` None)
    gets ``x = 0`` and :func:`initial_covariance`.
    """
    if value is None:
        return np.zeros(3), initial_covariance(config)
    Pf = initial_covariance(config)[1:, 1:]
    P = np.zeros((3, 3))
    P[0, 0] = Pf[0, 0] + measurement_noise(std_rad, config)
    P[0, 1:] = P[1:, 0] = -Pf[0, :]
    P[1:, 1:] = Pf
    return np.array([float(value), 0.0, 0.0]), P


def _unstarted(config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """The state a (re)start begins from: every angle at 0 with :func:`initial_covariance`.

    Its measured angles then start from the measurement (:func:`_start_angle`, the ``first`` actions).
    """
    return np.zeros((2, 3)), np.stack([initial_covariance(config)] * 2)


def update(
    state: SmootherState, measurement: Measurement | None, config: SmootherConfig
) -> tuple[SmootherState, Smoothed]:
    """Fuse one frame's measurement (None: predict-only) into a state already predicted to its time.

    A pure function; returns the new state and the estimate it holds. The first measurement (and
    one after a long gap) starts the filter; otherwise each measured angle passes the Mahalanobis
    gate or is rejected and counted, an angle that fits the alternative its previous measurement left (a kick
    hypothesis after a rejection, or a track left) far better than the track takes that alternative as its
    state (``confirm``, within the gate or not), and an angle rejected
    ``max_consecutive_rejects`` times in a row starts again from its next measurement that fails the gate.
    Without an earlier :func:`predict` the time is 0.
    """
    t_s = state.t_s if state.t_s is not None else 0.0
    if measurement is None or not measurement.observed():
        if not state.initialised:
            return state, _summary(state.x, state.P, t_s, "uninitialised", None, False)
        new = replace(state, n_predict_only=state.n_predict_only + 1)
        return new, _summary(new.x, new.P, t_s, "predict", None, True, measured=state.measured)
    plan = _plan(
        state.x,
        state.P,
        measurement,
        t_s,
        state.initialised,
        state.consecutive_rejects,
        state.alternative,
        state.last_dt_s,
        bool(state.n_updates or state.n_rejected),
        config,
        state.measured,
        state.angle_accept_t_s,
        state.angle_measure_t_s,
    )
    counters = plan.counters(
        state.n_updates,
        state.n_rejected,
        state.n_rejected_angles,
        state.n_predict_only,
        state.n_reinit,
        state.n_confirmed,
        state.n_reverted,
        state.n_bumps,
        state.consecutive_rejects,
    )
    if plan.start:
        x, P = _unstarted(config)
    else:
        x, P = state.x.copy(), state.P.copy()
    for i, (a, act) in enumerate(zip(ANGLES, plan.actions)):
        if act in ("confirm", "bump", "drop"):
            # the alternative predicted to now, or the kick's prediction; updated below unless dropped
            x[i], P[i] = plan.switch[i]
        if act in START_ACTIONS:  # started from the measurement, which entered then
            x[i], P[i] = _start_angle(measurement.angle(a), measurement.std(a), config)
        elif act in USED_ACTIONS:
            R = np.array([[measurement_noise(measurement.std(a), config)]])
            xi, Pi = kf_update(x[i], P[i], np.array([measurement.angle(a)]), R, H_ANGLE)
            x[i], P[i] = xi, Pi
    used = plan.status != "rejected"
    measured = plan.measured_after(state.measured)
    new = replace(
        state,
        x=x,
        P=P,
        t_s=t_s,
        initialised=True,
        last_accept_t_s=t_s if used else state.last_accept_t_s,
        angle_accept_t_s=plan.accepted_after(state.angle_accept_t_s, t_s),
        angle_measure_t_s=plan.measured_at_after(state.angle_measure_t_s, t_s),
        alternative=plan.alternative,
        measured=measured,
        **counters,
    )
    return new, _summary(x, P, t_s, plan.status, plan.d2, True, plan.rejected, plan.confirmed, measured)


def step(
    state: SmootherState, t_s: float, measurement: Measurement | None, config: SmootherConfig
) -> tuple[SmootherState, Smoothed]:
    """:func:`predict` to ``t_s`` then :func:`update`; a pure function."""
    return update(predict(state, t_s, config), measurement, config)


def smooth_offline(
    times_s: Sequence[float], measurements: Sequence[Measurement | None], config: SmootherConfig | None = None
) -> list[Smoothed]:
    """A whole sequence through the filter with a one-frame look-ahead (offline use; pure).

    The causal filter's estimates (:func:`step`), except where a frame's measurement of an angle
    confirmed the alternative left by that angle's previous measurement, or dropped a bump that measurement
    took (status ``bump``, not continued): the frame of that previous measurement then gets the alternative's
    estimate of that angle, smoothed with the confirming measurement (one Rauch-Tung-Striebel step,
    :func:`_smoothed_back`; its status becomes ``revised`` and the angle leaves its ``rejected``). So the first
    frame of a confirmed bump, which the causal filter rejected, follows the bump; a bump taken at once that the
    next frame undid or dropped is put back on the old track; when the next frame reverts a wrongly confirmed pair
    of wild values, both frames of the pair are put back on the old track; and the frame of a surprising value
    that the next frame undid is estimated from its neighbours alone. A frame's estimate thus depends on
    the next frame's measurement (one frame of delay if run live).

    Parameters
    ----------
    times_s : (N,) frame times, seconds.
    measurements : N measurements (None for a frame without one).
    """
    config = config or SmootherConfig()
    times_s, measurements = list(times_s), list(measurements)
    if len(times_s) != len(measurements):  # zip cut the longer one off without a word
        raise ValueError(f"smooth_offline: {len(times_s)} times for {len(measurements)} measurements")
    state = initial_state()
    outs: list[Smoothed] = []
    causal: list[Smoothed] = []
    last_index: list[int | None] = [None, None]
    # per angle the last revision from a kick: (revised frame, the confirming frame)
    revision: list[tuple[int, int] | None] = [None, None]
    for k, (t_s, m) in enumerate(zip(times_s, measurements)):
        before = predict(state, t_s, config)
        state, out = update(before, m, config)
        outs.append(out)
        causal.append(out)
        for i, a in enumerate(ANGLES):
            j, alt = last_index[i], before.alternative[i]
            # a confirmation, or a bump the next measurement did not continue (dropped: back to the track it left)
            dropped = alt is not None and alt.origin == "bump" and a in out.rejected
            if (a not in out.confirmed and not dropped) or j is None or alt is None:
                continue
            xs, Ps = _smoothed_back(alt, state.t_s, state.x[i], state.P[i], config)
            std = math.sqrt(max(float((H_ANGLE @ Ps @ H_ANGLE.T)[0, 0]), 0.0))
            offset = (float(xs[0]), math.sqrt(max(float(Ps[0, 0]), 0.0)))
            outs[j] = _with_angle(outs[j], a, float(xs[0] + xs[1]), std, offset, "revised")
            if alt.origin == "kick":
                revision[i] = (j, k)
            elif revision[i] is not None and revision[i][1] == j:
                # the confirmed bump was wrong: its first frame goes back to the causal estimate too
                r = revision[i][0]
                c = causal[r]
                value, std = getattr(c, f"{a}_rad"), getattr(c, f"{a}_std_rad")
                offset = (getattr(c, f"{a}_offset_rad"), getattr(c, f"{a}_offset_std_rad"))
                outs[r] = _with_angle(outs[r], a, value, std, offset, c.status, a in c.rejected)
                revision[i] = None
        if m is not None:
            for i, a in enumerate(ANGLES):
                if m.angle(a) is not None:
                    last_index[i] = k
    return outs


def _smoothed_back(
    alt: Alternative, t_s: float, x: np.ndarray, P: np.ndarray, config: SmootherConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The state ``alt`` of one angle at its own time given the next measurement too (one RTS smoother step).

    ``x`` (3,), ``P`` (3, 3): that angle's filtered state at ``t_s`` on the track continuing ``alt`` (``alt``
    propagated to ``t_s`` and updated with the measurement that confirmed it). filterpy's ``rts_smoother`` over
    the two (Rauch, Tung & Striebel 1965): ``alt`` alone is the track's state before that measurement, a mere
    prediction where ``alt`` is a track left behind.
    """
    F, Q = discrete_model(t_s - alt.t_s, config)
    xs, Ps, _, _ = rts_smoother(np.stack([alt.x, x]), np.stack([alt.P, P]), [F, F], [Q, Q])
    return xs[0], Ps[0]


def _with_angle(
    out: Smoothed, a: str, value: float, std: float, offset: tuple, status: str, rejected: bool = False
) -> Smoothed:
    """``out`` with angle ``a``'s estimate and ``offset`` (its value, std) replaced, ``a`` in or out of ``rejected``."""
    rej = tuple(r for r in out.rejected if r != a) + ((a,) if rejected else ())
    fields = {f"{a}_rad": value, f"{a}_std_rad": std, f"{a}_offset_rad": offset[0], f"{a}_offset_std_rad": offset[1]}
    return replace(out, status=status, rejected=rej, **fields)


class AttitudeSmoother:
    """The attitude Kalman filter as an object (two filterpy ``KalmanFilter``, one per angle).

    Parameters
    ----------
    config : SmootherConfig

    Examples
    --------
    >>> s = AttitudeSmoother()
    >>> out = s.step(0.0, Measurement(0.01, -0.02, 0.002, 0.002))
    >>> out.status
    'init'
    >>> s.step(0.04, None).status  # a frame with no estimate
    'predict'
    """

    def __init__(self, config: SmootherConfig | None = None) -> None:
        self.config = config or SmootherConfig()
        self._kfs = [KalmanFilter(dim_x=3, dim_z=1) for _ in ANGLES]
        for kf in self._kfs:
            kf.H = H_ANGLE.copy()
        self.t_s: float | None = None
        self.last_accept_t_s: float | None = None
        self.angle_accept_t_s: tuple[float | None, float | None] = (None, None)
        self.angle_measure_t_s: tuple[float | None, float | None] = (None, None)
        self.initialised = False
        self.consecutive_rejects = (0, 0)
        self.alternative: tuple[Alternative | None, Alternative | None] = (None, None)
        self.last_dt_s = 0.0
        self.n_updates = 0
        self.n_rejected = 0
        self.n_rejected_angles = 0
        self.n_predict_only = 0
        self.n_reinit = 0
        self.n_confirmed = 0
        self.n_reverted = 0
        self.n_bumps = 0
        self.measured = (False, False)

    @property
    def x(self) -> np.ndarray:
        """(2, 3) state ``[offset, fast, fast_rate]`` of pitch and roll."""
        return np.stack([kf.x[:, 0] for kf in self._kfs])

    @property
    def P(self) -> np.ndarray:
        """(2, 3, 3) covariances."""
        return np.stack([kf.P for kf in self._kfs])

    def predict(self, t_s: float) -> None:
        """Propagate to time ``t_s``; see :func:`predict`."""
        t_s = _checked_time(t_s)
        if self.initialised:
            dt = t_s - self.t_s
            if dt < 0 or t_s - self.last_accept_t_s > self.config.max_gap_s:
                self.initialised = False
                self.consecutive_rejects = (0, 0)
                self.alternative = (None, None)
                self.measured = (False, False)
                self.angle_accept_t_s = (None, None)
                self.angle_measure_t_s = (None, None)
                dt = 0.0
            fresh = _fresh_angles(self.measured, self.angle_accept_t_s, t_s, self.config)
            if fresh != self.measured:
                self.measured = fresh
                self.consecutive_rejects = _forget(self.consecutive_rejects, fresh, 0)
                self.alternative = _forget(self.alternative, fresh, None)
            if dt > 0:
                F, Q = discrete_model(dt, self.config)
                for kf in self._kfs:
                    kf.predict(F=F, Q=Q)
                self.last_dt_s = dt
        self.t_s = t_s

    def update(self, measurement: Measurement | None) -> Smoothed:
        """Fuse a measurement (None: predict-only) at the current time; see :func:`update`."""
        cfg = self.config
        t_s = self.t_s if self.t_s is not None else 0.0
        if measurement is None or not measurement.observed():
            if not self.initialised:
                return _summary(self.x, self.P, t_s, "uninitialised", None, False)
            self.n_predict_only += 1
            return _summary(self.x, self.P, t_s, "predict", None, True, measured=self.measured)
        plan = _plan(
            self.x,
            self.P,
            measurement,
            t_s,
            self.initialised,
            self.consecutive_rejects,
            self.alternative,
            self.last_dt_s,
            bool(self.n_updates or self.n_rejected),
            cfg,
            self.measured,
            self.angle_accept_t_s,
            self.angle_measure_t_s,
        )
        counters = plan.counters(
            self.n_updates,
            self.n_rejected,
            self.n_rejected_angles,
            self.n_predict_only,
            self.n_reinit,
            self.n_confirmed,
            self.n_reverted,
            self.n_bumps,
            self.consecutive_rejects,
        )
        if plan.start:
            x0, P0 = _unstarted(cfg)
            for i, kf in enumerate(self._kfs):
                kf.x = x0[i].reshape(3, 1).copy()
                kf.P = P0[i].copy()
        for i, (a, kf, act) in enumerate(zip(ANGLES, self._kfs, plan.actions)):
            # the kept alternative, propagated here by this filter; updated below unless dropped
            if act in ("confirm", "drop"):
                kept = self.alternative[i]
                kf.x, kf.P = kept.x.reshape(3, 1).copy(), kept.P.copy()
                F, Q = discrete_model(t_s - kept.t_s, cfg)
                kf.predict(F=F, Q=Q)
            if act == "bump":  # the prediction with the kick's covariance, updated below
                kf.P = plan.switch[i][1].copy()
            if act in START_ACTIONS:  # started from the measurement, which entered then
                xa, Pa = _start_angle(measurement.angle(a), measurement.std(a), cfg)
                kf.x, kf.P = xa.reshape(3, 1), Pa
            elif act in USED_ACTIONS:
                kf.update(
                    np.array([[measurement.angle(a)]]), R=np.array([[measurement_noise(measurement.std(a), cfg)]])
                )
        for name, value in counters.items():
            setattr(self, name, value)
        self.alternative = plan.alternative
        self.t_s = t_s
        self.initialised = True
        self.angle_accept_t_s = plan.accepted_after(self.angle_accept_t_s, t_s)
        self.angle_measure_t_s = plan.measured_at_after(self.angle_measure_t_s, t_s)
        self.measured = plan.measured_after(self.measured)
        if plan.status != "rejected":
            self.last_accept_t_s = t_s
        return _summary(self.x, self.P, t_s, plan.status, plan.d2, True, plan.rejected, plan.confirmed, self.measured)

    def step(self, t_s: float, measurement: Measurement | None) -> Smoothed:
        """:meth:`predict` to ``t_s`` then :meth:`update`."""
        self.predict(t_s)
        return self.update(measurement)

    def counts(self) -> dict[str, int]:
        """Counters of the steps so far.

        ``updates`` frames used, ``rejected`` frames wholly rejected, ``rejected_angles`` angle measurements
        rejected, ``predict_only`` steps that only predicted (frames without a measurement and frames wholly
        rejected), ``reinit`` restarts (of the filter or of one angle), ``confirmed`` angle measurements
        that confirmed a bump (the confirmation rule fired), ``reverted`` those that returned to a track
        left at a confirmation (the confirmed bump was wrong), at a bump taken at once (returned to, or dropped
        for, when the next measurement does not continue it) or at a surprising accepted measurement (that
        one was wrong), ``bumps`` angle measurements the gate rejected but the filter took at once as a
        bump's first frame (:func:`bump_log_odds`).
        """
        return {
            "updates": self.n_updates,
            "rejected": self.n_rejected,
            "rejected_angles": self.n_rejected_angles,
            "predict_only": self.n_predict_only,
            "reinit": self.n_reinit,
            "confirmed": self.n_confirmed,
            "reverted": self.n_reverted,
            "bumps": self.n_bumps,
        }
