"""Reading images into one form, 8-bit 3-channel BGR, whatever the file holds (or as stored), and writing PNGs whole.

Grey, 16-bit and 4-channel files are converted by :func:`read_image` (:func:`read_image_stored` keeps the stored
depth and grey); a missing or undecodable file raises :class:`~geomono.errors.ImageReadError` naming it.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from geomono.camera import Intrinsics
from geomono.errors import ImageReadError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


def to_bgr8(image: np.ndarray) -> np.ndarray:
    """Convert an (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) array of any integer or float depth to uint8 BGR.

    16-bit images are scaled by 1/257; float images are taken as 0..1 when their maximum is <= 1. A float image's
    NaN pixels (no data) read as black, but those in small patches (:data:`NAN_FILL_MAX_AREA_PX` or fewer pixels
    together) are filled from their surroundings (OpenCV's inpainting, Telea 2004): read as black, 1 % of the
    pixels of a KITTI frame scattered as NaN made edges of their own and moved its roll by up to 20 degrees, valid.
    (Inpainted, a large area streaks, and its streaks read as segments: a NaN border is black, as a warp's is.)
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    nan = _nan_pixels(img)
    if nan is not None:
        bgr = to_bgr8(np.where(nan if img.ndim == 2 else nan[:, :, None], 0.0, img[..., :3] if img.ndim == 3 else img))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(nan.astype(np.uint8), connectivity=8)
        small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= NAN_FILL_MAX_AREA_PX) + 1
        if small.size:
            holes = np.isin(labels, small).astype(np.uint8)
            bgr = cv2.inpaint(bgr, holes, NAN_FILL_RADIUS_PX, cv2.INPAINT_TELEA)
        return bgr
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img.astype(np.float32) / 257.0).round()
        elif np.issubdtype(img.dtype, np.floating):
            img = float_to_255(img)
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img
    raise ImageReadError(f"unsupported image shape {img.shape}")


#: The neighbourhood :func:`to_bgr8` fills a NaN pixel from, px; and the largest patch of them it fills, px.
NAN_FILL_RADIUS_PX = 3
NAN_FILL_MAX_AREA_PX = 64


def _nan_pixels(img: np.ndarray) -> np.ndarray | None:
    """(H, W) bool of a float (H, W) or (H, W, 3|4) image's pixels with a NaN colour; None where there are none."""
    if not np.issubdtype(img.dtype, np.floating) or img.ndim not in (2, 3) or not np.isnan(img).any():
        return None
    nan = np.isnan(img) if img.ndim == 2 else np.isnan(img[..., :3]).any(axis=2)
    return nan if nan.any() else None  # (a NaN of the alpha alone: dropped with the alpha)


def float_to_255(image: np.ndarray) -> np.ndarray:
    """A float image on the 0..255 scale, float32: taken as 0..1 when its largest finite value is at most 1.

    NaN reads as 0, -inf as 0 and +inf as the largest finite value: a non-finite pixel does not decide the
    range (one +inf pixel read a 0..1 image as 0..255, all black).
    """
    f = np.asarray(image, dtype=np.float32)
    finite = np.isfinite(f)
    top = float(f[finite].max()) if finite.any() else 0.0
    if not finite.all():
        f = np.nan_to_num(f, nan=0.0, posinf=top, neginf=0.0)
    return f * 255.0 if top <= 1.0 else f


def png_params(compression: int) -> list[int]:
    """``cv2.imencode`` parameters for a lossless PNG at zlib ``compression``, with every row filtered by "up".

    libpng's default tries each filter on each row; the one "up" filter writes a 1242x375 synthetic frame in
    about 0.6 of the time, 1 % larger at level 1 and 6 % at level 3, real KITTI frames up to about 8 % larger
    (BENCHMARKS.md, "`geomono synth`").
    OpenCV builds without ``IMWRITE_PNG_FILTER`` get the default filters.
    """
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    return params


