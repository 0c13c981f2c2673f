"""Small constructed scenes shared by the synth tests (no road, plain background)."""

import math

import numpy as np

from geomono.rotation import R_cam_level_from_angles
from geomono.synth import render as rnd
from geomono.synth.generate import CameraConfig
from geomono.synth.labels import label_objects
from geomono.synth.scene import SceneObject, object_groups, sample_style

CAM = CameraConfig()
SUN = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])


def view(pitch_deg=0.0, roll_deg=0.0, cam=CAM, width=None, cx=None):
    K = cam.K.copy()
    if cx is not None:
        K[0, 2] = cx
    return rnd.View(
        K,
        cam.t_m,
        R_cam_level_from_angles(math.radians(pitch_deg), math.radians(roll_deg)),
        width or cam.width,
        cam.height,
        np.eye(3),
        np.zeros(3),
    )


def car(x, z, ry=-math.pi / 2, dims=(1.5, 1.7, 4.0), seed=0, cls="Car"):
    rng = np.random.default_rng(seed)
    return SceneObject(cls, dims, (x, CAM.cam_height_m, z), ry, sample_style(rng, cls))


def render_objects(objects, v, depth_range=(0.0, np.inf)):
    groups = [object_groups(o, k + 1, SUN) for k, o in enumerate(objects)]
    bg = np.zeros((v.height, v.width, 3), np.uint8)
    img, ids = rnd.render(groups, v, bg, len(objects))
    lab_cam, lab_level, info = label_objects(objects, groups, v, ids, CAM.t_m, depth_range)
    return img, ids, lab_cam, lab_level, info
