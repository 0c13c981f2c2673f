import numpy as np
import pytest
from attitude_scenes import draw_segments

from geomono.segments import (
    detect_segments,
    fill_side_mask,
    normalize_segments,
    segment_lengths,
    segment_lines,
)


@pytest.mark.parametrize(
    "raw, n",
    [(None, 0), (np.zeros((0, 4), np.float32), 0), (np.ones((5, 1, 4), np.float32), 5), (np.ones((3, 4)), 3)],
)
def test_normalize_shapes(raw, n):
    out = normalize_segments(raw)
    assert out.shape == (n, 4) and out.dtype == np.float64


def test_normalize_drops_nan_rows():
    raw = np.array([[0, 0, 1, 1], [np.nan, 0, 1, 1]], np.float32)
    assert normalize_segments(raw).shape == (1, 4)


@pytest.mark.parametrize("method", ["lsd", "fld"])
@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_detect_finds_drawn_lines_in_input_pixels(method, scale):
    truth = np.array([[40.0, 50.0, 300.0, 60.0], [100.0, 200.0, 110.0, 20.0]])
    img = draw_segments(truth, (400, 240), thickness=3)
    segs = detect_segments(img, method, scale)
    assert segs.ndim == 2 and segs.shape[1] == 4 and segs.dtype == np.float64
    long = segs[segment_lengths(segs) > 100]
    assert len(long) >= 2
    # Every long detection lies along one of the true lines (an edge of the 3 px stroke, blurred).
    lines = segment_lines(truth)
    for s in long:
        ends = np.array([[s[0], s[1], 1.0], [s[2], s[3], 1.0]])
        assert np.min(np.max(np.abs(ends @ lines.T), axis=0)) < 2.0 + 1.5 / scale


def test_detect_grey_bgr_bgra_16bit_and_blank():
    truth = np.array([[40.0, 50.0, 300.0, 60.0]])
    grey = draw_segments(truth, (400, 240))
    bgr = np.repeat(grey[:, :, None], 3, axis=2)
    bgra = np.concatenate([bgr, np.full_like(grey, 255)[:, :, None]], axis=2)
    g16 = grey.astype(np.uint16) * 257
    ref = detect_segments(grey)
    for img in (bgr, bgra, g16):
        np.testing.assert_allclose(detect_segments(img), ref)
    assert detect_segments(np.zeros((50, 50), np.uint8)).shape == (0, 4)
    assert detect_segments(np.zeros((1, 1), np.uint8)).shape == (0, 4)


def test_unknown_method():
    with pytest.raises(ValueError):
        detect_segments(np.zeros((10, 10), np.uint8), "hough")


def test_fill_side_mask():
    img = np.full((100, 100), 128, np.uint8)
    img[:, :20] = 0
    segs = np.array([[20.0, 10.0, 20.0, 90.0], [50.0, 10.0, 50.0, 90.0]])
    np.testing.assert_array_equal(fill_side_mask(img, segs), [True, False])


def test_segment_lines_contain_endpoints():
    rng = np.random.default_rng(0)
    segs = rng.uniform(0, 500, (20, 4))
    lines = segment_lines(segs)
    np.testing.assert_allclose(np.hypot(lines[:, 0], lines[:, 1]), 1.0)
    for s, l in zip(segs, lines):
        assert abs(l @ [s[0], s[1], 1]) < 1e-9 and abs(l @ [s[2], s[3], 1]) < 1e-9
