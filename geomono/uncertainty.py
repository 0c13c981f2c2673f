"""Calibration of an estimator's reported standard deviations against its measured errors.

An estimator's own uncertainty (the classical one's from the inlier geometry, the learned one's from
its Laplace-scale heads) describes only part of its error: the classical covariance ignores model
error (segments that are not quite Manhattan, lens distortion), the learned one is fitted on its
training scenes. Fusion and the Kalman gate need honest variances, so each method's standard
deviation is mapped through a two-parameter model fitted on separate calibration data::

    std_calibrated = sqrt((scale * std) ** 2 + floor ** 2)

``scale`` corrects the reported spread, ``floor`` adds the error the estimator does not see. The
fit (:func:`fit_std_model`) maximises the Gaussian likelihood of the errors, robustly: errors beyond
``trim_sigma`` calibrated standard deviations are left out and the fit repeated, so that a few
gross failures (which the gate is there to catch) do not inflate every variance.

A calibrated Gaussian has ``median(|error| / std) = 0.674`` (:data:`GAUSSIAN_MEDIAN_ABS_Z`), the check
the benchmarks print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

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
        """The calibrated standard deviation, radians (None stays None)."""
        if std_rad is None or not math.isfinite(std_rad):
            return None
        return math.hypot(self.scale * float(std_rad), self.floor_rad)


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


def _nll(params: np.ndarray, err: np.ndarray, std: np.ndarray) -> float:
    scale, floor = np.exp(params)
    var = (scale * std) ** 2 + floor**2
    return float(0.5 * np.sum(np.log(var) + err**2 / var))


def fit_std_model(err_rad, std_rad, trim_sigma: float = 5.0, iterations: int = 5) -> StdModel:
    """Fit ``scale`` and ``floor`` to errors and the standard deviations reported with them.

    Parameters
    ----------
    err_rad : (N,) float errors (estimate minus truth), radians; non-finite entries are ignored.
    std_rad : (N,) float the estimator's standard deviations for them, radians (> 0).
    trim_sigma : errors beyond this many calibrated standard deviations are left out of the next fit.
    iterations : rounds of fit-and-trim.

    Returns
    -------
    StdModel
        The maximum-likelihood (Gaussian) model on the kept errors.

    Raises
    ------
    ValueError
        With fewer than 5 usable pairs.
    """
    err = np.asarray(err_rad, dtype=np.float64).ravel()
    std = np.asarray(std_rad, dtype=np.float64).ravel()
    ok = np.isfinite(err) & np.isfinite(std) & (std > 0)
    err, std = err[ok], std[ok]
    if err.size < 5:
        raise ValueError(f"fit_std_model needs at least 5 error/std pairs, got {err.size}")
    keep = np.ones(err.size, dtype=bool)
    # Start: a scale that makes the median |z| Gaussian, and a floor of a tenth of the median error.
    z_med = float(np.median(np.abs(err) / std))
    x0 = np.log([max(z_med / GAUSSIAN_MEDIAN_ABS_Z, 1e-3), max(0.1 * float(np.median(np.abs(err))), 1e-6)])
    model = StdModel()
    for _ in range(iterations):
        res = minimize(_nll, x0, args=(err[keep], std[keep]), method="Nelder-Mead", options={"xatol": 1e-6})
        scale, floor = (float(v) for v in np.exp(res.x))
        model = StdModel(scale, floor)
        cal = np.hypot(scale * std, floor)
        new_keep = np.abs(err) <= trim_sigma * cal
        if np.array_equal(new_keep, keep) or new_keep.sum() < 5:
            break
        keep, x0 = new_keep, res.x
    return model


def median_abs_z(err_rad, std_rad) -> float:
    """``median(|err| / std)`` over the finite pairs (0.674 for calibrated Gaussian errors); NaN if none."""
    err = np.asarray(err_rad, dtype=np.float64).ravel()
    std = np.asarray(std_rad, dtype=np.float64).ravel()
    ok = np.isfinite(err) & np.isfinite(std) & (std > 0)
    return float(np.median(np.abs(err[ok]) / std[ok])) if ok.any() else float("nan")


#: Per-method calibrations used by the fusion (:func:`geomono.compare.fuse_frame`, ``geomono run
#: --method fused``), fitted by ``python bench/std_calibration.py`` (a 200-frame synthetic folder, seed
#: 4242, pitch and roll ~ N(0, 1 deg), used for nothing else). The learned entry belongs to the shipped
#: ``detector/weights/attitude_net.pt``: refit it whenever those weights change.
DEFAULT_CALIBRATIONS: dict[str, StdCalibration] = {
    "classical": StdCalibration(pitch=StdModel(4.357, math.radians(0.0439)), roll=StdModel(0.9682, 0.0)),
    "learned": StdCalibration(
        pitch=StdModel(0.6698, math.radians(0.1464)), roll=StdModel(0.7765, math.radians(0.3791))
    ),
}
