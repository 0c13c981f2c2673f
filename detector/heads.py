"""Heads declared as ``name -> channels``: the network does not care which heads exist.

Two branches share the neck's features, as in SMOKE: a classification branch (the class heatmaps)
and a regression branch whose output channels are split by :func:`regression_heads`.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from detector.config import ModelConfig

#: Bias of the heatmap logits at start: sigmoid(-2.19) = 0.1 (CenterNet, Zhou et al. 2019, sec. 4).
HEATMAP_PRIOR_BIAS = -2.19

#: Bias of ``depth_log_b`` at start: an expected depth error of 5 %.
DEPTH_LOG_B_PRIOR_BIAS = math.log(0.05)


def regression_heads(cfg: ModelConfig) -> dict[str, int]:
    """Regression outputs, name -> channels, in channel order.

    ``offset`` (2): sub-cell offset of the projected 3D centre; ``depth`` (1): log normalised depth;
    ``dims`` (3): log (h, w, l) offsets from the class means; ``orient_sincos`` (2): (sin, cos) of
    alpha; ``orient_bins`` (4 per bin): two in-bin logits and (sin, cos) of the residual angle;
    ``box2d`` (4): distances from the keypoint to the 2D box's left, top, right, bottom, in cells;
    ``depth_log_b`` (1, with ``cfg.depth_uncertainty``): log of the depth code's expected absolute error.
    New heads go last, so that the channels of weights trained without them keep their place.
    """
    spec = {
        "offset": 2,
        "depth": 1,
        "dims": 3,
        "orient_sincos": 2,
        "orient_bins": 4 * cfg.num_bins,
        "box2d": 4,
    }
    if cfg.depth_uncertainty:
        spec["depth_log_b"] = 1
    return spec


def channel_slices(spec: dict[str, int]) -> dict[str, slice]:
    """``name -> channels`` in channel order -> ``name -> slice`` of those channels."""
    out, start = {}, 0
    for name, n in spec.items():
        out[name] = slice(start, start + n)
        start += n
    return out


def head_spec(cfg: ModelConfig) -> dict[str, int]:
    """Every head, name -> channels: ``heatmap`` plus :func:`regression_heads`."""
    return {"heatmap": len(cfg.classes), **regression_heads(cfg)}


class Heads(nn.Module):
    """Features ``(B, C, h, w)`` -> ``{name: (B, channels, h, w)}`` raw outputs (logits, encodings)."""

    def __init__(self, cfg: ModelConfig, in_channels: int) -> None:
        super().__init__()
        self.reg_spec = regression_heads(cfg)
        c = cfg.head_channels
        self.cls = nn.Sequential(
            nn.Conv2d(in_channels, c, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(c, len(cfg.classes), 1)
        )
        self.reg = nn.Sequential(
            nn.Conv2d(in_channels, c, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(c, sum(self.reg_spec.values()), 1)
        )
        nn.init.constant_(self.cls[-1].bias, HEATMAP_PRIOR_BIAS)
        nn.init.normal_(self.reg[-1].weight, std=1e-3)
        nn.init.zeros_(self.reg[-1].bias)
        self.reg_slices = channel_slices(self.reg_spec)
        if "depth_log_b" in self.reg_slices:
            with torch.no_grad():
                self.reg[-1].bias[self.reg_slices["depth_log_b"]] = DEPTH_LOG_B_PRIOR_BIAS

    def forward(self, feats: torch.Tensor) -> dict[str, torch.Tensor]:  # noqa: D102
        out = {"heatmap": self.cls(feats)}
        reg = self.reg(feats)
        for name, sl in self.reg_slices.items():
            out[name] = reg[:, sl]
        return out
