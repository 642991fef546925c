"""Which velocity the motion head's prior modes start from, and the constant-velocity offsets they get.

The first K - F modes decode a residual on the constant-velocity extrapolation of a velocity; the
last F ("free") modes get no prior, so a wrong velocity does not shift every forecast.  In training
the prior velocity is the matched GT's (the predicted box's where the GT has none), as the tracked
boxes' velocities are at test; at test it is the box velocity (the tracker's where it ran), or the
tracker's best moving runner-up for a box it holds still (a far mover whose track was lost).
"""
from __future__ import annotations

from typing import List

import torch

__all__ = ['ModePrior']


class ModePrior:
    """The velocity prior of the first ``num_modes - free_modes`` modes, ``step_seconds`` per future step."""

    def __init__(self, num_modes: int, free_modes: int, fut_steps: int, step_seconds: float):
        if not 0 < free_modes < num_modes:
            raise ValueError(f'TemporalGRUMotionHead: free_modes={free_modes} must be in [1, num_modes) = '
                             f'[1, {num_modes}): some modes follow the velocity prior, some are free of it')
        self.num_modes, self.prior_modes = int(num_modes), int(num_modes) - int(free_modes)
        self.fut_steps, self.step_seconds = int(fut_steps), float(step_seconds)

    def is_free(self, device) -> torch.Tensor:
        """(K,) bool: the modes without the velocity prior (the last ``free_modes``)."""
        return torch.arange(self.num_modes, device=device) >= self.prior_modes

    def offsets(self, velocity: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """(A, 2) m/s -> (A, K, T, 2) constant-velocity offsets in ``like``'s dtype; zero for the free modes."""
        t_fut = torch.arange(1, self.fut_steps + 1, device=like.device, dtype=like.dtype) * self.step_seconds
        cv = velocity.detach().to(like.dtype)[:, None, None] * t_fut[None, None, :, None]  # (A, 1, T, 2)
        return cv * (~self.is_free(like.device)).to(like.dtype)[None, :, None, None]

    @staticmethod
    def train_velocity(boxes: torch.Tensor, batch: dict, i: int, gt_idx: torch.Tensor) -> torch.Tensor:
        """Matched boxes (A, 9) of sample i with their GT's (vx, vy) where it is known."""
        if 'gt_boxes' not in batch:
            return boxes
        gt_vel = batch['gt_boxes'][i][gt_idx][:, 7:9].to(boxes)
        out = boxes.clone()
        out[:, 7:9] = torch.where(torch.isfinite(gt_vel), gt_vel, boxes[:, 7:9])
        return out

    @staticmethod
    def test_velocity(boxes: List[torch.Tensor], context: dict) -> torch.Tensor:
        """Per sample boxes (A_b, 9) -> (sum A_b, 2): the box velocity, or the tracker's first
        runner-up (``det.velocity_alternatives``) where the box is held still and has one."""
        vel = torch.cat(boxes)[:, 7:9]
        alts, masks = context.get('det.velocity_alternatives'), context.get('det.velocity_alternatives_mask')
        if alts is None or masks is None:
            return vel
        alt, ok = torch.cat(alts).to(vel), torch.cat(masks).to(vel.device).bool()  # (A, n, 2), (A, n)
        if alt.dim() != 3 or len(alt) != len(vel) or ok.shape != alt.shape[:2] or alt.shape[1] < 1:
            raise ValueError(f'TemporalGRUMotionHead: det.velocity_alternatives (A={len(vel)}, n >= 1, 2) and its '
                             f'mask (A, n) expected, got {tuple(alt.shape)} and {tuple(ok.shape)}')
        still = vel.abs().amax(-1) == 0                                            # (A,) held still
        return torch.where((still & ok[:, 0])[:, None], alt[:, 0], vel)
