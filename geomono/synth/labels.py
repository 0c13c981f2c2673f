"""KITTI labels of rendered objects, and the change of frame of a label under a camera rotation.

Frames: ``level`` (labels of ``label_level``) and the perturbed reference camera ``cam`` (labels of
``label_2``). The rig rotates about camera 2's centre (the image's own camera), so a point moves
as ``X_cam = R (X_level + t) - t`` with ``t = K^-1 P2[:, 3]`` (a few centimetres); projecting a
``cam`` label with the full ``P2`` then lands exactly on the perturbed image.

Label fields (KITTI devkit readme): truncation = fraction of the object's projected silhouette
that lies outside the image; occlusion from the visible fraction of the in-image silhouette
(object-id buffer): 0 when at least ``VISIBLE_FULL`` is visible, 1 down to ``VISIBLE_PARTLY``,
2 below that; the 2D box frames the in-image part of the projected silhouette (like KITTI, it
includes parts hidden by other objects); ``DontCare`` (truncated and occluded -1, as in KITTI) for
objects whose 2D box is lower than ``MIN_HEIGHT_PX``, of which less than ``VISIBLE_MIN`` is visible,
or whose bottom centre lies outside the depth range.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from geomono.boxes import alpha_from_rotation_y, rotate_object, wrap_angle
from geomono.kitti import KittiObject
from geomono.synth.render import View, object_silhouette
from geomono.synth.scene import Group, SceneObject

VISIBLE_FULL = 0.9
VISIBLE_PARTLY = 0.5
VISIBLE_MIN = 0.1
MIN_HEIGHT_PX = 12.0
_CANVAS_PX = 600


def occlusion_level(visible_fraction: float) -> int:
    """KITTI occlusion level from the visible fraction: 0 fully visible, 1 partly, 2 largely occluded."""
    if visible_fraction >= VISIBLE_FULL:
        return 0
    if visible_fraction >= VISIBLE_PARTLY:
        return 1
    return 2


def transform_object(obj: KittiObject, R_new_old: np.ndarray, t_m: np.ndarray) -> KittiObject:
    """The 3D fields of a label in the rotated frame (location, rotation_y, alpha); 2D fields kept.

    :func:`geomono.boxes.rotate_object` about camera 2's centre, without a 2D box rule: the box
    stays upright in the new frame, as a KITTI label must. ``DontCare`` entries are returned as they are.
    """
    return rotate_object(obj, R_new_old, t_m=t_m)


def _mask_count(faces: list, box: tuple, scale: float) -> tuple[np.ndarray, int]:
    """Rasterise per-face polygon lists (px) inside ``box`` at ``scale``; the mask and its pixel count.

    Each face is filled on its own (its polygons together, even-odd, as the renderer does), so that
    overlapping faces add up instead of cancelling.
    """
    left, top, right, bottom = box
    w = max(1, int(math.ceil((right - left) * scale)) + 1)
    h = max(1, int(math.ceil((bottom - top) * scale)) + 1)
    mask = np.zeros((h, w), np.uint8)
    off = np.array([left, top])
    for fp in faces:
        pts = [np.round((p - off) * (scale * 16)).astype(np.int32) for p in fp]
        cv2.fillPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=4)
    return mask, int(mask.sum())


def label_objects(
    objects: list[SceneObject],
    groups: list[Group],
    view: View,
    ids: np.ndarray,
    t_m: np.ndarray,
    depth_range_m: tuple = (0.0, np.inf),
) -> tuple[list[KittiObject], list[KittiObject], list[dict]]:
    """Labels of rendered objects in the image's camera frame and in the level frame.

    Parameters
    ----------
    objects : the frame's objects; ``groups[k]`` holds object ``k``'s faces (id ``k + 1``), level frame.
    view : the perturbed view the image was rendered with; ``ids``: its object-id buffer (H, W).
    t_m : (3,) camera 2 offset, metres.
    depth_range_m : objects whose bottom centre lies outside this depth range (level z) are ``DontCare``.

    Returns
    -------
    labels_cam, labels_level : KITTI objects (``DontCare`` included), in matching order.
    info : one dict per kept object (visible fraction, pixel counts), for tests and statistics.
    """
    W, H = view.width, view.height
    counts = np.bincount(ids.ravel(), minlength=len(objects) + 1)
    level_view = View(view.K, view.t_m, np.eye(3), W, H, view.R_level_world, view.origin_world)
    out_cam, out_level, info = [], [], []
    for k, (obj, g) in enumerate(zip(objects, groups)):
        polys, box = object_silhouette(g, view)
        if box is None:
            continue
        left, top, right, bottom = box
        cl = (max(left, 0.0), max(top, 0.0), min(right, W - 1.0), min(bottom, H - 1.0))
        if cl[2] <= cl[0] or cl[3] <= cl[1]:
            continue
        visible_px = int(counts[k + 1])
        if visible_px == 0:
            continue
        ix0, iy0 = int(math.floor(cl[0])), int(math.floor(cl[1]))
        in_box = (float(ix0), float(iy0), float(math.ceil(cl[2])), float(math.ceil(cl[3])))
        # In-image silhouette pixels, rasterised exactly as rendered (the id buffer's denominator).
        _, in_px = _mask_count(polys, in_box, 1.0)
        if left >= -0.5 and top >= -0.5 and right <= W - 0.5 and bottom <= H - 0.5:
            truncation = 0.0
        else:
            scale = min(1.0, _CANVAS_PX / max(right - left, bottom - top, 1.0))
            mask, total = _mask_count(polys, box, scale)
            inside = _inside_count(mask, box, scale, W, H)
            truncation = float(np.clip(1.0 - inside / max(total, 1), 0.0, 1.0))
        visible = float(min(1.0, visible_px / max(in_px, 1)))
        R = view.R_cam_level
        base = KittiObject(
            type=obj.type,
            truncated=truncation,
            occluded=occlusion_level(visible),
            bbox=tuple(float(v) for v in cl),
            dimensions=tuple(float(v) for v in obj.dimensions),
            location=tuple(float(v) for v in obj.location),
            rotation_y=float(wrap_angle(obj.rotation_y)),
            alpha=alpha_from_rotation_y(obj.rotation_y, obj.location[0], obj.location[2]),
        )
        lab_cam = transform_object(base, R, t_m)
        # The level frame's own 2D box and truncation: the same object seen by the level camera.
        lpolys, lbox = object_silhouette(g, level_view)
        if lbox is not None:
            lcl = (max(lbox[0], 0.0), max(lbox[1], 0.0), min(lbox[2], W - 1.0), min(lbox[3], H - 1.0))
            if lbox[0] >= -0.5 and lbox[1] >= -0.5 and lbox[2] <= W - 0.5 and lbox[3] <= H - 0.5:
                ltrunc = 0.0
            else:
                lscale = min(1.0, _CANVAS_PX / max(lbox[2] - lbox[0], lbox[3] - lbox[1], 1.0))
                lmask, ltotal = _mask_count(lpolys, lbox, lscale)
                ltrunc = float(np.clip(1.0 - _inside_count(lmask, lbox, lscale, W, H) / max(ltotal, 1), 0, 1))
            if lcl[2] > lcl[0] and lcl[3] > lcl[1]:
                lab_level = base.with_(truncated=ltrunc, bbox=tuple(float(v) for v in lcl))
            else:
                lab_level = base.with_(truncated=1.0)
        else:
            lab_level = base.with_(truncated=1.0)
        dont_care = (
            (cl[3] - cl[1]) < MIN_HEIGHT_PX
            or visible < VISIBLE_MIN
            or not (depth_range_m[0] <= obj.location[2] <= depth_range_m[1])
        )
        if dont_care:
            lab_cam = KittiObject(type="DontCare", truncated=-1.0, occluded=-1, bbox=lab_cam.bbox)
            lab_level = KittiObject(type="DontCare", truncated=-1.0, occluded=-1, bbox=lab_level.bbox)
        out_cam.append(lab_cam)
        out_level.append(lab_level)
        info.append(
            {
                "index": k,
                "visible_fraction": visible,
                "visible_px": visible_px,
                "in_image_px": in_px,
                "truncation": truncation,
                "dont_care": dont_care,
            }
        )
    return out_cam, out_level, info


def _inside_count(mask: np.ndarray, box: tuple, scale: float, W: int, H: int) -> int:
    """Pixels of a silhouette mask (from :func:`_mask_count`) that fall inside the W x H image."""
    left, top = box[0], box[1]
    x0 = max(0, int(math.ceil((-0.5 - left) * scale)))
    y0 = max(0, int(math.ceil((-0.5 - top) * scale)))
    x1 = max(0, int(math.ceil((W - 0.5 - left) * scale)))
    y1 = max(0, int(math.ceil((H - 0.5 - top) * scale)))
    return int(mask[y0:y1, x0:x1].sum())
