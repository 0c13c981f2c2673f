import math

import numpy as np
import pytest
from helpers_synth import CAM, car, render_objects, view

from geomono.boxes import alpha_from_rotation_y, transform_point
from geomono.kitti import KittiObject
from geomono.rotation import R_cam_level_from_angles
from geomono.synth.labels import VISIBLE_FULL, VISIBLE_PARTLY, occlusion_level, transform_object


def test_occlusion_levels_from_visible_fraction():
    assert occlusion_level(1.0) == 0
    assert occlusion_level(VISIBLE_FULL) == 0
    assert occlusion_level(VISIBLE_FULL - 0.01) == 1
    assert occlusion_level(VISIBLE_PARTLY) == 1
    assert occlusion_level(VISIBLE_PARTLY - 0.01) == 2
    assert occlusion_level(0.0) == 2


def test_label_transform_and_its_inverse():
    rng = np.random.default_rng(4)
    t = CAM.t_m
    for _ in range(50):
        R = R_cam_level_from_angles(*np.radians(rng.normal(0, 2, 2)))
        loc, ry = tuple(rng.uniform([-10, 1, 5], [10, 2, 60])), float(rng.uniform(-math.pi, math.pi))
        alpha = alpha_from_rotation_y(ry, loc[0], loc[2])  # alpha follows the turn from the label's own
        obj = KittiObject("Car", 0.1, 1, alpha, (10, 20, 30, 40), (1.5, 1.6, 4.0), loc, ry)
        moved = transform_object(obj, R, t)
        back = transform_object(moved, R.T, t)
        np.testing.assert_allclose(back.location, obj.location, atol=1e-9)
        # The heading is the rotated axis projected on the new x-z plane (an upright KITTI box), so the
        # inverse recovers it to second order in the angle only: ~1e-4 rad for rotations of 2 degrees.
        angle = math.acos((np.trace(R) - 1) / 2)
        assert abs(math.remainder(back.rotation_y - obj.rotation_y, 2 * math.pi)) < angle**2 + 1e-12
        # The moved point is the rotation about camera 2's centre.
        np.testing.assert_allclose(np.array(moved.location) + t, R @ (np.array(obj.location) + t), atol=1e-12)
        ray = math.atan2(moved.location[0], moved.location[2])
        assert abs(math.remainder(moved.alpha - (moved.rotation_y - ray), 2 * math.pi)) < 1e-9
        # Small rotations change the heading by at most about the rotation angle.
        assert abs(math.remainder(moved.rotation_y - obj.rotation_y, 2 * math.pi)) < math.radians(8)
    assert transform_object(KittiObject("DontCare", bbox=(1, 2, 3, 4)), R, t).bbox == (1, 2, 3, 4)
    np.testing.assert_allclose(transform_point(np.zeros((2, 3)), np.eye(3), t), 0.0, atol=1e-15)


def test_lone_car_is_fully_visible_and_untruncated():
    _, ids, lab, lab_level, info = render_objects([car(0.0, 15.0)], view())
    assert len(lab) == 1 and lab[0].type == "Car"
    assert lab[0].occluded == 0 and lab[0].truncated == 0.0
    assert info[0]["visible_fraction"] > 0.99
    # The 2D box is the box of the object's pixels in the id buffer.
    vv, uu = np.nonzero(ids == 1)
    l, t, r, b = lab[0].bbox
    assert abs(uu.min() - l) <= 1.0 and abs(uu.max() - r) <= 1.0
    assert abs(vv.min() - t) <= 1.0 and abs(vv.max() - b) <= 1.0


def test_car_behind_a_car_is_occluded():
    objs = [car(0.0, 12.0, seed=1), car(0.8, 20.0, seed=2)]
    _, _, lab, _, info = render_objects(objs, view())
    assert [o.type for o in lab] == ["Car", "Car"]
    assert lab[0].occluded == 0
    assert lab[1].occluded == 2 and info[1]["visible_fraction"] < VISIBLE_PARTLY
    # Moving the far car half a lane aside leaves it partly occluded.
    objs = [car(0.0, 12.0, seed=1), car(1.6, 20.0, seed=2)]
    _, _, lab, _, info = render_objects(objs, view())
    assert lab[1].occluded == 1, info[1]
    # Almost hidden (under 10 % visible): DontCare.
    objs = [car(0.0, 12.0, seed=1), car(0.3, 20.0, seed=2)]
    _, _, lab, _, info = render_objects(objs, view())
    assert lab[1].type == "DontCare" and info[1]["visible_fraction"] < 0.1


