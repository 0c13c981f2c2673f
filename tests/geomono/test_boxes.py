import math

import numpy as np
import pytest

from geomono import boxes
from geomono.camera import Intrinsics
from geomono.kitti import KittiObject, parse_label_line, read_labels
from geomono.rotation import R_cam_level_from_angles


def test_alpha_round_trip():
    rng = np.random.default_rng(0)
    for ry, x, z in zip(rng.uniform(-3, 3, 30), rng.uniform(-20, 20, 30), rng.uniform(2, 60, 30)):
        a = boxes.alpha_from_rotation_y(ry, x, z)
        assert -math.pi <= a < math.pi
        assert boxes.wrap_angle(boxes.rotation_y_from_alpha(a, x, z) - ry) == pytest.approx(0.0, abs=1e-12)


def test_corners_geometry():
    c = boxes.box_corners((1.5, 1.8, 4.0), (1.0, 1.65, 20.0), 0.0)
    assert c[:, 1].max() == pytest.approx(1.65) and c[:, 1].min() == pytest.approx(0.15)
    assert c[:, 0].max() - c[:, 0].min() == pytest.approx(4.0)
    assert c[:, 2].max() - c[:, 2].min() == pytest.approx(1.8)
    # Heading vector points along the length axis.
    c = boxes.box_corners((1.5, 1.8, 4.0), (0, 0, 0), 0.7)
    front = c[[0, 1]].mean(axis=0)
    np.testing.assert_allclose(front / np.linalg.norm(front), boxes.heading_vector(0.7), atol=1e-12)


def test_corner_order_is_clockwise_from_above_from_the_front_left():
    # Seen from above (looking along +y, y down): screen right = +x, screen up = +z.
    c = boxes.box_corners((1.5, 1.8, 4.0), (0.0, 0.0, 0.0), 0.3)
    for face in (c[:4], c[4:]):
        x, z = face[:, 0], face[:, 2]
        signed_area = 0.5 * np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z)
        assert signed_area == pytest.approx(-4.0 * 1.8)  # negative: clockwise
    # Corner 0 is in front (along the heading) and on the left of it (left of +x is +z at ry = 0).
    heading = boxes.heading_vector(0.3)
    left = np.cross([0.0, -1.0, 0.0], heading)  # up x heading, up = -y
    assert c[0] @ heading > 0 and c[0] @ left > 0


def test_rotate_object_round_trip():
    obj = parse_label_line("Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59")
    R = R_cam_level_from_angles(math.radians(1.2), math.radians(-0.8))
    intr = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    there = boxes.rotate_object(obj, R, intr)
    back = boxes.rotate_object(there, R.T, intr)
    np.testing.assert_allclose(back.location, obj.location, atol=1e-9)
    assert back.rotation_y == pytest.approx(obj.rotation_y, abs=1e-3)
    # pitch > 0 looks down: a distant box moves up the image by about f * pitch pixels.
    assert obj.bbox[1] - there.bbox[1] == pytest.approx(721.5 * math.radians(1.2), abs=3.0)


@pytest.mark.parametrize("angles_deg", [(0.0, 0.0, 17.0), (10.0, 10.0, 0.0), (-6.0, 8.0, 25.0)])
def test_rotated_heading_is_the_rotated_boxs_length_axis(angles_deg):
    # QA (session 30): rotate_object's heading turned by R.T instead of R passed every test (the round trip
    # undoes either, the other checks derived the expected value from rotate_object itself); here it comes from the
    # rotated corners: the axis from the back face's centre to the front face's, projected onto the new x-z plane
    obj = parse_label_line("Car 0.00 0 -0.69 587.01 173.33 614.12 200.12 1.65 1.67 3.64 2.40 1.71 16.70 0.9")
    R = R_cam_level_from_angles(*np.radians(angles_deg))
    t = np.array([0.06, -0.01, 0.003])
    there = boxes.rotate_object(obj, R, t_m=t)
    corners = boxes.transform_point(boxes.object_corners(obj), R, t)
    axis = corners[[0, 1, 4, 5]].mean(axis=0) - corners[[2, 3, 6, 7]].mean(axis=0)  # back -> front
    axis[1] = 0.0
    axis /= np.linalg.norm(axis)
    np.testing.assert_allclose(boxes.heading_vector(there.rotation_y), axis, atol=1e-12)
    if angles_deg[:2] == (0.0, 0.0):  # a yaw about y alone turns the heading by its angle
        assert boxes.wrap_angle(there.rotation_y - obj.rotation_y) == pytest.approx(math.radians(17.0), abs=1e-12)


