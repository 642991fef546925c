"""Depth-weighted lifting: how likely a 3D reference point is, given the predicted image depth.

A pillar point projected into a camera at pixel (u, v) with camera depth d is only worth reading
if the camera's depth distribution at (u, v) puts mass at d; otherwise the pixel shows something
nearer (an occluder) or farther.  Weighting the spatial cross-attention by that probability stops
an object's features from smearing along its camera ray (the ambiguity of BEVFormer-style lifting;
depth-weighted sampling as in DFA3D / Sparse4D's depth reweighting).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

__all__ = ['depth_weights']


def depth_weights(depth_probs: torch.Tensor, locs: torch.Tensor, depth: torch.Tensor,
                  depth_range: Sequence[float]) -> torch.Tensor:
    """depth_probs (B, N_cam, D, Hf, Wf) over uniform bins of ``depth_range``; locs (B, N_cam, Q, Z, 2)
    as (u / W, v / H); depth (B, N_cam, Q, Z) metres -> (B, N_cam, Q, Z) trilinear probability
    of that depth at that pixel (0 outside the image or the depth range)."""
    b, n, bins, hf, wf = depth_probs.shape
    d_min, d_max = (float(v) for v in depth_range)
    z = (depth - d_min) / (d_max - d_min) * 2 - 1  # bin i's centre sits at ((i + 0.5) / D) * 2 - 1
    grid = torch.stack([locs[..., 0] * 2 - 1, locs[..., 1] * 2 - 1, z], -1)  # (B, N, Q, Z, 3): x, y, depth
    grid = grid.reshape(b * n, -1, 1, 1, 3).to(depth_probs.dtype)
    vol = depth_probs.reshape(b * n, 1, bins, hf, wf)
    out = F.grid_sample(vol, grid, mode='bilinear', padding_mode='zeros', align_corners=False)
    return out.view(b, n, *depth.shape[2:])
