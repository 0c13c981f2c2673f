"""The heatmap splat: ``draw_gaussian`` against the formula it implements, inside, at the borders and overlapping."""

import math

import numpy as np
import pytest

from detector import encoding as enc


def _splat(h, w, center, radius):
    """``exp(-d^2 / (2 sigma^2))``, ``sigma = (2 r + 1) / 6``, on the ``(2r+1)^2`` square about the centre, else 0."""
    cu, cv = center
    sigma = (2 * radius + 1) / 6.0
    out = np.zeros((h, w))
    for v in range(h):
        for u in range(w):
            du, dv = u - cu, v - cv
            if abs(du) <= radius and abs(dv) <= radius:
                out[v, u] = math.exp(-(du * du + dv * dv) / (2 * sigma * sigma))
    return out


def test_an_interior_splat_is_the_gaussian_of_its_radius():
    # a bare peak, a sum or another sigma all changed nothing that was tested
    heat = np.zeros((9, 11), np.float32)
    enc.draw_gaussian(heat, (6, 4), 2)
    assert heat.dtype == np.float32
    assert np.allclose(heat, _splat(9, 11, (6, 4), 2), rtol=1e-6, atol=0)
    assert heat[4, 6] == 1.0  # exactly 1: the focal loss finds its positives by target == 1
    assert np.count_nonzero(heat == 1.0) == 1
    # sigma = 5/6 for r = 2: one cell away exp(-18/25), at the square's corner exp(-144/25)
    assert heat[4, 7] == pytest.approx(math.exp(-18 / 25), rel=1e-6)
    assert heat[2, 4] == pytest.approx(math.exp(-144 / 25), rel=1e-6)
    assert heat[4, 9] == 0.0 and heat[1, 6] == 0.0  # nothing beyond the radius
    # (u, v) is (column, row)
    wide = np.zeros((5, 9), np.float32)
    enc.draw_gaussian(wide, (7, 1), 1)
    assert wide[1, 7] == 1.0 and np.allclose(wide, _splat(5, 9, (7, 1), 1), rtol=1e-6, atol=0)


@pytest.mark.parametrize("center", [(0, 0), (10, 8), (0, 5), (4, 0), (10, 3), (1, 7)])
def test_a_splat_at_the_border_is_clipped_not_shifted(center):
    # a centre on or next to the edge: the part of the square inside the map, centred where it was asked
    heat = np.zeros((9, 11), np.float32)
    enc.draw_gaussian(heat, center, 3)
    assert np.allclose(heat, _splat(9, 11, center, 3), rtol=1e-6, atol=0)
    assert heat[center[1], center[0]] == 1.0


def test_a_centre_outside_the_map_draws_nothing():
    # a negative slice start would wrap round and paint the opposite edge
    for center in [(11, 4), (3, 9), (-1, 4), (3, -1)]:
        heat = np.zeros((9, 11), np.float32)
        enc.draw_gaussian(heat, center, 2)
        assert not heat.any(), center


def test_overlapping_splats_combine_by_maximum():
    # two objects side by side: each keeps its peak at 1 and the cells between them take the larger value,
    # never a sum above 1 (which would make extra "positives" and shift the peaks)
    heat = np.zeros((9, 12), np.float32)
    enc.draw_gaussian(heat, (4, 4), 2)
    enc.draw_gaussian(heat, (6, 4), 3)
    expected = np.maximum(_splat(9, 12, (4, 4), 2), _splat(9, 12, (6, 4), 3))
    assert np.allclose(heat, expected, rtol=1e-6, atol=0)
    assert heat.max() == 1.0 and np.count_nonzero(heat == 1.0) == 2
    s2, s3 = 5 / 6, 7 / 6
    assert heat[4, 5] == pytest.approx(max(math.exp(-1 / (2 * s2 * s2)), math.exp(-1 / (2 * s3 * s3))), rel=1e-6)
    # a smaller splat inside a larger one leaves the larger where it is higher
    heat2 = heat.copy()
    enc.draw_gaussian(heat2, (6, 4), 1)
    assert np.allclose(heat2, np.maximum(heat, _splat(9, 12, (6, 4), 1)), rtol=1e-6, atol=0)
    # and what was in the heatmap before stays where it is higher
    base = np.full((5, 5), 0.9, np.float32)
    enc.draw_gaussian(base, (2, 2), 2)
    assert np.allclose(base, np.maximum(0.9, _splat(5, 5, (2, 2), 2)), rtol=1e-6, atol=0)
