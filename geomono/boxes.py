"""3D boxes in KITTI's convention: corners, projection, ``alpha <-> rotation_y``, change of frame.

A box is ``(h, w, l)`` metres with its bottom centre at ``location`` and heading ``rotation_y``
about the frame's y axis (y down). The box's length axis points along ``[cos ry, 0, -sin ry]``.
"""

from __future__ import annotations

import math

import numpy as np

from geomono.camera import Intrinsics
from geomono.kitti import KittiObject
from geomono.rotation import H_cam_level


def wrap_angle(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle_rad) + math.pi) % (2 * math.pi) - math.pi


def alpha_from_rotation_y(rotation_y: float, x: float, z: float) -> float:
    """Observation angle ``alpha = ry - atan2(x, z)`` (KITTI devkit), wrapped to [-pi, pi).

    Parameters
    ----------
    rotation_y : heading about the cam frame's y axis, rad.
    x, z : the box's bottom-centre location, cam frame, m.
    """
    return float(wrap_angle(rotation_y - math.atan2(x, z)))


def rotation_y_from_alpha(alpha: float, x: float, z: float) -> float:
    """Heading ``ry = alpha + atan2(x, z)``, wrapped to [-pi, pi).

    Parameters
    ----------
    alpha : observation angle, rad.
    x, z : the box's bottom-centre location, cam frame, m.
    """
    return float(wrap_angle(alpha + math.atan2(x, z)))


def box_corners(dimensions: np.ndarray, location: np.ndarray, rotation_y: float) -> np.ndarray:
    """The 8 corners of a box, (8, 3) float64 m, in the frame ``location`` is given in (cam or level).

    Order: bottom face 0-3 then top face 4-7 (y up is negative), each clockwise seen from above (from -y),
    starting at the front-left corner.

    Parameters
    ----------
    dimensions : (3,) float64 ``(h, w, l)``, m.
    location : (3,) float64 bottom centre, m.
    rotation_y : heading about that frame's y axis, rad.
    """
    h, w, l = (float(v) for v in dimensions)
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2.0
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h], dtype=np.float64)
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2.0
    c, s = math.cos(rotation_y), math.sin(rotation_y)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return (R @ np.stack([x, y, z])).T + np.asarray(location, dtype=np.float64)


def object_corners(obj: KittiObject) -> np.ndarray:
    """Corners of a label's box, (8, 3) float64."""
    return box_corners(obj.dimensions, obj.location, obj.rotation_y)


def heading_vector(rotation_y: float) -> np.ndarray:
    """Unit vector of the box's length axis, ``[cos ry, 0, -sin ry]``, (3,) float64.

    It lies in the frame whose y axis ``rotation_y`` (rad) turns about (cam or level).
    """
    return np.array([math.cos(rotation_y), 0.0, -math.sin(rotation_y)])


def rotation_y_from_heading(direction: np.ndarray) -> float:
    """Heading about the y axis of a direction vector (its y component is ignored), rad.

    Parameters
    ----------
    direction : (3,) float64, in the frame whose y axis the heading turns about (cam or level).
    """
    return math.atan2(-float(direction[2]), float(direction[0]))


#: The near plane at which :func:`box_2d_from_corners` cuts a box, m (cam frame z).
NEAR_PLANE_M = 0.1


def box_2d_from_corners(corners: np.ndarray, intr: Intrinsics, clip: bool = True) -> tuple[float, ...] | None:
    """The 2D box ``(left, top, right, bottom)`` px of a projected convex body, or None when behind the camera.

    The body (the convex hull of ``corners``, a 3D box's eight) is cut at the near plane z = 0.1 m: the
    corners in front count, and so does every point where the segment between two corners crosses the plane
    (the hull's section there lies among them). Dropping the corners behind it alone left out the nearest
    part of a box, the part that covers the most pixels. With ``clip`` the box is clipped to the image
    (which needs ``intr`` to know the image size).

    Parameters
    ----------
    corners : (N, 3) float64, cam frame of ``intr``, m.
    """
    corners = np.asarray(corners, dtype=np.float64)
    ahead = corners[:, 2] > NEAR_PLANE_M
    if not ahead.any():
        return None
    front = corners[ahead]
    if not ahead.all():
        a, b = front[:, None, :], corners[~ahead][None, :, :]
        t = (NEAR_PLANE_M - a[..., 2]) / (b[..., 2] - a[..., 2])  # in [0, 1): a is in front, b is not
        front = np.concatenate([front, (a + t[..., None] * (b - a)).reshape(-1, 3)])
        front[:, 2] = np.maximum(front[:, 2], NEAR_PLANE_M)
    uv = intr.project(front)
    left, top = uv.min(axis=0)
    right, bottom = uv.max(axis=0)
    if clip and intr.size is not None:
        w, h = intr.size
        left, right = np.clip([left, right], 0, w - 1)
        top, bottom = np.clip([top, bottom], 0, h - 1)
        if right <= left or bottom <= top:
            return None
    return (float(left), float(top), float(right), float(bottom))


