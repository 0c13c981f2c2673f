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
re-initialises the filter, and a run of ``max_consecutive_rejects`` rejections of one angle re-initialises
that angle. Each angle is gated on its own (they are independent in the model).

A true fast change (a suspension bump faster than the model expects, e.g. 2.8 deg in one frame at
10 fps) fails the gate exactly like an outlier does; from one frame the two cannot be told apart. The
confirmation rule (``confirm_probability``) looks at the next one: the last rejected measurement of each
angle is kept in the state, and when the next measurement of that angle is rejected too but agrees with
it (their difference within both measurement variances plus what the fast motion can do in the time
between, ``2 fast_std^2 (1 - rho(dt))``), the two rejected frames tell the same story and the change is
taken as real: that angle's fast part (``fast``, ``fast_rate``) is started again from the two measurements
(the offset is kept), and the step's status is ``confirm``. An isolated outlier, or two wild values in a
row that disagree, is still rejected.

The filter exists twice: :class:`AttitudeSmoother` (state in filterpy ``KalmanFilter`` objects) and the
pure functions :func:`initial_state`, :func:`predict` and :func:`update` (filterpy's functional
``predict``/``update`` on an immutable :class:`SmootherState`). Both give the same numbers; a test checks it.
Angles in radians, times in seconds, ``R_cam_level = Rz(roll) @ Rx(pitch)`` (``CONVENTIONS.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from filterpy.kalman import KalmanFilter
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
    init_offset_std_rad : prior standard deviation of the offset at (re-)initialisation.
    default_meas_std_rad : measurement standard deviation when the estimate carries none.
    min_meas_std_rad : floor on the measurement standard deviation.
    gate_probability : a measurement whose squared Mahalanobis distance exceeds the chi-square quantile
        of this probability (degrees of freedom = number of observed angles) is rejected.
    max_gap_s : with no accepted measurement for longer than this, the filter starts again.
    max_consecutive_rejects : this many rejections in a row of one angle re-initialise that angle on its next
        measurement.
    confirm_probability : float or None
        The confirmation rule: a measured angle the gate rejects, whose previous measurement was rejected
        too (at an earlier time, nothing accepted in between), is compared with that previous one; when
        their squared difference over ``R1 + R2 + 2 fast_std^2 (1 - rho(dt))`` (``rho`` the autocorrelation
        of the fast motion over the time between them) is within the chi-square quantile (1 dof) of this
        probability, the change is taken as real and the angle's fast part restarts from both measurements
        (status ``confirm``). None turns the rule off: every measurement failing the gate is rejected (the
        behaviour before the rule existed).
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
    confirm_probability: float | None = 0.999

    def __post_init__(self) -> None:
        for name in ("fast_freq_hz", "fast_damping", "fast_std_rad", "init_offset_std_rad", "min_meas_std_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SmootherConfig.{name} must be finite and > 0, got {value}")
        if not self.fast_damping < 1.0:
            raise ValueError(
                f"SmootherConfig.fast_damping must be < 1 (an under-damped motion), got {self.fast_damping}"
            )
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"SmootherConfig.gate_probability must be in (0, 1), got {self.gate_probability}")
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
        """Squared distance within which two rejected measurements confirm each other (None: rule off)."""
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


def measurement_noise(std_rad: float | None, config: SmootherConfig) -> float:
    """Measurement variance, rad^2, from an estimator's standard deviation (None -> the default)."""
    std = config.default_meas_std_rad if std_rad is None or not math.isfinite(std_rad) else float(std_rad)
    return max(std, config.min_meas_std_rad) ** 2


