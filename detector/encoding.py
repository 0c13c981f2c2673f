"""Every encoding of the detector, written once and shared by target building and decoding.

Each ``encode_*`` / ``decode_*`` pair works on numpy arrays (target building, in the data loader) and on
torch tensors (decoding, inside the exported graph) alike. Pixels are network-input pixels; ``fx, fy,
cx, cy`` are the intrinsics of the network input (after resize/crop); metres and radians.

Convention for the keypoint: a point ``(u, v)`` px lies at feature coordinates ``((u, v) + shift) / stride``
(``shift`` 0.5, each pixel the centre of its span; 0 in weights before session 28, ``ModelConfig.keypoint_shift_px``);
its cell is the floor of those and its offset the remainder in ``[0, 1)``.
"""

from __future__ import annotations

import math

import numpy as np

try:  # torch is optional here so that numpy-only target code reads the same
    import torch
except ImportError:  # pragma: no cover
    torch = None


def _is_torch(x) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _log(x):
    return torch.log(x) if _is_torch(x) else np.log(x)


def _exp(x):
    return torch.exp(x) if _is_torch(x) else np.exp(x)


def _atan2(y, x):
    return torch.atan2(y, x) if _is_torch(y) else np.arctan2(y, x)


def _sin(x):
    return torch.sin(x) if _is_torch(x) else np.sin(x)


def _cos(x):
    return torch.cos(x) if _is_torch(x) else np.cos(x)


def _stack(xs, axis=-1):
    return torch.stack(xs, dim=axis) if _is_torch(xs[0]) else np.stack(xs, axis=axis)


def wrap(angle):
    """Wrap radians to [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------------- keypoint
def encode_keypoint(uv, stride: int, shift: float = 0.5):
    """Keypoint ``uv: (..., 2)`` px -> (cell ``(..., 2)`` integer-valued floats ``(i_u, i_v)``, offset ``(..., 2)``).

    Cell ``i`` holds the points of ``(u + shift) / stride`` in ``[i, i + 1)``. With ``shift = 0.5`` (each pixel
    the centre of the span ``[u - 0.5, u + 0.5)``; ``ModelConfig.keypoint_shift_px``) the rule is symmetric under
    the mirror ``u' = W - 1 - u``: a point in cell ``i`` lands in cell ``W / stride - 1 - i``. ``floor(u / stride)``
    (``shift = 0``, the rule of weights before session 28) put a quarter of the mirrored points one cell over, so
    the flip test averaged two neighbouring peaks for them.
    """
    c = (uv + shift) / stride
    cell = np.floor(c) if not _is_torch(c) else torch.floor(c)
    return cell, c - cell


def decode_keypoint(cell, offset, stride: int, shift: float = 0.5):
    """Inverse of :func:`encode_keypoint`: ``(cell + offset) * stride - shift`` px."""
    return (cell + offset) * stride - shift


def projected_center(location_m, h_m, fx, fy, cx, cy):
    """Pixel of a box's 3D centre (bottom centre raised by h/2; y points down), ``(..., 2)`` px."""
    x, y, z = location_m[..., 0], location_m[..., 1] - h_m / 2.0, location_m[..., 2]
    return _stack([fx * x / z + cx, fy * y / z + cy])


def location_from_center(uv, z_m, h_m, fx, fy, cx, cy):
    """Inverse of :func:`projected_center`: bottom centre ``(..., 3)`` m from the centre pixel and depth."""
    x = (uv[..., 0] - cx) / fx * z_m
    y = (uv[..., 1] - cy) / fy * z_m + h_m / 2.0
    return _stack([x, y, z_m])


# ---------------------------------------------------------------------------------------------- depth
def encode_depth(z_m, fy, depth_ref_m: float, focal_ref_px: float):
    """Depth z (m) -> ``log(z * focal_ref / fy / depth_ref)``.

    Normalising by the focal length makes the target a function of the object's apparent size, so a
    resize (which scales ``fy``) or another camera leaves the encoding consistent with the pixels.
    """
    return _log(z_m * (focal_ref_px / fy) / depth_ref_m)


def decode_depth(code, fy, depth_ref_m: float, focal_ref_px: float):
    """Inverse of :func:`encode_depth`, metres."""
    return _exp(code) * depth_ref_m * fy / focal_ref_px


