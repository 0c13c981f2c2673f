"""Line segments from an image: OpenCV's LSD or FastLineDetector behind one function.

This is the one place where OpenCV's output shapes are normalised: OpenCV 5 returns ``(N, 4)`` and
an empty ``(0, 4)``, OpenCV 4 returned ``(N, 1, 4)`` and ``None``. Every caller gets
``(N, 4) float64`` segments ``(u0, v0, u1, v1)`` in pixels of the *input* image (``CONVENTIONS.md``:
the centre of the top-left pixel is ``(0, 0)``), whatever downscaling was used to find them.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

METHODS = ("lsd", "fld")

# FastLineDetector's straightness tolerance (its ``distance_threshold``), full-resolution px. On an
# image downscaled by ``s`` it is set to ``s`` times this, so that a segment may deviate from a straight
# line by the same amount in the input image's pixels whatever the scale: a constant tolerance in the
# small image lets a segment follow a curved or broken edge ``1 / s`` times further (measured on the
# KITTI warps of ``bench/attitude.py`` at ``s = 0.5`` with refinement: median pitch / roll errors 0.166 /
# 0.230 deg with the constant tolerance, 0.092 / 0.136 deg with the scaled one, 150 warps).
FLD_DISTANCE_PX = 1.414

# What each thread keeps for itself: its detector objects (OpenCV's detectors keep state between calls,
# and two threads calling one FastLineDetector at once corrupt its memory: measured, glibc aborts) and
# the refinement's float image buffer.
_per_thread = threading.local()


#: The smallest side, px, of an image the detectors are given: FLD asserts below 6 px (no segment fits anyway).
MIN_DETECT_SIDE_PX = 6


def _detector(method: str, scale: float = 1.0):
    cache = getattr(_per_thread, "detectors", None)
    if cache is None:
        cache = _per_thread.detectors = {}
    key = (method, float(scale))
    det = cache.get(key)
    if det is None:
        if method == "lsd":
            det = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
        elif method == "fld":
            # Keep short segments too (10 px of the detection image); the caller filters by length in
            # full-image pixels. No merging: merged segments bridge gaps between different edges.
            det = cv2.ximgproc.createFastLineDetector(10, FLD_DISTANCE_PX * min(scale, 1.0), 50, 50, 3, False)
        else:
            raise ValueError(f"segments: unknown method {method!r}, expected one of {METHODS}")
        cache[key] = det
    return det


def normalize_segments(raw) -> np.ndarray:
    """OpenCV's segment output of any version as ``(N, 4) float64``.

    Parameters
    ----------
    raw : None, (N, 4), (N, 1, 4) or (4,) array-like
        ``None`` and empty arrays give ``(0, 4)``.

    Returns
    -------
    (N, 4) float64, ``(u0, v0, u1, v1)`` px; rows with a non-finite value are dropped.
    """
    if raw is None:
        return np.zeros((0, 4), dtype=np.float64)
    arr = np.asarray(raw, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4), dtype=np.float64)
    if arr.size % 4 != 0:
        raise ValueError(f"segments: expected a multiple of 4 values, got shape {arr.shape}")
    arr = arr.reshape(-1, 4)
    return np.ascontiguousarray(arr[np.all(np.isfinite(arr), axis=1)])


def gray8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from a grey, BGR or BGRA image of any depth.

    The range is the type's: uint16 is divided by 257 (12-bit data in 16 bits reads dark); a float image is in
    [0, 1] when its largest value is at most 1, else in [0, 255] (clipped).
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if np.issubdtype(img.dtype, np.floating) and np.isnan(img).any():  # NaN pixels as the command line reads them
        from geomono.images import to_gray

        return np.ascontiguousarray(to_gray(img))
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        if img.dtype != np.uint8:
            img = _to_uint8(img)
        img = cv2.cvtColor(img, code)
    elif img.dtype != np.uint8:
        img = _to_uint8(img)
    return np.ascontiguousarray(img)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint16:
        return (img.astype(np.float32) / 257.0).round().astype(np.uint8)
    from geomono.images import float_to_255

    return np.clip(float_to_255(img), 0, 255).astype(np.uint8)


def detect_segments(gray_or_bgr: np.ndarray, method: str = "lsd", scale: float = 1.0, bands: int = 1) -> np.ndarray:
    """Detect line segments.

    Parameters
    ----------
    gray_or_bgr : (H, W) or (H, W, 3|4) array
        Grey or BGR(A) image; non-8-bit images are converted.
    method : {"lsd", "fld"}
        OpenCV's LineSegmentDetector (von Gioi et al., PAMI 2010) or ximgproc's FastLineDetector
        (Lee et al., ICRA 2014).
    scale : float
        Detect on the image resized by ``scale``, in ``(0, 4]`` (below 1 for speed), then map the
        segments back with ``u = u' / scale``. ``0.5`` is one Gaussian pyramid step (``cv2.pyrDown``),
        other reductions are a Gaussian low-pass then an exact affine resampling. FLD's straightness
        tolerance is scaled along (``FLD_DISTANCE_PX``). For full-resolution precision follow with
        :func:`refine_segments`.
    bands : int
        Detect in this many horizontal bands of the (resized) image at once, one thread each, and
        join the pieces of segments that cross a seam (1: the whole image in one call). Faster on
        several cores; the segments are nearly, not exactly, those of one call (BENCHMARKS.md).

    Returns
    -------
    (N, 4) float64
        Segments ``(u0, v0, u1, v1)`` in pixels of the input image.
    """
    if method not in METHODS:
        raise ValueError(f"segments: unknown method {method!r}, expected one of {METHODS}")
    if not (np.isfinite(scale) and 0.0 < scale <= 4.0):
        raise ValueError(f"segments: scale must be in (0, 4], got {scale}")
    if not (isinstance(bands, int) and bands >= 1):
        raise ValueError(f"segments: bands must be an integer >= 1, got {bands!r}")
    gray = gray8(gray_or_bgr)
    if gray.ndim != 2 or min(gray.shape) < 2:
        return np.zeros((0, 4), dtype=np.float64)
    if scale != 1.0:
        h, w = gray.shape
        new_w, new_h = max(int(round(w * scale)), 1), max(int(round(h * scale)), 1)
        if min(new_w, new_h) < 2:
            return np.zeros((0, 4), dtype=np.float64)
        if scale == 0.5:
            # Gaussian pyramid step: 5-tap binomial filter, then every other pixel, so that pixel
            # u' of the result is centred on pixel 2 u' of the input (the exact map u' = u / 2).
            gray = cv2.pyrDown(gray, dstsize=((w + 1) // 2, (h + 1) // 2))
        else:
            if scale < 1.0:
                # Low-pass before sampling (warpAffine only interpolates): sigma = sqrt((0.5/s)^2 - 0.5^2)
                # input px brings the assumed 0.5 px blur of the input to 0.5 output px, since Gaussian
                # blurs add in quadrature (Lowe, IJCV 2004, sec. 3: an image assumed blurred by 0.5 px).
                sigma = 0.5 * math.sqrt(max(1.0 / scale**2 - 1.0, 0.0))
                gray = cv2.GaussianBlur(gray, (0, 0), sigma)
            # Exact pixel map u' = s u (CONVENTIONS: resizing scales pixel coordinates), as images.resize does.
            M = np.array([[scale, 0.0, 0.0], [0.0, scale, 0.0]])
            gray = cv2.warpAffine(gray, M, (new_w, new_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if min(gray.shape) < MIN_DETECT_SIDE_PX:
        # FLD asserts on an image under 6 px a side (--downscale 0.01; a 16x1000 image at --fast's 0.5 and 0.3)
        return np.zeros((0, 4), dtype=np.float64)
    if bands > 1 and gray.shape[0] >= bands * MIN_BAND_ROWS:
        segs = _detect_in_bands(gray, method, scale, bands)
    else:
        segs = _detect_raw(gray, method, scale)
    if scale != 1.0:
        segs = segs / scale
    return segs


def _detect_raw(img: np.ndarray, method: str, scale: float) -> np.ndarray:
    """Segments of one image in its own pixels, by this thread's detector."""
    raw = _detector(method, scale).detect(img)
    if method == "lsd":
        raw = raw[0]
    return normalize_segments(raw)


