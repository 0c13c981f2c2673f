"""The detector network: backbone + neck + heads; raw outputs, decoded with ``K`` by :mod:`detector.decode`."""

from __future__ import annotations

import torch
from torch import nn

from detector import encoding as enc
from detector.backbone import Backbone
from detector.config import ModelConfig
from detector.heads import Heads


class CenterNet3D(nn.Module):
    """A SMOKE-style monocular 3D detector: one keypoint (projected 3D centre) per object.

    ``forward(image)`` with ``image: (B, 3, H, W)`` float32 normalised, ``H, W`` multiples of 32,
    returns ``{head name: (B, channels, H/4, W/4)}`` raw outputs (see :func:`detector.heads.head_spec`).
    """

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or ModelConfig()
        self.backbone = Backbone(self.cfg)
        self.heads = Heads(self.cfg, self.backbone.out_channels)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:  # noqa: D102
        return self.heads(self.backbone(image))


class FlipAveraged(nn.Module):
    """Test-time mirror averaging: every head of ``model`` averaged over the image and its mirror image.

    The mirrored image's outputs are mirrored back cell by cell and re-expressed in the unmirrored
    encodings (:mod:`detector.encoding`, ``unmirror_*``), then each raw head is the mean of the two; one
    batch of ``2B`` images, so about twice the network's time. CenterNet (Zhou et al., 2019, sec. 5)
    tests with flip augmentation the same way. Same ``forward`` contract as :class:`CenterNet3D`; the
    network input must be mirrored about its own centre (no off-centre crop), as at inference.
    """

    def __init__(self, model: CenterNet3D) -> None:
        super().__init__()
        self.model = model
        self.cfg = model.cfg

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:  # noqa: D102
        B = image.shape[0]
        both = self.model(torch.cat([image, torch.flip(image, dims=[3])], dim=0))
        mirrored = unmirror_outputs({name: maps[B:] for name, maps in both.items()}, self.cfg)
        return {name: 0.5 * (maps[:B] + mirrored[name]) for name, maps in both.items()}


def unmirror_outputs(outputs: dict[str, torch.Tensor], cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """Raw head maps of a mirrored image -> the same heads for the unmirrored image.

    Each map is mirrored back cell by cell and, where the encoding is not mirror-invariant, re-expressed
    by its rule in :mod:`detector.encoding`. A head with no rule is an error, not a silent average.
    """
    out = {}
    for name, maps in outputs.items():
        back = torch.flip(maps, dims=[3])
        if name in UNMIRROR_RULES:
            back = UNMIRROR_RULES[name](back, cfg)
        elif name not in MIRROR_INVARIANT_HEADS:
            raise ValueError(f"head {name!r}: no mirror rule (add it to detector.model.UNMIRROR_RULES)")
        out[name] = back
    return out


#: Heads whose encodings a horizontal mirror leaves unchanged (class scores, depth, sizes, depth uncertainty).
MIRROR_INVARIANT_HEADS = frozenset({"heatmap", "depth", "dims", "depth_log_b"})

#: The other heads: mirrored-image code -> code of the unmirrored image (:mod:`detector.encoding`).
UNMIRROR_RULES = {
    "offset": lambda code, cfg: enc.unmirror_offset(code, cfg.stride, cfg.keypoint_shift_px),
    "box2d": lambda code, cfg: enc.unmirror_box2d(code),
    "orient_sincos": lambda code, cfg: enc.unmirror_sincos(code),
    "orient_bins": lambda code, cfg: enc.unmirror_multibin(code, cfg.num_bins),
}


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def count_macs(model: nn.Module, height_px: int, width_px: int) -> int:
    """Multiply-accumulates of one forward pass at ``(height_px, width_px)``, counted over conv layers.

    Convolutions dominate; batch norm, ReLU, additions and upsampling are left out. FLOPs ~ 2 x MACs.
    """
    macs = 0

    def hook(mod: nn.Conv2d, _inp, out: torch.Tensor) -> None:
        nonlocal macs
        k = mod.kernel_size[0] * mod.kernel_size[1] * (mod.in_channels // mod.groups)
        macs += int(out.numel() // out.shape[0]) * k

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, height_px, width_px))
    model.train(was_training)
    for h in handles:
        h.remove()
    return macs
