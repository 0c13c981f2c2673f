import math

import numpy as np
from scipy.spatial.transform import Rotation

from calib.odometry import read_poses
from calib.reference import (
    R_batch_from_angles,
    angles_from_R_batch,
    implied_mount,
    interpolate_rotations,
    reference_attitude,
    travel_yaw_rad,
)
from calib.simulate import DriveConfig, simulate_drive
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level, rot_y

DEG = math.pi / 180


def test_batch_angles_match_scalar_functions():
    rng = np.random.default_rng(0)
    p, r, y = rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(-3, 3, 50)
    R = R_batch_from_angles(p, r, y)
    for k in range(50):
        np.testing.assert_allclose(R[k], R_cam_level_from_angles(p[k], r[k], y[k]), atol=1e-14)
    p2, r2, y2 = angles_from_R_batch(R)
    np.testing.assert_allclose(np.stack([p2, r2, y2]), np.stack([p, r, y]), atol=1e-12)


def test_frame_zero_has_the_mount_attitude():
    R_0_i = Rotation.random(5, random_state=1).as_matrix()
    R_0_i[0] = np.eye(3)
    ref = reference_attitude(R_0_i, 1.3 * DEG, -0.7 * DEG)
    assert math.isclose(ref.pitch_rad[0], 1.3 * DEG, abs_tol=1e-14)
    assert math.isclose(ref.roll_rad[0], -0.7 * DEG, abs_tol=1e-14)
    assert abs(ref.yaw_rad[0]) < 1e-14


def test_reference_follows_conventions_decomposition():
    # R_cam_i_level0 = T_0_i[:3,:3].T @ R_cam0_level0, decomposed as Rz(roll) Rx(pitch) Ry(yaw).
    R_0_i = Rotation.random(10, random_state=2).as_matrix()
    R_m = R_cam_level_from_angles(0.8 * DEG, 0.4 * DEG)
    ref = reference_attitude(R_0_i, 0.8 * DEG, 0.4 * DEG)
    for k in range(10):
        p, r, y = angles_from_R_cam_level(R_0_i[k].T @ R_m)
        assert math.isclose(ref.pitch_rad[k], p, abs_tol=1e-12)
        assert math.isclose(ref.roll_rad[k], r, abs_tol=1e-12)
        assert math.isclose(ref.yaw_rad[k], y, abs_tol=1e-12)


def test_simulated_drive_reference_is_the_true_attitude():
    drive = simulate_drive(DriveConfig(n_frames=300, noise_deg=0.0, outlier_fraction=0.0), seed=4)
    cfg = drive.config
    ref = reference_attitude(drive.poses.R_0_i, cfg.mount_pitch_deg * DEG, cfg.mount_roll_deg * DEG)
    np.testing.assert_allclose(ref.pitch_rad, drive.true_pitch_rad, atol=1e-10)
    np.testing.assert_allclose(ref.roll_rad, drive.true_roll_rad, atol=1e-10)
    # With the mount taken as level instead, the error is the mount's tilt (|(1.3, -0.7)| = 1.48 deg) turned
    # by the heading: its size stays, its pitch part changes sign as the car turns round.
    wrong = reference_attitude(drive.poses.R_0_i, 0.0, 0.0)
    dp, dr = drive.true_pitch_rad - wrong.pitch_rad, drive.true_roll_rad - wrong.roll_rad
    np.testing.assert_allclose(np.hypot(dp, dr), math.hypot(1.3, 0.7) * DEG, rtol=0.01)
    assert dp.max() > 1.2 * DEG and dp.min() < -1.2 * DEG


def test_implied_mount_is_exact_and_ignores_yaw():
    R_0_i = Rotation.random(40, random_state=5).as_matrix()
    pm, rm = 2.0 * DEG, -1.5 * DEG
    # Keep frames whose reference pitch is far from the +-90 degree singularity.
    ref = reference_attitude(R_0_i, pm, rm)
    ok = np.abs(ref.pitch_rad) < 1.2
    p_m, r_m = implied_mount(R_0_i[ok], ref.pitch_rad[ok], ref.roll_rad[ok])
    np.testing.assert_allclose(p_m, pm, atol=1e-10)
    np.testing.assert_allclose(r_m, rm, atol=1e-10)
    # Yaw of the mount changes only the reference yaw.
    R_m_yawed = R_cam_level_from_angles(pm, rm) @ rot_y(0.3)
    p, r, y = angles_from_R_batch(np.transpose(R_0_i, (0, 2, 1)) @ R_m_yawed)
    np.testing.assert_allclose(p[ok], ref.pitch_rad[ok], atol=1e-12)
    np.testing.assert_allclose(r[ok], ref.roll_rad[ok], atol=1e-12)


def test_interpolate_rotations():
    times = np.array([0.0, 1.0, 2.0])
    R = np.stack([np.eye(3), rot_y(0.2), rot_y(0.6)])
    q = np.array([0.0, 0.5, 1.0, 1.75, 2.5, -0.1])
    R_q, inside = interpolate_rotations(times, R, q)
    assert inside.tolist() == [True, True, True, True, False, False]
    np.testing.assert_allclose(R_q[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R_q[1], rot_y(0.1), atol=1e-12)
    np.testing.assert_allclose(R_q[2], rot_y(0.2), atol=1e-12)
    np.testing.assert_allclose(R_q[3], rot_y(0.5), atol=1e-12)


def test_travel_yaw_recovers_the_mounting_yaw():
    drive = simulate_drive(DriveConfig(n_frames=400, mount_yaw_deg=-1.2), seed=6)
    cfg = drive.config
    yaw = travel_yaw_rad(
        drive.poses.R_0_i, drive.poses.positions_m, cfg.mount_pitch_deg * DEG, cfg.mount_roll_deg * DEG
    )
    assert abs(math.degrees(np.nanmedian(yaw)) - (-1.2)) < 0.01


def test_real_sequence_06_reference(odometry_root):
    poses = read_poses(odometry_root / "poses" / "06.txt")
    ref = reference_attitude(poses.R_0_i, 0.0, 0.0)
    assert ref.pitch_rad[0] == 0.0 or abs(ref.pitch_rad[0]) < 1e-9
    # while the heading turns through 180 degrees, pitch and roll stay those of a road (at most 5.0 / 5.6 deg here):
    # an Euler order that leaks the heading into them reads tens of degrees (audit, session 33: the line above holds
    # for any order, KITTI's first pose being the identity)
    assert np.degrees(np.abs(ref.yaw_rad)).max() > 170.0
    assert np.degrees(np.abs(ref.pitch_rad)).max() < 8.0 and np.degrees(np.abs(ref.roll_rad)).max() < 8.0
    # Sequence 06 drives a loop: by frame 435 the heading has turned by about 180 degrees.
    assert abs(abs(math.degrees(ref.yaw_rad[435])) - 180.0) < 5.0
    # Consecutive frames (10 Hz) differ by a small fraction of a degree in pitch and roll.
    assert abs(math.degrees(ref.pitch_rad[436] - ref.pitch_rad[435])) < 0.2
    assert abs(math.degrees(ref.roll_rad[436] - ref.roll_rad[435])) < 0.2
    # The car moves forward along the camera's optical axis to within a few degrees.
    yaw = travel_yaw_rad(poses.R_0_i, poses.positions_m, 0.0, 0.0)
    assert abs(math.degrees(np.nanmedian(yaw))) < 2.0
