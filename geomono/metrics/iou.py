"""Box overlaps as the KITTI object devkit computes them: 2D image boxes, rotated BEV boxes, 3D boxes.

Exact in float64, batched with numpy, CPU only. Semantics follow ``cpp/evaluate_object.cpp`` of the
KITTI object devkit (Geiger, Lenz, Urtasun; functions ``imageBoxOverlap``, ``groundBoxOverlap``,
``box3DOverlap``):

- 2D: ``inter / union`` of axis-aligned image boxes, no ``+1`` pixel convention; zero when the
  intersection has no positive width or height.
- BEV: the box footprint in the camera's x-z plane, a rectangle of length ``l`` along
  ``[cos ry, -sin ry]`` and width ``w``, centred on ``(x, z)`` (same convention as
  :mod:`geomono.boxes`).
- 3D: BEV intersection area times the vertical overlap, where ``y`` is the box *bottom* (camera y
  points down) and ``y - h`` its top; ``inter / (vol_a + vol_b - inter)``.

``criterion`` as in the devkit: ``-1`` intersection over union, ``0`` over the area/volume of the
first box (the devkit uses it for detections against DontCare regions), ``1`` over the second.

Box layouts (all float64):

- ``boxes_2d``: ``(N, 4)``, ``(left, top, right, bottom)`` px.
- ``boxes_bev``: ``(N, 5)``, ``(x, z, l, w, ry)``, metres and radians, camera frame.
- ``boxes_3d``: ``(N, 7)``, ``(x, y, z, h, w, l, ry)``: bottom centre in the camera frame, metres, then
  dimensions, metres, and ``ry``, radians (not a KITTI label line's order, ``h w l x y z ry``).

A box with a non-positive BEV length or width has no area and overlaps nothing (the devkit's
result for such boxes is not defined; KITTI DontCare rows carry ``-1`` sizes at ``-1000`` m and
overlap nothing in either code).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "bev_corners",
    "bev_intersection_area",
    "iou_2d",
    "iou_2d_pairs",
    "iou_3d",
    "iou_3d_pairs",
    "iou_bev",
    "iou_bev_3d_pairs",
    "iou_bev_pairs",
    "to_bev",
]


# ------------------------------------------------------------------------------------------------ 2D
def iou_2d_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlap of image boxes row by row.

    Parameters
    ----------
    boxes_a, boxes_b : (P, 4) float64
        ``(left, top, right, bottom)`` px; row ``i`` of one is compared with row ``i`` of the other.
    criterion : int
        ``-1`` IoU, ``0`` intersection over the area of ``a``, ``1`` over the area of ``b``.

    Returns
    -------
    (P,) float64
    """
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    w = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    valid = (w > 0) & (h > 0)
    inter = np.where(valid, w * h, 0.0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return _ratio(inter, area_a, area_b, criterion, valid)


def iou_2d(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlap matrix of image boxes, ``(N, 4)`` x ``(M, 4)`` -> ``(N, M)`` float64 (see :func:`iou_2d_pairs`)."""
    ia, ib = _grid(len(boxes_a), len(boxes_b))
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    return iou_2d_pairs(a[ia], b[ib], criterion).reshape(len(a), len(b))


# ----------------------------------------------------------------------------------------------- BEV
def bev_corners(boxes_bev: np.ndarray) -> np.ndarray:
    """Footprint corners of BEV boxes, ``(N, 5)`` ``(x, z, l, w, ry)`` -> ``(N, 4, 2)`` ``(x, z)`` metres.

    Corner ``k`` is ``centre + R(ry) @ (±l/2, ±w/2)`` with ``R = [[cos, sin], [-sin, cos]]``, the
    matrix of the devkit's ``toPolygon`` (length axis ``[cos ry, -sin ry]`` in x-z), in the order
    ``(+,+), (+,-), (-,-), (-,+)``.
    """
    b = np.asarray(boxes_bev, dtype=np.float64).reshape(-1, 5)
    x, z, l, w, ry = b.T
    c, s = np.cos(ry), np.sin(ry)
    du = np.array([0.5, 0.5, -0.5, -0.5])[None, :] * l[:, None]
    dv = np.array([0.5, -0.5, -0.5, 0.5])[None, :] * w[:, None]
    cx = x[:, None] + c[:, None] * du + s[:, None] * dv
    cz = z[:, None] - s[:, None] * du + c[:, None] * dv
    return np.stack([cx, cz], axis=-1)


def _polygon_area(poly: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Unsigned shoelace area of ``(P, C, 2)`` polygons whose first ``n`` vertices are valid."""
    P, C, _ = poly.shape
    if P == 0:
        return np.zeros(0)
    idx = np.arange(C)[None, :]
    nxt = np.where(idx + 1 < n[:, None], idx + 1, 0)
    q = np.take_along_axis(poly, nxt[..., None], axis=1)
    cross = poly[..., 0] * q[..., 1] - poly[..., 1] * q[..., 0]
    cross = np.where(idx < n[:, None], cross, 0.0)
    area = 0.5 * np.abs(cross.sum(axis=1))
    return np.where(n >= 3, area, 0.0)


def _clip_half_plane(poly: np.ndarray, n: np.ndarray, p0: np.ndarray, p1: np.ndarray, orient: np.ndarray):
    """One Sutherland-Hodgman step: keep the part of each convex polygon left of ``p0 -> p1`` (times ``orient``).

    ``poly`` (P, C, 2) with ``n`` valid vertices; returns ``(P, C + 1, 2)`` and the new counts.
    """
    P, C, _ = poly.shape
    idx = np.arange(C)[None, :]
    valid = idx < n[:, None]
    e = p1 - p0  # (P, 2)
    d = orient[:, None] * (
        e[:, None, 0] * (poly[..., 1] - p0[:, None, 1]) - e[:, None, 1] * (poly[..., 0] - p0[:, None, 0])
    )
    nxt = np.where(idx + 1 < n[:, None], idx + 1, 0)
    q = np.take_along_axis(poly, nxt[..., None], axis=1)
    dq = np.take_along_axis(d, nxt, axis=1)
    inside = d >= 0
    inside_q = dq >= 0
    keep = valid & inside
    cross = valid & (inside != inside_q)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, d / (d - dq), 0.0)
    ipt = poly + t[..., None] * (q - poly)
    # Candidates in boundary order: vertex i (if inside), then the crossing on edge i -> i+1.
    cand = np.stack([poly, ipt], axis=2).reshape(P, 2 * C, 2)
    mask = np.stack([keep, cross], axis=2).reshape(P, 2 * C)
    order = np.argsort(~mask, axis=1, kind="stable")[:, : C + 1]
    out = np.take_along_axis(cand, order[..., None], axis=1)
    n_out = np.minimum(mask.sum(axis=1), C + 1)
    return out, n_out


def bev_intersection_area(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """Intersection area of convex quadrilaterals row by row (exact polygon clipping in float64).

    Parameters
    ----------
    corners_a, corners_b : (P, 4, 2) float64
        Corners in boundary order (either orientation), metres.

    Returns
    -------
    (P,) float64, square metres. Zero where either quadrilateral has no area.
    """
    a = np.asarray(corners_a, dtype=np.float64)
    b = np.asarray(corners_b, dtype=np.float64)
    P = a.shape[0]
    if P == 0:
        return np.zeros(0)
    # Work relative to b's first corner: keeps the products small (far-away boxes lose no digits).
    origin = b[:, :1, :]
    a = a - origin
    b = b - origin
    n4 = np.full(P, 4)
    area_a = _polygon_area(a, n4)
    area_b = _polygon_area(b, n4)
    # Orientation of b: interior on the left of its edges when the signed area is positive.
    sb = 0.5 * np.sum(
        b[:, :, 0] * np.roll(b[:, :, 1], -1, axis=1) - b[:, :, 1] * np.roll(b[:, :, 0], -1, axis=1), axis=1
    )
    orient = np.sign(sb)
    poly, n = a, n4
    for k in range(4):
        poly, n = _clip_half_plane(poly, n, b[:, k], b[:, (k + 1) % 4], orient)
    inter = _polygon_area(poly, n)
    ok = (area_a > 0) & (area_b > 0)
    return np.where(ok, np.minimum(inter, np.minimum(area_a, area_b)), 0.0)


def _bev_inter_pairs(a5: np.ndarray, b5: np.ndarray) -> np.ndarray:
    """BEV intersection areas of ``(P, 5)`` box pairs, computed only where circumscribed circles meet."""
    P = a5.shape[0]
    inter = np.zeros(P)
    if P == 0:
        return inter
    good = (a5[:, 2] > 0) & (a5[:, 3] > 0) & (b5[:, 2] > 0) & (b5[:, 3] > 0)
    ra = 0.5 * np.hypot(a5[:, 2], a5[:, 3])
    rb = 0.5 * np.hypot(b5[:, 2], b5[:, 3])
    dist = np.hypot(a5[:, 0] - b5[:, 0], a5[:, 1] - b5[:, 1])
    # Disjoint circumscribed circles -> disjoint rectangles (exact test, with a hair of slack).
    near = np.flatnonzero(good & (dist <= (ra + rb) * (1 + 1e-9) + 1e-12))
    if near.size:
        inter[near] = bev_intersection_area(bev_corners(a5[near]), bev_corners(b5[near]))
    return inter


def iou_bev_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Rotated bird's-eye-view overlap row by row, ``(P, 5)`` ``(x, z, l, w, ry)`` each -> ``(P,)`` float64."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 5)
    inter = _bev_inter_pairs(a, b)
    area_a = a[:, 2] * a[:, 3]
    area_b = b[:, 2] * b[:, 3]
    return _ratio(inter, area_a, area_b, criterion, inter > 0)


def iou_bev(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Rotated BEV overlap matrix, ``(N, 5)`` x ``(M, 5)`` -> ``(N, M)`` float64."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 5)
    ia, ib = _grid(len(a), len(b))
    return iou_bev_pairs(a[ia], b[ib], criterion).reshape(len(a), len(b))


# ------------------------------------------------------------------------------------------------ 3D
def to_bev(boxes_3d: np.ndarray) -> np.ndarray:
    """``(N, 7)`` ``(x, y, z, h, w, l, ry)`` -> ``(N, 5)`` ``(x, z, l, w, ry)``."""
    b = np.asarray(boxes_3d, dtype=np.float64).reshape(-1, 7)
    return b[:, [0, 2, 5, 4, 6]]


def iou_3d_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """3D overlap row by row, ``(P, 7)`` ``(x, y, z, h, w, l, ry)`` each -> ``(P,)`` float64.

    Intersection volume = BEV intersection area x ``max(0, min(y_a, y_b) - max(y_a - h_a, y_b - h_b))``
    (devkit ``box3DOverlap``: ``y`` is the bottom of the box, ``y - h`` its top, camera y down).
    """
    return iou_bev_3d_pairs(boxes_a, boxes_b, criterion)[1]


def iou_bev_3d_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """BEV and 3D overlaps of ``(P, 7)`` box pairs at once, sharing one BEV intersection per pair.

    Returns ``(bev, d3)``, each ``(P,)`` float64, equal to :func:`iou_bev_pairs` on the footprints and
    :func:`iou_3d_pairs`.
    """
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    inter_bev = _bev_inter_pairs(to_bev(a), to_bev(b))
    bev = _ratio(inter_bev, a[:, 5] * a[:, 4], b[:, 5] * b[:, 4], criterion, inter_bev > 0)
    y_bottom = np.minimum(a[:, 1], b[:, 1])
    y_top = np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3])
    inter = inter_bev * np.maximum(0.0, y_bottom - y_top)
    vol_a = a[:, 3] * a[:, 4] * a[:, 5]
    vol_b = b[:, 3] * b[:, 4] * b[:, 5]
    return bev, _ratio(inter, vol_a, vol_b, criterion, inter > 0)


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """3D overlap matrix, ``(N, 7)`` x ``(M, 7)`` -> ``(N, M)`` float64."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    ia, ib = _grid(len(a), len(b))
    return iou_3d_pairs(a[ia], b[ib], criterion).reshape(len(a), len(b))


# ---------------------------------------------------------------------------------------------- util
def _grid(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    ia, ib = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    return ia.ravel(), ib.ravel()


def _ratio(inter, size_a, size_b, criterion: int, valid) -> np.ndarray:
    """``inter`` over the union (``criterion=-1``), ``size_a`` (0) or ``size_b`` (1); 0 where not ``valid``."""
    if criterion == -1:
        den = size_a + size_b - inter
    elif criterion == 0:
        den = size_a
    elif criterion == 1:
        den = size_b
    else:
        raise ValueError(f"criterion must be -1, 0 or 1, got {criterion}")
    den = np.asarray(den, dtype=np.float64)
    ok = np.asarray(valid) & (den != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, inter / np.where(ok, den, 1.0), 0.0)
