import cv2
import numpy as np
import pytest
from attitude_scenes import draw_segments

from geomono.segments import (
    ALIGNMENT_PRECISION,
    _first_max_row,
    alignment_log10_nfa,
    clip_to_rows,
    covered_fraction,
    detect_segments,
    fill_side_mask,
    log10_tail_bound,
    normalize_segments,
    refine_segments,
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


def test_normalize_keeps_each_segments_values_in_order():
    # QA (session 30): the shape checks above pass a reshape that scrambles the numbers; OpenCV 4's (N, 1, 4) and
    # OpenCV 5's (N, 4) give the same rows, (x1, y1, x2, y2) each
    rows = np.arange(20, dtype=np.float32).reshape(5, 4) * 1.5
    for raw in (rows, rows[:, None, :]):
        np.testing.assert_array_equal(normalize_segments(raw), rows.astype(np.float64))
    with_nan = np.vstack([rows[:2], [[np.nan, 1, 2, 3]], rows[2:]])
    np.testing.assert_array_equal(normalize_segments(with_nan), rows)


@pytest.mark.parametrize("method", ["lsd", "fld"])
@pytest.mark.parametrize("scale", [1.0, 0.75, 0.5])
def test_detect_finds_drawn_lines_in_input_pixels(method, scale):
    truth = np.array([[40.0, 50.0, 300.0, 60.0], [100.0, 200.0, 110.0, 20.0]])
    img = draw_segments(truth, (400, 240), thickness=3)
    segs = detect_segments(img, method, scale)
    assert segs.ndim == 2 and segs.shape[1] == 4 and segs.dtype == np.float64
    # At half resolution FLD's straightness tolerance is scaled with the image (segments.FLD_DISTANCE_PX),
    # so it splits the drawn strokes' pixel staircases into shorter pieces; each must still lie on a line.
    long = segs[segment_lengths(segs) > (100 if scale == 1.0 else 40)]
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


def _edge_image(line: np.ndarray, size=(320, 200), blur_px: float = 1.0, seed: int = 0) -> np.ndarray:
    """A blurred step edge along the homogeneous ``line`` (dark where ``l . p < 0``), with noise."""
    import cv2

    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    dist = line[0] * u + line[1] * v + line[2]
    # Supersampled step: the pixel's covered fraction, then a Gaussian blur (an optical edge).
    img = 60.0 + 120.0 * np.clip(dist + 0.5, 0.0, 1.0)
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    img += np.random.default_rng(seed).normal(0.0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _endpoint_error(segs: np.ndarray, line: np.ndarray) -> np.ndarray:
    ends = np.concatenate([segs[:, :2], segs[:, 2:]], axis=0)
    return np.abs(ends @ line[:2] + line[2])


@pytest.mark.parametrize("angle_deg", [0.0, 3.0, 31.0, 88.5])
def test_refine_recovers_a_known_edge_line(angle_deg):
    a = np.radians(angle_deg)
    n = np.array([-np.sin(a), np.cos(a)])
    c = np.array([160.3, 100.7])
    line = np.array([n[0], n[1], -n @ c])
    img = _edge_image(line)
    # A coarse segment 1.2 px off the edge and 0.4 degrees off its direction (a half-resolution detection).
    b = np.radians(0.4)
    t_off = np.array([np.cos(a + b), np.sin(a + b)])
    p0, p1 = c + 1.2 * n - 70 * t_off, c + 1.2 * n + 70 * t_off
    coarse = np.array([[*p0, *p1]])
    refined, ok = refine_segments(img, coarse)
    assert ok.all()
    err_coarse = _endpoint_error(coarse, line).max()
    err_refined = _endpoint_error(refined, line).max()
    assert err_coarse > 0.6
    assert err_refined < 0.08, (err_coarse, err_refined)
    # The end points stay where the segment was, projected onto the edge.
    assert np.hypot(*(refined[0, :2] - p0)) < 2.0 and np.hypot(*(refined[0, 2:] - p1)) < 2.0


def test_refine_beats_half_resolution_detection():
    a = np.radians(12.0)
    n = np.array([-np.sin(a), np.cos(a)])
    c = np.array([161.37, 98.21])
    line = np.array([n[0], n[1], -n @ c])
    img = _edge_image(line, seed=3)
    coarse = detect_segments(img, "fld", 0.5)
    coarse = coarse[segment_lengths(coarse) > 60]
    assert len(coarse) >= 1
    refined, ok = refine_segments(img, coarse)
    assert ok.all()
    err_coarse = np.median(_endpoint_error(coarse, line))
    err_refined = np.median(_endpoint_error(refined, line))
    assert err_refined < 0.1 and err_refined < 0.5 * err_coarse, (err_coarse, err_refined)


def test_refine_leaves_segments_without_an_edge():
    img = np.full((100, 100), 128, np.uint8)
    segs = np.array([[10.0, 50.0, 90.0, 50.0]])
    out, ok = refine_segments(img, segs)
    assert not ok.any()
    np.testing.assert_array_equal(out, segs)
    empty, ok0 = refine_segments(img, np.zeros((0, 4)))
    assert empty.shape == (0, 4) and ok0.shape == (0,)
    with pytest.raises(ValueError):
        refine_segments(img, segs, peak="cubic")


def _many_edges_image(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 640x480 image of random blurred rectangles and their edges as segments (noisy, seeded)."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((480, 640), 90.0)
    segs = []
    for _ in range(60):
        u0, v0 = rng.uniform(20, 420), rng.uniform(20, 260)
        w, h = rng.uniform(60, 200), rng.uniform(60, 200)
        img[int(v0) : int(v0 + h), int(u0) : int(u0 + w)] = rng.uniform(20, 240)
        segs.append([int(u0) - 0.5, int(v0) - 0.5 + h / 2, int(u0) - 0.5, int(v0) + h / 2 + 20])
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), np.array(segs) + rng.normal(0.0, 0.3, (len(segs), 4))


def test_refine_is_per_segment_and_reads_long_profile_sets_in_blocks():
    # The profiles of all segments are read with one remap per block of samples; refining a set at
    # once must give each segment what refining it alone gives, also past the block width (> 32000
    # samples: 160 long segments of 256 samples each beside 60 short ones).
    from geomono import segments as seg_mod

    img, segs = _many_edges_image()
    long = np.tile(np.array([[100.0, 100.0, 400.0, 100.0], [300.0, 50.0, 300.0, 400.0]]), (80, 1))
    many = np.concatenate([segs, long])
    n_samples = np.clip(np.ceil(0.9 * segment_lengths(many)), 8, 256).sum()
    assert n_samples > seg_mod._REMAP_COLS
    together, ok = refine_segments(img, many)
    alone = np.array([refine_segments(img, s[None])[0][0] for s in many])
    np.testing.assert_array_equal(together, alone)
    assert ok.sum() >= 10 and not np.array_equal(together[ok], many[ok])  # the comparison is not vacuous


def test_refine_float_buffer_is_per_image_and_per_thread():
    # The float copy of a uint8 image is a reused buffer: a second image of the same shape must not see
    # the first's pixels, and threads must not share it.
    from concurrent.futures import ThreadPoolExecutor

    img_a, segs_a = _many_edges_image(seed=1)
    img_b, segs_b = _many_edges_image(seed=2)
    ref_a = refine_segments(img_a.astype(np.float32), segs_a)[0]  # float input: no buffer
    ref_b = refine_segments(img_b.astype(np.float32), segs_b)[0]
    np.testing.assert_array_equal(refine_segments(img_a, segs_a)[0], ref_a)
    np.testing.assert_array_equal(refine_segments(img_b, segs_b)[0], ref_b)
    with ThreadPoolExecutor(2) as pool:
        jobs = [
            pool.submit(refine_segments, img, segs)
            for _ in range(4)
            for img, segs in ((img_a, segs_a), (img_b, segs_b))
        ]
        results = [j.result()[0] for j in jobs]
    for k, res in enumerate(results):
        np.testing.assert_array_equal(res, ref_a if k % 2 == 0 else ref_b)


def test_clip_to_rows_cuts_orients_and_flags():
    segs = np.array(
        [
            [10.0, 90.0, 20.0, 10.0],  # crosses both rows, given bottom-up
            [0.0, 30.0, 5.0, 40.0],  # inside
            [0.0, 0.0, 5.0, 10.0],  # above
            [0.0, 50.0, 9.0, 50.0],  # horizontal on the lower row: the next band's
            [0.0, 20.0, 9.0, 20.0],  # horizontal on the upper row: this band's
        ]
    )
    out, cut = clip_to_rows(segs, 20.0, 50.0)
    np.testing.assert_allclose(out[0], [18.75, 20.0, 15.0, 50.0])
    assert cut[0].tolist() == [True, True]
    np.testing.assert_allclose(out[1], segs[1])
    assert cut[1].tolist() == [False, False]
    np.testing.assert_allclose(out[2], segs[4])
    assert len(out) == 3


def _grid_scene(size=(640, 360)) -> tuple[np.ndarray, np.ndarray]:
    """Steep strokes across the middle rows, one shallow stroke across the middle, short ones at the top."""
    w, h = size
    steep = []
    for k, ang in enumerate(np.linspace(70.0, 110.0, 6)):
        d = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
        half = 0.28 * h / d[1]
        u = 50.0 + 65.0 * k
        steep.append([u - half * d[0], h / 2 - half * d[1], u + half * d[0], h / 2 + half * d[1]])
    shallow = [[430.0, h / 2 - 22.0, 620.0, h / 2 + 18.0]]
    short = [[30.0 + 50 * k, 20.0, 60.0 + 50 * k, 35.0] for k in range(6)]
    truth = np.array(steep + shallow + short)
    return draw_segments(truth, size, thickness=3), truth


# Not FLD at half resolution: in the half-size image these strokes are pixel staircases, which FLD fits
# differently in every crop (whole or banded), so the join has no single right answer there. Its bands
# are checked on real frames below.
@pytest.mark.parametrize("method, bands", [("lsd", 2), ("lsd", 3), ("fld", 2), ("fld", 3)])
def test_bands_join_segments_across_seams(method, bands):
    img, truth = _grid_scene()
    whole = detect_segments(img, method)
    split = detect_segments(img, method, bands=bands)
    assert np.array_equal(split, detect_segments(img, method, bands=bands))  # deterministic

    def longest(segs, line):
        ends = np.abs(segs.reshape(-1, 2, 2) @ line[:2] + line[2])
        return segment_lengths(segs[np.all(ends < 3.0, axis=1)]).max(initial=0.0)

    # Each long stroke crosses a seam; the longest detection along it is about as long as the whole
    # image's (unjoined, it would be about half as long).
    for line, length in zip(segment_lines(truth[:7]), segment_lengths(truth[:7])):
        assert longest(whole, line) > 0.8 * length
        assert longest(split, line) > 0.95 * longest(whole, line)
    # And nothing is found twice: about as many segments as in one call.
    assert abs(len(split) - len(whole)) <= 2 + len(whole) // 10


def test_bands_need_rows_and_an_integer():
    img, _ = _grid_scene((200, 40))
    np.testing.assert_array_equal(detect_segments(img, "fld", 1.0, bands=2), detect_segments(img, "fld"))
    for bad in (0, 2.0):
        with pytest.raises(ValueError, match="bands"):
            detect_segments(img, "fld", 1.0, bands=bad)


def test_covered_fraction():
    a = np.array([[0.0, 0.0, 100.0, 0.0]])
    assert covered_fraction(a, a) == 1.0
    assert covered_fraction(a, np.array([[0.0, 0.5, 50.0, 0.5]])) == pytest.approx(0.5, abs=0.02)
    assert covered_fraction(a, np.array([[0.0, 3.0, 100.0, 3.0]])) == 0.0  # too far
    assert covered_fraction(a, np.array([[0.0, 0.0, 100.0, 10.0]])) < 0.2  # 5.7 degrees off
    assert covered_fraction(np.zeros((0, 4)), a) == 1.0


@pytest.mark.parametrize("method, scale", [("lsd", 1.0), ("fld", 0.5)])
def test_bands_find_what_one_call_finds_on_real_frames(kitti_object_root, method, scale):
    import cv2

    for path in sorted((kitti_object_root / "image_2").glob("*.png"))[:6]:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        whole, split = detect_segments(img, method, scale), detect_segments(img, method, scale, bands=2)
        whole, split = whole[segment_lengths(whole) >= 20], split[segment_lengths(split) >= 20]
        # Measured on the 16 frames and 15 YUD images (bench/bands.py): at least 0.98 either way.
        assert covered_fraction(whole, split) > 0.96, path.name
        assert covered_fraction(split, whole) > 0.96, path.name


def test_detectors_are_per_thread():
    # Two threads sharing one FastLineDetector corrupt its memory (glibc aborts the process): each thread
    # has its own, and concurrent calls give what serial ones give.
    from concurrent.futures import ThreadPoolExecutor

    img, _ = _grid_scene()
    ref = {m: detect_segments(img, m) for m in ("lsd", "fld")}
    with ThreadPoolExecutor(4) as pool:
        jobs = [(m, pool.submit(detect_segments, img, m)) for _ in range(8) for m in ("lsd", "fld")]
        for m, job in jobs:
            np.testing.assert_array_equal(job.result(), ref[m])


def test_bands_work_in_a_forked_child():
    # The band threads belong to the process that made them; a forked child makes its own pool.
    import multiprocessing

    img, _ = _grid_scene()
    ref = detect_segments(img, "fld", 1.0, bands=2)  # the parent's pool exists now
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        out = pool.apply_async(detect_segments, (img, "fld", 1.0, 2)).get(timeout=60)
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("rows", [2, 3, 5, 7])
def test_first_max_row_is_argmax_with_ties(rows):
    rng = np.random.default_rng(rows)
    g = rng.integers(0, 4, size=(rows, 500)).astype(np.float32)  # many ties
    g[:, :10] = 1.0  # all rows equal: the first
    np.testing.assert_array_equal(_first_max_row(g), np.argmax(g, axis=0))


def test_tail_bound_is_an_upper_bound_on_the_binomial_tail():
    from scipy.stats import binom

    for n in (8, 20, 100, 255):
        for k in range(0, n + 1, max(n // 10, 1)):
            exact = binom.logsf(k - 1, n, ALIGNMENT_PRECISION) / np.log(10)
            bound = float(log10_tail_bound(k, n, ALIGNMENT_PRECISION))
            assert bound >= exact - 1e-9, (k, n)
            assert bound <= 0.0
    # All n aligned: the bound is exact, n log10(1/8).
    assert float(log10_tail_bound(20, 20, 0.125)) == pytest.approx(20 * np.log10(0.125))
    # At or below the mean the bound says nothing.
    assert float(log10_tail_bound(2, 20, 0.125)) == 0.0


def test_alignment_nfa_tells_straight_edges_from_noise():
    import cv2

    # The edges of a blurred, slightly noisy rectangle, 25-200 px long: meaningful.
    rng = np.random.default_rng(1)
    img = np.full((300, 400), 80.0)
    img[100:220, 120:320] = 170.0
    img = np.clip(cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 3.0, img.shape), 0, 255).astype(np.uint8)
    edges = np.array([[130, 99.5, 310, 99.5], [119.5, 110, 119.5, 210], [200, 219.5, 225, 219.5]])
    _, _, nfa_edges = refine_segments(img, edges, nfa=True)
    assert np.all(nfa_edges < 0), nfa_edges
    # FastLineDetector's segments on white noise: not.
    rng = np.random.default_rng(2)
    noise = rng.integers(0, 256, (375, 1242)).astype(np.uint8)
    noise_segs = detect_segments(noise, "fld", 0.5)
    noise_segs = noise_segs[segment_lengths(noise_segs) >= 19.5]
    assert len(noise_segs) > 30  # FLD finds "segments" in noise
    out, ok, nfa_noise = refine_segments(noise, noise_segs, nfa=True)
    assert np.all(nfa_noise >= 0)
    # The test leaves the refinement as it is.
    out2, ok2 = refine_segments(noise, noise_segs)
    np.testing.assert_array_equal(out, out2)
    np.testing.assert_array_equal(ok, ok2)
    empty = refine_segments(noise, np.zeros((0, 4)), nfa=True)
    assert [x.shape for x in empty] == [(0, 4), (0,), (0,)]
    # A number of tests (W H)^(5/2): 20 of 20 aligned points in a 1242x375 image are meaningful, 12 are not.
    assert alignment_log10_nfa(np.array([20, 12]), np.array([20, 20]), 1242, 375).tolist()[0] < 0
    assert alignment_log10_nfa(np.array([20, 12]), np.array([20, 20]), 1242, 375).tolist()[1] > 0


def test_the_refinement_reads_an_image_wider_than_opencvs_remap_takes():
    # QA (session 25): cv2.remap asserts on a source of SHRT_MAX px a side: --fast's refinement raised a cv2
    # traceback on a 32767-px-wide image (the default path estimated it); its profiles are now read by scipy there
    from geomono.errors import ImageReadError
    from geomono.images import Undistortion
    from geomono.segments import refine_segments

    small = np.full((60, 400), 40, np.uint8)
    cv2.fillPoly(small, [np.array([[100, 0], [140, 60], [400, 60], [400, 0]], np.int32)], 230)  # one step edge
    small = cv2.GaussianBlur(small, (5, 5), 1.0)
    wide = np.zeros((60, 33000), np.uint8)
    wide[:, 32600:] = small
    seg = np.array([[103.0, 6.0, 136.0, 54.0]])
    a = refine_segments(small, seg)[0]
    b = refine_segments(wide, seg + [32600, 0, 32600, 0])[0]
    # the same fit, sampled by scipy (to float32's 0.002 px at u = 32700)
    np.testing.assert_allclose(b - [32600, 0, 32600, 0], a, atol=2e-3)
    assert np.abs(a - seg).max() > 0.1  # the refinement moved it
    with pytest.raises(ImageReadError, match="too large to undistort"):
        Undistortion(np.diag([1000.0, 1000.0, 1.0]), np.array([-0.1, 0, 0, 0, 0]), 33000, 120)


@pytest.mark.parametrize("shape, scale", [((16, 1000), 0.3), ((375, 1242), 0.01), ((5, 400), 1.0)])
def test_an_image_too_small_for_the_detectors_has_no_segments(shape, scale):
    # QA (session 29): FLD asserted (a cv2.error traceback) on an image under 6 px a side after --downscale
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, shape).astype(np.uint8)
    for method in ("fld", "lsd"):
        assert detect_segments(gray, method, scale=scale).shape == (0, 4)


def test_refinement_and_fill_mask_refuse_a_colour_frame_and_nan_segments():
    # QA (session 30): a BGR frame or a NaN segment failed deep inside (a broadcast error, "negative dimensions
    # are not allowed", an IndexError at -9223372036854775808)
    grey = np.zeros((60, 80), np.uint8)
    grey[:, 40:] = 200
    seg = np.array([[40.0, 5.0, 40.0, 55.0]])
    for fn in (refine_segments, fill_side_mask):
        with pytest.raises(ValueError, match=r"gray must be an \(H, W\) grey image, got shape \(60, 80, 3\)"):
            fn(np.dstack([grey] * 3), seg)
        with pytest.raises(ValueError, match="NaN or infinite end points"):
            fn(grey, np.array([[np.nan, 0, 10, 10]]))
        with pytest.raises(ValueError, match=r"segments must be \(N, 4\), got shape \(2, 3\)"):
            fn(grey, np.ones((2, 3)))
    out, refined = refine_segments(grey, seg[0])  # one segment as (4,)
    assert refined.all() and abs(out[0, 0] - 39.5) < 0.3
