import math

import numpy as np
import pytest

from geomono.metrics.attitude import (
    angle_diff_rad,
    ground_plane_attitude,
    horizon_auc,
    horizon_auc_trapezoid,
    horizon_error,
    perturbed_angles,
    recovered_perturbation_error,
)
from geomono.rotation import R_cam_level_from_angles, horizon_from_angles

K = np.array([[700.0, 0, 320], [0, 700.0, 240], [0, 0, 1.0]])


def test_angle_diff_wraps():
    assert angle_diff_rad(math.pi - 0.1, -math.pi + 0.1) == pytest.approx(-0.2)
    np.testing.assert_allclose(angle_diff_rad(np.array([0.3]), np.array([0.1])), [0.2])


def test_horizon_error_of_parallel_and_tilted_lines():
    a = np.array([0.0, 1.0, -100.0])  # v = 100
    b = np.array([0.0, 2.0, -2 * 148.0])  # v = 148, any scale
    assert horizon_error(a, b, 640, 480) == pytest.approx(48 / 480)
    tilted = np.array([-0.1, 1.0, -100.0])  # v = 100 + 0.1 u: gap largest at the right edge
    assert horizon_error(tilted, a, 640, 480) == pytest.approx(0.1 * 639 / 480)
    assert horizon_error(None, a, 640, 480) == math.inf
    assert horizon_error(a, a, 640, 480) == 0.0
    # QA (session 36): the vertical-line test depended on the scale (a scaled by 1e-13 read inf), and a vertical
    # true horizon gave NaN with numpy's warnings
    assert horizon_error(a * 1e-13, a, 640, 480) == 0.0
    assert horizon_error(np.array([1.0, 0.0, -320.0]), a, 640, 480) == math.inf
    for vertical in ([1.0, 0.0, 0.0], [1.0, 0.0, -320.0], [np.nan, 1.0, 0.0], [0.0, 0.0, 1.0]):
        with pytest.raises(ValueError, match="true horizon must be a finite, non-vertical line"):
            horizon_error(a, np.array(vertical), 640, 480)


def test_auc_limits_and_value():
    assert horizon_auc([0.0, 0.0]) == pytest.approx(1.0)
    assert horizon_auc([0.3, math.inf]) == 0.0
    # One perfect, one at 0.125: CDF 0.5 on [0, 0.125), 1 after: area (0.5*0.125 + 0.125) / 0.25 = 0.75.
    assert horizon_auc([0.0, 0.125]) == pytest.approx(0.75)
    # a failed frame or one past the cutoff counts in the denominator (QA, session 30: dropping them read 1.0 here)
    assert horizon_auc([0.0, math.inf]) == pytest.approx(0.5)
    assert horizon_auc([0.0, 0.3]) == pytest.approx(0.5)
    assert horizon_auc([0.1, math.nan, 0.3, 0.0]) == pytest.approx((0.6 + 1.0) / 4)


def test_trapezoid_auc_as_the_published_evaluations_integrate_it():
    assert horizon_auc_trapezoid([0.0, 0.0]) == pytest.approx(1.0)
    # points (0, 0.5), (0.125, 1), closed at (0.25, 1): (0.125 * 0.75 + 0.125 * 1) / 0.25 = 0.875 (exact: 0.75)
    assert horizon_auc_trapezoid([0.125, 0.0]) == pytest.approx(0.875)
    # one error past the cutoff: closed at (0.1 * 0.5 + 0.3 * 1) / 0.4 = 0.875, area 0.15 * (0.5 + 0.875) / 2
    assert horizon_auc_trapezoid([0.1, 0.3]) == pytest.approx(0.15 * 1.375 / 2 / 0.25)
    assert horizon_auc_trapezoid([0.1, math.inf]) == pytest.approx(0.15 * 1.5 / 2 / 0.25)
    assert horizon_auc_trapezoid([0.3, math.inf]) == 0.0
    # below the cutoff it exceeds the exact integral by (e_max - e_min) / (2 n cutoff)
    e = np.random.default_rng(0).uniform(0.0, 0.06, size=51)
    gap = (e.max() - e.min()) / (2 * 51 * 0.25)
    assert horizon_auc_trapezoid(e) - horizon_auc(e) == pytest.approx(gap)


def test_recovered_perturbation_is_exact_for_composed_rotation():
    p0, r0 = math.radians(1.0), math.radians(-0.5)
    dp, dr = math.radians(0.8), math.radians(1.2)
    pw, rw = perturbed_angles(p0, r0, dp, dr)
    e = recovered_perturbation_error((p0, r0), (pw, rw), (dp, dr))
    np.testing.assert_allclose(e, 0.0, atol=1e-12)
    # And for small angles this is nearly the plain difference.
    assert abs((pw - p0) - dp) < math.radians(0.05) and abs((rw - r0) - dr) < math.radians(0.05)


