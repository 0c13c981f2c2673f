"""Losses: focal loss on the heatmaps, L1 on the properties at the keypoints, Laplace NLL of the depth's error."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from detector.config import LossConfig, ModelConfig


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """Penalty-reduced pixel-wise focal loss (CenterNet, Zhou et al. 2019, eq. 1), averaged over objects.

    Parameters
    ----------
    logits, target : (B, C, h, w) float32; target is the splatted Gaussian heatmap (1 at the peaks).

    Every cell but a peak is pushed towards 0; the Gaussian only lowers its penalty by ``(1 - target)^beta``.
    So the loss is lowest at 1 on the peaks and 0 elsewhere, not at the splatted target itself.
    """
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    neg = 1.0 - pos
    pos_loss = -torch.log(p) * (1 - p) ** alpha * pos
    neg_loss = -torch.log(1 - p) * p**alpha * (1 - target) ** beta * neg
    n = pos.sum().clamp(min=1.0)
    return (pos_loss.sum() + neg_loss.sum()) / n


def gather(feature: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``feature (B, C, h, w)``, ``index (B, M)`` flat cells -> ``(B, M, C)``."""
    B, C = feature.shape[:2]
    flat = feature.reshape(B, C, -1)
    return torch.gather(flat, 2, index.unsqueeze(1).expand(B, C, index.shape[1])).permute(0, 2, 1)


def _masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean L1 over the real objects; ``pred, target (B, M, k)``, ``mask (B, M)``."""
    m = mask.unsqueeze(-1)
    return (F.l1_loss(pred, target, reduction="none") * m).sum() / (m.sum() * pred.shape[-1]).clamp(min=1.0)


def laplace_nll(log_b: torch.Tensor, error: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean Laplace negative log-likelihood ``|error| / b + log b`` over the real objects (``log 2`` dropped).

    ``log_b, error (B, M, 1)``, ``mask (B, M)``; minimised by ``b = E|error|``.
    """
    m = mask.unsqueeze(-1)
    nll = error.abs() * torch.exp(-log_b) + log_b
    return (nll * m).sum() / m.sum().clamp(min=1.0)


def detection_loss(
    outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], model_cfg: ModelConfig, cfg: LossConfig
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts (floats, for logging).

    ``outputs``: the model's raw heads; ``batch``: :func:`detector.targets.build_targets` arrays stacked
    over the batch.
    """
    mask, index = batch["mask"], batch["index"]
    parts: dict[str, torch.Tensor] = {}
    parts["heatmap"] = cfg.weight_heatmap * focal_loss(
        outputs["heatmap"], batch["heatmap"], cfg.focal_alpha, cfg.focal_beta
    )
    parts["offset"] = cfg.weight_offset * _masked_l1(gather(outputs["offset"], index), batch["offset"], mask)
    depth = gather(outputs["depth"], index)
    parts["depth"] = cfg.weight_depth * _masked_l1(depth, batch["depth"], mask)
    if "depth_log_b" in outputs:
        parts["depth_unc"] = cfg.weight_depth_uncertainty * laplace_nll(
            gather(outputs["depth_log_b"], index), (depth - batch["depth"]).detach(), mask
        )
    parts["dims"] = cfg.weight_dims * _masked_l1(gather(outputs["dims"], index), batch["dims"], mask)
    parts["box2d"] = cfg.weight_box2d * _masked_l1(gather(outputs["box2d"], index), batch["box2d"], mask)
    parts["sincos"] = cfg.weight_orientation * _masked_l1(
        gather(outputs["orient_sincos"], index), batch["sincos"], mask
    )
    # Multi-bin: per-bin in/out classification plus the residual's (sin, cos) in the bins that hold the angle
    # (Mousavian et al., CVPR 2017, eq. 3-4).
    nb = model_cfg.num_bins
    code = gather(outputs["orient_bins"], index)  # (B, M, 4 nb)
    logits = code[..., : 2 * nb].reshape(*code.shape[:2], nb, 2)
    resid = code[..., 2 * nb :].reshape(*code.shape[:2], nb, 2)
    m = mask.unsqueeze(-1).expand(-1, -1, nb)
    ce = F.cross_entropy(logits.reshape(-1, 2), batch["bin_in"].reshape(-1).long(), reduction="none")
    bin_cls = (ce * m.reshape(-1)).sum() / m.sum().clamp(min=1.0)
    w = (batch["bin_in"] * m).unsqueeze(-1)
    bin_reg = (F.l1_loss(resid, batch["bin_resid"], reduction="none") * w).sum() / (2 * w.sum()).clamp(min=1.0)
    parts["multibin"] = cfg.weight_orientation * (bin_cls + bin_reg)
    total = sum(parts.values())
    return total, {k: float(v.detach()) for k, v in parts.items()}
