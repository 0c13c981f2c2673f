"""Training targets of one image: class heatmaps and, at each object's keypoint, the encoded properties.

Objects come in the network-input camera (``K`` of the resized/cropped/flipped image) and the frame of
that camera (for KITTI: camera 2, labels shifted by the ``P2`` baseline offset); every encoding is the
one in :mod:`detector.encoding`, which decoding uses too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detector import encoding as enc
from detector.config import ModelConfig

#: Smallest heatmap radius, cells: a lone peak (radius 0) gives almost no positive gradient.
MIN_RADIUS_CELLS = 1
#: Objects nearer than this (m) are not targets.
MIN_DEPTH_M = 1.0


@dataclass(frozen=True)
class NetObject:
    """One labelled object in network-input coordinates.

    Attributes
    ----------
    class_id : int
        Index into ``ModelConfig.classes``.
    location_m : (3,) float64
        Bottom centre in the network camera's frame, m.
    dims_m : (3,) float64
        (h, w, l) m.
    rotation_y_rad : float
    box2d_px : (4,) float64
        (left, top, right, bottom) in network-input pixels.
    """

    class_id: int
    location_m: np.ndarray
    dims_m: np.ndarray
    rotation_y_rad: float
    box2d_px: np.ndarray


def build_targets(
    objects: list[NetObject], K: np.ndarray, out_height: int, out_width: int, cfg: ModelConfig
) -> dict[str, np.ndarray]:
    """Targets for one image.

    Parameters
    ----------
    objects : list of NetObject
    K : (3, 3) float64 intrinsics of the network input.
    out_height, out_width : int
        Size of the head outputs, cells (input size / stride).

    Returns
    -------
    dict with ``heatmap (C, h, w) float32``, ``index (M,) int64`` (flat cell ``v * w + u``), ``mask (M,)
    float32`` (1 for a real object), ``class_id (M,) int64``, ``offset (M, 2)``, ``depth (M, 1)``,
    ``dims (M, 3)``, ``sincos (M, 2)``, ``bin_in (M, B)``, ``bin_resid (M, B, 2)``, ``box2d (M, 4)``
    (float32), with ``M = cfg.max_objects``.
    """
    M, C, nb = cfg.max_objects, len(cfg.classes), cfg.num_bins
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    t = {
        "heatmap": np.zeros((C, out_height, out_width), np.float32),
        "index": np.zeros(M, np.int64),
        "mask": np.zeros(M, np.float32),
        "class_id": np.zeros(M, np.int64),
        "offset": np.zeros((M, 2), np.float32),
        "depth": np.zeros((M, 1), np.float32),
        "dims": np.zeros((M, 3), np.float32),
        "sincos": np.zeros((M, 2), np.float32),
        "bin_in": np.zeros((M, nb), np.float32),
        "bin_resid": np.zeros((M, nb, 2), np.float32),
        "box2d": np.zeros((M, 4), np.float32),
    }
    means = np.asarray(cfg.dim_means_m, dtype=np.float64)
    # Nearest first, so that when M is exceeded the far ones are dropped.
    order = sorted(objects, key=lambda o: o.location_m[2])
    k = 0
    for obj in order:
        if k >= M:
            break
        loc, dims = obj.location_m, obj.dims_m
        if loc[2] < MIN_DEPTH_M:
            continue
        uv = enc.projected_center(loc, dims[0], fx, fy, cx, cy)
        cell, offset = enc.encode_keypoint(uv, cfg.stride, cfg.keypoint_shift_px)
        iu, iv = int(cell[0]), int(cell[1])
        if not (0 <= iu < out_width and 0 <= iv < out_height):
            continue  # keypoint outside the image: SMOKE drops these too
        box = obj.box2d_px
        bw, bh = (box[2] - box[0]) / cfg.stride, (box[3] - box[1]) / cfg.stride
        radius = max(MIN_RADIUS_CELLS, int(enc.gaussian_radius(bh, bw)))
        enc.draw_gaussian(t["heatmap"][obj.class_id], (iu, iv), radius)
        alpha = enc.alpha_from_rotation_y(obj.rotation_y_rad, loc[0], loc[2])
        bin_in, bin_resid = enc.encode_multibin(np.array([alpha]), nb)
        t["index"][k] = iv * out_width + iu
        t["mask"][k] = 1.0
        t["class_id"][k] = obj.class_id
        t["offset"][k] = offset
        t["depth"][k, 0] = enc.encode_depth(loc[2], fy, cfg.depth_ref_m, cfg.focal_ref_px)
        t["dims"][k] = enc.encode_dims(dims, means[obj.class_id])
        t["sincos"][k] = enc.encode_sincos(alpha)
        t["bin_in"][k] = bin_in[0]
        t["bin_resid"][k] = bin_resid[0]
        t["box2d"][k] = enc.encode_box2d(box, uv, cfg.stride)
        k += 1
    return t