def clip_polygon(poly: np.ndarray, axis: int, bound: float, keep_above: bool = True) -> np.ndarray:
    """A polygon ``(k, d)`` cut to the half-space ``poly[:, axis] >= bound`` (``<=`` unless ``keep_above``).

    One plane of Sutherland-Hodgman: each edge that crosses the plane gets its crossing point, linear in the
    coordinates (so in homogeneous ones too). An empty ``(0, d)`` array when nothing is left.
    """
    poly = np.asarray(poly, dtype=np.float64)
    inside = poly[:, axis] >= bound if keep_above else poly[:, axis] <= bound
    if inside.all():
        return poly
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        a, b = poly[i], poly[j]
        if inside[i]:
            out.append(a)
        if inside[i] != inside[j]:
            out.append(a + (bound - a[axis]) / (b[axis] - a[axis]) * (b - a))
    return np.array(out) if out else np.zeros((0, poly.shape[1]))


def box_through_homography(
    bbox: tuple, H: np.ndarray, width: int, height: int
) -> tuple[tuple[float, float, float, float] | None, float]:
    """Map a 2D box by a homography; the clipped box (or None) and the fraction of it inside the image.

    The result is the bounding box of the four mapped corners: for the small rotations of a tilted
    camera it holds the pixels the box held (``geomono perturb`` moves its labels' boxes this way). For
    ``H = K R K^-1`` a point's third homogeneous coordinate is its ray's depth in the destination camera: the
    part of the box behind that camera is cut off first (at a large tilt, dividing by a negative depth put
    such a box's corners on the far side and made it the whole image), and a box wholly behind it is None.
    A zero-area box (a point or a line) maps to the zero-area box of its mapped corners, None outside the image.

    Parameters
    ----------
    bbox : (left, top, right, bottom) px.
    H : (3, 3) float64, source pixels -> destination pixels (``H[2] @ (u, v, 1) > 0`` in front of the camera).
    width, height : the destination image's size, px.
    """
    left, top, right, bottom = bbox
    corners = np.array([[left, top, 1.0], [right, top, 1.0], [right, bottom, 1.0], [left, bottom, 1.0]])
    p = corners @ np.asarray(H, np.float64).T
    near = 1e-9 * float(np.abs(p[:, 2]).max(initial=0.0))
    if not (near > 0 and np.isfinite(p).all()) or (p[:, 2] <= near).all():
        return None, 0.0
    if (p[:, 2] <= near).any():  # the polygon cut at the near plane (linear in homogeneous coordinates)
        p = clip_polygon(p, 2, near)
        p[:, 2] = np.maximum(p[:, 2], near)
    uv = p[:, :2] / p[:, 2:3]
    l, t = uv.min(axis=0)
    r, b = uv.max(axis=0)
    area = max(r - l, 1e-9) * max(b - t, 1e-9)
    cl, ct = max(l, 0.0), max(t, 0.0)
    cr, cb = min(r, width - 1.0), min(b, height - 1.0)
    if cr < cl or cb < ct or (cr == cl and r > l) or (cb == ct and b > t):
        return None, 0.0  # outside the image, or touching it with only an edge
    return (float(cl), float(ct), float(cr), float(cb)), float(max(cr - cl, 1e-9) * max(cb - ct, 1e-9) / area)


