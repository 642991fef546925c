"""Temporal fusion of the current BEV with the ego-aligned previous BEVs (ENCODERS registry).

Every fusion module has one signature: ``forward(cur (B, C, H, W), hist (B, k, C, H, W),
valid (B, k) bool) -> fused (B, C, H, W)``; ``hist`` is already warped into the current frame
(``bev_warp.warp_bev``), oldest first, zeros where a frame is missing.  Both modules are a
residual on ``cur`` whose last projection starts at zero, so a freshly added fusion leaves a
single-frame model's output unchanged until it learns to use the history.
"""
from __future__ import annotations

import math
from typing import Optional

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


def _weighted(sampled: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """One level's samples (B, M, D, N, P) times its weights (B, M, P, N), summed over P -> (B, M, D, N)."""
    if sampled.shape[-1] == 1:
        return sampled[..., 0] * weights[:, :, None, 0]
    return torch.einsum('bmdnp,bmpn->bmdn', sampled, weights)


def _accumulate(out: torch.Tensor, sampled: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``out += _weighted(sampled, weights)`` in place (one fused multiply-add for P = 1: no temporary)."""
    if sampled.shape[-1] == 1:
        return out.addcmul_(sampled[..., 0], weights[:, :, None, 0])
    return out.add_(_weighted(sampled, weights))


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
    with the frames as levels, but with contiguous inputs (``grid_sample`` reads a strided grid slowly on CPU).
    """
    lv, b, m, d, h, w = values.shape
    q, p = locations.shape[1], locations.shape[4]
    grid = (2.0 * locations - 1.0).permute(3, 0, 2, 1, 4, 5).reshape(lv * b * m, q, p, 2).contiguous()
    sampled = F.grid_sample(values.reshape(lv * b * m, d, h, w), grid, mode='bilinear', padding_mode='zeros',
                            align_corners=False).view(lv, b, m, d, q, p)  # (L, B, M, D, Q, P)
    wts = weights.permute(3, 0, 2, 1, 4).to(sampled.dtype)  # (L, B, M, Q, P)
    out = torch.einsum('lbmdqp,lbmqp->bqmd', sampled, wts)
    return out.reshape(b, q, m * d)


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
                       valid: torch.Tensor, prev2cur: torch.Tensor, bev_range,
                       cur_values: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Ego motion folded into the sampling locations (BEVFormer): each location is moved by the
        relative pose into its frame and the *unwarped* values are read there.

        hist_values (B, k, Cv, H, W) = ``project_frames`` of the unwarped history (cached once per
        frame when streaming); newest_aligned (B, C, H, W) the newest history frame warped into the
        current frame (the offsets' input); prev2cur (B, k, 4, 4).  Equals ``forward`` on the warped
        history up to the bilinear re-interpolation of the warp (exactly on cell centres).
        ``cur_values``: ``project_frames(cur)`` when the caller already has it (the streaming cache).
        """
        k = self.num_history
        if hist_values.shape[:3] != (cur.shape[0], k, self.value_dims) or prev2cur.shape[:2] != (cur.shape[0], k):
            raise ValueError(f'{type(self).__name__}.forward_folded: expected hist_values (B, {k}, '
                             f'{self.value_dims}, H, W) and prev2cur (B, {k}, 4, 4), got '
                             f'{tuple(hist_values.shape)} and {tuple(prev2cur.shape)}')
        return self.attend(cur, newest_aligned, hist_values, valid, grid_cur2prev(prev2cur, bev_range), cur_values)

    def project_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """value_proj as a 1x1 conv on channel-first frames: (N, C, H, W) -> (N, Cv, H, W)."""
        return pointwise_linear(self.value_proj, frames.flatten(2)).view(frames.shape[0], -1, *frames.shape[2:])

    def attend(self, cur: torch.Tensor, newest: torch.Tensor, hist_values: torch.Tensor, valid: torch.Tensor,
               theta, cur_values: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Channel-first deformable sampling of k history frames + the current BEV -> fused (B, C, H, W).
        ``theta`` (B, k, 2, 3) moves each history level's grid_sample locations (None: aligned);
        ``cur_values`` (B, Cv, H, W) the current BEV's value projection (computed when None)."""
        b, c, h, w = cur.shape
        m, k, p = self.num_heads, self.num_history, self.num_points
        lv, n, n_off = k + 1, h * w, self.num_heads * self.num_levels * self.num_points * 2
        # each level's location A (ref + S off) + t = (A ref + t) + (A S) off: A S (per sample and level,
        # S = cells -> grid units) is folded into the offset rows, so the projection emits grid steps
        affine = self._level_affines(theta, b, cur)  # (B, L, 2, 3), the current level last (identity)
        lin = affine[..., :2] * cur.new_tensor([2.0 / w, 2.0 / h])  # (B, L, 2, 2) = A S
        w_off = self.sampling_offsets.weight.view(m, lv, p, 2, 2 * c)
        w_off = torch.einsum('blij,mlpjc->bmlpic', lin, w_off).reshape(b, n_off, 2 * c)
        b_off = torch.einsum('blij,mlpj->bmlpi', lin, self.sampling_offsets.bias.view(m, lv, p, 2)).reshape(b, n_off)
        weight = torch.cat([w_off, self.attention_weights.weight[None].expand(b, -1, -1)], 1)  # (B, S, 2C)
        bias = torch.cat([b_off, self.attention_weights.bias[None].expand(b, -1)], 1)  # (B, S)
        # one pass over concat(query, newest aligned history) without materialising the concat
        both = torch.baddbmm(bias[:, :, None], weight[:, :, :c], cur.flatten(2))
        both = both.baddbmm_(weight[:, :, c:], newest.flatten(2))  # (B, S, N), no copy
        steps = both[:, :n_off].reshape(b, m, lv, p, 2, n)  # grid-unit steps (x=col, y=row) in each level's frame
        logits = both[:, n_off:].reshape(b, m, lv, p, n)
        level_ok = torch.cat([valid.bool(), valid.new_ones(b, 1, dtype=torch.bool)], 1)  # (B, L)
        logits = logits.masked_fill(~level_ok[:, None, :, None, None], float('-inf'))
        weights = logits.view(b, m, lv * p, n).softmax(2).view(b, m, lv, p, n)
        ref = 2 * self._reference(h, w, cur) - 1  # (N, 2) grid_sample (x=col, y=row) in [-1, 1]
        base = torch.einsum('blij,nj->blni', affine[..., :2], ref) + affine[:, :, None, :, 2]  # (B, L, N, 2)
        grid = base.transpose(0, 1)[:, :, None, :, None].expand(lv, b, m, n, p, 2).contiguous()  # grid_sample's layout
        grid += steps.permute(2, 0, 1, 5, 3, 4)  # (L, B, M, N, P, 2)
        d = self.value_dims // m
        cur_values = self.project_frames(cur) if cur_values is None else cur_values  # (B, Cv, H, W)
        s_hist = _sample(hist_values.transpose(0, 1).reshape(k * b * m, d, h, w), grid[:-1], (k, b, m, d, n, p))
        s_cur = _sample(cur_values.view(b * m, d, h, w), grid[-1], (b, m, d, n, p))
        out = _weighted(s_cur, weights[:, :, -1])  # (B, M, D, N)
        for level in range(k):  # level by level: no (B, M, D, N, k) broadcast temporary to reduce
            out = _accumulate(out, s_hist[level], weights[:, :, level])
        out = out.reshape(b, m * d, n)
        if self.training and self.drop.p > 0:
            return cur + self.drop(pointwise_linear(self.output_proj, out).view(b, c, h, w))
        # cur + output_proj(out) as one product into the residual: one (B, C, N) tensor fewer
        proj = self.output_proj
        fused = torch.baddbmm(cur.flatten(2), proj.weight[None].expand(b, -1, -1), out)
        return fused.add_(proj.bias[None, :, None]).view(b, c, h, w)

    def _level_affines(self, theta, b: int, like: torch.Tensor) -> torch.Tensor:
        """(B, k, 2, 3) history affines (None: aligned) + the current level's identity -> (B, L, 2, 3)."""
        eye = torch.eye(2, 3, device=like.device, dtype=like.dtype)
        if theta is None:
            return eye.expand(b, self.num_levels, 2, 3)
        return torch.cat([theta.to(like.dtype), eye.expand(b, 1, 2, 3)], 1)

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
