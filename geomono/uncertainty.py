"""Calibration of an estimator's reported standard deviations against its measured errors.

An estimator's own uncertainty (the classical one's from the inlier geometry, the learned one's from
its Laplace-scale heads) describes only part of its error: the classical covariance ignores model
error (segments that are not quite Manhattan, lens distortion), the learned one is fitted on its
training scenes. Fusion and the Kalman gate need honest variances, so each method's standard
deviation is mapped through a two-parameter model fitted on separate calibration data::

    std_calibrated = sqrt((scale * std) ** 2 + floor ** 2)

``scale`` corrects the reported spread, ``floor`` adds the error the estimator does not see. The
fit (:func:`fit_std_model`) makes the quartiles and the median of ``|error| / std_calibrated`` those of
a Gaussian: the body of the error distribution is calibrated, and a few gross failures (which the
gate is there to catch) do not inflate every variance.

A calibrated Gaussian has ``median(|error| / std) = 0.674`` (:data:`GAUSSIAN_MEDIAN_ABS_Z`), the check
the benchmarks print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize
from scipy.stats import norm

#: median of |z| for a standard normal z.
GAUSSIAN_MEDIAN_ABS_Z = 0.6744897501960817


@dataclass(frozen=True)
class StdModel:
    """``std_calibrated = sqrt((scale * std)^2 + floor_rad^2)`` for one angle of one estimator.

    Attributes
    ----------
    scale : float
        Multiplies the reported standard deviation (dimensionless, > 0).
    floor_rad : float
        Error the estimator does not report, radians (>= 0).
    """

    scale: float = 1.0
    floor_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"StdModel.scale must be finite and > 0, got {self.scale}")
        if not (math.isfinite(self.floor_rad) and self.floor_rad >= 0):
            raise ValueError(f"StdModel.floor_rad must be finite and >= 0, got {self.floor_rad}")

    def apply(self, std_rad: float | None) -> float | None:
        """The calibrated standard deviation, radians.

        None and NaN give None; an infinite one (no information) stays infinite.
        """
        if std_rad is None or math.isnan(std_rad):
            return None
        if math.isinf(std_rad):
            return math.inf
        return math.hypot(self.scale * float(std_rad), self.floor_rad)

    def apply_array(self, std_rad) -> np.ndarray:
        """The calibrated standard deviations of an array of them, radians (NaN stays NaN)."""
        return np.hypot(self.scale * np.asarray(std_rad, dtype=np.float64), self.floor_rad)


@dataclass(frozen=True)
class StdCalibration:
    """One estimator's :class:`StdModel` for pitch and for roll."""

    pitch: StdModel = StdModel()
    roll: StdModel = StdModel()

    def apply(self, attitude):
        """``attitude`` (:class:`geomono.attitude.Attitude`) with calibrated standard deviations."""
        return replace(
            attitude,
            pitch_std_rad=self.pitch.apply(attitude.pitch_std_rad),
            roll_std_rad=self.roll.apply(attitude.roll_std_rad),
        )


#: Quantiles of |z| that the fit matches over all errors: the body of the distribution, not its tails.
FIT_QUANTILES = (0.25, 0.5, 0.75)
#: The errors are also split into this many groups by reported std, each held to a median |z| of 0.674,
#: which is what tells a scale (|z| the same at every std) from a floor (|z| larger where std is small).
FIT_STD_GROUPS = 4


def _quantile_misfit(params: np.ndarray, err: np.ndarray, std: np.ndarray, groups: list, targets: np.ndarray) -> float:
    scale, floor = np.exp(params)
    z = np.abs(err) / np.hypot(scale * std, floor)
    r = np.log(np.maximum(np.quantile(z, FIT_QUANTILES), 1e-12) / targets)
    g = np.log(np.maximum([np.median(z[idx]) for idx in groups], 1e-12) / GAUSSIAN_MEDIAN_ABS_Z)
    return float(np.sum(r**2) + np.sum(g**2))


def _finite_pairs(err_rad, std_rad) -> tuple[np.ndarray, np.ndarray]:
    """The (error, std) pairs with a finite error and a finite, positive std, as flat float64 arrays."""
    err = np.asarray(err_rad, dtype=np.float64).ravel()
    std = np.asarray(std_rad, dtype=np.float64).ravel()
    ok = np.isfinite(err) & np.isfinite(std) & (std > 0)
    return err[ok], std[ok]


