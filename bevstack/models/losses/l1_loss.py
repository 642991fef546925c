"""Weighted L1 regression loss for box codes and trajectories."""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn as nn

from ...registry import LOSSES


@LOSSES.register_module()
class L1Loss(nn.Module):
    """Sum of ``weight * |pred - target|`` divided by ``avg_factor`` (e.g. the number of matches)."""

    def __init__(self, loss_weight: float = 1.0):
        super().__init__()
        self.loss_weight = loss_weight

    def forward(self, pred: torch.Tensor, target: torch.Tensor, weight: Optional[torch.Tensor] = None,
                avg_factor: float = 1.0) -> torch.Tensor:
        if pred.shape != target.shape:
            raise ValueError(f'L1Loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ')
        loss = (pred - target).abs()
        if weight is not None:
            loss = loss * weight
        return self.loss_weight * loss.sum() / max(float(avg_factor), 1.0)
