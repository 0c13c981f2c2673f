import math

import numpy as np
import pytest

from geomono.attitude import Attitude
from geomono.boxes import box_2d_from_corners, object_corners, rotate_object
from geomono.camera import Intrinsics
from geomono.kitti import KittiObject
from geomono.pipeline import detect_frame, level_to_ground, snap_to_ground
from geomono.rectify import perturb_image
from geomono.rotation import R_cam_level_from_angles

INTR = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)


def car(x, z, ry=0.3):
    obj = KittiObject("Car", 0.0, 0, 0.0, (0, 0, 0, 0), (1.5, 1.7, 4.2), (x, 1.65, z), ry, 0.9)
    return obj.with_(bbox=box_2d_from_corners(object_corners(obj), INTR))


class BrightSpotDetector:
    """A trivial level-camera detector: one 'car' per bright marker, at 20 m on the road.

    It knows nothing about attitude; it shows that any (image, K) -> boxes callable plugs in.
    """

    def __call__(self, image, intr):
        mask = image[:, :, 2] > 200
        if not mask.any():
            return []
        v, u = np.nonzero(mask)
        uc, vc = u.mean(), v.mean()
        z = 20.0
        x = (uc - intr.cx) / intr.fx * z
        y = (vc - intr.cy) / intr.fy * z
        return [KittiObject("Car", 0, 0, 0, (0, 0, 0, 0), (1.5, 1.7, 4.2), (x, y, z), 0.0, 1.0)]


def test_plug_in_detector_sees_a_level_camera():
    # A marker on the road 20 m ahead, seen by a camera pitched and rolled.
    p, r = math.radians(1.5), math.radians(-1.0)
    R = R_cam_level_from_angles(p, r)
    X_level = np.array([2.0, 1.65, 20.0])
    level = np.zeros((375, 1242, 3), np.uint8)
    u, v = INTR.project(X_level[None])[0]
    level[int(round(v)) - 2 : int(round(v)) + 3, int(round(u)) - 2 : int(round(u)) + 3] = (0, 0, 255)
    tilted = perturb_image(level, INTR.K, R).image
    det = BrightSpotDetector()
    true_att = Attitude(pitch_rad=p, roll_rad=r, valid=True)
    res = detect_frame(tilted, INTR, det, true_att)
    assert res.rectified
    np.testing.assert_allclose(res.objects_level[0].location, X_level, atol=0.05)
    np.testing.assert_allclose(res.objects_cam[0].location, R @ X_level, atol=0.05)
    # Without rectification the same detector puts the marker off the road (it reads tilt as height).
    plain = detect_frame(tilted, INTR, det, None)
    assert not plain.rectified
    assert abs(plain.objects_cam[0].location[1] - 1.65) > 0.3
    # An invalid attitude leaves the image as it is.
    bad = detect_frame(tilted, INTR, det, Attitude.invalid("no lines"))
    assert not bad.rectified and bad.objects_cam[0].location == plain.objects_cam[0].location
    # The detector's rectified frame has its border filled from the image's edge, unless asked for black.
    seen = []

    def darkest(image, intr):
        seen.append(int(image.max(axis=2).min()))
        return []

    grey = np.full_like(tilted, 90)
    detect_frame(grey, INTR, darkest, true_att)
    detect_frame(grey, INTR, darkest, true_att, border="constant")
    assert seen == [90, 0]
    # An attitude source is called once per frame and timed.
    calls = []
    res = detect_frame(tilted, INTR, det, lambda img, intr: calls.append(1) or true_att)
    assert calls == [1] and res.time_ms["attitude_ms"] >= 0.0
    # intrinsics of another image size are refused (QA, session 23: re-tagged unscaled, a half-size image's marker
    # came out at x = -7.4 m instead of 2); intrinsics without a size are taken as the image's
    half = tilted[::2, ::2]
    with pytest.raises(ValueError, match="intrinsics are for a 1242x375 px image, this one is 621x188 px"):
        detect_frame(half, INTR, det, true_att)
    unsized = Intrinsics(INTR.fx, INTR.fy, INTR.cx, INTR.cy)
    np.testing.assert_allclose(
        detect_frame(tilted, unsized, det, true_att).objects_level[0].location, X_level, atol=0.05
    )


def test_rotate_back_matches_label_transform():
    p, r = math.radians(-0.7), math.radians(1.3)
    objs = [car(-3.0, 15.0), car(4.0, 30.0, -1.2)]

    def oracle(image, intr):
        return objs

    blank = np.zeros((375, 1242, 3), np.uint8)
    res = detect_frame(blank, INTR, oracle, Attitude(pitch_rad=p, roll_rad=r, valid=True))
    np.testing.assert_allclose(res.R_cam_level, R_cam_level_from_angles(p, r))
    expected = [rotate_object(o, res.R_cam_level, INTR) for o in objs]
    assert res.objects_cam == expected
    assert all(a.location != b.location for a, b in zip(res.objects_cam, objs))
    # About camera 2's centre when its offset is given; a level attitude changes no field at all,
    # the detector's 2D boxes included (so the camera frame scores a level camera as the level frame does).
    t = np.array([0.06, 0.0, 0.003])
    res_t = detect_frame(blank, INTR, oracle, Attitude(pitch_rad=p, roll_rad=r, valid=True), t_cam_m=t)
    assert res_t.objects_cam == [rotate_object(o, res.R_cam_level, INTR, t) for o in objs]
    level = detect_frame(blank, INTR, oracle, Attitude(pitch_rad=0.0, roll_rad=0.0, valid=True), t_cam_m=t)
    assert level.rectified
    for a, b in zip(level.objects_cam, objs):
        assert a.bbox == pytest.approx(b.bbox, abs=1e-9) and a.location == pytest.approx(b.location, abs=1e-12)


def test_a_detection_in_the_filled_border_is_not_in_the_camera_frame():
    # QA (session 13): at a large tilt the rectified image's top rows are filled border; a detection there
    # mapped above the camera's image, and its level-frame 2D box was kept where no object is.
    top = KittiObject("Car", 0.0, 0, 0.0, (600.0, 2.0, 640.0, 20.0), (1.5, 1.7, 4.2), (0.0, -3.0, 60.0), 0.0, 0.8)
    below = car(1.0, 20.0)
    blank = np.zeros((375, 1242, 3), np.uint8)
    res = detect_frame(
        blank,
        INTR,
        lambda image, intr: [top, below],
        Attitude(pitch_rad=12 * math.pi / 180, roll_rad=-8 * math.pi / 180, valid=True),
    )
    assert res.objects_level == [below]  # dropped from both frames: the camera saw nothing there
    assert res.objects_cam == [rotate_object(below, res.R_cam_level, INTR)]
    # a detector without 2D boxes (all zero) keeps its detections
    boxless = top.with_(bbox=(0.0, 0.0, 0.0, 0.0))
    res = detect_frame(blank, INTR, lambda image, intr: [boxless], res.attitude)
    assert len(res.objects_cam) == 1


def test_ground_frame_helpers():
    obj = car(1.0, 25.0)
    assert level_to_ground(obj).location[1] == pytest.approx(0.0)
    high = obj.with_(location=(1.0, 1.5, 25.0))
    snapped = snap_to_ground(high)
    assert snapped.location[1] == pytest.approx(1.65)
    assert snapped.location[2] == pytest.approx(25.0 * 1.65 / 1.5)