def transform_point(X: np.ndarray, R_new_old: np.ndarray, t_m: np.ndarray) -> np.ndarray:
    """A point under a rotation about the image camera's centre, ``t_m`` from the label frame: ``R (X + t) - t``.

    Parameters
    ----------
    X : (3,) or (N, 3) float64, label frame, m.
    R_new_old : (3, 3) float64 rotation, old -> new.
    t_m : (3,) float64, label frame -> image camera offset, m.

    Returns
    -------
    np.ndarray
        ``X``'s shape, float64 m, in the new frame.
    """
    X = np.asarray(X, np.float64)
    return (R_new_old @ (X + t_m).T).T - t_m if X.ndim == 2 else R_new_old @ (X + t_m) - t_m


#: How :func:`rotate_object` moves a 2D box: its corners through the image's homography, or the
#: bounding box of the rotated 3D box's projected corners.
BOX_2D_RULES = ("pixels", "corners")


def rotate_object(
    obj: KittiObject,
    R_new_old: np.ndarray,
    intr: Intrinsics | None = None,
    t_m: np.ndarray | None = None,
    box_2d: str = "pixels",
) -> KittiObject:
    """Express a labelled box in a frame rotated about the image camera's centre.

    A label point ``X`` becomes ``R (X + t) - t``: the rotation is about the centre of the camera
    that took the image, ``t`` metres from the label frame (``geomono.kitti.camera_offset_m``; None:
    the label frame's origin). ``rotation_y`` becomes the heading of the rotated length axis about
    the new y axis and ``alpha`` follows. The box stays upright in the new frame: KITTI labels
    cannot carry the small tilt that a pitch or roll of a degree or two gives it.

    ``alpha`` changes by what the heading and the ray to the box change by, so a label's own alpha
    (KITTI's differs from ``ry - atan2(x, z)`` by up to a few hundredths of a radian) is kept under
    the identity; an alpha outside [-pi, pi] (unknown) is computed from the new heading instead.

    With ``intr`` the 2D box follows the rotation, by one of :data:`BOX_2D_RULES`:

    - ``"pixels"`` (default): the box's corners mapped by the image homography ``K R K^-1``, clipped
      to the image; the box keeps holding the pixels it held. This keeps a detector's own 2D box
      (its best 2D estimate) and is the rule by which ``geomono perturb`` moves the ground truth's boxes.
    - ``"corners"``: the bounding box of the rotated 3D box's projection (:func:`box_2d_from_corners`, the box
      cut at the near plane), so the 2D box inherits every error of the 3D estimate.

    Without ``intr``, or where the new box would leave the image, the 2D box is kept.
    ``DontCare`` entries keep their fields.
    """
    if box_2d not in BOX_2D_RULES:
        raise ValueError(f"box_2d must be one of {BOX_2D_RULES}, got {box_2d!r}")
    if obj.type == "DontCare":
        return obj
    R = np.asarray(R_new_old, dtype=np.float64)
    t = np.zeros(3) if t_m is None else np.asarray(t_m, dtype=np.float64)
    loc = transform_point(obj.location, R, t)
    ry = rotation_y_from_heading(R @ heading_vector(obj.rotation_y))
    bbox = obj.bbox
    if intr is not None:
        if box_2d == "pixels":
            w, h = intr.size or (math.inf, math.inf)
            new_box, _ = box_through_homography(bbox, H_cam_level(intr.K, R), w, h)
        else:
            # the image camera sees a label point X at X + t (P2 = K [I | t]): project the rotated corners there
            new_box = box_2d_from_corners(transform_point(object_corners(obj), R, t) + t, intr)
        if new_box is not None:
            bbox = new_box
    if -math.pi <= obj.alpha <= math.pi:
        turn = (ry - obj.rotation_y) - (math.atan2(loc[0], loc[2]) - math.atan2(obj.location[0], obj.location[2]))
        alpha = float(wrap_angle(obj.alpha + turn))
    else:
        alpha = alpha_from_rotation_y(ry, loc[0], loc[2])
    return obj.with_(
        location=tuple(float(v) for v in loc),
        rotation_y=float(wrap_angle(ry)),
        alpha=alpha,
        bbox=tuple(float(v) for v in bbox),
    )