def change_variance(dt_s: float, config: SmootherConfig) -> float:
    """Variance, rad^2, of the change of one angle over ``dt_s`` seconds under the model.

    For the stationary fast part, ``var(f(t + dt) - f(t)) = 2 fast_std^2 (1 - rho(dt))`` with the
    autocorrelation ``rho(dt) = F[1, 1]`` (the fast-to-fast entry of the transition: the rate is
    uncorrelated with the position at one instant); the offset adds its random walk ``drift^2 dt``.
    """
    F, _ = discrete_model(dt_s, config)
    return 2.0 * config.fast_std_rad**2 * (1.0 - float(F[1, 1])) + config.offset_drift_rad**2 * float(dt_s)


@dataclass(frozen=True)
class Rejected:
    """A measurement of one angle that the gate rejected, kept for the confirmation rule.

    Attributes
    ----------
    value_rad : float
        Measured angle, radians.
    var_rad2 : float
        Its measurement variance, rad^2 (after the floor of :func:`measurement_noise`).
    t_s : float
        Its time, seconds.
    """

    value_rad: float
    var_rad2: float
    t_s: float


def agreement_sq(first: Rejected, second: Rejected, config: SmootherConfig) -> float | None:
    """Squared normalised difference of two rejected measurements of one angle (None: not comparable).

    ``(z2 - z1)^2 / (R1 + R2 + change_variance(t2 - t1))``; two measurements at the same time (e.g. two
    estimators of one frame) or out of order are not compared.
    """
    dt = second.t_s - first.t_s
    if not dt > 0:
        return None
    diff = second.value_rad - first.value_rad
    return diff * diff / (first.var_rad2 + second.var_rad2 + change_variance(dt, config))