# Horizontal bands (``detect_segments(bands=...)``): each band is detected with this many rows of the
# neighbouring bands as context (px of the detection image), so that the detector near a seam sees what it
# sees in the whole image, and a segment that crosses the seam is long enough in each band to be fitted
# well; its segments are then clipped at its seams. With 8 rows and a join test on the pieces' own
# directions, 143 of the 177 seam-crossing LSD segments of the 16 KITTI frames were joined; with 32 rows
# and the test below, all 177 (BENCHMARKS.md).
BAND_CONTEXT_PX = 32
MIN_BAND_ROWS = 32
# Two pieces clipped at the same seam are one segment when both their points on the seam lie within
# this distance of the segment they would make together (px of the detection image).
MERGE_OFFSET_PX = 1.5

_pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (process id, threads, pool)
_pool_lock = threading.Lock()


def _band_pool(workers: int) -> ThreadPoolExecutor:
    """A pool of at least ``workers`` threads for this process (a forked child makes its own)."""
    global _pool
    with _pool_lock:
        if _pool is None or _pool[0] != os.getpid() or _pool[1] < workers:
            if _pool is not None and _pool[0] == os.getpid():
                _pool[2].shutdown(wait=False)  # its threads end once their work is done
            pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="geomono-bands")
            _pool = (os.getpid(), workers, pool)
        return _pool[2]


