"""One calibration run: associate estimates with poses, fit the mount (and a time offset), report residuals.

``calibrate`` is the library function behind ``geomono calibrate``; it returns a typed result whose
``to_dict`` is the command's JSON (``CONTRACTS.md``: ``pitch_rmse_deg`` and ``roll_rmse_deg`` after the fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from calib.estimates import AttitudeEstimates
from calib.fit import (
    Association,
    FitConfig,
    MountFit,
    PosesOnlyMount,
    TimeOffsetFit,
    associate,
    fit_mount,
    fit_time_offset,
    held_out_residuals,
    mount_from_poses_only,
    residuals,
)
from calib.odometry import Poses
from calib.reference import R_cam_level0 as _R_cam_level0
from calib.reference import reference_attitude, travel_yaw_rad
from calib.report import (
    KITTI_SEGMENT_LENGTHS_M,
    PAPER_ANGULAR_ERROR_DEG_PER_M,
    TARGET_RMSE_DEG,
    ResidualStats,
    SegmentError,
    angular_error_per_m,
    estimated_R_cam_level0,
    format_table,
    residual_stats,
)
from geomono.errors import InputError
from geomono.mount import Mount
from geomono.rotation import R_cam_level_from_angles


@dataclass(frozen=True)
class CalibrateConfig:
    """Settings of a calibration.

    Attributes
    ----------
    association : ``index`` or ``time``.
    time_offset_s : a fixed offset added to the estimates' times, seconds.
    fit_time_offset_max_s : search an offset in ``time_offset_s +- max`` seconds (None: no search).
    fit : the mount fit.
    segment_lengths_m : lengths of the angular-error-per-metre segments.
    """

    association: str = "index"
    time_offset_s: float = 0.0
    fit_time_offset_max_s: float | None = None
    fit: FitConfig = field(default_factory=FitConfig)
    segment_lengths_m: tuple = KITTI_SEGMENT_LENGTHS_M


@dataclass(frozen=True)
class CalibrationResult:
    """Everything a calibration found (radians; statistics in :class:`ResidualStats`).

    Attributes
    ----------
    mount_fit : the fitted mounting attitude.
    yaw_travel_rad : the camera's yaw to the direction of travel (median over the poses), None if the car never moved.
    association : the matched frames.
    time_offset : the time offset fit, when one was searched.
    residual_before, residual_after : (pitch, roll) (M,) radians, estimate minus reference with the mount
        taken as level (identity) and with the fitted mount.
    residual_held_out : (pitch, roll) (M,) radians, each frame against a mount fitted without it
        (leave-one-out up to 500 frames, else 10 contiguous folds).
    stats_before, stats_after, stats_held_out : (pitch, roll) statistics.
    yaw_stats : statistics of estimated yaw minus the camera's yaw to the direction of travel, or None.
    segment_error : angular error per metre driven.
    n_frames, n_valid : estimates given, and valid ones.
    est : the estimates.
    yaw_est_median_rad : median estimated yaw of the used frames, radians, or None (no frame has a yaw,
        or the car never moved).
    poses_only : the mount from the poses alone (a cross-check, :func:`calib.fit.mount_from_poses_only`).
    """

    mount_fit: MountFit
    yaw_travel_rad: float | None
    association: Association
    time_offset: TimeOffsetFit | None
    residual_before: tuple
    residual_after: tuple
    residual_held_out: tuple
    stats_before: tuple
    stats_after: tuple
    stats_held_out: tuple
    yaw_stats: ResidualStats | None
    segment_error: SegmentError
    n_frames: int
    n_valid: int
    est: AttitudeEstimates
    yaw_est_median_rad: float | None = None
    poses_only: PosesOnlyMount | None = None

    def mount(self, **extra) -> Mount:
        """The :class:`geomono.mount.Mount` to write (``--mount-out``)."""
        f = self.mount_fit
        info = {
            "yaw_source": "poses: median camera yaw to the direction of travel"
            if self.yaw_travel_rad is not None
            else None,
            "fit_method": f.method,
            "frames_used": f.n_frames,
            "pitch_rmse_deg": math.degrees(self.stats_after[0].rmse_rad),
            "roll_rmse_deg": math.degrees(self.stats_after[1].rmse_rad),
        }
        info.update(extra)
        return Mount(f.pitch_rad, f.roll_rad, self.yaw_travel_rad, f.pitch_std_rad, f.roll_std_rad, info)

    def table(self) -> str:
        """The printed residual table (degrees)."""
        rows = [
            ("before fit (mount level)", *self.stats_before),
            ("after fit", *self.stats_after),
        ]
        if self.stats_held_out[0].n:
            rows.append(("after fit, held out", *self.stats_held_out))
        f = self.mount_fit
        lines = [
            f"mounting attitude ({f.method}, {f.n_frames} frames): pitch {math.degrees(f.pitch_rad):.3f} "
            f"+- {math.degrees(f.pitch_std_rad):.3f} deg, roll {math.degrees(f.roll_rad):.3f} "
            f"+- {math.degrees(f.roll_std_rad):.3f} deg"
            + (
                f", yaw to travel {math.degrees(self.yaw_travel_rad):.3f} deg"
                if self.yaw_travel_rad is not None
                else ""
            ),
        ]
        po = self.poses_only
        if po is not None and po.pitch_rad is not None:
            lines.append(
                f"cross-check, mount from the poses alone (attitude independent of heading): pitch "
                f"{math.degrees(po.pitch_rad):.3f} deg, roll {math.degrees(po.roll_rad):.3f} deg"
            )
        if self.time_offset is not None:
            lines.append(f"time offset: {self.time_offset.offset_s * 1e3:.1f} ms ({self.time_offset.n_frames} frames)")
        lines.append(format_table(rows))
        s = self.segment_error
        if s.deg_per_m is not None:
            lines.append(
                f"angular error {s.deg_per_m:.4f} deg/m over {s.n_segments} segments (mean {s.mean_length_m:.0f} m; "
                "pitch and roll only) -- MonoEF Table, seq 08: LTMVO 0.0142, MonoEF 0.0287 deg/m"
            )
        else:
            lines.append(f"angular error per metre: no segment of >= {min(s.lengths_m):g} m between estimated frames")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The ``geomono calibrate --json`` object (degrees, units in names)."""
        deg = lambda x: None if x is None or not math.isfinite(x) else math.degrees(x)  # noqa: E731
        f, a = self.mount_fit, self.association
        sp_after, sr_after = self.stats_after
        out = {
            "pitch_rmse_deg": deg(sp_after.rmse_rad),
            "roll_rmse_deg": deg(sr_after.rmse_rad),
            "target_rmse_deg": TARGET_RMSE_DEG,
            "target_met": bool(
                math.degrees(sp_after.rmse_rad) <= TARGET_RMSE_DEG
                and math.degrees(sr_after.rmse_rad) <= TARGET_RMSE_DEG
            ),
            "mount": {
                "pitch_deg": deg(f.pitch_rad),
                "roll_deg": deg(f.roll_rad),
                "yaw_deg": deg(self.yaw_travel_rad),
                "pitch_std_deg": deg(f.pitch_std_rad),
                "roll_std_deg": deg(f.roll_std_rad),
                "pitch_scale_deg": deg(f.pitch_scale_rad),
                "roll_scale_deg": deg(f.roll_scale_rad),
                "yaw_estimates_median_deg": deg(self.yaw_est_median_rad),
                "method": f.method,
                "weighted_by_std": f.weighted,
                "convention": "R_cam0_level0 = Rz(roll) @ Rx(pitch); yaw: camera yaw to the direction of travel",
            },
            "mount_poses_only": None
            if self.poses_only is None
            else {
                "pitch_deg": deg(self.poses_only.pitch_rad),
                "roll_deg": deg(self.poses_only.roll_rad),
                "heading_resultant": self.poses_only.heading_resultant,
                "reason": self.poses_only.reason,
                "definition": "the mount that minimises var(pitch) + var(roll) of the poses' attitude over all frames",
            },
            "after": {**self.stats_after[0].to_dict("pitch_"), **self.stats_after[1].to_dict("roll_")},
            "before": {**self.stats_before[0].to_dict("pitch_"), **self.stats_before[1].to_dict("roll_")},
            "held_out": {**self.stats_held_out[0].to_dict("pitch_"), **self.stats_held_out[1].to_dict("roll_")},
            "yaw_vs_travel": None if self.yaw_stats is None else self.yaw_stats.to_dict("yaw_"),
            "angular_error_deg_per_m": self.segment_error.deg_per_m,
            "angular_error_segments": self.segment_error.n_segments,
            "angular_error_mean_length_m": self.segment_error.mean_length_m
            if math.isfinite(self.segment_error.mean_length_m)
            else None,
            "angular_error_definition": (
                "KITTI odometry devkit rotation error (Geiger et al., CVPR 2012): mean over segments of 100..800 m "
                "between estimated frames of angle(dR_ref^T dR_est) / distance driven (the devkit divides by the "
                "nominal length); estimated attitude carries the reference heading, so pitch and roll errors only"
            ),
            "paper_angular_error_deg_per_m": {
                **PAPER_ANGULAR_ERROR_DEG_PER_M,
                "sequence": "08",
                "source": "MonoEF (Zhou et al., CVPR 2021), Table 'Angular Error (deg/m)', KITTI odometry seq 08",
            },
            "association": a.mode,
            "time_offset_s": a.time_offset_s,
            "time_offset_fit": None
            if self.time_offset is None
            else {
                "offset_s": self.time_offset.offset_s,
                "frames": self.time_offset.n_frames,
                "grid_s": [float(g) for g in self.time_offset.grid_s],
                "cost": [float(c) for c in self.time_offset.cost],
            },
            "frames_total": self.n_frames,
            "frames_valid": self.n_valid,
            "frames_used": int(len(a.rows)),
            "frames_out_of_time_range": a.n_out_of_range,
            "frames": self.frame_records(),
        }
        return out

    def frame_records(self) -> list[dict]:
        """One record per used frame: estimate, reference, residuals before and after, degrees.

        ``t_s`` is the matched time in seconds when the estimates were associated by time (``None`` when
        by pose index: ``pose_index`` says it).
        """
        deg = lambda x: None if x is None or not math.isfinite(x) else math.degrees(float(x))  # noqa: E731
        est, a = self.est, self.association
        ref = reference_attitude(a.R_0_i, self.mount_fit.pitch_rad, self.mount_fit.roll_rad)
        out = []
        for k, row in enumerate(a.rows):
            out.append(
                {
                    "frame": est.frames[row],
                    "pose_index": int(est.pose_index[row]),
                    # time mode: the estimate's instant on the poses' clock (the offset applied); index mode has none
                    "t_s": float(a.x[k]) if a.mode == "time" else None,
                    "distance_m": float(a.distance_m[k]),
                    "pitch_est_deg": deg(est.pitch_rad[row]),
                    "roll_est_deg": deg(est.roll_rad[row]),
                    "pitch_ref_deg": deg(ref.pitch_rad[k]),
                    "roll_ref_deg": deg(ref.roll_rad[k]),
                    "pitch_residual_deg": deg(self.residual_after[0][k]),
                    "roll_residual_deg": deg(self.residual_after[1][k]),
                    "pitch_residual_before_deg": deg(self.residual_before[0][k]),
                    "roll_residual_before_deg": deg(self.residual_before[1][k]),
                    "pitch_residual_held_out_deg": deg(self.residual_held_out[0][k]),
                    "roll_residual_held_out_deg": deg(self.residual_held_out[1][k]),
                }
            )
        return out

    def trajectories(self) -> tuple[np.ndarray, np.ndarray]:
        """``(T_ref, T_est)`` (M, 4, 4) float64 ``T_0_i`` of the used frames, metres, for the KITTI/TUM writers (evo).

        ``T_ref`` are the poses at the matched instants (``self.association``); ``T_est`` keeps their positions
        and replaces the rotation by ``R_m @ E_i.T`` with the estimated pitch and roll and the reference heading.
        """
        a, f = self.association, self.mount_fit
        R_m = R_cam_level_from_angles(f.pitch_rad, f.roll_rad)
        A = _R_cam_level0(a.R_0_i, R_m)
        ref = reference_attitude(a.R_0_i, f.pitch_rad, f.roll_rad)
        E = estimated_R_cam_level0(self.est.pitch_rad[a.rows], self.est.roll_rad[a.rows], ref.yaw_rad)
        T_ref = np.tile(np.eye(4), (len(a.rows), 1, 1))
        T_ref[:, :3, :3] = R_m @ np.transpose(A, (0, 2, 1))
        T_ref[:, :3, 3] = a.positions_m
        T_est = T_ref.copy()
        T_est[:, :3, :3] = R_m @ np.transpose(E, (0, 2, 1))
        return T_ref, T_est


