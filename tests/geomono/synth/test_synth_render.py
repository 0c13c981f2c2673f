import math

import cv2
import numpy as np
from helpers_synth import CAM, view

from geomono.rotation import H_cam_level
from geomono.synth import render as rnd
from geomono.synth.scene import LAYER_GROUND, LAYER_NEAR, Face, Group


def test_clip_near_keeps_the_part_in_front():
    quad = np.array([[-1.0, 0.0, -2.0], [1.0, 0.0, -2.0], [1.0, 0.0, 4.0], [-1.0, 0.0, 4.0]])
    out = rnd.clip_near(quad, 0.5)
    assert out[:, 2].min() >= 0.5 - 1e-12 and len(out) == 4
    assert np.isclose(out[:, 2].max(), 4.0)
    assert len(rnd.clip_near(quad - [0, 0, 10], 0.5)) == 0


def _square(z, size=1.0, x=0.0, layer=LAYER_NEAR, oid=1):
    # A vertical square facing the camera in the level frame.
    pts = np.array(
        [[x - size, 0.5 - size, z], [x + size, 0.5 - size, z], [x + size, 0.5 + size, z], [x - size, 0.5 + size, z]]
    )
    return Group(layer, [Face([pts], (255.0, 255.0, 255.0), np.array([0.0, 0.0, -1.0]))], pts.mean(axis=0), oid)


def test_render_projects_with_the_perturbed_camera():
    v = view(pitch_deg=1.5, roll_deg=-2.0)
    g = _square(10.0)
    img, ids = rnd.render([g], v, np.zeros((v.height, v.width, 3), np.uint8), 1)
    corners = g.faces[0].polys[0]
    uv = v.level_to_cam(corners) @ v.K.T
    uv = uv[:, :2] / uv[:, 2:]
    vv, uu = np.nonzero(ids == 1)
    # The centroid of the filled pixels is the centroid of the projected quad (a parallelogram, nearly).
    assert abs(uu.mean() - uv[:, 0].mean()) < 0.6 and abs(vv.mean() - uv[:, 1].mean()) < 0.6
    assert (img[ids == 1] == 255).all()
    # Back faces are culled: the same square seen from behind is not drawn.
    g.faces[0].normal = np.array([0.0, 0.0, 1.0])
    _, ids = rnd.render([g], v, np.zeros((v.height, v.width, 3), np.uint8), 1)
    assert ids.max() == 0


def test_rendering_with_a_tilted_camera_equals_warping_the_level_render():
    groups = [_square(12.0, 1.5, x=-2.0, oid=1), _square(25.0, 2.0, x=3.0, oid=2)]
    level = view()
    tilted = view(pitch_deg=-2.0, roll_deg=1.0)
    _, ids_level = rnd.render(groups, level, np.zeros((level.height, level.width, 3), np.uint8), 2)
    _, ids_tilt = rnd.render(groups, tilted, np.zeros((level.height, level.width, 3), np.uint8), 2)
    H = H_cam_level(CAM.K, tilted.R_cam_level)
    warped = cv2.warpPerspective(ids_level, H, (level.width, level.height), flags=cv2.INTER_NEAREST)
    for k in (1, 2):
        a, b = warped == k, ids_tilt == k
        iou = (a & b).sum() / (a | b).sum()
        assert iou > 0.97, (k, iou)


def test_painters_order_near_covers_far_and_ground_is_drawn_first():
    far = _square(30.0, 3.0, oid=1)
    near = _square(10.0, 0.5, oid=2)
    ground = _square(5.0, 50.0, layer=LAYER_GROUND, oid=0)
    v = view()
    _, ids = rnd.render([near, ground, far], v, np.zeros((v.height, v.width, 3), np.uint8), 2)
    u, w = int(round(CAM.K[0, 2])), int(round(CAM.K[1, 2] + CAM.K[1, 1] * 0.5 / 10.0))
    assert ids[w, u] == 2
    assert (ids == 1).sum() > 0


def test_sky_gradient_follows_the_tilted_horizon():
    v = view(roll_deg=3.0)
    sky = rnd.sky(v, np.random.default_rng(0), (200, 120, 60), (240, 230, 220))  # BGR
    assert sky.shape == (v.height, v.width, 3)
    # Bright at the horizon (red 220), bluer above (red 60); with roll > 0 the horizon descends to the right.
    assert sky[0, 0, 2] < sky[int(CAM.K[1, 2]), 0, 2] + 1
    left, right = sky[:, 50, 2].astype(int), sky[:, v.width - 50, 2].astype(int)
    assert right[0] < left[0]
    assert np.argmax(right >= 219) > np.argmax(left >= 219) > 0
    assert math.isfinite(float(sky.mean()))


def test_the_ground_near_the_camera_has_no_holes(monkeypatch):
    # QA (session 25): polygons cut at the near plane project 1e5 px off the image, and clamping those vertices
    # bent the road's edges: the sky showed through the road below the horizon on 32 of 40 frames (9.8 % of the
    # lower image on average), and the bent edges moved the classical pitch (mean error 0.086 -> 0.058 deg)
    import geomono.synth.render as render
    from geomono.synth.generate import SynthConfig, synth_frame

    sentinel = (255, 0, 255)

    def flat_sky(view, rng, *args, **kwargs):
        out = np.empty((view.height, view.width, 3), np.uint8)
        out[:] = sentinel
        return out

    monkeypatch.setattr(render, "sky", flat_sky)
    cfg = SynthConfig(sigma_rad=0.0, effects=False)
    below = int(cfg.camera.K[1, 2]) + 4
    holes = [np.all(synth_frame(cfg, 0, i).image[below:] == sentinel, axis=2).mean() for i in range(12)]
    assert max(holes) < 0.01, holes


def test_clip_to_box_keeps_the_edges_inside_it():
    from geomono.synth.render import clip_to_box

    tri = np.array([[0.0, 0.0], [1e5, 50.0], [0.0, 100.0]])  # a vertex far to the right
    cut = clip_to_box(tri, -10.0, -10.0, 200.0, 200.0)
    assert cut[:, 0].max() == 200.0
    # the cut edges lie on the original edges: v/u slopes 50/1e5 and -50/1e5 from the left vertices
    top = cut[np.isclose(cut[:, 0], 200.0)][:, 1]
    np.testing.assert_allclose(sorted(top), [200.0 * 50 / 1e5, 100.0 - 200.0 * 50 / 1e5])
