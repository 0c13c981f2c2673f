"""KITTI labels of rendered objects, and the change of frame of a label under a camera rotation.

Frames: ``level`` (labels of ``label_level``) and the perturbed reference camera ``cam`` (labels of
``label_2``). The rig rotates about camera 2's centre (the image's own camera), so a point moves
as ``X_cam = R (X_level + t) - t`` with ``t = K^-1 P2[:, 3]`` (a few centimetres); projecting a
``cam`` label with the full ``P2`` then lands exactly on the perturbed image.

Label fields (KITTI devkit readme): truncation = fraction of the object's projected silhouette
that lies outside the image; occlusion from the visible fraction of the in-image silhouette
(object-id buffer): 0 when at least ``VISIBLE_FULL`` is visible, 1 down to ``VISIBLE_PARTLY``,
2 below that; the 2D box frames the in-image part of the projected silhouette (like KITTI, it
includes parts hidden by other objects); ``DontCare`` for objects whose 2D box is lower than
``MIN_HEIGHT_PX`` or of which less than ``VISIBLE_MIN`` is visible.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from geomono.boxes import alpha_from_rotation_y, heading_vector, rotation_y_from_heading, wrap_angle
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


def transform_point(X: np.ndarray, R_new_old: np.ndarray, t_m: np.ndarray) -> np.ndarray:
    """A point under the rig rotation about camera 2's centre: ``R (X + t) - t``; (3,) or (N, 3)."""
    X = np.asarray(X, np.float64)
    return (R_new_old @ (X + t_m).T).T - t_m if X.ndim == 2 else R_new_old @ (X + t_m) - t_m


def transform_object(obj: KittiObject, R_new_old: np.ndarray, t_m: np.ndarray) -> KittiObject:
    """The 3D fields of a label in the rotated frame (location, rotation_y, alpha); 2D fields kept.

    ``rotation_y`` becomes the heading of the rotated length axis about the new y axis (the box
    stays upright in the new frame, as a KITTI label must). ``DontCare`` entries are returned as they are.
    """
    if obj.type == "DontCare":
        return obj
    loc = transform_point(np.asarray(obj.location, np.float64), R_new_old, t_m)
    ry = float(wrap_angle(rotation_y_from_heading(R_new_old @ heading_vector(obj.rotation_y))))
    return obj.with_(
        location=tuple(float(v) for v in loc),
        rotation_y=ry,
        alpha=alpha_from_rotation_y(ry, loc[0], loc[2]),
    )


def _mask_count(polys: list, box: tuple, scale: float) -> tuple[np.ndarray, int]:
    """Rasterise polygons (px) inside ``box`` at ``scale``; returns the mask and its pixel count."""
    left, top, right, bottom = box
    w = max(1, int(math.ceil((right - left) * scale)) + 1)
    h = max(1, int(math.ceil((bottom - top) * scale)) + 1)
    mask = np.zeros((h, w), np.uint8)
    pts = [np.round((p - (left, top)) * scale * 16).astype(np.int32) for p in polys]
    cv2.fillPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=4)
    return mask, int(mask.sum())


def label_objects(
    objects: list[SceneObject], groups: list[Group], view: View, ids: np.ndarray, t_m: np.ndarray
) -> tuple[list[KittiObject], list[KittiObject], list[dict]]:
    """Labels of rendered objects in the image's camera frame and in the level frame.

    Parameters
    ----------
    objects : the frame's objects; ``groups[k]`` holds object ``k``'s faces (id ``k + 1``), level frame.
    view : the perturbed view the image was rendered with; ``ids``: its object-id buffer (H, W).
    t_m : (3,) camera 2 offset, metres.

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
        scale = min(1.0, _CANVAS_PX / max(right - left, bottom - top, 1.0))
        mask, total = _mask_count(polys, box, scale)
        inside = _inside_count(mask, box, scale, W, H)
        truncation = float(np.clip(1.0 - inside / max(total, 1), 0.0, 1.0))
        # Visible fraction: id-buffer pixels over the in-image silhouette, rasterised exactly as rendered.
        ix0, iy0 = int(math.floor(cl[0])), int(math.floor(cl[1]))
        _, in_px = _mask_count(polys, (float(ix0), float(iy0), float(math.ceil(cl[2])), float(math.ceil(cl[3]))), 1.0)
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
            lscale = min(1.0, _CANVAS_PX / max(lbox[2] - lbox[0], lbox[3] - lbox[1], 1.0))
            lmask, ltotal = _mask_count(lpolys, lbox, lscale)
            lin = _inside_count(lmask, lbox, lscale, W, H)
            lcl = (max(lbox[0], 0.0), max(lbox[1], 0.0), min(lbox[2], W - 1.0), min(lbox[3], H - 1.0))
            lab_level = base.with_(
                truncated=float(np.clip(1.0 - lin / max(ltotal, 1), 0, 1)), bbox=tuple(float(v) for v in lcl)
            )
        else:
            lab_level = base
        dont_care = (cl[3] - cl[1]) < MIN_HEIGHT_PX or visible < VISIBLE_MIN
        if dont_care:
            lab_cam = KittiObject(type="DontCare", bbox=lab_cam.bbox)
            lab_level = KittiObject(type="DontCare", bbox=lab_level.bbox)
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