def confirmed_start(
    offset_rad: float, offset_var_rad2: float, first: Rejected, second: Rejected, config: SmootherConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``x`` (3,) and ``P`` (3, 3) of one angle whose fast part starts again from two confirmed measurements.

    The offset keeps its mean and variance (its correlations with the old fast part are dropped); the
    fast part starts from its stationary prior at ``first.t_s``, is updated with ``first``, propagated to
    ``second.t_s`` and updated with ``second`` (filterpy's functional ``update``/``predict``). The class
    does the same steps with its ``KalmanFilter``; see :meth:`AttitudeSmoother.update`.
    """
    x, P = _confirmed_prior(offset_rad, offset_var_rad2, config)
    x, P = kf_update(x, P, np.array([first.value_rad]), np.array([[first.var_rad2]]), H_ANGLE)
    F, Q = discrete_model(second.t_s - first.t_s, config)
    x, P = kf_predict(x, P, F, Q)
    x, P = kf_update(x, P, np.array([second.value_rad]), np.array([[second.var_rad2]]), H_ANGLE)
    return x, P


def _confirmed_prior(
    offset_rad: float, offset_var_rad2: float, config: SmootherConfig
) -> tuple[np.ndarray, np.ndarray]:
    x = np.array([offset_rad, 0.0, 0.0])
    P = initial_covariance(config)
    P[0, 0] = offset_var_rad2
    return x, P


@dataclass(frozen=True)
class Measurement:
    """One frame's single-frame angles as the filter sees them.

    Attributes
    ----------
    pitch_rad, roll_rad : float or None
        Measured angles, radians; None for an angle the frame did not observe.
    pitch_std_rad, roll_std_rad : float or None
        Their one-sigma uncertainties, radians (None -> ``default_meas_std_rad``).
    """

    pitch_rad: float | None = None
    roll_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None

    @classmethod
    def from_attitude(cls, attitude) -> Measurement | None:
        """From a :class:`~geomono.attitude.Attitude` (None, or nothing observed -> None)."""
        if attitude is None:
            return None
        m = cls(attitude.pitch_rad, attitude.roll_rad, attitude.pitch_std_rad, attitude.roll_std_rad)
        return m if m.observed() else None

    def angle(self, name: str) -> float | None:
        """Measured value of ``pitch`` or ``roll`` (None when missing or not finite)."""
        value = getattr(self, f"{name}_rad")
        return None if value is None or not math.isfinite(value) else float(value)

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
        (started again after a long gap or a run of rejections), ``confirm`` (an angle failed the gate but
        agreed with its previous, also rejected, measurement: its fast part started again from both, see
        ``SmootherConfig.confirm_probability``), ``update`` (measurement accepted), ``rejected`` (every
        measured angle failed the gate: predict-only), ``predict`` (no measurement).
        Each angle is gated on its own: a frame with a good pitch and a wild roll updates pitch only
        (status ``update``, ``rejected == ("roll",)``).
    pitch_rad, roll_rad : float or None
        Smoothed angles (offset + fast), radians; None while uninitialised.
    pitch_std_rad, roll_std_rad : float or None
        Their one-sigma uncertainties, radians.
    pitch_offset_rad, roll_offset_rad : float or None
        The slow mounting-offset components, radians.
    mahalanobis_sq : float or None
        Squared Mahalanobis distance of the gated angles to the prediction (None without gating).
    rejected : tuple of str
        Angles whose measurement the gate rejected in this step (``("roll",)``: pitch was used, roll not).
    """

    t_s: float
    status: str
    pitch_rad: float | None = None
    roll_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None
    pitch_offset_rad: float | None = None
    roll_offset_rad: float | None = None
    mahalanobis_sq: float | None = None
    rejected: tuple[str, ...] = ()

    @property
    def valid(self) -> bool:
        """True when the filter has an estimate."""
        return self.pitch_rad is not None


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
    initialised : bool
    consecutive_rejects : (int, int)
        Rejections in a row of pitch and roll.
    last_rejected : (Rejected or None, Rejected or None)
        The last measurement of pitch and of roll that the gate rejected, while no later measurement of
        that angle was accepted or rejected (the confirmation rule compares the next one with it).
    n_updates, n_rejected, n_rejected_angles, n_predict_only, n_reinit, n_confirmed : int
        Counters: frames with an accepted angle, frames wholly rejected (also predict-only steps),
        single angle measurements rejected, predict-only steps, re-initialisations, angle measurements
        that confirmed a rejected one (fast part restarted).
    """

    x: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((2, 3, 3)))
    t_s: float | None = None
    last_accept_t_s: float | None = None
    initialised: bool = False
    consecutive_rejects: tuple[int, int] = (0, 0)
    last_rejected: tuple[Rejected | None, Rejected | None] = (None, None)
    n_updates: int = 0
    n_rejected: int = 0
    n_rejected_angles: int = 0
    n_predict_only: int = 0
    n_reinit: int = 0
    n_confirmed: int = 0


def initial_state() -> SmootherState:
    """An uninitialised filter."""
    return SmootherState()


def _summary(
    x: np.ndarray, P: np.ndarray, t_s: float, status: str, d2: float | None, on: bool, rejected: tuple = ()
) -> Smoothed:
    if not on:
        return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2)
    vals = {}
    for i, a in enumerate(ANGLES):
        vals[f"{a}_rad"] = float(x[i, 0] + x[i, 1])
        vals[f"{a}_std_rad"] = float(math.sqrt(max((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0], 0.0)))
        vals[f"{a}_offset_rad"] = float(x[i, 0])
    return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2, rejected=rejected, **vals)


def smoothed_of(state: SmootherState, status: str = "predict", d2: float | None = None) -> Smoothed:
    """The estimate that ``state`` holds."""
    return _summary(state.x, state.P, state.t_s if state.t_s is not None else 0.0, status, d2, state.initialised)


def predict(state: SmootherState, t_s: float, config: SmootherConfig) -> SmootherState:
    """Propagate the state to time ``t_s`` (filterpy's functional ``predict``); a pure function.

    An uninitialised filter only records the time. A step back in time or a gap longer than
    ``config.max_gap_s`` since the last accepted measurement leaves the filter uninitialised.
    """
    t_s = float(t_s)
    if not state.initialised:
        return replace(state, t_s=t_s)
    dt = t_s - state.t_s
    if dt < 0 or t_s - state.last_accept_t_s > config.max_gap_s:
        return replace(state, t_s=t_s, initialised=False, consecutive_rejects=(0, 0), last_rejected=(None, None))
    if dt == 0:
        return state
    F, Q = discrete_model(dt, config)
    x = np.empty_like(state.x)
    P = np.empty_like(state.P)
    for i in range(len(ANGLES)):
        xi, Pi = kf_predict(state.x[i], state.P[i], F, Q)
        x[i], P[i] = xi, Pi
    return replace(state, x=x, P=P, t_s=t_s)


@dataclass(frozen=True)
class _Plan:
    """What one update does, decided from the prediction (shared by the class and the functions).

    ``start``: (re)start the whole filter from the measurement; ``actions``: per angle ``update``,
    ``restart`` (that angle alone, after a run of rejections), ``confirm`` (rejected, but agreeing with
    the previous rejected measurement: the fast part restarts from both), ``reject`` or ``none`` (not
    measured); ``seen``: per angle the measurement as a :class:`Rejected` record (None when not measured).
    """

    start: bool
    actions: tuple[str, str]
    status: str
    d2: float | None
    seen: tuple[Rejected | None, Rejected | None]

    @property
    def rejected(self) -> tuple[str, ...]:
        return tuple(a for a, act in zip(ANGLES, self.actions) if act == "reject")

    def counters(self, n_updates, n_rejected, n_rejected_angles, n_predict_only, n_reinit, n_confirmed, consecutive):
        """The counters after this update."""
        used = self.status != "rejected"
        consec = tuple(
            c + 1 if act == "reject" else (0 if act in ("update", "restart", "confirm") else c)
            for c, act in zip(consecutive, self.actions)
        )
        return {
            "n_updates": n_updates + used,
            "n_rejected": n_rejected + (not used),
            "n_rejected_angles": n_rejected_angles + len(self.rejected),
            "n_predict_only": n_predict_only + (not used),
            "n_reinit": n_reinit + (self.status == "reinit"),
            "n_confirmed": n_confirmed + sum(act == "confirm" for act in self.actions),
            "consecutive_rejects": consec,
        }

    def last_rejected(self, previous: tuple) -> tuple:
        """The state's ``last_rejected`` after this update."""
        if self.start:
            return (None, None)
        return tuple(
            seen if act == "reject" else (prev if act == "none" else None)
            for prev, seen, act in zip(previous, self.seen, self.actions)
        )


def _plan(
    x: np.ndarray,
    P: np.ndarray,
    m: Measurement,
    t_s: float,
    initialised: bool,
    consecutive: tuple[int, int],
    last_rejected: tuple,
    had_history: bool,
    config: SmootherConfig,
) -> _Plan:
    """Gate each measured angle on its own squared Mahalanobis distance (chi-square, 1 dof)."""
    names = m.observed()
    seen = tuple(Rejected(m.angle(a), measurement_noise(m.std(a), config), t_s) if a in names else None for a in ANGLES)
    if not initialised:
        actions = tuple("update" if a in names else "none" for a in ANGLES)
        return _Plan(True, actions, "reinit" if had_history else "init", None, seen)
    actions, d2_sum, gated = [], 0.0, False
    threshold = config.gate_threshold(1)
    confirm_threshold = config.confirm_threshold()
    for i, a in enumerate(ANGLES):
        if a not in names:
            actions.append("none")
        elif consecutive[i] >= config.max_consecutive_rejects:
            actions.append("restart")
        else:
            y = m.angle(a) - float(x[i, 0] + x[i, 1])
            s = float((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0]) + seen[i].var_rad2
            d2 = y * y / s
            d2_sum += d2
            gated = True
            if d2 <= threshold:
                actions.append("update")
                continue
            agree = None
            if confirm_threshold is not None and last_rejected[i] is not None:
                agree = agreement_sq(last_rejected[i], seen[i], config)
            actions.append("confirm" if agree is not None and agree <= confirm_threshold else "reject")
    if "restart" in actions:
        status = "reinit"
    elif "confirm" in actions:
        status = "confirm"
    elif "update" in actions:
        status = "update"
    else:
        status = "rejected"
    return _Plan(False, tuple(actions), status, d2_sum if gated else None, seen)


def _start_angle(value: float | None, config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """One angle started at a measurement: offset = the value (0 when unmeasured), fast part at rest."""
    x = np.zeros(3)
    x[0] = 0.0 if value is None else value
    return x, initial_covariance(config)


def _start(m: Measurement, config: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """State started at a measurement: offset = measured angle (0 for an unobserved one), fast at rest."""
    x = np.zeros((2, 3))
    P = np.stack([initial_covariance(config)] * 2)
    for i, a in enumerate(ANGLES):
        value = m.angle(a)
        x[i, 0] = 0.0 if value is None else value
    return x, P


def update(
    state: SmootherState, measurement: Measurement | None, config: SmootherConfig
) -> tuple[SmootherState, Smoothed]:
    """Fuse one frame's measurement (None: predict-only) into a state already predicted to its time.

    A pure function; returns the new state and the estimate it holds. The first measurement (and
    one after a long gap) starts the filter; otherwise each measured angle passes the Mahalanobis
    gate or is rejected and counted, a rejected angle that agrees with its previous rejected
    measurement restarts its fast part from both (``confirm``), and an angle rejected
    ``max_consecutive_rejects`` times in a row starts again from its next measurement.
    """
    t_s = state.t_s if state.t_s is not None else 0.0
    if measurement is None or not measurement.observed():
        if not state.initialised:
            return state, _summary(state.x, state.P, t_s, "uninitialised", None, False)
        new = replace(state, n_predict_only=state.n_predict_only + 1)
        return new, _summary(new.x, new.P, t_s, "predict", None, True)
    plan = _plan(
        state.x,
        state.P,
        measurement,
        t_s,
        state.initialised,
        state.consecutive_rejects,
        state.last_rejected,
        bool(state.n_updates or state.n_rejected),
        config,
    )
    counters = plan.counters(
        state.n_updates,
        state.n_rejected,
        state.n_rejected_angles,
        state.n_predict_only,
        state.n_reinit,
        state.n_confirmed,
        state.consecutive_rejects,
    )
    if plan.start:
        x, P = _start(measurement, config)
    else:
        x, P = state.x.copy(), state.P.copy()
    for i, (a, act) in enumerate(zip(ANGLES, plan.actions)):
        if act == "confirm":
            x[i], P[i] = confirmed_start(x[i, 0], P[i, 0, 0], state.last_rejected[i], plan.seen[i], config)
            continue
        if act == "restart":
            x[i], P[i] = _start_angle(measurement.angle(a), config)
        if act in ("update", "restart"):
            R = np.array([[measurement_noise(measurement.std(a), config)]])
            xi, Pi = kf_update(x[i], P[i], np.array([measurement.angle(a)]), R, H_ANGLE)
            x[i], P[i] = xi, Pi
    used = plan.status != "rejected"
    new = replace(
        state,
        x=x,
        P=P,
        initialised=True,
        last_accept_t_s=t_s if used else state.last_accept_t_s,
        last_rejected=plan.last_rejected(state.last_rejected),
        **counters,
    )
    return new, _summary(x, P, t_s, plan.status, plan.d2, True, plan.rejected)


def step(
    state: SmootherState, t_s: float, measurement: Measurement | None, config: SmootherConfig
) -> tuple[SmootherState, Smoothed]:
    """:func:`predict` to ``t_s`` then :func:`update`; a pure function."""
    return update(predict(state, t_s, config), measurement, config)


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
        self.initialised = False
        self.consecutive_rejects = (0, 0)
        self.last_rejected: tuple[Rejected | None, Rejected | None] = (None, None)
        self.n_updates = 0
        self.n_rejected = 0
        self.n_rejected_angles = 0
        self.n_predict_only = 0
        self.n_reinit = 0
        self.n_confirmed = 0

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
        t_s = float(t_s)
        if self.initialised:
            dt = t_s - self.t_s
            if dt < 0 or t_s - self.last_accept_t_s > self.config.max_gap_s:
                self.initialised = False
                self.consecutive_rejects = (0, 0)
                self.last_rejected = (None, None)
            elif dt > 0:
                F, Q = discrete_model(dt, self.config)
                for kf in self._kfs:
                    kf.predict(F=F, Q=Q)
        self.t_s = t_s

    def update(self, measurement: Measurement | None) -> Smoothed:
        """Fuse a measurement (None: predict-only) at the current time; see :func:`update`."""
        cfg = self.config
        t_s = self.t_s if self.t_s is not None else 0.0
        if measurement is None or not measurement.observed():
            if not self.initialised:
                return _summary(self.x, self.P, t_s, "uninitialised", None, False)
            self.n_predict_only += 1
            return _summary(self.x, self.P, t_s, "predict", None, True)
        plan = _plan(
            self.x,
            self.P,
            measurement,
            t_s,
            self.initialised,
            self.consecutive_rejects,
            self.last_rejected,
            bool(self.n_updates or self.n_rejected),
            cfg,
        )
        counters = plan.counters(
            self.n_updates,
            self.n_rejected,
            self.n_rejected_angles,
            self.n_predict_only,
            self.n_reinit,
            self.n_confirmed,
            self.consecutive_rejects,
        )
        if plan.start:
            x0, P0 = _start(measurement, cfg)
            for i, kf in enumerate(self._kfs):
                kf.x = x0[i].reshape(3, 1).copy()
                kf.P = P0[i].copy()
        for i, (a, kf, act) in enumerate(zip(ANGLES, self._kfs, plan.actions)):
            if act == "confirm":
                first, second = self.last_rejected[i], plan.seen[i]
                x0, P0 = _confirmed_prior(float(kf.x[0, 0]), float(kf.P[0, 0]), cfg)
                kf.x, kf.P = x0.reshape(3, 1), P0
                kf.update(np.array([[first.value_rad]]), R=np.array([[first.var_rad2]]))
                F, Q = discrete_model(second.t_s - first.t_s, cfg)
                kf.predict(F=F, Q=Q)
                kf.update(np.array([[second.value_rad]]), R=np.array([[second.var_rad2]]))
                continue
            if act == "restart":
                xa, Pa = _start_angle(measurement.angle(a), cfg)
                kf.x, kf.P = xa.reshape(3, 1), Pa
            if act in ("update", "restart"):
                kf.update(
                    np.array([[measurement.angle(a)]]), R=np.array([[measurement_noise(measurement.std(a), cfg)]])
                )
        for name, value in counters.items():
            setattr(self, name, value)
        self.last_rejected = plan.last_rejected(self.last_rejected)
        self.initialised = True
        if plan.status != "rejected":
            self.last_accept_t_s = t_s
        return _summary(self.x, self.P, t_s, plan.status, plan.d2, True, plan.rejected)

    def step(self, t_s: float, measurement: Measurement | None) -> Smoothed:
        """:meth:`predict` to ``t_s`` then :meth:`update`."""
        self.predict(t_s)
        return self.update(measurement)

    def counts(self) -> dict[str, int]:
        """Counters of the steps so far.

        ``updates`` frames used, ``rejected`` frames wholly rejected, ``rejected_angles`` angle measurements
        rejected, ``predict_only`` predict-only steps, ``reinit`` restarts, ``confirmed`` angle measurements
        that confirmed a rejected one (the confirmation rule fired).
        """
        return {
            "updates": self.n_updates,
            "rejected": self.n_rejected,
            "rejected_angles": self.n_rejected_angles,
            "predict_only": self.n_predict_only,
            "reinit": self.n_reinit,
            "confirmed": self.n_confirmed,
        }
