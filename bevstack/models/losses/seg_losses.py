"""Segmentation losses for the BEV map head: binary cross-entropy and soft dice, per class."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import LOSSES


@LOSSES.register_module()
class BinaryCrossEntropyLoss(nn.Module):
    """Mean BCE of (B, C, H, W) logits vs {0, 1} targets; ``pos_weight`` per class up-weights thin lines."""

    def __init__(self, pos_weight: Optional[Sequence[float]] = None, loss_weight: float = 1.0):
        super().__init__()
        self.loss_weight = loss_weight
        pw = None if pos_weight is None else torch.tensor(pos_weight, dtype=torch.float32)
        self.register_buffer('pos_weight', pw, persistent=False)

    def forward(self, logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        pw = None if self.pos_weight is None else self.pos_weight.view(1, -1, 1, 1)
        return self.loss_weight * F.binary_cross_entropy_with_logits(
            logits, targets.to(logits.dtype), pos_weight=pw)


@LOSSES.register_module()
class DiceLoss(nn.Module):
    """1 - soft dice per (sample, class), averaged; robust to the heavy class imbalance of map rasters."""

    def __init__(self, smooth: float = 1.0, loss_weight: float = 1.0):
        super().__init__()
        self.smooth, self.loss_weight = smooth, loss_weight

    def forward(self, logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        prob = logits.sigmoid().flatten(2)  # (B, C, H*W)
        tgt = targets.to(prob.dtype).flatten(2)
        inter = (prob * tgt).sum(-1)
        dice = (2 * inter + self.smooth) / (prob.sum(-1) + tgt.sum(-1) + self.smooth)
        return self.loss_weight * (1 - dice).mean()