def write_png(path: str | Path, image: np.ndarray, compression: int | None = None) -> None:
    """Write ``image`` as a PNG, whole or not at all (:func:`geomono.errors.write_file_atomic`).

    ``compression``: :func:`png_params` at that zlib level (the frames of ``synth`` and ``perturb``), or None for
    OpenCV's default parameters (its own filter choice per row, smaller for pictures of real scenes).
    ``cv2.imwrite`` writes in place: a kill or a full disk left a cut PNG at the final name (and libpng only said
    "Write Error"). Raises :class:`~geomono.errors.ImageReadError` naming ``path`` if it cannot be encoded.
    """
    from geomono.errors import write_file_atomic

    params = [] if compression is None else png_params(compression)
    ok, png = cv2.imencode(".png", image, params)
    if not ok:
        raise ImageReadError(f"{path}: cannot encode the image as PNG")
    write_file_atomic(path, png.tobytes())


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 BGR."""
    path = Path(path)
    img = read_image_stored(path)
    try:
        return to_bgr8(img)
    except ImageReadError as exc:
        raise ImageReadError(f"{path}: {exc}") from None


def read_image_stored(path: str | Path) -> np.ndarray:
    """Read an image file in the depth it stores, grey or colour as stored: (H, W) or (H, W, 3) BGR, any dtype.

    Turned as the file's EXIF orientation says and without alpha, like :func:`read_image`; a grey PNG with alpha
    comes back grey (OpenCV decodes it as colour).
    """
    path = Path(path)
    if not path.is_file():
        if path.is_symlink() and not path.exists():
            raise ImageReadError(f"{path}: image not found (a broken link to {os.readlink(path)})")
        raise ImageReadError(f"{path}: image not found")
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:  # e.g. no permission: bad input like an undecodable file (a folder run stopped there)
        raise ImageReadError(f"{path}: cannot read image ({exc.strerror or exc})") from None
    # any depth and colour, as stored, but turned as the file's EXIF orientation says (IMREAD_UNCHANGED ignores
    # it: a phone's JPEG tagged "rotate 90" was read sideways, its attitude confidently wrong); alpha is dropped
    try:
        img = cv2.imdecode(data, cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH) if data.size else None
    except cv2.error as exc:  # over OpenCV's pixel limit (2^30: a 40000x30000 PNG of 1.1 MB) it raises
        raise ImageReadError(f"{path}: cannot decode image ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise ImageReadError(f"{path}: cannot decode image")
    if img.ndim == 3 and (img.shape[2] == 1 or _is_grey_alpha_png(data)):
        return np.ascontiguousarray(img[:, :, 0])  # (grey with alpha: three equal channels)
    return img


#: A PNG file's first 8 bytes; its IHDR chunk follows, the colour type at byte 25 (4: grey with alpha).
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _is_grey_alpha_png(data: np.ndarray) -> bool:
    """Whether the bytes of an image file are a PNG of grey with alpha (PNG spec, IHDR: colour type 4)."""
    return data.size > 25 and data[:8].tobytes() == PNG_SIGNATURE and int(data[25]) == 4


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from an image of any depth and channels (:func:`to_bgr8` first; uint8 grey as it is).

    (It returned a uint16 image as uint16 and raised OpenCV's assertion on float64 and (H, W, 1) images.)
    """
    if image.ndim == 2 and image.dtype == np.uint8:
        return image
    image = to_bgr8(image)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def resize(image: np.ndarray, intr: Intrinsics, sx: float, sy: float | None = None) -> tuple[np.ndarray, Intrinsics]:
    """Resize an image by ``(sx, sy)`` with the pixel map ``u' = sx u`` and return the matching intrinsics.

    Uses :meth:`Intrinsics.scaled`, so the image and its ``K`` stay consistent by construction. The pixels are
    sampled bilinearly, with no low-pass before a reduction: ``cv2.warpAffine`` has no area mode (it used to be
    asked for ``INTER_AREA`` when shrinking and gave the same bytes as bilinear, checked on KITTI and YUD
    images), and the shipped detector was trained on these pixels.
    """
    sy = sx if sy is None else sy
    h, w = image.shape[:2]
    intr = intr.for_image(w, h, "resize")
    new_w, new_h = int(round(w * sx)), int(round(h * sy))
    M = np.array([[sx, 0.0, 0.0], [0.0, sy, 0.0]])
    out = cv2.warpAffine(image, M, (new_w, new_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, intr.scaled(sx, sy).with_size(new_w, new_h)


class Undistortion:
    """Lens undistortion of ``width x height`` px images by a precomputed map; the undistorted image keeps ``K``.

    ``dist``: OpenCV's distortion coefficients (``k1 k2 p1 p2 k3``, the ``D:`` line of ``geomono intrinsics``).
    """

    def __init__(self, K: np.ndarray, dist: np.ndarray, width: int, height: int) -> None:
        if max(width, height) >= 32767:  # OpenCV's remap (SHRT_MAX): a traceback from inside it otherwise
            raise ImageReadError(f"a {width}x{height} px image is too large to undistort (at most 32766 px a side)")
        self.maps = cv2.initUndistortRectifyMap(K, dist, None, K, (width, height), cv2.CV_16SC2)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """The undistorted image (pixels with no source black)."""
        return cv2.remap(image, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    @classmethod
    def cached(cls, K: np.ndarray, dist: np.ndarray, width: int, height: int) -> Undistortion:
        """The same, kept for the last few cameras (by ``K``, ``dist`` and size, not by file).

        Frames that each carry their own calib file with one lens built a map a frame (about 5 ms at 1280x720).
        """
        key = (
            width,
            height,
            *np.asarray(K, np.float64).ravel().tolist(),
            *np.asarray(dist, np.float64).ravel().tolist(),
        )
        if key not in _undistortions:
            if len(_undistortions) >= 8:  # a folder of many sizes: a map is 4 bytes a pixel, keep a few
                _undistortions.clear()
            _undistortions[key] = cls(K, dist, width, height)
        return _undistortions[key]


_undistortions: dict[tuple, Undistortion] = {}
