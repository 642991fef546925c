"""Temporal fusion of the current BEV with the ego-aligned previous BEVs (ENCODERS registry).

Every fusion module has one signature: ``forward(cur (B, C, H, W), hist (B, k, C, H, W),
valid (B, k) bool) -> fused (B, C, H, W)``; ``hist`` is already warped into the current frame
(``bev_warp.warp_bev``), oldest first, zeros where a frame is missing.  Both modules are a
residual on ``cur`` whose last projection starts at zero, so a freshly added fusion leaves a
single-frame model's output unchanged until it learns to use the history.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

from ...registry import ENCODERS
from ..attention.deformable import ms_deform_sample

__all__ = ['TemporalSelfAttention', 'ConcatConvFusion']


def _check_inputs(name: str, cur: torch.Tensor, hist: torch.Tensor, valid: torch.Tensor, k: int) -> None:
    if cur.ndim != 4 or hist.ndim != 5 or hist.shape[0] != cur.shape[0] or hist.shape[2:] != cur.shape[1:]:
        raise ValueError(f'{name}: expected cur (B, C, H, W) and hist (B, k, C, H, W), got '
                         f'{tuple(cur.shape)} and {tuple(hist.shape)}')
    if hist.shape[1] != k or tuple(valid.shape) != tuple(hist.shape[:2]):
        raise ValueError(f'{name}: built for num_history={k}, got hist {tuple(hist.shape)} and valid '
                         f'{tuple(valid.shape)}; set the fusion num_history to the encoder\'s')


@ENCODERS.register_module()
class TemporalSelfAttention(nn.Module):
    """BEVFormer-style temporal self-attention: each current BEV query samples a few learned
    offsets around its own cell in every aligned history frame and in the current BEV.

    The k history frames and the current BEV are the "levels" of a deformable sampling;
    offsets and weights come from the query concatenated with the newest aligned history.
    Missing frames get zero weight (per sample), so a scene's first frame sees itself only.
    """

    def __init__(self, embed_dims: int = 256, num_history: int = 4, num_heads: int = 4,
                 num_points: int = 4, dropout: float = 0.0):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f'TemporalSelfAttention: embed_dims={embed_dims} is not divisible by '
                             f'num_heads={num_heads}')
        self.embed_dims, self.num_history = embed_dims, num_history
        self.num_heads, self.num_points = num_heads, num_points
        self.num_levels = num_history + 1  # the history frames, then the current BEV
        n_samples = num_heads * self.num_levels * num_points
        self.sampling_offsets = nn.Linear(2 * embed_dims, n_samples * 2)
        self.attention_weights = nn.Linear(2 * embed_dims, n_samples)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.drop = nn.Dropout(dropout)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        """Offsets start on rings of radius 1..P cells in M directions; zero output projection."""
        nn.init.zeros_(self.sampling_offsets.weight)
        angles = torch.arange(self.num_heads, dtype=torch.float32) * (2 * math.pi / self.num_heads)
        ring = torch.stack([angles.cos(), angles.sin()], -1)  # (M, 2)
        radius = torch.arange(1, self.num_points + 1, dtype=torch.float32)  # (P,)
        bias = ring[:, None, None] * radius[None, None, :, None]  # (M, 1, P, 2)
        self.sampling_offsets.bias.data.copy_(bias.expand(-1, self.num_levels, -1, -1).reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.zeros_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, cur: torch.Tensor, hist: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        _check_inputs(type(self).__name__, cur, hist, valid, self.num_history)
        b, c, h, w = cur.shape
        m, lv, p = self.num_heads, self.num_levels, self.num_points
        frames = torch.cat([hist, cur[:, None]], 1)  # (B, L, C, H, W)
        query = cur.flatten(2).transpose(1, 2)  # (B, N, C)
        newest = hist[:, -1].flatten(2).transpose(1, 2)  # (B, N, C)
        q_in = torch.cat([query, newest], -1)  # (B, N, 2C)
        n = query.shape[1]
        offsets = self.sampling_offsets(q_in).view(b, n, m, lv, p, 2)  # (x=col, y=row) in cells
        logits = self.attention_weights(q_in).view(b, n, m, lv, p)
        level_ok = torch.cat([valid.bool(), valid.new_ones(b, 1, dtype=torch.bool)], 1)  # (B, L)
        logits = logits.masked_fill(~level_ok[:, None, None, :, None], float('-inf'))
        weights = logits.flatten(3).softmax(-1).view(b, n, m, lv, p)
        ref = self._reference(h, w, cur)  # (N, 2) normalised (x=col, y=row)
        scale = cur.new_tensor([1.0 / w, 1.0 / h])
        locations = ref[None, :, None, None, None] + offsets * scale  # (B, N, M, L, P, 2)
        values = self.value_proj(frames.flatten(3).transpose(2, 3))  # (B, L, N, C)
        values = values.view(b, lv, h, w, m, c // m).permute(1, 0, 4, 5, 2, 3)  # (L, B, M, D, H, W)
        sampled = ms_deform_sample(list(values), locations, weights)  # (B, N, C)
        out = self.drop(self.output_proj(sampled))
        return cur + out.transpose(1, 2).reshape(b, c, h, w)

    @staticmethod
    def _reference(h: int, w: int, like: torch.Tensor) -> torch.Tensor:
        """(H*W, 2) normalised centre (col, row) of each cell, query order n = row * W + col."""
        rows = (torch.arange(h, device=like.device, dtype=like.dtype) + 0.5) / h
        cols = (torch.arange(w, device=like.device, dtype=like.dtype) + 0.5) / w
        grid_r, grid_c = torch.meshgrid(rows, cols, indexing='ij')
        return torch.stack([grid_c, grid_r], -1).reshape(-1, 2)


@ENCODERS.register_module()
class ConcatConvFusion(nn.Module):
    """Baseline: concat(cur, aligned history, frame-valid planes) -> conv3x3 -> ReLU -> conv3x3, residual."""

    def __init__(self, embed_dims: int = 256, num_history: int = 4, hidden_dims: int = 0):
        super().__init__()
        self.embed_dims, self.num_history = embed_dims, num_history
        hidden = hidden_dims or embed_dims
        in_ch = embed_dims * (num_history + 1) + num_history
        self.conv1 = nn.Conv2d(in_ch, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, embed_dims, 3, padding=1)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)

    def forward(self, cur: torch.Tensor, hist: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        _check_inputs(type(self).__name__, cur, hist, valid, self.num_history)
        b, k, c, h, w = hist.shape
        v = valid.to(cur.dtype)  # (B, k)
        hist = hist * v[:, :, None, None, None]
        planes = v[:, :, None, None].expand(b, k, h, w)  # (B, k, H, W)
        x = torch.cat([cur, hist.reshape(b, k * c, h, w), planes], 1)
        return cur + self.conv2(torch.relu(self.conv1(x)))