# ---------------------------------------------------------------------------------------------- dimensions
def encode_dims(dims_m, mean_m):
    """(h, w, l) m ``(..., 3)`` -> log offsets from the class means ``(..., 3)``."""
    return _log(dims_m / mean_m)


def decode_dims(code, mean_m):
    """Inverse of :func:`encode_dims`, metres."""
    return _exp(code) * mean_m


# ---------------------------------------------------------------------------------------------- orientation
def encode_sincos(alpha):
    """Observation angle alpha (rad) -> ``(..., 2)`` (sin, cos) (SMOKE regresses these)."""
    return _stack([_sin(alpha), _cos(alpha)])


def decode_sincos(code):
    """``(..., 2)`` (sin, cos), any norm -> alpha rad."""
    return _atan2(code[..., 0], code[..., 1])


def bin_centers(num_bins: int) -> np.ndarray:
    """Centres of the orientation bins, rad: evenly spaced from -pi/2 (for 2 bins: -pi/2, +pi/2)."""
    return wrap(-math.pi / 2 + np.arange(num_bins) * 2 * math.pi / num_bins)


def bin_half_width(num_bins: int) -> float:
    """Half width of a bin, rad: half the spacing plus a pi/6 overlap (CenterNet's 3D head, after Mousavian et al.)."""
    return math.pi / num_bins + math.pi / 6


