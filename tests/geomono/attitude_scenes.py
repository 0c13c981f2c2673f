"""Seeded synthetic Manhattan scenes for the estimator's tests: segments of known directions, projected."""

from __future__ import annotations

import numpy as np

from geomono.rotation import R_cam_level_from_angles

K_KITTI = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
SIZE_KITTI = (1242, 375)


def manhattan_segments(
    rng: np.random.Generator,
    pitch_rad: float,
    roll_rad: float,
    yaw_rad: float,
    K: np.ndarray = K_KITTI,
    size: tuple[int, int] = SIZE_KITTI,
    per_axis: tuple[int, int, int] = (40, 40, 40),
    noise_px: float = 0.5,
    n_outliers: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """Project 3D segments along the level frame's x, y, z axes (rotated by yaw) into the camera.

    Returns ``(segments (N, 4) px, axis (N,) int: 0 lateral, 1 vertical, 2 forward, -1 outlier)``.
    """
    R = R_cam_level_from_angles(pitch_rad, roll_rad, yaw_rad)
    w, h = size
    segs, labels = [], []
    for axis, count in enumerate(per_axis):
        made = 0
        while made < count:
            centre = np.array([rng.uniform(-15, 15), rng.uniform(-4, 3), rng.uniform(5, 60)])
            d = np.zeros(3)
            d[axis] = rng.uniform(1.0, 6.0)
            X = np.stack([centre - d / 2, centre + d / 2]) @ R.T  # level -> cam
            if np.any(X[:, 2] < 1.0):
                continue
            p = (K @ X.T).T
            p = p[:, :2] / p[:, 2:]
            if np.any(p < 0) or np.any(p[:, 0] > w - 1) or np.any(p[:, 1] > h - 1):
                continue
            if np.hypot(*(p[1] - p[0])) < 25:
                continue
            segs.append(p.ravel() + rng.normal(0, noise_px, 4))
            labels.append(axis)
            made += 1
    for _ in range(n_outliers):
        u0, v0 = rng.uniform(0, w - 1), rng.uniform(0, h - 1)
        ang, length = rng.uniform(0, np.pi), rng.uniform(25, 120)
        segs.append([u0, v0, u0 + length * np.cos(ang), v0 + length * np.sin(ang)])
        labels.append(-1)
    return np.asarray(segs, dtype=np.float64), np.asarray(labels)


def draw_segments(segments: np.ndarray, size: tuple[int, int], thickness: int = 2) -> np.ndarray:
    """A grey (H, W) uint8 image with the segments drawn white on a mid-grey background (anti-aliased)."""
    import cv2

    w, h = size
    img = np.full((h, w), 60, np.uint8)
    for s in segments:
        p0 = (int(round(s[0] * 16)), int(round(s[1] * 16)))
        p1 = (int(round(s[2] * 16)), int(round(s[3] * 16)))
        cv2.line(img, p0, p1, 220, thickness, cv2.LINE_AA, shift=4)
    return img