#: The fewest frames a mount fit takes: more than its two free angles, and enough for held-out residuals.
MIN_FRAMES = 3


def calibrate(
    est: AttitudeEstimates,
    poses: Poses,
    times_s: np.ndarray | None = None,
    config: CalibrateConfig = CalibrateConfig(),
    times_name: str = "times.txt",
) -> CalibrationResult:
    """Fit the mounting attitude to the estimates and report the residuals before and after.

    Parameters
    ----------
    est : the per-frame attitude estimates (radians).
    poses : the sequence's poses ``T_0_i``, metres.
    times_s : (N_poses,) float64 time of each pose, seconds, or None (association by index only).
    config : association, time offset, fit and segment lengths.
    times_name : the times' file name, for messages.

    Raises
    ------
    InputError
        No valid estimate matched to a pose, or fewer than ``MIN_FRAMES`` matched.
    PosesError
        Estimates past the end of the poses, times of another length than the poses.
    """
    n_valid = int(est.valid.sum())
    if n_valid == 0:
        raise InputError(f"no valid estimate among {len(est)} frames: nothing to calibrate")
    toff = None
    offset = config.time_offset_s
    if config.fit_time_offset_max_s is not None:
        # around the fixed offset given (it was dropped: the search was centred on 0)
        toff = fit_time_offset(
            est,
            poses,
            times_s,
            config.fit_time_offset_max_s,
            config.association,
            config.fit,
            centre_s=offset,
            times_name=times_name,
        )
        offset = toff.offset_s
    a = associate(est, poses, times_s, config.association, offset, times_name)
    if len(a.rows) == 0:
        raise InputError("no valid estimate falls inside the poses' time range: nothing to calibrate")
    if len(a.rows) < MIN_FRAMES:
        # two free angles fit one or two frames exactly: an RMSE of 0 and a met target would say nothing
        raise InputError(
            f"a mount fit needs at least {MIN_FRAMES} frames with a valid estimate and a pose, got {len(a.rows)}"
        )
    P, R = est.pitch_rad[a.rows], est.roll_rad[a.rows]
    use_std = config.fit.use_std
    fit = fit_mount(
        a.R_0_i,
        P,
        R,
        config.fit,
        est.pitch_std_rad[a.rows] if use_std else None,
        est.roll_std_rad[a.rows] if use_std else None,
    )
    before = residuals(a.R_0_i, P, R, 0.0, 0.0)
    after = residuals(a.R_0_i, P, R, fit.pitch_rad, fit.roll_rad)
    stds = (est.pitch_std_rad[a.rows], est.roll_std_rad[a.rows]) if use_std else (None, None)
    held = held_out_residuals(a.R_0_i, P, R, config.fit, pitch_std_rad=stds[0], roll_std_rad=stds[1])
    sp, sr = est.pitch_std_rad[a.rows], est.roll_std_rad[a.rows]
    stats = lambda res: (residual_stats(res[0], sp), residual_stats(res[1], sr))  # noqa: E731

    # The camera's yaw to the direction of travel, from the poses (every frame, not only estimated ones).
    yaw_travel_all = travel_yaw_rad(poses.R_0_i, poses.positions_m, fit.pitch_rad, fit.roll_rad)
    finite = np.isfinite(yaw_travel_all)
    yaw_travel = float(np.median(yaw_travel_all[finite])) if np.any(finite) else None
    yaw_est = est.yaw_rad[a.rows]
    yaw_ok = np.isfinite(yaw_est)
    yaw_stats = None
    yaw_med = None
    if yaw_travel is not None and np.any(yaw_ok):
        yaw_diff = np.remainder(yaw_est - yaw_travel + np.pi, 2 * np.pi) - np.pi  # wrapped, as the other residuals
        yaw_stats = residual_stats(np.where(yaw_ok, yaw_diff, np.nan))
        yaw_med = float(np.median(yaw_est[yaw_ok]))

    ref = reference_attitude(a.R_0_i, fit.pitch_rad, fit.roll_rad)
    R_m = R_cam_level_from_angles(fit.pitch_rad, fit.roll_rad)
    seg = angular_error_per_m(
        a.distance_m, _R_cam_level0(a.R_0_i, R_m), estimated_R_cam_level0(P, R, ref.yaw_rad), config.segment_lengths_m
    )
    return CalibrationResult(
        mount_fit=fit,
        yaw_travel_rad=yaw_travel,
        association=a,
        time_offset=toff,
        residual_before=before,
        residual_after=after,
        residual_held_out=held,
        stats_before=stats(before),
        stats_after=stats(after),
        stats_held_out=stats(held),
        yaw_stats=yaw_stats,
        segment_error=seg,
        n_frames=len(est),
        n_valid=n_valid,
        est=est,
        yaw_est_median_rad=yaw_med,
        poses_only=mount_from_poses_only(poses.R_0_i),
    )
