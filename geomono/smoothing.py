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
or a run of ``max_consecutive_rejects`` rejections re-initialises the filter.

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
    max_consecutive_rejects : this many rejections in a row re-initialise the filter on the next one.
    """

    fast_freq_hz: float = 1.2
    fast_damping: float = 0.5
    fast_std_rad: float = math.radians(0.5)
    offset_drift_rad: float = math.radians(0.02)
    init_offset_std_rad: float = math.radians(5.0)
    default_meas_std_rad: float = math.radians(1.0)
    min_meas_std_rad: float = math.radians(0.05)
    gate_probability: float = 0.999
    max_gap_s: float = 2.0
    max_consecutive_rejects: int = 10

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

    @property
    def omega_rad_s(self) -> float:
        """Natural angular frequency of the fast part, rad/s."""
        return 2.0 * math.pi * self.fast_freq_hz

    def gate_threshold(self, dof: int) -> float:
        """Squared Mahalanobis distance above which a measurement with ``dof`` angles is rejected."""
        return float(chdtri(dof, 1.0 - self.gate_probability))  # chi-square quantile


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
        (started again after a long gap or a run of rejections), ``update`` (measurement accepted),
        ``rejected`` (measurement failed the gate: predict-only), ``predict`` (no measurement).
    pitch_rad, roll_rad : float or None
        Smoothed angles (offset + fast), radians; None while uninitialised.
    pitch_std_rad, roll_std_rad : float or None
        Their one-sigma uncertainties, radians.
    pitch_offset_rad, roll_offset_rad : float or None
        The slow mounting-offset components, radians.
    mahalanobis_sq : float or None
        Squared Mahalanobis distance of the measurement to the prediction (None without one).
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
    consecutive_rejects, n_updates, n_rejected, n_predict_only, n_reinit : int
        Counters (rejected measurements are also predict-only steps).
    """

    x: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((2, 3, 3)))
    t_s: float | None = None
    last_accept_t_s: float | None = None
    initialised: bool = False
    consecutive_rejects: int = 0
    n_updates: int = 0
    n_rejected: int = 0
    n_predict_only: int = 0
    n_reinit: int = 0


def initial_state() -> SmootherState:
    """An uninitialised filter."""
    return SmootherState()


def _summary(x: np.ndarray, P: np.ndarray, t_s: float, status: str, d2: float | None, on: bool) -> Smoothed:
    if not on:
        return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2)
    vals = {}
    for i, a in enumerate(ANGLES):
        vals[f"{a}_rad"] = float(x[i, 0] + x[i, 1])
        vals[f"{a}_std_rad"] = float(math.sqrt(max((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0], 0.0)))
        vals[f"{a}_offset_rad"] = float(x[i, 0])
    return Smoothed(t_s=t_s, status=status, mahalanobis_sq=d2, **vals)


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
        return replace(state, t_s=t_s, initialised=False, consecutive_rejects=0)
    if dt == 0:
        return state
    F, Q = discrete_model(dt, config)
    x = np.empty_like(state.x)
    P = np.empty_like(state.P)
    for i in range(len(ANGLES)):
        xi, Pi = kf_predict(state.x[i], state.P[i], F, Q)
        x[i], P[i] = xi, Pi
    return replace(state, x=x, P=P, t_s=t_s)


def _gate(x: np.ndarray, P: np.ndarray, m: Measurement, config: SmootherConfig) -> tuple[float, bool]:
    """Squared Mahalanobis distance of ``m`` to the prediction and whether it passes the gate."""
    d2 = 0.0
    names = m.observed()
    for i, a in enumerate(ANGLES):
        if a in names:
            y = m.angle(a) - float(x[i, 0] + x[i, 1])
            s = float((H_ANGLE @ P[i] @ H_ANGLE.T)[0, 0]) + measurement_noise(m.std(a), config)
            d2 += y * y / s
    return d2, d2 <= config.gate_threshold(len(names))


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
    one after a long gap or ``max_consecutive_rejects`` rejections) starts the filter; others pass
    the Mahalanobis gate or are rejected and counted.
    """
    t_s = state.t_s if state.t_s is not None else 0.0
    if measurement is None or not measurement.observed():
        if not state.initialised:
            return state, _summary(state.x, state.P, t_s, "uninitialised", None, False)
        new = replace(state, n_predict_only=state.n_predict_only + 1)
        return new, _summary(new.x, new.P, t_s, "predict", None, True)
    status = "update"
    if not state.initialised or state.consecutive_rejects >= config.max_consecutive_rejects:
        status = "reinit" if (state.n_updates or state.n_rejected) else "init"
        x, P = _start(measurement, config)
        d2 = None
    else:
        x, P = state.x, state.P
        d2, ok = _gate(x, P, measurement, config)
        if not ok:
            new = replace(
                state,
                consecutive_rejects=state.consecutive_rejects + 1,
                n_rejected=state.n_rejected + 1,
                n_predict_only=state.n_predict_only + 1,
            )
            return new, _summary(new.x, new.P, t_s, "rejected", d2, True)
    x, P = x.copy(), P.copy()
    for i, a in enumerate(ANGLES):
        value = measurement.angle(a)
        if value is None:
            continue
        R = np.array([[measurement_noise(measurement.std(a), config)]])
        xi, Pi = kf_update(x[i], P[i], np.array([value]), R, H_ANGLE)
        x[i], P[i] = xi, Pi
    new = replace(
        state,
        x=x,
        P=P,
        initialised=True,
        last_accept_t_s=t_s,
        consecutive_rejects=0,
        n_updates=state.n_updates + 1,
        n_reinit=state.n_reinit + (status == "reinit"),
    )
    return new, _summary(x, P, t_s, status, d2, True)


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
        self.consecutive_rejects = 0
        self.n_updates = 0
        self.n_rejected = 0
        self.n_predict_only = 0
        self.n_reinit = 0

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
                self.consecutive_rejects = 0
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
        status, d2 = "update", None
        if not self.initialised or self.consecutive_rejects >= cfg.max_consecutive_rejects:
            status = "reinit" if (self.n_updates or self.n_rejected) else "init"
            x0, P0 = _start(measurement, cfg)
            for i, kf in enumerate(self._kfs):
                kf.x = x0[i].reshape(3, 1).copy()
                kf.P = P0[i].copy()
        else:
            d2, ok = _gate(self.x, self.P, measurement, cfg)
            if not ok:
                self.consecutive_rejects += 1
                self.n_rejected += 1
                self.n_predict_only += 1
                return _summary(self.x, self.P, t_s, "rejected", d2, True)
        for a, kf in zip(ANGLES, self._kfs):
            value = measurement.angle(a)
            if value is not None:
                kf.update(np.array([[value]]), R=np.array([[measurement_noise(measurement.std(a), cfg)]]))
        self.initialised = True
        self.last_accept_t_s = t_s
        self.consecutive_rejects = 0
        self.n_updates += 1
        self.n_reinit += status == "reinit"
        return _summary(self.x, self.P, t_s, status, d2, True)

    def step(self, t_s: float, measurement: Measurement | None) -> Smoothed:
        """:meth:`predict` to ``t_s`` then :meth:`update`."""
        self.predict(t_s)
        return self.update(measurement)

    def counts(self) -> dict[str, int]:
        """Counters for reports: accepted updates, rejected outliers, predict-only steps, re-initialisations."""
        return {
            "updates": self.n_updates,
            "rejected": self.n_rejected,
            "predict_only": self.n_predict_only,
            "reinit": self.n_reinit,
        }
