"""SemanticBEVHead: per-cell navigability classes from BEV features (seed 000 Fig. 2: stacked
convolutions, softmax, argmax).  Cross-entropy with ignore 255 and optional class weights, only on
the cells of ``context['loss_mask']`` when the detector sets it (the sampled cells).

The BEV is a dense (B, C, H, W) tensor or a SparseBEV (the sampled cells only, PointBeV's sparse
heads): the tower then runs on the active cells (bevstack.models.utils.sparse_conv) and the loss
is taken on them; ``predict`` needs the dense map."""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS
from ..utils import sparse_conv
from ..utils.sparse_bev import SparseBEV

IGNORE = 255


def conv_tower(in_channels: int, mid_channels: int, out_channels: int, n_convs: int = 2) -> nn.Sequential:
    """n 3x3 conv-BN-ReLU layers then a 1x1 classifier (shared by the semantic and elevation heads)."""
    layers, c = [], in_channels
    for _ in range(n_convs):
        layers += [nn.Conv2d(c, mid_channels, 3, padding=1, bias=False), nn.BatchNorm2d(mid_channels), nn.ReLU(inplace=True)]
        c = mid_channels
    return nn.Sequential(*layers, nn.Conv2d(c, out_channels, 1))


def masked_target(target: torch.Tensor, context: Optional[dict], ignore: int = IGNORE) -> torch.Tensor:
    """The target with the cells outside ``context['loss_mask']`` (B, H, W) set to `ignore`."""
    mask = (context or {}).get('loss_mask')
    if mask is None:
        return target
    if tuple(mask.shape) != tuple(target.shape):
        raise ValueError(f"context['loss_mask'] is {tuple(mask.shape)} but the target is {tuple(target.shape)}")
    return torch.where(mask.to(target.device), target, torch.full_like(target, ignore))


def cell_scores(logits, target: torch.Tensor, head: str):
    """Logits and target as the loss reads them: dense (B, K, H, W) / (B, H, W) unchanged, a
    SparseBEV's rows (M, K) with the target at its active cells (M,)."""
    if tuple(target.shape[-2:]) != tuple(logits.shape[-2:]):
        raise ValueError(f'{head}: the GT is {tuple(target.shape)} but the BEV is {tuple(logits.shape[-2:])}')
    if isinstance(logits, SparseBEV):
        return logits.feats, logits.gather(target)
    return logits, target


def dense_only(bev, head: str) -> None:
    if isinstance(bev, SparseBEV):
        raise NotImplementedError(f'{head}.predict: a SparseBEV has no output at its inactive cells; predict from the '
                                  'dense map (CoarseFineBEVDetector predicts with its dense path)')


def stacked(batch: dict, key: str, head: str) -> torch.Tensor:
    if key not in batch:
        raise KeyError(f"{head}.loss: the batch has no {key!r} (keys: {sorted(batch)}); add dict(type='LoadBEVLabels') "
                       'to the pipeline or drop the head')
    value = batch[key]
    return torch.stack(list(value)) if isinstance(value, (list, tuple)) else value


@HEADS.register_module()
class SemanticBEVHead(nn.Module):
    """bev (B, C, H, W) -> logits (B, num_classes, H, W); GT ``batch['gt_sem']`` (B, H, W), 255 = ignore."""

    def __init__(self, in_channels: int, num_classes: int = 5, mid_channels: int = 64,
                 class_weights: Optional[Sequence[float]] = None, loss_weight: float = 1.0):
        super().__init__()
        if class_weights is not None and len(class_weights) != num_classes:
            raise ValueError(f'SemanticBEVHead: class_weights has {len(class_weights)} values, num_classes={num_classes}')
        self.num_classes, self.loss_weight = int(num_classes), float(loss_weight)
        self.tower = conv_tower(in_channels, mid_channels, self.num_classes)
        self.register_buffer('class_weights', None if class_weights is None else torch.tensor(class_weights, dtype=torch.float32),
                             persistent=False)

    def forward(self, bev):
        return sparse_conv.run(self.tower, bev) if isinstance(bev, SparseBEV) else self.tower(bev)

    def loss(self, bev, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        logits = self(bev)
        gt = stacked(batch, 'gt_sem', 'SemanticBEVHead').to(bev.device)
        scores, target = cell_scores(logits, masked_target(gt.long(), context), 'SemanticBEVHead (gt_sem)')
        if not (target != IGNORE).any():
            return {'loss_sem': scores.sum() * 0.0}
        loss = F.cross_entropy(scores, target, weight=self.class_weights, ignore_index=IGNORE)
        if context is not None:
            context['sem_logits'] = logits
        return {'loss_sem': loss * self.loss_weight}

    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> List[dict]:
        dense_only(bev, 'SemanticBEVHead')
        logits = self(bev)
        if context is not None:
            context['sem_logits'] = logits
        return [{'sem_labels': lg.argmax(0), 'sem_probs': lg.softmax(0)} for lg in logits]
