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


def circular_road(road, radius_m):
    """``road`` (its lanes, parking, sidewalks) bent into a circle of ``radius_m`` turning to +x, centre ``(R, 0, 0)``.

    Heading ``s / R`` and centreline ``R (1 - cos(s / R)), 0, R sin(s / R)``: the road's tangent at any world point
    ``P`` on it (any lateral offset) is perpendicular to ``P - centre``.
    """
    from dataclasses import replace

    yaw = road.s_m / radius_m
    centre = radius_m * np.column_stack([1.0 - np.cos(yaw), np.zeros_like(yaw), np.sin(yaw)])
    return replace(road, yaw_rad=yaw, centre_world=centre, grade_rad=np.zeros_like(yaw))


def car_heading_errors(objects, view, radius_m):
    """Per Car: its heading's angle to the circular road's tangent where it stands (rad, either way along the road),
    and that tangent's angle to the level frame's forward axis (how much the road has turned there)."""
    errors, turns = [], []
    for o in objects:
        if o.type != "Car":
            continue
        p_world = view.R_level_world.T @ np.asarray(o.location) + view.origin_world
        r = p_world - np.array([radius_m, 0.0, 0.0])
        tangent = view.R_level_world @ (np.array([r[2], 0.0, -r[0]]) / math.hypot(r[0], r[2]))
        heading = np.array([math.cos(o.rotation_y), 0.0, -math.sin(o.rotation_y)])  # KITTI: ry about y, 0 along +x
        errors.append(math.asin(min(1.0, abs(heading[2] * tangent[0] - heading[0] * tangent[2]))))
        turns.append(math.asin(min(1.0, abs(tangent[0]))))
    return np.array(errors), np.array(turns)
