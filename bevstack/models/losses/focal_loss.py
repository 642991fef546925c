"""Sigmoid focal loss (Lin et al., RetinaNet) for the query classifier."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import LOSSES


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25,
                       gamma: float = 2.0) -> torch.Tensor:
    """Element-wise focal loss of logits vs {0, 1} targets of the same shape (no reduction)."""
    prob = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction='none')
    p_t = prob * targets + (1 - prob) * (1 - targets)
    alpha_t = alpha * targets + (1 - alpha) * (1 - targets)
    return alpha_t * (1 - p_t).pow(gamma) * ce


@LOSSES.register_module()
class FocalLoss(nn.Module):
    """Focal loss over (N, n_cls) logits and (N,) int labels; label == n_cls means background."""

    def __init__(self, alpha: float = 0.25, gamma: float = 2.0, loss_weight: float = 1.0):
        super().__init__()
        self.alpha, self.gamma, self.loss_weight = alpha, gamma, loss_weight

    def forward(self, logits: torch.Tensor, labels: torch.Tensor, avg_factor: float = 1.0) -> torch.Tensor:
        n_cls = logits.shape[-1]
        if labels.numel() and (labels.min() < 0 or labels.max() > n_cls):
            raise ValueError(f'FocalLoss: labels must lie in [0, {n_cls}] ({n_cls} = background), '
                             f'got range [{int(labels.min())}, {int(labels.max())}]')
        onehot = F.one_hot(labels, n_cls + 1)[..., :n_cls].to(logits.dtype)  # (N, n_cls)
        loss = sigmoid_focal_loss(logits, onehot, self.alpha, self.gamma)
        return self.loss_weight * loss.sum() / max(float(avg_factor), 1.0)
