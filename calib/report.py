"""Residual statistics, the angular error per metre driven, tables and plots of a calibration.

Angular error per metre (the seed paper's metric)
    MonoEF (Zhou et al., CVPR 2021, Table "Angular Error (deg/m) on KITTI Odometry validation sequence 08")
    reports 0.0142 deg/m for LTMVO (Zou et al., ECCV 2020) and 0.0287 deg/m for MonoEF. The paper does not
    define it further; its unit and data match the rotation error of the KITTI odometry benchmark
    (Geiger, Lenz & Urtasun, CVPR 2012; devkit ``evaluate_odometry.cpp``), which we implement:
    for every start frame ``i`` and every segment length ``L`` in 100, 200, ..., 800 m, take the first frame
    ``j`` at least ``L`` metres further along the trajectory, form the relative rotations
    ``dR_ref = A_i @ A_j.T`` and ``dR_est = E_i @ E_j.T`` (``A``, ``E``: reference and estimated
    ``R_cam_level0``), and divide the angle of ``dR_ref.T @ dR_est`` by the distance driven from ``i`` to ``j``;
    the metric is the mean over all segments. Three differences from the devkit, stated wherever it is
    printed: only frames with an estimate take part (the devkit uses every frame, with a 10-frame start step;
    we use every estimated frame as a start and count each ``(i, j)`` pair once); the angle is divided by the
    distance ``d[j] - d[i]`` driven, where the devkit divides by the nominal ``L`` (``r_err / len`` in its
    ``calcSequenceErrors``): the same on its dense frames, where ``j`` lies just past ``L``, but on sparse
    estimated frames ``j`` can lie hundreds of metres past ``L``, and one rotation error over the nominal
    length would count several times, each over a length shorter than the one driven; and a single-frame
    attitude estimator has no heading, so ``E_i`` carries the reference yaw and the metric measures pitch and
    roll errors only, where the paper's odometry methods also accumulate heading error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.reference import R_batch_from_angles
from geomono.rotation import rotation_angle_rad

#: The KITTI odometry devkit's segment lengths, metres (Geiger et al., CVPR 2012).
KITTI_SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)

#: MonoEF (CVPR 2021) Table "Angular Error (deg/m)", KITTI odometry sequence 08.
PAPER_ANGULAR_ERROR_DEG_PER_M = {"LTMVO": 0.0142, "MonoEF": 0.0287, "CC": 0.0320, "MonoDepth2": 0.0312}

#: The residual target of this project on real consecutive KITTI frames, degrees (after the fit).
TARGET_RMSE_DEG = 0.2


@dataclass(frozen=True)
class ResidualStats:
    """Statistics of one angle's residuals (estimate minus reference), radians.

    Attributes
    ----------
    n : number of residuals.
    mean_rad : signed mean (bias).
    rmse_rad : root mean square.
    median_abs_rad, p95_abs_rad, max_abs_rad : median, 95th percentile and maximum of ``|residual|``.
    z_rms : RMS of ``residual / std`` where the estimates carry a std (1 = honest uncertainties), else None.
    """

    n: int
    mean_rad: float
    rmse_rad: float
    median_abs_rad: float
    p95_abs_rad: float
    max_abs_rad: float
    z_rms: float | None = None

    def to_dict(self, prefix: str = "") -> dict:
        """``{prefix}rmse_deg`` ... in degrees (NaN -> None)."""

        def deg(x):
            return None if x is None or not math.isfinite(x) else math.degrees(x)

        return {
            f"{prefix}n": self.n,
            f"{prefix}mean_deg": deg(self.mean_rad),
            f"{prefix}rmse_deg": deg(self.rmse_rad),
            f"{prefix}median_abs_deg": deg(self.median_abs_rad),
            f"{prefix}p95_abs_deg": deg(self.p95_abs_rad),
            f"{prefix}max_abs_deg": deg(self.max_abs_rad),
            f"{prefix}z_rms": None if self.z_rms is None or not math.isfinite(self.z_rms) else self.z_rms,
        }


def residual_stats(residual_rad: np.ndarray, std_rad: np.ndarray | None = None) -> ResidualStats:
    """Statistics of (N,) residuals in radians; NaN entries are ignored; all-NaN gives NaN statistics."""
    r = np.asarray(residual_rad, dtype=np.float64)
    ok = np.isfinite(r)
    r_ok = r[ok]
    if r_ok.size == 0:
        nan = math.nan
        return ResidualStats(0, nan, nan, nan, nan, nan, None)
    a = np.abs(r_ok)
    z = None
    if std_rad is not None:
        s = np.asarray(std_rad, dtype=np.float64)[ok]
        good = np.isfinite(s) & (s > 0)
        if np.any(good):
            with np.errstate(over="ignore"):  # a residual over a std of 1e-300 rad: the ratio is huge, not an error
                q = np.abs(r_ok[good] / s[good])
            top = float(np.max(q))
            # scaled by the largest before squaring (QA, session 37: the square overflowed, a RuntimeWarning on
            # stderr and the z-RMS null though every frame had a std)
            z = top * float(np.sqrt(np.mean((q / top) ** 2))) if 0.0 < top < math.inf else top
    return ResidualStats(
        int(r_ok.size),
        float(np.mean(r_ok)),
        float(np.sqrt(np.mean(r_ok**2))),
        float(np.median(a)),
        float(np.percentile(a, 95)),
        float(np.max(a)),
        z,
    )


@dataclass(frozen=True)
class SegmentError:
    """Angular error per metre driven (see the module docstring).

    Attributes
    ----------
    deg_per_m : mean over segments of the angle over the distance driven, degrees per metre; None when no
        segment exists.
    n_segments : number of ``(i, j)`` segments.
    mean_length_m : mean distance driven from ``i`` to ``j`` over the segments, metres (NaN when none).
    lengths_m : the segment lengths ``L`` searched, metres.
    """

    deg_per_m: float | None
    n_segments: int
    mean_length_m: float
    lengths_m: tuple = KITTI_SEGMENT_LENGTHS_M


def angular_error_per_m(
    distance_m: np.ndarray,
    R_ref: np.ndarray,
    R_est: np.ndarray,
    lengths_m: tuple = KITTI_SEGMENT_LENGTHS_M,
) -> SegmentError:
    """The KITTI-devkit rotation error per metre over the estimated frames (module docstring: how it differs).

    For each start frame ``i`` and length ``L``, ``j`` is the first frame at least ``L`` metres further; each
    distinct ``(i, j)`` pair is one segment, whose error is ``angle(dR_ref.T @ dR_est) / (d[j] - d[i])``.

    Parameters
    ----------
    distance_m : (N,) float64 distance driven from frame 0 to each estimated frame, metres, in driving order.
    R_ref, R_est : (N, 3, 3) float64 reference and estimated ``R_cam_level0`` of the same frames.
    lengths_m : segment lengths ``L`` (> 0), metres.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    order = np.argsort(d, kind="stable")
    d, A, E = d[order], np.asarray(R_ref)[order], np.asarray(R_est)[order]
    lengths = tuple(float(L) for L in lengths_m)
    pairs = set()
    for i in range(len(d)):
        for L in lengths:
            j = int(np.searchsorted(d, d[i] + L, side="left"))
            if j < len(d):
                pairs.add((i, j))
    if not pairs:
        return SegmentError(None, 0, math.nan, lengths)
    errs, lens = [], []
    for i, j in sorted(pairs):
        dR_ref = A[i] @ A[j].T
        dR_est = E[i] @ E[j].T
        angle = rotation_angle_rad(dR_ref, dR_est)  # (acos of the trace read an angle under 1e-8 rad as 0)
        length = d[j] - d[i]
        errs.append(math.degrees(angle) / length)
        lens.append(length)
    return SegmentError(float(np.mean(errs)), len(errs), float(np.mean(lens)), lengths)


