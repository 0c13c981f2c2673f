"""Drawing primitives: projected 3D boxes on an image, a bird's-eye view, the two side by side.

Images are (H, W, 3) uint8 BGR and are drawn on copies; boxes are :class:`geomono.kitti.KittiObject`
in the frame of the intrinsics used to project them (metres, radians).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from geomono.boxes import object_corners
from geomono.camera import Intrinsics
from geomono.kitti import KittiObject

#: BGR colour per class (others grey).
CLASS_COLORS_BGR = {"Car": (0, 200, 255), "Pedestrian": (255, 80, 80), "Cyclist": (80, 255, 80)}
GT_COLOR_BGR = (255, 255, 255)

# Edges of the 8 corners of geomono.boxes.box_corners: bottom face, top face, verticals.
_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
_FRONT = [(0, 5), (1, 4)]  # a cross on the front face (+length side)


def color_for(obj: KittiObject) -> tuple[int, int, int]:
    """The class colour of an object."""
    return CLASS_COLORS_BGR.get(obj.type, (160, 160, 160))


def draw_box3d(
    image: np.ndarray,
    obj: KittiObject,
    intr: Intrinsics,
    color: tuple[int, int, int] | None = None,
    thickness: int = 2,
    cam_offset_m: np.ndarray | None = None,
) -> bool:
    """Draw one projected 3D box into ``image`` in place; False when a corner is behind the camera.

    ``cam_offset_m`` (3,) is added to the corners before projecting (KITTI's camera-2 offset
    ``K^-1 P2[:, 3]``).
    """
    corners = object_corners(obj)
    if cam_offset_m is not None:
        corners = corners + np.asarray(cam_offset_m, dtype=np.float64)
    if np.any(corners[:, 2] < 0.1):
        return False
    uv = intr.project(corners)
    pts = [tuple(int(round(c)) for c in p) for p in uv]
    col = color or color_for(obj)
    for a, b in _EDGES + _FRONT:
        cv2.line(image, pts[a], pts[b], col, thickness, cv2.LINE_AA)
    if obj.score is not None:
        top = min(pts, key=lambda p: p[1])
        org = (top[0], top[1] - 3)
        cv2.putText(image, f"{obj.score:.2f}", org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
    return True


def bev_image(
    groups: Sequence[tuple[Sequence[KittiObject], tuple[int, int, int] | None]],
    x_range_m: tuple[float, float] = (-25.0, 25.0),
    z_range_m: tuple[float, float] = (0.0, 70.0),
    px_per_m: float = 8.0,
) -> np.ndarray:
    """Bird's-eye view (x right, z up the image) of groups of boxes, ``[(objects, colour or None), ...]``.

    Returns (H, W, 3) uint8 BGR with a 10 m grid; ``None`` colour means per-class colours. Filled
    boxes are detections (score set), outlines ground truth.
    """
    W = int(round((x_range_m[1] - x_range_m[0]) * px_per_m))
    H = int(round((z_range_m[1] - z_range_m[0]) * px_per_m))
    img = np.full((H, W, 3), 30, dtype=np.uint8)

    def to_px(x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.stack([(x - x_range_m[0]) * px_per_m, (z_range_m[1] - z) * px_per_m], axis=-1)

    for z in np.arange(np.ceil(z_range_m[0] / 10) * 10, z_range_m[1], 10.0):
        y = int(round((z_range_m[1] - z) * px_per_m))
        cv2.line(img, (0, y), (W - 1, y), (70, 70, 70), 1)
        cv2.putText(img, f"{z:.0f} m", (3, y - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (140, 140, 140), 1, cv2.LINE_AA)
    for x in np.arange(np.ceil(x_range_m[0] / 10) * 10, x_range_m[1], 10.0):
        u = int(round((x - x_range_m[0]) * px_per_m))
        cv2.line(img, (u, 0), (u, H - 1), (70, 70, 70), 1)
    cam = to_px(np.array(0.0), np.array(0.0)).astype(int)
    cv2.circle(img, (int(cam[0]), min(int(cam[1]), H - 4)), 4, (255, 255, 255), -1)
    for objects, colour in groups:
        for obj in objects:
            if obj.type == "DontCare":
                continue
            c = object_corners(obj)[:4]
            poly = to_px(c[:, 0], c[:, 2]).round().astype(np.int32)
            col = colour or color_for(obj)
            if obj.score is not None:
                cv2.fillPoly(img, [poly], col)
            cv2.polylines(img, [poly], True, col if obj.score is None else (255, 255, 255), 1, cv2.LINE_AA)
    return img


def side_by_side(image: np.ndarray, bev: np.ndarray) -> np.ndarray:
    """The image with the bird's-eye view, scaled to the image's height, on its right."""
    h = image.shape[0]
    scale = h / bev.shape[0]
    bev_r = cv2.resize(bev, (max(1, int(round(bev.shape[1] * scale))), h), interpolation=cv2.INTER_AREA)
    return np.hstack([image, bev_r])


def detection_figure(
    image: np.ndarray,
    intr: Intrinsics,
    detections: Sequence[KittiObject],
    ground_truth: Sequence[KittiObject] = (),
    cam_offset_m: np.ndarray | None = None,
) -> np.ndarray:
    """The image with projected 3D boxes (ground truth white, thin) and a bird's-eye view beside it."""
    canvas = image.copy()
    for obj in ground_truth:
        if obj.type != "DontCare":
            draw_box3d(canvas, obj, intr, GT_COLOR_BGR, 1, cam_offset_m)
    for obj in detections:
        draw_box3d(canvas, obj, intr, None, 2, cam_offset_m)
    bev = bev_image([(ground_truth, GT_COLOR_BGR), (detections, None)])
    return side_by_side(canvas, bev)


def figure_text(text: str) -> str:
    r"""``text`` as a figure can draw it: a file name's undecodable bytes as ``\xNN``.

    Python gives the bytes of a file name that are not UTF-8 as lone surrogates (``'\udcff'``), which
    matplotlib refuses with a TypeError: ``geomono run`` on such a video stopped before its summary and plot, and
    so did every ``--resume`` of it.
    """
    try:
        return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a surrogate no file name's byte gives
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def save_figure(fig, path, dpi: int) -> None:
    """Save a matplotlib figure in the format of ``path``'s suffix (PNG without one), whole or not at all.

    ``savefig`` writes in place: a kill part-way left a cut picture at the final name
    (:func:`geomono.errors.replaced_whole`). A character the font lacks (a Chinese file name in a title) is drawn
    as a box without matplotlib's warning (five blocks of it on stderr, under ``--quiet`` too).
    """
    import warnings
    from pathlib import Path

    from geomono.errors import replaced_whole

    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    with replaced_whole(path) as target, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Glyph \d+ .*missing from", category=UserWarning)
        fig.savefig(target, dpi=dpi, format=fmt)  # (the temporary name's suffix says nothing of the format)