def test_rotate_object_keeps_the_labels_own_alpha_and_turns_it_by_the_rotation():
    # KITTI's alpha is not exactly ry - atan2(x, z) (here 0.06 rad off): the identity keeps it.
    obj = parse_label_line("Car 0.00 0 -0.69 587.01 173.33 614.12 200.12 1.65 1.67 3.64 2.40 1.71 6.70 -0.40")
    assert obj.alpha != pytest.approx(boxes.alpha_from_rotation_y(obj.rotation_y, 2.40, 6.70), abs=0.05)
    assert boxes.rotate_object(obj, np.eye(3), t_m=np.array([0.06, 0.0, 0.0])).alpha == pytest.approx(-0.69, abs=1e-12)
    # A rotation moves alpha by what it moves the heading and the ray by, whatever the label's offset.
    R = R_cam_level_from_angles(math.radians(2.0), math.radians(-3.0), math.radians(5.0))
    there = boxes.rotate_object(obj, R)
    own = boxes.alpha_from_rotation_y(obj.rotation_y, *obj.location[::2])
    moved = boxes.alpha_from_rotation_y(there.rotation_y, *there.location[::2])
    assert boxes.wrap_angle(there.alpha - obj.alpha) == pytest.approx(boxes.wrap_angle(moved - own), abs=1e-12)
    assert abs(there.alpha - obj.alpha) > 5e-3  # a yaw turns heading and ray alike; the tilt does not
    # An unknown alpha (-10) is computed from the new heading.
    unknown = boxes.rotate_object(obj.with_(alpha=-10.0), R)
    assert unknown.alpha == pytest.approx(moved, abs=1e-12)


def test_rotate_object_2d_box_rules_and_camera_offset():
    obj = parse_label_line("Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59")
    intr = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    R = R_cam_level_from_angles(math.radians(1.2), math.radians(-0.8))
    # The identity keeps a detector's own 2D box under the default rule; projecting the 3D corners replaces it.
    assert boxes.rotate_object(obj, np.eye(3), intr).bbox == pytest.approx(obj.bbox, abs=1e-9)
    projected = boxes.box_2d_from_corners(boxes.object_corners(obj), intr)
    assert boxes.rotate_object(obj, np.eye(3), intr, box_2d="corners").bbox == pytest.approx(projected, abs=1e-9)
    assert np.abs(np.subtract(projected, obj.bbox)).max() > 0.5  # the two rules differ on this label
    # "pixels": the corners through K R K^-1, as geomono perturb moves a label's box.
    H = intr.K @ R @ np.linalg.inv(intr.K)
    moved, inside = boxes.box_through_homography(obj.bbox, H, 1242, 375)
    assert inside == pytest.approx(1.0)
    assert boxes.rotate_object(obj, R, intr).bbox == pytest.approx(moved, abs=1e-9)
    # A 1.2 deg roll-and-pitch grows the box by its corners' rotation, not more than a few px.
    assert 0.0 < (moved[3] - moved[1]) - (obj.bbox[3] - obj.bbox[1]) < 3.0
    # The rotation is about the image camera's centre, t from the label frame: that centre stays put.
    t = np.array([0.06, -0.0003, 0.0027])
    at_centre = obj.with_(location=tuple(-t))
    assert boxes.rotate_object(at_centre, R, t_m=t).location == pytest.approx(tuple(-t), abs=1e-12)
    # "corners" projects through the image camera, at X + t (P2 = K [I | t]): it dropped t, 5-6 px off at 8 m
    near = obj.with_(location=(1.0, 1.6, 8.0))
    P2 = np.hstack([intr.K, (intr.K @ t)[:, None]])
    X = np.hstack([boxes.object_corners(near), np.ones((8, 1))]) @ P2.T
    uv = X[:, :2] / X[:, 2:]
    expected = (*uv.min(axis=0), *uv.max(axis=0))
    assert boxes.rotate_object(near, np.eye(3), intr, t, box_2d="corners").bbox == pytest.approx(expected, abs=1e-9)
    there = boxes.rotate_object(obj, R, intr, t)
    np.testing.assert_allclose(there.location, R @ (np.array(obj.location) + t) - t, atol=1e-12)
    np.testing.assert_allclose(boxes.rotate_object(there, R.T, intr, t).location, obj.location, atol=1e-9)
    with pytest.raises(ValueError, match="box_2d"):
        boxes.rotate_object(obj, R, intr, box_2d="mapped")
    # Intrinsics without an image size: the mapped box is not clipped.
    sizeless = Intrinsics(721.5, 721.5, 609.6, 172.9)
    edge = obj.with_(bbox=(1230.0, 170.0, 1241.0, 200.0))
    right = boxes.rotate_object(edge, R_cam_level_from_angles(0.0, math.radians(-2.0)), sizeless).bbox
    assert right[2] > 1241.0