def fit_std_model(err_rad, std_rad) -> StdModel:
    """Fit ``scale`` and ``floor`` to errors and the standard deviations reported with them.

    The model is chosen so that the quartiles and the median of ``|error| / std_calibrated`` are those of
    a standard normal's absolute value (0.319, 0.674, 1.150), over all errors and (the median) within each
    of :data:`FIT_STD_GROUPS` groups of similar reported std: calibrated in the body of the distribution.
    The tails are left out on purpose: gross failures are the gate's business, and a likelihood fit that
    also has to cover them inflates every variance (on the classical estimator's calibration folder a
    Gaussian maximum-likelihood fit left the median |z| at 0.42).

    Parameters
    ----------
    err_rad : (N,) float errors (estimate minus truth), radians; non-finite entries are ignored.
    std_rad : (N,) float the estimator's standard deviations for them, radians (> 0).

    Returns
    -------
    StdModel

    Raises
    ------
    ValueError
        With fewer than 5 usable pairs.
    """
    err, std = _finite_pairs(err_rad, std_rad)
    if err.size < 5:
        raise ValueError(f"fit_std_model needs at least 5 error/std pairs, got {err.size}")
    targets = norm.ppf(0.5 + 0.5 * np.asarray(FIT_QUANTILES))
    groups = [idx for idx in np.array_split(np.argsort(std, kind="stable"), FIT_STD_GROUPS) if idx.size]
    z_med = float(np.median(np.abs(err) / std))
    med_err = max(float(np.median(np.abs(err))), 1e-9)
    best = None
    # Two starts, scale-dominated and floor-dominated, against the misfit's flat directions.
    for x0 in (
        np.log([max(z_med / GAUSSIAN_MEDIAN_ABS_Z, 1e-3), 0.05 * med_err]),
        np.log([max(0.1 * z_med / GAUSSIAN_MEDIAN_ABS_Z, 1e-3), med_err / GAUSSIAN_MEDIAN_ABS_Z]),
    ):
        res = minimize(
            _quantile_misfit,
            x0,
            args=(err, std, groups, targets),
            method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-12},
        )
        if best is None or res.fun < best.fun:
            best = res
    scale, floor = (float(v) for v in np.exp(best.x))
    return StdModel(scale, floor)


def median_abs_z(err_rad, std_rad) -> float:
    """``median(|err| / std)`` over the finite pairs (0.674 for calibrated Gaussian errors); NaN if none."""
    err, std = _finite_pairs(err_rad, std_rad)
    return float(np.median(np.abs(err) / std)) if err.size else float("nan")


#: Per-method calibrations used by the fusion (:func:`geomono.compare.fuse_frame`, ``geomono run
#: --method fused``), fitted by ``python bench/std_calibration.py`` (a 200-frame synthetic folder, seed
#: 4242, pitch and roll ~ N(0, 1 deg), used for nothing else). The learned entry belongs to the shipped
#: ``detector/weights/attitude_net.pt``: refit it whenever those weights change, and the classical entry whenever
#: the estimator does. Fitted again in session 28 on that folder as the current renderer makes it (session 25's
#: near-plane fix changed every synthetic frame; the values before: classical 3.107 / 1.011, learned 0.878 and
#: 0.7705 with a 0.1104-deg floor); the classical entry again in session 32, after the default path's RANSAC
#: restarts (2.674 / 0.973 before), and in session 34, once its stds carried the restarts' spread
#: (``AttitudeConfig.restart_spread``; 2.523 / 1.016 before, both without a floor).
DEFAULT_CALIBRATIONS: dict[str, StdCalibration] = {
    "classical": StdCalibration(pitch=StdModel(1.104, math.radians(0.0409)), roll=StdModel(0.971, 0.0)),
    "learned": StdCalibration(pitch=StdModel(0.9157, 0.0), roll=StdModel(0.4878, math.radians(0.3165))),
}


def calibrations_for(methods, table: dict[str, StdCalibration] | None = None) -> list[StdCalibration | None]:
    """The calibrations of ``methods`` (names) from ``table`` (default :data:`DEFAULT_CALIBRATIONS`), None if absent."""
    table = DEFAULT_CALIBRATIONS if table is None else table
    return [table.get(m) for m in methods]
