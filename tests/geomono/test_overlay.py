"""``geomono.overlay.draw_overlay``: the run's overlay frame."""

import numpy as np
import pytest

from geomono.camera import Intrinsics
from geomono.kitti import KittiObject
from geomono.overlay import draw_overlay


def _box_columns(frame: np.ndarray) -> float:
    """Mean column of the drawn pixels in the image's lower half (below the text, left of the inset)."""
    h, w = frame.shape[:2]
    ys, xs = np.nonzero(frame[h // 2 :, : w // 2].any(axis=2))
    return float(xs.mean())


def test_boxes_are_projected_from_the_image_camera_with_its_offset():
    # A run's detections are in the labels' frame of a KITTI camera 2 (geomono.runner.Camera.t_cam_m); the
    # overlay drew them as if they were in the camera's own frame, 5-6 px aside at 8 m.
    intr = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    car = KittiObject("Car", 0.0, 0, 0.0, (400.0, 150.0, 500.0, 250.0), (1.5, 1.6, 3.9), (-2.0, 1.6, 8.0), 0.0, 0.9)
    record = {"index": 0, "t_s": 0.0, "valid": True}
    image = np.zeros((375, 1242, 3), np.uint8)
    t = np.array([0.06, 0.0, 0.0])
    plain = draw_overlay(image, record, intr, [car])
    offset = draw_overlay(image, record, intr, [car], cam_offset_m=t)
    assert _box_columns(offset) - _box_columns(plain) == pytest.approx(721.5 * 0.06 / 8.0, abs=1.5)


def test_a_frame_too_small_for_the_inset_is_drawn_without_it():
    # a 12 px tall frame with a detection: the bird's-eye inset (16 px at least) did not fit and raised
    intr = Intrinsics(50.0, 50.0, 40.0, 6.0, 80, 12)
    car = KittiObject("Car", 0.0, 0, 0.0, (10.0, 2.0, 30.0, 10.0), (1.5, 1.6, 3.9), (0.0, 1.6, 20.0), 0.0, 0.9)
    frame = draw_overlay(np.zeros((12, 80, 3), np.uint8), {"index": 0, "t_s": 0.0}, intr, [car])
    assert frame.shape == (12, 80, 3)
    # a frame 60 px wide has no room for the inset either, and its box is drawn below the text
    intr = Intrinsics(50.0, 50.0, 30.0, 60.0, 60, 100)
    car = KittiObject("Car", 0.0, 0, 0.0, (20.0, 60.0, 40.0, 90.0), (1.5, 1.6, 3.9), (0.0, 1.6, 5.0), 0.0, 0.9)
    record = {"index": 0, "t_s": 0.0}
    blank = draw_overlay(np.zeros((100, 60, 3), np.uint8), record, intr, [])
    frame = draw_overlay(np.zeros((100, 60, 3), np.uint8), record, intr, [car])
    drawn = np.nonzero((frame != blank).any(axis=2))
    assert len(drawn[0]) > 20 and drawn[0].min() >= 60  # the box's pixels, under the text box's 62 rows
    assert 20 <= np.median(drawn[1]) <= 40


def test_the_horizon_is_drawn_where_the_line_runs():
    # QA (session 30): the left end at v = +c / b instead of -c / b (hundreds of px off) passed every test
    from geomono.overlay import _line_endpoints

    line = np.array([-0.05, 1.0, -120.0])  # v = 120 + 0.05 u
    (u0, v0), (u1, v1) = _line_endpoints(line, 1242, 375)
    assert (u0, v0) == (0, 120) and (u1, v1) == (1241, round(120 + 0.05 * 1241))
    assert _line_endpoints(np.array([1.0, 0.0, -300.0]), 1242, 375) is None  # a vertical line
