"""Camera attitude as rotations, horizons and vanishing points, per ``CONVENTIONS.md``.

``X_cam = R_cam_level @ X_level``, ``R_cam_level = Rz(roll) @ Rx(pitch)`` and, where yaw is
estimated, ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``. ``pitch > 0`` tilts the optical axis down to the road;
``roll > 0`` makes the horizon descend to the right. Angles in radians. Lines are 3-vectors with
``l @ [u, v, 1] = 0`` scaled to ``hypot(l[0], l[1]) = 1``.
"""

from __future__ import annotations

import math

import numpy as np


def rot_x(angle_rad: float) -> np.ndarray:
    """``Rx(a) = [[1, 0, 0], [0, cos a, -sin a], [0, sin a, cos a]]``, (3, 3) float64."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """``Ry(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]``, (3, 3) float64."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """``Rz(a) = [[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]]``, (3, 3) float64."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_cam_level_from_angles(pitch_rad: float, roll_rad: float, yaw_rad: float = 0.0) -> np.ndarray:
    """``R_cam_level = Rz(roll) @ Rx(pitch) @ Ry(yaw)``, (3, 3) float64 (level -> cam)."""
    return rot_z(roll_rad) @ rot_x(pitch_rad) @ rot_y(yaw_rad)


def angles_from_R_cam_level(R_cam_level: np.ndarray) -> tuple[float, float, float]:
    """Decompose ``R = Rz(roll) @ Rx(pitch) @ Ry(yaw)`` into ``(pitch, roll, yaw)`` radians.

    Exact inverse of :func:`R_cam_level_from_angles` for ``|pitch| < pi / 2``.
    Row 2 of R is ``[-cos p sin y, sin p, cos p cos y]`` and column 1 is ``[-sin r cos p, cos r cos p, sin p]``.

    Parameters
    ----------
    R_cam_level : (3, 3) float64 rotation, level -> cam.
    """
    R = np.asarray(R_cam_level, dtype=np.float64)
    pitch = math.asin(float(np.clip(R[2, 1], -1.0, 1.0)))
    yaw = math.atan2(-R[2, 0], R[2, 2])
    roll = math.atan2(-R[0, 1], R[1, 1])
    return pitch, roll, yaw