def clip_to_rows(segments: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The parts of segments between rows ``lo`` and ``hi`` (``lo <= v <= hi``).

    Parameters
    ----------
    segments : (N, 4) float64 ``(u0, v0, u1, v1)`` px.
    lo, hi : float rows, px (may be ``-inf`` / ``inf``).

    Returns
    -------
    segments : (M, 4) float64, each oriented downwards (``v0 <= v1``); segments outside are dropped, and
        so are horizontal ones on row ``hi`` (they belong to the band below).
    cut : (M, 2) bool, whether the upper end was cut at ``lo`` and the lower end at ``hi``.
    """
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    down = s[:, 1] <= s[:, 3]
    s = np.where(down[:, None], s, s[:, [2, 3, 0, 1]])
    dv = s[:, 3] - s[:, 1]
    flat = dv == 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(flat, 0.0, np.clip((lo - s[:, 1]) / dv, 0.0, 1.0))
        t1 = np.where(flat, 1.0, np.clip((hi - s[:, 1]) / dv, 0.0, 1.0))
    keep = np.where(flat, (s[:, 1] >= lo) & (s[:, 1] < hi), t1 > t0)
    s, t0, t1 = s[keep], t0[keep], t1[keep]
    d = s[:, 2:] - s[:, :2]
    out = np.concatenate([s[:, :2] + t0[:, None] * d, s[:, :2] + t1[:, None] * d], axis=1)
    return out, np.stack([t0 > 0.0, t1 < 1.0], axis=1)


def _merge_at_seam(upper: np.ndarray, lower: np.ndarray) -> list[tuple[int, int]]:
    """Pairs ``(i, j)`` of pieces that are one segment: ``upper[i]`` cut at its lower end, ``lower[j]`` at its upper.

    Two pieces are one segment when their two points on the seam, seen from the segment they would make
    together (from the upper piece's far end to the lower piece's), lie within ``MERGE_OFFSET_PX`` of it.
    The test reads the far end points, not the pieces' own directions: a short piece's direction is
    uncertain by degrees, its end points are not. Greedy, the best-fitting pairs first; each piece
    joins at most one other.
    """
    if len(upper) == 0 or len(lower) == 0:
        return []
    far_a, seam_a = upper[:, None, :2], upper[:, None, 2:]  # (A, 1, 2)
    seam_b, far_b = lower[None, :, :2], lower[None, :, 2:]  # (1, B, 2)
    d = far_b - far_a
    length = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)

    def off(p):
        r = p - far_a
        return np.abs(r[..., 0] * d[..., 1] - r[..., 1] * d[..., 0]) / length

    worst = np.maximum(off(seam_a), off(seam_b))
    ok = worst <= MERGE_OFFSET_PX
    pairs, used_a, used_b = [], set(), set()
    for flat in np.argsort(np.where(ok, worst, np.inf), axis=None, kind="stable"):
        i, j = divmod(int(flat), len(lower))
        if not ok[i, j]:
            break
        if i not in used_a and j not in used_b:
            pairs.append((i, j))
            used_a.add(i)
            used_b.add(j)
    return pairs


def _detect_in_bands(img: np.ndarray, method: str, scale: float, bands: int) -> np.ndarray:
    """Segments of ``img`` detected in ``bands`` horizontal bands at once (one thread each).

    Each band's segments are clipped at its seams; the pieces of a segment that crosses a seam are
    joined again (:func:`_merge_at_seam`). The detectors release Python's lock, so two bands take about
    the time of one on two cores.
    """
    h = img.shape[0]
    seams = [round(k * h / bands) for k in range(bands + 1)]
    # LSD resamples its input by 4/5 first: bands that start on a multiple of 5 rows keep its grid.
    align = 5 if method == "lsd" else 1
    crops = [
        (max(seams[k] - BAND_CONTEXT_PX, 0) // align * align, min(seams[k + 1] + BAND_CONTEXT_PX, h))
        for k in range(bands)
    ]
    pool = _band_pool(bands - 1)
    futures = [pool.submit(_detect_raw, img[a:b], method, scale) for a, b in crops[:-1]]
    last = _detect_raw(img[crops[-1][0] : crops[-1][1]], method, scale)
    found = [f.result() for f in futures] + [last]
    pieces, cuts = [], []
    for k, (segs, (a, _)) in enumerate(zip(found, crops)):
        segs = segs + np.array([0.0, a, 0.0, a])
        lo = -np.inf if k == 0 else float(seams[k])
        hi = np.inf if k == bands - 1 else float(seams[k + 1])
        clipped, cut = clip_to_rows(segs, lo, hi)
        pieces.append(clipped)
        cuts.append(cut)
    # Join across each seam, top to bottom: a joined segment keeps the lower piece's lower cut, so a
    # segment that crosses several seams is joined piece by piece.
    done = [pieces[0][~cuts[0][:, 1]]]
    open_segs = pieces[0][cuts[0][:, 1]]
    for k in range(1, bands):
        segs, cut = pieces[k], cuts[k]
        top = np.flatnonzero(cut[:, 0])
        pairs = _merge_at_seam(open_segs, segs[top])
        joined_a = np.array([i for i, _ in pairs], dtype=np.intp)
        joined_b = top[np.array([j for _, j in pairs], dtype=np.intp)]
        merged = np.concatenate([open_segs[joined_a, :2], segs[joined_b, 2:]], axis=1)
        rest_a = np.setdiff1d(np.arange(len(open_segs)), joined_a)
        done.append(open_segs[rest_a])  # cut pieces without a partner stay as they are
        alone = np.setdiff1d(np.arange(len(segs)), joined_b)
        cand = np.concatenate([merged, segs[alone]])
        cand_cut = np.concatenate([cut[joined_b, 1], cut[alone, 1]])
        done.append(cand[~cand_cut])
        open_segs = cand[cand_cut]
    done.append(open_segs)
    out = np.concatenate(done)
    return np.ascontiguousarray(out[segment_lengths(out) > 0.0])


def segment_lengths(segments: np.ndarray) -> np.ndarray:
    """Lengths of ``(N, 4)`` segments, ``(N,)`` float64 px."""
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])


def segment_lines(segments: np.ndarray) -> np.ndarray:
    """Homogeneous lines through the segments' end points, ``(N, 3)`` float64, ``hypot(a, b) = 1``.

    ``l = p0 x p1`` with ``p = [u, v, 1]``; ``l @ [u, v, 1] = 0`` on the line (``CONVENTIONS.md``). A segment of
    zero length has no line: its row is ``[0, 0, 0]``.
    """
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    u0, v0, u1, v1 = s.T
    lines = np.stack([v0 - v1, u1 - u0, u0 * v1 - v0 * u1], axis=1)  # [u0, v0, 1] x [u1, v1, 1]
    norm = np.hypot(lines[:, 0], lines[:, 1])
    norm[norm == 0] = 1.0
    return lines / norm[:, None]


def covered_fraction(a: np.ndarray, b: np.ndarray, tol_px: float = 1.0, max_angle_deg: float = 3.0) -> float:
    """Fraction of the total length of segments ``a`` that lies along segments of ``b``.

    A point of an ``a`` segment (sampled every pixel) is covered when it lies within ``tol_px`` of a
    ``b`` segment (and within its extent, ``tol_px`` beyond its ends) whose direction is within
    ``max_angle_deg`` of its own. For comparing two detections of one image (1.0: nothing of ``a`` is
    missing from ``b``).

    Parameters
    ----------
    a : (N, 4) float64 ``(u0, v0, u1, v1)`` px.
    b : (M, 4) float64 ``(u0, v0, u1, v1)`` px.
    tol_px : distance tolerance, px.
    max_angle_deg : direction tolerance, degrees.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    if len(a) == 0:
        return 1.0
    db = b[:, 2:] - b[:, :2]
    lb = np.maximum(np.hypot(db[:, 0], db[:, 1]), 1e-12)
    ub = db / lb[:, None]
    total = covered = 0.0
    for s in a:
        d = s[2:] - s[:2]
        length = float(np.hypot(d[0], d[1]))
        if length == 0.0:
            continue
        near = np.abs(ub @ (d / length)) >= math.cos(math.radians(max_angle_deg))
        pts = s[:2] + np.linspace(0.0, 1.0, max(int(length), 2))[:, None] * d
        rel = pts[:, None, :] - b[None, near, :2]
        along = rel[..., 0] * ub[None, near, 0] + rel[..., 1] * ub[None, near, 1]
        perp = np.abs(rel[..., 0] * ub[None, near, 1] - rel[..., 1] * ub[None, near, 0])
        hit = ((perp <= tol_px) & (along >= -tol_px) & (along <= lb[None, near] + tol_px)).any(axis=1)
        total += length
        covered += length * float(hit.mean())
    return covered / total if total > 0 else 1.0


def _checked_segments(gray: np.ndarray, segments, who: str) -> np.ndarray:
    """``segments`` as (N, 4) float64 after checking them and ``gray``: ValueError naming ``who`` otherwise.

    (A BGR frame for ``gray`` or a NaN segment failed deep inside: an IndexError at -9223372036854775808, a
    broadcast error, "negative dimensions are not allowed".)
    """
    if np.ndim(gray) != 2:
        raise ValueError(
            f"{who}: gray must be an (H, W) grey image, got shape {np.shape(gray)} (geomono.segments.gray8)"
        )
    s = np.asarray(segments, dtype=np.float64)
    if s.size and (s.ndim not in (1, 2) or s.shape[-1] != 4 or (s.ndim == 1 and s.size != 4)):
        raise ValueError(f"{who}: segments must be (N, 4), got shape {s.shape}")
    s = s.reshape(-1, 4)
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{who}: segments with NaN or infinite end points (normalize_segments drops them)")
    return s


def fill_side_mask(gray: np.ndarray, segments: np.ndarray, offset_px: float = 2.5, samples: int = 5) -> np.ndarray:
    """Segments that border a region of exact zeros, such as the fill of a warped (rectified) image.

    A warp with a constant border leaves straight edges between the image and its black fill;
    they are artefacts of the warp, not of the scene. A segment is flagged when every one of
    ``samples`` points, ``offset_px`` to one side of it, reads exactly 0.

    Parameters
    ----------
    gray : (H, W) uint8 image the segments were found in (full resolution).
    segments : (N, 4) float64 px.

    Returns
    -------
    (N,) bool, True for a segment along a zero-filled region.
    """
    s = _checked_segments(gray, segments, "fill_side_mask")
    if len(s) == 0 or cv2.countNonZero(gray) == gray.size:  # nothing borders a zero where there is none
        return np.zeros(len(s), dtype=bool)
    h, w = gray.shape[:2]
    t = np.linspace(0.1, 0.9, samples)
    pu = s[:, None, 0] + t * (s[:, None, 2] - s[:, None, 0])  # (N, S)
    pv = s[:, None, 1] + t * (s[:, None, 3] - s[:, None, 1])
    length = np.maximum(segment_lengths(s), 1e-9)
    du = (offset_px * (-(s[:, 3] - s[:, 1]) / length))[:, None]  # offset_px along the unit normal
    dv = (offset_px * ((s[:, 2] - s[:, 0]) / length))[:, None]
    # Both sides at once: (2, N, S) points.
    u = np.clip(np.round(np.stack([pu + du, pu - du])), 0, w - 1).astype(np.intp)
    v = np.clip(np.round(np.stack([pv + dv, pv - dv])), 0, h - 1).astype(np.intp)
    return np.all(gray[v, u] == 0, axis=2).any(axis=0)


def log10_tail_bound(k: np.ndarray, n: np.ndarray, p: float) -> np.ndarray:
    """Upper bound on ``log10 P[X >= k]``, ``X ~ Binomial(n, p)``: ``-n KL(k/n || p) / ln 10`` if ``k > n p``, else 0.

    The Chernoff-Hoeffding bound (Hoeffding, JASA 1963), the large-deviation estimate that a-contrario
    detection uses for meaningful alignments (Desolneux, Moisan & Morel, *From Gestalt Theory to Image
    Analysis*, 2008, ch. 3): an upper bound, so a number of false alarms computed with it is never too small.
    """
    k = np.asarray(k, dtype=np.float64)
    n = np.maximum(np.asarray(n, dtype=np.float64), 1.0)
    r = np.clip(k / n, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        kl = np.where(r > 0, r * np.log(r / p), 0.0) + np.where(r < 1, (1 - r) * np.log((1 - r) / (1 - p)), 0.0)
    return np.where(r > p, -n * kl / math.log(10.0), 0.0)


#: LSD's precision: a point is aligned with a segment when its gradient lies within 22.5 degrees of the
#: segment's oriented normal, which a gradient of random direction does with probability 1/8 (von Gioi et al.,
#: PAMI 2010).
ALIGNMENT_PRECISION = 1.0 / 8.0


def alignment_log10_nfa(aligned: np.ndarray, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """``log10`` of the number of false alarms of segments with ``aligned`` of ``points`` aligned points.

    Desolneux, Moisan & Morel (IJCV 2000), as LSD validates its segments (von Gioi et al., PAMI 2010): in an
    image without structure a point's gradient is aligned with probability 1/8, so ``k`` of ``n`` happen by
    chance with probability at most ``10 ** log10_tail_bound(k, n, 1/8)``, and ``NFA = (W H)^(5/2)`` (LSD's
    number of tests, every segment of a ``W x H`` image) times that. ``NFA < 1``: a meaningful segment, a
    straight edge rather than a chance alignment.
    """
    return 2.5 * math.log10(float(width) * float(height)) + log10_tail_bound(aligned, points, ALIGNMENT_PRECISION)


def _float_image(img: np.ndarray) -> np.ndarray:
    """``img`` as float32, in a buffer that this thread reuses for images of the same shape.

    A fresh 2-4 MB array per frame costs a page fault per 4 KiB page when it is first written (glibc
    returns large blocks to the system when they are freed): about 450 faults, up to 1 ms a KITTI frame
    on the 2-core VM. Valid until this thread's next call with an image of the same shape.
    """
    buf = getattr(_per_thread, "float_image", None)
    if buf is None or buf.shape != img.shape:
        buf = np.empty(img.shape, dtype=np.float32)
        _per_thread.float_image = buf
    np.copyto(buf, img, casting="unsafe")
    return buf


# cv2.remap's maps and output must have fewer than SHRT_MAX columns: profiles are read in blocks this wide (and
# a source image this large a side is read otherwise).
_REMAP_COLS = 32000


def _read_profiles(img: np.ndarray, map_u: np.ndarray, map_v: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at ``(map_u, map_v)``, ``(P, M)`` float32 maps, edge pixels replicated.

    cv2.remap also refuses a source image with a side of SHRT_MAX px or more: such an image (from 32000 px a side,
    the blocks' width) is sampled by scipy (the same bilinear weights, without remap's 1/32-px quantisation of
    the positions).
    """
    if max(img.shape[:2]) >= _REMAP_COLS:
        from scipy.ndimage import map_coordinates

        return map_coordinates(img, [map_v, map_u], output=np.float32, order=1, mode="nearest")
    if map_u.shape[1] <= _REMAP_COLS:
        return cv2.remap(img, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.concatenate(
        [
            cv2.remap(
                img,
                map_u[:, i : i + _REMAP_COLS],
                map_v[:, i : i + _REMAP_COLS],
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            for i in range(0, map_u.shape[1], _REMAP_COLS)
        ],
        axis=1,
    )


def _first_max_row(g: np.ndarray) -> np.ndarray:
    """``np.argmax(g, axis=0)`` for a short, wide ``(P, M)`` array: the row of each column's first maximum.

    Counts, row by row, the columns whose maximum has not yet been seen: a few passes over contiguous rows,
    where ``np.argmax`` along the short axis (even on ``g == g.max(axis=0)``) is 3-4 times slower.
    """
    at_max = g == g.max(axis=0)
    before = ~at_max[0]
    k = before.astype(np.intp)
    for row in at_max[1:-1]:
        before &= ~row
        k += before
    return k


def refine_segments(
    gray: np.ndarray,
    segments: np.ndarray,
    half_width_px: int = 3,
    step_px: float = 1.0,
    min_samples: int = 8,
    max_samples: int = 256,
    iterations: int = 2,
    min_gradient: float = 4.0,
    max_shift_px: float = 3.0,
    peak: str = "gauss",
    nfa: bool = False,
) -> tuple[np.ndarray, ...]:
    """Re-fit each segment's line to the image edge at full resolution (sub-pixel).

    At points every ``step_px`` along the segment's inner 90 %, the grey level is read (bilinear) on a
    profile across it, ``-half_width_px .. +half_width_px`` px along its normal; the derivative along
    the profile peaks at the edge, located to sub-pixel by a parabola through the peak and its two
    neighbours (through their logarithms with ``peak="gauss"``: exact for a Gaussian-blurred step; the
    Gaussian approximation of Naidu & Fisher, BMVC 1991).
    A line ``b = alpha + beta a`` (``a`` along the segment, ``b`` across it, px) is fitted to these
    edge points by least squares weighted by the peak's derivative (to first order in the small
    correction angle, the total least squares line); points more than 1 px off are dropped and it is
    fitted again. The next iteration reads profiles around the new line, half as wide. The end points
    keep their positions along the segment and move onto the fitted line.
    This gives back, at full resolution, the precision a detection on a downscaled image lost.

    Parameters
    ----------
    gray : (H, W) uint8 or float32 image at full resolution (the segments' pixels).
    segments : (N, 4) float64, ``(u0, v0, u1, v1)`` px.
    half_width_px : int
        Half length of the first iteration's profiles, px.
    step_px : float
        Spacing of the profiles along a segment, px (at least ``min_samples``, at most
        ``max_samples`` per segment).
    iterations : int
        Re-fits (each around the previous line).
    min_gradient : float
        A profile whose peak derivative is below this (grey levels per px) gives no edge point.
    max_shift_px : float
        A re-fit that moves an end point further than this from the input segment is discarded.
    peak : {"gauss", "parabola"}
        Sub-pixel peak interpolation.
    nfa : bool
        Also return each segment's a-contrario test as an alignment (:func:`alignment_log10_nfa`), from the
        last iteration's profiles: between consecutive samples, the derivative across the segment (at its
        line, polarity applied) against the one along it; a pair is aligned when the gradient lies within
        22.5 degrees of the oriented normal. About 0.1 ms a KITTI frame.

    Returns
    -------
    segments : (N, 4) float64 refined segments (unchanged where refinement failed).
    refined : (N,) bool, True where the segment was re-fitted.
    log10_nfa : (N,) float64, only with ``nfa``; below 0 for a meaningful segment.
    """
    s0 = _checked_segments(gray, segments, "refine_segments")
    n_seg = len(s0)
    refined = np.zeros(n_seg, dtype=bool)
    if n_seg == 0:
        return (s0.copy(), refined, np.zeros(0)) if nfa else (s0.copy(), refined)
    if peak not in ("gauss", "parabola"):
        raise ValueError(f"refine_segments: peak must be 'gauss' or 'parabola', got {peak!r}")
    img = np.asarray(gray)
    if img.dtype != np.float32:
        img = _float_image(img)
    # Flat sample layout: the n_per[i] samples of segment i are contiguous, at fractions t of its length.
    length0 = np.hypot(s0[:, 2] - s0[:, 0], s0[:, 3] - s0[:, 1])
    n_per = np.clip(np.ceil(0.9 * length0 / step_px), min_samples, max_samples).astype(np.intp)
    first = np.cumsum(n_per) - n_per
    rows = np.arange(int(n_per.sum()))
    t = 0.05 + 0.9 * (rows - np.repeat(first, n_per) + 0.5) / np.repeat(n_per, n_per) - 0.5  # in [-0.45, 0.45]
    s = s0.copy()
    log10_nfa = None
    last = max(iterations, 1) - 1
    for it in range(last + 1):
        R = max(int(round(half_width_px / (2**it))), 1)
        mid = 0.5 * (s[:, :2] + s[:, 2:])
        d = s[:, 2:] - s[:, :2]
        length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        tu = d / length[:, None]  # unit direction (N, 2)
        nu = np.stack([-tu[:, 1], tu[:, 0]], axis=1)  # unit normal
        # Per-sample copies of per-segment values: np.repeat over the contiguous runs is several times
        # faster than indexing with each sample's segment (ten times for the (2, N) normals).
        a = t * np.repeat(length, n_per)  # (M,) px along the segment from its midpoint
        mid_s, tu_s = np.repeat(mid, n_per, axis=0), np.repeat(tu, n_per, axis=0)
        pu = (mid_s[:, 0] + a * tu_s[:, 0]).astype(np.float32)
        pv = (mid_s[:, 1] + a * tu_s[:, 1]).astype(np.float32)
        # Profile read at half-integer offsets; their differences are the derivative at integer offsets.
        # Layout (offset, sample): remap reads wide rows much faster than (M, 8) narrow ones.
        offs = np.arange(-R - 0.5, R + 1.0, 1.0, dtype=np.float32)[:, None]  # (2R + 2, 1)
        nus = np.repeat(nu.T.astype(np.float32), n_per, axis=1)  # (2, M)
        prof = _read_profiles(img, pu + offs * nus[:1], pv + offs * nus[1:])
        g = prof[1:] - prof[:-1]  # (2R + 1, M) float32
        # The segment's polarity: the sign of its summed derivative (dark-to-bright or the reverse).
        pol = np.where(np.add.reduceat(g.sum(axis=0), first) < 0, -1.0, 1.0).astype(np.float32)
        g *= np.repeat(pol, n_per)
        if nfa and it == last:
            log10_nfa = _profile_alignment_nfa(prof, g, R, length, n_per, first, img.shape)
        k = np.clip(_first_max_row(g), 1, 2 * R - 1)  # interior peak for the parabola
        at = k * g.shape[1] + rows  # flat indices of the peaks in the (2R + 1, M) array
        flat = g.ravel()
        gk, gm, gp = flat[at], flat[at - g.shape[1]], flat[at + g.shape[1]]
        ok = (gk >= min_gradient) & (gk >= gm) & (gk >= gp)
        w = np.where(ok, gk, 0.0).astype(np.float64)
        if peak == "gauss":
            # Parabola through the logarithms: exact for a Gaussian-blurred step, whose derivative
            # is a Gaussian (a parabola through the raw values is biased by up to ~0.1 px); the
            # Gaussian approximation of Naidu & Fisher, BMVC 1991.
            gk, gm, gp = (np.log(np.maximum(x, 1e-3)) for x in (gk, gm, gp))
        curv = gm - 2.0 * gk + gp
        ok &= curv < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.where(ok, 0.5 * (gm - gp) / np.where(ok, curv, -1.0), 0.0)
        b = (k - R) + np.clip(delta, -0.5, 0.5)  # (M,) px along the normal: the edge points (a, b)
        w[~ok] = 0.0
        # Weighted least squares line b = alpha + beta a in the segment's own frame (the correction
        # is a small angle, so this is the total least squares fit to first order); then again
        # without the points more than 1 px off.
        for _ in range(2):
            wa = w * a
            # One reduceat per sum: much faster than one over a stacked (M, 5) array, and the same sums.
            sw, sa, sb, saa, sab = (np.add.reduceat(x, first) for x in (w, wa, w * b, wa * a, wa * b))
            det = sw * saa - sa * sa
            good = (sw > 0) & (det > 1e-9 * np.maximum(sw * saa, 1e-30))
            det = np.where(good, det, 1.0)
            beta = np.where(good, (sw * sab - sa * sb) / det, 0.0)
            alpha = np.where(good, (sb - beta * sa) / np.where(sw > 0, sw, 1.0), 0.0)
            w = np.where(np.abs(b - np.repeat(alpha, n_per) - np.repeat(beta, n_per) * a) <= 1.0, w, 0.0)
        n_pts = np.add.reduceat((w > 0).astype(np.intp), first)
        good &= n_pts >= np.maximum(4, n_per // 4)
        # New end points: the old ones' positions along the segment, moved onto the fitted line.
        new = np.empty_like(s)
        for col, half in ((0, -0.5), (2, 0.5)):
            ae = half * length
            be = alpha + beta * ae
            new[:, col] = mid[:, 0] + ae * tu[:, 0] + be * nu[:, 0]
            new[:, col + 1] = mid[:, 1] + ae * tu[:, 1] + be * nu[:, 1]
        shift = np.maximum(
            np.hypot(new[:, 0] - s0[:, 0], new[:, 1] - s0[:, 1]), np.hypot(new[:, 2] - s0[:, 2], new[:, 3] - s0[:, 3])
        )
        good &= shift <= max_shift_px
        s[good] = new[good]
        refined |= good
    return (s, refined, log10_nfa) if nfa else (s, refined)


def _profile_alignment_nfa(
    prof: np.ndarray, g: np.ndarray, R: int, length: np.ndarray, n_per: np.ndarray, first: np.ndarray, shape
) -> np.ndarray:
    """:func:`alignment_log10_nfa` of each segment from :func:`refine_segments`' profiles, ``(N,)``.

    ``prof`` ``(2R + 2, M)`` are the grey levels at offsets ``-R - 0.5 .. R + 0.5`` px across the segments and
    ``g`` ``(2R + 1, M)`` their differences, polarity applied, so ``g[R]`` is the derivative across the line.
    Along it, the mean of the two middle rows changes between consecutive samples of a segment, which lie
    ``0.9 L / n`` px apart; the derivative across is taken at the same midpoint.
    """
    spacing = np.repeat(0.9 * length / n_per, n_per)[:-1]
    middle = prof[R] + prof[R + 1]  # twice the grey level on the line
    along = 0.5 * (middle[1:] - middle[:-1]) / spacing  # (M - 1,) derivative along, between samples i, i + 1
    across = 0.5 * (g[R, 1:] + g[R, :-1])
    aligned = np.zeros(len(middle), dtype=bool)
    aligned[:-1] = (across > 0) & (np.abs(along) <= math.tan(math.pi / 8) * across)
    aligned[(first + n_per - 1)[:-1]] = False  # no pair across two segments
    k = np.add.reduceat(aligned.astype(np.intp), first)
    return alignment_log10_nfa(k, n_per - 1, shape[1], shape[0])
