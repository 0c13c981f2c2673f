"""Line segments from an image: OpenCV's LSD or FastLineDetector behind one function.

This is the one place where OpenCV's output shapes are normalised: OpenCV 5 returns ``(N, 4)`` and
an empty ``(0, 4)``, OpenCV 4 returned ``(N, 1, 4)`` and ``None``. Every caller gets
``(N, 4) float64`` segments ``(u0, v0, u1, v1)`` in pixels of the *input* image (``CONVENTIONS.md``:
the centre of the top-left pixel is ``(0, 0)``), whatever downscaling was used to find them.
"""

from __future__ import annotations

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
            det = cv2.ximgproc.createFastLineDetector(10, 1.414, 50, 50, 3, True)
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
        # Exact pixel map u' = s u (CONVENTIONS: resizing scales pixel coordinates), as images.resize does.
        M = np.array([[scale, 0.0, 0.0], [0.0, scale, 0.0]])
        interp = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
        gray = cv2.warpAffine(gray, M, (new_w, new_h), flags=interp, borderMode=cv2.BORDER_REPLICATE)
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
