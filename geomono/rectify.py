"""Rectification: warp an image between the camera it was taken with and the level camera.

``H_level_cam = K @ R_cam_level.T @ inv(K)`` maps pixels of the perturbed (tilted) image to the
level image; its inverse synthesises a perturbed image from a level one. Both are exact for every
depth: the perturbation is a rotation about the optical centre. Pixels with no source take a
border value (``border="constant"``) or the nearest edge pixel of the source (``border="replicate"``);
the fraction of them is reported either way.

The detector sees rectified frames with :data:`DETECTOR_BORDER`: replicated edges. With a black border
a detector trained on level frames lost 2.0-2.2 Car AP3D@0.5 points on 1800 synthetic frames rectified
with their true attitude, all of it from the border; with replicated edges it lost nothing at the easy
and hard levels, and the shipped detector, trained with that fill (``geomono train --rectify-prob``),
loses nothing at any level (``bench/rectify_loss.py``, BENCHMARKS.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geomono.rotation import H_cam_level, H_level_cam

#: How the pipeline fills the border of the frames it rectifies for the detector.
DETECTOR_BORDER = "replicate"

_BORDER_MODES = {"constant": cv2.BORDER_CONSTANT, "replicate": cv2.BORDER_REPLICATE}
_WARP_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.int16), np.dtype(np.float32), np.dtype(np.float64))


@dataclass(frozen=True)
class Warped:
    """A warped image.

    Attributes
    ----------
    image : (H, W[, C]) array, same dtype as the input.
    H : (3, 3) float64, the homography from source to destination pixels.
    border_fraction : float
        Fraction of destination pixels with no source pixel (0..1).
    """

    image: np.ndarray
    H: np.ndarray
    border_fraction: float


def warp(
    image: np.ndarray,
    H: np.ndarray,
    size: tuple[int, int] | None = None,
    border_value: int | tuple = 0,
    interpolation: int = cv2.INTER_LINEAR,
    border: str = "constant",
) -> Warped:
    """Warp ``image`` by homography ``H`` (source pixels -> destination pixels).

    Parameters
    ----------
    image : (H, W) or (H, W, C) array.
    H : (3, 3) float64 homography, source px -> destination px.
    size : (W, H) of the destination, px; defaults to the source size.
    border_value : value given to destination pixels that have no source (``border="constant"``).
    border : {"constant", "replicate"}
        Fill of the pixels with no source: ``border_value``, or the nearest edge pixel of the source.
    interpolation : an OpenCV ``cv2.INTER_*`` flag.

    H's sign counts, as :func:`~geomono.rotation.H_level_cam` builds it (``K R K^-1``, positive scale): a
    destination pixel whose source ray lies behind the camera (the third coordinate of ``inv(H) @ (u, v, 1)``
    not positive) has no source and takes ``border_value`` whatever ``border`` says (there is no nearest edge
    pixel behind the camera); it counts in ``border_fraction``.
    """
    if border not in _BORDER_MODES:
        raise ValueError(f"warp: border must be one of {sorted(_BORDER_MODES)}, got {border!r}")
    image = np.asarray(image)
    if image.dtype not in _WARP_DTYPES or image.ndim not in (2, 3):  # (OpenCV's remap asserted on int32 and bool)
        raise ValueError(
            f"warp: an (H, W) or (H, W, C) image of uint8, uint16, int16, float32 or float64, got {image.dtype} "
            f"{image.shape}"
        )
    h, w = image.shape[:2]
    size = (w, h) if size is None else (int(size[0]), int(size[1]))
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-300:
        # a NaN or singular H gave an all-border image, border_fraction 1.0, without a word
        raise ValueError(f"warp: H must be a finite, invertible 3x3 homography, got {H.tolist()}")
    out = cv2.warpPerspective(
        image, H, size, flags=interpolation, borderMode=_BORDER_MODES[border], borderValue=border_value
    )
    if image.ndim == 3 and out.ndim == 2:  # OpenCV drops a single channel's axis
        out = out[:, :, None]
    valid = cv2.warpPerspective(
        np.full((h, w), 255, np.uint8), H, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
    )
    behind = _behind_source(H, size)
    if behind is not None:
        # OpenCV divides by the negative depth and samples the point opposite: a mirrored ghost of the image
        out[behind] = _border_pixel(border_value, out)
        valid[behind] = 0
    return Warped(out, H, float(np.mean(valid == 0)))


def _behind_source(H: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
    """``(H, W)`` bool: the destination pixels whose source ray lies behind the source camera; None if none.

    The third homogeneous coordinate of ``inv(H) @ (u, v, 1)`` is that ray's depth (up to H's positive scale,
    for ``K' R K^-1``). It is linear in ``(u, v)``, so it is smallest at a corner of the destination.
    """
    depth_row = np.linalg.inv(H)[2]
    u = np.array([0.0, size[0] - 1.0, 0.0, size[0] - 1.0])
    v = np.array([0.0, 0.0, size[1] - 1.0, size[1] - 1.0])
    if np.min(depth_row[0] * u + depth_row[1] * v + depth_row[2]) > 0:
        return None
    uu = np.arange(size[0], dtype=np.float64)[None, :]
    vv = np.arange(size[1], dtype=np.float64)[:, None]
    return depth_row[0] * uu + depth_row[1] * vv + depth_row[2] <= 0


def _border_pixel(border_value: int | tuple, out: np.ndarray) -> np.ndarray:
    """The pixel value ``cv2.BORDER_CONSTANT`` writes for ``border_value`` (missing channels 0, as OpenCV's)."""
    given = np.atleast_1d(np.asarray(border_value, dtype=np.float64)).ravel()
    channels = out.shape[2] if out.ndim == 3 else 1
    pixel = np.zeros(channels)
    pixel[: min(channels, given.size)] = given[:channels]
    if np.issubdtype(out.dtype, np.integer):  # OpenCV rounds and saturates (astype wrapped 300 to 44)
        info = np.iinfo(out.dtype)
        pixel = np.clip(np.rint(pixel), info.min, info.max)
    pixel = pixel.astype(out.dtype)
    return pixel if out.ndim == 3 else pixel[0]


def rectify_image(image: np.ndarray, K: np.ndarray, R_cam_level: np.ndarray, **kwargs) -> Warped:
    """The image a level camera would see: warp by ``H_level_cam``.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array of the perturbed camera.
    K : (3, 3) float64 camera matrix, px.
    R_cam_level : (3, 3) float64 rotation, level -> cam.
    **kwargs : passed to :func:`warp`.
    """
    return warp(image, H_level_cam(K, R_cam_level), **kwargs)


def perturb_image(image: np.ndarray, K: np.ndarray, R_cam_level: np.ndarray, **kwargs) -> Warped:
    """The image a camera with attitude ``R_cam_level`` would see of a level image: warp by ``H_cam_level``.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array of the level camera.
    K : (3, 3) float64 camera matrix, px.
    R_cam_level : (3, 3) float64 rotation, level -> cam.
    **kwargs : passed to :func:`warp`.
    """
    return warp(image, H_cam_level(K, R_cam_level), **kwargs)
