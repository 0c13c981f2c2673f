"""IoU: hand values, brute force (shapely/GEOS clipping, Monte Carlo), conventions shared with geomono.boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from geomono.boxes import box_corners
from geomono.metrics.iou import (
    bev_corners,
    bev_intersection_area,
    iou_2d,
    iou_2d_pairs,
    iou_3d,
    iou_3d_pairs,
    iou_bev,
    iou_bev_3d_pairs,
    iou_bev_pairs,
)


def random_boxes_3d(rng, n, spread=2.0):
    """(n, 7) boxes (x, y, z, h, w, l, ry) around the same spot so that most pairs overlap."""
    return np.column_stack(
        [
            rng.normal(0, spread, n),
            rng.normal(1.6, 0.3, n),
            20 + rng.normal(0, spread, n),
            rng.uniform(0.5, 2.5, n),
            rng.uniform(0.4, 2.5, n),
            rng.uniform(0.4, 5.0, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )


def test_2d_hand_values():
    a = np.array([[0, 0, 10, 10]], float)
    assert iou_2d(a, a)[0, 0] == 1.0
    assert iou_2d(a, np.array([[5, 0, 15, 10]], float))[0, 0] == pytest.approx(50 / 150)
    assert iou_2d(a, np.array([[10, 0, 20, 10]], float))[0, 0] == 0.0  # touching: zero width
    assert iou_2d(a, np.array([[20, 20, 30, 30]], float))[0, 0] == 0.0
    big = np.array([[0, 0, 20, 20]], float)
    assert iou_2d_pairs(a, big, criterion=0)[0] == 1.0  # over the first box's own area (DontCare rule)
    assert iou_2d_pairs(a, big, criterion=1)[0] == pytest.approx(0.25)
    assert iou_2d(np.zeros((0, 4)), a).shape == (0, 1)


def test_bev_corners_follow_the_label_convention():
    rng = np.random.default_rng(0)
    for b in random_boxes_3d(rng, 20):
        x, y, z, h, w, l, ry = b
        corners = box_corners((h, w, l), (x, y, z), ry)  # (8, 3), geomono.boxes
        ours = bev_corners(np.array([[x, z, l, w, ry]]))[0]
        # Same rectangle: every footprint corner of geomono.boxes is one of ours.
        d = np.linalg.norm(corners[:4, None, [0, 2]] - ours[None], axis=-1)
        assert np.allclose(d.min(axis=1), 0, atol=1e-9)


def test_bev_hand_values():
    car = np.array([[0.0, 20.0, 3.9, 1.6, 0.0]])
    assert iou_bev(car, car)[0, 0] == pytest.approx(1.0, abs=1e-12)
    side = car.copy()
    side[0, 1] += 0.4  # ry = 0: width along z; a 40 cm sideways shift
    assert iou_bev(car, side)[0, 0] == pytest.approx(1.2 / 2.0, abs=1e-12)
    ahead = car.copy()
    ahead[0, 0] += 0.4  # along the length
    assert iou_bev(car, ahead)[0, 0] == pytest.approx(3.5 / 4.3, abs=1e-12)
    turned = car.copy()
    turned[0, 4] = math.pi  # a half turn is the same rectangle
    assert iou_bev(car, turned)[0, 0] == pytest.approx(1.0, abs=1e-12)
    cross = car.copy()
    cross[0, 4] = math.pi / 2  # perpendicular: 1.6 x 1.6 in common
    assert iou_bev(car, cross)[0, 0] == pytest.approx(2.56 / (2 * 6.24 - 2.56), abs=1e-12)
    square = np.array([[0.0, 0.0, 2.0, 2.0, 0.0]])
    diamond = np.array([[0.0, 0.0, 2.0, 2.0, math.pi / 4]])
    octagon = 8 * (math.sqrt(2) - 1)  # the regular octagon common to both
    assert iou_bev(square, diamond)[0, 0] == pytest.approx(octagon / (8 - octagon), abs=1e-12)
    far = car.copy()
    far[0, 0] += 50
    assert iou_bev(car, far)[0, 0] == 0.0
    flat = car.copy()
    flat[0, 3] = 0.0
    assert iou_bev(car, flat)[0, 0] == 0.0


def test_bev_matches_geos_clipping_on_random_boxes():
    rng = np.random.default_rng(1)
    a = random_boxes_3d(rng, 3000, spread=1.0)[:, [0, 2, 5, 4, 6]]
    b = random_boxes_3d(rng, 3000, spread=1.0)[:, [0, 2, 5, 4, 6]]
    ca, cb = bev_corners(a), bev_corners(b)
    ref = shapely.area(shapely.intersection(shapely.polygons(ca), shapely.polygons(cb)))
    ours = bev_intersection_area(ca, cb)
    assert np.mean(ref > 0) > 0.5  # most pairs overlap: a meaningful check
    assert np.max(np.abs(ours - ref)) < 1e-12
    area_a, area_b = a[:, 2] * a[:, 3], b[:, 2] * b[:, 3]
    assert np.allclose(iou_bev_pairs(a, b), ref / (area_a + area_b - ref), atol=1e-12, rtol=0)
    # Either argument order, either corner orientation.
    assert np.allclose(bev_intersection_area(cb, ca[:, ::-1]), ref, atol=1e-12, rtol=0)


def _monte_carlo_3d(a, b, rng, n=400_000):
    """Fraction estimate of the intersection volume of two boxes by sampling inside box a."""
    x, y, z, h, w, l, ry = a
    u = rng.uniform(-0.5, 0.5, (n, 3)) * [l, h, w]
    c, s = math.cos(ry), math.sin(ry)
    px = x + c * u[:, 0] + s * u[:, 2]
    pz = z - s * u[:, 0] + c * u[:, 2]
    py = y - h / 2 + u[:, 1]
    X, Y, Z, H, W, L, RY = b
    c2, s2 = math.cos(RY), math.sin(RY)
    dx, dz = px - X, pz - Z
    along = c2 * dx - s2 * dz  # inverse of the rotation above
    across = s2 * dx + c2 * dz
    inside = (np.abs(along) <= L / 2) & (np.abs(across) <= W / 2) & (py <= Y) & (py >= Y - H)
    return inside.mean() * h * w * l


def test_3d_against_monte_carlo():
    rng = np.random.default_rng(2)
    boxes = random_boxes_3d(rng, 24, spread=0.8)
    for a, b in zip(boxes[:12], boxes[12:]):
        inter_mc = _monte_carlo_3d(a, b, rng)
        vol = a[3] * a[4] * a[5] + b[3] * b[4] * b[5]
        iou = iou_3d_pairs(a[None], b[None])[0]
        inter = iou * vol / (1 + iou)
        # Monte Carlo standard error of the volume: sqrt(p (1 - p) / n) * V_a <= 0.0008 V_a.
        assert inter == pytest.approx(inter_mc, abs=0.004 * a[3] * a[4] * a[5] + 1e-9)


def test_3d_hand_values_and_vertical_overlap():
    car = np.array([[0.0, 1.6, 20.0, 1.5, 1.6, 3.9, 0.3]])
    assert iou_3d(car, car)[0, 0] == pytest.approx(1.0, abs=1e-12)
    up = car.copy()
    up[0, 1] -= 0.75  # half the height higher (y down): overlap 0.75 m of 1.5 m
    assert iou_3d(car, up)[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    assert iou_bev(car[:, [0, 2, 5, 4, 6]], up[:, [0, 2, 5, 4, 6]])[0, 0] == pytest.approx(1.0, abs=1e-12)
    above = car.copy()
    above[0, 1] -= 1.5  # stacked: touching faces, no volume
    assert iou_3d(car, above)[0, 0] == 0.0
    small = car.copy()
    small[0, 3:6] = car[0, 3:6] / 2
    small[0, 1] = 1.6 - 0.375  # centred inside vertically
    assert iou_3d(small, car)[0, 0] == pytest.approx(1 / 8, abs=1e-12)
    assert iou_3d_pairs(small, car, criterion=0)[0] == pytest.approx(1.0, abs=1e-12)
    bev, d3 = iou_bev_3d_pairs(car, up)
    assert (bev[0], d3[0]) == pytest.approx((1.0, 1 / 3), abs=1e-12)


def test_symmetric_and_translation_invariant():
    rng = np.random.default_rng(3)
    a, b = random_boxes_3d(rng, 500), random_boxes_3d(rng, 500)
    assert np.allclose(iou_3d_pairs(a, b), iou_3d_pairs(b, a), atol=1e-12, rtol=0)
    shift = np.array([123.4, -5.0, 678.9, 0, 0, 0, 0])
    assert np.allclose(iou_3d_pairs(a + shift, b + shift), iou_3d_pairs(a, b), atol=1e-9, rtol=0)
    m = iou_3d(a[:7], b[:9])
    assert m.shape == (7, 9)
    assert m[3, 5] == iou_3d_pairs(a[3:4], b[5:6])[0]
