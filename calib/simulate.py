"""A seeded synthetic drive with a known mounting attitude: poses, times and noisy per-frame estimates.

The car drives on a level road (gravity-level frame ``W``: x right, y down, z forward at the start) with a
heading that turns through more than a full circle, and a body that pitches and rolls gently on its
suspension. The camera sits on the body with the mounting attitude ``R_cam_body = Rz(roll_m) @ Rx(pitch_m)
@ Ry(yaw_m)``. Frame 0 starts with a level body, so the calibration's unknown ``R_cam0_level0`` has exactly
the mounting pitch and roll. An estimator of the attitude to the road sees ``R_cam_W`` (the road is level)
plus noise, one-sided outliers (a vanishing point locked onto the wrong structure) and invalid frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.estimates import AttitudeEstimates, estimates_from_records
from calib.odometry import Poses
from calib.reference import R_batch_from_angles, angles_from_R_batch


@dataclass(frozen=True)
class DriveConfig:
    """A synthetic drive (angles in degrees, as a user would give them; converted inside).

    Attributes
    ----------
    n_frames, dt_s : frames and frame interval, seconds (KITTI records at 10 Hz).
    speed_mps : mean speed, metres per second.
    mount_pitch_deg, mount_roll_deg, mount_yaw_deg : the mounting attitude to recover.
    body_pitch_amp_deg, body_roll_amp_deg : amplitude of the suspension motion.
    turns : heading turned over the drive, in full circles.
    noise_deg : per-frame estimate noise (one sigma, pitch and roll; yaw gets twice as much).
    outlier_fraction : frames whose estimate is offset by +2..+6 deg in pitch and -4..-1 deg in roll (one-sided).
    invalid_fraction : frames where the estimator returns ``valid: false``.
    time_offset_s : the estimates measure the attitude at ``t + time_offset_s`` (an estimator clock lag).
    """

    n_frames: int = 600
    dt_s: float = 0.1
    speed_mps: float = 9.0
    mount_pitch_deg: float = 1.3
    mount_roll_deg: float = -0.7
    mount_yaw_deg: float = 0.5
    body_pitch_amp_deg: float = 0.8
    body_roll_amp_deg: float = 0.6
    turns: float = 1.25
    noise_deg: float = 0.2
    outlier_fraction: float = 0.1
    invalid_fraction: float = 0.05
    time_offset_s: float = 0.0


@dataclass(frozen=True)
class SimulatedDrive:
    """A synthetic drive.

    Attributes
    ----------
    poses : KITTI-style ``T_0_i`` of camera 0.
    times_s : (N,) float64 frame times.
    estimates : per-frame estimates (frames ``000000`` ..).
    records : the same estimates as ``geomono attitude`` JSON records.
    true_pitch_rad, true_roll_rad : (N,) float64 the camera's true attitude to the road at the frame times.
    outlier : (N,) bool frames given an outlier.
    config : the drive's settings.
    """

    poses: Poses
    times_s: np.ndarray
    estimates: AttitudeEstimates
    records: list
    true_pitch_rad: np.ndarray
    true_roll_rad: np.ndarray
    outlier: np.ndarray
    config: DriveConfig


def _body_angles(t: np.ndarray, cfg: DriveConfig, total_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body pitch, roll (zero at t = 0) and heading at times t, radians."""
    ap, ar = math.radians(cfg.body_pitch_amp_deg), math.radians(cfg.body_roll_amp_deg)
    pitch = ap * (0.7 * np.sin(2 * np.pi * 0.31 * t) + 0.3 * np.sin(2 * np.pi * 0.07 * t))
    roll = ar * (0.6 * np.sin(2 * np.pi * 0.23 * t) + 0.4 * np.sin(2 * np.pi * 0.05 * t))
    heading = 2 * np.pi * cfg.turns * t / total_s + 0.3 * np.sin(2 * np.pi * t / (0.4 * total_s))
    return pitch, roll, heading


def _R_cam_W(t: np.ndarray, cfg: DriveConfig, total_s: float) -> np.ndarray:
    bp, br, bh = _body_angles(t, cfg, total_s)
    R_body_W = R_batch_from_angles(bp, br, bh)
    R_cam_body = R_batch_from_angles(
        np.array([math.radians(cfg.mount_pitch_deg)]),
        np.array([math.radians(cfg.mount_roll_deg)]),
        np.array([math.radians(cfg.mount_yaw_deg)]),
    )[0]
    return R_cam_body @ R_body_W


def simulate_drive(config: DriveConfig = DriveConfig(), seed: int = 0) -> SimulatedDrive:
    """Generate a drive; the same config and seed give the same arrays."""
    rng = np.random.default_rng(seed)
    cfg = config
    n = cfg.n_frames
    t = np.arange(n) * cfg.dt_s
    total_s = max(n * cfg.dt_s, cfg.dt_s)
    R_cam_W = _R_cam_W(t, cfg, total_s)
    # Positions: the car moves along its body's forward axis (no side-slip), fine sub-steps.
    sub = 10
    ts = (np.arange(n * sub) + 0.5) * (cfg.dt_s / sub)  # midpoints of the sub-steps
    bp, br, bh = _body_angles(ts, cfg, total_s)
    forward_W = np.transpose(R_batch_from_angles(bp, br, bh), (0, 2, 1))[:, :, 2]
    speed = cfg.speed_mps * (1.0 + 0.2 * np.sin(2 * np.pi * ts / (0.5 * total_s)))
    c_W = np.concatenate([[np.zeros(3)], np.cumsum(forward_W * (speed[:, None] * cfg.dt_s / sub), axis=0)])
    c_W = c_W[:-1:sub]
    # Camera-0 poses: R_0_i = R_cam0_W @ R_cam_i_W.T, centre in frame 0 = R_cam0_W (c_i - c_0).
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = R_cam_W[0] @ np.transpose(R_cam_W, (0, 2, 1))
    T[:, :3, 3] = (c_W - c_W[0]) @ R_cam_W[0].T
    poses = Poses(T, None)

    # The estimator sees the attitude at t + offset; the road is level, so attitude to the road = to W.
    R_seen = _R_cam_W(t + cfg.time_offset_s, cfg, total_s)
    true_p, true_r, _ = angles_from_R_batch(_R_cam_W(t, cfg, total_s))
    seen_p, seen_r, _ = angles_from_R_batch(R_seen)
    sigma = math.radians(cfg.noise_deg)
    p = seen_p + rng.normal(0.0, sigma, n)
    r = seen_r + rng.normal(0.0, sigma, n)
    yaw = math.radians(cfg.mount_yaw_deg) + rng.normal(0.0, 2 * sigma, n)
    outlier = rng.random(n) < cfg.outlier_fraction
    p[outlier] += np.radians(rng.uniform(2.0, 6.0, outlier.sum()))
    r[outlier] -= np.radians(rng.uniform(1.0, 4.0, outlier.sum()))
    invalid = rng.random(n) < cfg.invalid_fraction
    records = []
    for i in range(n):
        ok = not invalid[i]
        records.append(
            {
                "frame": f"{i:06d}",
                "path": None,
                "valid": ok,
                "reason": None if ok else "too few segments",
                "pitch_deg": math.degrees(p[i]) if ok else None,
                "roll_deg": math.degrees(r[i]) if ok else None,
                "yaw_deg": math.degrees(yaw[i]) if ok else None,
                "pitch_std_deg": cfg.noise_deg if ok else None,
                "roll_std_deg": cfg.noise_deg if ok else None,
            }
        )
    est = estimates_from_records(records, "<synthetic>")
    return SimulatedDrive(poses, t, est, records, true_p, true_r, outlier, cfg)
