"""Attitude errors: angle differences, the horizon error and its AUC, recovered perturbations.

Horizon error (Barinova et al., ECCV 2010; used for YUD by Lezama et al., CVPR 2014, and Zhai et al.,
CVPR 2016): the largest vertical distance between the estimated and the true horizon inside the
image, divided by the image height. For two lines the vertical gap is linear in ``u``, so its
largest value over the image is at the left or right edge (``u = 0`` or ``u = W - 1``). The score is
the area under the cumulative error curve for errors in ``[0, 0.25]``, divided by 0.25 (1 = perfect).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level, horizon_v_at


def angle_diff_rad(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray | float:
    """``a - b`` wrapped to ``[-pi, pi)``, radians."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    out = (d + np.pi) % (2 * np.pi) - np.pi
    return float(out) if out.ndim == 0 else out


def horizon_error(line_est: np.ndarray | None, line_true: np.ndarray, width: int, height: int) -> float:
    """Largest vertical distance between two horizons inside a ``width x height`` image, over ``height``.

    Parameters
    ----------
    line_est, line_true : (3,) float64 lines in pixels (any scale and sign); ``line_est`` None -> ``inf``.
        A vertical ``line_true`` raises ValueError.

    Returns
    -------
    float, a fraction of the image height (``inf`` for a missing or vertical estimate).
    """
    lt = np.asarray(line_true, dtype=np.float64)
    if lt.shape != (3,) or not np.all(np.isfinite(lt)) or abs(lt[1]) < 1e-12 * math.hypot(lt[0], lt[1]) or lt[1] == 0:
        # a vertical true horizon has no vertical distance to another (the gap was NaN, with numpy's warnings)
        raise ValueError(f"horizon_error: the true horizon must be a finite, non-vertical line, got {lt.tolist()}")
    if line_est is None:
        return math.inf
    le = np.asarray(line_est, dtype=np.float64)
    # the test is on the direction, whatever the scale (a line scaled by 1e-13 read as vertical: inf)
    if not np.all(np.isfinite(le)) or abs(le[1]) < 1e-12 * math.hypot(le[0], le[1]) or le[1] == 0.0:
        return math.inf
    u = np.array([0.0, width - 1.0])
    gap = np.abs(horizon_v_at(le, u) - horizon_v_at(lt, u))
    return float(np.max(gap) / height)


def horizon_auc(errors: np.ndarray, max_error: float = 0.25) -> float:
    """Area under the cumulative distribution of horizon errors on ``[0, max_error]``, normalised to [0, 1].

    Missing estimates count as ``inf`` (never below the threshold). The curve is the exact step
    function ``F(e) = #(errors <= e) / n``, integrated exactly.

    Parameters
    ----------
    errors : (N,) float64 horizon errors, fractions of the image height (inf or NaN = missing).
    max_error : the upper limit, a fraction of the image height.
    """
    err = np.sort(np.asarray(errors, dtype=np.float64).ravel())
    n = len(err)
    if n == 0:
        return float("nan")
    err = np.where(np.isfinite(err), err, np.inf)
    inside = err[err < max_error]
    # Each error e contributes (max_error - e) / n to the integral of the step CDF.
    return float(np.sum(max_error - inside) / (n * max_error))


def horizon_auc_trapezoid(errors: np.ndarray, max_error: float = 0.25) -> float:
    """The horizon AUC as the published YUD evaluations integrate it, for comparison with their numbers.

    Kluger et al.'s evaluation code (``util/auc.py`` of fkluger/consac, the code of their CVPR 2020 paper, whose
    YUD horizon AUCs it computes) joins the points ``(e_i, i / n)`` of the sorted
    errors by straight lines, closes the curve at ``(max_error, F)`` and integrates it by the trapezoidal rule
    from the smallest error, divided by ``max_error``. ``F`` is 1 when every error is below ``max_error``;
    otherwise, for the two sorted errors ``e_a < max_error < e_b`` around it, their code takes
    ``(e_a f_a + e_b f_b) / (e_a + e_b)`` (an infinite ``e_b`` gives its limit ``f_b``). The straight lines
    credit each gap between two errors with half a step more than the cumulative distribution has there, so
    this reads higher than :func:`horizon_auc`'s exact integral, by ``(e_max - e_min) / (2 n max_error)``
    when every error is below ``max_error``.

    Parameters
    ----------
    errors : (N,) float64 horizon errors, fractions of the image height (inf or NaN = missing).
    max_error : the upper limit, a fraction of the image height.
    """
    raw = np.asarray(errors, dtype=np.float64).ravel()
    err = np.sort(np.where(np.isfinite(raw), raw, np.inf))
    n = len(err)
    if n == 0:
        return float("nan")
    frac = np.arange(1, n + 1) / n
    inside = err <= max_error
    if not inside.any():
        return 0.0
    if err[-1] < max_error:
        closing = 1.0
    else:
        above = err > max_error
        b = int(np.argmax(above)) if above.any() else n - 1
        a = b - 1
        if a < 0 or not err[a] < max_error < err[b]:
            closing = 1.0  # no error on each side of max_error (their code keeps its initial 1)
        elif math.isinf(err[b]):
            closing = float(frac[b])
        else:
            closing = float((err[a] * frac[a] + err[b] * frac[b]) / (err[a] + err[b]))
    x = np.append(err[inside], max_error)
    y = np.append(frac[inside], closing)
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    return float(np.sum(np.diff(x) * (y[1:] + y[:-1]) / 2.0) / max_error)


