import math

import numpy as np
import pytest

from geomono.boxes import object_corners
from geomono.kitti import read_calib, read_labels
from geomono.rotation import R_cam_level_from_angles
from geomono.synth import SynthConfig, synth_frame, write_dataset
from geomono.synth.generate import KITTI_P2, CameraConfig

CLASSES = {"Car", "Pedestrian", "Cyclist", "DontCare"}


@pytest.fixture(scope="module")
def frames():
    cfg = SynthConfig()
    return cfg, [synth_frame(cfg, 7, i) for i in range(6)]


def _projected_rect(obj, P, W, H):
    c = object_corners(obj)
    uv = P @ np.c_[c, np.ones(8)].T
    uv = (uv[:2] / uv[2]).T
    l, t = uv.min(axis=0)
    r, b = uv.max(axis=0)
    return max(l, 0), max(t, 0), min(r, W - 1), min(b, H - 1)


def test_every_kitti_field_is_valid(frames):
    cfg, fs = frames
    W, H = cfg.camera.width, cfg.camera.height
    n = {"Car": 0, "Pedestrian": 0}
    for f in fs:
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
        assert len(f.labels_cam) == len(f.labels_level)
        for o, lv in zip(f.labels_cam, f.labels_level):
            assert o.type in CLASSES and lv.type == o.type
            l, t, r, b = o.bbox
            assert 0 <= l < r <= W - 1 and 0 <= t < b <= H - 1
            if o.type == "DontCare":
                continue
            n[o.type] = n.get(o.type, 0) + 1
            assert 0.0 <= o.truncated <= 1.0 and o.occluded in (0, 1, 2)
            assert -math.pi <= o.alpha <= math.pi and -math.pi <= o.rotation_y <= math.pi
            assert all(d > 0 for d in o.dimensions)
            assert cfg.min_depth_m <= lv.location[2] <= cfg.max_depth_m
            # alpha = rotation_y - atan2(x, z) (KITTI devkit), in both frames.
            for lab in (o, lv):
                d = lab.alpha - (lab.rotation_y - math.atan2(lab.location[0], lab.location[2]))
                assert abs(math.remainder(d, 2 * math.pi)) < 1e-9
            # Objects stand on the road: the level bottom centre lies on the road plane.
            assert abs(lv.location[1] - cfg.camera.cam_height_m) < 0.05
            assert o.dimensions == lv.dimensions
    assert n["Car"] >= 10 and n["Pedestrian"] >= 1


def test_projected_3d_boxes_frame_their_2d_boxes(frames):
    cfg, fs = frames
    W, H = cfg.camera.width, cfg.camera.height
    P = cfg.camera.P2
    checked = 0
    for f in fs:
        for o, lv in zip(f.labels_cam, f.labels_level):
            if o.type == "DontCare":
                continue
            # Level frame: the level camera is P2 itself, the object stands upright: exact framing.
            L, T, R, B = _projected_rect(lv, P, W, H)
            l, t, r, b = lv.bbox
            assert L <= l + 1e-6 and T <= t + 1e-6 and R >= r - 1e-6 and B >= b - 1e-6
            # Perturbed frame: the upright label_2 box differs from the (tilted) object by the small
            # tilt a KITTI label cannot carry; the frame holds to within a few pixels.
            L, T, R, B = _projected_rect(o, P, W, H)
            l, t, r, b = o.bbox
            tol = 3.0 + 0.04 * max(b - t, r - l)
            assert L <= l + tol and T <= t + tol and R >= r - tol and B >= b - tol
            checked += 1
    assert checked >= 10


def test_label_2_is_the_level_label_moved_by_the_attitude(frames):
    cfg, fs = frames
    t = cfg.camera.t_m
    for f in fs:
        R = R_cam_level_from_angles(f.pitch_rad, f.roll_rad)
        for o, lv in zip(f.labels_cam, f.labels_level):
            if o.type == "DontCare":
                continue
            np.testing.assert_allclose(o.location, R @ (np.array(lv.location) + t) - t, atol=1e-9)
    pitches = [f.pitch_rad for f in fs]
    assert len(set(pitches)) == len(pitches) and max(abs(p) for p in pitches) < math.radians(5)


def test_mounting_offset_and_zero_sigma():
    cfg = SynthConfig(
        sigma_rad=0.0, mount_pitch_rad=math.radians(2.0), mount_roll_rad=math.radians(-1.0), effects=False
    )
    f = synth_frame(cfg, 1, 0)
    assert math.isclose(f.pitch_rad, math.radians(2.0), abs_tol=1e-12)
    assert math.isclose(f.roll_rad, math.radians(-1.0), abs_tol=1e-12)


def test_dataset_layout_calib_and_determinism(tmp_path):
    cfg = SynthConfig(camera=CameraConfig(width=621, height=188, P2=KITTI_P2 * [[0.5], [0.5], [1.0]]))
    a = write_dataset(tmp_path / "a", 2, 5, cfg)
    write_dataset(tmp_path / "b", 2, 5, cfg)
    write_dataset(tmp_path / "c", 2, 6, cfg)
    root = tmp_path / "a"
    assert a.frames == 2
    for sub, ext in (("image_2", "png"), ("calib", "txt"), ("label_2", "txt"), ("label_level", "txt")):
        assert sorted(p.name for p in (root / sub).iterdir()) == [f"00000{i}.{ext}" for i in range(2)]
    lines = (root / "attitude.csv").read_text().splitlines()
    assert lines[0] == "frame,pitch_deg,roll_deg" and lines[1].startswith("000000,") and len(lines) == 3
    calib = read_calib(root / "calib" / "000000.txt")
    assert set(calib) == {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"}
    np.testing.assert_allclose(calib["P2"].reshape(3, 4), cfg.camera.P2, rtol=1e-11)
    read_labels(root / "label_2" / "000001.txt")
    for p in sorted(root.rglob("*")):
        if p.is_file():
            q = tmp_path / "b" / p.relative_to(root)
            assert p.read_bytes() == q.read_bytes(), p
    assert (root / "image_2" / "000000.png").read_bytes() != (tmp_path / "c" / "image_2" / "000000.png").read_bytes()


def test_cars_on_a_curve_follow_the_roads_tangent_where_they_stand():
    # place_objects heads every car along the road at its own arc length (plus a yaw of a few hundredths of a
    # radian): on a curve of 80 m radius the road ahead has turned by up to 0.9 rad from the ego car's heading,
    # and each car's heading must follow that turn (the tangent worked out from the circle's geometry)
    from helpers_synth import car_heading_errors, circular_road

    from geomono.synth import render as rnd
    from geomono.synth.generate import place_objects
    from geomono.synth.world import make_road

    cfg = SynthConfig()
    cam = cfg.camera
    rng = np.random.default_rng(5)
    radius = 80.0
    road = circular_road(make_road(rng, 230.0, curvy=False, hilly=False), radius)
    s_ego = 20.0
    origin = road.point(s_ego, 0.0, cam.cam_height_m)
    view = rnd.View(cam.K, cam.t_m, np.eye(3), cam.width, cam.height, road.frame(s_ego).T, origin)
    objects = place_objects(rng, road, s_ego, view, cfg, density=1.5)
    errors, turns = car_heading_errors(objects, view, radius)
    assert np.sum(turns > 0.3) >= 3, turns  # cars where the road has turned well past the yaw noise
    assert np.all(errors < 0.15), errors  # the yaw noise: N(0, 0.03) in lanes, N(0, 0.04) parked
