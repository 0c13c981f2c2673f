import numpy as np

from calib.calibration import CalibrateConfig, calibrate
from calib.simulate import DriveConfig, simulate_drive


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
