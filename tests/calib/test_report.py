import math

import numpy as np
import pytest

from calib.reference import R_batch_from_angles
from calib.report import angular_error_per_m

DEG = math.pi / 180


def test_angular_error_per_metre():
    d = np.array([0.0, 50.0, 100.0, 250.0])
    straight = np.zeros(4)
    A = R_batch_from_angles(np.zeros(4), np.zeros(4), straight)
    assert angular_error_per_m(d, A, A).deg_per_m == pytest.approx(0.0, abs=1e-12)
    # Driving straight, a constant tilt bias cancels in the relative rotations.
    E = R_batch_from_angles(np.full(4, 0.5 * DEG), np.full(4, 0.2 * DEG), straight)
    s = angular_error_per_m(d, A, E)
    assert s.deg_per_m == pytest.approx(0.0, abs=1e-9)
    # 100 m segments start at frames 0, 1, 2 and end at 2, 3, 3; 200 m from 0 and 1 end at 3: 4 distinct pairs.
    assert s.n_segments == 4
    # Turning, it does not: the devkit error angle(dR_ref^T dR_est) is not invariant to a camera-frame bias.
    turning = np.array([0.0, 0.3, 0.6, 1.0])
    A_t = R_batch_from_angles(np.zeros(4), np.zeros(4), turning)
    E_t = R_batch_from_angles(np.full(4, 0.5 * DEG), np.full(4, 0.2 * DEG), turning)
    assert angular_error_per_m(d, A_t, E_t).deg_per_m > 1e-3
    # A 0.5 deg pitch error on frame 2 only, 100 m segments: (0, 2) 100 m errs 0.5 deg, (1, 3) 200 m errs 0,
    # (2, 3) 150 m errs 0.5 deg.
    E = R_batch_from_angles(np.array([0, 0, 0.5 * DEG, 0]), np.zeros(4), straight)
    s = angular_error_per_m(d, A, E, lengths_m=(100.0,))
    assert s.n_segments == 3
    assert s.deg_per_m == pytest.approx((0.5 / 100 + 0.0 + 0.5 / 150) / 3, rel=1e-6)
    assert s.mean_length_m == pytest.approx(150.0)
    assert angular_error_per_m(d[:2], A[:2], E[:2]).deg_per_m is None
    # a tiny error is measured, not read as 0 (QA, session 30: acos of the trace read 1e-9 rad as 0, 1e-7 1.2 % low)
    for err_rad in (1e-9, 1e-7):
        E = R_batch_from_angles(np.array([0, 0, err_rad, 0]), np.zeros(4), straight)
        s = angular_error_per_m(d, A, E, lengths_m=(100.0,))
        assert s.deg_per_m == pytest.approx(math.degrees(err_rad) * (1 / 100 + 1 / 150) / 3, rel=1e-6)


def test_angular_error_divides_by_the_distance_driven_and_counts_each_pair_once():
    # Sparse estimated frames: two frames 150 m apart, a 0.3 deg pitch error on the second. The devkit would
    # divide by the nominal 100 m (and, for lengths 100 and 120, count the one error twice); here it is one
    # segment over the 150 m driven (module docstring).
    d = np.array([0.0, 150.0])
    A = R_batch_from_angles(np.zeros(2), np.zeros(2), np.zeros(2))
    E = R_batch_from_angles(np.array([0.0, 0.3 * DEG]), np.zeros(2), np.zeros(2))
    for lengths in ((100.0,), (100.0, 120.0)):
        s = angular_error_per_m(d, A, E, lengths_m=lengths)
        assert s.n_segments == 1 and s.lengths_m == lengths
        assert s.deg_per_m == pytest.approx(0.3 / 150.0, rel=1e-9)
        assert s.mean_length_m == pytest.approx(150.0)


def test_the_z_rms_of_tiny_stds_is_a_number_without_a_warning():
    # QA (session 37): stds of 1e-300 rad overflowed the square (a RuntimeWarning) and the z-RMS became null
    import warnings

    from calib.report import residual_stats

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        z = residual_stats(np.array([1e-3, 2e-3]), np.array([1e-300, 1e-300])).z_rms
    assert z == pytest.approx(math.sqrt(2.5) * 1e297, rel=1e-12)
    assert residual_stats(np.array([1e-3, 2e-3]), np.array([1e-3, 1e-3])).z_rms == pytest.approx(math.sqrt(2.5))
