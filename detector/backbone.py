"""A small ResNet-like backbone with an FPN-style upsampling neck to output stride 4.

Written here (no torchvision, no pretrained weights). Input ``(B, 3, H, W)`` with ``H, W`` multiples
of 32; output ``(B, neck_channels, H / 4, W / 4)``.
"""

from __future__ import annotations

import torch
from torch import nn

from detector.config import ModelConfig


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 conv, batch norm, ReLU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """ResNet basic block (He et al., CVPR 2016): two 3x3 convs and a shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + self.shortcut(x))


class Backbone(nn.Module):
    """Stem (stride 2), four residual stages (strides 4..32), top-down neck back to stride 4."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.stem = conv_bn_relu(3, cfg.stem_channels, stride=2)
        stages = []
        c_prev = cfg.stem_channels
        for c, n in zip(cfg.stage_channels, cfg.stage_blocks):
            blocks = [BasicBlock(c_prev, c, stride=2)] + [BasicBlock(c, c) for _ in range(n)]
            stages.append(nn.Sequential(*blocks))
            c_prev = c
        self.stages = nn.ModuleList(stages)
        n = cfg.neck_channels
        self.lateral = nn.ModuleList(nn.Conv2d(c, n, 1) for c in cfg.stage_channels)
        # One 3x3 smoothing conv after each upsample-and-add (strides 16, 8, 4).
        self.smooth = nn.ModuleList(conv_bn_relu(n, n) for _ in cfg.stage_channels[:-1])
        self.out_channels = n

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` normalised image -> ``(B, C, H/4, W/4)`` features."""
        x = self.stem(image)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        y = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            y = nn.functional.interpolate(y, scale_factor=2.0, mode="nearest")
            y = self.smooth[i](y + self.lateral[i](feats[i]))
        return y
