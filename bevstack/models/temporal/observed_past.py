"""Where the motion head's observed past comes from: the matched GT's past in training (``GTPast``),
the tracker's past centres at test (``TrackedPast``), the constant-velocity backtrack where there is none.

Both give per sample (A_b, k, 2) positions in the current ego frame (oldest step first) and an
(A_b, k) bool mask of the steps that were observed.
"""
from __future__ import annotations

from typing import List, Tuple

import torch

__all__ = ['GTPast', 'TrackedPast', 'backtrack']

Past = Tuple[List[torch.Tensor], List[torch.Tensor]]


def backtrack(boxes: torch.Tensor, past_steps: int, step_seconds: float) -> torch.Tensor:
    """(A, 9) boxes -> (A, k, 2) constant-velocity positions at the k past steps (oldest first)."""
    ago = torch.arange(past_steps, 0, -1, device=boxes.device, dtype=boxes.dtype) * step_seconds
    return boxes[:, None, :2] - ago[None, :, None] * boxes[:, None, 7:9]


class GTPast:
    """Training: the matched GTs' ``gt_past`` offsets from the predicted centres, jittered by ``noise``
    (m, per axis) and thinned by ``drop`` (per step) as tracked detections are."""

    def __init__(self, past_steps: int, noise: float, drop: float):
        if noise < 0 or not 0.0 <= drop <= 1.0:
            raise ValueError(f'TemporalGRUMotionHead: past_noise must be >= 0 (metres) and past_drop in [0, 1], '
                             f'got {noise} and {drop}')
        self.past_steps, self.noise, self.drop = int(past_steps), float(noise), float(drop)

    def __call__(self, centers: List[torch.Tensor], batch: dict, assign) -> Past:
        for key in ('gt_past', 'gt_past_mask'):
            if key not in batch:
                raise KeyError(f"TemporalGRUMotionHead.loss: batch has no '{key}' (keys: {sorted(batch)}); "
                               f"add MotionTargets(past_steps=...) to the training pipeline")
        past, pmask = [], []
        for i, (c, (_, g)) in enumerate(zip(centers, assign)):
            p = c.detach()[:, None] + batch['gt_past'][i][g][:, -self.past_steps:].to(c)
            m = batch['gt_past_mask'][i][g][:, -self.past_steps:].to(c.device).bool()
            if self.noise > 0:
                p = p + torch.randn_like(p) * self.noise
            if self.drop > 0:
                m = m & (torch.rand(m.shape, device=m.device) >= self.drop)
            past.append(p)
            pmask.append(m)
        return past, pmask


class TrackedPast:
    """Test: the tracked past centres (``context['det.track_past']`` / ``['det.track_past_mask']`` from
    ``HistoryVelocity``, streaming) where a box has any, else its backtrack (every step valid)."""

    def __init__(self, past_steps: int, step_seconds: float):
        self.past_steps, self.step_seconds = int(past_steps), float(step_seconds)

    def __call__(self, boxes: List[torch.Tensor], context: dict) -> Past:
        tracks, masks = context.get('det.track_past'), context.get('det.track_past_mask')
        past, pmask = [], []
        for i, b in enumerate(boxes):  # over the B samples
            p = backtrack(b, self.past_steps, self.step_seconds)
            m = torch.ones(len(b), self.past_steps, dtype=torch.bool, device=b.device)
            if tracks is not None:
                t, tm = self.newest_steps(tracks[i].to(p), masks[i].to(b.device).bool())  # (A, k, 2), (A, k)
                tracked = tm.any(1)
                p = torch.where(tracked[:, None, None], t, p)
                m = (tracked[:, None] & tm) | (~tracked[:, None] & m)  # a bool where (onnxruntime has none)
            past.append(p)
            pmask.append(m)
        return past, pmask

    def newest_steps(self, track: torch.Tensor, mask: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The newest ``past_steps`` slots of an oldest-first track (A, F, 2) / (A, F); a shorter
        track is padded with masked steps in front."""
        if track.dim() != 3 or mask.shape != track.shape[:2]:
            raise ValueError(f'TemporalGRUMotionHead: det.track_past (A, F, 2) and its mask (A, F) expected, '
                             f'got {tuple(track.shape)} and {tuple(mask.shape)}')
        pad = self.past_steps - track.shape[1]
        if pad <= 0:
            return track[:, -self.past_steps:], mask[:, -self.past_steps:]
        return (torch.cat([track.new_zeros(len(track), pad, 2), track], 1),
                torch.cat([mask.new_zeros(len(mask), pad), mask], 1))