def estimated_R_cam_level0(pitch_rad: np.ndarray, roll_rad: np.ndarray, ref_yaw_rad: np.ndarray) -> np.ndarray:
    """``Rz(roll_est) @ Rx(pitch_est) @ Ry(yaw_ref)``: an estimated attitude with the reference heading, (N, 3, 3)."""
    return R_batch_from_angles(pitch_rad, roll_rad, ref_yaw_rad)


# ------------------------------------------------------------------------------------------ table, plot
def format_table(rows: list[tuple[str, ResidualStats, ResidualStats]]) -> str:
    """A plain-text table: one row per ``(label, pitch_stats, roll_stats)``, degrees."""
    head = (
        f"{'':<26}{'n':>5}  {'pitch rmse':>10} {'median':>7} {'p95':>7} {'max':>7}  "
        f"{'roll rmse':>10} {'median':>7} {'p95':>7} {'max':>7}"
    )
    lines = [head, "-" * len(head)]

    def f(x):
        return f"{math.degrees(x):.3f}" if math.isfinite(x) else "-"

    for label, p, r in rows:
        lines.append(
            f"{label:<26}{p.n:>5}  {f(p.rmse_rad):>10} {f(p.median_abs_rad):>7} {f(p.p95_abs_rad):>7} "
            f"{f(p.max_abs_rad):>7}  {f(r.rmse_rad):>10} {f(r.median_abs_rad):>7} {f(r.p95_abs_rad):>7} "
            f"{f(r.max_abs_rad):>7}"
        )
    return "\n".join(lines)


def plot_calibration(
    path,
    x_all: np.ndarray,
    ref_all_deg: tuple[np.ndarray, np.ndarray],
    ref_before_all_deg: tuple[np.ndarray, np.ndarray],
    x_est: np.ndarray,
    est_deg: tuple[np.ndarray, np.ndarray],
    res_deg: tuple[np.ndarray, np.ndarray],
    x_label: str = "frame",
    title: str = "",
) -> None:
    """PNG: pitch and roll of the estimates and the reference over frames, and the residuals after the fit.

    Parameters
    ----------
    x_all : (N,) frame index or time of every pose; ``ref_all_deg``: (pitch, roll) reference after the fit,
        ``ref_before_all_deg``: with the mount taken as level (before the fit), degrees.
    x_est : (M,) frame index or time of the estimates; ``est_deg`` (pitch, roll) estimates, ``res_deg``
        residuals after the fit, degrees.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomono.draw import figure_text, save_figure

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for ax, name, k in ((axes[0], "pitch", 0), (axes[1], "roll", 1)):
        ax.plot(x_all, ref_before_all_deg[k], color="0.6", lw=0.8, ls="--", label="poses, mount level (before fit)")
        ax.plot(x_all, ref_all_deg[k], color="C0", lw=1.2, label="poses, fitted mount (reference)")
        ax.plot(x_est, est_deg[k], "o", color="C3", ms=3, label="estimates")
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[2].axhline(0.0, color="0.5", lw=0.8)
    axes[2].plot(x_est, res_deg[0], "o", ms=3, label="pitch residual")
    axes[2].plot(x_est, res_deg[1], "s", ms=3, label="roll residual")
    axes[2].set_ylabel("estimate - reference [deg]")
    axes[2].set_xlabel(x_label)
    axes[2].legend(loc="best", fontsize=8)
    axes[2].grid(alpha=0.3)
    if title:
        fig.suptitle(figure_text(title), fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, 110)
    plt.close(fig)
