"""Raw head outputs + ``K`` -> typed detections -> :class:`geomono.kitti.KittiObject`.

:class:`Decoder` is a torch module (it runs inside the exported ONNX graph too): heatmap peaks by 3x3
max-pooling, top-k over classes and cells, each property decoded by :mod:`detector.encoding`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from detector import encoding as enc
from detector.config import ModelConfig
from detector.losses import gather
from geomono.kitti import KittiObject

#: Names of the decoded tensors, in the order the exported ONNX graph returns them.
DECODED_NAMES = (
    "score",
    "class_id",
    "center_px",
    "location_m",
    "dims_m",
    "alpha_rad",
    "rotation_y_rad",
    "box2d_px",
    "alpha_sincos_rad",
    "alpha_multibin_rad",
    "heat_score",
    "depth_sigma_m",
)


class Decoder(nn.Module):
    """``(outputs, K)`` -> dict of ``(B, k, ...)`` tensors named :data:`DECODED_NAMES`.

    ``K: (B, 3, 3)`` float32 intrinsics of the network input; ``k = cfg.max_objects``. Locations are
    bottom centres in the frame whose projection is ``K``, metres; angles radians; pixels of the
    network input. ``score`` is ``heat_score`` (the heatmap peak) times the 3D confidence
    ``exp(-depth_sigma_m)`` with a depth uncertainty head, else the heatmap peak (``depth_sigma_m`` 0).
    ``depth_confidence=False`` scores by the heatmap peak alone even with the head (an ablation).
    """

    def __init__(self, cfg: ModelConfig, depth_confidence: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.depth_confidence = depth_confidence
        self.register_buffer("dim_means", torch.tensor(cfg.dim_means_m, dtype=torch.float32), persistent=False)

    def forward(self, outputs: dict[str, torch.Tensor], K: torch.Tensor) -> dict[str, torch.Tensor]:  # noqa: D102
        cfg = self.cfg
        heat = torch.sigmoid(outputs["heatmap"])
        B, C, h, w = heat.shape
        peaks = heat * (F.max_pool2d(heat, 3, 1, 1) == heat).to(heat.dtype)
        # (a weights file may ask for more objects than the heatmap has cells)
        score, flat = torch.topk(peaks.reshape(B, C * h * w), min(cfg.max_objects, C * h * w))
        class_id = torch.div(flat, h * w, rounding_mode="floor")
        cell_index = flat - class_id * (h * w)
        iv = torch.div(cell_index, w, rounding_mode="floor")
        iu = cell_index - iv * w
        cell = torch.stack([iu, iv], dim=-1).to(heat.dtype)
        fx, fy = K[:, 0, 0].unsqueeze(1), K[:, 1, 1].unsqueeze(1)
        cx, cy = K[:, 0, 2].unsqueeze(1), K[:, 1, 2].unsqueeze(1)

        center = enc.decode_keypoint(cell, gather(outputs["offset"], cell_index), cfg.stride, cfg.keypoint_shift_px)
        depth = enc.decode_depth(gather(outputs["depth"], cell_index)[..., 0], fy, cfg.depth_ref_m, cfg.focal_ref_px)
        dims = enc.decode_dims(gather(outputs["dims"], cell_index), self.dim_means[class_id])
        location = enc.location_from_center(center, depth, dims[..., 0], fx, fy, cx, cy)
        alpha_sc = enc.decode_sincos(gather(outputs["orient_sincos"], cell_index))
        alpha_mb = enc.decode_multibin(gather(outputs["orient_bins"], cell_index), cfg.num_bins)
        alpha = alpha_mb if cfg.orientation == "multibin" else alpha_sc
        ry = enc.rotation_y_from_alpha(alpha, location[..., 0], location[..., 2])
        box2d = enc.decode_box2d(gather(outputs["box2d"], cell_index), center, cfg.stride)
        if "depth_log_b" in outputs:
            sigma = torch.exp(gather(outputs["depth_log_b"], cell_index)[..., 0]) * depth
        else:
            sigma = torch.zeros_like(depth)
        return {
            "score": score * torch.exp(-sigma) if self.depth_confidence else score,
            "class_id": class_id,
            "center_px": center,
            "location_m": location,
            "dims_m": dims,
            "alpha_rad": alpha,
            "rotation_y_rad": ry,
            "box2d_px": box2d,
            "alpha_sincos_rad": alpha_sc,
            "alpha_multibin_rad": alpha_mb,
            "heat_score": score,
            "depth_sigma_m": sigma,
        }


@dataclass(frozen=True)
class Detection:
    """One detected object, in the input image's pixels and camera frame.

    Attributes
    ----------
    class_name : str
    score : float
        0..1: the heatmap peak, times the 3D confidence ``exp(-expected depth error, m)`` with a depth
        uncertainty head (see :class:`detector.config.ModelConfig`).
    location_m : tuple
        Bottom centre (x, y, z) m, in the frame of the labels (KITTI: rectified camera 0).
    dims_m : tuple
        (h, w, l) m.
    rotation_y_rad : float
    alpha_rad : float
    box2d_px : tuple
        (left, top, right, bottom) px of the input image, clipped to it.
    """

    class_name: str
    score: float
    location_m: tuple[float, float, float]
    dims_m: tuple[float, float, float]
    rotation_y_rad: float
    alpha_rad: float
    box2d_px: tuple[float, float, float, float]

    def to_kitti(self) -> KittiObject:
        """The detection as a KITTI label line (with score); truncation/occlusion unknown (0)."""
        return KittiObject(
            type=self.class_name,
            truncated=0.0,
            occluded=0,
            alpha=self.alpha_rad,
            bbox=self.box2d_px,
            dimensions=self.dims_m,
            location=self.location_m,
            rotation_y=self.rotation_y_rad,
            score=self.score,
        )


def detections_from_decoded(
    decoded: dict[str, np.ndarray],
    classes: tuple[str, ...],
    box_from_net,
    t_cam_m: np.ndarray,
    image_size: tuple[int, int],
    score_threshold: float,
) -> list[Detection]:
    """One image's decoded arrays (no batch axis, numpy) -> detections whose heatmap peak >= ``score_threshold``.

    The threshold asks "is there an object", so it looks at ``heat_score``; each detection keeps its
    ``score`` (3D-confidence weighted), which ranks the boxes in the evaluation's precision-recall order.
    ``box_from_net`` maps ``(N, 4)`` network px to input px; ``t_cam_m`` is subtracted from the locations
    (the camera-2 offset, see :func:`detector.dataset.camera_from_calib`); ``image_size = (W, H)``.
    """
    keep = np.nonzero(decoded["heat_score"] >= score_threshold)[0]
    if keep.size == 0:
        return []
    boxes = box_from_net(decoded["box2d_px"][keep].astype(np.float64))
    # The box head's distances from the keypoint are not constrained to be positive: a negative extent (a small,
    # uncertain box, seen on real frames) becomes an empty box at its centre, never left > right.
    for lo, hi in ((0, 2), (1, 3)):
        inverted = boxes[:, lo] > boxes[:, hi]
        boxes[inverted, lo] = boxes[inverted, hi] = 0.5 * (boxes[inverted, lo] + boxes[inverted, hi])
    W, H = image_size
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, W - 1)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, H - 1)
    out = []
    for j, i in enumerate(keep):
        loc = decoded["location_m"][i].astype(np.float64) - t_cam_m
        ry = float(decoded["rotation_y_rad"][i])
        alpha = float(enc.wrap(ry - math.atan2(loc[0], loc[2])))
        out.append(
            Detection(
                class_name=classes[int(decoded["class_id"][i])],
                score=float(decoded["score"][i]),
                location_m=tuple(float(v) for v in loc),
                dims_m=tuple(float(v) for v in decoded["dims_m"][i]),
                rotation_y_rad=ry,
                alpha_rad=alpha,
                box2d_px=tuple(float(v) for v in boxes[j]),
            )
        )
    return out
