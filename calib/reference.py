"""Ground-truth attitude per frame from KITTI odometry poses, given a mounting attitude.

``CONVENTIONS.md``: the attitude of camera frame ``i`` relative to frame 0's level frame is
``R_cam_i_level0 = T_0_i[:3, :3].T @ R_cam0_level0`` decomposed as ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``.
``R_cam0_level0`` (the camera's attitude at frame 0 to a level frame, the *mounting attitude*) is the
unknown that calibration estimates; with the right one, ``pitch``/``roll`` are the camera's attitude to
gravity-level at every frame and ``yaw`` its heading since frame 0.

Right-multiplying ``R_cam0_level0`` by ``Ry(a)`` only adds ``a`` to every yaw (``Rz Rx Ry(y) Ry(a) =
Rz Rx Ry(y + a)``): the mounting yaw cannot be seen in the pitch and roll, so the mounting attitude used
here is ``Rz(roll_m) @ Rx(pitch_m)``.

These are attitudes to the gravity-ish frame 0, not to the local road plane: on a slope the two differ
by the road grade.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from geomono.rotation import R_cam_level_from_angles


@dataclass(frozen=True)
class ReferenceAttitude:
    """Per-frame ground-truth attitude (all arrays (N,) float64, radians).

    Attributes
    ----------
    pitch_rad, roll_rad : pitch and roll of each camera frame relative to frame 0's level frame.
    yaw_rad : heading of each frame relative to frame 0's level frame (plus the unobservable mounting yaw).
    """

    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    yaw_rad: np.ndarray


def angles_from_R_batch(R_cam_level: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`geomono.rotation.angles_from_R_cam_level`: ``R = Rz(roll) Rx(pitch) Ry(yaw)``.

    Parameters
    ----------
    R_cam_level : (N, 3, 3) float64.

    Returns
    -------
    pitch_rad, roll_rad, yaw_rad : (N,) float64 each.
    """
    R = np.asarray(R_cam_level, dtype=np.float64)
    pitch = np.arcsin(np.clip(R[:, 2, 1], -1.0, 1.0))
    yaw = np.arctan2(-R[:, 2, 0], R[:, 2, 2])
    roll = np.arctan2(-R[:, 0, 1], R[:, 1, 1])
    return pitch, roll, yaw


def R_batch_from_angles(pitch_rad: np.ndarray, roll_rad: np.ndarray, yaw_rad: np.ndarray | None = None) -> np.ndarray:
    """Vectorised ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``, (N, 3, 3) float64 (yaw 0 when None)."""
    p = np.asarray(pitch_rad, dtype=np.float64)
    r = np.asarray(roll_rad, dtype=np.float64)
    y = np.zeros_like(p) if yaw_rad is None else np.asarray(yaw_rad, dtype=np.float64)
    n = p.shape[0]
    cp, sp, cr, sr, cy, sy = np.cos(p), np.sin(p), np.cos(r), np.sin(r), np.cos(y), np.sin(y)
    z, o = np.zeros(n), np.ones(n)
    Rz = np.stack([np.stack([cr, -sr, z], -1), np.stack([sr, cr, z], -1), np.stack([z, z, o], -1)], 1)
    Rx = np.stack([np.stack([o, z, z], -1), np.stack([z, cp, -sp], -1), np.stack([z, sp, cp], -1)], 1)
    Ry = np.stack([np.stack([cy, z, sy], -1), np.stack([z, o, z], -1), np.stack([-sy, z, cy], -1)], 1)
    return Rz @ Rx @ Ry


def R_cam_level0(R_0_i: np.ndarray, R_cam0_level0: np.ndarray) -> np.ndarray:
    """``R_cam_i_level0 = R_0_i.T @ R_cam0_level0`` for every frame, (N, 3, 3) float64.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64, camera-0 frame ``i`` -> frame 0 (the rotation of ``T_0_i``).
    R_cam0_level0 : (3, 3) float64, the mounting attitude (level0 -> camera frame 0).
    """
    return np.transpose(np.asarray(R_0_i, dtype=np.float64), (0, 2, 1)) @ np.asarray(R_cam0_level0, dtype=np.float64)


def reference_attitude(R_0_i: np.ndarray, pitch_mount_rad: float, roll_mount_rad: float) -> ReferenceAttitude:
    """Ground-truth pitch, roll, yaw of every frame, given the mounting attitude ``Rz(roll_m) @ Rx(pitch_m)``.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations (frame ``i`` -> frame 0).
    pitch_mount_rad, roll_mount_rad : float
        The mounting attitude ``R_cam0_level0``, radians.
    """
    R = R_cam_level0(R_0_i, R_cam_level_from_angles(pitch_mount_rad, roll_mount_rad))
    return ReferenceAttitude(*angles_from_R_batch(R))


