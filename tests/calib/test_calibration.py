import numpy as np

from calib.calibration import CalibrateConfig, calibrate
from calib.simulate import DriveConfig, simulate_drive
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level


def test_table_names_the_shortest_segment_length_searched():
    drive = simulate_drive(DriveConfig(), seed=0)
    result = calibrate(drive.estimates, drive.poses, drive.times_s, CalibrateConfig(segment_lengths_m=(5000.0, 6000.0)))
    assert result.segment_error.deg_per_m is None
    assert "no segment of >= 5000 m between estimated frames" in result.table()
    assert ">= 100 m" not in result.table()


def test_trajectories_come_from_the_association():
    drive = simulate_drive(DriveConfig(), seed=0)
    result = calibrate(drive.estimates, drive.poses, drive.times_s)
    T_ref, T_est = result.trajectories()
    a = result.association
    assert T_ref.shape == T_est.shape == (len(a.rows), 4, 4)
    # The reference is the matched poses; the estimate keeps their positions.
    np.testing.assert_allclose(T_ref[:, :3, :3], a.R_0_i, atol=1e-12)
    np.testing.assert_allclose(T_est[:, :3, 3], a.positions_m)
    # Its rotation R_m E_i^T carries each used frame's estimated pitch and roll, not the reference's.
    f = result.mount_fit
    R_m = R_cam_level_from_angles(f.pitch_rad, f.roll_rad)
    angles = np.array([angles_from_R_cam_level(R.T @ R_m)[:2] for R in T_est[:, :3, :3]])
    np.testing.assert_allclose(angles[:, 0], drive.estimates.pitch_rad[a.rows], atol=1e-9)
    np.testing.assert_allclose(angles[:, 1], drive.estimates.roll_rad[a.rows], atol=1e-9)
    assert np.degrees(np.max(np.abs(angles - _reference_angles(T_ref, R_m)))) > 1.0  # the drive's noisy estimates


def _reference_angles(T_ref, R_m):
    return np.array([angles_from_R_cam_level(R.T @ R_m)[:2] for R in T_ref[:, :3, :3]])


def test_noiseless_estimates_give_the_reference_trajectory():
    cfg = DriveConfig(noise_deg=0.0, outlier_fraction=0.0, invalid_fraction=0.0)
    drive = simulate_drive(cfg, seed=0)
    T_ref, T_est = calibrate(drive.estimates, drive.poses, drive.times_s).trajectories()
    np.testing.assert_allclose(T_est, T_ref, atol=1e-6)
