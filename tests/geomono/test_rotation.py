import math

import numpy as np
import pytest

from geomono import rotation as rot

K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1.0]])


def random_angles(seed, n=50, max_deg=30.0):
    rng = np.random.default_rng(seed)
    return np.radians(rng.uniform(-max_deg, max_deg, size=(n, 3)))


def test_angles_R_round_trip():
    for p, r, y in random_angles(1):
        R = rot.R_cam_level_from_angles(p, r, y)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(rot.angles_from_R_cam_level(R), (p, r, y), atol=1e-12)


def test_horizon_round_trip_and_signs():
    for p, r, _ in random_angles(2):
        line = rot.horizon_from_angles(p, r, K)
        assert math.hypot(line[0], line[1]) == pytest.approx(1.0)
        np.testing.assert_allclose(rot.angles_from_horizon(line, K), (p, r), atol=1e-12)
        # The sign of the line does not matter.
        np.testing.assert_allclose(rot.angles_from_horizon(-3.0 * line, K), (p, r), atol=1e-12)
    # pitch > 0: horizon above the principal point; roll > 0: horizon descends to the right.
    line = rot.horizon_from_angles(math.radians(2.0), 0.0, K)
    assert rot.horizon_v_at(line, K[0, 2]) < K[1, 2]
    line = rot.horizon_from_angles(0.0, math.radians(3.0), K)
    assert rot.horizon_v_at(line, 1000.0) > rot.horizon_v_at(line, 100.0)
    # the documented sign, l[1] > 0, so that l @ p < 0 above the horizon (QA, session 30: the flipped sign passed)
    for p, r, _ in random_angles(3):
        line = rot.horizon_from_angles(p, r, K)
        v = rot.horizon_v_at(line, K[0, 2])
        assert line[1] > 0 and line @ [K[0, 2], v - 50.0, 1.0] < 0 < line @ [K[0, 2], v + 50.0, 1.0]


def test_horizon_contains_vanishing_points_of_level_directions():
    p, r = math.radians(3.0), math.radians(-2.0)
    line = rot.horizon_from_angles(p, r, K)
    for yaw in np.radians([-40, -5, 0, 10, 35]):
        vp = rot.vp_forward_from_angles(p, r, yaw, K)
        assert abs(line @ np.array([vp[0], vp[1], 1.0])) < 1e-9


def test_vp_forward_round_trip():
    for p, r, y in random_angles(3, max_deg=20.0):
        vp = rot.vp_forward_from_angles(p, r, y, K)
        np.testing.assert_allclose(rot.pitch_yaw_from_vp_forward(vp, K, roll_rad=r), (p, y), atol=1e-10)


def test_homography_inverse_and_exactness():
    rng = np.random.default_rng(4)
    R = rot.R_cam_level_from_angles(0.02, -0.015)
    H = rot.H_level_cam(K, R)
    np.testing.assert_allclose(H @ rot.H_cam_level(K, R), np.eye(3), atol=1e-12)
    # A level-frame point seen by the perturbed camera maps onto its level pixel, at any depth.
    X_level = np.column_stack([rng.uniform(-10, 10, 20), rng.uniform(-1, 2, 20), rng.uniform(3, 90, 20)])
    uv_level = (K @ X_level.T).T
    uv_cam = (K @ (R @ X_level.T)).T
    mapped = (H @ uv_cam.T).T
    np.testing.assert_allclose(mapped[:, :2] / mapped[:, 2:], uv_level[:, :2] / uv_level[:, 2:], atol=1e-8)


def test_rotation_angle():
    R = rot.rot_x(0.1)
    assert rot.rotation_angle_rad(np.eye(3), R) == pytest.approx(0.1)
    # a tiny angle is not 0 (acos of the trace read 1e-8 rad as 0: the numerics review of session 23), pi is pi
    tiny = rot.R_cam_level_from_angles(1e-8, 0.0)
    assert rot.rotation_angle_rad(np.eye(3), tiny) == pytest.approx(1e-8, rel=1e-6)
    assert rot.rotation_angle_rad(np.eye(3), rot.R_cam_level_from_angles(math.pi, 0.0)) == pytest.approx(math.pi)
