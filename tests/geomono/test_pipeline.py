import math
import time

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

    def slow_source(img, intr):  # 20 ms: the timing must see it (">= 0" could not fail; audit, session 33)
        calls.append(1)
        time.sleep(0.02)
        return true_att

    res = detect_frame(tilted, INTR, det, slow_source)
    assert calls == [1] and 20.0 <= res.time_ms["attitude_ms"] < 2000.0
    assert detect_frame(tilted, INTR, det, true_att).time_ms["attitude_ms"] == 0.0  # a given attitude costs nothing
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


def test_dontcare_and_zero_area_boxes_move_with_their_pixels_and_a_valid_nan_attitude_is_refused():
    # QA (session 25): DontCare regions and zero-area boxes kept their rectified-image pixels in the camera frame
    # (40 px off at 3 / 2 deg), and a zero-area box the camera never saw was kept; a "valid" NaN attitude wrote
    # NaN boxes.
    att = Attitude(pitch_rad=math.radians(3.0), roll_rad=math.radians(2.0), valid=True)
    dontcare = KittiObject("DontCare", -1, -1, -10, (500.0, 150.0, 600.0, 250.0), (-1, -1, -1), (-1000,) * 3, -10)
    point = car(1.0, 20.0).with_(bbox=(550.0, 200.0, 550.0, 200.0))
    blank = np.zeros((375, 1242, 3), np.uint8)
    res = detect_frame(blank, INTR, lambda image, intr: [dontcare, point], att)
    H = INTR.K @ res.R_cam_level @ np.linalg.inv(INTR.K)
    corners = np.array([[500, 150, 1], [600, 150, 1], [600, 250, 1], [500, 250, 1], [550, 200, 1]], float) @ H.T
    uv = corners[:, :2] / corners[:, 2:]
    moved_dc, moved_point = res.objects_cam
    np.testing.assert_allclose(moved_dc.bbox, [*uv[:4].min(axis=0), *uv[:4].max(axis=0)], atol=1e-9)
    np.testing.assert_allclose(moved_point.bbox, [*uv[4], *uv[4]], atol=1e-9)
    assert abs(moved_dc.bbox[1] - 108.0) < 2.0  # the shift is real: about 42 px up
    unseen = point.with_(bbox=(600.0, 2.0, 600.0, 2.0))  # maps above the image at 12 deg
    res = detect_frame(blank, INTR, lambda image, intr: [unseen], Attitude(math.radians(12), 0.0, valid=True))
    assert res.objects_cam == [] and res.objects_level == []
    with pytest.raises(ValueError, match="non-finite"):
        detect_frame(blank, INTR, lambda image, intr: [], Attitude(pitch_rad=math.nan, roll_rad=0.0, valid=True))


def test_a_box_behind_the_tilted_camera_is_dropped_not_made_the_whole_image():
    # QA (session 25): at 78 deg of pitch two corners of a top-row box lie behind the camera (depth -0.026) and
    # the others at v = -17478: dividing by the negative depth made it the full-image box, and it was kept.
    from geomono.boxes import box_through_homography
    from geomono.rotation import H_cam_level

    H = H_cam_level(INTR.K, R_cam_level_from_angles(math.radians(78.0), 0.0))
    assert box_through_homography((500.0, 0.0, 600.0, 50.0), H, 1242, 375) == (None, 0.0)
    res = detect_frame(
        np.zeros((375, 1242, 3), np.uint8),
        INTR,
        lambda image, intr: [car(0.0, 30.0).with_(bbox=(500.0, 0.0, 600.0, 50.0))],
        Attitude(pitch_rad=math.radians(78.0), roll_rad=0.0, valid=True),
    )
    assert res.objects_cam == []
    # partly behind (a 150-deg lens at -50 deg): the part in front is kept, cut at the near plane; it runs from
    # the top's image (v = 211) down and off the image. Dividing by the bottom's negative depth gave v 0..211.
    K = Intrinsics(200.0, 200.0, 621.0, 187.0, 1242, 375).K
    H = H_cam_level(K, R_cam_level_from_angles(math.radians(-50.0), 0.0))
    depth = (np.array([[621.0, 0.0, 1.0], [621.0, 374.0, 1.0]]) @ H.T)[:, 2]
    assert depth[0] > 0 > depth[1]  # the column's top in front of the camera, its bottom behind
    box, inside = box_through_homography((611.0, 0.0, 631.0, 374.0), H, 1242, 375)
    assert box is not None and abs(box[1] - 211.0) < 1.0 and box[3] == 374.0 and 0.0 < inside < 0.1


def test_ground_frame_helpers():
    obj = car(1.0, 25.0)
    assert level_to_ground(obj).location[1] == pytest.approx(0.0)
    high = obj.with_(location=(1.0, 1.5, 25.0))
    snapped = snap_to_ground(high)
    assert snapped.location[1] == pytest.approx(1.65)
    assert snapped.location[2] == pytest.approx(25.0 * 1.65 / 1.5)
