"""HeatmapQueryInit: the detection decoder's queries start at the peaks of a BEV centre heatmap.

A per-class centre heatmap (CenterPoint) is predicted densely from the BEV map; its top-K local
maxima become the decoder's queries (TransFusion's query initialisation): content = the BEV
feature at the peak + a class embedding, reference point = the peak's cell centre. The dense
heatmap loss gives the BEV encoder a strong, per-cell localisation signal early in training,
which a set of learned queries matched by Hungarian assignment does not.
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS
from ..utils.centre_heatmap import centre_heatmap, gaussian_focal_loss, top_peaks

__all__ = ['HeatmapQueryInit']


@HEADS.register_module()
class HeatmapQueryInit(nn.Module):
    """BEV (B, C, H, W) -> K queries at heatmap peaks; ``loss`` trains the heatmap (see module doc).

    ``forward`` returns ``query``/``query_pos`` (B, K, C), ``ref`` (B, K, 3) in [0, 1] over
    ``pc_range``, ``heat_logits`` (B, n_cls, H, W), ``peak_scores`` (B, K) and ``peak_labels`` (B, K).
    """

    def __init__(self, embed_dims: int, num_classes: int, num_query: int, pc_range: Sequence[float],
                 nms_kernel: int = 3, min_radius: int = 2, min_overlap: float = 0.1,
                 loss_weight: float = 1.0, ref_z: float = 0.5):
        super().__init__()
        if nms_kernel % 2 != 1:
            raise ValueError(f'HeatmapQueryInit: nms_kernel must be odd, got {nms_kernel}')
        self.num_classes, self.num_query, self.nms_kernel = num_classes, num_query, nms_kernel
        self.pc_range = tuple(float(v) for v in pc_range)
        self.min_radius, self.min_overlap, self.loss_weight, self.ref_z = min_radius, min_overlap, loss_weight, ref_z
        self.heatmap = nn.Sequential(
            nn.Conv2d(embed_dims, embed_dims, 3, padding=1, bias=False), nn.BatchNorm2d(embed_dims),
            nn.ReLU(inplace=True), nn.Conv2d(embed_dims, num_classes, 1))
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1 - 0.1) / 0.1))  # prior 0.1 (CenterPoint)
        self.class_embed = nn.Linear(num_classes, embed_dims)
        self.pos_embed = nn.Sequential(nn.Linear(2, embed_dims), nn.ReLU(inplace=True),
                                       nn.Linear(embed_dims, embed_dims))

    def forward(self, bev: torch.Tensor) -> Dict[str, torch.Tensor]:
        b, c, h, w = bev.shape
        logits = self.heatmap(bev)  # (B, n_cls, H, W)
        scores, labels, cell = top_peaks(logits.detach().sigmoid(), self.num_query, self.nms_kernel)  # (B, K)
        k = scores.shape[1]
        feats = bev.flatten(2).gather(2, cell[:, None].expand(-1, c, -1)).transpose(1, 2)  # (B, K, C)
        query = feats + self.class_embed(F.one_hot(labels, self.num_classes).to(bev.dtype))
        ref_xy = torch.stack([(cell // w).to(bev.dtype) + 0.5, (cell % w).to(bev.dtype) + 0.5], -1)
        ref_xy = ref_xy / ref_xy.new_tensor([h, w])  # (B, K, 2) in [0, 1] over (x, y)
        ref = torch.cat([ref_xy, ref_xy.new_full((b, k, 1), self.ref_z)], -1)
        return dict(query=query, query_pos=self.pos_embed(ref_xy), ref=ref, heat_logits=logits,
                    peak_scores=scores, peak_labels=labels)

    def targets(self, gt_boxes: List[torch.Tensor], gt_labels: List[torch.Tensor],
                grid_hw: Sequence[int]) -> torch.Tensor:
        r = self.pc_range
        return torch.stack([centre_heatmap(bx.float(), lb, self.num_classes, grid_hw, (r[0], r[1], r[3], r[4]),
                                           self.min_radius, self.min_overlap)
                            for bx, lb in zip(gt_boxes, gt_labels)])  # (B, n_cls, H, W)

    def loss(self, heat_logits: torch.Tensor, gt_boxes: List[torch.Tensor],
             gt_labels: List[torch.Tensor]) -> torch.Tensor:
        target = self.targets(gt_boxes, gt_labels, heat_logits.shape[-2:]).to(heat_logits)
        return self.loss_weight * gaussian_focal_loss(heat_logits, target)
