"""The detection head's query decoder: deformable BEV cross-attention and one decoder layer.

A layer is [self-attention (ATTENTION registry: 'QuantifyAttention' or 'MultiheadAttention')
-> norm -> deformable cross-attention to the BEV map around each query's reference point
-> norm -> FFN -> norm] (DETR3D/BEVFormer decoder, post-norm).
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import ATTENTION
from .bev_sampling import unit_to_grid

__all__ = ['BEVDeformableCrossAttention', 'QueryDecoderLayer']


class BEVDeformableCrossAttention(nn.Module):
    """Each query reads ``num_points`` learned offsets per head around its BEV reference point.

    Sampling is ``F.grid_sample`` on the value-projected BEV map (single scale), so the cost is
    O(N_query * heads * points * d) and independent of the BEV size except for the value projection.
    """

    def __init__(self, embed_dims: int = 256, num_heads: int = 8, num_points: int = 4,
                 dropout: float = 0.1):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f'embed_dims ({embed_dims}) must be divisible by num_heads ({num_heads})')
        self.embed_dims, self.num_heads, self.num_points = embed_dims, num_heads, num_points
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * num_points * 2)  # in BEV cells
        self.attention_weights = nn.Linear(embed_dims, num_heads * num_points)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        """Start from a ring of points, one direction per head, radius 1..P cells (Deformable DETR)."""
        nn.init.zeros_(self.sampling_offsets.weight)
        angles = torch.arange(self.num_heads, dtype=torch.float32) * (2 * math.pi / self.num_heads)
        ring = torch.stack([angles.cos(), angles.sin()], -1)  # (heads, 2)
        radius = torch.arange(1, self.num_points + 1, dtype=torch.float32).view(1, -1, 1)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_((ring[:, None, :] * radius).flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, ref_xy: torch.Tensor, bev: torch.Tensor) -> torch.Tensor:
        """query (B, Nq, C), ref_xy (B, Nq, 2) in [0, 1] over (x, y), bev (B, C, H, W) -> (B, Nq, C)."""
        b, nq, c = query.shape
        h, w = bev.shape[-2:]
        heads, pts, dh = self.num_heads, self.num_points, c // self.num_heads
        value = self.value_proj(bev.flatten(2).transpose(1, 2))  # (B, H*W, C)
        value = value.transpose(1, 2).reshape(b * heads, dh, h, w)
        cells = self.sampling_offsets(query).view(b, nq, heads, pts, 2)  # (dx, dy) in cells
        offsets = cells / cells.new_tensor([h, w])  # rows <-> x, cols <-> y: unit-range offsets
        loc = ref_xy[:, :, None, None, :] + offsets  # (B, Nq, heads, P, 2) in [0, 1] units
        grid = unit_to_grid(loc).permute(0, 2, 1, 3, 4).reshape(b * heads, nq, pts, 2)
        sampled = F.grid_sample(value, grid, mode='bilinear', padding_mode='zeros',
                                align_corners=False)  # (B*heads, dh, Nq, P)
        weights = self.attention_weights(query).view(b, nq, heads, pts).softmax(-1)
        weights = weights.permute(0, 2, 1, 3).reshape(b * heads, 1, nq, pts)
        out = (sampled * weights).sum(-1).view(b, c, nq).transpose(1, 2)  # (B, Nq, C)
        return self.dropout(self.output_proj(out))


class QueryDecoderLayer(nn.Module):
    """Self-attention among queries, deformable cross-attention to BEV, FFN; residual + LayerNorm each."""

    def __init__(self, embed_dims: int = 256, num_heads: int = 8, ffn_dims: int = 512,
                 num_points: int = 4, dropout: float = 0.1, self_attn: dict = None):
        super().__init__()
        attn_cfg = dict(type='QuantifyAttention', embed_dims=embed_dims, num_heads=num_heads,
                        dropout=dropout)
        attn_cfg.update(self_attn or {})
        self.self_attn = ATTENTION.build(attn_cfg)
        self.cross_attn = BEVDeformableCrossAttention(embed_dims, num_heads, num_points, dropout)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True),
                                 nn.Dropout(dropout), nn.Linear(ffn_dims, embed_dims), nn.Dropout(dropout))
        self.norms = nn.ModuleList(nn.LayerNorm(embed_dims) for _ in range(3))

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor, ref_xy: torch.Tensor,
                bev: torch.Tensor) -> torch.Tensor:
        """query/query_pos (B, Nq, C), ref_xy (B, Nq, 2) in [0, 1], bev (B, C, H, W) -> (B, Nq, C)."""
        sa = self.self_attn(query, query_pos=query_pos)  # key = value = query
        query = self.norms[0](query + sa)
        query = self.norms[1](query + self.cross_attn(query + query_pos, ref_xy, bev))
        return self.norms[2](query + self.ffn(query))
