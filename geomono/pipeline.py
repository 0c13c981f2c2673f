"""The extrinsic-free composition: image + K -> attitude -> rectified image -> detector -> boxes.

Any detector that maps ``(image_bgr, Intrinsics)`` to KITTI boxes of a *level* camera plugs in
(:class:`Detector`); geomono rectifies the image with ``H_level_cam = K R_cam_level^T K^-1``
(``CONVENTIONS.md``), runs the detector on it, and rotates its boxes back into the camera frame with
``X_cam = R_cam_level @ X_level`` about the image camera's centre (location rotated, ``rotation_y`` the
heading of the rotated box, the detector's 2D box mapped by ``H_cam_level = K R_cam_level K^-1``, the
projective map from the rectified image back to the camera's: :func:`geomono.boxes.rotate_object`).
This replaces MonoEF's feature transfer (Zhou et al., CVPR 2021, sec. 3.5) by an exact image warp: a
pure rotation about the optical centre needs no depth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from geomono.attitude import Attitude
from geomono.boxes import box_through_homography, rotate_object
from geomono.camera import Intrinsics
from geomono.conventions import KITTI_CAM_HEIGHT_M
from geomono.kitti import KittiObject
from geomono.rectify import DETECTOR_BORDER, rectify_image
from geomono.rotation import H_cam_level


class Detector(Protocol):
    """A monocular 3D detector of a level camera: ``(image_bgr (H, W, 3) uint8, Intrinsics) -> boxes``.

    The boxes are KITTI objects (with scores) in the frame of the camera that took ``image_bgr``.
    """

    def __call__(self, image_bgr: np.ndarray, intr: Intrinsics) -> list[KittiObject]:
        """Detect objects in one image."""
        ...


#: A source of attitude for one frame: ``(image_bgr, Intrinsics) -> Attitude``.
AttitudeSource = Callable[[np.ndarray, Intrinsics], Attitude]


@dataclass(frozen=True)
class FrameResult:
    """One frame through the pipeline.

    Attributes
    ----------
    attitude : Attitude or None
        The attitude used (None: the image was not rectified).
    R_cam_level : (3, 3) float64
        Rotation used to rectify (identity when not rectified or the attitude is invalid).
    rectified : bool
        True when the image was warped.
    objects_level : list of KittiObject
        Detections in the level frame (KITTI boxes of the level camera), less those whose 2D box lies wholly in
        the rectified image's filled border (it maps outside the input image: the camera saw nothing there).
    objects_cam : list of KittiObject
        The same boxes in the input image's camera frame.
    border_fraction : float
        Fraction of the rectified image without a source pixel.
    time_ms : dict
        ``attitude_ms``, ``rectify_ms``, ``detect_ms``.
    """

    attitude: Attitude | None
    R_cam_level: np.ndarray
    rectified: bool
    objects_level: list[KittiObject]
    objects_cam: list[KittiObject]
    border_fraction: float = 0.0
    time_ms: dict = field(default_factory=dict)


def detect_frame(
    image_bgr: np.ndarray,
    intr: Intrinsics,
    detector: Detector,
    attitude: Attitude | AttitudeSource | None = None,
    border: str = DETECTOR_BORDER,
    t_cam_m: np.ndarray | None = None,
) -> FrameResult:
    """Rectify one image with its attitude, detect, and rotate the boxes back.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image of the (possibly tilted) camera.
    intr : intrinsics of that image (of its size, or of none: then they are taken as its).
    detector : any :class:`Detector`.
    attitude : an :class:`Attitude`, a callable that estimates one, or None (no rectification).
        An invalid attitude leaves the image as it is (the detector sees the tilted image).
    border : fill of the rectified image's pixels with no source (:func:`geomono.rectify.warp`); by
        default the nearest edge pixel, which costs the detector less than black (``bench/rectify_loss.py``).
    t_cam_m : (3,) float64 or None
        The image camera's offset from the boxes' frame, m (``geomono.kitti.camera_offset_m`` of KITTI's
        ``P2``); the boxes rotate back about that camera's centre. None: the boxes' frame is the camera's.
    """
    h, w = image_bgr.shape[:2]
    intr = intr.for_image(w, h, "detect_frame")  # re-tagged, a half-size image's boxes came out metres off
    times = {"attitude_ms": 0.0, "rectify_ms": 0.0, "detect_ms": 0.0}
    if callable(attitude) and not isinstance(attitude, Attitude):
        t0 = time.perf_counter()
        attitude = attitude(image_bgr, intr)
        times["attitude_ms"] = (time.perf_counter() - t0) * 1e3
    R = attitude.R_cam_level if isinstance(attitude, Attitude) and attitude.valid else None
    if R is not None and not np.isfinite(R).all():
        raise ValueError(f"detect_frame: a valid attitude with a non-finite angle ({attitude})")
    image_in, border_fraction, rectified = image_bgr, 0.0, False
    if R is not None:
        t0 = time.perf_counter()
        warped = rectify_image(image_bgr, intr.K, R, border=border)
        times["rectify_ms"] = (time.perf_counter() - t0) * 1e3
        image_in, border_fraction, rectified = warped.image, warped.border_fraction, True
    else:
        R = np.eye(3)
    t0 = time.perf_counter()
    objects_level = list(detector(image_in, intr))
    times["detect_ms"] = (time.perf_counter() - t0) * 1e3
    objects_cam = objects_level
    if rectified:
        # Each detector 2D box goes where its pixels came from, K R K^-1 (as `geomono perturb` moves a label's);
        # a box wholly in the rectified image's filled border maps outside the camera's image: the camera did
        # not see an object there, and it is dropped from both frames (as perturb drops a label that leaves).
        H = H_cam_level(intr.K, R)
        kept_level, objects_cam = [], []
        for o in objects_level:
            no_box = not any(o.bbox)  # (0, 0, 0, 0): the detector gave no 2D box, nothing to map or test
            box = None if no_box else box_through_homography(o.bbox, H, w, h)[0]
            if not no_box and box is None:
                continue
            kept_level.append(o)
            if o.type == "DontCare":  # a region, no 3D fields: its pixels move as a box's do
                objects_cam.append(o if box is None else o.with_(bbox=box))
                continue
            moved = rotate_object(o, R, t_m=t_cam_m)  # the 3D fields (rotate_object(o, R, intr) maps the box too)
            objects_cam.append(moved if box is None else moved.with_(bbox=box))
        objects_level = kept_level
    return FrameResult(attitude, R, rectified, objects_level, objects_cam, border_fraction, times)


def level_to_ground(obj: KittiObject, cam_height_m: float = KITTI_CAM_HEIGHT_M) -> KittiObject:
    """A level-frame box in the ground frame: origin on the road below the camera, y down.

    ``X_ground = X_level - [0, cam_height_m, 0]``; a box standing on the road gets ``y ~ 0``.
    """
    if obj.type == "DontCare":
        return obj
    x, y, z = obj.location
    return obj.with_(location=(x, y - cam_height_m, z))


def snap_to_ground(obj: KittiObject, cam_height_m: float = KITTI_CAM_HEIGHT_M) -> KittiObject:
    """A level-frame box moved along its viewing ray so that its bottom lies on the road (y = height).

    Monocular depth is the weakest coordinate; on a flat road the camera height fixes it:
    the bottom centre ``X`` is scaled by ``cam_height_m / X_y`` (only for boxes below the horizon).
    """
    if obj.type == "DontCare":
        return obj
    x, y, z = obj.location
    if y <= 0.1:
        return obj
    s = cam_height_m / y
    return obj.with_(location=(x * s, cam_height_m, z * s))
