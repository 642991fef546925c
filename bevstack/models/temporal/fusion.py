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

import torch.nn.functional as F

from ...registry import ENCODERS
from .bev_warp import grid_cur2prev

__all__ = ['TemporalSelfAttention', 'ConcatConvFusion', 'sample_frames', 'pointwise_linear']


def pointwise_linear(linear: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """A Linear applied to every cell of channel-first (B, C, N) features -> (B, C_out, N) (one bmm;
    a 1x1 conv2d takes the slow im2col path on CPU)."""
    return torch.baddbmm(linear.bias[None, :, None], linear.weight[None].expand(x.shape[0], -1, -1), x)


def _sample(values: torch.Tensor, grid: torch.Tensor, shape) -> torch.Tensor:
    """grid_sample of (G, D, H, W) maps at (..., N, P, 2) locations (G maps in front) -> ``shape``."""
    g, n, p = values.shape[0], grid.shape[-3], grid.shape[-2]
    return F.grid_sample(values, grid.reshape(g, n, p, 2), mode='bilinear', padding_mode='zeros',
                         align_corners=False).view(shape)


def _check_inputs(name: str, cur: torch.Tensor, hist: torch.Tensor, valid: torch.Tensor, k: int) -> None:
    if cur.ndim != 4 or hist.ndim != 5 or hist.shape[0] != cur.shape[0] or hist.shape[2:] != cur.shape[1:]:
        raise ValueError(f'{name}: expected cur (B, C, H, W) and hist (B, k, C, H, W), got '
                         f'{tuple(cur.shape)} and {tuple(hist.shape)}')
    if hist.shape[1] != k or tuple(valid.shape) != tuple(hist.shape[:2]):
        raise ValueError(f'{name}: built for num_history={k}, got hist {tuple(hist.shape)} and valid '
                         f'{tuple(valid.shape)}; set the fusion num_history to the encoder\'s')


def sample_frames(values: torch.Tensor, locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Deformable sampling over L same-size frames in one ``grid_sample`` call.

    values (L, B, M, D, H, W); locations (B, Q, M, L, P, 2) normalised (x=col, y=row) in [0, 1];
    weights (B, Q, M, L, P) -> (B, Q, M * D).  Equal to ``attention.deformable.ms_deform_sample``
    with the frames as levels, but with contiguous inputs (a strided grid is ~5x slower on CPU).
    """
    lv, b, m, d, h, w = values.shape
    q, p = locations.shape[1], locations.shape[4]
    grid = (2.0 * locations - 1.0).permute(3, 0, 2, 1, 4, 5).reshape(lv * b * m, q, p, 2).contiguous()
    sampled = F.grid_sample(values.reshape(lv * b * m, d, h, w), grid, mode='bilinear', padding_mode='zeros',
                            align_corners=False).view(lv, b, m, d, q, p)  # (L, B, M, D, Q, P)
    wts = weights.permute(3, 0, 2, 1, 4).to(sampled.dtype)  # (L, B, M, Q, P)
    out = torch.einsum('lbmdqp,lbmqp->bqmd', sampled, wts)
    return out.reshape(b, q, m * d)


def _apply_affine(affine: torch.Tensor, locations: torch.Tensor) -> torch.Tensor:
    """affine (B, k, 2, 3) on grid locations (k, B, M, N, P, 2) -> moved locations, same shape
    (written out per coordinate: a broadcast ``@`` over the (M, N, P) axes is ~5x slower on CPU)."""
    a = affine.transpose(0, 1).to(locations.dtype)[:, :, None, None, None]  # (k, B, 1, 1, 1, 2, 3)
    x, y = locations.unbind(-1)
    return torch.stack([a[..., 0, 0] * x + a[..., 0, 1] * y + a[..., 0, 2],
                        a[..., 1, 0] * x + a[..., 1, 1] * y + a[..., 1, 2]], -1)


@ENCODERS.register_module()
class TemporalSelfAttention(nn.Module):
    """BEVFormer-style temporal self-attention: each current BEV query samples a few learned
    offsets around its own cell in every aligned history frame and in the current BEV.

    The k history frames and the current BEV are the "levels" of a deformable sampling;
    offsets and weights come from the query concatenated with the newest aligned history.
    Missing frames get zero weight (per sample), so a scene's first frame sees itself only.
    """

    def __init__(self, embed_dims: int = 256, num_history: int = 4, num_heads: int = 4,
                 num_points: int = 1, value_dims: int = 0, dropout: float = 0.0):
        super().__init__()
        value_dims = value_dims or embed_dims // 2  # sampled channels: the cost of grid_sample
        if value_dims % num_heads:
            raise ValueError(f'TemporalSelfAttention: value_dims={value_dims} is not divisible by '
                             f'num_heads={num_heads}')
        self.embed_dims, self.num_history, self.value_dims = embed_dims, num_history, value_dims
        self.num_heads, self.num_points = num_heads, num_points
        self.num_levels = num_history + 1  # the history frames, then the current BEV
        n_samples = num_heads * self.num_levels * num_points
        self.sampling_offsets = nn.Linear(2 * embed_dims, n_samples * 2)
        self.attention_weights = nn.Linear(2 * embed_dims, n_samples)
        self.value_proj = nn.Linear(embed_dims, value_dims)
        self.output_proj = nn.Linear(value_dims, embed_dims)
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

    supports_folded_alignment = True  # see forward_folded: no dense warp of the history needed

    def forward(self, cur: torch.Tensor, hist: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """The common fusion signature: ``hist`` already warped into the current frame."""
        _check_inputs(type(self).__name__, cur, hist, valid, self.num_history)
        b, k = hist.shape[:2]
        values = self.project_frames(hist.flatten(0, 1)).view(b, k, self.value_dims, *cur.shape[2:])
        return self.attend(cur, hist[:, -1], values, valid, None)

    def forward_folded(self, cur: torch.Tensor, hist_values: torch.Tensor, newest_aligned: torch.Tensor,
                       valid: torch.Tensor, prev2cur: torch.Tensor, bev_range) -> torch.Tensor:
        """Ego motion folded into the sampling locations (BEVFormer): each location is moved by the
        relative pose into its frame and the *unwarped* values are read there.

        hist_values (B, k, Cv, H, W) = ``project_frames`` of the unwarped history (cached once per
        frame when streaming); newest_aligned (B, C, H, W) the newest history frame warped into the
        current frame (the offsets' input); prev2cur (B, k, 4, 4).  Equals ``forward`` on the warped
        history up to the bilinear re-interpolation of the warp (exactly on cell centres).
        """
        k = self.num_history
        if hist_values.shape[:3] != (cur.shape[0], k, self.value_dims) or prev2cur.shape[:2] != (cur.shape[0], k):
            raise ValueError(f'{type(self).__name__}.forward_folded: expected hist_values (B, {k}, '
                             f'{self.value_dims}, H, W) and prev2cur (B, {k}, 4, 4), got '
                             f'{tuple(hist_values.shape)} and {tuple(prev2cur.shape)}')
        return self.attend(cur, newest_aligned, hist_values, valid, grid_cur2prev(prev2cur, bev_range))

    def project_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """value_proj as a 1x1 conv on channel-first frames: (N, C, H, W) -> (N, Cv, H, W)."""
        return pointwise_linear(self.value_proj, frames.flatten(2)).view(frames.shape[0], -1, *frames.shape[2:])

    def attend(self, cur: torch.Tensor, newest: torch.Tensor, hist_values: torch.Tensor, valid: torch.Tensor,
               theta) -> torch.Tensor:
        """Channel-first deformable sampling of k history frames + the current BEV -> fused (B, C, H, W).
        ``theta`` (B, k, 2, 3) moves each history level's grid_sample locations (None: aligned)."""
        b, c, h, w = cur.shape
        m, k, p = self.num_heads, self.num_history, self.num_points
        lv, n, n_off = k + 1, h * w, self.num_heads * self.num_levels * self.num_points * 2
        weight = torch.cat([self.sampling_offsets.weight, self.attention_weights.weight])  # (S, 2C)
        bias = torch.cat([self.sampling_offsets.bias, self.attention_weights.bias])
        # one pass over concat(query, newest aligned history) without materialising the concat
        both = torch.baddbmm(bias[None, :, None], weight[None, :, :c].expand(b, -1, -1), cur.flatten(2))
        both = both.baddbmm_(weight[None, :, c:].expand(b, -1, -1), newest.flatten(2))  # (B, S, N), no copy
        offsets = both[:, :n_off].reshape(b, m, lv, p, 2, n)  # (x=col, y=row) in cells
        logits = both[:, n_off:].reshape(b, m, lv, p, n)
        level_ok = torch.cat([valid.bool(), valid.new_ones(b, 1, dtype=torch.bool)], 1)  # (B, L)
        logits = logits.masked_fill(~level_ok[:, None, :, None, None], float('-inf'))
        weights = logits.view(b, m, lv * p, n).softmax(2).view(b, m, lv, p, n).permute(2, 0, 1, 4, 3)  # (L, B, M, N, P)
        ref = 2 * self._reference(h, w, cur) - 1  # (N, 2) grid_sample (x=col, y=row) in [-1, 1]
        scale = cur.new_tensor([2.0 / w, 2.0 / h])
        grid = ref[:, None] + offsets.permute(2, 0, 1, 5, 3, 4) * scale  # (L, B, M, N, P, 2)
        hist_grid = grid[:-1] if theta is None else _apply_affine(theta, grid[:-1])
        d = self.value_dims // m
        cur_values = pointwise_linear(self.value_proj, cur.flatten(2))  # (B, Cv, N)
        s_hist = _sample(hist_values.transpose(0, 1).reshape(k * b * m, d, h, w), hist_grid, (k, b, m, d, n, p))
        s_cur = _sample(cur_values.view(b * m, d, h, w), grid[-1], (1, b, m, d, n, p))
        out = ((s_hist * weights[:-1, :, :, None]).sum((0, 5)) +
               (s_cur * weights[-1:, :, :, None]).sum((0, 5)))  # (B, M, D, N)
        out = pointwise_linear(self.output_proj, out.view(b, m * d, n))  # (B, C, N)
        return cur + self.drop(out.view(b, c, h, w))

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