def implied_mount(R_0_i: np.ndarray, pitch_rad: np.ndarray, roll_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mounting attitude that each frame's estimate alone implies, ``(pitch_m, roll_m)`` (N,) radians.

    Solving ``R_0_i.T @ R_m = Rz(roll_i) @ Rx(pitch_i) @ Ry(yaw_i)`` gives
    ``R_m = R_0_i @ Rz(roll_i) @ Rx(pitch_i) @ Ry(yaw_i)``. The unknown heading ``yaw_i`` only right-multiplies
    by ``Ry``, which changes the yaw of ``R_m`` and not its pitch or roll, so ``yaw_i = 0`` is exact.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations.
    pitch_rad, roll_rad : (N,) float64 per-frame estimates (attitude to the road), radians.
    """
    R_m = np.asarray(R_0_i, dtype=np.float64) @ R_batch_from_angles(pitch_rad, roll_rad)
    pitch_m, roll_m, _ = angles_from_R_batch(R_m)
    return pitch_m, roll_m


def interpolate_rotations(times_s: np.ndarray, R_0_i: np.ndarray, query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose rotations at arbitrary times by spherical linear interpolation (slerp) between neighbours.

    Parameters
    ----------
    times_s : (N,) float64 pose times, non-decreasing.
    R_0_i : (N, 3, 3) float64 pose rotations.
    query_s : (M,) float64 query times.

    Returns
    -------
    R_q : (M, 3, 3) float64, identity where out of range.
    inside : (M,) bool, True where ``times_s[0] <= query <= times_s[-1]``.
    """
    times_s = np.asarray(times_s, dtype=np.float64)
    query_s = np.asarray(query_s, dtype=np.float64)
    keep = np.concatenate([[True], np.diff(times_s) > 0])  # slerp needs strictly increasing key times
    inside = (query_s >= times_s[0]) & (query_s <= times_s[-1]) & np.isfinite(query_s)
    R_q = np.tile(np.eye(3), (query_s.shape[0], 1, 1))
    if np.any(inside):
        if keep.sum() == 1:
            R_q[inside] = R_0_i[0]
        else:
            slerp = Slerp(times_s[keep], Rotation.from_matrix(np.asarray(R_0_i)[keep]))
            R_q[inside] = slerp(query_s[inside]).as_matrix()
    return R_q, inside


def interpolate_positions(times_s: np.ndarray, positions_m: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, 3) positions at (M,) times, (M, 3) float64 (clamped at the ends)."""
    return np.stack([np.interp(query_s, times_s, positions_m[:, k]) for k in range(3)], axis=1)


def travel_direction_cam(R_0_i: np.ndarray, positions_m: np.ndarray, min_step_m: float = 0.2) -> np.ndarray:
    """Unit direction of travel of every frame, in that frame's camera coordinates, (N, 3) float64.

    Central difference ``p[i+1] - p[i-1]`` (one-sided at the ends) rotated into camera ``i``;
    NaN where the car moved less than ``min_step_m``.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations (frame ``i`` -> frame 0).
    positions_m : (N, 3) float64 camera centres in frame 0, m.
    min_step_m : the shortest central difference that gives a direction, m.
    """
    p = np.asarray(positions_m, dtype=np.float64)
    n = p.shape[0]
    out = np.full((n, 3), np.nan)
    if n < 2:
        return out
    nxt = np.minimum(np.arange(n) + 1, n - 1)
    prv = np.maximum(np.arange(n) - 1, 0)
    d0 = p[nxt] - p[prv]
    d_cam = np.einsum("nji,nj->ni", np.asarray(R_0_i, dtype=np.float64), d0)
    norm = np.linalg.norm(d_cam, axis=1)
    ok = norm >= min_step_m
    out[ok] = d_cam[ok] / norm[ok, None]
    return out


def travel_yaw_rad(
    R_0_i: np.ndarray, positions_m: np.ndarray, pitch_mount_rad: float, roll_mount_rad: float
) -> np.ndarray:
    """Camera yaw to the direction of travel per frame, (N,) float64 radians, NaN when standing still.

    The travel direction ``d_cam`` taken into the camera's level frame, ``d_level = R_cam_level.T @ d_cam``
    with the mounting tilt, and ``yaw = atan2(d_x, d_z)``: the forward vanishing point's yaw
    (``CONVENTIONS.md``, ``K @ R_cam_level @ Ry(yaw) @ [0, 0, 1]``) of the direction the car moves in.

    Parameters
    ----------
    R_0_i : (N, 3, 3) float64 pose rotations (frame ``i`` -> frame 0).
    positions_m : (N, 3) float64 camera centres in frame 0, m.
    pitch_mount_rad, roll_mount_rad : the mounting tilt ``Rz(roll) @ Rx(pitch)``, radians.
    """
    d_cam = travel_direction_cam(R_0_i, positions_m)
    d_level = d_cam @ R_cam_level_from_angles(pitch_mount_rad, roll_mount_rad)  # rows: R^T d
    return np.arctan2(d_level[:, 0], d_level[:, 2])
