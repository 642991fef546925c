"""DepthNet: per-pixel camera depth distribution over uniform bins (LSS / BEVDepth), trained on LiDAR.

It reads one FPN level and predicts ``num_bins`` logits per pixel; ``loss`` is the cross-entropy
against the bin of the nearest LiDAR point of each cell (``PointsToDepth``, same stride).  The
spatial cross-attention uses the distribution to weight its reference points (depth_weight.py).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS

__all__ = ['DepthNet']


@HEADS.register_module()
class DepthNet(nn.Module):
    """mlvl feats [(B, N_cam, C, H_l, W_l)] -> depth logits (B, N_cam, num_bins, H_lvl, W_lvl)."""

    def __init__(self, in_channels: int, mid_channels: int = 64, level: int = 0,
                 depth_range: Sequence[float] = (1.0, 61.0), num_bins: int = 30, loss_weight: float = 1.0):
        super().__init__()
        if len(depth_range) != 2 or not 0 <= depth_range[0] < depth_range[1]:
            raise ValueError(f'DepthNet: depth_range must be (min, max) metres with 0 <= min < max, got {depth_range!r}')
        self.level, self.num_bins, self.loss_weight = int(level), int(num_bins), float(loss_weight)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, mid_channels, 3, padding=1, bias=False), nn.BatchNorm2d(mid_channels),
            nn.ReLU(inplace=True), nn.Conv2d(mid_channels, mid_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(mid_channels), nn.ReLU(inplace=True), nn.Conv2d(mid_channels, num_bins, 1))

    def forward(self, mlvl_feats: Sequence[torch.Tensor]) -> torch.Tensor:
        feat = mlvl_feats[self.level]  # (B, N_cam, C, H, W)
        b, n = feat.shape[:2]
        return self.net(feat.flatten(0, 1)).view(b, n, self.num_bins, *feat.shape[-2:])

    def depth_bin(self, depth: torch.Tensor) -> torch.Tensor:
        """Metres -> bin index (long), clamped into [0, num_bins)."""
        d_min, d_max = self.depth_range
        idx = ((depth - d_min) / (d_max - d_min) * self.num_bins).floor().long()
        return idx.clamp(0, self.num_bins - 1)

    def loss(self, logits: torch.Tensor, gt_depth: torch.Tensor) -> torch.Tensor:
        """Cross-entropy over the cells with a LiDAR point inside ``depth_range`` (gt_depth > 0)."""
        if gt_depth.shape != logits.shape[:2] + logits.shape[3:]:
            raise ValueError(f'DepthNet.loss: gt_depth {tuple(gt_depth.shape)} does not match the depth map '
                             f'{tuple(logits.shape[:2] + logits.shape[3:])} of FPN level {self.level}; set the '
                             f"pipeline's PointsToDepth.downsample to that level's stride")
        d_min, d_max = self.depth_range
        valid = (gt_depth >= d_min) & (gt_depth < d_max)
        if not valid.any():
            return logits.sum() * 0.0
        flat = logits.permute(0, 1, 3, 4, 2)[valid]  # (P, num_bins)
        return self.loss_weight * F.cross_entropy(flat, self.depth_bin(gt_depth[valid]))