def test_projected_boxes_frame_real_2d_boxes(kitti_object_root):
    from geomono.kitti import intrinsics_from_calib

    errs = []
    for stem in ("000001", "000002", "000004"):
        intr = intrinsics_from_calib(kitti_object_root / "calib" / f"{stem}.txt", 1242, 375)
        for obj in read_labels(kitti_object_root / "label_2" / f"{stem}.txt"):
            if obj.type == "DontCare" or obj.truncated > 0:
                continue
            box = boxes.box_2d_from_corners(boxes.object_corners(obj), intr)
            errs.append(np.abs(np.array(box) - np.array(obj.bbox)).max())
    assert errs and np.median(errs) < 8.0  # K without P2's small baseline offset: a few px


def test_dontcare_untouched():
    obj = KittiObject("DontCare", bbox=(1, 2, 3, 4))
    assert boxes.rotate_object(obj, np.eye(3)) is obj


def test_clipping_a_polygon_puts_its_crossings_on_the_plane():
    # QA (session 30): a crossing point interpolated from the edge's other end passed every test (only boxes that
    # straddle the camera's z = 0 plane reach it)
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
    cut = boxes.clip_polygon(square, 0, 1.0)
    np.testing.assert_allclose(cut, [[1.0, 0.0], [4.0, 0.0], [4.0, 2.0], [1.0, 2.0]])
    tri = np.array([[0.0, 0.0, 1.0], [2.0, 4.0, 3.0], [-2.0, 2.0, -1.0]])
    below = boxes.clip_polygon(tri, 2, 0.5, keep_above=False)
    crossings = [p for p in below if not any(np.allclose(p, q) for q in tri)]
    assert len(crossings) == 2 and all(abs(p[2] - 0.5) < 1e-12 for p in crossings)
    for p in crossings:  # on an edge of the triangle
        assert any(np.allclose(np.cross(p - tri[i], tri[(i + 1) % 3] - tri[i]), 0.0) for i in range(3))
    assert boxes.clip_polygon(square, 1, 5.0).shape == (0, 2)


def test_2d_box_of_a_box_partly_behind_the_camera_covers_its_projected_geometry():
    # QA (session 36): the corners behind the near plane were dropped, and with them the nearest part of the
    # box: a car beside the camera (z from -1 to 3 m) got a box 385 px wide where its edges cover the image
    intr = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    corners = boxes.box_corners((1.5, 1.6, 4.0), (0.0, 1.5, 1.0), math.pi / 2)
    assert corners[:, 2].min() < 0 < corners[:, 2].max()
    # dense points of the twelve edges, cut at the near plane, as the reference
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8)]
    t = np.linspace(0.0, 1.0, 2001)[:, None]
    pts = np.concatenate([corners[i] + t * (corners[j] - corners[i]) for i, j in pairs])
    uv = intr.project(pts[pts[:, 2] >= boxes.NEAR_PLANE_M])
    left, top, right, bottom = boxes.box_2d_from_corners(corners, intr, clip=False)
    assert (left, top) == pytest.approx(tuple(uv.min(axis=0)), rel=1e-3)
    assert (right, bottom) == pytest.approx(tuple(uv.max(axis=0)), rel=1e-3)
    assert boxes.box_2d_from_corners(corners, intr) == pytest.approx((0.0, 172.9, 1241.0, 374.0))
    # a box wholly in front is its corners' box; wholly behind, None
    ahead = boxes.box_corners((1.5, 1.6, 4.0), (1.0, 1.5, 20.0), 0.3)
    uv = intr.project(ahead)
    assert boxes.box_2d_from_corners(ahead, intr) == pytest.approx((*uv.min(axis=0), *uv.max(axis=0)))
    assert boxes.box_2d_from_corners(ahead * [1, 1, -1], intr) is None
