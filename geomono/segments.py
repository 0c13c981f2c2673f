"""Line segments from an image: OpenCV's LSD or FastLineDetector behind one function.

This is the one place where OpenCV's output shapes are normalised: OpenCV 5 returns ``(N, 4)`` and
an empty ``(0, 4)``, OpenCV 4 returned ``(N, 1, 4)`` and ``None``. Every caller gets
``(N, 4) float64`` segments ``(u0, v0, u1, v1)`` in pixels of the *input* image (``CONVENTIONS.md``:
the centre of the top-left pixel is ``(0, 0)``), whatever downscaling was used to find them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

METHODS = ("lsd", "fld")

_detectors: dict[str, object] = {}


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


def _detector(method: str):
    det = _detectors.get(method)
    if det is None:
        if method == "lsd":
            det = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
        elif method == "fld":
            # Keep short segments too; the caller filters by length in full-image pixels.
            det = cv2.ximgproc.createFastLineDetector(10, 1.414, 50, 50, 3, False)
        else:
            raise ValueError(f"segments: unknown method {method!r}, expected one of {METHODS}")
        _detectors[method] = det
    return det


def gray8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from a grey, BGR or BGRA image of any depth."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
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
    f = np.nan_to_num(img.astype(np.float32))
    if f.size and f.max() <= 1.0:
        f = f * 255.0
    return np.clip(f, 0, 255).astype(np.uint8)


def detect_segments(gray_or_bgr: np.ndarray, method: str = "lsd", scale: float = 1.0) -> np.ndarray:
    """Detect line segments.

    Parameters
    ----------
    gray_or_bgr : (H, W) or (H, W, 3|4) array
        Grey or BGR(A) image; non-8-bit images are converted.
    method : {"lsd", "fld"}
        OpenCV's LineSegmentDetector (von Gioi et al., PAMI 2010) or ximgproc's FastLineDetector
        (Lee et al., ICRA 2014).
    scale : float
        Detect on the image resized by ``scale`` (``0 < scale <= 1`` for speed), then map the
        segments back with ``u = u' / scale``.

    Returns
    -------
    (N, 4) float64
        Segments ``(u0, v0, u1, v1)`` in pixels of the input image.
    """
    if method not in METHODS:
        raise ValueError(f"segments: unknown method {method!r}, expected one of {METHODS}")
    if not (np.isfinite(scale) and 0.0 < scale <= 4.0):
        raise ValueError(f"segments: scale must be in (0, 4], got {scale}")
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
                # Low-pass before sampling (warpAffine only interpolates): sigma ~ 0.5 / scale output px.
                sigma = 0.5 * math.sqrt(max(1.0 / scale**2 - 1.0, 0.0))
                gray = cv2.GaussianBlur(gray, (0, 0), sigma)
            # Exact pixel map u' = s u (CONVENTIONS: resizing scales pixel coordinates), as images.resize does.
            M = np.array([[scale, 0.0, 0.0], [0.0, scale, 0.0]])
            gray = cv2.warpAffine(gray, M, (new_w, new_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    det = _detector(method)
    raw = det.detect(gray)
    if method == "lsd":
        raw = raw[0]
    segs = normalize_segments(raw)
    if scale != 1.0:
        segs = segs / scale
    return segs


def segment_lengths(segments: np.ndarray) -> np.ndarray:
    """Lengths of ``(N, 4)`` segments, ``(N,)`` float64 px."""
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    return np.hypot(s[:, 2] - s[:, 0], s[:, 3] - s[:, 1])


def segment_lines(segments: np.ndarray) -> np.ndarray:
    """Homogeneous lines through the segments' end points, ``(N, 3)`` float64, ``hypot(a, b) = 1``.

    ``l = p0 x p1`` with ``p = [u, v, 1]``; ``l @ [u, v, 1] = 0`` on the line (``CONVENTIONS.md``).
    """
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    ones = np.ones(len(s))
    p0 = np.stack([s[:, 0], s[:, 1], ones], axis=1)
    p1 = np.stack([s[:, 2], s[:, 3], ones], axis=1)
    lines = np.cross(p0, p1)
    norm = np.hypot(lines[:, 0], lines[:, 1])
    norm[norm == 0] = 1.0
    return lines / norm[:, None]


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
    s = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    if len(s) == 0:
        return np.zeros(0, dtype=bool)
    h, w = gray.shape[:2]
    t = np.linspace(0.1, 0.9, samples)
    pu = s[:, None, 0] + t * (s[:, None, 2] - s[:, None, 0])  # (N, S)
    pv = s[:, None, 1] + t * (s[:, None, 3] - s[:, None, 1])
    length = np.maximum(segment_lengths(s), 1e-9)
    nu = -(s[:, 3] - s[:, 1]) / length  # unit normal
    nv = (s[:, 2] - s[:, 0]) / length
    flagged = np.zeros(len(s), dtype=bool)
    for sign in (1.0, -1.0):
        u = np.clip(np.round(pu + sign * offset_px * nu[:, None]), 0, w - 1).astype(np.intp)
        v = np.clip(np.round(pv + sign * offset_px * nv[:, None]), 0, h - 1).astype(np.intp)
        flagged |= np.all(gray[v, u] == 0, axis=1)
    return flagged


def refine_segments(
    gray: np.ndarray,
    segments: np.ndarray,
    half_width_px: int = 3,
    samples: int = 32,
    iterations: int = 2,
    min_gradient: float = 4.0,
    max_shift_px: float = 3.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-fit each segment's line to the image edge at full resolution (sub-pixel).

    For ``samples`` points along the segment, the grey level is read (bilinear) on a profile across
    it, ``-half_width_px .. +half_width_px`` px along its normal; the directional derivative along the
    profile peaks at the edge, located to sub-pixel by a parabola through the peak and its two
    neighbours. A line is fitted to these edge points by total least squares weighted by the peak's
    gradient, points more than 1 px off are dropped, and it is fitted again; the next iteration reads
    profiles around the new line (half the width). The segment's end points are projected onto the
    fitted line. This recovers, at full resolution, what a detector run on a downscaled image lost.

    Parameters
    ----------
    gray : (H, W) uint8 or float32 image at full resolution (the segments' pixels).
    segments : (N, 4) float64, ``(u0, v0, u1, v1)`` px.
    half_width_px : int
        Half length of the first iteration's profiles, px.
    samples : int
        Profiles per segment (evenly spread over its inner 90 %).
    iterations : int
        Re-fits (each around the previous line).
    min_gradient : float
        A profile whose peak derivative is below this (grey levels per px) gives no edge point.
    max_shift_px : float
        A re-fit that moves an end point further than this from the input segment is discarded.

    Returns
    -------
    segments : (N, 4) float64 refined segments (unchanged where refinement failed).
    refined : (N,) bool, True where the segment was re-fitted.
    """
    s0 = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    n_seg = len(s0)
    refined = np.zeros(n_seg, dtype=bool)
    if n_seg == 0:
        return s0.copy(), refined
    img = np.asarray(gray)
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    s = s0.copy()
    t = np.linspace(0.05, 0.95, samples)
    for it in range(max(iterations, 1)):
        R = max(int(round(half_width_px / (2**it))), 1)
        d = s[:, 2:] - s[:, :2]
        length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        tu = d / length[:, None]  # unit direction (N, 2)
        nu = np.stack([-tu[:, 1], tu[:, 0]], axis=1)  # unit normal
        # Profile read at half-integer offsets; their differences are the derivative at integer offsets.
        offs = np.arange(-R - 0.5, R + 1.0, 1.0)  # (2R + 2,)
        pu = s[:, None, 0] + t[None, :] * d[:, None, 0]  # (N, S)
        pv = s[:, None, 1] + t[None, :] * d[:, None, 1]
        mx = (pu[:, :, None] + offs * nu[:, None, None, 0]).astype(np.float32).reshape(-1, len(offs))
        my = (pv[:, :, None] + offs * nu[:, None, None, 1]).astype(np.float32).reshape(-1, len(offs))
        prof = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        g = np.diff(prof.reshape(n_seg, samples, -1).astype(np.float64), axis=2)  # (N, S, 2R + 1)
        # The segment's polarity: the sign of its mean derivative across (dark-to-bright or the reverse).
        pol = np.sign(g.sum(axis=(1, 2)))
        pol[pol == 0] = 1.0
        g = np.maximum(g * pol[:, None, None], 0.0)
        k = np.clip(np.argmax(g, axis=2), 1, 2 * R - 1)  # interior peak for the parabola
        gk = np.take_along_axis(g, k[..., None], axis=2)[..., 0]
        gm = np.take_along_axis(g, (k - 1)[..., None], axis=2)[..., 0]
        gp = np.take_along_axis(g, (k + 1)[..., None], axis=2)[..., 0]
        curv = gm - 2.0 * gk + gp
        ok = (gk >= min_gradient) & (gk >= gm) & (gk >= gp) & (curv < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.where(ok, 0.5 * (gm - gp) / np.where(curv < 0, curv, -1.0), 0.0)
        delta = np.clip(delta, -0.5, 0.5)
        off = (k - R) + delta  # (N, S) px along the normal
        eu = pu + off * nu[:, None, 0]
        ev = pv + off * nu[:, None, 1]
        w = np.where(ok, gk, 0.0)
        for _ in range(2):  # weighted TLS fit, then again without the points > 1 px off
            sw = w.sum(axis=1)
            good = sw > 0
            swn = np.where(good, sw, 1.0)
            cu = (w * eu).sum(axis=1) / swn
            cv_ = (w * ev).sum(axis=1) / swn
            du, dv = eu - cu[:, None], ev - cv_[:, None]
            suu = (w * du * du).sum(axis=1)
            svv = (w * dv * dv).sum(axis=1)
            suv = (w * du * dv).sum(axis=1)
            ang = 0.5 * np.arctan2(2.0 * suv, suu - svv)
            lu, lv = np.cos(ang), np.sin(ang)
            resid = np.abs(-lv[:, None] * du + lu[:, None] * dv)
            w = np.where(resid <= 1.0, w, 0.0)
        n_pts = (w > 0).sum(axis=1)
        good = n_pts >= max(4, samples // 4)
        # Project the end points onto the fitted line (direction (lu, lv) through (cu, cv_)).
        new = s.copy()
        for a in (0, 2):
            pu0, pv0 = s[:, a] - cu, s[:, a + 1] - cv_
            proj = pu0 * lu + pv0 * lv
            new[:, a] = cu + proj * lu
            new[:, a + 1] = cv_ + proj * lv
        shift = np.maximum(
            np.hypot(new[:, 0] - s0[:, 0], new[:, 1] - s0[:, 1]), np.hypot(new[:, 2] - s0[:, 2], new[:, 3] - s0[:, 3])
        )
        good &= shift <= max_shift_px
        s[good] = new[good]
        refined |= good
    return s, refined
