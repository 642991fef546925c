"""One-to-one matching of predicted boxes to ground truth (DETR's Hungarian assignment).

The cost of pairing prediction i with GT j is ``cls_weight * focal_cost[i, label_j] +
reg_weight * L1(code_i, code_j)`` (BEVFormer's HungarianAssigner3D); the assignment minimising
the summed cost is found by ``scipy.optimize.linear_sum_assignment``. With ``max_center_dist``
a pair whose BEV centres lie farther apart is not matched (the query stays background): such a
pair cannot be a true positive at nuScenes' widest 4 m threshold, and its regression target is noise.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from .box_coder import encode_boxes

__all__ = ['focal_class_cost', 'box_l1_cost', 'hungarian_match', 'HungarianAssigner3D']


def focal_class_cost(cls_logits: torch.Tensor, gt_labels: torch.Tensor, alpha: float = 0.25,
                     gamma: float = 2.0, eps: float = 1e-8) -> torch.Tensor:
    """(Nq, n_cls) logits, (M,) labels -> (Nq, M) focal cost: low where the GT class scores high."""
    prob = cls_logits.sigmoid()
    neg = (1 - alpha) * prob.pow(gamma) * -(1 - prob + eps).log()
    pos = alpha * (1 - prob).pow(gamma) * -(prob + eps).log()
    return (pos - neg)[:, gt_labels]  # (Nq, M)


def box_l1_cost(pred_codes: torch.Tensor, gt_codes: torch.Tensor,
                code_weights: torch.Tensor) -> torch.Tensor:
    """(Nq, D) and (M, D) codes -> (Nq, M) weighted L1 distance."""
    return torch.cdist(pred_codes * code_weights, gt_codes * code_weights, p=1)


def hungarian_match(cost: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """(Nq, M) cost -> (pred_idx, gt_idx) int64 of the min-cost one-to-one assignment."""
    cost_np = cost.detach().float().cpu().numpy()
    if cost_np.size and not np.isfinite(cost_np).all():
        raise ValueError('hungarian_match: the cost matrix holds NaN/inf (the predictions diverged?); '
                         'lower the learning rate or check the inputs for NaN')
    rows, cols = linear_sum_assignment(cost_np)
    device = cost.device
    return (torch.as_tensor(rows, dtype=torch.long, device=device),
            torch.as_tensor(cols, dtype=torch.long, device=device))


class HungarianAssigner3D:
    """Assign each GT box one prediction by focal classification cost + L1 box-code cost."""

    def __init__(self, cls_weight: float = 2.0, reg_weight: float = 0.25, alpha: float = 0.25,
                 gamma: float = 2.0, reg_dims: Sequence[int] = tuple(range(8)),
                 max_center_dist: Optional[float] = None):
        if max_center_dist is not None and max_center_dist <= 0:
            raise ValueError(f'HungarianAssigner3D: max_center_dist must be > 0 metres or None, got {max_center_dist}')
        self.max_center_dist = max_center_dist
        self.cls_weight = cls_weight
        self.reg_weight = reg_weight
        self.alpha = alpha
        self.gamma = gamma
        self.reg_dims = list(reg_dims)  # velocity (dims 8, 9) is left out of the cost, as in BEVFormer

    @torch.no_grad()
    def cost_matrix(self, cls_logits: torch.Tensor, pred_codes: torch.Tensor,
                    gt_boxes: torch.Tensor, gt_labels: torch.Tensor,
                    code_weights: torch.Tensor) -> torch.Tensor:
        """(Nq, n_cls), (Nq, 10), (M, 9), (M,) -> (Nq, M) matching cost."""
        gt_codes = encode_boxes(gt_boxes)
        dims = self.reg_dims
        cls_cost = focal_class_cost(cls_logits, gt_labels, self.alpha, self.gamma)
        reg_cost = box_l1_cost(pred_codes[:, dims], gt_codes[:, dims], code_weights[dims])
        return self.cls_weight * cls_cost + self.reg_weight * reg_cost

    def assign(self, cls_logits: torch.Tensor, pred_codes: torch.Tensor, gt_boxes: torch.Tensor,
               gt_labels: torch.Tensor, code_weights: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Return (pred_idx (P,), gt_idx (P,)) with P = min(Nq, M); empty when there is no GT."""
        if gt_boxes.shape[0] == 0:
            empty = torch.zeros(0, dtype=torch.long, device=cls_logits.device)
            return empty, empty.clone()
        cost = self.cost_matrix(cls_logits, pred_codes, gt_boxes, gt_labels, code_weights)
        if self.max_center_dist is None:
            return hungarian_match(cost)
        far = torch.cdist(pred_codes[:, :2].float(), gt_boxes[:, :2].float()) > self.max_center_dist  # (Nq, M)
        pred_idx, gt_idx = hungarian_match(cost + far * (cost.abs().max() + 1) * cost.shape[1])
        near = ~far[pred_idx, gt_idx]  # a far pair is left only where no near one was possible
        return pred_idx[near], gt_idx[near]
