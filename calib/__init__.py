"""Calibration of attitude estimates against KITTI odometry ground-truth poses."""
