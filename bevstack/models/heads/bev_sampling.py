"""Bilinear sampling of a BEV feature map at ego-frame (x, y) positions, shared by the heads.

BEV maps are ``(B, C, H, W)`` with rows along +x from ``x_min`` and cols along +y from ``y_min``
(docs/architecture.md), so ``F.grid_sample``'s (u, v) = (width, height) order is (y, x).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ['unit_to_grid', 'ego_xy_to_grid', 'sample_bev']


def unit_to_grid(ref_xy: torch.Tensor) -> torch.Tensor:
    """(..., 2) positions (x, y) normalised to [0, 1] over the BEV range -> grid_sample (u, v) in [-1, 1]."""
    return ref_xy.flip(-1) * 2 - 1


def ego_xy_to_grid(xy: torch.Tensor, bev_range) -> torch.Tensor:
    """(..., 2) ego metres -> grid_sample coords over ``bev_range = (x_min, y_min, x_max, y_max)``."""
    x_min, y_min, x_max, y_max = bev_range
    lo = xy.new_tensor([x_min, y_min])
    hi = xy.new_tensor([x_max, y_max])
    return unit_to_grid((xy - lo) / (hi - lo))


def sample_bev(bev: torch.Tensor, xy: torch.Tensor, bev_range) -> torch.Tensor:
    """Sample (B, C, H, W) at (B, *S, 2) ego positions -> (B, *S, C); zeros outside the range."""
    batch, spatial = xy.shape[0], xy.shape[1:-1]
    grid = ego_xy_to_grid(xy, bev_range).reshape(batch, -1, 1, 2)  # (B, S, 1, 2)
    feats = F.grid_sample(bev, grid, mode='bilinear', padding_mode='zeros', align_corners=False)
    return feats[..., 0].transpose(1, 2).reshape(batch, *spatial, bev.shape[1])