def encode_multibin(alpha: np.ndarray, num_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Alpha ``(N,)`` rad -> (in-bin flags ``(N, num_bins)`` 0/1, residual (sin, cos) ``(N, num_bins, 2)``).

    Multi-bin orientation (Mousavian et al., CVPR 2017, sec. 3.3): an angle belongs to every bin whose
    centre is within :func:`bin_half_width`; each bin regresses the residual ``alpha - centre``.
    """
    centers = bin_centers(num_bins)
    resid = wrap(np.asarray(alpha, dtype=np.float64)[:, None] - centers[None, :])
    in_bin = (np.abs(resid) < bin_half_width(num_bins)).astype(np.float64)
    return in_bin, np.stack([np.sin(resid), np.cos(resid)], axis=-1)


def decode_multibin(code, num_bins: int):
    """``(..., 4 * num_bins)`` raw head output -> alpha rad ``(...)``.

    Layout per bin ``b``: channels ``2b, 2b+1`` are (out, in) logits; channels ``2 num_bins + 2b, +1`` the
    residual (sin, cos). The bin with the largest ``in - out`` margin is chosen.
    """
    logits = code[..., : 2 * num_bins]
    resid = code[..., 2 * num_bins :]
    best = None
    best_score = None
    alpha = None
    for b, c in enumerate(bin_centers(num_bins)):
        score = logits[..., 2 * b + 1] - logits[..., 2 * b]
        a = _atan2(resid[..., 2 * b], resid[..., 2 * b + 1]) + float(c)
        if best is None:
            best_score, alpha, best = score, a, True
        else:
            take = score > best_score
            alpha = torch.where(take, a, alpha) if _is_torch(a) else np.where(take, a, alpha)
            best_score = torch.maximum(score, best_score) if _is_torch(a) else np.maximum(score, best_score)
    return wrap(alpha)


def rotation_y_from_alpha(alpha, x_m, z_m):
    """Heading ``ry = alpha + atan2(x, z)`` (KITTI devkit), wrapped."""
    return wrap(alpha + _atan2(x_m, z_m))


def alpha_from_rotation_y(ry, x_m, z_m):
    """Observation angle ``alpha = ry - atan2(x, z)``, wrapped."""
    return wrap(ry - _atan2(x_m, z_m))


# ---------------------------------------------------------------------------------------------- 2D box
def encode_box2d(box_px, keypoint_px, stride: int):
    """2D box ``(..., 4)`` (left, top, right, bottom) px -> distances from the keypoint, in cells."""
    u, v = keypoint_px[..., 0], keypoint_px[..., 1]
    return _stack([u - box_px[..., 0], v - box_px[..., 1], box_px[..., 2] - u, box_px[..., 3] - v]) / stride


def decode_box2d(code, keypoint_px, stride: int):
    """Inverse of :func:`encode_box2d`, px."""
    u, v = keypoint_px[..., 0], keypoint_px[..., 1]
    d = code * stride
    return _stack([u - d[..., 0], v - d[..., 1], u + d[..., 2], v + d[..., 3]])


# ---------------------------------------------------------------------------------------------- mirror
# The raw head maps of a horizontally mirrored image (``u' = W - 1 - u``, see
# ``detector.dataset.InputTransform``), mirrored back cell by cell, re-expressed in the encodings of the
# unmirrored image. Used to average a frame with its mirror image at test time (``detector.model.FlipAveraged``).
# Maps are torch ``(B, C, h, w)``; channel layouts as in ``detector.heads.regression_heads``.
def unmirror_offset(code, stride: int, shift: float = 0.5):
    """Keypoint offset ``(B, 2, h, w)``: ``u + shift = (i + o) s`` mirrors to ``o' = (s - 1 + 2 shift) / s - o``.

    (``1 - o`` for the symmetric rule ``shift = 0.5``; ``v`` is unchanged.)
    """
    return torch.cat([(stride - 1 + 2 * shift) / stride - code[:, :1], code[:, 1:]], dim=1)


def unmirror_box2d(code):
    """2D box distances ``(B, 4, h, w)`` (left, top, right, bottom): left and right trade places."""
    return code[:, [2, 1, 0, 3]]


def unmirror_sincos(code):
    """(sin, cos) of alpha ``(B, 2, h, w)``: a mirror maps alpha to ``pi - alpha``, so cos changes sign."""
    return torch.cat([code[:, :1], -code[:, 1:]], dim=1)


def unmirror_multibin(code, num_bins: int):
    """Multi-bin code ``(B, 4 num_bins, h, w)``: alpha -> ``pi - alpha`` negates the residual's sin.

    It also maps bin ``b`` to bin ``(num_bins - b) mod num_bins``, the centres of :func:`bin_centers` being
    symmetric about pi/2.
    """
    src = [(num_bins - b) % num_bins for b in range(num_bins)]
    logits = code[:, : 2 * num_bins].reshape(code.shape[0], num_bins, 2, *code.shape[2:])[:, src]
    resid = code[:, 2 * num_bins :].reshape(code.shape[0], num_bins, 2, *code.shape[2:])[:, src]
    resid = torch.stack([-resid[:, :, 0], resid[:, :, 1]], dim=2)
    return torch.cat([logits.flatten(1, 2), resid.flatten(1, 2)], dim=1)


# ---------------------------------------------------------------------------------------------- heatmap
def gaussian_radius(height_cells: float, width_cells: float, min_overlap: float = 0.7) -> float:
    """Radius (cells) within which a perturbed box keeps IoU >= ``min_overlap`` with the true one.

    After CornerNet (Law & Deng, ECCV 2018, sec. 3.2), three perturbations of a ``w x h`` box by ``r``:
    shifted diagonally, ``(1+o)(w-r)(h-r) = 2 o w h``; shrunk on every side, ``(w-2r)(h-2r) = o w h``;
    grown on every side, ``w h = o (w+2r)(h+2r)``. The smallest of the three solutions is returned
    (solved exactly here, not with CornerNet's released approximation).
    """
    h, w, o = float(height_cells), float(width_cells), float(min_overlap)
    s = w + h
    r_shift = (s - math.sqrt(max(s * s - 4 * w * h * (1 - o) / (1 + o), 0.0))) / 2
    r_shrink = (2 * s - math.sqrt(max(4 * s * s - 16 * (1 - o) * w * h, 0.0))) / 8
    r_grow = (-2 * o * s + math.sqrt(max(4 * o * o * s * s + 16 * o * (1 - o) * w * h, 0.0))) / (8 * o)
    return max(0.0, min(r_shift, r_shrink, r_grow))


def draw_gaussian(heatmap: np.ndarray, center_cell: tuple[int, int], radius: int) -> None:
    """Max-splat ``exp(-d^2 / (2 sigma^2))``, ``sigma = (2 radius + 1) / 6``, into ``heatmap (h, w)`` in place."""
    r = int(radius)
    sigma = (2 * r + 1) / 6.0
    y, x = np.ogrid[-r : r + 1, -r : r + 1]
    g = np.exp(-(x * x + y * y) / (2 * sigma * sigma))
    cu, cv = center_cell
    h, w = heatmap.shape
    left, right = min(cu, r), min(w - cu, r + 1)
    top, bottom = min(cv, r), min(h - cv, r + 1)
    if right <= 0 or bottom <= 0 or left < 0 or top < 0:
        return
    patch = heatmap[cv - top : cv + bottom, cu - left : cu + right]
    np.maximum(patch, g[r - top : r + bottom, r - left : r + right], out=patch)
