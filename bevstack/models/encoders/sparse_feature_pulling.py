"""SparseFeaturePulling: camera features -> BEV at sampled cells only (PointBeV's sparse feature
pulling).  Each sampled cell is a pillar of `n_heights` points; every point is projected into all
cameras with `ego2img`, the feature map is sampled bilinearly there (F.grid_sample), the features
are averaged over the cameras that see the point (depth > eps, inside the image), the Z heights
are compressed (Z * C -> C, a linear layer) and the cells are scattered into a (B, C, H, W) map
with a (B, H, W) mask of the computed cells.  All points and cameras in one batched call."""
from __future__ import annotations

from typing import Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import ENCODERS
from .quantify_bev_encoder import pillar_reference_points

EPS = 1e-5


def project_points(points: torch.Tensor, ego2img: torch.Tensor, img_hw: Tuple[int, int]):
    """points (B, P, 3) ego, ego2img (B, N_cam, 4, 4) -> grid coords (B, N_cam, P, 2) in [-1, 1]
    (align_corners=False) and visibility (B, N_cam, P)."""
    homo = torch.cat([points, torch.ones_like(points[..., :1])], -1)
    cam = torch.einsum('bnij,bpj->bnpi', ego2img, homo)
    depth = cam[..., 2]
    uv = cam[..., :2] / depth.clamp(min=EPS)[..., None]
    h, w = img_hw
    grid = torch.stack([uv[..., 0] / w * 2 - 1, uv[..., 1] / h * 2 - 1], -1)
    seen = (depth > EPS) & (grid.abs() <= 1).all(-1)
    return grid, seen


@ENCODERS.register_module()
class SparseFeaturePulling(nn.Module):
    """feats (B, N_cam, C, Hf, Wf) + ego2img + cell indices (B, N) -> BEV (B, out, H, W), mask (B, H, W)."""

    def __init__(self, pc_range: Sequence[float], bev_size: Sequence[int], in_channels: int, out_channels: int,
                 n_heights: int = 8):
        super().__init__()
        self.bev_size = (int(bev_size[0]), int(bev_size[1]))
        self.in_channels, self.out_channels, self.n_heights = int(in_channels), int(out_channels), int(n_heights)
        pillars = pillar_reference_points(pc_range, *self.bev_size, self.n_heights)[0]  # (HW, Z, 3)
        self.register_buffer('pillars', pillars, persistent=False)
        self.compress = nn.Linear(self.n_heights * self.in_channels, self.out_channels)

    def pull(self, feats: torch.Tensor, ego2img: torch.Tensor, img_hw, cells: torch.Tensor):
        """Per pillar point: features (B, N, Z, C) averaged over the cameras that see it (zero if
        none) and the seen mask (B, N, Z)."""
        b, n_cam, c = feats.shape[:3]
        n = cells.shape[1]
        pts = self.pillars[cells].reshape(b, n * self.n_heights, 3)
        grid, seen = project_points(pts, ego2img.to(pts), img_hw)
        sampled = F.grid_sample(feats.flatten(0, 1), grid.flatten(0, 1)[:, None], mode='bilinear',
                                padding_mode='zeros', align_corners=False)  # (B*N_cam, C, 1, P)
        sampled = sampled.view(b, n_cam, c, -1) * seen[:, :, None].to(sampled)
        count = seen.sum(1)  # (B, P)
        mean = sampled.sum(1) / count.clamp(min=1)[:, None].to(sampled)  # (B, C, P)
        return mean.transpose(1, 2).reshape(b, n, self.n_heights, c), (count > 0).view(b, n, self.n_heights)

    def cell_features(self, feats: torch.Tensor, ego2img: torch.Tensor, img_hw, cells: torch.Tensor):
        """Per sampled cell: the height-compressed features (B, N, out) (zero where no camera sees
        the pillar) and whether a camera sees it (B, N), before any scatter (the sparse BEV path)."""
        if feats.shape[2] != self.in_channels:
            raise ValueError(f'SparseFeaturePulling: features have {feats.shape[2]} channels, in_channels={self.in_channels}')
        point_feats, seen = self.pull(feats, ego2img, img_hw, cells)
        seen = seen.any(-1)
        return self.compress(point_feats.flatten(2)) * seen[..., None].to(point_feats), seen

    def forward(self, feats: torch.Tensor, ego2img: torch.Tensor, img_hw, cells: torch.Tensor):
        b, n = cells.shape
        cell_feats, seen = self.cell_features(feats, ego2img, img_hw, cells)
        h, w = self.bev_size
        bev = feats.new_zeros(b, h * w, self.out_channels)
        bev.scatter_(1, cells[..., None].expand(-1, -1, self.out_channels), cell_feats)
        mask = torch.zeros(b, h * w, dtype=torch.bool, device=feats.device)
        mask.scatter_(1, cells, seen)
        return bev.transpose(1, 2).reshape(b, self.out_channels, h, w), mask.view(b, h, w)
