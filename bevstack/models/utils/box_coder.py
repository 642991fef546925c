"""The 10-number box code regressed by the detection head, and its inverse.

Contract boxes are ``(x, y, z, w, l, h, yaw, vx, vy)`` (docs/architecture.md); the network
regresses ``(cx, cy, log w, log l, cz, log h, sin yaw, cos yaw, vx, vy)`` (DETR3D/BEVFormer
order): logs keep sizes positive, (sin, cos) avoids the 2*pi wrap of an angle target.
"""
from __future__ import annotations

import torch

__all__ = ['CODE_SIZE', 'encode_boxes', 'decode_boxes', 'normalize_centers', 'denormalize_centers']

CODE_SIZE = 10
# Positions of the box centre (cx, cy, cz) inside the 10-number code.
CENTER_IDX = (0, 1, 4)
_MIN_SIZE = 1e-3  # metres: sizes are clamped before the log so degenerate GT stays finite


def _check_last_dim(t: torch.Tensor, size: int, name: str) -> None:
    if t.shape[-1] != size:
        raise ValueError(f'{name}: expected a last dimension of {size}, got shape {tuple(t.shape)}')


def encode_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 9) contract boxes -> (..., 10) codes; a 7-number box (no velocity) gets zero velocity."""
    if boxes.shape[-1] == 7:
        boxes = torch.cat([boxes, boxes.new_zeros(*boxes.shape[:-1], 2)], dim=-1)
    _check_last_dim(boxes, 9, 'encode_boxes')
    x, y, z, w, l, h, yaw, vx, vy = boxes.unbind(-1)
    size = boxes[..., 3:6].clamp(min=_MIN_SIZE).log()
    return torch.stack([x, y, size[..., 0], size[..., 1], z, size[..., 2],
                        yaw.sin(), yaw.cos(), vx, vy], dim=-1)


def decode_boxes(codes: torch.Tensor) -> torch.Tensor:
    """(..., 10) codes -> (..., 9) contract boxes; yaw = atan2(sin, cos) in (-pi, pi]."""
    _check_last_dim(codes, CODE_SIZE, 'decode_boxes')
    cx, cy, lw, ll, cz, lh, s, c, vx, vy = codes.unbind(-1)
    return torch.stack([cx, cy, cz, lw.exp(), ll.exp(), lh.exp(), torch.atan2(s, c), vx, vy], dim=-1)


def normalize_centers(xyz: torch.Tensor, pc_range) -> torch.Tensor:
    """(..., 3) ego metres -> [0, 1] over ``pc_range = (x_min, y_min, z_min, x_max, y_max, z_max)``."""
    lo = xyz.new_tensor(pc_range[:3])
    hi = xyz.new_tensor(pc_range[3:6])
    return (xyz - lo) / (hi - lo)


def denormalize_centers(ref: torch.Tensor, pc_range) -> torch.Tensor:
    """(..., 3) [0, 1] reference points -> ego metres over ``pc_range``."""
    lo = ref.new_tensor(pc_range[:3])
    hi = ref.new_tensor(pc_range[3:6])
    return ref * (hi - lo) + lo