@pytest.mark.parametrize("angles_deg", [(1.0, -0.5, 0.8, 1.2), (10.0, 10.0, -6.0, 8.0), (-3.0, 4.0, 5.0, 5.0)])
def test_perturbed_angles_are_those_of_the_road_normal_the_perturbed_camera_sees(angles_deg):
    # QA (session 30): the rotations composed in the other order passed the test above (it used perturbed_angles for
    # its own expectation); here the road's down direction in the camera, d = Rz(r) Rx(p) e_y = (-sin r cos p,
    # cos r cos p, sin p) (CONVENTIONS.md), is rotated by the perturbation and read back as asin(d_z), atan2(-d_x, d_y)
    p0, r0, dp, dr = np.radians(angles_deg)
    d = np.array([-math.sin(r0) * math.cos(p0), math.cos(r0) * math.cos(p0), math.sin(p0)])
    Rx = np.array([[1, 0, 0], [0, math.cos(dp), -math.sin(dp)], [0, math.sin(dp), math.cos(dp)]])
    Rz = np.array([[math.cos(dr), -math.sin(dr), 0], [math.sin(dr), math.cos(dr), 0], [0, 0, 1]])
    n = Rz @ Rx @ d  # the perturbed camera sees X_cam' = R_pert X_cam
    pitch, roll = perturbed_angles(p0, r0, dp, dr)
    assert pitch == pytest.approx(math.asin(n[2]), abs=1e-12)
    assert roll == pytest.approx(math.atan2(-n[0], n[1]), abs=1e-12)


def test_horizon_error_zero_for_same_attitude():
    line = horizon_from_angles(0.1, 0.05, K)
    assert horizon_error(-line * 3, line, 640, 480) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("pitch_deg, roll_deg", [(0.0, 0.0), (1.5, -3.0), (-4.0, 2.0), (10.0, 8.0)])
def test_ground_plane_attitude_recovers_the_camera_attitude(pitch_deg, roll_deg):
    # points on the road plane (y = 1.65 m in the level frame), seen by a camera with R_cam_level
    rng = np.random.default_rng(4)
    level = np.column_stack([rng.uniform(-10, 10, 12), np.full(12, 1.65), rng.uniform(5, 50, 12)])
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    cam = level @ R_cam_level_from_angles(p, r).T
    g = ground_plane_attitude(cam)
    assert g.pitch_rad == pytest.approx(p, abs=1e-12) and g.roll_rad == pytest.approx(r, abs=1e-12)
    assert g.pitch_std_rad < 1e-9 and g.roll_std_rad < 1e-9 and g.rms_m < 1e-9
    # 5 cm of label noise: the stds describe the scatter of the estimates over noise draws
    draws = [ground_plane_attitude(cam + rng.normal(0, 0.05, cam.shape)) for _ in range(300)]
    est = np.array([(d.pitch_rad, d.roll_rad) for d in draws])
    std = np.array([(d.pitch_std_rad, d.roll_std_rad) for d in draws])
    assert np.allclose(est.mean(axis=0), [p, r], atol=0.002)
    assert np.all(np.abs(np.median(std, axis=0) / est.std(axis=0) - 1.0) < 0.35)
    # a row of cars along a straight kerb does not fix the plane (it returned wrong angles with zero stds)
    row = np.column_stack([np.linspace(-8, 8, 9), np.full(9, 1.65), np.linspace(10, 40, 9)])
    with pytest.raises(ValueError, match="one line"):
        ground_plane_attitude(row @ R_cam_level_from_angles(p, r).T)
    with pytest.raises(ValueError):
        ground_plane_attitude(cam[:3])


@pytest.mark.parametrize("pitch_deg", [3.0, 10.0])
def test_ground_plane_stds_are_the_fits_residual_variance_through_the_angles_sensitivity(pitch_deg):
    # First order, an angle's variance is sigma^2 sum_i (d angle / d y_i)^2: the fitted angle's sensitivity to each
    # point's height (central differences through the function itself; the fit is linear in the heights) times the
    # residual variance over N - 3 degrees of freedom (rms^2 N / (N - 3)). At a roll of 30 deg, d roll / d a =
    # 1 / (1 + a^2) = 0.75 differs from 1 / sqrt(1 + a^2) = 0.87 and from 1 (the small-angle forms); the pitch's
    # std taken as b's alone over |n| was 2.3 % low there (the mutation audit, session 31).
    rng = np.random.default_rng(7)
    level = np.column_stack([rng.uniform(-10, 10, 10), np.full(10, 1.65), rng.uniform(5, 50, 10)])
    R = R_cam_level_from_angles(math.radians(pitch_deg), math.radians(30.0))
    cam = level @ R.T + rng.normal(0, 0.05, (10, 3))
    g = ground_plane_attitude(cam)
    var = g.rms_m**2 * len(cam) / (len(cam) - 3)
    h = 1e-6
    for angle in ("roll", "pitch"):
        slope = []
        for i in range(len(cam)):
            up, down = cam.copy(), cam.copy()
            up[i, 1] += h
            down[i, 1] -= h
            delta = getattr(ground_plane_attitude(up), f"{angle}_rad") - getattr(
                ground_plane_attitude(down), f"{angle}_rad"
            )
            slope.append(delta / (2 * h))
        std = getattr(g, f"{angle}_std_rad")
        assert std == pytest.approx(math.sqrt(var * np.sum(np.square(slope))), rel=1e-5), angle
        assert std > 1e-4  # the noise is seen (0.05 m on 10 points)
