"""Hungarian matching of mask queries to GT instances (Mask2Former's HungarianMatcher, all BEV cells
instead of sampled points, plus an L1 cost on the 3D attributes): cost = cls_weight * (-p_class) +
mask_weight * mean BCE + dice_weight * dice + reg_weight * mean L1 over the attributes (the head's
regression loss: centres normalised to the BEV range, so metres do not outweigh the masks); weights from
facebookresearch/Mask2Former maskformer2_R50_bs16_50ep.yaml (2, 5, 5), reg_weight 5 ours."""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F

from .hungarian import hungarian_match


def pairwise_mask_bce(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(Q, N) logits, (G, N) {0, 1} targets -> (Q, G) mean sigmoid BCE over the N cells."""
    pos = F.binary_cross_entropy_with_logits(logits, torch.ones_like(logits), reduction='none')
    neg = F.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits), reduction='none')
    return (pos @ targets.T + neg @ (1 - targets).T) / logits.shape[1]


def pairwise_dice(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(Q, N), (G, N) -> (Q, G) dice cost 1 - (2 |p t| + 1) / (|p| + |t| + 1), p = sigmoid(logits)."""
    p = logits.sigmoid()
    return 1 - (2 * p @ targets.T + 1) / (p.sum(1)[:, None] + targets.sum(1)[None] + 1)


class MaskHungarianMatcher:
    """One query per GT instance minimising the composite cost (queries >= instances expected)."""

    def __init__(self, cls_weight: float = 2.0, mask_weight: float = 5.0, dice_weight: float = 5.0,
                 reg_weight: float = 5.0):
        self.cls_weight, self.mask_weight = cls_weight, mask_weight
        self.dice_weight, self.reg_weight = dice_weight, reg_weight

    @torch.no_grad()
    def cost_matrix(self, cls_logits, mask_logits, attrs, gt_labels, gt_masks, gt_attrs) -> torch.Tensor:
        """(Q, K + 1), (Q, H, W), (Q, D), (G,), (G, H, W), (G, D) -> (Q, G)."""
        prob = cls_logits.float().softmax(-1)[:, gt_labels]
        logits = mask_logits.float().flatten(1)
        targets = gt_masks.float().flatten(1)
        cost = -self.cls_weight * prob + self.mask_weight * pairwise_mask_bce(logits, targets) \
            + self.dice_weight * pairwise_dice(logits, targets)
        if self.reg_weight:
            cost = cost + self.reg_weight * torch.cdist(attrs.float(), gt_attrs.float(), p=1) / attrs.shape[1]
        return cost

    def assign(self, cls_logits, mask_logits, attrs, gt_labels, gt_masks, gt_attrs) -> Tuple[torch.Tensor, torch.Tensor]:
        """(query_idx, gt_idx) int64 of the min-cost assignment; empty without GT."""
        if len(gt_labels) == 0:
            empty = torch.zeros(0, dtype=torch.long, device=cls_logits.device)
            return empty, empty.clone()
        return hungarian_match(self.cost_matrix(cls_logits, mask_logits, attrs, gt_labels, gt_masks, gt_attrs))
