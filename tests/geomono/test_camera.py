import math

import numpy as np
import pytest

from geomono.camera import Intrinsics
from geomono.errors import CameraError


def test_project_unproject_round_trip():
    rng = np.random.default_rng(0)
    intr = Intrinsics(721.5, 720.0, 609.6, 172.9, 1242, 375)
    pts = np.column_stack([rng.uniform(-10, 10, 50), rng.uniform(-2, 3, 50), rng.uniform(2, 80, 50)])
    uv = intr.project(pts)
    back = intr.unproject(uv, pts[:, 2])
    np.testing.assert_allclose(back, pts, atol=1e-9)
    # one point as (3,) or (2,); any other shape is refused (QA, session 30: homogeneous (3, 4) points were reshaped
    # into four meaningless ones)
    np.testing.assert_allclose(intr.project(pts[0]), uv[:1])
    np.testing.assert_allclose(intr.unproject(uv[0], pts[0, 2]), pts[:1], atol=1e-9)
    with pytest.raises(ValueError, match=r"project: expected \(3,\) or \(N, 3\) coordinates, got shape \(3, 4\)"):
        intr.project(np.vstack([pts[:4].T, np.ones(4)])[:3])
    with pytest.raises(ValueError, match=r"unproject: expected .* got shape \(4, 3\)"):
        intr.unproject(np.column_stack([uv[:4], np.ones(4)]))


def test_scale_and_crop_keep_projection_consistent():
    intr = Intrinsics(700.0, 705.0, 600.0, 180.0, 1242, 375)
    pts = np.array([[1.0, 0.5, 10.0], [-3.0, 1.2, 25.0]])
    uv = intr.project(pts)
    half = intr.scaled(0.5, 0.25)
    np.testing.assert_allclose(half.project(pts), uv * [0.5, 0.25], atol=1e-9)
    assert half.size == (621, 94)
    crop = intr.cropped(100, 40, 500, 200)
    np.testing.assert_allclose(crop.project(pts), uv - [100, 40], atol=1e-9)


def test_fov_and_string():
    intr = Intrinsics.from_fov(90.0, 1000, 500)
    assert intr.fx == pytest.approx(500.0)
    assert intr.assumed
    assert (intr.cx, intr.cy) == (499.5, 249.5)
    s = Intrinsics.from_string("700, 701, 600.5, 180")
    assert (s.fx, s.fy, s.cx, s.cy) == (700.0, 701.0, 600.5, 180.0)


@pytest.mark.parametrize("text", ["1,2,3", "a,b,c,d", "0,700,600,180", "nan,700,600,180", "-5,700,1,1"])
def test_bad_intrinsics_raise(text):
    with pytest.raises(CameraError):
        Intrinsics.from_string(text)


def test_bad_fov_raises():
    for fov in (0.0, 180.0, math.nan, -10.0):
        with pytest.raises(CameraError):
            Intrinsics.from_fov(fov, 640, 480)


def test_focal_lengths_no_pinhole_camera_has_are_refused():
    # 1e-300 once overflowed inside the estimator (a numpy warning and "no non-degenerate sample")
    for fx in (1e-300, 1e300):
        with pytest.raises(CameraError, match="unknown size"):
            Intrinsics(fx, 700.0, 600.0, 180.0)
    # with the size: fx against the width and fy against the height, a view wider than 179.8 deg or
    # narrower than 0.006 deg on that axis
    with pytest.raises(CameraError, match=r"1242x375 image, a horizontal field of view of 179\.8 deg"):
        Intrinsics(1.0, 1.0, 600.0, 180.0, 1242, 375)
    with pytest.raises(CameraError, match=r"fy=5e\+06 px .* vertical field of view of 0\.004297 deg"):
        Intrinsics(700.0, 5e6, 600.0, 180.0, 1242, 375)
    Intrinsics(1.3, 0.4, 600.0, 180.0, 1242, 375)  # 179.8 deg each way: a fisheye's values, kept
    Intrinsics(1e7, 3e6, 600.0, 180.0, 1242, 375)
    # a field of view: the same bounds on the width's axis, whatever the height
    with pytest.raises(CameraError, match="179.9 deg is no pinhole camera's"):
        Intrinsics.from_fov(179.9, 1242, 375)
    with pytest.raises(CameraError, match="0.001 deg is no pinhole camera's"):
        Intrinsics.from_fov(0.001, 1242, 375)
    assert Intrinsics.from_fov(179.7, 1242, 375).fx == pytest.approx(1.63, abs=0.01)
    assert Intrinsics.from_fov(179.7, 200, 400).fy == pytest.approx(0.26, abs=0.01)  # portrait: kept
    assert Intrinsics.from_fov(70.0, 1, 1000).fx == pytest.approx(0.714, abs=1e-3)  # a sliver: kept
    # scaling keeps a plausible camera plausible
    assert Intrinsics(1.3, 1.3, 600.0, 180.0, 1242, 375).scaled(0.01).fx == pytest.approx(0.013)


def test_a_principal_point_no_camera_has_is_refused():
    # QA (session 30): cx=1e300 was only warned of (outside the image), then overflowed in the estimator
    for cx in (1e300, -2e9):
        with pytest.raises(CameraError, match="cx=.* no camera's principal point for an image of unknown size"):
            Intrinsics(700.0, 700.0, cx, 180.0)
    with pytest.raises(CameraError, match=r"cy=4e\+06 px .* 1242x375 image; expected within 3.75e\+06"):
        Intrinsics(700.0, 700.0, 600.0, 4e6, 1242, 375)
    Intrinsics(700.0, 700.0, -5000.0, 3e6, 1242, 375)  # outside the image, as a crop can put it: kept
    Intrinsics(700.0, 700.0, 9e8, 180.0)


def test_K_inverse():
    intr = Intrinsics(721.5, 720.0, 609.6, 172.9)
    np.testing.assert_allclose(intr.K @ intr.K_inv, np.eye(3), atol=1e-12)


def test_from_K_refuses_a_matrix_that_is_not_a_camera_matrix():
    K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
    assert Intrinsics.from_K(2.0 * K).cx == pytest.approx(609.6)  # a scaled K is the same camera
    for bad in (
        K.T,
        K + np.array([[0, 0, 0], [3.0, 0, 0], [0, 0, 0]]),
        K + np.array([[0, 0, 0], [0, 0, 0], [0, 1e-3, 0]]),
    ):
        # a transposed K read as cx = cy = 0; a K[1, 0] or K[2, 1] was dropped without a word
        with pytest.raises(CameraError, match="upper triangular"):
            Intrinsics.from_K(bad)


def test_image_sizes_are_whole_pixels_and_resize_factors_finite():
    # QA (session 36): a NaN width raised a bare ValueError from int(), 1242.9 was cut to 1242 and '1242' taken;
    # scaled(nan) raised the same bare ValueError
    for width in (float("nan"), 1242.9, "1242", True, math.inf):
        with pytest.raises(CameraError, match="width must be a whole number of pixels"):
            Intrinsics(700, 700, 600, 180, width=width, height=375)
    assert Intrinsics(700, 700, 600, 180, width=np.float64(1242.0), height=np.int64(375)).size == (1242, 375)
    intr = Intrinsics(700, 700, 600, 180, 1242, 375)
    for s in (float("nan"), 0.0, -1.0, math.inf):
        with pytest.raises(CameraError, match="a resize factor must be a finite positive number"):
            intr.scaled(s)
    assert intr.scaled(0.5).size == (621, 188)