def road_normal_cam(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """The road normal (pointing down) in the cam frame: ``R_cam_level @ [0, 1, 0]``, (3,) float64."""
    return R_cam_level_from_angles(pitch_rad, roll_rad) @ np.array([0.0, 1.0, 0.0])


def normalize_line(line: np.ndarray) -> np.ndarray:
    """Scale a line 3-vector so that ``hypot(l[0], l[1]) = 1``, (3,) float64."""
    line = np.asarray(line, dtype=np.float64)
    return line / math.hypot(line[0], line[1])


def horizon_from_angles(pitch_rad: float, roll_rad: float, K: np.ndarray) -> np.ndarray:
    """The horizon line ``l = K^-T n_cam``, normalised, with ``l[1] > 0`` (so ``l @ p < 0`` above it).

    Parameters
    ----------
    K : (3, 3) float64 camera matrix.

    Returns
    -------
    (3,) float64 line in pixels.
    """
    n_cam = road_normal_cam(pitch_rad, roll_rad)
    line = np.linalg.solve(np.asarray(K, dtype=np.float64).T, n_cam)
    line = normalize_line(line)
    return line if line[1] >= 0 else -line


def angles_from_horizon(line: np.ndarray, K: np.ndarray) -> tuple[float, float]:
    """``(pitch, roll)`` radians from a horizon line in pixels: ``n_cam ~ K^T l``.

    The sign of ``l`` is free; the normal is taken to point down (``n_y > 0``). With
    ``n_cam = [-sin r cos p, cos r cos p, sin p]``: ``pitch = asin(n_z)``, ``roll = atan2(-n_x, n_y)``.

    Parameters
    ----------
    line : (3,) float64 horizon in pixels (any scale and sign).
    K : (3, 3) float64 camera matrix, px.
    """
    n = np.asarray(K, dtype=np.float64).T @ np.asarray(line, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n[1] < 0:
        n = -n
    pitch = math.asin(float(np.clip(n[2], -1.0, 1.0)))
    roll = math.atan2(-n[0], n[1])
    return pitch, roll


def horizon_v_at(line: np.ndarray, u: np.ndarray | float) -> np.ndarray | float:
    """Row ``v`` of the horizon at column(s) ``u``: ``v = -(a u + c) / b``.

    Parameters
    ----------
    line : (3,) float64 ``(a, b, c)`` in pixels.
    u : float or (N,) float64 column(s), px.

    Returns
    -------
    float or (N,) float64
        Row(s), px.
    """
    a, b, c = np.asarray(line, dtype=np.float64)
    return -(a * np.asarray(u, dtype=np.float64) + c) / b


def vp_forward_from_angles(pitch_rad: float, roll_rad: float, yaw_rad: float, K: np.ndarray) -> np.ndarray:
    """Forward vanishing point ``K @ R_cam_level @ Ry(yaw) @ [0, 0, 1]`` in pixels, (2,) float64 ``(u, v)``.

    Parameters
    ----------
    pitch_rad, roll_rad, yaw_rad : the attitude, radians.
    K : (3, 3) float64 camera matrix, px.
    """
    d = R_cam_level_from_angles(pitch_rad, roll_rad, yaw_rad) @ np.array([0.0, 0.0, 1.0])
    p = np.asarray(K, dtype=np.float64) @ d
    return p[:2] / p[2]


def pitch_yaw_from_vp_forward(vp_px: np.ndarray, K: np.ndarray, roll_rad: float = 0.0) -> tuple[float, float]:
    """``(pitch, yaw)`` radians from the forward vanishing point, given roll (default 0).

    One forward vanishing point fixes pitch and yaw, never roll: roll must come from elsewhere
    (the horizon, the vertical vanishing point or a prior). With ``d = Rz(roll)^T K^-1 [u, v, 1]``
    ``= Rx(p) [sin y, 0, cos y] = [sin y, -sin p cos y, cos p cos y]``.
    The vanishing point is taken in front of the camera.

    Parameters
    ----------
    vp_px : (2,) float64 ``(u, v)`` px.
    K : (3, 3) float64 camera matrix, px.
    roll_rad : the roll, radians.
    """
    u, v = float(vp_px[0]), float(vp_px[1])
    d = np.linalg.solve(np.asarray(K, dtype=np.float64), np.array([u, v, 1.0]))
    d = rot_z(roll_rad).T @ (d / np.linalg.norm(d))
    pitch = math.atan2(-d[1], d[2])
    yaw = math.atan2(d[0], math.hypot(d[1], d[2]))
    return pitch, yaw


def H_level_cam(K: np.ndarray, R_cam_level: np.ndarray) -> np.ndarray:
    """Rectifying homography ``K @ R_cam_level.T @ inv(K)``: perturbed-image pixels -> level-image pixels.

    Exact for every depth: the perturbation is a rotation about the optical centre.
    ``cv2.warpPerspective(img, H_level_cam, (W, H))`` renders the level image.

    Parameters
    ----------
    K : (3, 3) float64 camera matrix, px.
    R_cam_level : (3, 3) float64 rotation, level -> cam.

    Returns
    -------
    (3, 3) float64
        Perturbed-image px -> level-image px.
    """
    K = np.asarray(K, dtype=np.float64)
    return K @ np.asarray(R_cam_level, dtype=np.float64).T @ np.linalg.inv(K)


def H_cam_level(K: np.ndarray, R_cam_level: np.ndarray) -> np.ndarray:
    """Perturbing homography ``K @ R_cam_level @ inv(K)``: level-image pixels -> perturbed-image pixels.

    The inverse of :func:`H_level_cam` (same arguments, shapes and units): ``H_level_cam(K, R_cam_level.T)``.
    """
    return H_level_cam(K, np.asarray(R_cam_level, dtype=np.float64).T)


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations, radians.

    Parameters
    ----------
    R_a, R_b : (3, 3) float64 rotations.
    """
    R = np.asarray(R_a, dtype=np.float64).T @ np.asarray(R_b, dtype=np.float64)
    # atan2 of sin and cos: acos of the trace alone reads an angle under about 1e-8 rad as 0
    sin = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    return math.atan2(sin, (float(np.trace(R)) - 1.0) / 2.0)