@dataclass(frozen=True)
class GroundPlaneAttitude:
    """The camera's attitude to a ground plane fitted to points (:func:`ground_plane_attitude`).

    Attributes
    ----------
    pitch_rad, roll_rad : float
        ``CONVENTIONS.md``'s angles of the plane's normal.
    pitch_std_rad, roll_std_rad : float
        Their standard deviations from the fit (first order).
    rms_m : float
        The points' RMS distance from the plane along y, metres.
    """

    pitch_rad: float
    roll_rad: float
    pitch_std_rad: float
    roll_std_rad: float
    rms_m: float


def ground_plane_attitude(bottoms_cam_m: np.ndarray) -> GroundPlaneAttitude:
    """The camera's pitch and roll to the plane through objects' bottom centres (e.g. KITTI labels' ``location``).

    A least-squares plane ``y = a x + b z + c`` (cam frame, metres, y down) through the points; its normal
    ``(-a, 1, -b)`` is the road normal ``n_cam = R_cam_level @ [0, 1, 0] = [-sin r cos p, cos r cos p, sin p]``
    of ``CONVENTIONS.md``, so ``roll = atan(a)`` and ``pitch = asin(-b / |(-a, 1, -b)|)``. The standard
    deviations follow from the fit's covariance (residual variance over ``N - 3`` degrees of freedom) through
    the angles' gradients in ``a`` and ``b`` (first order, their covariance included). It is the attitude to the
    ground under the objects: on a cambered or cross-sloped road it differs from the attitude to the scene's
    verticals by the road's slope.

    Parameters
    ----------
    bottoms_cam_m : (N, 3) float64, N >= 4, points on the ground in the cam frame, metres.

    Raises
    ------
    ValueError
        Fewer than 4 points, or points on one line of the ground (x, z): a row of cars along a straight
        kerb does not fix the plane's tilt about that line.
    """
    X = np.asarray(bottoms_cam_m, dtype=np.float64).reshape(-1, 3)
    if len(X) < 4:
        raise ValueError(f"ground_plane_attitude: needs at least 4 points, got {len(X)}")
    xz = X[:, [0, 2]] - X[:, [0, 2]].mean(axis=0)
    sv = np.linalg.svd(xz, compute_uv=False)
    if sv[1] <= 1e-3 * max(sv[0], 1e-12):  # spread across the line under 1/1000 of the spread along it
        raise ValueError("ground_plane_attitude: the points lie on one line in x and z; the plane is not fixed")
    A = np.column_stack([X[:, 0], X[:, 2], np.ones(len(X))])
    coef, *_ = np.linalg.lstsq(A, X[:, 1], rcond=None)
    resid = X[:, 1] - A @ coef
    var = float(resid @ resid) / (len(X) - 3)
    cov = var * np.linalg.inv(A.T @ A)
    a, b = float(coef[0]), float(coef[1])
    norm2 = 1.0 + a * a + b * b
    # gradients of pitch = asin(-b / sqrt(norm2)) and roll = atan(a) in (a, b)
    g_pitch = np.array([a * b / math.sqrt(1.0 + a * a), -math.sqrt(1.0 + a * a)]) / norm2
    return GroundPlaneAttitude(
        pitch_rad=math.asin(-b / math.sqrt(norm2)),
        roll_rad=math.atan(a),
        pitch_std_rad=math.sqrt(max(float(g_pitch @ cov[:2, :2] @ g_pitch), 0.0)),
        roll_std_rad=math.sqrt(max(cov[0, 0], 0.0)) / (1.0 + a * a),
        rms_m=float(np.sqrt(np.mean(resid * resid))),
    )


def perturbed_angles(
    pitch_rad: float, roll_rad: float, pert_pitch_rad: float, pert_roll_rad: float
) -> tuple[float, float]:
    """Pitch and roll of a camera ``(pitch, roll)`` further rotated by a perturbation.

    ``perturb_image(img, K, R_pert)`` shows what a camera with ``X_cam' = R_pert X_cam`` sees, so its
    attitude is ``R_pert @ R_cam_level``; returns that rotation's (pitch, roll), radians.
    """
    R = R_cam_level_from_angles(pert_pitch_rad, pert_roll_rad) @ R_cam_level_from_angles(pitch_rad, roll_rad)
    p, r, _ = angles_from_R_cam_level(R)
    return p, r


def recovered_perturbation_error(
    est_orig: tuple[float, float],
    est_warped: tuple[float, float],
    pert: tuple[float, float],
) -> tuple[float, float]:
    """Error of the perturbation recovered as "estimate on the warped frame minus estimate on the original".

    The expected attitude of the warped frame is ``R_pert @ R_orig_est``; the error is the warped
    estimate minus that, per angle (radians). For small angles this is
    ``(p_w - p_o) - p_pert`` and ``(r_w - r_o) - r_pert``.

    Parameters
    ----------
    est_orig, est_warped : (pitch, roll) radians.
    pert : (pitch, roll) radians of the applied ``R_pert = Rz(roll) @ Rx(pitch)``.
    """
    p_exp, r_exp = perturbed_angles(est_orig[0], est_orig[1], pert[0], pert[1])
    return angle_diff_rad(est_warped[0], p_exp), angle_diff_rad(est_warped[1], r_exp)
