"""SwinBEVBackbone: a Swin Transformer over a BEV feature map, stage 1 at full BEV size (strides
1 / 2 / 4 / 8); W-MSA and SW-MSA alternate (shift M // 2); defaults (ours) Swin-T-like: dims 96 * 2^i,
depths (2, 2, 6, 2), heads (3, 6, 12, 24), window 8, MLP ratio 4."""
from __future__ import annotations

from typing import List, Sequence

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from bevstack.registry import BACKBONES

from ..utils.positional_encoding import SinePositionalEncoding2D
from .swin_blocks import PatchMerging, SwinBlock


@BACKBONES.register_module()
class SwinBEVBackbone(nn.Module):
    """(B, in_channels, H, W) -> list of 4 maps (B, dim * 2^i, ceil(H / 2^i), ceil(W / 2^i)).

    ``with_cp`` recomputes every block in the backward pass (torch.utils.checkpoint) to save memory.
    ``abs_pos``: add a fixed sine encoding of each cell's place in the grid to the embedded map (Swin's
    ``ape`` with DETR's sines, ours): windows with a relative bias alone cannot tell which side of a face
    looks away from the sensor at the grid centre.
    """

    def __init__(self, in_channels: int = 32, embed_dim: int = 96, depths: Sequence[int] = (2, 2, 6, 2),
                 heads: Sequence[int] = (3, 6, 12, 24), window: int = 8, mlp_ratio: float = 4.0,
                 drop_path_rate: float = 0.1, with_cp: bool = False,
                 abs_pos: bool = False):
        super().__init__()
        if len(depths) != len(heads):
            raise ValueError(f'SwinBEVBackbone: depths {tuple(depths)} and heads {tuple(heads)} differ in length')
        dims = [embed_dim * 2 ** i for i in range(len(depths))]
        for d, h in zip(dims, heads):
            if d % h:
                raise ValueError(f'SwinBEVBackbone: stage dim {d} is not divisible by its {h} heads')
        self.with_cp, self.out_channels = with_cp, dims
        self.embed = nn.Conv2d(in_channels, embed_dim, 1)
        self.embed_norm = nn.LayerNorm(embed_dim)
        self.abs_pos = SinePositionalEncoding2D(embed_dim // 2) if abs_pos else None
        rates = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        self.stages, self.merges, self.out_norms = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        start = 0
        for i, (depth, dim) in enumerate(zip(depths, dims)):
            self.stages.append(nn.ModuleList(
                SwinBlock(dim, heads[i], window, 0 if k % 2 == 0 else window // 2, mlp_ratio, rates[start + k])
                for k in range(depth)))
            start += depth
            self.out_norms.append(nn.LayerNorm(dim))
            self.merges.append(PatchMerging(dim) if i + 1 < len(depths) else nn.Identity())

    def _run(self, block: nn.Module, x: torch.Tensor) -> torch.Tensor:
        if self.with_cp and self.training and x.requires_grad:
            return checkpoint(block, x, use_reentrant=False)
        return block(x)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        x = self.embed_norm(self.embed(x).permute(0, 2, 3, 1))
        if self.abs_pos is not None:
            x = x + self.abs_pos(*x.shape[1:3], device=x.device).to(x.dtype).permute(0, 2, 3, 1)
        outs = []
        for blocks, norm, merge in zip(self.stages, self.out_norms, self.merges):
            for block in blocks:
                x = self._run(block, x)
            outs.append(norm(x).permute(0, 3, 1, 2).contiguous())
            x = merge(x)
        return outs