def test_fully_hidden_object_is_not_labelled_and_far_object_is_dontcare():
    objs = [car(0.0, 8.0, dims=(1.9, 1.9, 4.5)), car(0.0, 14.0, dims=(1.3, 1.5, 3.5))]
    _, _, lab, _, _ = render_objects(objs, view())
    assert len(lab) == 1
    _, _, lab, lab_level, _ = render_objects([car(0.0, 75.0)], view(), depth_range=(3.0, 70.0))
    assert [o.type for o in lab] == ["DontCare"] and [o.type for o in lab_level] == ["DontCare"]
    assert lab[0].bbox[2] > lab[0].bbox[0]


@pytest.mark.parametrize("x, z", [(-8.5, 12.0), (-9.0, 12.0), (9.5, 10.0)])
def test_truncation_equals_the_fraction_outside_the_image(x, z):
    # Truncation of a car at the image border, checked against a render by a wider camera.
    obj = car(x, z, ry=-math.pi / 2 + 0.3)
    _, _, lab, _, _ = render_objects([obj], view())
    pad = 900
    wide = view(width=CAM.width + 2 * pad, cx=CAM.K[0, 2] + pad)
    _, ids, _, _, _ = render_objects([obj], wide)
    total = int((ids == 1).sum())
    inside = int((ids[:, pad : pad + CAM.width] == 1).sum())
    expected = 1.0 - inside / total
    assert 0.05 < expected < 0.95
    assert abs(lab[0].truncated - expected) < 0.01


def test_labels_follow_the_perturbed_camera():
    obj = car(2.0, 20.0)
    v = view(pitch_deg=2.0, roll_deg=-1.5)
    _, _, lab, lab_level, _ = render_objects([obj], v)
    cam = lab[0]
    P2 = CAM.P2
    # The bottom centre of the label_2 box projects by P2 where the perturbed camera sees the object's.
    uv_label = P2 @ np.append(cam.location, 1.0)
    uv_true = CAM.K @ v.R_cam_level @ (np.array(obj.location) + CAM.t_m)
    np.testing.assert_allclose(uv_label[:2] / uv_label[2], uv_true[:2] / uv_true[2], atol=1e-9)
    assert lab_level[0].location == obj.location
    # With pitch > 0 the image content moves up: the label_2 box lies above the level one.
    assert cam.bbox[1] < lab_level[0].bbox[1]


@pytest.mark.parametrize("sequence", [False, True])
def test_attitude_csv_holds_the_rotation_between_label_level_and_label_2(tmp_path, sequence):
    # QA (session 30): attitude.csv's roll written with the wrong sign passed every synth test (they read its format
    # only): here each row rotates a frame's label_level locations about camera 2's centre onto its label_2 ones
    from geomono.kitti import calib_camera_offset_m, read_attitude_csv, read_labels
    from geomono.synth import SynthConfig, write_dataset

    root = tmp_path / "s"
    write_dataset(root, 4, seed=12, cfg=SynthConfig(sigma_rad=math.radians(3.0)), preview=False, sequence=sequence)
    rows = read_attitude_csv(root / "attitude.csv")
    assert len(rows) == 4 and max(abs(r) for _, r in rows.values()) > math.radians(0.5)
    checked = 0
    for stem, (pitch, roll) in rows.items():
        t = calib_camera_offset_m(root / "calib" / f"{stem}.txt")
        R = R_cam_level_from_angles(pitch, roll)
        for level, cam in zip(
            read_labels(root / "label_level" / f"{stem}.txt"), read_labels(root / "label_2" / f"{stem}.txt")
        ):
            if level.type == "DontCare":
                continue
            np.testing.assert_allclose(cam.location, transform_point(np.array(level.location), R, t), atol=0.02)
            checked += 1
    assert checked >= 4
